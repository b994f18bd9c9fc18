//! The companion's deterministic core: everything `oislam run` does between its sockets. It is
//! fed what arrived (the same records a recording holds) and the passing of time, and answers
//! with the bytes to send to the autopilot and the estimate that went out. The live runtime and
//! `oislam replay` drive the same core; only the source of records and of time differs.

use super::config::{CompanionConfig, OutputMessage};
use super::estimate::{Candidate, EstimateStats, EstimateStream};
use super::session::{AutopilotSession, Notice};
use super::view::{
    self, EkfView, HypothesisView, LiveView, LocalisationView, OiFactorView, SonarView, StatusView, Track,
};
use crate::autopilot::MavlinkEncoder;
use crate::autopilot::output::PositionEstimate;
use crate::clock::StageClock;
use crate::geometry::{Mat3, Point2, Pose2};
use crate::overhead::Georeference;
use crate::overhead::OverheadSource;
use crate::record::Stream;
use crate::slam::compass::{HeadingSource, HeadingStatus};
use crate::slam::localise::{Decision, LocalisationState};
use crate::slam::offline::{Feeder, MapAiding, OfflineRun};
use crate::sonar::protocol::StatusMessage;
use mavlink::dialects::ardupilotmega as mav;

/// DVL silence after which the estimate is called degraded.
const DVL_SILENCE_S: f64 = 2.0;
/// How often the runtime (and the replay) ticks the core.
pub const TICK_S: f64 = 0.02;
/// No tick estimate this close before a ping is due.
const PING_GUARD_S: f64 = 0.03;
/// Not two estimates closer than EKF3's 20 ms ExtNav interval.
const MIN_ESTIMATE_INTERVAL_S: f64 = 0.02;
/// The web view's estimate rate is over this much of the latest estimates.
const ESTIMATE_RATE_WINDOW_S: f64 = 10.0;

/// What one step produced.
#[derive(Debug, Default)]
pub struct Step {
    /// MAVLink 2 frames for the autopilot link, concatenated.
    pub to_autopilot: Vec<u8>,
    pub estimate: Option<PositionEstimate>,
}

#[derive(Debug, Clone, Copy, Default)]
struct SonarHealth {
    last_ping: Option<f64>,
    /// Smoothed time between pings: when the next one is due.
    ping_interval: Option<f64>,
    pinging: bool,
    temperature_state: u32,
    transmit_failure: bool,
}

/// The companion between its sockets: one per process, owned by the core thread (live) or the
/// replay loop. Everything it knows arrives through [`Companion::on_record`] and
/// [`Companion::on_tick`]; everything it says goes out in the returned [`Step`].
pub struct Companion {
    /// The records' one way into SLAM: framing, the autopilot's clock, dead reckoning, the
    /// compass, the driver and the overhead-image worker.
    feeder: Feeder,
    /// The autopilot as a peer: its identity, heartbeats, stream requests, the EKF origin,
    /// the preflight check, the operator's messages (STATUSTEXT).
    pub session: AutopilotSession,
    /// The gate in front of EKF3: rate, NaN, jumps held or sent as resets.
    estimates: EstimateStream,
    /// MAVLink 2 framing (signed when the configuration holds a key) of what goes out.
    encoder: MavlinkEncoder,
    config: CompanionConfig,
    /// The map's georeference: the SLAM frame's origin, to move estimates into the EKF's.
    map: Option<Georeference>,
    /// From the configured pressure sensor, metres; the estimate's depth.
    depth: Option<f64>,
    /// ATTITUDE's roll and pitch, passed through in the estimate.
    attitude: (f64, f64),
    /// The latest keyframe's marginal covariance, recomputed when a keyframe is made.
    keyframe_covariance: Option<Mat3>,
    /// The sonar's pings and status, for the operator's messages and the page.
    sonar: SonarHealth,
    /// When the DVL last reported (companion seconds), and whether its silence was told.
    last_dvl: Option<f64>,
    /// The DVL's last velocity (forward, starboard, down), for ODOMETRY.
    body_velocity: [f64; 3],
    dvl_degraded: bool,
    /// When the last estimate went out, and the latest time seen (records and ticks).
    last_estimate: Option<f64>,
    now: f64,
    /// What the web view shows of the estimates: their track and their recent times.
    track: Track,
    recent_estimates: std::collections::VecDeque<f64>,
    /// The latest EKF_STATUS_REPORT: when, its flags, its horizontal position variance.
    ekf: Option<(f64, mav::EkfStatusFlags, f32)>,
    /// The localisation's state last told.
    localisation_told: Option<LocalisationState>,
    gave_up_told: bool,
    /// The heading's status last told, and whether the pilot was told it is known.
    heading_told: Option<HeadingStatus>,
    heading_announced: bool,
}

