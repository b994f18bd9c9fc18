//! Overhead-image aiding: at each keyframe, carve the candidate image at the current estimate,
//! register it, and turn the correction into the keyframe's pose in the map frame (the OI
//! factor's measurement). It runs on its own thread so that a slow registration never delays
//! SLAM; its result depends only on the query, so the thread's timing changes nothing.

use super::candidate::{Fan, carve};
use super::map::{MapConfig, MapError};
use super::mask::OverheadMap;
use super::network::{NetworkConfig, NetworkError, NetworkRegistration};
use super::registration::{AlignmentConfig, DirectRegistration, Fallback, OverheadRegistration, Rejection};
use crate::clock::{StageClock, timed};
use crate::geometry::{Mat3, Point2, Pose2};
use crate::slam::global::GlobalMeasurement;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};

/// Which implementation of the registration seam registers keyframes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum RegistrationKind {
    /// The direct registration where it registers, the network elsewhere: on the val-marina
    /// fly-throughs more factors than the direct one alone and more precise ones than the
    /// network's alone (docs/results.md).
    #[default]
    Hybrid,
    /// The paper's: the network's synthetic overhead image to the candidate.
    Network,
    /// The sonar's CFAR points straight to the candidate (no network).
    Direct,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OverheadConfig {
    pub registration: RegistrationKind,
    /// The alignment to the candidate's outlines both registrations end in.
    pub alignment: AlignmentConfig,
    pub network: NetworkConfig,
    /// The direct registration's check against the vessels the image shows
    /// (`DirectRegistration`).
    pub vessel_check: bool,
}

impl Default for OverheadConfig {
    fn default() -> Self {
        Self {
            registration: RegistrationKind::default(),
            alignment: AlignmentConfig::default(),
            network: NetworkConfig::default(),
            vessel_check: true,
        }
    }
}

/// Whether ONNX Runtime ships a Linux library for this build's target (the `onnxruntime`
/// wheel: x86-64 and 64-bit ARM, not 32-bit ARM).
pub const ONNXRUNTIME_ON_TARGET: bool = cfg!(any(target_arch = "x86_64", target_arch = "aarch64"));

impl OverheadConfig {
    /// The registration that runs: the configured one, but the direct registration where the
    /// target has no ONNX Runtime (with what to tell the user).
    pub fn effective(&self) -> (RegistrationKind, Option<String>) {
        match self.registration {
            RegistrationKind::Network | RegistrationKind::Hybrid if !ONNXRUNTIME_ON_TARGET => (
                RegistrationKind::Direct,
                Some(format!(
                    "ONNX Runtime has no library for {}: the sonar points are registered directly, without the network",
                    std::env::consts::ARCH
                )),
            ),
            kind => (kind, None),
        }
    }

    /// The registration that runs, its network loaded (the error says what is missing).
    pub fn registration(&self) -> Result<Arc<dyn OverheadRegistration>, NetworkError> {
        Ok(match self.effective().0 {
            RegistrationKind::Network => Arc::new(NetworkRegistration::load(&self.network, self.alignment)?),
            RegistrationKind::Direct => Arc::new(DirectRegistration::new(self.alignment, self.vessel_check)),
            RegistrationKind::Hybrid => Arc::new(Fallback {
                first: Box::new(DirectRegistration::new(self.alignment, self.vessel_check)),
                then: Box::new(NetworkRegistration::load(&self.network, self.alignment)?),
            }),
        })
    }
}

/// The overhead map and how keyframes are registered to it.
#[derive(Clone)]
pub struct OverheadSource {
    pub map: Arc<OverheadMap>,
    pub registration: Arc<dyn OverheadRegistration>,
}

