//! What `oislam slam` writes: trajectories (TUM), the map (CSV), the pose graph (g2o), the
//! effective configuration and `report.json`.

use super::driver::{Link, SlamConfig};
use super::g2o;
use super::offline::OfflineRun;
use crate::eval::metrics::{Metrics, evaluate};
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
    pub warnings: Vec<String>,
    /// Against the recording's ground truth, when it has one.
    pub dead_reckoning_metrics: Option<Metrics>,
    pub slam_metrics: Option<Metrics>,
    pub wall_time_s: f64,
}

pub fn report(run: &OfflineRun, recording: &Path, wall_time_s: f64) -> SlamReport {
    let has_truth = !run.truth.is_empty();
    SlamReport {
        recording: recording.display().to_string(),
        duration_s: run.duration_s,
        sonar_pings: run.sonar_pings,
        keyframes: run.slam.keyframes.len(),
        mavlink_frames: run.mavlink_frames,
        mavlink_skipped_bytes: run.mavlink_skipped_bytes,
        stats: run.slam.stats.clone(),
        dead_reckoning_stats: run.slam.dead_reckoning.stats,
        warnings: run.warnings.clone(),
        dead_reckoning_metrics: has_truth
            .then(|| evaluate(&run.dead_reckoning_at_keyframes(), &run.truth).ok())
            .flatten(),
        slam_metrics: has_truth.then(|| evaluate(&run.keyframe_trajectory(), &run.truth).ok()).flatten(),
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
    std::fs::write(out.join("graph.g2o"), g2o::write(run.slam.graph(), &run.slam.values, None))?;
    let links: Vec<&Link> = run.slam.links.iter().collect();
    std::fs::write(out.join("links.json"), serde_json::to_string(&links).expect("links serialise"))?;
    std::fs::write(out.join("config.toml"), toml::to_string(config).expect("config serialises"))?;
    std::fs::write(out.join("report.json"), serde_json::to_string_pretty(report).expect("report serialises"))
}
