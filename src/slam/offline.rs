//! Runs SLAM over a recording: the recording is the source (MAVLink bytes, Oculus TCP bytes,
//! ground truth when simulated), time is taken from the data, never from a clock.
//!
//! Times of validity on the companion's clock paced by the autopilot's ([`AutopilotClock`]):
//! AHRS samples at their boot time; DVL reports by the sum of their intervals and pings by
//! their start time, each put on that clock by their quickest recent arrival (less, for pings,
//! the two-way travel to the set range and the transfer at 100 Mbit/s).

use super::compass::{CompassHeading, CompassStats, Heading, HeadingStatus};
use super::driver::{Slam, SlamConfig};
use super::global::InitialFix;
use super::localise::{CoarseStart, Localisation, LocalisationReport, LocalisationState};
use crate::autopilot::TelemetrySample;
use crate::autopilot::intake::{AutopilotClock, MavlinkFramer, param_name, sample_of};
use crate::clock::StageClock;
use crate::eval::metrics::Trajectory;
use crate::geometry::Pose2;
use crate::overhead::matcher::CorrelativeMatcher;
use crate::overhead::{OverheadAiding, OverheadOutcome, OverheadQuery, OverheadSource, OverheadStats, OverheadWorker};
use crate::record::{GroundTruth, RecordError, RecordReader, Stream};
use crate::sonar::protocol::Message;
use crate::sonar::{Framer, PolarImage};
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega::MavMessage;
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
    /// The overhead-image aiding's counts, when it ran.
    pub overhead: Option<OverheadStats>,
    /// What came of each keyframe's query, in keyframe order.
    pub overhead_outcomes: Vec<OverheadOutcome>,
    /// Where the localisation in the map ended, and what it decided on the way.
    pub localisation: Option<(LocalisationState, LocalisationReport)>,
    pub compass: CompassStats,
}

/// What anchors a run in the map frame: the initial fix, and the overhead map whose factors
/// correct it (None: the baseline, anchored at the same fix).
pub struct MapAiding {
    pub fix: InitialFix,
    pub overhead: Option<OverheadSource>,
    /// The aiding's own clock for its stage timings (it runs on its own thread).
    pub clock: Box<dyn StageClock>,
}

impl OfflineRun {
    /// Optimised keyframe poses at their times.
    pub fn keyframe_trajectory(&self) -> Trajectory {
        let mut t = Trajectory::default();
        for (k, kf) in self.slam.keyframes().iter().enumerate() {
            t.push(kf.time, self.slam.values().at(k));
        }
        t
    }

    /// Dead reckoning at the keyframe times (the samples the SLAM estimate is scored on).
    pub fn dead_reckoning_at_keyframes(&self) -> Trajectory {
        let mut t = Trajectory::default();
        for kf in self.slam.keyframes() {
            t.push(kf.time, kf.dead_reckoning);
        }
        t
    }
}

/// Whether a registration saw structure the map has and gave no measurement (a measurement is
/// judged by the gate, which the localisation sees through the accepted factors).
fn saw_structure(o: &OverheadOutcome) -> bool {
    matches!(
        o.result,
        Err("correction too large" | "overlap too small" | "ambiguous" | "icp failed" | "vessels disagree")
    ) || o.result.is_ok()
}

/// At most this many lost DVL reports in a row are bridged by count (2 s at 5 Hz); a longer loss
/// is a dropout, which dead reckoning bridges by elapsed time at the held velocity.
const MAX_BRIDGED_REPORTS: u8 = 10;

/// What a frame's sequence number says about the link from its sender.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum LinkEvent {
    /// In order, or the sender's numbers are not (yet) seen to advance one by one.
    Next,
    /// This many frames from the sender went missing just before this one.
    Lost(u8),
    /// The same number again: a duplicate.
    Repeat,
    /// Behind the last one: reordered.
    Late,
}

/// Sequence numbers per sender. Only a sender whose numbers have been seen to step by one is
/// judged (some senders, such as REST bridges, may send a constant number).
#[derive(Debug, Default)]
struct SequenceWatch {
    senders: std::collections::HashMap<(u32, u8), (u8, u32)>,
}

