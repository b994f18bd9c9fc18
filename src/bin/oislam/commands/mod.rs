//! The commands of the `oislam` binary, one file each (the shared map and SLAM helpers in
//! `map.rs` and `slam.rs`).

pub mod demo;
pub mod map;
pub mod record;
pub mod replay;
pub mod run;
pub mod sim;
pub mod slam;
