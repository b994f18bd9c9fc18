//! `oislam run`: who owns what, what goes where, and how it stops.
//!
//! ```text
//!  autopilot link task ──┐  Input::Record (MAVLink bytes)          ┌──► bytes to the autopilot
//!  (link.rs: the socket) │                                         │    (bounded, 256; dropped
//!  sonar client task ────┼─► one bounded channel (4096) ─► core ───┘     and counted when full)
//!  (sonar_client.rs)     │  Input::Record (Oculus bytes)   thread  ───► LiveView (watch) ─► web task
//!  ticker task (50 Hz) ──┘  Input::Tick                    (core.rs: recorder, SLAM,
//!                                                           session, estimate gate)
//! ```
//!
//! - The **autopilot link** task owns the MAVLink transport; it stamps every read on the
//!   monotonic clock, hands it to the core as a record and writes what the core answers.
//! - The **sonar client** task owns the Oculus's UDP status socket and TCP data connection; it
//!   hands every byte to the core and keeps the device firing.
//! - The **ticker** sends the core the time 50 times a second: heartbeats, requests and the
//!   estimates' rate do not wait for data.
//! - The **core** thread owns the recorder and the [`Companion`]: it records each input before
//!   it parses it, answers the autopilot through the link's channel and publishes a snapshot for
//!   the page. It is a plain thread, so that a keyframe's optimisation never stalls the I/O.
//! - The **web** task serves the page from the latest snapshot. The one request that changes
//!   anything, the pilot's coarse start (`POST /localisation/start`, refused without the
//!   configured token), goes to the core as a record like any input, so the recording keeps it.
//!
//! SIGINT or SIGTERM (or `stop`) turns the shutdown signal: each task returns at its next
//! await, the channel to the core closes, and the core drains what is queued, closes the
//! recording and writes its last state.

use super::config::CompanionConfig;
use super::core::{Companion, Step};
use super::io::Input;
use super::link::{AutopilotLink, Endpoint};
use super::session::Notice;
use super::sonar_client::run_sonar_client;
use super::view::LiveView;
use super::web;
use crate::autopilot::output::PositionEstimate;
use crate::clock::MonotonicClock;
use crate::overhead::OverheadSource;
use crate::overhead::tiles::MapTiles;
use crate::record::Recorder;
use crate::slam::offline::OfflineRun;
use mavlink::dialects::ardupilotmega::MavSeverity;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;
use tokio::sync::{mpsc, watch};

#[derive(Debug, Error)]
pub enum RuntimeError {
    #[error("autopilot.connection: {0}")]
    Endpoint(String),
    #[error("starting the runtime: {0}")]
    Start(std::io::Error),
    #[error("the core thread failed")]
    Core,
    #[error("map: {0}")]
    Map(#[from] crate::overhead::OverheadError),
}

/// The core's period when nothing arrives: heartbeats, estimates at their rate, flushes.
const TICK: Duration = Duration::from_millis((super::core::TICK_S * 1e3) as u64);

/// What a run leaves behind.
pub struct RunSummary {
    pub run: OfflineRun,
    pub estimates: Vec<PositionEstimate>,
    pub recording: Option<PathBuf>,
    pub recording_failure: Option<String>,
    pub dropped_to_autopilot: u64,
}

/// Runs until SIGINT or SIGTERM (or `stop` turning true, for in-process use).
pub fn run(config: CompanionConfig, stop: Option<watch::Receiver<bool>>) -> Result<RunSummary, RuntimeError> {
    let endpoint = Endpoint::parse(&config.autopilot.connection).map_err(RuntimeError::Endpoint)?;
    let overhead = config.effective_slam().overhead;
    if let (Some(_), (_, Some(note))) = (&config.map, overhead.effective()) {
        tracing::warn!("{note}");
    }
    let source = config.map.as_ref().map(|m| OverheadSource::load(m, &overhead)).transpose()?.flatten();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(RuntimeError::Start)?;
    let mask = source.as_ref().map(|s| s.map.clone());
    let clock = MonotonicClock::start();
    let (to_core, from_io) = mpsc::channel::<Input>(4096);
    let (views, view) = watch::channel(Arc::new(LiveView::default()));
    let (to_link, from_core) = mpsc::channel::<Vec<u8>>(256);
    let (shutdown_tx, shutdown) = watch::channel(false);

    let core = {
        let config = config.clone();
        let clock = clock.clone();
        std::thread::Builder::new()
            .name("oislam-core".into())
            .spawn(move || core_loop(config, source, clock, from_io, to_link, views))
            .map_err(RuntimeError::Start)?
    };
    rt.block_on(async {
        let link = tokio::spawn(
            AutopilotLink::new(endpoint, clock.clone(), to_core.clone(), from_core, shutdown.clone()).run(),
        );
        let sonar =
            tokio::spawn(run_sonar_client(config.sonar.clone(), clock.clone(), to_core.clone(), shutdown.clone()));
        let ticker = {
            let (to_core, clock, mut shutdown) = (to_core.clone(), clock.clone(), shutdown.clone());
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(TICK);
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                loop {
                    tokio::select! {
                        _ = tick.tick() => if to_core.send(Input::Tick(clock.now_ns())).await.is_err() { return },
                        _ = shutdown.changed() => return,
                    }
                }
            })
        };
        let control = config.http.control_token.clone().filter(|t| !t.is_empty()).map(|token| web::Control {
            token,
            to_core: to_core.clone(),
            clock: clock.clone(),
        });
        drop(to_core);
        let web = if config.http.enabled {
            match web::bind(&config.http.listen).await {
                Ok(listener) => {
                    let (tiles, why) = MapTiles::of_map(mask.as_ref(), config.map.as_ref());
                    if let Some(why) = why {
                        tracing::warn!("web view: {why}");
                    }
                    let root = web::web_root(config.http.web_root.as_deref());
                    match (listener.local_addr(), &root) {
                        (Ok(a), Some(_)) => tracing::info!("web view on http://{a}/"),
                        (Ok(a), None) => tracing::warn!("web view on http://{a}/ without its page (web/ not found)"),
                        _ => {}
                    }
                    let mut stop = shutdown.clone();
                    let stopped = async move {
                        let _ = stop.wait_for(|s| *s).await;
                    };
                    Some(tokio::spawn(web::serve(listener, view, tiles, root, control, stopped)))
                }
                Err(e) => {
                    tracing::warn!("{e}; going on without it");
                    None
                }
            }
        } else {
            None
        };
        wait_for_stop(stop).await;
        tracing::info!("stopping");
        let _ = shutdown_tx.send(true);
        for task in [link, sonar, ticker] {
            let _ = tokio::time::timeout(Duration::from_secs(2), task).await;
        }
        if let Some(web) = web {
            let _ = tokio::time::timeout(Duration::from_secs(2), web).await;
        }
    });
    // Tasks still blocked (a serial read) are dropped with the runtime; the core then sees the
    // channel close.
    rt.shutdown_timeout(Duration::from_secs(1));
    core.join().map_err(|_| RuntimeError::Core)
}