/// Consecutive steps of one before a sender's numbers are trusted.
const SEQUENCE_TRUST: u32 = 10;

impl SequenceWatch {
    fn observe(&mut self, h: &MavHeader) -> LinkEvent {
        let entry = self.senders.entry((h.system_id, h.component_id));
        let (last, steady) = match entry {
            std::collections::hash_map::Entry::Vacant(v) => {
                v.insert((h.sequence, 0));
                return LinkEvent::Next;
            }
            std::collections::hash_map::Entry::Occupied(o) => o.into_mut(),
        };
        let diff = h.sequence.wrapping_sub(*last);
        let trusted = *steady >= SEQUENCE_TRUST;
        let event = match diff {
            1 => LinkEvent::Next,
            0 if trusted => LinkEvent::Repeat,
            d if trusted && d >= 128 => LinkEvent::Late,
            d if trusted => LinkEvent::Lost(d - 1),
            _ => LinkEvent::Next,
        };
        *steady = if diff == 1 {
            steady.saturating_add(1)
        } else if trusted {
            *steady
        } else {
            0
        };
        if !matches!(event, LinkEvent::Repeat | LinkEvent::Late) {
            *last = h.sequence;
        }
        event
    }
}

/// What one record gave.
#[derive(Debug, Default)]
pub struct Fed {
    pub keyframes: Vec<usize>,
    pub messages: Vec<(MavHeader, MavMessage)>,
}

/// 100 Mbit/s Ethernet between the sonar and the companion.
const ETHERNET_S_PER_BYTE: f64 = 8.0 / 100e6;

/// A device's reports by the device's own clock (a ping's start time; the sum of a DVL's
/// report intervals), put on the SLAM's clock by the quickest of its recent reports: how late
/// the network or the scheduler handed one over moves nothing.
#[derive(Debug, Default)]
struct DeviceClock {
    /// (device time, arrival on the SLAM's clock less the known delays) of recent reports.
    recent: std::collections::VecDeque<(f64, f64)>,
    last: f64,
}

/// Reports this many back say where the device's clock is.
const DEVICE_CLOCK_WINDOW: usize = 32;
/// A device time this far past the last one is a reboot, or a clock not to trust.
const DEVICE_CLOCK_GAP_S: f64 = 30.0;
/// A report timed this long before its arrival: the device's clock lost time (reports lost
/// that no interval covers), and it starts again from this one.
const DEVICE_CLOCK_LAG_S: f64 = 0.5;

/// A ping waits for the DVL and the AHRS to report past its time, so that its pose is
/// interpolated whatever order the sonar's and the autopilot's links delivered them in (a
/// replay and a live run then agree); past this much newer data it goes on extrapolated.
const PING_WAIT_S: f64 = 0.5;
/// At most this many pings wait (a sonar without an autopilot would otherwise queue forever).
const MAX_WAITING_PINGS: usize = 8;

impl DeviceClock {
    fn time(&mut self, device_s: f64, arrived_s: f64) -> f64 {
        let usable = device_s.is_finite() && device_s > 0.0;
        if !usable || self.recent.back().is_some_and(|&(d, _)| device_s <= d || device_s > d + DEVICE_CLOCK_GAP_S) {
            self.recent.clear();
        }
        let t = if usable {
            self.recent.push_back((device_s, arrived_s));
            if self.recent.len() > DEVICE_CLOCK_WINDOW {
                self.recent.pop_front();
            }
            let t = self.recent.iter().map(|&(d, a)| a + (device_s - d)).fold(f64::INFINITY, f64::min);
            if arrived_s - t > DEVICE_CLOCK_LAG_S {
                self.recent.clear();
                self.recent.push_back((device_s, arrived_s));
                arrived_s
            } else {
                t
            }
        } else {
            arrived_s
        };
        self.last = self.last.max(t);
        self.last
    }
}

