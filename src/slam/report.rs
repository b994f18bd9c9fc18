//! What `oislam slam` writes: trajectories (TUM), the map (CSV), the pose graph (g2o), the
//! effective configuration and `report.json`.

use super::driver::{Link, SlamConfig};
use super::g2o;
use super::offline::OfflineRun;
use crate::eval::metrics::{AbsoluteMetrics, Metrics, evaluate, evaluate_absolute};
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Clone, Serialize)]
pub struct SlamReport {
    pub recording: String,
    pub duration_s: f64,
    pub sonar_pings: u64,
    pub keyframes: usize,
    pub mavlink_frames: u64,
    pub mavlink_skipped_bytes: u64,
    pub stats: super::driver::SlamStats,
    pub dead_reckoning_stats: super::dead_reckoning::DeadReckoningStats,
    /// The heading's magnetometer samples, and the offset they put on the AHRS yaw.
    pub compass: super::compass::CompassStats,
    pub warnings: Vec<String>,
    /// Against the recording's ground truth, when it has one.
    pub dead_reckoning_metrics: Option<Metrics>,
    pub slam_metrics: Option<Metrics>,
    /// In the map frame, when the run was anchored at a map's initial fix.
    pub slam_absolute_metrics: Option<AbsoluteMetrics>,
    /// Overhead-image aiding: queries, registrations, rejections by reason, seconds per stage.
    pub overhead: Option<crate::overhead::OverheadStats>,
    /// The localisation in the map by the global matcher: its last state, its searches and
    /// decisions.
    pub localisation: Option<LocalisationSummary>,
    /// The absolute (OI) factors: received, accepted, rejected by reason.
    pub global_factors: super::global::GlobalStats,
    /// The compass's heading bias as the graph estimates it, when the graph models one.
    pub heading_bias_deg: Option<HeadingBiasSummary>,
    /// The gyro's bias about the vertical at the last keyframe as the graph estimates it, deg/s.
    pub gyro_bias_deg_s: Option<f64>,
    pub wall_time_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct LocalisationSummary {
    pub state: super::localise::LocalisationState,
    #[serde(flatten)]
    pub report: super::localise::LocalisationReport,
}

/// The estimated heading bias over the run, degrees.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct HeadingBiasSummary {
    pub first: f64,
    pub last: f64,
    pub mean: f64,
    pub max_abs: f64,
}

impl HeadingBiasSummary {
    fn of(biases: &[f64]) -> Option<Self> {
        let deg: Vec<f64> = biases.iter().map(|b| b.to_degrees()).collect();
        Some(Self {
            first: *deg.first()?,
            last: *deg.last()?,
            mean: deg.iter().sum::<f64>() / deg.len() as f64,
            max_abs: deg.iter().fold(0.0, |m, b| m.max(b.abs())),
        })
    }
}

pub fn report(run: &OfflineRun, recording: &Path, wall_time_s: f64) -> SlamReport {
    let has_truth = !run.truth.is_empty();
    SlamReport {
        recording: recording.display().to_string(),
        duration_s: run.duration_s,
        sonar_pings: run.sonar_pings,
        keyframes: run.slam.keyframes().len(),
        mavlink_frames: run.mavlink_frames,
        mavlink_skipped_bytes: run.mavlink_skipped_bytes,
        stats: run.slam.stats().clone(),
        dead_reckoning_stats: run.slam.dead_reckoning().stats,
        compass: run.compass,
        warnings: run.warnings.clone(),
        dead_reckoning_metrics: has_truth
            .then(|| evaluate(&run.dead_reckoning_at_keyframes(), &run.truth).ok())
            .flatten(),
        slam_metrics: has_truth.then(|| evaluate(&run.keyframe_trajectory(), &run.truth).ok()).flatten(),
        slam_absolute_metrics: (has_truth && run.slam.is_anchored())
            .then(|| evaluate_absolute(&run.keyframe_trajectory(), &run.truth).ok())
            .flatten(),
        overhead: run.overhead.clone(),
        localisation: run
            .localisation
            .as_ref()
            .map(|(state, report)| LocalisationSummary { state: *state, report: report.clone() }),
        global_factors: run.slam.global().stats.clone(),
        heading_bias_deg: HeadingBiasSummary::of(&run.slam.heading_biases()),
        gyro_bias_deg_s: run.slam.gyro_bias().map(f64::to_degrees),
        wall_time_s,
    }
}

