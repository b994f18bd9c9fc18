//! Runs SLAM over a recording: the recording is the source (MAVLink bytes, Oculus TCP bytes,
//! ground truth when simulated), time is taken from the data, never from a clock.
//!
//! Times of validity on the companion's monotonic clock: AHRS samples through their boot time
//! ([`BootClock`]); DVL reports at their arrival (the DVL extension sends no time); pings at
//! arrival minus the two-way travel to the set range and the transfer at 100 Mbit/s.

use super::driver::{Slam, SlamConfig, StageClock};
use crate::autopilot::TelemetrySample;
use crate::autopilot::intake::{BootClock, MavlinkFramer, sample_of};
use crate::eval::metrics::Trajectory;
use crate::geometry::Pose2;
use crate::record::{GroundTruth, RecordError, RecordReader, Stream};
use crate::sonar::protocol::Message;
use crate::sonar::{Framer, PolarImage};
use std::path::Path;

/// What a run produced besides the driver's own state.
pub struct OfflineRun {
    pub slam: Slam,
    /// Ground truth from the recording (simulation only), NED.
    pub truth: Trajectory,
    /// Dead reckoning after every DVL report.
    pub dead_reckoning: Trajectory,
    pub warnings: Vec<String>,
    pub duration_s: f64,
    pub sonar_pings: u64,
    pub mavlink_frames: u64,
    pub mavlink_skipped_bytes: u64,
}

impl OfflineRun {
    /// Optimised keyframe poses at their times.
    pub fn keyframe_trajectory(&self) -> Trajectory {
        let mut t = Trajectory::default();
        for (k, kf) in self.slam.keyframes.iter().enumerate() {
            t.push(kf.time, self.slam.values.at(k));
        }
        t
    }

    /// Dead reckoning at the keyframe times (the samples the SLAM estimate is scored on).
    pub fn dead_reckoning_at_keyframes(&self) -> Trajectory {
        let mut t = Trajectory::default();
        for kf in &self.slam.keyframes {
            t.push(kf.time, kf.dead_reckoning);
        }
        t
    }
}

/// Speed of light in copper is not the limit: 100 Mbit/s Ethernet is.
const ETHERNET_S_PER_BYTE: f64 = 8.0 / 100e6;

pub fn run_recording(
    path: &Path,
    config: SlamConfig,
    clock: Box<dyn StageClock>,
    mut progress: impl FnMut(u64),
) -> Result<OfflineRun, RecordError> {
    let mut reader = RecordReader::open(path)?;
    let mut slam = Slam::new(config, clock);
    let mut mavlink = MavlinkFramer::new();
    let mut oculus = Framer::new();
    let mut boot = BootClock::default();
    let mut truth = Trajectory::default();
    let mut dead_reckoning = Trajectory::default();
    let mut warnings = Vec::new();
    let (mut first, mut last) = (None::<u64>, 0u64);
    let (mut pings, mut backwards, mut bad_pings) = (0u64, 0u64, 0u64);
    let mut last_dvl: Option<f64> = None;
    let mut longest_dvl_gap = 0.0f64;
    for rec in reader.by_ref() {
        let rec = match rec {
            Ok(r) => r,
            Err(e) => {
                warnings.push(format!("stopped reading: {e}"));
                break;
            }
        };
        if rec.t_ns < last {
            backwards += 1;
        }
        first.get_or_insert(rec.t_ns);
        last = last.max(rec.t_ns);
        let arrival = rec.t_ns as f64 * 1e-9;
        match rec.stream {
            Stream::Mavlink => {
                mavlink.push(&rec.payload);
                while let Some((_, m)) = mavlink.next_message() {
                    match sample_of(&m) {
                        Some(TelemetrySample::Attitude(a)) => {
                            slam.add_attitude(boot.to_monotonic(a.time_boot_s, arrival), a.yaw, a.yaw_rate)
                        }
                        Some(TelemetrySample::Dvl(d)) => {
                            if let Some(l) = last_dvl {
                                longest_dvl_gap = longest_dvl_gap.max(arrival - l);
                            }
                            last_dvl = Some(arrival);
                            slam.add_dvl(arrival, d.dt_s, [d.position_delta[0], d.position_delta[1]]);
                            if let Some(p) = slam.dead_reckoning.pose_at(arrival)
                                && dead_reckoning.stamps.last().is_none_or(|&t| arrival > t)
                            {
                                dead_reckoning.push(arrival, p);
                            }
                        }
                        _ => {}
                    }
                }
            }
            Stream::OculusTcp => {
                oculus.push(&rec.payload);
                loop {
                    match oculus.next_frame() {
                        Ok(Some(frame)) => match Message::decode(&frame) {
                            Ok(Message::SimplePing(p)) => {
                                pings += 1;
                                let img = PolarImage::from(&*p);
                                let c = if p.speed_of_sound_used > 0.0 { p.speed_of_sound_used } else { 1500.0 };
                                let t = arrival - 2.0 * img.max_range() / c - frame.len() as f64 * ETHERNET_S_PER_BYTE;
                                slam.add_ping(t, &img);
                            }
                            Ok(_) => {}
                            Err(_) => bad_pings += 1,
                        },
                        Ok(None) => break,
                        Err(_) => bad_pings += 1,
                    }
                }
            }
            Stream::GroundTruth => {
                if let Some(g) = GroundTruth::decode(&rec.payload)
                    && truth.stamps.last().is_none_or(|&t| arrival > t)
                {
                    truth.push(arrival, Pose2::new(g.north, g.east, g.yaw));
                }
            }
            Stream::OculusStatus => {}
        }
        progress(rec.offset);
    }
    if let Some(off) = reader.truncated_tail {
        warnings.push(format!("the recording is cut off at byte {off}; everything before it was used"));
    }
    if pings == 0 {
        warnings.push("the recording holds no sonar pings: the result is dead reckoning only".into());
    }
    if bad_pings > 0 {
        warnings.push(format!("{bad_pings} damaged sonar messages were skipped"));
    }
    if backwards > 0 {
        warnings.push(format!("{backwards} records went back in time; their samples were ordered out by the stages"));
    }
    if longest_dvl_gap > 5.0 {
        warnings.push(format!("the DVL was silent for up to {longest_dvl_gap:.1} s; dead reckoning bridged the gap"));
    }
    let dr = slam.dead_reckoning.stats;
    if dr.rejected_non_finite + dr.rejected_out_of_order > 0 {
        warnings.push(format!(
            "dead reckoning dropped {} non-finite and {} out-of-order samples",
            dr.rejected_non_finite, dr.rejected_out_of_order
        ));
    }
    Ok(OfflineRun {
        slam,
        truth,
        dead_reckoning,
        warnings,
        duration_s: first.map_or(0.0, |f| (last - f) as f64 * 1e-9),
        sonar_pings: pings,
        mavlink_frames: mavlink.frames,
        mavlink_skipped_bytes: mavlink.skipped_bytes,
    })
}
