//! oislam: overhead-image-aided sonar SLAM for a BlueROV2 companion computer.
//!
//! # Where to start
//!
//! - [`slam::driver::Slam`] is the one stateful object that reads like the paper: per ping it
//!   predicts by dead reckoning, per keyframe it detects ([`slam::cfar`]), projects
//!   ([`slam::projection`]), matches ([`slam::icp`]), optimises the pose graph
//!   ([`slam::pose_graph`]: `Values`, `PriorFactor`, `BetweenFactor`, noise models) and closes
//!   loops with PCM ([`slam::pcm`]).
//! - [`slam::offline::run_recording`] runs it over a recording, the same way the companion does
//!   live ([`companion::runtime::run`]) and a replay does ([`companion::replay`]).
//! - The overhead-image factors: [`overhead::OverheadAiding`] carves the candidate image
//!   ([`overhead::candidate`]), registers it through the [`overhead::registration::OverheadRegistration`]
//!   seam (direct, or the paper's network in [`overhead::network`]) and [`slam::global`] turns
//!   the answers into gated, agreeing factors.
//! - Localisation without a fix: [`overhead::matcher::CorrelativeMatcher`] searches the map,
//!   [`slam::localise::Localisation`] follows, accepts and relocalises.
//! - Parsers of what comes from outside are push-bytes / pull-frames: [`sonar::Framer`] (Oculus),
//!   [`autopilot::intake::MavlinkFramer`] (MAVLink), [`record::RecordReader`] (recordings).
//!
//! `docs/architecture.md` in the repository maps each stage of the paper to its file and follows
//! one ping from the socket to the estimate sent to EKF3.
//!
//! # Modules
//!
//! One concern each: [`geometry`] (SE(2), outlines), [`sonar`] (Oculus protocol and polar
//! images), [`autopilot`] (MAVLink as ArduSub speaks it), [`overhead`] (georeferenced overhead
//! imagery, the map and the registrations), [`slam`] (the SLAM and its stages), [`companion`]
//! (the runtime on the vehicle), [`sim`] (the simulated harbour), [`record`] (the recording
//! format), [`eval`] (metrics and pictures), [`raster`] (drawing on images) and [`clock`] (the
//! one timing seam).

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
