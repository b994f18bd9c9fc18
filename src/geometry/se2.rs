//! SE(2) poses and 2-D points.

use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// Wraps an angle to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI { w - 2.0 * PI } else { w }
}

/// A point or vector in the plane, metres.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(from = "[f64; 2]", into = "[f64; 2]")]
pub struct Point2 {
    pub x: f64,
    pub y: f64,
}

impl From<[f64; 2]> for Point2 {
    fn from(p: [f64; 2]) -> Self {
        Self { x: p[0], y: p[1] }
    }
}

impl From<Point2> for [f64; 2] {
    fn from(p: Point2) -> Self {
        [p.x, p.y]
    }
}

impl std::ops::Add for Point2 {
    type Output = Point2;
    fn add(self, o: Point2) -> Point2 {
        Point2::new(self.x + o.x, self.y + o.y)
    }
}

impl std::ops::Sub for Point2 {
    type Output = Point2;
    fn sub(self, o: Point2) -> Point2 {
        Point2::new(self.x - o.x, self.y - o.y)
    }
}

impl Point2 {
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    pub fn scale(self, s: f64) -> Point2 {
        Point2::new(self.x * s, self.y * s)
    }
    pub fn dot(self, o: Point2) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// z component of the 3-D cross product.
    pub fn cross(self, o: Point2) -> f64 {
        self.x * o.y - self.y * o.x
    }
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    pub fn distance(self, o: Point2) -> f64 {
        (self - o).norm()
    }
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
    /// Rotates by `angle` (radians, clockwise seen from above in NED, i.e. x towards y).
    pub fn rotate(self, angle: f64) -> Point2 {
        let (s, c) = angle.sin_cos();
        Point2::new(c * self.x - s * self.y, s * self.x + c * self.y)
    }
}

/// A planar pose: position and heading. As a transform it maps points from the child frame
/// (e.g. body) into the parent frame (e.g. world): `p_parent = R(yaw) p_child + t`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub yaw: f64,
}

impl Pose2 {
    pub const IDENTITY: Pose2 = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };

    pub fn new(x: f64, y: f64, yaw: f64) -> Self {
        Self { x, y, yaw: wrap_angle(yaw) }
    }
    pub fn translation(&self) -> Point2 {
        Point2::new(self.x, self.y)
    }
    /// `self * other`: the pose of `other`'s child frame in `self`'s parent frame.
    pub fn compose(&self, other: &Pose2) -> Pose2 {
        let t = other.translation().rotate(self.yaw);
        Pose2::new(self.x + t.x, self.y + t.y, self.yaw + other.yaw)
    }
    pub fn inverse(&self) -> Pose2 {
        let t = self.translation().rotate(-self.yaw);
        Pose2::new(-t.x, -t.y, -self.yaw)
    }
    /// `self^-1 * other`: `other` expressed in `self`'s frame.
    pub fn between(&self, other: &Pose2) -> Pose2 {
        self.inverse().compose(other)
    }
    pub fn transform_point(&self, p: Point2) -> Point2 {
        p.rotate(self.yaw) + self.translation()
    }
    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.yaw.is_finite()
    }
}

/// The SE(2) tangent space, ordered (x, y, theta) as in GTSAM and g2o: translation first.
pub type Tangent = nalgebra::Vector3<f64>;
/// A 3 x 3 matrix on the tangent space (Jacobians, information, covariance).
pub type Mat3 = nalgebra::Matrix3<f64>;

/// `sin(t)/t` and `(1 - cos(t))/t`, with series near 0.
fn sinc_terms(t: f64) -> (f64, f64) {
    if t.abs() < 1e-5 { (1.0 - t * t / 6.0, t / 2.0 - t * t * t / 24.0) } else { (t.sin() / t, (1.0 - t.cos()) / t) }
}

impl Pose2 {
    /// The group exponential: the pose reached by moving along `v` for unit time.
    pub fn exp(v: &Tangent) -> Pose2 {
        let (a, b) = sinc_terms(v[2]);
        Pose2::new(a * v[0] - b * v[1], b * v[0] + a * v[1], v[2])
    }

    /// The group logarithm, inverse of [`Pose2::exp`] for yaw in (-pi, pi].
    pub fn log(&self) -> Tangent {
        let t = self.yaw;
        let (a, b) = sinc_terms(t);
        let d = a * a + b * b;
        Tangent::new((a * self.x + b * self.y) / d, (-b * self.x + a * self.y) / d, t)
    }

    /// Maps tangent vectors at the child frame to the parent frame: `self Exp(v) = Exp(Ad v) self`.
    pub fn adjoint(&self) -> Mat3 {
        let (s, c) = self.yaw.sin_cos();
        Mat3::new(c, -s, self.y, s, c, -self.x, 0.0, 0.0, 1.0)
    }

    /// Right perturbation: `self * Exp(delta)`.
    pub fn retract(&self, delta: &Tangent) -> Pose2 {
        self.compose(&Pose2::exp(delta))
    }

    /// `Log(self^-1 * other)`: the tangent vector that takes `self` to `other`.
    pub fn local(&self, other: &Pose2) -> Tangent {
        self.between(other).log()
    }
}

/// The right Jacobian of SE(2) at `v`: `Exp(v + d) ~ Exp(v) Exp(Jr(v) d)`.
pub fn right_jacobian(v: &Tangent) -> Mat3 {
    let (r1, r2, t) = (v[0], v[1], v[2]);
    if t.abs() < 1e-5 {
        return Mat3::new(1.0, t / 2.0, -r2 / 2.0, -t / 2.0, 1.0, r1 / 2.0, 0.0, 0.0, 1.0);
    }
    let (s, c) = t.sin_cos();
    Mat3::new(
        s / t,
        (1.0 - c) / t,
        (t * r1 - r2 + r2 * c - r1 * s) / (t * t),
        (c - 1.0) / t,
        s / t,
        (r1 + t * r2 - r1 * c - r2 * s) / (t * t),
        0.0,
        0.0,
        1.0,
    )
}

/// The inverse of [`right_jacobian`].
pub fn right_jacobian_inverse(v: &Tangent) -> Mat3 {
    right_jacobian(v).try_inverse().unwrap_or_else(Mat3::identity)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_with_inverse_is_identity() {
        let a = Pose2::new(3.0, -2.0, 2.5);
        let i = a.compose(&a.inverse());
        assert!(i.x.abs() < 1e-12 && i.y.abs() < 1e-12 && i.yaw.abs() < 1e-12);
    }

    #[test]
    fn heading_east_moves_forward_to_east() {
        let p = Pose2::new(0.0, 0.0, PI / 2.0);
        let q = p.transform_point(Point2::new(1.0, 0.0));
        assert!((q.x).abs() < 1e-12 && (q.y - 1.0).abs() < 1e-12);
    }

    #[test]
    fn wrap_angle_range() {
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.5) - 0.5).abs() < 1e-15);
    }
}
