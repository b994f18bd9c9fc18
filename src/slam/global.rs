//! Absolute pose measurements of keyframes in the map frame (the overhead-image factors; any
//! georeferenced fix would do): unary factors. The paper trusts them; a repetitive marina or a
//! wrong map must not pull the estimate, so each is gated on its Mahalanobis distance from the
//! current estimate under the marginal covariance, measurements are kept only when enough of
//! them agree with each other through the odometry between them (as PCM does for loop
//! closures), and the factor carries a robust kernel.
//!
//! A measurement too weak to be used alone (the network's, from a few dozen returns, a fifth of
//! them over 1 m or 2 deg off within their own sigmas; the direct registration's from a sliver
//! of structure) is pooled: only the mean of two that agree enters.
//!
//! The gate trusts the estimate, so factors accepted wrongly (a pair one pier finger off that
//! happened to agree, or a few turned by 2-3 deg) move it and then shut the right ones out. The
//! right ones still agree with each other: once enough measurements outside the gate agree, and
//! accepted factors contradict them, the graph is asked without those factors (`Revision`).
//! Where the gate then lets the newcomers in, the contradicted factors are withdrawn; a wrong
//! map's measurements contradict no factor, only the estimate, and never get this far.

use super::pcm::{CHI2_3DOF_99, maximum_clique};
use super::pose_graph::{Factor, LmParams, NoiseModel, PoseGraph, RobustKernel, Values};
use crate::geometry::{Mat3, Point2, Pose2, Tangent};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Where the dive started in the map frame (NED from the map's georeference) and how well
/// that is known: the first keyframe's prior, so that the graph lives in the map frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InitialFix {
    /// North, east; None where the start is not known at all (the global matcher finds it).
    pub position: Option<Point2>,
    /// None: the compass's heading at the first keyframe (dead reckoning's).
    pub heading_rad: Option<f64>,
    /// Sigmas: m, m, rad.
    pub sigmas: [f64; 3],
}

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
    /// Accepted factors this many keyframes back may be withdrawn by a revision (0: no revisions).
    pub revision_keyframes: usize,
    /// Largest heading disagreement with the estimate, degrees. The estimate's heading rests on
    /// the compass (about 1 deg): a measurement further off comes from a map that is turned.
    pub max_heading_disagreement_deg: f64,
    /// Largest heading disagreement in sigmas of the estimate's own marginal heading, but never
    /// below `min_heading_gate_deg`. The estimate's heading (gyro and compass) is better known
    /// than a registration's: on the fly-throughs most wrong factors are 2-3 deg off in
    /// heading where the estimate is within a few tenths, and how far a registration turns the
    /// estimate tells wrong from right better than anything else it reports (docs/results.md).
    /// Against the marginal alone, not the measurement's sigma, which a wrong one understates.
    pub max_heading_marginal_sigmas: f64,
    pub min_heading_gate_deg: f64,
    /// Measurements stating a position sigma (the root of the position block's trace, before
    /// `sigma_floor`) above this, metres, are pooled: they enter only as the mean of `pool_size`
    /// that agree within `pool_keyframes` (infinite: none are). 0.3 m: what the network's
    /// registrations err by (its `sigma_floor`), so that all of those are pooled, and the direct
    /// registration's weakest.
    pub pool_above_sigma_m: f64,
    pub pool_size: usize,
    pub pool_keyframes: usize,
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
            revision_keyframes: 60,
            max_heading_disagreement_deg: 3.0,
            max_heading_marginal_sigmas: 3.0,
            min_heading_gate_deg: 1.0,
            pool_above_sigma_m: 0.3,
            pool_size: 2,
            pool_keyframes: 10,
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
    /// Accepted, then withdrawn by a revision.
    pub withdrawn: u64,
    /// Revisions tried, and those that held.
    pub revisions_tried: u64,
    pub revisions_held: u64,
    /// Rejections by reason.
    pub rejected: BTreeMap<String, u64>,
}

/// The measurements on probation and those in the graph.
#[derive(Debug, Default)]
pub struct GlobalFactors {
    config: GlobalFactorConfig,
    window: Vec<(GlobalMeasurement, bool)>,
    /// Pooled measurements not yet in a mean.
    pool: Vec<GlobalMeasurement>,
    /// Recent measurements the gate shut out.
    challengers: Vec<GlobalMeasurement>,
    /// A measurement joined the challengers since the last revision was looked for.
    challenged: bool,
    pub accepted: Vec<GlobalMeasurement>,
    pub stats: GlobalStats,
}

