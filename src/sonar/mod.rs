//! The Oculus M750d imaging sonar: wire protocol, framing, the device's beam and range
//! geometry, and the polar image the algorithms work on.
#![warn(missing_docs)]

mod device;
mod framing;
mod image;
pub mod protocol;

pub use device::{M750D_DEVICE_ID, M750D_LF_FREQUENCY_HZ, SonarDevice, bearing_table, range_resolution};
pub use framing::{Framer, FramingError};
pub use image::{Fan, PolarImage};
