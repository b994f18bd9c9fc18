//! The simulated harbour: worlds and their generator, overhead imagery, the M750d image model,
//! the vehicle and its sensors, and missions that produce recordings.

pub mod builtin;
pub mod dataset;
pub mod export;
pub mod generate;
pub mod mission;
pub mod overhead;
pub mod sensors;
pub mod sonar;
pub mod trajectory;
pub mod vehicle;
pub mod world;

pub use builtin::{BUILTIN_WORLDS, builtin_world, resolve_world};
pub use mission::{MissionConfig, run_mission};
pub use trajectory::{Trajectory, resolve_trajectory};
pub use world::World;