impl Companion {
    pub fn new(mut config: CompanionConfig, clock: Box<dyn StageClock>) -> Self {
        config.slam = config.effective_slam();
        let map = config.map.as_ref().map(|m| m.georef);
        let mut feeder = Feeder::new(config.slam.clone(), clock);
        // With a map, SLAM lives in the map's frame from the initial fix on.
        if let Some(m) = &config.map {
            feeder.slam.set_initial_fix(m.initial_fix());
        }
        let magnetometer = config.slam.heading.source == HeadingSource::Magnetometer;
        let mut session = AutopilotSession::new(config.autopilot.clone(), map, magnetometer);
        let arm = &config.slam.dead_reckoning;
        session.lever_arm = (arm.dvl_x_m, arm.dvl_y_m);
        Self {
            feeder,
            session,
            estimates: EstimateStream::new(config.output.clone()),
            encoder: config.autopilot.signing_key().map_or_else(MavlinkEncoder::new, |k| MavlinkEncoder::signing(k, 0)),
            map,
            depth: None,
            attitude: (0.0, 0.0),
            keyframe_covariance: None,
            sonar: SonarHealth::default(),
            last_dvl: None,
            body_velocity: [0.0; 3],
            dvl_degraded: false,
            last_estimate: None,
            now: 0.0,
            track: Track::default(),
            recent_estimates: Default::default(),
            ekf: None,
            localisation_told: None,
            gave_up_told: false,
            heading_told: None,
            heading_announced: false,
            config,
        }
    }

    /// Adds the overhead-image factors from the configured map's mask and registration (loaded
    /// by the caller: the core does no I/O); `clock` times the aiding's stages on its own thread.
    pub fn aid_with_overhead_map(&mut self, source: OverheadSource, clock: Box<dyn StageClock>) {
        if let Some(m) = &self.config.map {
            self.feeder.aid(MapAiding { fix: m.initial_fix(), overhead: Some(source), clock });
        }
    }

    /// Bytes of `stream` that arrived at `t_ns` (companion monotonic nanoseconds).
    pub fn on_record(&mut self, stream: Stream, t_ns: u64, bytes: &[u8]) -> Step {
        let t = t_ns as f64 * 1e-9;
        self.now = self.now.max(t);
        let pings_before = self.feeder.pings();
        let fed = self.feeder.feed(stream, t_ns, bytes);
        for (header, message) in &fed.messages {
            self.session.handle(t, header, message);
            self.take_telemetry(t, message);
        }
        let pinged = self.feeder.pings() > pings_before;
        if pinged {
            if let Some(l) = self.sonar.last_ping.filter(|&l| t - l < 2.0) {
                let dt = t - l;
                self.sonar.ping_interval = Some(self.sonar.ping_interval.map_or(dt, |i| 0.8 * i + 0.2 * dt));
            }
            self.sonar.last_ping = Some(t);
            if !self.sonar.pinging {
                self.sonar.pinging = true;
                self.session.say(Notice::info("oislam: sonar pinging"));
            }
        }
        if stream == Stream::OculusStatus {
            self.take_sonar_status(bytes);
        }
        self.tell_heading();
        self.tell_localisation();
        let mut step = Step::default();
        if !fed.keyframes.is_empty() {
            self.keyframe_covariance = self.feeder.slam.latest_covariance();
        }
        // A ping (and a keyframe it made) is news: send it now rather than at the next tick.
        if pinged && self.last_estimate.is_none_or(|l| t - l >= MIN_ESTIMATE_INTERVAL_S) {
            step.estimate = self.estimate(t);
        }
        self.send(&mut step);
        step
    }

