//! Pictures for people: the world, sonar pings. (Metrics arrive with the SLAM evaluation.)

pub mod metrics;
pub mod pictures;