/// Writes every output file into `out`.
pub fn write_outputs(run: &OfflineRun, config: &SlamConfig, report: &SlamReport, out: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    std::fs::write(out.join("keyframes.tum"), run.keyframe_trajectory().to_tum(0.0))?;
    std::fs::write(out.join("dead_reckoning.tum"), run.dead_reckoning.to_tum(0.0))?;
    if !run.truth.is_empty() {
        std::fs::write(out.join("ground_truth.tum"), run.truth.to_tum(0.0))?;
    }
    let mut csv = String::from("x,y\n");
    for p in run.slam.map_points() {
        csv.push_str(&format!("{:.3},{:.3}\n", p.x, p.y));
    }
    std::fs::write(out.join("map.csv"), csv)?;
    std::fs::write(out.join("graph.g2o"), g2o::write(run.slam.graph(), run.slam.values(), None))?;
    let links: Vec<&Link> = run.slam.links().iter().collect();
    std::fs::write(out.join("links.json"), serde_json::to_string(&links).expect("links serialise"))?;
    if !run.overhead_outcomes.is_empty() {
        std::fs::write(out.join("overhead_factors.csv"), overhead_csv(run))?;
    }
    std::fs::write(out.join("config.toml"), toml::to_string(config).expect("config serialises"))?;
    std::fs::write(out.join("report.json"), serde_json::to_string_pretty(report).expect("report serialises"))
}

/// One line per overhead-image query: the keyframe, its time, the registration's verdict and,
/// when it registered, the measured pose, the pose it was carved at, the overlap, which
/// registration found it, the keyframe's sonar points and the measurement's sigmas (position:
/// the root of the position block's trace); then the pose of the factor that entered the graph
/// at the keyframe (the measurement's, or a pooled mean's; empty when none did) and whether one did.
fn overhead_csv(run: &OfflineRun) -> String {
    let accepted: std::collections::HashMap<usize, crate::geometry::Pose2> =
        run.slam.global().accepted.iter().map(|m| (m.key, m.pose)).collect();
    let mut s = String::from(
        "keyframe,time,result,north,east,yaw,carved_north,carved_east,carved_yaw,overlap,registration,\
         sonar_points,sigma_position_m,sigma_heading_deg,factor_north,factor_east,factor_yaw,in_graph\n",
    );
    for o in &run.overhead_outcomes {
        let t = run.slam.keyframes().get(o.key).map_or(f64::NAN, |k| k.time);
        match &o.result {
            Ok(f) => {
                let (m, c, cov) = (f.measurement.pose, f.carved_at, f.measurement.covariance);
                let factor = accepted
                    .get(&o.key)
                    .map_or_else(|| ",,".to_string(), |p| format!("{:.3},{:.3},{:.5}", p.x, p.y, p.yaw));
                s.push_str(&format!(
                    "{},{t:.3},registered,{:.3},{:.3},{:.5},{:.3},{:.3},{:.5},{:.3},{},{},{:.3},{:.3},{factor},{}\n",
                    o.key,
                    m.x,
                    m.y,
                    m.yaw,
                    c.x,
                    c.y,
                    c.yaw,
                    f.overlap,
                    f.by,
                    f.sonar_points,
                    super::global::position_sigma_m(&cov),
                    cov[(2, 2)].sqrt().to_degrees(),
                    accepted.contains_key(&o.key)
                ));
            }
            Err(why) => s.push_str(&format!("{},{t:.3},{why},,,,,,,,,,,,,,,false\n", o.key)),
        }
    }
    s
}
