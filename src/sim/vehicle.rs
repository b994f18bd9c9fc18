//! A BlueROV2-like kinematic vehicle at fixed depth following waypoints with line-of-sight
//! guidance, a turn-rate limit with first-order yaw dynamics, and an acceleration limit, so
//! turns are rounded the way a real ROV's are.

use super::trajectory::Trajectory;
use crate::geometry::{Point2, Pose2, wrap_angle};

/// Manoeuvring limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleLimits {
    pub max_yaw_rate: f64,
    pub yaw_time_constant_s: f64,
    pub max_acceleration: f64,
    pub lookahead_m: f64,
    pub acceptance_m: f64,
}

impl Default for VehicleLimits {
    fn default() -> Self {
        Self {
            max_yaw_rate: 20f64.to_radians(),
            yaw_time_constant_s: 0.6,
            max_acceleration: 0.15,
            lookahead_m: 3.0,
            acceptance_m: 1.5,
        }
    }
}

/// The true state at one instant, in the world's local frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VehicleState {
    pub t: f64,
    pub pose: Pose2,
    pub depth: f64,
    /// Body-frame velocity: surge (forward) and sway (starboard), m/s.
    pub surge: f64,
    pub sway: f64,
    /// Down velocity, m/s: 0 in the simulator's missions, which hold their depth; SITL's vehicle
    /// dives and bobs.
    pub heave: f64,
    pub yaw_rate: f64,
    /// Body-frame acceleration (forward, starboard), m/s^2, for the IMU.
    pub accel: Point2,
}

pub struct Vehicle {
    route: Vec<Point2>,
    target: usize,
    speed: f64,
    limits: VehicleLimits,
    pub state: VehicleState,
    finished: bool,
}

impl Vehicle {
    pub fn new(trajectory: &Trajectory, limits: VehicleLimits) -> Self {
        let route = trajectory.route();
        let d = route[1] - route[0];
        let pose = Pose2::new(route[0].x, route[0].y, d.y.atan2(d.x));
        Self {
            route,
            target: 1,
            speed: trajectory.speed_mps,
            limits,
            state: VehicleState { pose, depth: trajectory.depth_m, ..Default::default() },
            finished: false,
        }
    }

    pub fn finished(&self) -> bool {
        self.finished
    }

    /// Advances the state by `dt` seconds.
    pub fn step(&mut self, dt: f64) {
        let s = &mut self.state;
        let p = s.pose.translation();
        let (a, b) = (self.route[self.target - 1], self.route[self.target]);
        let seg = b - a;
        let len = seg.norm().max(1e-9);
        let along = (p - a).dot(seg) / len;
        let last = self.target + 1 == self.route.len();
        if p.distance(b) < self.limits.acceptance_m || (!last && along > len) {
            if last {
                self.finished = true;
            } else {
                self.target += 1;
            }
        }
        let cross = seg.cross(p - a) / len;
        let course = seg.y.atan2(seg.x) + (-cross / self.limits.lookahead_m).atan();
        let err = wrap_angle(course - s.pose.yaw);
        let r_cmd = (0.8 * err).clamp(-self.limits.max_yaw_rate, self.limits.max_yaw_rate);
        s.yaw_rate += (r_cmd - s.yaw_rate) * (dt / self.limits.yaw_time_constant_s).min(1.0);
        // Slow down for sharp heading errors, as a pilot or autopilot would.
        let u_cmd = if self.finished { 0.0 } else { self.speed * err.cos().max(0.25).powi(2) };
        let du = ((u_cmd - s.surge) / 2.0).clamp(-self.limits.max_acceleration, self.limits.max_acceleration);
        let old = (s.surge, s.sway);
        s.surge += du * dt;
        // A little skid in turns.
        s.sway = -0.08 * s.surge * s.yaw_rate / self.limits.max_yaw_rate;
        s.accel =
            Point2::new((s.surge - old.0) / dt - s.sway * s.yaw_rate, (s.sway - old.1) / dt + s.surge * s.yaw_rate);
        let v = Point2::new(s.surge, s.sway).rotate(s.pose.yaw);
        s.pose = Pose2::new(s.pose.x + v.x * dt, s.pose.y + v.y * dt, s.pose.yaw + s.yaw_rate * dt);
        s.t += dt;
    }
}