/// Feeds what the companion received, record by record, into SLAM: the one path from bytes to
/// the driver, shared by recordings and by in-process missions.
pub struct Feeder {
    pub slam: Slam,
    pub compass: CompassHeading,
    mavlink: MavlinkFramer,
    oculus: Framer,
    clock: AutopilotClock,
    ping_clock: DeviceClock,
    dvl_clock: DeviceClock,
    /// The sum of the DVL's report intervals: its own clock.
    dvl_elapsed_s: f64,
    truth: Trajectory,
    dead_reckoning: Trajectory,
    first: Option<u64>,
    last: u64,
    pings: u64,
    backwards: u64,
    bad_pings: u64,
    sequences: SequenceWatch,
    dvl_repeats: u64,
    dvl_late: u64,
    dvl_bridged: u64,
    last_speed_estimate: Option<f64>,
    overhead: Option<(OverheadWorker, OverheadStats)>,
    overhead_outcomes: Vec<OverheadOutcome>,
    /// The global matcher's localisation in the map, with a map.
    localisation: Option<Localisation>,
    /// The pilot's requests that could not be followed, and why.
    unfollowed_requests: Vec<String>,
    /// The latest time handed out by [`Feeder::time_at`]: estimates never go back.
    latest_time: f64,
    /// Pings (time, image) waiting for the dead reckoning to cover them.
    waiting_pings: std::collections::VecDeque<(f64, PolarImage)>,
    /// What arrived before the heading was first known, in order.
    settling: std::collections::VecDeque<Arrived>,
}

/// What dead reckoning and the driver take from the feed, on the SLAM's clock.
enum Arrived {
    /// ATTITUDE before the heading was known: its heading once it is.
    SettlingAttitude {
        t: f64,
        time_boot_s: f64,
        integrated: f64,
        yaw: f64,
        yaw_rate: f64,
    },
    Attitude {
        t: f64,
        heading: Heading,
        yaw_rate: f64,
    },
    /// A DVL report's body displacement over `dt`.
    Dvl {
        t: f64,
        dt: f64,
        delta: [f64; 2],
    },
    /// A NED velocity held over `dt`.
    Velocity {
        t: f64,
        dt: f64,
        ned: [f64; 2],
    },
    Ping {
        t: f64,
        img: PolarImage,
    },
}

impl Arrived {
    fn time(&self) -> f64 {
        match self {
            Self::SettlingAttitude { t, .. }
            | Self::Attitude { t, .. }
            | Self::Dvl { t, .. }
            | Self::Velocity { t, .. }
            | Self::Ping { t, .. } => *t,
        }
    }
}

/// Longest the feed waits for the heading before it drops what arrived (seconds): a
/// magnetometer without a declination may never be known.
const SETTLING_LIMIT_S: f64 = 60.0;

impl Feeder {
    pub fn new(config: SlamConfig, clock: Box<dyn StageClock>) -> Self {
        Self {
            compass: CompassHeading::new(config.heading),
            slam: Slam::new(config, clock),
            mavlink: MavlinkFramer::new(),
            oculus: Framer::new(),
            clock: AutopilotClock::default(),
            ping_clock: DeviceClock::default(),
            dvl_clock: DeviceClock::default(),
            dvl_elapsed_s: 0.0,
            truth: Trajectory::default(),
            dead_reckoning: Trajectory::default(),
            first: None,
            last: 0,
            pings: 0,
            backwards: 0,
            bad_pings: 0,
            sequences: SequenceWatch::default(),
            dvl_repeats: 0,
            dvl_late: 0,
            dvl_bridged: 0,
            last_speed_estimate: None,
            overhead: None,
            overhead_outcomes: Vec::new(),
            localisation: None,
            unfollowed_requests: Vec::new(),
            latest_time: f64::NEG_INFINITY,
            waiting_pings: Default::default(),
            settling: Default::default(),
        }
    }

