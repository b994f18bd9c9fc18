//! Planar geometry in the project's one convention.
//!
//! The world frame is NED seen from above: `x` north, `y` east, yaw clockwise from north
//! (rotation about the down axis). The body frame is FRD: `x` forward, `y` starboard. Because
//! both are right-handed about "down", ordinary 2-D rotation formulas apply unchanged.

mod polygon;
mod se2;

pub use polygon::{Circle, Polygon, RayCrossing, Segment, Shape};
pub use se2::{Mat3, Point2, Pose2, Tangent, right_jacobian, right_jacobian_inverse, wrap_angle};
