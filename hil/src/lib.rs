//! The hardware/software-in-the-loop harness: devices the companion talks to, emulated over
//! their real protocols and driven by the simulator, so that the unchanged `oislam` binary can
//! be tested without a vehicle in the water.

pub mod ardusub;
pub mod faults;
pub mod oculus;
pub mod playback;
pub mod serve;
pub mod sitl;
