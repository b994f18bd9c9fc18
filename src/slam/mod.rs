//! Sonar pose-graph SLAM: the stages (CFAR, projection, dead reckoning, keyframes, ICP, scan
//! matching, PCM), the SE(2) back end, and the driver that owns the state.

pub mod cfar;
pub mod compass;
pub mod dead_reckoning;
pub mod driver;
pub mod g2o;
pub mod global;
pub mod icp;
pub mod localise;
pub mod offline;
pub mod pcm;
pub mod pose_graph;
pub mod projection;
pub mod report;
pub mod smoother;

pub use pose_graph::{BetweenFactor, Factor, Key, LmParams, NoiseModel, PoseGraph, PriorFactor, RobustKernel, Values};