#[derive(Debug, thiserror::Error)]
pub enum OverheadError {
    #[error(transparent)]
    Map(#[from] MapError),
    #[error(transparent)]
    Network(#[from] NetworkError),
}

impl OverheadSource {
    /// The mask `map` names (None when it names none) with the registration of `config`.
    pub fn load(map: &MapConfig, config: &OverheadConfig) -> Result<Option<Self>, OverheadError> {
        let Some(mask) = map.load_mask()? else { return Ok(None) };
        Ok(Some(Self { map: Arc::new(mask), registration: config.registration()? }))
    }
}

/// What the aiding is asked at a keyframe.
#[derive(Debug, Clone, PartialEq)]
pub struct OverheadQuery {
    pub key: usize,
    /// The keyframe's current estimate, map frame.
    pub estimate: Pose2,
    /// Its detections, vehicle frame.
    pub points: Vec<Point2>,
    pub fan: Fan,
}

/// What came of a query.
#[derive(Debug, Clone, PartialEq)]
pub struct OverheadOutcome {
    pub key: usize,
    pub result: Result<OverheadFactor, Rejection>,
    pub seconds: Vec<(&'static str, f64)>,
}

/// An accepted registration as a measurement of the keyframe, and what produced it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OverheadFactor {
    pub measurement: GlobalMeasurement,
    /// The estimate the candidate was carved at.
    pub carved_at: Pose2,
    pub overlap: f64,
    /// The keyframe's CFAR points on the candidate's grid.
    pub sonar_points: usize,
    /// The registration that found it.
    pub by: &'static str,
}

pub struct OverheadAiding {
    map: Arc<OverheadMap>,
    registration: Arc<dyn OverheadRegistration>,
    /// The sonar head in the vehicle frame.
    mount: Pose2,
    clock: Box<dyn StageClock>,
}

impl OverheadAiding {
    pub fn new(source: OverheadSource, mount: Pose2, clock: Box<dyn StageClock>) -> Self {
        Self { map: source.map, registration: source.registration, mount, clock }
    }

    pub fn map(&self) -> &OverheadMap {
        &self.map
    }

    /// Carve, register, compose: the keyframe's pose in the map frame.
    pub fn measure(&self, q: &OverheadQuery) -> OverheadOutcome {
        let clock = &*self.clock;
        let mut seconds = Vec::new();
        let done = |result, seconds| OverheadOutcome { key: q.key, result, seconds };
        if !q.fan.is_valid() || !q.estimate.is_finite() {
            return done(Err("no usable fan"), seconds);
        }
        let sonar_pose = q.estimate.compose(&self.mount);
        let to_sonar = self.mount.inverse();
        let (candidate, dt) = timed(clock, || {
            let points: Vec<Point2> = q.points.iter().map(|p| to_sonar.transform_point(*p)).collect();
            carve(&self.map, sonar_pose, q.fan, &points)
        });
        seconds.push(("carve", dt));
        if candidate.on_map == 0 {
            return done(Err("off the map"), seconds);
        }
        let (r, more) = self.registration.register(&candidate, clock);
        seconds.extend(more);
        let r = match r {
            Ok(r) => r,
            Err(why) => return done(Err(why), seconds),
        };
        // The sonar's map pose is the carving pose moved by the correction; the vehicle's is that
        // less the mounting: estimate ∘ M ∘ C ∘ M⁻¹. A perturbation of C maps through Ad(M).
        let pose = sonar_pose.compose(&r.correction).compose(&to_sonar);
        let Some(cov_c) = (r.information + Mat3::identity() * 1e-9).try_inverse() else {
            return done(Err("degenerate information"), seconds);
        };
        let ad = self.mount.adjoint();
        let covariance = ad * cov_c * ad.transpose();
        let measurement = GlobalMeasurement { key: q.key, pose, covariance };
        let factor = OverheadFactor {
            measurement,
            carved_at: q.estimate,
            overlap: r.overlap,
            sonar_points: candidate.points.len(),
            by: r.by,
        };
        done(Ok(factor), seconds)
    }
}

/// Counts of the aiding for reports.
#[derive(Debug, Clone, Default, Serialize)]
pub struct OverheadStats {
    pub queries: u64,
    pub registered: u64,
    pub rejected: BTreeMap<String, u64>,
    pub seconds: BTreeMap<String, f64>,
}

impl OverheadStats {
    pub fn count(&mut self, o: &OverheadOutcome) {
        self.queries += 1;
        match &o.result {
            Ok(_) => self.registered += 1,
            Err(why) => *self.rejected.entry((*why).into()).or_default() += 1,
        }
        for (stage, s) in &o.seconds {
            *self.seconds.entry((*stage).into()).or_default() += s;
        }
    }
}

/// The aiding on its own thread: queries in order, outcomes in the same order.
pub struct OverheadWorker {
    queries: SyncSender<OverheadQuery>,
    outcomes: Receiver<OverheadOutcome>,
    pending: usize,
}

impl OverheadWorker {
    pub fn spawn(aiding: OverheadAiding) -> Self {
        let (qtx, qrx) = sync_channel::<OverheadQuery>(16);
        let (otx, orx) = sync_channel::<OverheadOutcome>(16);
        // Detached: it ends when the worker (its query sender) is dropped.
        let _ = std::thread::Builder::new().name("oislam-overhead".into()).spawn(move || {
            for q in qrx {
                if otx.send(aiding.measure(&q)).is_err() {
                    break;
                }
            }
        });
        Self { queries: qtx, outcomes: orx, pending: 0 }
    }

    /// Hands a query to the thread (blocks only when 16 are already waiting).
    pub fn submit(&mut self, q: OverheadQuery) {
        if self.queries.send(q).is_ok() {
            self.pending += 1;
        }
    }

    pub fn pending(&self) -> usize {
        self.pending
    }

    /// Waits for every outcome not yet taken (in query order).
    pub fn wait_all(&mut self) -> Vec<OverheadOutcome> {
        let mut out = Vec::with_capacity(self.pending);
        while self.pending > 0 {
            self.pending -= 1;
            match self.outcomes.recv() {
                Ok(o) => out.push(o),
                Err(_) => {
                    self.pending = 0;
                }
            }
        }
        out
    }
}