    /// Anchors SLAM at the map's initial fix and, with a map, adds the overhead-image factors
    /// and the global matcher's localisation.
    pub fn aid(&mut self, aiding: MapAiding) {
        self.slam.set_initial_fix(aiding.fix);
        if let Some(source) = aiding.overhead {
            let c = self.slam.config().localisation;
            if c.enable {
                let matcher = CorrelativeMatcher::new(&source.map, c.matcher);
                self.localisation = Some(Localisation::new(c, matcher, &self.slam));
            }
            let p = &self.slam.config().projection;
            let mount = Pose2::new(p.sonar_x_m, p.sonar_y_m, p.sonar_yaw_deg.to_radians());
            let aid = OverheadAiding::new(source, mount, aiding.clock);
            self.overhead = Some((OverheadWorker::spawn(aid), OverheadStats::default()));
        }
    }

    /// A ping at `t` is about to be fed: if it will be a keyframe, the outcomes of the queries
    /// of earlier keyframes are taken first (waiting for them if need be), so that they enter
    /// the graph at the same point whatever the aiding thread's timing.
    fn take_overhead_outcomes(&mut self, t: f64) {
        let Some((worker, stats)) = &mut self.overhead else { return };
        if worker.pending() == 0 || !self.slam.is_keyframe_due(t) {
            return;
        }
        for o in worker.wait_all() {
            stats.count(&o);
            if let Ok(f) = &o.result {
                self.slam.queue_global_measurement(f.measurement);
            }
            if let Some(l) = &mut self.localisation {
                l.registration(saw_structure(&o));
            }
            self.overhead_outcomes.push(o);
        }
    }

    /// The localisation's step at keyframe `k`, then its overhead-image query (none while the
    /// estimate is in no map frame).
    fn after_keyframe(&mut self, k: usize) {
        if let Some(l) = &mut self.localisation {
            l.after_keyframe(&mut self.slam, k);
            if !l.registers() {
                return;
            }
        }
        self.query_overhead(k);
    }

    fn query_overhead(&mut self, k: usize) {
        let Some((worker, _)) = &mut self.overhead else { return };
        let kf = &self.slam.keyframes()[k];
        worker.submit(OverheadQuery {
            key: k,
            estimate: self.slam.values().at(k),
            points: kf.points.clone(),
            fan: kf.fan,
        });
    }

    /// One record: bytes of `stream` that arrived at `t_ns`. Returns the keyframes it made and
    /// the MAVLink messages it held.
    pub fn feed(&mut self, stream: Stream, t_ns: u64, payload: &[u8]) -> Fed {
        let mut fed = Fed::default();
        if t_ns < self.last {
            self.backwards += 1;
        }
        self.first.get_or_insert(t_ns);
        self.last = self.last.max(t_ns);
        let arrival = t_ns as f64 * 1e-9;
        match stream {
            Stream::Mavlink => {
                self.mavlink.push(payload);
                while let Some((header, m)) = self.mavlink.next_message() {
                    self.take_message(&header, &m, arrival, &mut fed.keyframes);
                    fed.messages.push((header, m));
                    self.release_pings(&mut fed.keyframes, false);
                }
            }
            Stream::OculusTcp => {
                self.oculus.push(payload);
                self.take_pings(arrival, &mut fed.keyframes);
            }
            Stream::GroundTruth => {
                let t = self.clock.at(arrival);
                if let Some(g) = GroundTruth::decode(payload)
                    && self.truth.stamps.last().is_none_or(|&last| t > last)
                {
                    self.truth.push(t, Pose2::new(g.north, g.east, g.yaw));
                }
            }
            Stream::OculusStatus => {}
            Stream::PilotRequest => self.pilot_request(arrival, payload),
        }
        fed
    }

    /// A request from the page, as recorded: a coarse start restarts the localisation within it.
    /// One that cannot be followed is counted and told at the end.
    fn pilot_request(&mut self, arrival: f64, payload: &[u8]) {
        let t = self.clock.at(arrival);
        let followed = match (CoarseStart::decode(payload), &mut self.localisation, self.slam.estimate_at(t)) {
            (Ok(start), Some(l), Some(estimate)) => {
                l.coarse_start(&self.slam, estimate, start);
                Ok(())
            }
            (Err(why), _, _) => Err(why),
            (_, None, _) => Err("no map to localise in".to_string()),
            (_, _, None) => Err("no estimate yet to carry it from".to_string()),
        };
        if let Err(why) = followed {
            self.unfollowed_requests.push(why);
        }
    }