/// Accepted factors that agreeing measurements outside the gate contradict, and those
/// measurements: to be tried in a graph without the former.
#[derive(Debug, Clone, PartialEq)]
pub struct Revision {
    pub withdraw: Vec<GlobalMeasurement>,
    pub admit: Vec<GlobalMeasurement>,
}

impl GlobalFactors {
    pub fn new(config: GlobalFactorConfig) -> Self {
        Self { config, ..Self::default() }
    }

    fn reject(&mut self, why: &str) {
        *self.stats.rejected.entry(why.into()).or_default() += 1;
    }

    /// Gates `m`, checks it against the window, and adds to `graph` every measurement of the
    /// largest consistent set that is not in it yet. True when factors were added. One the gate
    /// shuts out joins the challengers (`proposed_revision`). A pooled one goes into the pool
    /// first, and what comes on from there is the mean of the pool's consistent set: already a
    /// consensus, it enters once inside the gate.
    pub fn insert(&mut self, m: GlobalMeasurement, graph: &mut PoseGraph, values: &Values) -> bool {
        let c = self.config;
        self.stats.received += 1;
        let pooled = position_sigma_m(&m.covariance) > c.pool_above_sigma_m;
        let m = GlobalMeasurement { covariance: m.covariance + variances(c.sigma_floor), ..m };
        if m.key >= values.len() || !m.pose.is_finite() {
            self.reject("unknown keyframe");
            return false;
        }
        let m = if pooled {
            match self.pool(m, values) {
                Some(mean) => mean,
                None => {
                    self.reject(IN_THE_POOL);
                    return false;
                }
            }
        } else {
            m
        };
        let oldest = m.key.saturating_sub(c.window_keyframes);
        if let Err(why) = self.gate(&m, graph, values) {
            self.reject(why);
            if why == OUTSIDE_THE_GATE || why == HEADING_DISAGREES {
                self.challengers.retain(|w| w.key >= oldest);
                self.challengers.push(m);
                self.challenged = true;
            }
            return false;
        }
        // Measurements that leave the window unconfirmed were never consistent with enough others.
        let expired = self.window.iter().filter(|(w, done)| w.key < oldest && !done).count();
        for _ in 0..expired {
            self.reject("inconsistent with the others");
        }
        self.window.retain(|(w, _)| w.key >= oldest);
        // A mean is a consensus already: it enters at once, and in the window it backs later ones.
        self.window.push((m, pooled));
        if pooled {
            return self.enter(m, graph);
        }
        let window: Vec<GlobalMeasurement> = self.window.iter().map(|(w, _)| *w).collect();
        let set = self.agreeing(&window, values);
        if set.len() < c.min_consistent.max(1) {
            return false;
        }
        let mut added = false;
        for i in set {
            if !std::mem::replace(&mut self.window[i].1, true) {
                added |= self.enter(window[i], graph);
            }
        }
        added
    }

    /// Adds the pooled `m` to the pool. When `pool_size` of the last `pool_keyframes` agree with
    /// it, they leave the pool as their mean at its keyframe.
    fn pool(&mut self, m: GlobalMeasurement, values: &Values) -> Option<GlobalMeasurement> {
        let c = self.config;
        self.pool.retain(|p| p.key + c.pool_keyframes >= m.key);
        self.pool.push(m);
        let set = self.agreeing(&self.pool, values);
        if set.len() < c.pool_size.max(1) || !set.contains(&(self.pool.len() - 1)) {
            return None;
        }
        let members: Vec<GlobalMeasurement> = set.iter().map(|&i| self.pool[i]).collect();
        self.pool.retain(|p| !members.contains(p));
        pooled_mean(&members, values, c.odometry_sigmas)
    }

    /// The largest set of `ms` that agree pairwise (`consistent`), as indices.
    fn agreeing(&self, ms: &[GlobalMeasurement], values: &Values) -> Vec<usize> {
        let adj: Vec<Vec<bool>> = (0..ms.len())
            .map(|i| (0..ms.len()).map(|j| i != j && self.consistent(&ms[i], &ms[j], values)).collect())
            .collect();
        maximum_clique(&adj)
    }

