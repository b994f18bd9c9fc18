//! The stream of position estimates to EKF3 and its gate. Each candidate is the SLAM pose (last
//! keyframe moved by dead reckoning) in the EKF's NED frame. What goes out is never NaN. The
//! correction is how far the candidate lies from the last estimate moved by dead reckoning; one
//! the stated covariance explains (within `gate_sigmas`) goes out as is, a larger one is a
//! deliberate jump: beyond the reset distance it goes out at once with `reset_counter`
//! incremented (EKF3 then jumps to it), below it is held back and sent as a reset only if it
//! persists for a second (a transient is not worth a jump).

use super::config::OutputConfig;
use crate::autopilot::output::PositionEstimate;
use crate::geometry::{Mat3, Pose2};
use serde::Serialize;

#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct EstimateStats {
    pub sent: u64,
    pub resets: u64,
    pub held_non_finite: u64,
    pub held_jumps: u64,
}

/// What the gate knows about the vehicle at one instant.
#[derive(Debug, Clone, Copy)]
pub struct Candidate {
    /// Companion monotonic seconds: the estimate's time stamp.
    pub t: f64,
    /// SLAM estimate in the EKF frame (north, east, yaw).
    pub pose: Pose2,
    /// Dead reckoning at the same instant (its own frame): predicts motion between estimates.
    pub dead_reckoning: Pose2,
    pub covariance: Mat3,
    pub depth: f64,
    pub roll: f64,
    pub pitch: f64,
}

/// Longest a correction is held back before it is sent as a reset.
const HOLD_LIMIT_S: f64 = 1.0;

pub struct EstimateStream {
    config: OutputConfig,
    last: Option<Candidate>,
    /// When the gate started holding back a correction it could not explain.
    held_since: Option<f64>,
    reset_counter: u8,
    pub stats: EstimateStats,
}

impl EstimateStream {
    pub fn new(config: OutputConfig) -> Self {
        Self { config, last: None, held_since: None, reset_counter: 0, stats: EstimateStats::default() }
    }

    /// The estimate to send for `c`, or `None` when it is held back.
    pub fn next(&mut self, c: Candidate) -> Option<PositionEstimate> {
        let finite = [c.pose.x, c.pose.y, c.pose.yaw, c.depth, c.roll, c.pitch].iter().all(|v| v.is_finite())
            && c.covariance.iter().all(|v| v.is_finite());
        if !finite {
            self.stats.held_non_finite += 1;
            return None;
        }
        if let Some(last) = self.last {
            let dt = c.t - last.t;
            if dt <= 0.0 {
                // EKF3 needs increasing time stamps.
                return None;
            }
            let predicted = last.pose.compose(&last.dead_reckoning.between(&c.dead_reckoning));
            let jump = (c.pose.translation() - predicted.translation()).norm();
            let sigma = (c.covariance[(0, 0)] + c.covariance[(1, 1)]).max(0.0).sqrt();
            let unexplained = jump > self.config.gate_sigmas * sigma;
            // A small correction that persists for a second is real: send it as a reset.
            let persistent = self.held_since.is_some_and(|h| c.t - h >= HOLD_LIMIT_S);
            if jump > self.config.reset_distance_m || (unexplained && persistent) {
                self.reset_counter = self.reset_counter.wrapping_add(1);
                self.stats.resets += 1;
            } else if unexplained {
                self.held_since.get_or_insert(c.t);
                self.stats.held_jumps += 1;
                return None;
            }
        }
        self.held_since = None;
        self.last = Some(c);
        self.stats.sent += 1;
        Some(PositionEstimate {
            time_usec: (c.t * 1e6).round() as u64,
            north: c.pose.x,
            east: c.pose.y,
            depth: c.depth,
            roll: c.roll,
            pitch: c.pitch,
            yaw: c.pose.yaw,
            planar_covariance: c.covariance,
            depth_variance: 0.05f64.powi(2),
            attitude_variance: 1f64.to_radians().powi(2),
            reset_counter: self.reset_counter,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cand(t: f64, x: f64, dr_x: f64) -> Candidate {
        Candidate {
            t,
            pose: Pose2::new(x, 0.0, 0.0),
            dead_reckoning: Pose2::new(dr_x, 0.0, 0.0),
            covariance: Mat3::identity() * 0.01,
            depth: 2.0,
            roll: 0.0,
            pitch: 0.0,
        }
    }

    #[test]
    fn smooth_motion_passes_without_resets() {
        let mut s = EstimateStream::new(OutputConfig::default());
        for k in 0..50 {
            let e = s.next(cand(k as f64 * 0.1, k as f64 * 0.05, k as f64 * 0.05)).unwrap();
            assert_eq!(e.reset_counter, 0);
        }
        assert_eq!(s.stats.sent, 50);
    }

    #[test]
    fn a_loop_closure_jump_is_a_reset_and_a_small_fast_one_is_held() {
        let mut s = EstimateStream::new(OutputConfig::default());
        s.next(cand(0.0, 0.0, 0.0)).unwrap();
        // 3 m correction, dead reckoning did not move: deliberate jump.
        assert_eq!(s.next(cand(0.1, 3.0, 0.0)).unwrap().reset_counter, 1);
        // 0.6 m, beyond 3 sigma (0.42 m) but below the reset distance: held.
        assert!(s.next(cand(0.2, 3.6, 0.0)).is_none());
        assert_eq!(s.stats.held_jumps, 1);
        // NaN never goes out.
        assert!(s.next(cand(0.3, f64::NAN, 0.0)).is_none());
        assert_eq!(s.stats.held_non_finite, 1);
        assert!(s.next(cand(0.3, 3.01, 0.0)).is_some());
        // A 0.6 m correction that stays is sent as a reset after a second.
        let held: Vec<_> = (4..20).map(|k| s.next(cand(k as f64 * 0.1, 3.61, 0.0))).collect();
        assert!(held[..9].iter().all(Option::is_none));
        assert_eq!(held[10].unwrap().reset_counter, 2);
    }
}