    /// Time has passed to `t_ns`: heartbeats, requests, the regular estimate.
    pub fn on_tick(&mut self, t_ns: u64) -> Step {
        let t = t_ns as f64 * 1e-9;
        self.now = self.now.max(t);
        let mut step = Step::default();
        if let Some(l) = self.sonar.last_ping
            && self.sonar.pinging
            && t - l > self.config.sonar.silence_timeout_s
        {
            self.sonar.pinging = false;
            self.session.say(Notice::warning(format!("oislam: sonar silent for {:.0} s", t - l)));
        }
        if let Some(l) = self.last_dvl
            && !self.dvl_degraded
            && t - l > DVL_SILENCE_S
        {
            self.dvl_degraded = true;
            self.session.say(Notice::warning("oislam: estimate degraded, no DVL"));
        }
        // Pings drive the estimates; ticks fill in so that none is more than the output period
        // (less a tick) apart, but not just before a ping is due, where they would push the
        // ping's own estimate under EKF3's 20 ms interval.
        let period = 1.0 / self.config.output.rate_hz;
        let ping_due = match (self.sonar.last_ping, self.sonar.ping_interval) {
            (Some(l), Some(i)) => (-0.05..PING_GUARD_S).contains(&(l + i - t)),
            _ => false,
        };
        if !ping_due && self.last_estimate.is_none_or(|l| t - l >= period - TICK_S) {
            step.estimate = self.estimate(t);
        }
        self.send(&mut step);
        step
    }

    fn send(&mut self, step: &mut Step) {
        let Some(sys) = self.session.system_id() else { return };
        let comp = self.session.component_id();
        let mut messages = self.session.poll(self.now);
        if let Some(e) = &step.estimate {
            messages.push(match self.config.output.message {
                OutputMessage::VisionPositionEstimate => e.message(),
                OutputMessage::Odometry => e.odometry_message(self.body_velocity),
            });
        }
        for m in &messages {
            step.to_autopilot.extend(self.encoder.encode_message((sys, comp), m));
        }
    }

    fn take_telemetry(&mut self, t: f64, message: &mav::MavMessage) {
        let a = &self.config.autopilot;
        let pressure_hpa = match (a.pressure_instance, message) {
            (1, mav::MavMessage::SCALED_PRESSURE(p)) => Some(p.press_abs),
            (2, mav::MavMessage::SCALED_PRESSURE2(p)) => Some(p.press_abs),
            (3, mav::MavMessage::SCALED_PRESSURE3(p)) => Some(p.press_abs),
            _ => None,
        };
        if let Some(p) = pressure_hpa.filter(|p| p.is_finite()) {
            self.depth = Some(((p as f64 * 100.0 - a.surface_pressure_pa) / (a.water_density * 9.80665)).max(0.0));
        }
        match message {
            mav::MavMessage::EKF_STATUS_REPORT(m) => self.ekf = Some((t, m.flags, m.pos_horiz_variance)),
            mav::MavMessage::ATTITUDE(m) if m.roll.is_finite() && m.pitch.is_finite() => {
                self.attitude = (m.roll as f64, m.pitch as f64)
            }
            mav::MavMessage::VISION_POSITION_DELTA(_) | mav::MavMessage::VISION_SPEED_ESTIMATE(_) => {
                if let mav::MavMessage::VISION_POSITION_DELTA(d) = message
                    && d.time_delta_usec > 0
                {
                    let dt = d.time_delta_usec as f64 * 1e-6;
                    self.body_velocity = d.position_delta.map(|v| v as f64 / dt);
                }
                self.last_dvl = Some(t);
                if self.dvl_degraded {
                    self.dvl_degraded = false;
                    self.session.say(Notice::info("oislam: DVL back"));
                }
            }
            _ => {}
        }
    }

