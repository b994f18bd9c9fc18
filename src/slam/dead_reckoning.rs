//! Dead reckoning: DVL body displacements rotated by the AHRS heading, integrated between
//! reports, with the DVL's lever arm removed. Heading comes from the attitude stream
//! (interpolated to the middle of each DVL interval). Duplicated, out-of-order and
//! non-finite samples are counted and dropped; gaps are bridged by the next report, whose
//! interval covers them.

use crate::geometry::{Point2, Pose2, wrap_angle};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeadReckoningConfig {
    /// DVL position in the vehicle frame (FRD), metres.
    pub dvl_x_m: f64,
    pub dvl_y_m: f64,
    /// A report covering more than this many seconds is a gap (still integrated, and counted).
    pub max_interval_s: f64,
}

impl Default for DeadReckoningConfig {
    fn default() -> Self {
        Self { dvl_x_m: -0.1, dvl_y_m: 0.0, max_interval_s: 1.0 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct DeadReckoningStats {
    pub dvl_samples: u64,
    pub attitude_samples: u64,
    pub rejected_out_of_order: u64,
    pub rejected_non_finite: u64,
    pub gaps: u64,
    pub longest_gap_s: f64,
}

/// The integrator. Time is the companion's monotonic clock, seconds.
#[derive(Debug, Clone)]
pub struct DeadReckoning {
    config: DeadReckoningConfig,
    /// Recent (t, yaw, yaw rate) from the AHRS.
    attitude: Vec<(f64, f64, f64)>,
    /// (t, pose) after each DVL report, in time order.
    history: Vec<(f64, Pose2)>,
    pose: Pose2,
    last_dvl_t: Option<f64>,
    pub stats: DeadReckoningStats,
}

impl DeadReckoning {
    pub fn new(config: DeadReckoningConfig) -> Self {
        Self {
            config,
            attitude: Vec::new(),
            history: Vec::new(),
            pose: Pose2::IDENTITY,
            last_dvl_t: None,
            stats: Default::default(),
        }
    }

    pub fn add_attitude(&mut self, t: f64, yaw: f64, yaw_rate: f64) {
        if !(t.is_finite() && yaw.is_finite() && yaw_rate.is_finite()) {
            self.stats.rejected_non_finite += 1;
            return;
        }
        if self.attitude.last().is_some_and(|a| t <= a.0) {
            self.stats.rejected_out_of_order += 1;
            return;
        }
        self.stats.attitude_samples += 1;
        self.attitude.push((t, yaw, yaw_rate));
        if self.history.is_empty() {
            self.pose = Pose2::new(0.0, 0.0, yaw);
        }
        // Keep a few seconds: enough to interpolate any DVL interval.
        if self.attitude.len() > 512 {
            self.attitude.drain(..256);
        }
    }

    /// Heading and yaw rate at `t`, interpolated (or held at the ends).
    fn heading_at(&self, t: f64) -> Option<(f64, f64)> {
        let i = self.attitude.partition_point(|a| a.0 < t);
        if i == 0 {
            return self.attitude.first().map(|a| (a.1, a.2));
        }
        if i == self.attitude.len() {
            return self.attitude.last().map(|a| (a.1, a.2));
        }
        let (a, b) = (self.attitude[i - 1], self.attitude[i]);
        let u = (t - a.0) / (b.0 - a.0);
        Some((wrap_angle(a.1 + u * wrap_angle(b.1 - a.1)), a.2 + u * (b.2 - a.2)))
    }

    /// One DVL report: body displacement (forward, starboard) over `dt` seconds ending at `t`.
    pub fn add_dvl(&mut self, t: f64, dt: f64, delta: [f64; 2]) {
        if !self.admit(t, dt, delta) {
            return;
        }
        let Some((yaw, rate)) = self.heading_at(t - dt / 2.0) else { return };
        // The DVL head moves with the vehicle plus the lever arm's rotation: remove the latter.
        let body = Point2::new(delta[0] + rate * self.config.dvl_y_m * dt, delta[1] - rate * self.config.dvl_x_m * dt);
        let end_yaw = self.heading_at(t).map_or(yaw, |h| h.0);
        self.advance(t, dt, body.rotate(yaw), end_yaw);
    }

    /// One velocity report already in NED (VISION_SPEED_ESTIMATE), held over the `dt` seconds
    /// ending at `t`.
    pub fn add_velocity_ned(&mut self, t: f64, dt: f64, velocity: [f64; 2]) {
        if !self.admit(t, dt, velocity) {
            return;
        }
        let Some((yaw, _)) = self.heading_at(t) else { return };
        self.advance(t, dt, Point2::new(velocity[0] * dt, velocity[1] * dt), yaw);
    }

    /// Whether a report is usable: finite, a positive interval, after the last one.
    fn admit(&mut self, t: f64, dt: f64, values: [f64; 2]) -> bool {
        if !(t.is_finite() && dt.is_finite() && dt > 0.0 && values.iter().all(|v| v.is_finite())) {
            self.stats.rejected_non_finite += 1;
            return false;
        }
        if self.last_dvl_t.is_some_and(|last| t <= last) {
            self.stats.rejected_out_of_order += 1;
            return false;
        }
        true
    }

    /// Moves the pose by `step` (NED) over the report ending at `t`.
    fn advance(&mut self, t: f64, dt: f64, step: Point2, end_yaw: f64) {
        self.stats.dvl_samples += 1;
        if dt > self.config.max_interval_s {
            self.stats.gaps += 1;
            self.stats.longest_gap_s = self.stats.longest_gap_s.max(dt);
        }
        self.pose = Pose2::new(self.pose.x + step.x, self.pose.y + step.y, end_yaw);
        self.last_dvl_t = Some(t);
        self.history.push((t, self.pose));
    }

    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// The dead-reckoned pose at `t`: interpolated between reports, extrapolated from the last
    /// one with the current heading. `None` before the first report.
    pub fn pose_at(&self, t: f64) -> Option<Pose2> {
        let i = self.history.partition_point(|h| h.0 < t);
        if self.history.is_empty() {
            return None;
        }
        if i == self.history.len() {
            let (_, p) = *self.history.last()?;
            let yaw = self.heading_at(t).map_or(p.yaw, |h| h.0);
            return Some(Pose2::new(p.x, p.y, yaw));
        }
        if i == 0 {
            return Some(self.history[0].1);
        }
        let ((ta, a), (tb, b)) = (self.history[i - 1], self.history[i]);
        let u = (t - ta) / (tb - ta);
        let yaw = self.heading_at(t).map_or(a.yaw, |h| h.0);
        Some(Pose2::new(a.x + u * (b.x - a.x), a.y + u * (b.y - a.y), yaw))
    }

    /// Forgets history older than `t` (the driver no longer asks for it).
    pub fn forget_before(&mut self, t: f64) {
        let i = self.history.partition_point(|h| h.0 < t);
        if i > 1 {
            self.history.drain(..i - 1);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_line_with_lever_arm_and_bad_samples() {
        let mut dr = DeadReckoning::new(DeadReckoningConfig { dvl_x_m: -0.5, dvl_y_m: 0.0, max_interval_s: 1.0 });
        for i in 0..=100 {
            dr.add_attitude(i as f64 * 0.1, std::f64::consts::FRAC_PI_2, 0.0);
        }
        for i in 1..=50 {
            let t = i as f64 * 0.2;
            dr.add_dvl(t, 0.2, [0.1, 0.0]);
            dr.add_dvl(t, 0.2, [0.1, 0.0]); // duplicate
        }
        dr.add_dvl(11.0, 0.2, [f64::NAN, 0.0]);
        let p = dr.pose();
        // 50 reports of 0.1 m forward while heading east.
        assert!((p.y - 5.0).abs() < 1e-9 && p.x.abs() < 1e-9, "{p:?}");
        assert_eq!(dr.stats.rejected_out_of_order, 50);
        assert_eq!(dr.stats.rejected_non_finite, 1);
        let mid = dr.pose_at(5.1).unwrap();
        assert!((mid.y - 2.55).abs() < 1e-9);
    }

    #[test]
    fn turning_in_place_with_a_lever_arm_does_not_translate() {
        let arm = -0.5;
        let mut dr = DeadReckoning::new(DeadReckoningConfig { dvl_x_m: arm, dvl_y_m: 0.0, max_interval_s: 1.0 });
        let r = 0.5;
        for i in 0..=200 {
            let t = i as f64 * 0.05;
            dr.add_attitude(t, wrap_angle(r * t), r);
        }
        for i in 1..=40 {
            // A DVL behind the centre sees sideways motion when the vehicle spins.
            dr.add_dvl(i as f64 * 0.2, 0.2, [0.0, r * arm * 0.2]);
        }
        assert!(dr.pose().translation().norm() < 1e-9, "{:?}", dr.pose());
    }
}