    /// One MAVLink message that arrived at `arrival`: attitude, IMU and DVL to the compass and
    /// dead reckoning, the declination to the compass.
    fn take_message(&mut self, header: &MavHeader, m: &MavMessage, arrival: f64, made: &mut Vec<usize>) {
        let link = self.sequences.observe(header);
        match sample_of(m) {
            Some(TelemetrySample::Dvl(_)) if link == LinkEvent::Repeat => self.dvl_repeats += 1,
            Some(TelemetrySample::Dvl(_)) if link == LinkEvent::Late => self.dvl_late += 1,
            Some(TelemetrySample::Attitude(a)) => {
                let t = self.clock.observe(a.time_boot_s, arrival);
                let heading = self.compass.add_attitude(a.time_boot_s, a.roll, a.pitch, a.yaw, a.yaw_rate);
                let arrived = match (heading, self.compass.integrated_yaw()) {
                    (Some(heading), _) => Some(Arrived::Attitude { t, heading, yaw_rate: a.yaw_rate }),
                    (None, Some(integrated)) if a.yaw.is_finite() && a.yaw_rate.is_finite() => {
                        let (time_boot_s, yaw, yaw_rate) = (a.time_boot_s, a.yaw, a.yaw_rate);
                        Some(Arrived::SettlingAttitude { t, time_boot_s, integrated, yaw, yaw_rate })
                    }
                    (None, _) => None,
                };
                if let Some(arrived) = arrived {
                    self.dead_reckon(arrived, made);
                }
            }
            Some(TelemetrySample::RawImu(m)) => self.compass.add_raw_imu(&m),
            Some(TelemetrySample::Imu(m)) => self.compass.add_imu(&m),
            Some(TelemetrySample::Dvl(d)) => {
                // Reports lost on the link took their displacement with them: the vehicle is
                // taken to have kept this report's velocity over them.
                let n = match link {
                    LinkEvent::Lost(k) if k <= MAX_BRIDGED_REPORTS => {
                        self.dvl_bridged += k as u64;
                        1.0 + k as f64
                    }
                    _ => 1.0,
                };
                let delta = [d.position_delta[0] * n, d.position_delta[1] * n];
                self.dvl_elapsed_s += (d.dt_s * n).max(0.0);
                let arrived = self.clock.at(arrival);
                let t = self.dvl_clock.time(self.dvl_elapsed_s, arrived);
                self.dead_reckon(Arrived::Dvl { t, dt: d.dt_s * n, delta }, made);
            }
            _ => match m {
                MavMessage::VISION_SPEED_ESTIMATE(v) => {
                    let t = self.clock.at(arrival);
                    self.speed_estimate(t, [v.x as f64, v.y as f64], made);
                }
                // The preflight check asks for it: the compass's declination.
                MavMessage::PARAM_VALUE(p) if param_name(p) == "COMPASS_DEC" => {
                    self.compass.set_autopilot_declination(p.param_value as f64)
                }
                _ => {}
            },
        }
    }

    /// The pings framed so far from the Oculus's bytes, timed at their transmission.
    fn take_pings(&mut self, arrival: f64, made: &mut Vec<usize>) {
        loop {
            match self.oculus.next_frame() {
                Ok(Some(frame)) => match Message::decode(&frame) {
                    Ok(Message::SimplePing(p)) => {
                        self.pings += 1;
                        let img = PolarImage::from(&*p);
                        let c = if p.speed_of_sound_used > 0.0 { p.speed_of_sound_used } else { 1500.0 };
                        let arrived = self.clock.at(arrival)
                            - 2.0 * img.max_range() / c
                            - frame.len() as f64 * ETHERNET_S_PER_BYTE;
                        let t = self.ping_clock.time(p.ping_start_time, arrived);
                        self.dead_reckon(Arrived::Ping { t, img }, made);
                    }
                    Ok(_) => {}
                    Err(_) => self.bad_pings += 1,
                },
                Ok(None) => break,
                Err(_) => self.bad_pings += 1,
            }
        }
    }