    /// `m` as a robust prior in `graph` and among the accepted; false for a covariance that is
    /// no covariance.
    fn enter(&mut self, m: GlobalMeasurement, graph: &mut PoseGraph) -> bool {
        let Some(noise) = NoiseModel::from_covariance(&m.covariance) else { return false };
        graph.add_robust_prior(m.key, m.pose, noise, self.config.kernel);
        self.accepted.push(m);
        self.stats.accepted += 1;
        true
    }

    /// Whether the current estimate admits `m`: its heading near the estimate's (in degrees, then
    /// in the marginal's heading sigmas), its pose within the Mahalanobis gate under the
    /// estimate's marginal covariance.
    fn gate(&self, m: &GlobalMeasurement, graph: &mut PoseGraph, values: &Values) -> Result<(), &'static str> {
        let c = self.config;
        let e = values.at(m.key).local(&m.pose);
        if e[2].abs() > c.max_heading_disagreement_deg.to_radians() {
            return Err(HEADING_DISAGREES);
        }
        // Only then the marginal: it costs a factorisation.
        let marginal =
            graph.marginal_covariances(values, &[m.key]).ok().and_then(|mut v| v.pop()).ok_or("no marginal")?;
        let heading_bound = c.max_heading_marginal_sigmas * marginal[(2, 2)].max(0.0).sqrt();
        if e[2].abs() > heading_bound.max(c.min_heading_gate_deg.to_radians()) {
            return Err(HEADING_DISAGREES);
        }
        if mahalanobis2(&e, &(marginal + m.covariance)) > c.gate_chi2 {
            return Err(OUTSIDE_THE_GATE);
        }
        Ok(())
    }

    /// After a measurement was shut out: when enough of those shut out agree with each other,
    /// and outnumber the accepted factors of the last `revision_keyframes` that contradict
    /// (disagree with most of) them, those factors and these measurements.
    pub fn proposed_revision(&mut self, values: &Values) -> Option<Revision> {
        if !std::mem::take(&mut self.challenged) || self.config.revision_keyframes == 0 {
            return None;
        }
        let set = self.agreeing(&self.challengers, values);
        if set.len() < self.config.min_consistent.max(1) {
            return None;
        }
        let admit: Vec<GlobalMeasurement> = set.iter().map(|&i| self.challengers[i]).collect();
        let newest = admit.iter().map(|m| m.key).max()?;
        let withdraw: Vec<GlobalMeasurement> = self
            .accepted
            .iter()
            .filter(|a| a.key + self.config.revision_keyframes >= newest)
            .filter(|a| 2 * admit.iter().filter(|m| !self.consistent(a, m, values)).count() > admit.len())
            .copied()
            .collect();
        (!withdraw.is_empty() && withdraw.len() < admit.len()).then_some(Revision { withdraw, admit })
    }

    /// Optimises `graph` without the factors `revision` would withdraw. Where the gate then
    /// admits enough of the newcomers, they enter, the others stay out, and true; else the
    /// graph and `values` are put back as they were.
    pub fn revise(
        &mut self,
        revision: &Revision,
        graph: &mut PoseGraph,
        values: &mut Values,
        params: &LmParams,
    ) -> bool {
        let c = self.config;
        self.stats.revisions_tried += 1;
        let kernel = c.kernel;
        let removed = graph.remove_where(|f| {
            revision
                .withdraw
                .iter()
                .any(|m| matches!(f, Factor::Prior(p) if p.key == m.key && p.prior == m.pose && p.kernel == kernel))
        });
        let trial = graph.optimize(values, params).ok().map(|(trial, _)| {
            let admitted: Vec<GlobalMeasurement> =
                revision.admit.iter().filter(|m| self.gate(m, graph, &trial).is_ok()).copied().collect();
            (trial, admitted)
        });
        let Some((trial, admitted)) = trial.filter(|(_, admitted)| admitted.len() >= c.min_consistent.max(1)) else {
            for f in removed {
                graph.add(f);
            }
            return false;
        };
        *values = trial;
        self.stats.revisions_held += 1;
        self.stats.withdrawn += revision.withdraw.len() as u64;
        self.accepted.retain(|a| !revision.withdraw.contains(a));
        self.window.retain(|(w, _)| !revision.withdraw.contains(w));
        self.challengers.retain(|m| !admitted.contains(m));
        for m in admitted {
            self.enter(m, graph);
        }
        true
    }

    /// Takes every accepted factor out of `graph` and forgets the measurements on probation: a
    /// relocalisation found the estimate they were gated against wrong. Returns how many.
    pub fn withdraw_all(&mut self, graph: &mut PoseGraph) -> usize {
        let kernel = self.config.kernel;
        let accepted = std::mem::take(&mut self.accepted);
        graph.remove_where(|f| {
            accepted
                .iter()
                .any(|m| matches!(f, Factor::Prior(p) if p.key == m.key && p.prior == m.pose && p.kernel == kernel))
        });
        self.window.clear();
        self.pool.clear();
        self.challengers.clear();
        self.challenged = false;
        self.stats.withdrawn += accepted.len() as u64;
        accepted.len()
    }

    /// Whether `b`, carried to `a`'s keyframe by the current estimate of the motion between
    /// them, agrees with `a`.
    fn consistent(&self, a: &GlobalMeasurement, b: &GlobalMeasurement, values: &Values) -> bool {
        let motion = values.at(a.key).between(&values.at(b.key));
        let e = b.pose.local(&a.pose.compose(&motion));
        let odometry = variances(self.config.odometry_sigmas) * a.key.abs_diff(b.key) as f64;
        mahalanobis2(&e, &(a.covariance + b.covariance + odometry)) < self.config.gate_chi2
    }
}