    /// Until the heading is first known, what it waits for (each change once); then that it is
    /// known and the estimates start. Later restarts of the source are the log's: the gyro
    /// carries the heading through them and the graph's covariance says how well.
    fn tell_heading(&mut self) {
        let compass = &self.feeder.compass;
        let status = compass.status();
        if self.heading_told == Some(status) || status == HeadingStatus::NoAttitude {
            return;
        }
        let notice = match compass.stats.known_after_s {
            // Settling takes a second; a missing declination needs the pilot.
            None if status == HeadingStatus::NoDeclination => {
                Notice::warning(format!("oislam: no estimates yet: {}", status.describe()))
            }
            None => Notice::info(format!("oislam: no estimates yet: {}", status.describe())),
            Some(after) if !self.heading_announced => {
                self.heading_announced = true;
                let localising = self.feeder.localisation().is_some_and(|l| l.state() == LocalisationState::Localising);
                let then = if localising { "localising next" } else { "estimates start" };
                Notice::info(format!("oislam: heading known after {after:.1} s; {then}"))
            }
            Some(_) => Notice::log(format!("heading: {}", status.describe())),
        };
        self.session.say(notice);
        self.heading_told = Some(status);
    }

    /// The pilot hears each change of the localisation's state: what goes to EKF3 hangs on it.
    fn tell_localisation(&mut self) {
        let Some(l) = self.feeder.localisation() else { return };
        let state = l.state();
        let gave_up = l.report().events.last().is_some_and(|e| e.decision == Decision::GaveUp);
        if gave_up && !self.gave_up_told {
            self.gave_up_told = true;
            self.session.say(Notice::warning(
                "oislam: the map and the sonar disagree for good; dead reckoning from here, its sigma growing",
            ));
        }
        if self.localisation_told == Some(state) {
            return;
        }
        let told = self.localisation_told.replace(state);
        let last = l.report().events.last().map(|e| e.decision);
        self.session.say(match state {
            LocalisationState::Localising => {
                Notice::warning("oislam: localising in the map, no estimates until the sonar finds where it is")
            }
            LocalisationState::Localised if told.is_none() => Notice::info("oislam: localised by the initial fix"),
            LocalisationState::Localised if last == Some(Decision::Relocalised) => {
                Notice::warning("oislam: relocalised in the map; the estimate jumped (EKF3 reset)")
            }
            LocalisationState::Localised if last == Some(Decision::Confirmed) => {
                Notice::info("oislam: the map confirms the estimate")
            }
            LocalisationState::Localised => Notice::info("oislam: localised in the map; estimates start"),
            LocalisationState::Lost => {
                Notice::warning("oislam: the map and the sonar disagree; searching the map again")
            }
        });
    }

    fn take_sonar_status(&mut self, bytes: &[u8]) {
        let Ok(status) = StatusMessage::decode(bytes) else {
            self.session.say(Notice::log(format!("sonar status datagram of {} bytes ignored", bytes.len())));
            return;
        };
        let temperature = status.temperature_state();
        if temperature != self.sonar.temperature_state {
            self.session.say(match temperature {
                0 => Notice::info("oislam: sonar temperature ok"),
                1 => Notice::warning("oislam: sonar overheating, reduced ping rate"),
                _ => Notice::warning("oislam: sonar over max temperature, stopped"),
            });
            self.sonar.temperature_state = temperature;
        }
        if status.transmit_failure() != self.sonar.transmit_failure {
            self.sonar.transmit_failure = status.transmit_failure();
            self.session.say(if self.sonar.transmit_failure {
                Notice::warning("oislam: sonar transmit failure")
            } else {
                Notice::info("oislam: sonar transmitting again")
            });
        }
    }

