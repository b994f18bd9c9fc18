//! Dead reckoning: DVL body displacements rotated by the AHRS heading, integrated between
//! reports, with the DVL's lever arm removed. Heading comes from the attitude stream
//! (interpolated to the middle of each DVL interval). Duplicated, out-of-order and
//! non-finite samples are counted and dropped. A report whose interval covers a gap bridges
//! it; a dropout (time between reports that no report covers, as when the DVL loses bottom
//! lock) is bridged at the body velocity held across it, turned with the AHRS heading.

use crate::geometry::{Point2, Pose2, wrap_angle};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DeadReckoningConfig {
    /// DVL position in the vehicle frame (FRD), metres.
    pub dvl_x_m: f64,
    pub dvl_y_m: f64,
    /// A report covering more than this many seconds is a gap (still integrated, and counted);
    /// uncovered time longer than this between reports is a dropout.
    pub max_interval_s: f64,
    /// Dropouts up to this long are bridged at the held body velocity (and the pose is
    /// extrapolated so while one lasts); a longer one is left unbridged: the vehicle may have
    /// stopped.
    pub bridge_limit_s: f64,
    /// The held velocity is the reports' velocity smoothed over about this many seconds (one
    /// report carries the DVL's full noise, which a long dropout would integrate).
    pub held_velocity_smoothing_s: f64,
}

impl Default for DeadReckoningConfig {
    fn default() -> Self {
        Self { dvl_x_m: -0.1, dvl_y_m: 0.0, max_interval_s: 1.0, bridge_limit_s: 30.0, held_velocity_smoothing_s: 1.0 }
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
    /// Dropouts bridged at the held velocity, and their total length.
    pub dropouts_bridged: u64,
    pub bridged_s: f64,
    /// Dropouts longer than `bridge_limit_s`, left unbridged.
    pub dropouts_unbridged: u64,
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
    /// Body velocity (FRD, lever arm removed) of the recent reports, smoothed.
    held_body_velocity: Option<Point2>,
    /// The last report's interval: what a report usually covers.
    last_interval_s: Option<f64>,
    /// Each dropout bridged: when it ended and how long it was.
    dropouts: Vec<(f64, f64)>,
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
            held_body_velocity: None,
            last_interval_s: None,
            dropouts: Vec::new(),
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
        let Some((_, rate)) = self.heading_at(t - dt / 2.0) else { return };
        // The DVL head moves with the vehicle plus the lever arm's rotation: remove the latter.
        let body = Point2::new(delta[0] + rate * self.config.dvl_y_m * dt, delta[1] - rate * self.config.dvl_x_m * dt);
        let velocity = body.scale(1.0 / dt);
        // A report covering a gap (the DVL lost lock and the extension sent nothing) holds the
        // velocity at its end over the whole gap: the gap is a dropout like any other, bridged
        // at the mean of the velocities before and after it, and the report covers only its
        // usual interval.
        let (dt, body) = match self.last_interval_s.filter(|&usual| dt > self.config.max_interval_s && usual < dt) {
            Some(usual) => (usual, velocity.scale(usual)),
            None => (dt, body),
        };
        self.bridge_dropout(t - dt, velocity);
        self.hold_velocity(dt, velocity);
        self.last_interval_s = Some(dt);
        let Some((yaw, _)) = self.heading_at(t - dt / 2.0) else { return };
        let end_yaw = self.heading_at(t).map_or(yaw, |h| h.0);
        self.advance(t, dt, body.rotate(yaw), end_yaw);
    }

    /// Exponential smoothing of the body velocity over `held_velocity_smoothing_s`.
    fn hold_velocity(&mut self, dt: f64, v: Point2) {
        let a = dt / (dt + self.config.held_velocity_smoothing_s.max(0.0));
        self.held_body_velocity = Some(self.held_body_velocity.map_or(v, |h| h + (v - h).scale(a)));
    }

