//! `oislam slam` and `oislam eval`: SLAM over a recording, and the paper's metrics.

use super::map::{load_map, map_aiding};
use anyhow::{Context, Result, bail};
use indicatif::{ProgressBar, ProgressStyle};
use oislam::clock::{MonotonicClock, StageClock};
use oislam::eval::metrics::{Trajectory, evaluate};
use oislam::overhead::RegistrationKind;
use oislam::slam::driver::SlamConfig;
use oislam::slam::offline::{MapAiding, OfflineRun, run_recording};
use oislam::slam::report::{SlamReport, report, write_outputs};
use std::path::Path;

/// `oislam slam`: SLAM over `recording`, with the overhead-image factors of `map` unless
/// `no_oi`, its outputs written into `out`.
pub fn slam(
    recording: &Path,
    map: Option<&Path>,
    no_oi: bool,
    registration: Option<RegistrationKind>,
    config: Option<&Path>,
    out: &Path,
) -> Result<()> {
    let mut config = load_slam_config(config)?;
    if let Some(kind) = registration {
        config.overhead.registration = kind;
    }
    let aiding = match map {
        Some(m) => Some(map_aiding(&load_map(m)?, (!no_oi).then_some(&config.overhead))?),
        None if no_oi => None,
        None => bail!("overhead-image factors need a map: give --map MAP.toml, or --no-oi for the baseline"),
    };
    let run = run_slam(recording, config.clone(), aiding)?;
    print_metrics(&run.1);
    write_outputs(&run.0, &config, &run.1, out).with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote keyframes.tum, dead_reckoning.tum, map.csv, graph.g2o, config.toml, report.json in {}",
        out.display()
    );
    Ok(())
}

/// `oislam eval`: the paper's metrics of `estimate` against `ground_truth`, as JSON.
pub fn eval(estimate: &Path, ground_truth: &Path) -> Result<()> {
    let m = evaluate(&Trajectory::load_tum(estimate)?, &Trajectory::load_tum(ground_truth)?)?;
    println!("{}", serde_json::to_string_pretty(&m)?);
    Ok(())
}

pub fn load_slam_config(path: Option<&Path>) -> Result<SlamConfig> {
    match path {
        Some(p) => Ok(toml::from_str(&std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?)
            .with_context(|| format!("{}: invalid SLAM configuration", p.display()))?),
        None => Ok(SlamConfig::default()),
    }
}

pub fn run_slam(recording: &Path, config: SlamConfig, aiding: Option<MapAiding>) -> Result<(OfflineRun, SlamReport)> {
    let size = std::fs::metadata(recording).with_context(|| format!("reading {}", recording.display()))?.len();
    let bar = ProgressBar::new(size.max(1)).with_style(
        ProgressStyle::with_template("slam {bar:40} {percent:>3}% {elapsed_precise} eta {eta}")
            .expect("valid template"),
    );
    let start = MonotonicClock::start();
    let run = run_recording(recording, config, aiding, Box::new(start.clone()), |off| bar.set_position(off))?;
    bar.finish_and_clear();
    for w in &run.warnings {
        eprintln!("warning: {w}");
    }
    let rep = report(&run, recording, start.now_s());
    Ok((run, rep))
}

pub fn print_metrics(r: &SlamReport) {
    println!(
        "{} pings, {} keyframes; SSM {} accepted; loops {} accepted, {} candidates; {:.1} s of data in {:.1} s",
        r.sonar_pings,
        r.keyframes,
        r.stats.ssm_accepted,
        r.stats.loops_accepted,
        r.stats.nssm_candidates,
        r.duration_s,
        r.wall_time_s
    );
    if let (Some(d), Some(s)) = (&r.dead_reckoning_metrics, &r.slam_metrics) {
        println!("{:<16} {:>10} {:>10} {:>10} {:>10} {:>10}", "", "MAE m", "RMSE m", "MAE deg", "RMSE deg", "ATE m");
        for (name, m) in [("dead reckoning", d), ("sonar SLAM", s)] {
            println!(
                "{name:<16} {:>10.3} {:>10.3} {:>10.2} {:>10.2} {:>10.3}",
                m.position_mae_m, m.position_rmse_m, m.yaw_mae_deg, m.yaw_rmse_deg, m.ate_rmse_m
            );
        }
    }
    if let Some(a) = &r.slam_absolute_metrics {
        println!(
            "in the map frame: position MAE {:.3} m, RMSE {:.3} m, max {:.3} m; yaw MAE {:.2} deg",
            a.position_mae_m, a.position_rmse_m, a.position_max_m, a.yaw_mae_deg
        );
    }
    if let Some(o) = &r.overhead {
        let g = &r.global_factors;
        println!(
            "overhead-image factors: {} queries, {} registered {:?}; {} accepted, rejected {:?}",
            o.queries, o.registered, o.rejected, g.accepted, g.rejected
        );
    }
}
