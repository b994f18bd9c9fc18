//! `oislam replay`: a recording through the companion's core with time taken from the
//! recording, as fast as the CPU allows. Ticks fall every 20 ms of record time between records,
//! as the live ticker's would; what SLAM computes is therefore exactly what `oislam slam`
//! computes from the same records.

use super::config::CompanionConfig;
use super::core::Companion;
use super::estimate::EstimateStats;
use crate::autopilot::intake::MavlinkFramer;
use crate::autopilot::output::PositionEstimate;
use crate::clock::{NoClock, StageClock};
use crate::overhead::OverheadSource;
use crate::record::import::{Imported, MavlinkRawSource, OculusDumpSource, TlogSource, merge};
use crate::record::{MAGIC, RecordError, RecordReader};
use crate::slam::offline::OfflineRun;
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::Path;

const TICK_NS: u64 = (super::core::TICK_S * 1e9) as u64;

pub struct Replay {
    pub run: OfflineRun,
    /// What would have gone to the autopilot as position estimates.
    pub estimates: Vec<PositionEstimate>,
    pub estimate_stats: EstimateStats,
    /// Bytes the companion would have sent to the autopilot.
    pub bytes_to_autopilot: u64,
    pub notices: Vec<String>,
}

/// What `oislam replay` can read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SourceKind {
    Recording,
    /// A MAVLink telemetry log (QGroundControl, MAVProxy).
    Tlog,
    /// Oculus messages as received on TCP, back to back.
    OculusDump,
    /// A serial link's MAVLink bytes as captured, without a container.
    MavlinkRaw,
}

/// Frames a raw capture's first bytes must hold to be taken for one.
const RAW_CAPTURE_FRAMES: u64 = 3;