async fn wait_for_stop(stop: Option<watch::Receiver<bool>>) {
    let external = async move {
        match stop {
            Some(mut s) => {
                while !*s.borrow_and_update() {
                    if s.changed().await.is_err() {
                        return;
                    }
                }
            }
            None => std::future::pending().await,
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = tokio::signal::ctrl_c() => {}
        _ = term => {}
        _ = external => {}
    }
}

fn log(notice: &Notice) {
    match notice.severity {
        MavSeverity::MAV_SEVERITY_DEBUG => tracing::debug!("{}", notice.text),
        MavSeverity::MAV_SEVERITY_INFO | MavSeverity::MAV_SEVERITY_NOTICE => tracing::info!("{}", notice.text),
        _ => tracing::warn!("{}", notice.text),
    }
}

fn recording_path(dir: &Path) -> PathBuf {
    let unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    dir.join(format!("oislam-{}.oisrec", unix.as_secs()))
}

fn start_recorder(config: &CompanionConfig) -> (Option<Recorder>, Option<PathBuf>, Option<String>) {
    let dir = Path::new(&config.recorder.directory);
    let path = recording_path(dir);
    let unix_ns = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_nanos();
    let mut meta = serde_json::Map::new();
    meta.insert("source".into(), "oislam run".into());
    meta.insert("config".into(), serde_json::to_value(config).unwrap_or_default());
    let created = std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display())).and_then(|_| {
        Recorder::create(&path, unix_ns as u64, meta, config.recorder.flush_interval_s).map_err(|e| e.to_string())
    });
    match created {
        Ok(r) => {
            tracing::info!(recording = %path.display(), "recording");
            (Some(r), Some(path), None)
        }
        Err(e) => {
            tracing::warn!("not recording: {e}");
            (None, None, Some(e))
        }
    }
}

fn core_loop(
    config: CompanionConfig,
    source: Option<OverheadSource>,
    clock: MonotonicClock,
    mut from_io: mpsc::Receiver<Input>,
    to_link: mpsc::Sender<Vec<u8>>,
    views: watch::Sender<Arc<LiveView>>,
) -> RunSummary {
    let (mut recorder, recording, mut recording_failure) = start_recorder(&config);
    let mut companion = Companion::new(config, Box::new(clock.clone()));
    if let Some(source) = source {
        companion.aid_with_overhead_map(source, Box::new(clock.clone()));
    }
    if let Some(e) = &recording_failure {
        companion.session.say(Notice::warning(format!("oislam: not recording: {e}")));
    }
    let mut estimates = Vec::new();
    let mut dropped = 0u64;
    let mut last_t = 0;
    let mut last_view: Option<u64> = None;
    while let Some(input) = from_io.blocking_recv() {
        let step: Step = match input {
            Input::Record { stream, t_ns, bytes } => {
                last_t = t_ns;
                if let Some(r) = recorder.as_mut() {
                    r.write(stream, t_ns, &bytes);
                }
                companion.on_record(stream, t_ns, &bytes)
            }
            Input::Tick(t_ns) => {
                last_t = t_ns;
                if let Some(r) = recorder.as_mut() {
                    r.flush_if_due(t_ns);
                }
                companion.on_tick(t_ns)
            }
        };
        if recording_failure.is_none()
            && let Some(f) = recorder.as_ref().and_then(|r| r.failure.clone())
        {
            companion.session.say(Notice::warning(format!("oislam: recording stopped: {f}")));
            recording_failure = Some(f);
        }
        if !step.to_autopilot.is_empty() && to_link.try_send(step.to_autopilot).is_err() {
            dropped += 1;
        }
        estimates.extend(step.estimate);
        for n in companion.take_notices() {
            log(&n);
        }
        if last_view.is_none_or(|l| last_t.saturating_sub(l) as f64 * 1e-9 >= web::VIEW_INTERVAL_S) {
            last_view = Some(last_t);
            views.send_replace(Arc::new(companion.view()));
        }
    }
    if let Some(r) = recorder.take()
        && let Some(f) = r.close(last_t)
    {
        recording_failure.get_or_insert(f);
    }
    RunSummary {
        run: companion.finish(Vec::new()),
        estimates,
        recording,
        recording_failure,
        dropped_to_autopilot: dropped,
    }
}