/// The information-weighted mean of `ms` at the keyframe of the newest, each carried there by
/// the estimate's motion (its uncertainty that of `odometry_sigmas` per keyframe). Its
/// covariance takes them as independent, which is optimistic where neighbouring keyframes share
/// a mistake (the network's means on the fly-throughs: docs/results.md).
fn pooled_mean(ms: &[GlobalMeasurement], values: &Values, odometry_sigmas: [f64; 3]) -> Option<GlobalMeasurement> {
    let newest = *ms.iter().max_by_key(|m| m.key)?;
    let step = variances(odometry_sigmas);
    let (mut information, mut weighted) = (Mat3::zeros(), Tangent::zeros());
    for p in ms {
        let motion = values.at(p.key).between(&values.at(newest.key));
        let carry = motion.inverse().adjoint();
        let covariance = carry * p.covariance * carry.transpose() + step * p.key.abs_diff(newest.key) as f64;
        let lambda = covariance.try_inverse()?;
        weighted += lambda * newest.pose.local(&p.pose.compose(&motion));
        information += lambda;
    }
    let covariance = information.try_inverse()?;
    Some(GlobalMeasurement { pose: newest.pose.retract(&(covariance * weighted)), covariance, ..newest })
}

/// The position sigma a measurement states: the root of its position block's trace, metres (what
/// `pool_above_sigma_m` is compared with and `overhead_factors.csv` reports).
pub fn position_sigma_m(covariance: &Mat3) -> f64 {
    (covariance[(0, 0)] + covariance[(1, 1)]).sqrt()
}

/// The diagonal covariance of independent `sigmas` (m, m, rad).
fn variances(sigmas: [f64; 3]) -> Mat3 {
    Mat3::from_diagonal(&Tangent::new(sigmas[0].powi(2), sigmas[1].powi(2), sigmas[2].powi(2)))
}

const OUTSIDE_THE_GATE: &str = "outside the gate";
const HEADING_DISAGREES: &str = "heading disagrees";
const IN_THE_POOL: &str = "pooled, no mean yet";