    /// Time between the last report and `start` that no report covers: a dropout. Bridged at
    /// the mean of the body velocities before and after it, turned with the heading.
    fn bridge_dropout(&mut self, start: f64, velocity_after: Point2) {
        let (Some(last), Some(before)) = (self.last_dvl_t, self.held_body_velocity) else { return };
        let gap = start - last;
        if gap <= self.config.max_interval_s {
            return;
        }
        self.stats.gaps += 1;
        self.stats.longest_gap_s = self.stats.longest_gap_s.max(gap);
        if gap > self.config.bridge_limit_s {
            self.stats.dropouts_unbridged += 1;
            return;
        }
        self.stats.dropouts_bridged += 1;
        self.stats.bridged_s += gap;
        self.dropouts.push((start, gap));
        let v = (before + velocity_after).scale(0.5);
        let step = self.drift(last, start, v);
        let yaw = self.heading_at(start).map_or(self.pose.yaw, |h| h.0);
        self.pose = Pose2::new(self.pose.x + step.x, self.pose.y + step.y, yaw);
        self.history.push((start, self.pose));
    }

    /// NED displacement from `from` to `to` at body velocity `v`, turned with the heading in
    /// steps of 0.2 s (at most 1000 of them, whatever `bridge_limit_s` is configured to).
    fn drift(&self, from: f64, to: f64, v: Point2) -> Point2 {
        let n = ((to - from) / 0.2).ceil().clamp(1.0, 1000.0);
        let h = (to - from) / n;
        (0..n as usize).fold(Point2::default(), |acc, i| {
            let yaw = self.heading_at(from + (i as f64 + 0.5) * h).map_or(self.pose.yaw, |x| x.0);
            acc + v.scale(h).rotate(yaw)
        })
    }

