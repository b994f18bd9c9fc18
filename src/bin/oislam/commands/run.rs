//! `oislam run` and `oislam config check`: the companion on the vehicle.

use anyhow::{Context, Result};
use clap::Subcommand;
use oislam::companion::config::CompanionConfig;
use oislam::slam::report::{report, write_outputs};
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum ConfigCommand {
    /// Validate a configuration file and print every problem at once.
    Check { file: PathBuf },
}

pub fn run_companion(
    config: &Path,
    out: &Path,
    level: tracing::Level,
    http: Option<String>,
    no_http: bool,
) -> Result<()> {
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_max_level(level)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .with_target(false)
        .init();
    let mut config = CompanionConfig::load(config)?;
    if let Some(addr) = http {
        (config.http.enabled, config.http.listen) = (true, addr);
    }
    if no_http {
        config.http.enabled = false;
    }
    let summary = oislam::companion::runtime::run(config.clone(), None)?;
    let rep = report(&summary.run, summary.recording.as_deref().unwrap_or(Path::new("-")), 0.0);
    write_outputs(&summary.run, &config.effective_slam(), &rep, out)
        .with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.join("estimates.csv"), estimates_csv(&summary.estimates))
        .with_context(|| format!("writing {}", out.display()))?;
    eprintln!(
        "{} keyframes, {} estimates sent; recording {}{}; last state in {}",
        rep.keyframes,
        summary.estimates.len(),
        summary.recording.as_ref().map_or("none".into(), |p| p.display().to_string()),
        summary.recording_failure.map_or(String::new(), |f| format!(" (failed: {f})")),
        out.display()
    );
    Ok(())
}

pub fn estimates_csv(estimates: &[oislam::autopilot::output::PositionEstimate]) -> String {
    let mut s = String::from("time_usec,north,east,depth,yaw,var_north,var_east,var_yaw,reset_counter\n");
    for e in estimates {
        let c = &e.planar_covariance;
        s.push_str(&format!(
            "{},{:.4},{:.4},{:.3},{:.5},{:.5},{:.5},{:.7},{}\n",
            e.time_usec,
            e.north,
            e.east,
            e.depth,
            e.yaw,
            c[(0, 0)],
            c[(1, 1)],
            c[(2, 2)],
            e.reset_counter
        ));
    }
    s
}

/// Peak resident memory of this process (Linux), MB.
pub fn peak_memory_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    Some(line.split_whitespace().nth(1)?.parse::<f64>().ok()? / 1024.0)
}

/// `oislam config check`: the configuration loaded (every problem at once), and what it sets.
pub fn config_check(file: &Path) -> Result<()> {
    let c = CompanionConfig::load(file)?;
    println!(
        "{}: ok (autopilot {}, sonar {} at {} m with {} beams, output {:?} at {} Hz)",
        file.display(),
        c.autopilot.connection,
        c.sonar.address,
        c.sonar.range_m,
        c.sonar.beams,
        c.output.message,
        c.output.rate_hz
    );
    Ok(())
}
