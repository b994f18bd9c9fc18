//! The SLAM driver: the one stateful object. For every ping it asks dead reckoning where the
//! vehicle is; at a keyframe it detects (CFAR), projects, matches the new keyframe against the
//! previous ones (SSM), adds the factors, optimises, then looks for loop closures (NSSM) and
//! keeps the pairwise-consistent ones (PCM), as in the paper.

use super::cfar::{Cfar, CfarConfig};
use super::compass::Heading;
use super::dead_reckoning::{DeadReckoning, DeadReckoningConfig};
use super::global::{GlobalFactorConfig, GlobalFactors, GlobalMeasurement, InitialFix};
use super::icp::{ConsensusGrid, GuessSearch, Icp, IcpConfig, IcpResult, ScanTarget};
use super::pcm::{CHI2_3DOF_99, LoopCandidate, maximum_consistent_set};
use super::pose_graph::{
    BiasBetweenFactor, BiasKey, BiasPriorFactor, Factor, GyroYawFactor, HeadingFactor, LmParams, NoiseModel, PoseGraph,
    RobustKernel, Values,
};
use super::projection::{ProjectionConfig, Projector, voxel_downsample};
use crate::clock::StageClock;
use crate::geometry::{Mat3, Point2, Pose2, Tangent, wrap_angle};
use crate::sonar::{Fan, PolarImage};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashSet};

/// The odometry's yaw sigma where the turn goes through the gyro's bias instead (radians):
/// the between factor then carries the translation alone.
const UNINFORMATIVE_YAW_SIGMA: f64 = 1.0;

/// Longest a keyframe takes the compass heading from a sample this far away (seconds): ATTITUDE
/// comes at 10-25 Hz, and a longer gap is the compass not being known.
const MAX_COMPASS_HOLD_S: f64 = 1.0;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeyframeConfig {
    pub translation_m: f64,
    pub rotation_deg: f64,
    pub min_interval_s: f64,
    /// A keyframe's cloud gathers the detections of this many pings (the keyframe's and the
    /// ones before it), placed by dead reckoning: one ping sees too little of a sparse harbour.
    pub aggregate_pings: usize,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        Self { translation_m: 2.0, rotation_deg: 30.0, min_interval_s: 1.0, aggregate_pings: 10 }
    }
}

/// What a scan match must pass to become a factor: how far it may move the prediction it
/// started from, and how much of the source it must explain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchGates {
    pub max_translation_m: f64,
    pub max_rotation_deg: f64,
    /// Share of source points with a target point within the overlap distance.
    pub min_overlap: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SsmConfig {
    pub enable: bool,
    pub target_frames: usize,
    pub min_points: usize,
    pub search: GuessSearch,
    /// Largest disagreement with dead reckoning accepted.
    pub max_translation_m: f64,
    pub max_rotation_deg: f64,
    /// Share of source points with a target point within the overlap distance.
    pub min_overlap: f64,
    /// Added to the scan match's own covariance (sigmas).
    pub sigmas: [f64; 3],
    pub kernel: RobustKernel,
}

impl SsmConfig {
    pub fn gates(&self) -> MatchGates {
        MatchGates {
            max_translation_m: self.max_translation_m,
            max_rotation_deg: self.max_rotation_deg,
            min_overlap: self.min_overlap,
        }
    }
}

