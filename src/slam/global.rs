//! Absolute pose measurements of keyframes in the map frame (the overhead-image factors; any
//! georeferenced fix would do): unary factors. The paper trusts them; a repetitive marina or a
//! wrong map must not pull the estimate, so each is gated on its Mahalanobis distance from the
//! current estimate under the marginal covariance, measurements are kept only when enough of
//! them agree with each other through the odometry between them (as PCM does for loop
//! closures), and the factor carries a robust kernel.

use super::pcm::{CHI2_3DOF_99, maximum_clique};
use super::pose_graph::{NoiseModel, PoseGraph, RobustKernel, Values};
use crate::geometry::{Mat3, Pose2, Tangent};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GlobalFactorConfig {
    /// Added to the measurement's own covariance (sigmas: m, m, rad).
    pub sigma_floor: [f64; 3],
    /// Mahalanobis gate (chi-square, 3 degrees of freedom) against the current estimate.
    pub gate_chi2: f64,
    /// Measurements of the last this many keyframes are checked against each other.
    pub window_keyframes: usize,
    /// A measurement enters the graph once this many in the window agree (itself included).
    pub min_consistent: usize,
    /// Odometry uncertainty per keyframe between two measurements (sigmas), for their check.
    pub odometry_sigmas: [f64; 3],
    /// Largest heading disagreement with the estimate, degrees. The estimate's heading rests on
    /// the compass (about 1 deg): a measurement further off comes from a map that is turned.
    pub max_heading_disagreement_deg: f64,
    pub kernel: RobustKernel,
}

impl Default for GlobalFactorConfig {
    fn default() -> Self {
        Self {
            sigma_floor: [0.15, 0.15, 0.01],
            gate_chi2: CHI2_3DOF_99,
            window_keyframes: 20,
            min_consistent: 3,
            odometry_sigmas: [0.1, 0.1, 0.005],
            max_heading_disagreement_deg: 3.0,
            kernel: RobustKernel::Cauchy { k: 1.0 },
        }
    }
}

/// The pose of keyframe `key` in the map frame, measured, with its covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GlobalMeasurement {
    pub key: usize,
    pub pose: Pose2,
    pub covariance: Mat3,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct GlobalStats {
    pub received: u64,
    pub accepted: u64,
    /// Rejections by reason.
    pub rejected: BTreeMap<String, u64>,
}

/// The measurements on probation and those in the graph.
#[derive(Debug, Default)]
pub struct GlobalFactors {
    config: GlobalFactorConfig,
    window: Vec<(GlobalMeasurement, bool)>,
    pub accepted: Vec<GlobalMeasurement>,
    pub stats: GlobalStats,
}

impl GlobalFactors {
    pub fn new(config: GlobalFactorConfig) -> Self {
        Self { config, ..Self::default() }
    }

    fn reject(&mut self, why: &str) {
        *self.stats.rejected.entry(why.into()).or_default() += 1;
    }

    /// Gates `m`, checks it against the window, and adds to `graph` every measurement of the
    /// largest consistent set that is not in it yet. True when factors were added.
    pub fn insert(&mut self, m: GlobalMeasurement, graph: &mut PoseGraph, values: &Values) -> bool {
        let c = self.config;
        self.stats.received += 1;
        let floor = Mat3::from_diagonal(&Tangent::new(
            c.sigma_floor[0].powi(2),
            c.sigma_floor[1].powi(2),
            c.sigma_floor[2].powi(2),
        ));
        let m = GlobalMeasurement { covariance: m.covariance + floor, ..m };
        if m.key >= values.len() || !m.pose.is_finite() {
            self.reject("unknown keyframe");
            return false;
        }
        let Some(marginal) = graph.marginal_covariances(values, &[m.key]).ok().and_then(|mut v| v.pop()) else {
            self.reject("no marginal");
            return false;
        };
        let e = values.at(m.key).local(&m.pose);
        if e[2].abs() > c.max_heading_disagreement_deg.to_radians() {
            self.reject("heading disagrees");
            return false;
        }
        if mahalanobis2(&e, &(marginal + m.covariance)) > c.gate_chi2 {
            self.reject("outside the gate");
            return false;
        }
        // Measurements that leave the window unconfirmed were never consistent with enough others.
        let oldest = m.key.saturating_sub(c.window_keyframes);
        let expired = self.window.iter().filter(|(w, done)| w.key < oldest && !done).count();
        for _ in 0..expired {
            self.reject("inconsistent with the others");
        }
        self.window.retain(|(w, _)| w.key >= oldest);
        self.window.push((m, false));
        let n = self.window.len();
        let adj: Vec<Vec<bool>> = (0..n)
            .map(|i| (0..n).map(|j| i != j && self.consistent(&self.window[i].0, &self.window[j].0, values)).collect())
            .collect();
        let set = maximum_clique(&adj);
        if set.len() < c.min_consistent.max(1) {
            return false;
        }
        let mut added = false;
        for i in set {
            let (w, done) = &mut self.window[i];
            if *done {
                continue;
            }
            *done = true;
            if let Some(noise) = NoiseModel::from_covariance(&w.covariance) {
                graph.add_robust_prior(w.key, w.pose, noise, c.kernel);
                self.accepted.push(*w);
                self.stats.accepted += 1;
                added = true;
            }
        }
        added
    }