fn mahalanobis2(e: &Tangent, cov: &Mat3) -> f64 {
    cov.try_inverse().map_or(f64::INFINITY, |inf| (e.transpose() * inf * e)[(0, 0)])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slam::pose_graph::PriorFactor;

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
    fn pooled_ones_enter_only_as_the_mean_of_two_that_agree() {
        let (mut g, v) = chain(20);
        let mut f = GlobalFactors::new(GlobalFactorConfig::default());
        // Weak registrations: half a metre each (over `pool_above_sigma_m`), 0.4 m apart.
        let weak = |k: usize, dx: f64| GlobalMeasurement {
            covariance: Mat3::from_diagonal(&Tangent::new(0.25, 0.25, 1e-3)),
            ..m(k, dx)
        };
        assert!(!f.insert(weak(3, 0.2), &mut g, &v), "alone it waits");
        assert_eq!(f.stats.rejected.get(IN_THE_POOL), Some(&1));
        assert!(f.insert(weak(5, -0.2), &mut g, &v), "the second that agrees brings their mean in");
        assert_eq!(f.accepted.len(), 1);
        let mean = f.accepted[0];
        assert_eq!(mean.key, 5);
        assert!((mean.pose.x - 5.0).abs() < 0.05 && (mean.pose.y - 0.3).abs() < 1e-6, "{:?}", mean.pose);
        assert!(mean.covariance[(0, 0)] < 0.6 * weak(5, 0.0).covariance[(0, 0)], "{}", mean.covariance);
        // The pool is spent: a third waits again; one 3 m off agrees with none; one more than
        // `pool_keyframes` later finds the third gone.
        assert!(!f.insert(weak(8, 0.0), &mut g, &v));
        assert!(!f.insert(weak(9, 3.0), &mut g, &v));
        assert!(!f.insert(weak(19, 0.0), &mut g, &v));
        assert_eq!((f.stats.accepted, f.stats.rejected.get(IN_THE_POOL)), (1, Some(&4)));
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
        assert_eq!(f.proposed_revision(&v), None, "they contradict the estimate, no factor");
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

    #[test]
    fn a_heading_turned_beyond_the_estimates_own_sigmas_is_shut_out_and_a_loose_estimate_admits_it() {
        let turned = |key: usize, deg: f64| GlobalMeasurement {
            pose: Pose2::new(key as f64, 0.3, deg.to_radians()),
            ..m(key, 0.0)
        };
        // The chain's heading: 0.02 rad at the first keyframe, odometry 0.005 rad per keyframe.
        let (mut g, v) = chain(10);
        let mut f = GlobalFactors::new(GlobalFactorConfig::default());
        let marginal = g.marginal_covariances(&v, &[4]).unwrap()[0];
        let sigma_deg = marginal[(2, 2)].sqrt().to_degrees();
        assert!((1.0..1.5).contains(&sigma_deg), "{sigma_deg}");
        // 2.5 deg is within the Mahalanobis gate (its own sigma is 0.6 deg, the floor's 0.6 deg),
        // and within the fixed 3 deg, but beyond three of the estimate's heading sigmas only
        // where that sigma is below 0.83 deg.
        assert!(!f.insert(turned(4, 2.5), &mut g, &v));
        assert_eq!(f.stats.rejected.get(HEADING_DISAGREES), None, "a loose estimate admits it");
        // Tied down in heading, the estimate shuts the same measurement out, and a small turn is
        // held against the floor of 1 deg, not against the tighter three sigmas.
        g.add_prior(4, v.at(4), NoiseModel::from_sigmas(1.0, 1.0, 0.002));
        assert!(!f.insert(turned(5, 2.5), &mut g, &v));
        assert_eq!(f.stats.rejected.get(HEADING_DISAGREES), Some(&1));
        // At keyframe 5 three sigmas are 0.92 deg: 0.95 deg passes on the floor.
        assert!(!f.insert(turned(5, 0.95), &mut g, &v));
        assert_eq!(f.stats.rejected.get(HEADING_DISAGREES), Some(&1), "within the 1 deg floor");
    }

    fn optimized(g: &mut PoseGraph, v: &Values) -> Values {
        g.optimize(v, &LmParams::default()).unwrap().0
    }

    fn priors_at(g: &PoseGraph, dx: f64) -> usize {
        g.factors
            .iter()
            .filter(|f| matches!(f, Factor::Prior(p) if p.key > 0 && (p.prior.x - p.key as f64 - dx).abs() < 1e-9))
            .count()
    }

    #[test]
    fn a_wrong_set_that_shut_out_the_right_ones_is_withdrawn_once_they_outnumber_it() {
        let (mut g, mut v) = chain(40);
        let mut f = GlobalFactors::new(GlobalFactorConfig::default());
        // Early on, the estimate known to a metre: three that agree, 1.8 m off, get in.
        for k in 2..5 {
            f.insert(m(k, 1.8), &mut g, &v);
        }
        assert_eq!(f.stats.accepted, 3);
        v = optimized(&mut g, &v);
        // The right ones are now outside the gate; three of them do not yet outnumber the three.
        for k in 6..9 {
            assert!(!f.insert(m(k, 0.0), &mut g, &v));
        }
        assert_eq!(f.proposed_revision(&v), None);
        assert!(!f.insert(m(9, 0.0), &mut g, &v));
        let revision = f.proposed_revision(&v).expect("four against three");
        assert_eq!(revision.withdraw.iter().map(|w| w.key).collect::<Vec<_>>(), [2, 3, 4]);
        assert!(f.revise(&revision, &mut g, &mut v, &LmParams::default()));
        assert_eq!((f.stats.withdrawn, f.stats.revisions_held), (3, 1));
        assert_eq!(f.accepted.iter().map(|a| a.key).collect::<Vec<_>>(), [6, 7, 8, 9]);
        assert_eq!((priors_at(&g, 1.8), priors_at(&g, 0.0)), (0, 4));
        v = optimized(&mut g, &v);
        assert!((v.at(20).x - 20.0).abs() < 0.1, "{:?}", v.at(20));
    }

    #[test]
    fn right_factors_outnumbering_a_wrong_set_stay_and_a_failed_revision_changes_nothing() {
        let (mut g, mut v) = chain(40);
        let mut f = GlobalFactors::new(GlobalFactorConfig::default());
        for k in 2..7 {
            f.insert(m(k, 0.0), &mut g, &v);
        }
        v = optimized(&mut g, &v);
        for k in 8..13 {
            assert!(!f.insert(m(k, 1.8), &mut g, &v));
        }
        assert_eq!(f.proposed_revision(&v), None, "five against five");
        // A revision the gate then refuses (a tight initial prior holds the estimate where the
        // right ones had it) puts everything back.
        let (mut g2, mut v2) = chain(40);
        g2.factors[0] = Factor::Prior(PriorFactor {
            key: 0,
            prior: Pose2::IDENTITY,
            noise: NoiseModel::from_sigmas(0.1, 0.1, 0.01),
            kernel: RobustKernel::None,
        });
        let mut f2 = GlobalFactors::new(GlobalFactorConfig::default());
        for k in 2..5 {
            f2.insert(m(k, 0.0), &mut g2, &v2);
        }
        v2 = optimized(&mut g2, &v2);
        let (before, n) = (v2.clone(), g2.factors.len());
        let revision = Revision { withdraw: f2.accepted.clone(), admit: (8..12).map(|k| m(k, 1.8)).collect() };
        assert!(!f2.revise(&revision, &mut g2, &mut v2, &LmParams::default()));
        assert_eq!((v2, g2.factors.len(), f2.accepted.len(), f2.stats.withdrawn), (before, n, 3, 0));
    }

    #[test]
    fn right_ones_shut_out_by_the_heading_gate_challenge_too() {
        let (mut g, mut v) = chain(40);
        let mut f = GlobalFactors::new(GlobalFactorConfig::default());
        let turned = |k: usize, deg: f64| GlobalMeasurement {
            pose: Pose2 { yaw: deg.to_radians(), ..m(k, 0.0).pose },
            ..m(k, 0.0)
        };
        for k in 2..5 {
            f.insert(turned(k, 2.9), &mut g, &v);
        }
        assert_eq!(f.stats.accepted, 3, "2.9 deg: inside the heading gate of an estimate known to 1 deg");
        v = optimized(&mut g, &v);
        // The estimate now turned by them, the right ones disagree by more than 3 deg.
        for k in 6..10 {
            assert!(!f.insert(turned(k, -2.5), &mut g, &v));
        }
        assert_eq!(f.stats.rejected.get("heading disagrees"), Some(&4));
        let revision = f.proposed_revision(&v).expect("four against three");
        assert!(f.revise(&revision, &mut g, &mut v, &LmParams::default()));
        assert_eq!(f.accepted.iter().map(|a| a.key).collect::<Vec<_>>(), [6, 7, 8, 9]);
    }
}
