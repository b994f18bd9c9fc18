//! The companion runtime that runs on the vehicle (`oislam run`) and its replay: the
//! configuration, the deterministic core (SLAM, the autopilot session, the estimate gate), and
//! the I/O around it (MAVLink transports, the Oculus client, the recorder).

pub mod config;
pub mod core;
pub mod estimate;
pub mod io;
pub mod link;
pub mod preflight;
pub mod replay;
pub mod runtime;
pub mod session;
pub mod sonar_client;
pub mod view;
pub mod web;