    /// Whether `b`, carried to `a`'s keyframe by the current estimate of the motion between
    /// them, agrees with `a`.
    fn consistent(&self, a: &GlobalMeasurement, b: &GlobalMeasurement, values: &Values) -> bool {
        let motion = values.at(a.key).between(&values.at(b.key));
        let e = b.pose.local(&a.pose.compose(&motion));
        let s = self.config.odometry_sigmas;
        let steps = a.key.abs_diff(b.key) as f64;
        let odometry = Mat3::from_diagonal(&Tangent::new(s[0] * s[0], s[1] * s[1], s[2] * s[2])) * steps;
        mahalanobis2(&e, &(a.covariance + b.covariance + odometry)) < self.config.gate_chi2
    }
}

fn mahalanobis2(e: &Tangent, cov: &Mat3) -> f64 {
    cov.try_inverse().map_or(f64::INFINITY, |inf| (e.transpose() * inf * e)[(0, 0)])
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain(n: usize) -> (PoseGraph, Values) {
        let mut g = PoseGraph::new();
        let mut v = Values::default();
        for k in 0..n {
            v.insert(k, Pose2::new(k as f64, 0.0, 0.0));
            if k == 0 {
                g.add_prior(0, Pose2::IDENTITY, NoiseModel::from_sigmas(1.0, 1.0, 0.02));
            } else {
                g.add_between(
                    k - 1,
                    k,
                    Pose2::new(1.0, 0.0, 0.0),
                    NoiseModel::from_sigmas(0.1, 0.1, 0.005),
                    RobustKernel::None,
                );
            }
        }
        (g, v)
    }

    fn m(key: usize, dx: f64) -> GlobalMeasurement {
        GlobalMeasurement {
            key,
            pose: Pose2::new(key as f64 + dx, 0.3, 0.0),
            covariance: Mat3::from_diagonal(&Tangent::new(0.04, 0.04, 1e-4)),
        }
    }

    #[test]
    fn a_consistently_wrong_set_never_beats_the_gate_and_lone_ones_expire() {
        let (mut g, v) = chain(40);
        let mut f = GlobalFactors::new(GlobalFactorConfig::default());
        // A map shifted by 10 m: every measurement agrees with the others, none with the estimate.
        for k in 0..10 {
            assert!(!f.insert(m(k, 10.0), &mut g, &v));
        }
        assert_eq!(f.stats.rejected.get("outside the gate"), Some(&10));
        // Scattered ones (a repetitive marina's wrong matches) never find two partners.
        for (k, dx) in [(12, 1.2), (13, -1.2), (14, 0.0)] {
            assert!(!f.insert(m(k, dx), &mut g, &v));
        }
        assert!(!f.insert(m(36, 0.0), &mut g, &v));
        assert_eq!(f.stats.rejected.get("inconsistent with the others"), Some(&3));
        assert_eq!(f.stats.accepted, 0);
    }

    #[test]
    fn agreeing_measurements_enter_once_enough_agree_and_a_far_one_is_gated() {
        let (mut g, v) = chain(10);
        let mut f = GlobalFactors::new(GlobalFactorConfig::default());
        assert!(!f.insert(m(2, 0.0), &mut g, &v));
        assert!(!f.insert(m(3, 0.05), &mut g, &v));
        assert!(f.insert(m(4, -0.05), &mut g, &v), "the third agreeing one lets all three in");
        assert_eq!(f.stats.accepted, 3);
        // Ten metres off: outside the gate of a keyframe known to about a metre.
        assert!(!f.insert(m(5, 10.0), &mut g, &v));
        assert_eq!(f.stats.rejected.get("outside the gate"), Some(&1));
        assert!(f.insert(m(7, 0.0), &mut g, &v), "a consistent one joins the accepted set at once");
        assert_eq!(f.stats.accepted, 4);
    }
}