    /// Hands the driver the waiting pings whose time the dead reckoning covers, has passed by
    /// [`PING_WAIT_S`], or (with `all`) every one; `made` gets the keyframes they became.
    fn release_pings(&mut self, made: &mut Vec<usize>, all: bool) {
        while let Some(&(t, _)) = self.waiting_pings.front() {
            let dr = &self.slam.dead_reckoning();
            let newest = dr.newest_sample().into_iter().chain(self.waiting_pings.back().map(|p| p.0));
            let waited = newest.fold(f64::NEG_INFINITY, f64::max) > t + PING_WAIT_S;
            if !(all || dr.covers(t) || waited || self.waiting_pings.len() > MAX_WAITING_PINGS) {
                break;
            }
            let Some((t, img)) = self.waiting_pings.pop_front() else { break };
            self.take_overhead_outcomes(t);
            if let Some(k) = self.slam.add_ping(t, &img) {
                self.after_keyframe(k);
                made.push(k);
            }
        }
    }

    /// VISION_SPEED_ESTIMATE (NED velocity, the DVL extension's other mode), held over the time
    /// since the last one.
    fn speed_estimate(&mut self, t: f64, ned: [f64; 2], made: &mut Vec<usize>) {
        let last = self.last_speed_estimate.replace(t);
        let Some(dt) = last.map(|l| t - l).filter(|&dt| dt > 0.0 && dt <= 1.0) else { return };
        self.dead_reckon(Arrived::Velocity { t, dt, ned }, made);
    }

    /// What dead reckoning and the driver take, in the order it arrived. Until the heading is
    /// first known it waits (up to [`SETTLING_LIMIT_S`]); then everything since the heading's
    /// source was steady is dead-reckoned from there, as if the heading had been known all along.
    fn dead_reckon(&mut self, arrived: Arrived, made: &mut Vec<usize>) {
        if !self.compass.has_started() {
            let newest = arrived.time();
            self.settling.push_back(arrived);
            while self.settling.front().is_some_and(|a| a.time() < newest - SETTLING_LIMIT_S) {
                self.drop_settling_front();
            }
            return;
        }
        while let Some(earlier) = self.settling.pop_front() {
            self.take(earlier, made);
        }
        self.take(arrived, made);
    }

    /// One arrival that waited too long for the heading: a ping is counted as one without dead
    /// reckoning, the rest is lost.
    fn drop_settling_front(&mut self) {
        if let Some(Arrived::Ping { t, img }) = self.settling.pop_front() {
            self.slam.add_ping(t, &img);
        }
    }

    fn take(&mut self, arrived: Arrived, made: &mut Vec<usize>) {
        match arrived {
            Arrived::SettlingAttitude { t, time_boot_s, integrated, yaw, yaw_rate } => {
                if let Some(heading) = self.compass.settled_heading(time_boot_s, integrated, yaw) {
                    self.slam.add_attitude(t, heading, yaw_rate);
                }
            }
            Arrived::Attitude { t, heading, yaw_rate } => self.slam.add_attitude(t, heading, yaw_rate),
            Arrived::Dvl { t, dt, delta } => {
                self.slam.add_dvl(t, dt, delta);
                self.record_dead_reckoning(t);
            }
            Arrived::Velocity { t, dt, ned } => {
                self.slam.add_velocity_ned(t, dt, ned);
                self.record_dead_reckoning(t);
            }
            Arrived::Ping { t, img } => self.waiting_pings.push_back((t, img)),
        }
        self.release_pings(made, false);
    }

    fn record_dead_reckoning(&mut self, t: f64) {
        if let Some(p) = self.slam.dead_reckoning().pose_at(t)
            && self.dead_reckoning.stamps.last().is_none_or(|&last| t > last)
        {
            self.dead_reckoning.push(t, p);
        }
    }

