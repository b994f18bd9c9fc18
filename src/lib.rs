//! oislam: overhead-image-aided sonar SLAM for a BlueROV2 companion computer.
//!
//! Modules, one concern each: [`geometry`] (SE(2), outlines), [`sonar`] (Oculus protocol and
//! polar images), [`autopilot`] (MAVLink as ArduSub speaks it), [`overhead`] (georeferenced
//! overhead imagery), [`sim`] (the simulated harbour), [`record`] (the recording format),
//! [`eval`] (pictures), [`raster`] (drawing on images) and [`clock`] (the one timing seam).

pub mod autopilot;
pub mod clock;
pub mod companion;
pub mod eval;
pub mod geometry;
pub mod overhead;
pub mod raster;
pub mod record;
pub mod sim;
pub mod slam;
pub mod sonar;
