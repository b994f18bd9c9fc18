//! `oislam replay`: a recording through the runtime's core, with the page if asked.

use super::run::{estimates_csv, peak_memory_mb};
use super::slam::print_metrics;
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use oislam::clock::{MonotonicClock, StageClock};
use oislam::companion::config::CompanionConfig;
use oislam::companion::replay::Aided;
use oislam::companion::view::LiveView;
use oislam::companion::web;
use oislam::overhead::tiles::MapTiles;
use oislam::slam::report::{report, write_outputs};
use std::path::Path;

pub fn replay(
    recording: &Path,
    sonar_dump: Option<&Path>,
    sonar_rate_hz: f64,
    config: Option<&Path>,
    out: &Path,
    http: Option<String>,
    speed: f64,
) -> Result<()> {
    anyhow::ensure!(
        sonar_rate_hz > 0.0 && sonar_rate_hz <= 100.0,
        "--sonar-rate-hz {sonar_rate_hz} must be in (0, 100]"
    );
    anyhow::ensure!(speed > 0.0 && speed.is_finite(), "--speed {speed} must be above 0");
    let sonar_interval_ns = (1e9 / sonar_rate_hz) as u64;
    let page = http.map(|addr| (addr, speed));
    let config = match config {
        Some(p) => CompanionConfig::load(p)?,
        None => CompanionConfig::default(),
    };
    let size = std::fs::metadata(recording).with_context(|| format!("reading {}", recording.display()))?.len();
    if let (Some(_), (_, Some(note))) = (&config.map, config.effective_slam().overhead.effective()) {
        eprintln!("note: {note}");
    }
    let aided = Aided::load(config.clone()).context("the configured map")?;
    let web = page.map(|(addr, speed)| WebView::start(&addr, &aided, speed)).transpose()?;
    let bar = ProgressBar::new(size.max(1)).with_style(
        ProgressStyle::with_template("replay {bar:40} {percent:>3}% {elapsed_precise} eta {eta}")
            .expect("valid template"),
    );
    if web.is_some() {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let start = MonotonicClock::start();
    let mut paced = web;
    let r = oislam::companion::replay::replay_file(
        recording,
        sonar_dump,
        sonar_interval_ns,
        aided,
        Box::new(start.clone()),
        |p| {
            bar.set_position(p.offset);
            if let Some(w) = paced.as_mut() {
                w.keep_pace(&p, p.offset >= size);
            }
        },
    )?;
    bar.finish_and_clear();
    let wall = start.now_s();
    for w in &r.run.warnings {
        eprintln!("warning: {w}");
    }
    let rep = report(&r.run, recording, wall);
    print_metrics(&rep);
    write_outputs(&r.run, &config.effective_slam(), &rep, out).with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.join("estimates.csv"), estimates_csv(&r.estimates))
        .with_context(|| format!("writing {}", out.display()))?;
    std::fs::write(out.join("notices.log"), r.notices.join("\n") + "\n")
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "{} bytes would have gone to the autopilot; {} notices in notices.log",
        r.bytes_to_autopilot,
        r.notices.len()
    );
    println!(
        "{} estimates ({} resets, {} held), {:.1} s of recording in {:.1} s = {:.0}x real time, peak memory {} MB",
        r.estimates.len(),
        r.estimate_stats.resets,
        r.estimate_stats.held_jumps + r.estimate_stats.held_non_finite,
        rep.duration_s,
        wall,
        rep.duration_s / wall.max(1e-9),
        peak_memory_mb().map_or("?".into(), |m| format!("{m:.0}"))
    );
    println!(
        "wrote keyframes.tum, dead_reckoning.tum, map.csv, graph.g2o, config.toml, report.json, \
         estimates.csv, notices.log in {}",
        out.display()
    );
    if let Some(w) = paced {
        w.linger();
    }
    Ok(())
}

/// The pilot's page over a replay: its server on a runtime of its own, the replay held to
/// `speed` times the recording's pace, a snapshot every half second of record time.
struct WebView {
    runtime: tokio::runtime::Runtime,
    views: tokio::sync::watch::Sender<std::sync::Arc<LiveView>>,
    speed: f64,
    start: Option<(u64, std::time::Instant)>,
    last_view: Option<u64>,
}

impl WebView {
    fn start(addr: &str, aided: &Aided, speed: f64) -> Result<Self> {
        let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build()?;
        let listener = runtime.block_on(web::bind(addr))?;
        let (tiles, why) = MapTiles::of_map(aided.overhead.as_ref().map(|s| &s.map), aided.config.map.as_ref());
        if let Some(why) = why {
            eprintln!("warning: web view: {why}");
        }
        let root = web::web_root(aided.config.http.web_root.as_deref());
        if root.is_none() {
            eprintln!("warning: the page's files (web/) were not found: only /state and /events answer");
        }
        let (views, view) = tokio::sync::watch::channel(std::sync::Arc::new(LiveView::default()));
        println!("web view on http://{}/ at {speed}x", listener.local_addr()?);
        let stopped = async {
            let _ = tokio::signal::ctrl_c().await;
        };
        // A replay follows the recorded requests, never new ones.
        runtime.spawn(web::serve(listener, view, tiles, root, None, stopped));
        Ok(Self { runtime, views, speed, start: None, last_view: None })
    }

    /// Sleeps until the wall clock has caught up with the record at `speed`; publishes a
    /// snapshot every half second of record time, and after the `last` record.
    fn keep_pace(&mut self, p: &oislam::companion::replay::ReplayProgress<'_>, last: bool) {
        let (t0, wall0) = *self.start.get_or_insert((p.t_ns, std::time::Instant::now()));
        let due = std::time::Duration::from_secs_f64(p.t_ns.saturating_sub(t0) as f64 * 1e-9 / self.speed);
        if let Some(ahead) = due.checked_sub(wall0.elapsed()) {
            std::thread::sleep(ahead);
        }
        if last || self.last_view.is_none_or(|l| p.t_ns.saturating_sub(l) as f64 * 1e-9 >= web::VIEW_INTERVAL_S) {
            self.last_view = Some(p.t_ns);
            self.views.send_replace(std::sync::Arc::new(p.core.view()));
        }
    }

    /// The replay is over: the page keeps its last snapshot until Ctrl-C.
    fn linger(self) {
        println!("replay done; the page stays up until Ctrl-C");
        self.runtime.block_on(async {
            let _ = tokio::signal::ctrl_c().await;
        });
    }
}