    /// Offset of the map's georeference in the EKF origin's NED frame.
    fn origin_offset(&self) -> Point2 {
        match (self.map, self.session.origin()) {
            (Some(map), Some(o)) => {
                Georeference { latitude_deg: o.latitude_deg, longitude_deg: o.longitude_deg, x_axis_heading_deg: 0.0 }
                    .geodetic_to_ned(map.latitude_deg, map.longitude_deg)
            }
            _ => Point2::new(0.0, 0.0),
        }
    }

    fn estimate(&mut self, t: f64) -> Option<PositionEstimate> {
        if !self.session.ready_for_estimates(t) {
            return None;
        }
        // SLAM keeps the autopilot's pace, which a log played in fast outruns the wall clock by.
        let ts = self.feeder.time_at(t);
        let slam = &self.feeder.slam;
        // With a map, only a position in its frame goes out: none while the sonar is still
        // localising without a fix or after the pilot's coarse start (EKF3 then has no
        // position, which the pilot sees).
        let localising = self.feeder.localisation().is_some_and(|l| l.state() == LocalisationState::Localising);
        if self.map.is_some() && (!slam.is_anchored() || localising) {
            return None;
        }
        let dr = slam.dead_reckoning().pose_at(ts)?;
        let pose = slam.estimate_at(ts)?;
        // The last keyframe's marginal (the prior's before the first), widened by the dead
        // reckoning since.
        let base_cov = match slam.keyframes().last() {
            Some(_) => self.keyframe_covariance.unwrap_or_else(|| slam.prior_covariance()),
            None => slam.prior_covariance(),
        };
        let growth = slam.covariance_growth(ts)?;
        let floor = match &self.config.map {
            Some(_) => {
                let (m, y) =
                    (self.config.output.map_sigma_floor_m, self.config.output.map_sigma_floor_deg.to_radians());
                Mat3::from_diagonal(&crate::geometry::Tangent::new(m * m, m * m, y * y))
            }
            None => Mat3::zeros(),
        };
        // EKF3 takes the position of the point VISO_POS_X/Y names (the DVL, which shares the
        // parameters with the body odometry) and removes the lever arm itself.
        let arm = &self.config.slam.dead_reckoning;
        let offset = self.origin_offset() + Point2::new(arm.dvl_x_m, arm.dvl_y_m).rotate(pose.yaw);
        let candidate = Candidate {
            t,
            pose: Pose2::new(pose.x + offset.x, pose.y + offset.y, pose.yaw),
            dead_reckoning: dr,
            covariance: base_cov + growth + floor,
            depth: self.depth.unwrap_or(0.0),
            roll: self.attitude.0,
            pitch: self.attitude.1,
        };
        let e = self.estimates.next(candidate);
        if e.is_some() {
            self.last_estimate = Some(t);
            self.track.push(t, pose.translation());
            self.recent_estimates.push_back(t);
            while self.recent_estimates.front().is_some_and(|&f| f < t - ESTIMATE_RATE_WINDOW_S) {
                self.recent_estimates.pop_front();
            }
        }
        e
    }

