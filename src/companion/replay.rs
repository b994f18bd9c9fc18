//! `oislam replay`: a recording through the companion's core with time taken from the
//! recording, as fast as the CPU allows. Ticks fall every 20 ms of record time between records,
//! as the live ticker's would; what SLAM computes is therefore exactly what `oislam slam`
//! computes from the same records.

use super::config::CompanionConfig;
use super::core::Companion;
use super::estimate::EstimateStats;
use crate::autopilot::output::PositionEstimate;
use crate::record::{RecordError, RecordReader};
use crate::slam::driver::StageClock;
use crate::slam::offline::OfflineRun;

const TICK_NS: u64 = 20_000_000;

pub struct Replay {
    pub run: OfflineRun,
    /// What would have gone to the autopilot as position estimates.
    pub estimates: Vec<PositionEstimate>,
    pub estimate_stats: EstimateStats,
    /// Bytes the companion would have sent to the autopilot.
    pub bytes_to_autopilot: u64,
    pub notices: Vec<String>,
}

pub fn replay_recording(
    path: &std::path::Path,
    config: CompanionConfig,
    clock: Box<dyn StageClock>,
    mut progress: impl FnMut(u64),
) -> Result<Replay, RecordError> {
    let mut reader = RecordReader::open(path)?;
    let mut core = Companion::new(config, clock);
    let mut warnings = Vec::new();
    let mut estimates = Vec::new();
    let mut notices = Vec::new();
    let mut sent = 0u64;
    let mut next_tick: Option<u64> = None;
    for rec in reader.by_ref() {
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
        let step = core.on_record(r.stream, r.t_ns, &r.payload);
        sent += step.to_autopilot.len() as u64;
        estimates.extend(step.estimate);
        notices.extend(core.take_notices().into_iter().map(|n| n.text));
        progress(r.offset);
    }
    if let Some(off) = reader.truncated_tail {
        warnings.push(format!("the recording is cut off at byte {off}; everything before it was used"));
    }
    let estimate_stats = core.estimate_stats();
    Ok(Replay { run: core.finish(warnings), estimates, estimate_stats, bytes_to_autopilot: sent, notices })
}
