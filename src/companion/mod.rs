//! The companion runtime that runs on the vehicle (`oislam run`). So far: its configuration.

pub mod config;