    /// The SLAM's time of something arriving at `arrival_s` (the companion's clock).
    pub fn time_at(&mut self, arrival_s: f64) -> f64 {
        self.latest_time = self.latest_time.max(self.clock.at(arrival_s));
        self.latest_time
    }

    /// The SLAM's time of `arrival_s`, for a look at the state (the estimates' clock stays).
    pub fn time_of(&self, arrival_s: f64) -> f64 {
        self.clock.at(arrival_s).max(self.latest_time)
    }

    /// The localisation in the map, when a map aids the run.
    pub fn localisation(&self) -> Option<&Localisation> {
        self.localisation.as_ref()
    }

    /// The overhead-image registrations taken into the graph so far, and their counts.
    pub fn overhead(&self) -> (&[OverheadOutcome], Option<&OverheadStats>) {
        (&self.overhead_outcomes, self.overhead.as_ref().map(|(_, s)| s))
    }

    /// Sonar pings decoded so far.
    pub fn pings(&self) -> u64 {
        self.pings
    }

    /// Ends the run: the warnings a person should read, and everything produced.
    pub fn finish(mut self, mut warnings: Vec<String>) -> OfflineRun {
        while !self.settling.is_empty() {
            self.drop_settling_front();
        }
        self.release_pings(&mut Vec::new(), true);
        if self.pings == 0 {
            warnings.push("the recording holds no sonar pings: the result is dead reckoning only".into());
        }
        if self.bad_pings > 0 {
            warnings.push(format!("{} damaged sonar messages were skipped", self.bad_pings));
        }
        if self.backwards > 0 {
            warnings.push(format!(
                "{} records went back in time; their samples were ordered out by the stages",
                self.backwards
            ));
        }
        if self.dvl_repeats + self.dvl_late + self.dvl_bridged > 0 {
            warnings.push(format!(
                "DVL reports on the link: {} duplicated and {} late were dropped, {} lost were bridged at the next report's velocity",
                self.dvl_repeats, self.dvl_late, self.dvl_bridged
            ));
        }
        let dr = self.slam.dead_reckoning().stats;
        if dr.longest_gap_s > 5.0 {
            warnings.push(format!(
                "the DVL was silent for up to {:.1} s; dead reckoning held the velocity across {} dropouts ({:.1} s in all) and left {} longer than {:.0} s unbridged",
                dr.longest_gap_s,
                dr.dropouts_bridged,
                dr.bridged_s,
                dr.dropouts_unbridged,
                self.slam.dead_reckoning().config().bridge_limit_s
            ));
        }
        if dr.rejected_non_finite + dr.rejected_out_of_order > 0 {
            warnings.push(format!(
                "dead reckoning dropped {} non-finite and {} out-of-order samples",
                dr.rejected_non_finite, dr.rejected_out_of_order
            ));
        }
        for why in &self.unfollowed_requests {
            warnings.push(format!("a request from the page was not followed: {why}"));
        }
        let c = self.compass.stats;
        if c.known_after_s.is_none() {
            let why = match self.compass.status() {
                HeadingStatus::NoDeclination | HeadingStatus::MagnetometerSettling => format!(
                    "{} ({} RAW_IMU samples: {} fused, {} without a declination, {} without an attitude near them)",
                    self.compass.status().describe(),
                    c.magnetometer_samples,
                    c.fused,
                    c.without_declination,
                    c.without_attitude
                ),
                status => status.describe().to_string(),
            };
            warnings.push(format!("the heading was never known, so nothing was dead-reckoned: {why}"));
        }
        // The last keyframe's outcome has no next keyframe to enter at: counted, not used.
        let mut outcomes = self.overhead_outcomes;
        let overhead = self.overhead.map(|(mut worker, mut stats)| {
            for o in worker.wait_all() {
                stats.count(&o);
                outcomes.push(o);
            }
            stats
        });
        OfflineRun {
            overhead,
            overhead_outcomes: outcomes,
            localisation: self.localisation.map(|l| (l.state(), l.report().clone())),
            duration_s: self.first.map_or(0.0, |f| (self.last - f) as f64 * 1e-9),
            sonar_pings: self.pings,
            mavlink_frames: self.mavlink.frames,
            mavlink_skipped_bytes: self.mavlink.skipped_bytes,
            slam: self.slam,
            truth: self.truth,
            dead_reckoning: self.dead_reckoning,
            compass: c,
            warnings,
        }
    }
}