    /// One velocity report already in NED (VISION_SPEED_ESTIMATE), held over the `dt` seconds
    /// ending at `t`.
    pub fn add_velocity_ned(&mut self, t: f64, dt: f64, velocity: [f64; 2]) {
        if !self.admit(t, dt, velocity) {
            return;
        }
        let Some((yaw, _)) = self.heading_at(t) else { return };
        let body = Point2::new(velocity[0], velocity[1]).rotate(-yaw);
        self.bridge_dropout(t - dt, body);
        self.hold_velocity(dt, body);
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

    /// The dropouts bridged (when each ended, how long it was), oldest first.
    pub fn dropouts(&self) -> &[(f64, f64)] {
        &self.dropouts
    }

    /// Seconds of dropout bridged or extrapolated up to `t`, in all: the time the pose rests on
    /// a held velocity instead of measurements.
    pub fn bridged_s_at(&self, t: f64) -> f64 {
        let ongoing = self.last_dvl_t.map_or(0.0, |last| t - last);
        let ongoing = if ongoing > self.config.max_interval_s { ongoing.min(self.config.bridge_limit_s) } else { 0.0 };
        self.stats.bridged_s + ongoing
    }

    pub fn config(&self) -> &DeadReckoningConfig {
        &self.config
    }

    pub fn pose(&self) -> Pose2 {
        self.pose
    }

    /// Whether both the DVL and the AHRS have reported past `t`: the pose at `t` is then
    /// interpolated, and nothing that arrives later changes it.
    pub fn covers(&self, t: f64) -> bool {
        self.history.last().is_some_and(|h| h.0 >= t) && self.attitude.last().is_some_and(|a| a.0 >= t)
    }

    /// The time of the newest DVL or AHRS sample.
    pub fn newest_sample(&self) -> Option<f64> {
        let dvl = self.history.last().map(|h| h.0);
        let ahrs = self.attitude.last().map(|a| a.0);
        dvl.into_iter().chain(ahrs).reduce(f64::max)
    }

    /// The dead-reckoned pose at `t`: interpolated between reports; after the last one,
    /// extrapolated at its velocity with the current heading (up to `bridge_limit_s`, then held).
    /// `None` before the first report.
    pub fn pose_at(&self, t: f64) -> Option<Pose2> {
        let i = self.history.partition_point(|h| h.0 < t);
        if self.history.is_empty() {
            return None;
        }
        if i == self.history.len() {
            let (last, p) = *self.history.last()?;
            let yaw = self.heading_at(t).map_or(p.yaw, |h| h.0);
            let ahead = (t - last).min(self.config.bridge_limit_s);
            let step = match self.held_body_velocity {
                Some(v) if ahead > 0.0 => self.drift(last, last + ahead, v),
                _ => Point2::default(),
            };
            return Some(Pose2::new(p.x + step.x, p.y + step.y, yaw));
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
        let mut dr = DeadReckoning::new(DeadReckoningConfig { dvl_x_m: -0.5, dvl_y_m: 0.0, ..Default::default() });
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
        let mut dr = DeadReckoning::new(DeadReckoningConfig { dvl_x_m: arm, dvl_y_m: 0.0, ..Default::default() });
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

    #[test]
    fn a_dropout_is_bridged_at_the_held_velocity_and_extrapolated_while_it_lasts() {
        let config = DeadReckoningConfig { dvl_x_m: 0.0, bridge_limit_s: 10.0, ..Default::default() };
        let mut dr = DeadReckoning::new(config);
        // Heading east, turning to south-east at 0.05 rad/s from t = 10 s.
        let yaw = |t: f64| std::f64::consts::FRAC_PI_2 + 0.05 * (t - 10.0).max(0.0);
        for i in 0..=300 {
            let t = i as f64 * 0.1;
            dr.add_attitude(t, yaw(t), if t > 10.0 { 0.05 } else { 0.0 });
        }
        let report = |dr: &mut DeadReckoning, t: f64| dr.add_dvl(t, 0.2, [0.1, 0.0]);
        for i in 1..=40 {
            report(&mut dr, i as f64 * 0.2);
        }
        // Silent from 8 s to 14 s: while silent, the pose goes on at 0.5 m/s, turning.
        let during = dr.pose_at(11.0).unwrap();
        assert!(during.translation().distance(Point2::new(-0.0125, 5.5)) < 0.005, "{during:?}");
        assert!((dr.bridged_s_at(11.0) - 3.0).abs() < 1e-9);
        for i in 71..=100 {
            report(&mut dr, i as f64 * 0.2);
        }
        // The truth: 0.5 m/s along the heading throughout.
        let n = 2000;
        let truth = (0..n).fold(Point2::default(), |acc, i| {
            let t = 20.0 * (i as f64 + 0.5) / n as f64;
            acc + Point2::new(0.5 * 20.0 / n as f64, 0.0).rotate(yaw(t))
        });
        assert!(dr.pose().translation().distance(truth) < 0.01, "{:?} vs {truth:?}", dr.pose());
        assert_eq!((dr.stats.dropouts_bridged, dr.stats.dropouts_unbridged), (1, 0));
        assert!((dr.stats.bridged_s - 6.0).abs() < 1e-9, "{:?}", dr.stats);
        // A dropout longer than the limit is not guessed across.
        let before = dr.pose();
        report(&mut dr, 60.0);
        assert_eq!(dr.stats.dropouts_unbridged, 1);
        assert!(dr.pose().translation().distance(before.translation()) < 0.11);
    }

    proptest::proptest! {
        /// Whatever arrives (gaps of any length, bad intervals, NaN, time going back), the pose
        /// stays finite and every query answers.
        #[test]
        fn any_report_sequence_keeps_the_pose_finite(
            reports in proptest::collection::vec(
                (0.0..100.0f64, -1.0..2.0f64, -5.0..5.0f64, -5.0..5.0f64, proptest::bool::weighted(0.05)), 1..60),
            limit in 0.0..1e6f64,
        ) {
            let config = DeadReckoningConfig { bridge_limit_s: limit, ..Default::default() };
            let mut dr = DeadReckoning::new(config);
            let mut t = 0.0;
            for (i, (gap, dt, fwd, stbd, nan)) in reports.into_iter().enumerate() {
                t += gap;
                dr.add_attitude(t, 0.1 * i as f64, if nan { f64::NAN } else { 0.01 });
                dr.add_dvl(t, dt, [if nan { f64::NAN } else { fwd }, stbd]);
                let p = dr.pose_at(t + gap).unwrap_or(Pose2::IDENTITY);
                proptest::prop_assert!(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite(), "{p:?}");
                proptest::prop_assert!(dr.bridged_s_at(t + gap).is_finite());
            }
        }
    }
}