impl Default for SsmConfig {
    fn default() -> Self {
        Self {
            enable: true,
            target_frames: 3,
            min_points: 30,
            search: GuessSearch::default(),
            max_translation_m: 0.35,
            max_rotation_deg: 3.0,
            min_overlap: 0.5,
            sigmas: [0.1, 0.1, 0.005],
            kernel: RobustKernel::Huber { k: 1.345 },
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NssmConfig {
    pub enable: bool,
    /// Loop closures only to keyframes at least this many keyframes older.
    pub min_separation: usize,
    pub source_frames: usize,
    /// Keyframes on each side of the candidate that form the target.
    pub target_neighbours: usize,
    /// Candidates: keyframes whose sonar fan centre lies within this distance of ours.
    pub fan_distance_m: f64,
    pub min_points: usize,
    pub search: GuessSearch,
    pub max_translation_m: f64,
    pub max_rotation_deg: f64,
    pub min_overlap: f64,
    /// PCM window (in source keyframes) and the smallest consistent set accepted.
    pub pcm_window: usize,
    pub min_pcm: usize,
    /// Added to the ICP covariance so that no loop closure is overconfident.
    pub sigma_floor: [f64; 3],
    /// Loop closures that PCM let through can still be wrong: a robust kernel limits them.
    pub kernel: RobustKernel,
    /// ICP runs from perturbed starts whose spread is added to a loop closure's covariance.
    pub icp_restarts: usize,
}

impl NssmConfig {
    pub fn gates(&self) -> MatchGates {
        MatchGates {
            max_translation_m: self.max_translation_m,
            max_rotation_deg: self.max_rotation_deg,
            min_overlap: self.min_overlap,
        }
    }
}

impl Default for NssmConfig {
    fn default() -> Self {
        Self {
            enable: true,
            min_separation: 10,
            source_frames: 5,
            target_neighbours: 2,
            fan_distance_m: 12.0,
            min_points: 50,
            search: GuessSearch {
                half_width_m: 3.0,
                half_angle_deg: 12.0,
                translation_steps: 13,
                rotation_steps: 9,
                ..GuessSearch::default()
            },
            max_translation_m: 1.5,
            max_rotation_deg: 5.0,
            min_overlap: 0.65,
            pcm_window: 5,
            min_pcm: 3,
            sigma_floor: [0.1, 0.1, 0.01],
            kernel: RobustKernel::Cauchy { k: 1.0 },
            icp_restarts: 8,
        }
    }
}

/// Every SLAM parameter; serialised as the effective configuration of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SlamConfig {
    pub cfar: CfarConfig,
    pub projection: ProjectionConfig,
    pub dead_reckoning: DeadReckoningConfig,
    /// Which heading dead reckoning turns the DVL with.
    pub heading: super::compass::HeadingConfig,
    pub keyframe: KeyframeConfig,
    pub icp: IcpConfig,
    pub ssm: SsmConfig,
    pub nssm: NssmConfig,
    pub noise: NoiseConfig,
    pub optimizer: LmParams,
    /// Absolute factors in the map frame (the overhead-image factors).
    pub global_factors: GlobalFactorConfig,
    /// Registration to the overhead map (used when a map is given).
    pub overhead: crate::overhead::OverheadConfig,
    /// Localisation in the map by the global matcher where the fix is missing or loose, and
    /// the way back when lost (used when a map is given).
    pub localisation: super::localise::config::LocalisationConfig,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    pub prior_sigmas: [f64; 3],
    /// Dead-reckoning factor between consecutive keyframes (sigmas: m, m, rad). What dead
    /// reckoning really errs by over a 2 m step: about 0.1 m from the DVL's noise. Its turn
    /// errs by about 0.1 deg with the integrated gyro (0.0014 rad RMS on the fly-throughs,
    /// `benches/odometry_error.py`); with a gyro bias in the graph (below) the turn goes through
    /// it, a `GyroYawFactor` of this yaw sigma. 0.004 rad, about three times that RMS: on the
    /// fly-throughs 0.002 and 0.006 rad gave 0.407 and 0.413 m of map-frame error in
    /// val-marina against 0.392 m (docs/results.md, 2026-12-18), a spread as wide as the
    /// choice's margin. Without a gyro bias it must be looser (0.01 rad), or the gyro's drift
    /// is held against the compass. Twice as loose in position, the overhead-image factors
    /// could not carry a correction back along the track (`benches/fly_through_table.py` with
    /// `[noise]` overrides).
    pub odometry_sigmas: [f64; 3],
    /// The AHRS heading at each keyframe as a factor, degrees (0: none). With a heading bias
    /// (below) this is only its fast, white part; without one it must be wider than the
    /// compass's own sigma, since successive keyframes then share its slow error.
    pub heading_sigma_deg: f64,
    /// The compass's slow error (magnetic disturbances, soft iron, a wrong declination) as a
    /// first-order Gauss-Markov bias in the graph: stationary sigma, degrees (0: no bias), and
    /// correlation time, seconds. The initial fix and the overhead-image factors calibrate it,
    /// so the heading between structures holds to them rather than to the compass.
    pub heading_bias_sigma_deg: f64,
    pub heading_bias_correlation_s: f64,
    /// The gyro's bias about the vertical as a first-order Gauss-Markov bias in the graph, which
    /// the turns between keyframes go through: stationary sigma, deg/s (0: none, the turn is the
    /// odometry's yaw), and correlation time, seconds. A gyro calibrated at boot keeps a bias of
    /// about a hundredth of a degree per second that wanders over minutes (SITL's raw gyro
    /// turned 0.8 deg from the truth in 92 s): 0.01 deg/s with 600 s. With it the hybrid's
    /// relative yaw error on the val-marina fly-throughs is 0.468 deg (0.673 without it), below
    /// the baseline's 0.531 deg (which has the bias too). At 0.05 deg/s the bias took up the
    /// simulator's compass error (1 deg, 120 s) as drift.
    pub gyro_bias_sigma_deg_s: f64,
    pub gyro_bias_correlation_s: f64,
    /// Velocity uncertainty while dead reckoning holds the velocity across a DVL dropout, m/s:
    /// widens the odometry (and the scan-match gate) by this times the seconds bridged.
    pub dropout_velocity_sigma_mps: f64,
}

impl NoiseConfig {
    /// Position sigma added by `bridged_s` seconds on a held velocity.
    pub fn dropout_sigma_m(&self, bridged_s: f64) -> f64 {
        self.dropout_velocity_sigma_mps * bridged_s.max(0.0)
    }
}

impl Default for NoiseConfig {
    fn default() -> Self {
        Self {
            prior_sigmas: [0.1, 0.1, 0.01],
            odometry_sigmas: [0.1, 0.1, 0.004],
            heading_sigma_deg: 0.5,
            heading_bias_sigma_deg: 1.5,
            heading_bias_correlation_s: 200.0,
            gyro_bias_sigma_deg_s: 0.01,
            gyro_bias_correlation_s: 600.0,
            dropout_velocity_sigma_mps: 0.1,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Keyframe {
    pub time: f64,
    pub dead_reckoning: Pose2,
    /// Dead reckoning's bridged dropout seconds so far (`DeadReckoning::bridged_s_at`).
    pub bridged_s: f64,
    /// Detections in the vehicle frame.
    pub points: Vec<Point2>,
    /// The field of view of the keyframe's ping.
    pub fan: Fan,
    /// Its compass heading bias and its gyro bias in `Values::biases`, where the graph models them.
    pub heading_bias: Option<BiasKey>,
    pub gyro_bias: Option<BiasKey>,
}

/// A factor the driver added between keyframes, for reports and pictures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Link {
    Odometry { from: usize, to: usize },
    Ssm { from: usize, to: usize },
    Loop { from: usize, to: usize },
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct SlamStats {
    pub pings: u64,
    pub pings_without_dead_reckoning: u64,
    pub keyframes: u64,
    pub ssm_accepted: u64,
    pub ssm_rejected: BTreeMap<String, u64>,
    pub nssm_candidates: u64,
    pub nssm_rejected: BTreeMap<String, u64>,
    pub loops_accepted: u64,
    pub loops_rejected_by_pcm: u64,
    pub optimizer_failures: u64,
    /// Seconds spent per stage, from the injected clock.
    pub seconds: BTreeMap<String, f64>,
}

pub struct Slam {
    config: SlamConfig,
    cfar: Cfar,
    projector: Projector,
    icp: Icp,
    dead_reckoning: DeadReckoning,
    keyframes: Vec<Keyframe>,
    /// Recent pings' detections (vehicle frame) with their dead-reckoned poses.
    recent: std::collections::VecDeque<(Pose2, Vec<Point2>)>,
    graph: PoseGraph,
    values: Values,
    window: Vec<(LoopCandidate, bool)>,
    inserted: HashSet<(usize, usize)>,
    links: Vec<Link>,
    stats: SlamStats,
    clock: Box<dyn StageClock>,
    initial_fix: Option<InitialFix>,
    /// The first keyframe's prior (the initial fix, or the local frame's gauge), until a
    /// localisation takes its place.
    origin_prior: Option<Pose2>,
    /// The global matcher's answers the graph is anchored on ([`Slam::anchor`]).
    anchors: Vec<GlobalMeasurement>,
    /// Whether the graph lives in the map frame: from a fix with a position, or anchored.
    anchored: bool,
    /// Absolute measurements waiting for the next keyframe (where they enter the graph).
    queued_global: Vec<GlobalMeasurement>,
    global: GlobalFactors,
    /// Recent (t, absolute heading): the heading factors' measurements, apart from the heading
    /// dead reckoning turns with.
    compass: Vec<(f64, f64)>,
}

fn noise(s: &[f64; 3]) -> NoiseModel {
    NoiseModel::from_sigmas(s[0], s[1], s[2])
}

impl Slam {
    pub fn new(config: SlamConfig, clock: Box<dyn StageClock>) -> Self {
        Self {
            cfar: Cfar::new(config.cfar),
            projector: Projector::new(config.projection),
            icp: Icp::new(config.icp),
            dead_reckoning: DeadReckoning::new(config.dead_reckoning),
            keyframes: Vec::new(),
            recent: std::collections::VecDeque::new(),
            graph: PoseGraph::new(),
            values: Values::default(),
            window: Vec::new(),
            inserted: HashSet::new(),
            links: Vec::new(),
            stats: SlamStats::default(),
            clock,
            initial_fix: None,
            origin_prior: None,
            anchors: Vec::new(),
            anchored: false,
            queued_global: Vec::new(),
            global: GlobalFactors::new(config.global_factors),
            compass: Vec::new(),
            config,
        }
    }

    fn timed<T>(&mut self, stage: &str, f: impl FnOnce(&mut Self) -> T) -> T {
        let t0 = self.clock.now_s();
        let out = f(self);
        let dt = self.clock.now_s() - t0;
        *self.stats.seconds.entry(stage.to_string()).or_default() += dt;
        out
    }

    pub fn config(&self) -> &SlamConfig {
        &self.config
    }

    /// The keyframes so far, in order; their optimised poses are [`Slam::values`]'.
    pub fn keyframes(&self) -> &[Keyframe] {
        &self.keyframes
    }

    /// The graph's current estimate: the keyframes' poses and the biases.
    pub fn values(&self) -> &Values {
        &self.values
    }

    /// The factors added between keyframes, for reports and pictures.
    pub fn links(&self) -> &[Link] {
        &self.links
    }

    pub fn stats(&self) -> &SlamStats {
        &self.stats
    }

    /// The absolute (overhead-image) factors: received, accepted, withdrawn.
    pub fn global(&self) -> &GlobalFactors {
        &self.global
    }

    pub fn dead_reckoning(&self) -> &DeadReckoning {
        &self.dead_reckoning
    }

    /// A NED velocity held over `dt` seconds ending at `t` (VISION_SPEED_ESTIMATE).
    pub fn add_velocity_ned(&mut self, t: f64, dt: f64, ned: [f64; 2]) {
        self.dead_reckoning.add_velocity_ned(t, dt, ned);
    }

    /// Anchors the graph in the map frame at the dive's start (before the first keyframe); a fix
    /// without a position leaves it in dead reckoning's frame until [`Slam::anchor`].
    pub fn set_initial_fix(&mut self, fix: InitialFix) {
        self.anchored = fix.position.is_some();
        self.initial_fix = Some(fix);
    }

    pub fn initial_fix(&self) -> Option<&InitialFix> {
        self.initial_fix.as_ref()
    }

    /// Whether the graph lives in a map frame: an initial fix with a position was given, or the
    /// global matcher anchored it.
    pub fn is_anchored(&self) -> bool {
        self.anchored
    }

    /// Where dead reckoning's origin lies in the graph's frame.
    pub fn origin(&self) -> Point2 {
        self.initial_fix.and_then(|f| f.position).unwrap_or_default()
    }

    /// Anchors the graph in the map frame on `m` (keyframe `m.key`'s pose there, from the global
    /// matcher): every pose is moved by the same rigid motion to agree with it, `m` enters as a
    /// prior, and the graph is optimised. With `relocalise` the first keyframe's prior, earlier
    /// anchors and every accepted absolute factor leave the graph first: they put the estimate
    /// where `m` says it is not. A first keyframe's prior that was only the local frame's gauge
    /// (no position was known) always leaves.
    pub fn anchor(&mut self, m: GlobalMeasurement, relocalise: bool) -> bool {
        let Some(noise) = NoiseModel::from_covariance(&m.covariance) else { return false };
        if m.key >= self.values.len() {
            return false;
        }
        let offset = m.pose.compose(&self.values.at(m.key).inverse());
        for p in &mut self.values.poses {
            *p = offset.compose(p);
        }
        // The heading biases are measured heading less the pose's yaw: the turn moves them back.
        for b in self.keyframes.iter().filter_map(|k| k.heading_bias).collect::<Vec<_>>() {
            let v = self.values.bias(b);
            self.values.insert_bias(b, wrap_angle(v - offset.yaw));
        }
        let gauge = self.initial_fix.is_none_or(|f| f.position.is_none()) && !self.anchored;
        if relocalise || gauge {
            let (origin, anchors) = (self.origin_prior.take(), std::mem::take(&mut self.anchors));
            self.graph.remove_where(|f| {
                matches!(f, Factor::Prior(p) if p.kernel == RobustKernel::None
                    && (p.key == 0 && Some(p.prior) == origin
                        || anchors.iter().any(|a| a.key == p.key && a.pose == p.prior)))
            });
        }
        if relocalise {
            self.global.withdraw_all(&mut self.graph);
        }
        self.graph.add_prior(m.key, m.pose, noise);
        self.anchors.push(m);
        self.anchored = true;
        self.timed("optimize", |s| s.optimize());
        true
    }

    /// An absolute measurement of a keyframe: it enters the graph (gated, checked against the
    /// others) when the next keyframe is added, before that keyframe is optimised. A defined
    /// point, so that a measurement computed on another thread gives the same result.
    pub fn queue_global_measurement(&mut self, m: GlobalMeasurement) {
        self.queued_global.push(m);
    }

    /// Whether a ping at `t` would become a keyframe.
    pub fn is_keyframe_due(&self, t: f64) -> bool {
        let Some(dr) = self.dead_reckoning.pose_at(t) else { return false };
        let Some(last) = self.keyframes.last() else { return true };
        let d = last.dead_reckoning.between(&dr);
        let moved = d.translation().norm() >= self.config.keyframe.translation_m
            || d.yaw.abs() >= self.config.keyframe.rotation_deg.to_radians();
        t - last.time >= self.config.keyframe.min_interval_s && moved
    }

    pub fn add_attitude(&mut self, t: f64, heading: Heading, yaw_rate: f64) {
        self.dead_reckoning.add_attitude(t, heading.dead_reckoning, yaw_rate);
        if let Some(absolute) = heading.absolute.filter(|a| a.is_finite())
            && self.compass.last().is_none_or(|c| t > c.0)
        {
            self.compass.push((t, absolute));
            // A few seconds: keyframes are made from the latest ping.
            if self.compass.len() > 512 {
                self.compass.drain(..256);
            }
        }
    }

    /// The absolute heading at `t`, interpolated, or held at the ends for up to
    /// `MAX_COMPASS_HOLD_S`: none where the compass was not known (a magnetometer filter
    /// restarting, an AHRS realigning its yaw).
    pub fn compass_at(&self, t: f64) -> Option<f64> {
        let i = self.compass.partition_point(|c| c.0 < t);
        let near = |c: &(f64, f64)| (c.0 - t).abs() <= MAX_COMPASS_HOLD_S;
        let (a, b) = match (i.checked_sub(1).map(|j| self.compass[j]), self.compass.get(i)) {
            (Some(a), Some(b)) if b.0 - a.0 <= 2.0 * MAX_COMPASS_HOLD_S => (a, b),
            (Some(a), b) => return [Some(a), b.copied()].into_iter().flatten().find(near).map(|c| c.1),
            (None, b) => return b.filter(|c| near(c)).map(|b| b.1),
        };
        let u = (t - a.0) / (b.0 - a.0);
        Some(wrap_angle(a.1 + u * wrap_angle(b.1 - a.1)))
    }

    pub fn add_dvl(&mut self, t: f64, dt: f64, delta: [f64; 2]) {
        self.dead_reckoning.add_dvl(t, dt, delta);
    }

    /// The current estimate of the vehicle at `t`: the last keyframe's optimised pose moved by
    /// dead reckoning since it.
    pub fn estimate_at(&self, t: f64) -> Option<Pose2> {
        let dr = self.dead_reckoning.pose_at(t)?;
        let Some(k) = self.keyframes.len().checked_sub(1) else {
            let o = self.origin();
            return Some(Pose2::new(dr.x + o.x, dr.y + o.y, dr.yaw));
        };
        let kf = &self.keyframes[k];
        Some(self.values.at(k).compose(&kf.dead_reckoning.between(&dr)))
    }

    /// The first keyframe's prior covariance: the initial fix's, else the configured prior's.
    pub fn prior_covariance(&self) -> Mat3 {
        let s = self.initial_fix.filter(|f| f.position.is_some()).map_or(self.config.noise.prior_sigmas, |f| f.sigmas);
        Mat3::from_diagonal(&Tangent::new(s[0] * s[0], s[1] * s[1], s[2] * s[2]))
    }

    /// What dead reckoning since the last keyframe (since the start before the first) adds to
    /// the estimate's covariance at `t`: the odometry's noise per keyframe spacing travelled, and
    /// a held velocity's over a DVL dropout.
    pub fn covariance_growth(&self, t: f64) -> Option<Mat3> {
        let dr = self.dead_reckoning.pose_at(t)?;
        let bridged = self.dead_reckoning.bridged_s_at(t);
        let (since, held) = match self.keyframes.last() {
            Some(kf) => (kf.dead_reckoning.between(&dr).translation().norm(), bridged - kf.bridged_s),
            None => (dr.translation().norm(), bridged),
        };
        let noise = &self.config.noise;
        let s = noise.odometry_sigmas;
        let per_keyframe = since / self.config.keyframe.translation_m.max(0.1);
        // One held velocity errs the same way over a whole dropout, which the graph's odometry
        // factors, one per keyframe, add up as independent: each dropout since the last absolute
        // factor is stated whole (slightly over, not under).
        let anchored =
            self.global.accepted.iter().map(|m| self.keyframes[m.key].time).fold(f64::NEG_INFINITY, f64::max);
        let shared: f64 = self
            .dead_reckoning
            .dropouts()
            .iter()
            .filter(|(end, _)| *end > anchored)
            .map(|(_, gap)| noise.dropout_sigma_m(*gap).powi(2))
            .sum();
        let h = noise.dropout_sigma_m(held).powi(2) + shared;
        Some(
            Mat3::from_diagonal(&Tangent::new(s[0] * s[0], s[1] * s[1], s[2] * s[2])) * per_keyframe
                + Mat3::from_diagonal(&Tangent::new(h, h, 0.0)),
        )
    }

    /// Feeds one ping, valid at `t`. Returns the index of the keyframe it became, if any.
    pub fn add_ping(&mut self, t: f64, img: &PolarImage) -> Option<usize> {
        self.stats.pings += 1;
        let Some(dr) = self.dead_reckoning.pose_at(t) else {
            self.stats.pings_without_dead_reckoning += 1;
            return None;
        };
        // Detect (CFAR) and project the ping; keep it with the last pings, placed by dead reckoning.
        self.remember_ping(dr, img);
        if !self.is_keyframe_due(t) {
            return None;
        }
        // A keyframe: the remembered pings' points, filtered, in its own frame.
        let k = self.push_keyframe(t, dr, img.fan());
        // Absolute measurements (the overhead-image factors) computed since the last keyframe.
        self.add_queued_global_measurements();
        // Odometry, sequential scan matching (SSM), heading and gyro factors; optimise.
        self.add_keyframe_factors(k, dr);
        self.timed("optimize", |s| s.optimize());
        // Loop closures (NSSM) kept by PCM; optimise again if any entered.
        self.close_loops(k);
        self.dead_reckoning.forget_before(t - 5.0);
        Some(k)
    }

    /// CFAR on the ping, its detections projected to the vehicle frame, kept with the last
    /// `aggregate_pings` pings' at their dead-reckoned poses.
    fn remember_ping(&mut self, dr: Pose2, img: &PolarImage) {
        let detections = self.timed("cfar", |s| s.cfar.detect(img));
        let raw = self.timed("projection", |s| s.projector.points(img, &detections));
        self.recent.push_back((dr, raw));
        while self.recent.len() > self.config.keyframe.aggregate_pings.max(1) {
            self.recent.pop_front();
        }
    }

    /// A new keyframe at `dr`: the remembered pings' points moved into its frame and filtered.
    fn push_keyframe(&mut self, t: f64, dr: Pose2, fan: Fan) -> usize {
        let inv = dr.inverse();
        let gathered: Vec<Point2> = self
            .recent
            .iter()
            .flat_map(|(pose, pts)| {
                let t = inv.compose(pose);
                pts.iter().map(move |p| t.transform_point(*p))
            })
            .collect();
        let points = self.timed("projection", |s| s.projector.filter(&gathered));
        let k = self.keyframes.len();
        let bridged_s = self.dead_reckoning.bridged_s_at(t);
        self.keyframes.push(Keyframe {
            time: t,
            dead_reckoning: dr,
            bridged_s,
            points,
            fan,
            heading_bias: None,
            gyro_bias: None,
        });
        self.stats.keyframes += 1;
        k
    }

    /// The queued absolute measurements, each gated and checked against the others; a larger
    /// agreeing set may withdraw factors it contradicts (`GlobalFactors::proposed_revision`).
    fn add_queued_global_measurements(&mut self) {
        for m in std::mem::take(&mut self.queued_global) {
            self.timed("global", |s| s.global.insert(m, &mut s.graph, &s.values));
            if let Some(revision) = self.global.proposed_revision(&self.values) {
                self.timed("global", |s| s.global.revise(&revision, &mut s.graph, &mut s.values, &s.config.optimizer));
            }
        }
    }

    /// Loop closures of keyframe `k` against older ones (NSSM, PCM); optimises if any entered.
    fn close_loops(&mut self, k: usize) {
        if self.config.nssm.enable && k >= self.config.nssm.min_separation {
            let added = self.timed("nssm", |s| s.loop_closure(k));
            if added {
                self.timed("optimize", |s| s.optimize());
            }
        }
    }

    fn add_keyframe_factors(&mut self, k: usize, dr: Pose2) {
        let n = self.config.noise;
        if k == 0 {
            let (pose, sigmas) = match self.initial_fix {
                Some(InitialFix { position: Some(p), heading_rad, sigmas }) => {
                    (Pose2::new(p.x + dr.x, p.y + dr.y, heading_rad.unwrap_or(dr.yaw)), sigmas)
                }
                // No position: dead reckoning's frame, until the global matcher anchors it.
                _ => (dr, n.prior_sigmas),
            };
            self.values.insert(0, pose);
            self.graph.add_prior(0, pose, noise(&sigmas));
            self.origin_prior = Some(pose);
        } else {
            let odom = self.keyframes[k - 1].dead_reckoning.between(&dr);
            let guess = self.values.at(k - 1).compose(&odom);
            self.values.insert(k, guess);
            // Dead reckoning always links consecutive keyframes: it is what constrains the
            // directions a scan match cannot see (along a wall). A dropout between them widens it.
            let held = n.dropout_sigma_m(self.keyframes[k].bridged_s - self.keyframes[k - 1].bridged_s);
            let s = n.odometry_sigmas;
            // The turn goes through the gyro's bias where the graph has one; the between factor
            // then leaves the yaw to it.
            let yaw_sigma = if n.gyro_bias_sigma_deg_s > 0.0 { UNINFORMATIVE_YAW_SIGMA } else { s[2] };
            let sigmas = [s[0].hypot(held), s[1].hypot(held), yaw_sigma];
            self.graph.add_between(k - 1, k, odom, noise(&sigmas), RobustKernel::None);
            self.links.push(Link::Odometry { from: k - 1, to: k });
            match self.timed("ssm", |s| s.sequential_scan_match(k, odom, held)) {
                Ok(r) => {
                    self.stats.ssm_accepted += 1;
                    let floor = self.config.ssm.sigmas;
                    let cov = covariance_with_floor(&r.information, &floor);
                    if let Some(model) = NoiseModel::from_covariance(&cov) {
                        self.graph.add_between(k - 1, k, r.transform, model, self.config.ssm.kernel);
                        self.links.push(Link::Ssm { from: k - 1, to: k });
                    }
                }
                Err(reason) => {
                    *self.stats.ssm_rejected.entry(reason.into()).or_default() += 1;
                }
            }
        }
        if n.gyro_bias_sigma_deg_s > 0.0 {
            self.add_gyro_factor(k);
        }
        if n.heading_sigma_deg > 0.0
            && let Some(measured) = self.compass_at(self.keyframes[k].time)
        {
            self.add_heading_factor(k, measured);
        }
    }

    /// A Gauss-Markov step from keyframe `k - 1`'s bias to a new one, or the first bias's prior;
    /// the new bias's key.
    fn add_bias(
        &mut self,
        k: usize,
        previous: Option<BiasKey>,
        stationary: f64,
        correlation_s: f64,
        floor: f64,
    ) -> BiasKey {
        let key = self.values.biases.len();
        match previous {
            None => {
                self.values.insert_bias(key, 0.0);
                self.graph.add(Factor::BiasPrior(BiasPriorFactor { bias: key, mean: 0.0, sigma: stationary }));
            }
            Some(before) => {
                let dt = (self.keyframes[k].time - self.keyframes[k - 1].time).max(0.0);
                let phi = (-dt / correlation_s.max(1e-3)).exp();
                // A floor on the step's sigma: keyframes a moment apart must not weld the biases.
                let step = (stationary * (1.0 - phi * phi).sqrt()).max(floor);
                self.values.insert_bias(key, phi * self.values.bias(before));
                self.graph.add(Factor::BiasBetween(BiasBetweenFactor { bias1: before, bias2: key, phi, sigma: step }));
            }
        }
        key
    }

    /// Keyframe `k`'s gyro bias and, from the one before, its turn through it.
    fn add_gyro_factor(&mut self, k: usize) {
        let n = self.config.noise;
        let previous = k.checked_sub(1).and_then(|j| self.keyframes[j].gyro_bias);
        let bias = self.add_bias(k, previous, n.gyro_bias_sigma_deg_s.to_radians(), n.gyro_bias_correlation_s, 1e-6);
        self.keyframes[k].gyro_bias = Some(bias);
        if let Some(before) = previous {
            let (a, b) = (&self.keyframes[k - 1], &self.keyframes[k]);
            let measured = wrap_angle(b.dead_reckoning.yaw - a.dead_reckoning.yaw);
            let dt = (b.time - a.time).max(0.0);
            let sigma = n.odometry_sigmas[2];
            self.graph.add(Factor::GyroYaw(GyroYawFactor { key1: k - 1, key2: k, bias: before, measured, dt, sigma }));
        }
    }

    /// The compass heading biases of the keyframes, radians, where the graph models them.
    pub fn heading_biases(&self) -> Vec<f64> {
        self.keyframes.iter().filter_map(|f| f.heading_bias).map(|b| self.values.bias(b)).collect()
    }

    /// The gyro's bias at the last keyframe, rad/s, where the graph models it.
    pub fn gyro_bias(&self) -> Option<f64> {
        self.keyframes.last().and_then(|f| f.gyro_bias).map(|b| self.values.bias(b))
    }

    /// The AHRS heading `measured` at keyframe `k`: through keyframe `k`'s heading bias when one
    /// is modelled, else as a prior loose in position and tight in yaw.
    fn add_heading_factor(&mut self, k: usize, measured: f64) {
        let n = self.config.noise;
        let sigma = n.heading_sigma_deg.to_radians();
        if n.heading_bias_sigma_deg <= 0.0 {
            let at = self.values.at(k);
            let heading = Pose2::new(at.x, at.y, measured);
            self.graph.add_prior(k, heading, NoiseModel::from_sigmas(1e3, 1e3, sigma));
            return;
        }
        let previous = k.checked_sub(1).and_then(|j| self.keyframes[j].heading_bias);
        let bias =
            self.add_bias(k, previous, n.heading_bias_sigma_deg.to_radians(), n.heading_bias_correlation_s, 1e-4);
        if previous.is_none() {
            self.values.insert_bias(bias, wrap_angle(measured - self.values.at(k).yaw));
        }
        self.keyframes[k].heading_bias = Some(bias);
        self.graph.add(Factor::Heading(HeadingFactor { key: k, bias, measured, sigma }));
    }

    /// Points of keyframes `keys`, in the frame of keyframe `frame` (current estimates).
    fn cloud_in_frame(&self, keys: impl Iterator<Item = usize>, frame: usize) -> Vec<Point2> {
        let inv = self.values.at(frame).inverse();
        let mut pts = Vec::new();
        for j in keys {
            let t = inv.compose(&self.values.at(j));
            pts.extend(self.keyframes[j].points.iter().map(|p| t.transform_point(*p)));
        }
        voxel_downsample(&pts, self.config.projection.voxel_size_m)
    }

    /// Search, then ICP; the result if it passes the gates. With `restarts > 0` also the
    /// covariance of the results of ICP started from that many perturbed starts (how far apart
    /// the solutions are is what the match really knows).
    fn register(
        &self,
        source: &[Point2],
        target: Vec<Point2>,
        guess: Pose2,
        search: &GuessSearch,
        gates: MatchGates,
        restarts: usize,
    ) -> Result<(IcpResult, Option<Mat3>), &'static str> {
        let grid = ConsensusGrid::new(&target, search.cell_m, search.consensus_distance_m).ok_or("target too large")?;
        let (start, _) = grid.search(source, &guess, search);
        let target = ScanTarget::new(target).ok_or("empty target")?;
        let r = self.icp.align(source, &target, start).ok_or("icp failed")?;
        let spread = (restarts > 0).then(|| {
            let mut cov = Mat3::zeros();
            let mut n = 0.0f64;
            for i in 0..restarts {
                // A deterministic ring of starts: 0.5 m and 3 deg around the search's guess.
                let a = std::f64::consts::TAU * i as f64 / restarts as f64;
                let d = Pose2::new(0.5 * a.cos(), 0.5 * a.sin(), if i % 2 == 0 { 0.05 } else { -0.05 });
                if let Some(ri) = self.icp.align(source, &target, start.compose(&d)) {
                    let e = r.transform.local(&ri.transform);
                    cov += e * e.transpose();
                    n += 1.0;
                }
            }
            cov / n.max(1.0)
        });
        let d = guess.between(&r.transform);
        if d.translation().norm() > gates.max_translation_m || d.yaw.abs() > gates.max_rotation_deg.to_radians() {
            return Err("disagrees with the prediction");
        }
        if r.overlap < gates.min_overlap {
            return Err("overlap too small");
        }
        Ok((r, spread))
    }

    /// `held_sigma_m`: how far dead reckoning may be off from a dropout; the gate widens by 3 of it.
    fn sequential_scan_match(&self, k: usize, odom: Pose2, held_sigma_m: f64) -> Result<IcpResult, &'static str> {
        let c = &self.config.ssm;
        if !c.enable {
            return Err("disabled");
        }
        let source = &self.keyframes[k].points;
        let first = k.saturating_sub(c.target_frames);
        let target = self.cloud_in_frame(first..k, k - 1);
        if source.len() < c.min_points || target.len() < c.min_points {
            return Err("too few points");
        }
        let gates = c.gates();
        let gates = MatchGates { max_translation_m: gates.max_translation_m + 3.0 * held_sigma_m, ..gates };
        self.register(source, target, odom, &c.search, gates, 0).map(|(r, _)| r)
    }

    fn fan_centre(&self, k: usize) -> Point2 {
        let half = 0.5 * self.keyframes[k].points.iter().map(|p| p.norm()).fold(0.0, f64::max).max(10.0);
        self.values.at(k).transform_point(Point2::new(half, 0.0))
    }

    /// Looks for a loop closure of keyframe `k`; true when factors were added.
    fn loop_closure(&mut self, k: usize) -> bool {
        let c = self.config.nssm;
        let centre = self.fan_centre(k);
        let newest = k - c.min_separation;
        let best = (0..=newest)
            .map(|j| (j, self.fan_centre(j).distance(centre)))
            .filter(|(_, d)| *d <= c.fan_distance_m)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((j, _)) = best else { return false };
        self.stats.nssm_candidates += 1;
        let source = self.cloud_in_frame(k + 1 - c.source_frames.min(k + 1)..k + 1, k);
        let lo = j.saturating_sub(c.target_neighbours);
        let hi = (j + c.target_neighbours).min(newest);
        let target = self.cloud_in_frame(lo..hi + 1, j);
        let reject = |s: &mut Self, why: &str| {
            *s.stats.nssm_rejected.entry(why.into()).or_default() += 1;
            false
        };
        if source.len() < c.min_points || target.len() < c.min_points {
            return reject(self, "too few points");
        }
        let guess = self.values.at(j).between(&self.values.at(k));
        let (r, spread) = match self.register(&source, target, guess, &c.search, c.gates(), c.icp_restarts) {
            Ok(r) => r,
            Err(why) => return reject(self, why),
        };
        let own = covariance_with_floor(&r.information, &c.sigma_floor);
        let covariance = spread.map_or(own, |s| own + s);
        let candidate = LoopCandidate { source: k, target: j, measured: r.transform, covariance };
        self.window.retain(|(w, _)| k - w.source <= c.pcm_window);
        self.window.push((candidate, false));
        if self.window.len() < c.min_pcm {
            return false;
        }
        let list: Vec<LoopCandidate> = self.window.iter().map(|w| w.0).collect();
        let set = maximum_consistent_set(&list, &self.values.poses, CHI2_3DOF_99);
        if set.len() < c.min_pcm {
            self.stats.loops_rejected_by_pcm += 1;
            return false;
        }
        let mut added = false;
        for i in set {
            let (cand, done) = &mut self.window[i];
            if *done || !self.inserted.insert((cand.target, cand.source)) {
                *done = true;
                continue;
            }
            *done = true;
            if let Some(n) = NoiseModel::from_covariance(&cand.covariance) {
                self.graph.add_between(cand.target, cand.source, cand.measured, n, c.kernel);
                self.links.push(Link::Loop { from: cand.target, to: cand.source });
                self.stats.loops_accepted += 1;
                added = true;
            }
        }
        added
    }

    fn optimize(&mut self) {
        match self.graph.optimize(&self.values, &self.config.optimizer) {
            Ok((v, _)) => self.values = v,
            Err(_) => self.stats.optimizer_failures += 1,
        }
    }

    /// Marginal covariance of the newest keyframe (for the autopilot and for reports).
    pub fn latest_covariance(&mut self) -> Option<Mat3> {
        let k = self.keyframes.len().checked_sub(1)?;
        self.graph.marginal_covariances(&self.values, &[k]).ok()?.pop()
    }

    /// The map: every keyframe's points in the world frame.
    pub fn map_points(&self) -> Vec<Point2> {
        let mut out = Vec::new();
        for (k, kf) in self.keyframes.iter().enumerate() {
            let t = self.values.at(k);
            out.extend(kf.points.iter().map(|p| t.transform_point(*p)));
        }
        out
    }

    pub fn graph(&self) -> &PoseGraph {
        &self.graph
    }
}

/// The covariance of an information matrix (degenerate directions stay wide), plus a floor.
fn covariance_with_floor(information: &Mat3, floor: &[f64; 3]) -> Mat3 {
    let f = Mat3::from_diagonal(&Tangent::new(floor[0].powi(2), floor[1].powi(2), floor[2].powi(2)));
    // A tiny ridge keeps a fully degenerate direction invertible (1e4 m^2: unconstrained).
    let ridge = Mat3::from_diagonal(&Tangent::new(1e-4, 1e-4, 1e-4));
    (information + ridge).try_inverse().unwrap_or(f * 1e4) + f
}