pub fn run_recording(
    path: &Path,
    config: SlamConfig,
    aiding: Option<MapAiding>,
    clock: Box<dyn StageClock>,
    mut progress: impl FnMut(u64),
) -> Result<OfflineRun, RecordError> {
    let mut reader = RecordReader::open(path)?;
    let mut feeder = Feeder::new(config, clock);
    if let Some(a) = aiding {
        feeder.aid(a);
    }
    let mut warnings = Vec::new();
    for rec in reader.by_ref() {
        match rec {
            Ok(r) => {
                feeder.feed(r.stream, r.t_ns, &r.payload);
                progress(r.offset);
            }
            Err(e) => {
                warnings.push(format!("stopped reading: {e}"));
                break;
            }
        }
    }
    warnings.extend(crate::record::damage_summary(reader.damage()));
    if let Some(off) = reader.truncated_tail {
        warnings.push(format!("the recording is cut off at byte {off}; everything before it was used"));
    }
    Ok(feeder.finish(warnings))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(sequence: u8) -> MavHeader {
        MavHeader { system_id: 255, component_id: 0, sequence }
    }

    #[test]
    fn a_device_clock_takes_its_quickest_recent_report_and_starts_again_when_it_loses_time() {
        let mut c = DeviceClock::default();
        // Reports every 0.2 s of the device's clock, handed over 5-25 ms late, one 5 ms late.
        let late = [0.025, 0.005, 0.015, 0.025, 0.02];
        for (i, l) in late.iter().enumerate() {
            let d = 10.0 + 0.2 * i as f64;
            let t = c.time(d, 100.0 + 0.2 * i as f64 + l);
            // From the 5 ms one on, every report is timed 5 ms after its device time.
            if i >= 1 {
                assert!((t - (100.0 + 0.2 * i as f64 + 0.005)).abs() < 1e-9, "{i}: {t}");
            }
        }
        // Reports lost with their intervals: the device's clock is 2 s behind its arrivals and
        // starts again from this report, never going back.
        let t = c.time(11.0, 103.0);
        assert!((t - 103.0).abs() < 1e-9, "{t}");
        assert!((c.time(11.2, 103.21) - 103.2).abs() < 1e-9);
        // No usable device time: the arrival.
        assert!((c.time(0.0, 104.0) - 104.0).abs() < 1e-9);
    }

    #[test]
    fn sequence_numbers_tell_lost_repeated_and_late_frames_once_trusted() {
        let mut w = SequenceWatch::default();
        // A sender stuck at 0 (a REST bridge) is never judged.
        for _ in 0..20 {
            assert_eq!(w.observe(&MavHeader { system_id: 9, component_id: 9, sequence: 0 }), LinkEvent::Next);
        }
        // Not yet trusted: a jump passes as is.
        assert_eq!(w.observe(&h(250)), LinkEvent::Next);
        assert_eq!(w.observe(&h(3)), LinkEvent::Next);
        for s in 4..=14 {
            assert_eq!(w.observe(&h(s)), LinkEvent::Next);
        }
        assert_eq!(w.observe(&h(14)), LinkEvent::Repeat);
        assert_eq!(w.observe(&h(17)), LinkEvent::Lost(2));
        assert_eq!(w.observe(&h(16)), LinkEvent::Late);
        assert_eq!(w.observe(&h(18)), LinkEvent::Next);
        // Across the wrap of the 8-bit counter.
        let mut s = 18u8;
        for _ in 0..300 {
            s = s.wrapping_add(1);
            assert_eq!(w.observe(&h(s)), LinkEvent::Next);
        }
    }
}
