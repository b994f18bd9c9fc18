//! oislam: overhead-image-aided sonar SLAM for a BlueROV2 companion computer.
//!
//! Modules, one concern each: [`geometry`] (SE(2), outlines), [`sonar`] (Oculus protocol and
//! polar images), [`autopilot`] (MAVLink as ArduSub speaks it), [`overhead`] (georeferenced
//! overhead imagery), [`sim`] (the simulated harbour), [`record`] (the recording format) and
//! [`eval`] (pictures and metrics).

pub mod geometry;
pub mod sonar;