    /// A whole snapshot for the web view.
    pub fn view(&self) -> LiveView {
        let slam = &self.feeder.slam;
        let keyframe_poses = (0..slam.keyframes().len()).map(|k| slam.values().at(k));
        let p = &slam.config().projection;
        let mount = Pose2::new(p.sonar_x_m, p.sonar_y_m, p.sonar_yaw_deg.to_radians());
        let fan = slam.keyframes().last().map_or_else(Vec::new, |kf| {
            view::fan_polygon(slam.values().at(slam.keyframes().len() - 1).compose(&mount), &kf.fan)
        });
        let (outcomes, stats) = self.feeder.overhead();
        let accepted: std::collections::BTreeSet<usize> = slam.global().accepted.iter().map(|m| m.key).collect();
        let oi_factors = outcomes
            .iter()
            .filter_map(|o| o.result.as_ref().ok())
            .map(|f| OiFactorView {
                key: f.measurement.key,
                at: view::map_point(f.measurement.pose.translation()),
                accepted: accepted.contains(&f.measurement.key),
            })
            .collect();
        let ts = self.feeder.time_of(self.now);
        let vehicle = slam.estimate_at(ts).map(|v| {
            let [n, e] = view::map_point(v.translation());
            [n, e, v.yaw.to_degrees() as f32]
        });
        let window = match (self.recent_estimates.front(), self.recent_estimates.back()) {
            (Some(a), Some(b)) if b > a => b - a,
            _ => 0.0,
        };
        LiveView {
            t_s: self.now,
            track: self.track.points().to_vec(),
            keyframes: keyframe_poses.clone().map(|k| view::map_point(k.translation())).collect(),
            vehicle,
            map_points: view::map_points(keyframe_poses.zip(slam.keyframes().iter().map(|k| k.points.as_slice()))),
            fan,
            oi_factors: view::newest_oi(oi_factors),
            localisation: self.feeder.localisation().map(|l| LocalisationView {
                state: l.state().describe(),
                hypotheses: l
                    .hypotheses()
                    .iter()
                    .map(|h| HypothesisView {
                        at: view::map_point(h.pose.translation()),
                        heading_deg: h.pose.yaw.to_degrees() as f32,
                        score: h.score as f32,
                    })
                    .collect(),
                accepted: l
                    .report()
                    .events
                    .iter()
                    .filter(|e| matches!(e.decision, Decision::Localised | Decision::Relocalised))
                    .map(|e| HypothesisView {
                        at: view::map_point(Point2::new(e.north_m, e.east_m)),
                        heading_deg: e.heading_deg as f32,
                        score: e.score as f32,
                    })
                    .collect(),
            }),
            status: StatusView {
                estimates_sent: self.estimates.stats.sent,
                estimate_rate_hz: if window > 0.0 { (self.recent_estimates.len() - 1) as f64 / window } else { 0.0 },
                resets: self.estimates.stats.resets,
                autopilot: self.session.autopilot_alive(self.now),
                ekf: self.ekf.map(|(t, flags, variance)| EkfView {
                    horizontal_position: flags.contains(mav::EkfStatusFlags::EKF_POS_HORIZ_ABS),
                    position_variance: variance,
                    age_s: self.now - t,
                }),
                sonar: SonarView {
                    pinging: self.sonar.pinging,
                    ping_rate_hz: self.sonar.ping_interval.filter(|&i| i > 0.0).map(|i| 1.0 / i),
                    temperature_state: self.sonar.temperature_state,
                    transmit_failure: self.sonar.transmit_failure,
                },
                dvl: match self.last_dvl {
                    None => "none yet",
                    Some(_) if self.dvl_degraded => "silent",
                    Some(_) => "ok",
                },
                heading: self.feeder.compass.status().describe(),
                keyframes: slam.keyframes().len(),
                oi_registered: stats.map_or(0, |s| s.registered),
                oi_rejected: stats.map_or(0, |s| s.rejected.values().sum()),
                oi_accepted: slam.global().stats.accepted,
            },
            notices: self.session.told.iter().cloned().collect(),
        }
    }

    pub fn estimate_stats(&self) -> EstimateStats {
        self.estimates.stats
    }

    /// Log lines and operator messages since the last call.
    pub fn take_notices(&mut self) -> Vec<Notice> {
        std::mem::take(&mut self.session.notices)
    }

    /// Ends the run: what `oislam slam` would have produced from the same records.
    pub fn finish(self, warnings: Vec<String>) -> OfflineRun {
        self.feeder.finish(warnings)
    }
}