/// Tells the four apart by their first bytes.
pub fn detect(path: &Path) -> Result<SourceKind, RecordError> {
    let name = path.display().to_string();
    let mut first = vec![0u8; 4096];
    let mut n = 0;
    let mut file = File::open(path).map_err(|source| RecordError::Io { path: name.clone(), source })?;
    while n < first.len() {
        match file.read(&mut first[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(source) => return Err(RecordError::Io { path: name, source }),
        }
    }
    let head = &first[..n.min(10)];
    if head.starts_with(&MAGIC[..]) {
        return Ok(SourceKind::Recording);
    }
    if head.starts_with(&[0x53, 0x4F]) {
        return Ok(SourceKind::OculusDump);
    }
    if head.len() >= 9 && matches!(head[8], 0xFD | 0xFE) {
        return Ok(SourceKind::Tlog);
    }
    // A capture may begin inside a frame: whole frames behind that say what it is.
    let mut framer = MavlinkFramer::new();
    framer.push(&first[..n]);
    while framer.frames < RAW_CAPTURE_FRAMES && framer.next_frame().is_some() {}
    if framer.frames >= RAW_CAPTURE_FRAMES {
        return Ok(SourceKind::MavlinkRaw);
    }
    Err(RecordError::Unreadable {
        path: name,
        reason: "neither a recording, a tlog, a raw MAVLink capture nor an Oculus dump".into(),
    })
}

/// A recording, a tlog, or an Oculus dump (alone, or as the sonar side of a tlog, spaced at
/// `sonar_interval_ns` from the tlog's start) through the core.
pub fn replay_file(
    path: &Path,
    sonar_dump: Option<&Path>,
    sonar_interval_ns: u64,
    config: Aided,
    clock: Box<dyn StageClock>,
    progress: impl FnMut(ReplayProgress<'_>),
) -> Result<Replay, RecordError> {
    let open = |p: &Path| {
        File::open(p).map(BufReader::new).map_err(|source| RecordError::Io { path: p.display().to_string(), source })
    };
    let kind = detect(path)?;
    match (kind, sonar_dump) {
        (SourceKind::Recording, None) => {
            let mut reader = RecordReader::open(path)?;
            let records = reader
                .by_ref()
                .map(|r| r.map(|r| Imported { stream: r.stream, t_ns: r.t_ns, bytes: r.payload, offset: r.offset }));
            let mut replay = replay_records(records, config, clock, progress);
            replay.run.warnings.extend(crate::record::damage_summary(reader.damage()));
            if let Some(off) = reader.truncated_tail {
                replay
                    .run
                    .warnings
                    .push(format!("the recording is cut off at byte {off}; everything before it was used"));
            }
            Ok(replay)
        }
        (SourceKind::Tlog, None) => Ok(replay_records(TlogSource::new(open(path)?), config, clock, progress)),
        (SourceKind::Tlog, Some(dump)) => {
            let start = TlogSource::new(open(path)?).next().and_then(Result::ok).map_or(0, |r| r.t_ns);
            let sonar = OculusDumpSource::new(open(dump)?, start, sonar_interval_ns);
            Ok(replay_records(merge(TlogSource::new(open(path)?), sonar), config, clock, progress))
        }
        (SourceKind::MavlinkRaw, None) => {
            let mut source = MavlinkRawSource::new(open(path)?);
            let mut replay = replay_records(source.by_ref(), config, clock, progress);
            if source.summary.interpolated > 0 {
                replay.run.warnings.push(format!(
                    "{} of {} frames carry no boot time of their own and were timed between their neighbours",
                    source.summary.interpolated, source.summary.records
                ));
            }
            Ok(replay)
        }
        (SourceKind::OculusDump, None) => {
            Ok(replay_records(OculusDumpSource::new(open(path)?, 0, sonar_interval_ns), config, clock, progress))
        }
        (_, Some(_)) => Err(RecordError::Unreadable {
            path: path.display().to_string(),
            reason: "--sonar-dump goes with a tlog".into(),
        }),
    }
}

/// The companion configuration and the structure mask its map names with the configured
/// registration (loaded).
pub struct Aided {
    pub config: CompanionConfig,
    pub overhead: Option<OverheadSource>,
}

impl Aided {
    /// Loads the configured map and registration, if any.
    pub fn load(config: CompanionConfig) -> Result<Self, crate::overhead::OverheadError> {
        let overhead = config.effective_slam().overhead;
        let source = config.map.as_ref().map(|m| OverheadSource::load(m, &overhead)).transpose()?.flatten();
        Ok(Self { config, overhead: source })
    }
}

/// Where a replay is, after each record: for a progress bar, for pacing, for a live view.
pub struct ReplayProgress<'a> {
    /// Bytes of the source read.
    pub offset: u64,
    /// The record's time stamp (companion nanoseconds).
    pub t_ns: u64,
    pub core: &'a Companion,
}

/// Records in time order through the core, ticking every 20 ms of their time.
pub fn replay_records(
    records: impl Iterator<Item = Result<Imported, RecordError>>,
    aided: Aided,
    clock: Box<dyn StageClock>,
    mut progress: impl FnMut(ReplayProgress<'_>),
) -> Replay {
    let mut core = Companion::new(aided.config, clock);
    core.session.replaying = true;
    if let Some(source) = aided.overhead {
        core.aid_with_overhead_map(source, Box::new(NoClock));
    }
    let mut warnings = Vec::new();
    let mut estimates = Vec::new();
    let mut notices = Vec::new();
    let mut sent = 0u64;
    let mut next_tick: Option<u64> = None;
    for rec in records {
        let r = match rec {
            Ok(r) => r,
            Err(e) => {
                warnings.push(format!("stopped reading: {e}"));
                break;
            }
        };
        let tick = next_tick.get_or_insert(r.t_ns);
        while *tick <= r.t_ns {
            let step = core.on_tick(*tick);
            sent += step.to_autopilot.len() as u64;
            estimates.extend(step.estimate);
            *tick += TICK_NS;
        }
        let step = core.on_record(r.stream, r.t_ns, &r.bytes);
        sent += step.to_autopilot.len() as u64;
        estimates.extend(step.estimate);
        notices.extend(core.take_notices().into_iter().map(|n| n.text));
        progress(ReplayProgress { offset: r.offset, t_ns: r.t_ns, core: &core });
    }
    notices.push(core.session.stream_rates());
    let estimate_stats = core.estimate_stats();
    Replay { run: core.finish(warnings), estimates, estimate_stats, bytes_to_autopilot: sent, notices }
}
