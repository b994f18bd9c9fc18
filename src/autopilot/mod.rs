//! The autopilot side: what ArduSub reports, as samples, and as the MAVLink messages a
//! companion reads on a BlueOS vehicle.

mod ardusub;
pub mod intake;
pub mod output;
mod samples;

pub use ardusub::{DVL_COMPID, DVL_SYSID, MavlinkEncoder};
pub use samples::{AttitudeSample, DvlSample, ImuSample, PressureSample, RawImuSample, TelemetrySample};
