//! The companion's side of the conversation with ArduSub, as a pure state machine: it is told
//! what arrived and when (`handle`), and asked what is due (`poll`). It finds the autopilot by
//! its heartbeat, sends the companion's own heartbeat at 1 Hz, asks for the streams SLAM needs
//! with MAV_CMD_SET_MESSAGE_INTERVAL and checks that they arrive, keeps a TIMESYNC estimate of
//! the autopilot's clock, answers the autopilot's TIMESYNC requests, settles the EKF origin once
//! per boot (adopts an existing one, or sets the map's), and rate-limits STATUSTEXT.

use super::config::AutopilotConfig;
use crate::autopilot::output::{companion_heartbeat, status_texts};
use crate::overhead::Georeference;
use mavlink::MavHeader;
use mavlink::dialects::ardupilotmega as mav;
use std::collections::VecDeque;

/// The autopilot is considered gone after this long without its heartbeat.
const AUTOPILOT_TIMEOUT_S: f64 = 3.0;
/// How often stream rates are checked against what was asked.
const RATE_CHECK_S: f64 = 5.0;
const TIMESYNC_PERIOD_S: f64 = 10.0;
/// Wait for an answer to the origin request before setting ours.
const ORIGIN_QUERY_S: f64 = 2.0;
const ORIGIN_RETRY_S: f64 = 3.0;
/// STATUSTEXT: at most one a second; the same text not again within this long.
const STATUS_REPEAT_S: f64 = 10.0;
/// The operator's newest notices kept for the web view.
const TOLD_KEPT: usize = 20;

/// Something the operator or the log should hear about.
#[derive(Debug, Clone, PartialEq)]
pub struct Notice {
    pub severity: mav::MavSeverity,
    pub text: String,
    /// Also sent to the GCS as STATUSTEXT (otherwise only logged).
    pub to_operator: bool,
}

impl Notice {
    pub fn info(text: impl Into<String>) -> Self {
        Self { severity: mav::MavSeverity::MAV_SEVERITY_INFO, text: text.into(), to_operator: true }
    }
    pub fn warning(text: impl Into<String>) -> Self {
        Self { severity: mav::MavSeverity::MAV_SEVERITY_WARNING, text: text.into(), to_operator: true }
    }
    pub fn log(text: impl Into<String>) -> Self {
        Self { severity: mav::MavSeverity::MAV_SEVERITY_DEBUG, text: text.into(), to_operator: false }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotInfo {
    pub system_id: u8,
    pub component_id: u8,
    pub armed: bool,
    pub last_heartbeat_s: f64,
}

/// The EKF origin as the autopilot reported it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EkfOrigin {
    pub latitude_deg: f64,
    pub longitude_deg: f64,
    pub altitude_m: f64,
    /// Set by us (true) or found already set (false).
    pub ours: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum OriginState {
    /// Not asked yet in this autopilot session.
    Unknown,
    /// GPS_GLOBAL_ORIGIN requested at this time.
    Queried(f64),
    /// SET_GPS_GLOBAL_ORIGIN sent at this time.
    Setting(f64),
    Known(EkfOrigin),
}

/// One stream the companion asks for, and how it is arriving.
#[derive(Debug, Clone)]
pub struct RequestedStream {
    pub message_id: u32,
    pub name: &'static str,
    pub rate_hz: f64,
    requested_at: Option<f64>,
    window_start: f64,
    count: u64,
    /// The rate measured over the last check window.
    pub measured_hz: f64,
    /// Every message of the stream seen, and when the first and the last came.
    seen: u64,
    span: Option<(f64, f64)>,
}

impl RequestedStream {
    /// The mean rate over everything seen, Hz.
    pub fn mean_hz(&self) -> Option<f64> {
        let (a, b) = self.span?;
        (b > a && self.seen > 1).then(|| (self.seen - 1) as f64 / (b - a))
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TimesyncEstimate {
    /// Autopilot clock minus companion clock, nanoseconds.
    pub offset_ns: i64,
    pub round_trip_ns: i64,
}

/// The session with one autopilot: owned by the [`Companion`](super::core::Companion), told
/// every message that arrived and asked, at every step, what is due to go out.
pub struct AutopilotSession {
    config: AutopilotConfig,
    /// The map origin we would set, if there is a map.
    map_origin: Option<Georeference>,
    /// The autopilot found by its heartbeat, and whether its heartbeat has since stopped.
    pub autopilot: Option<AutopilotInfo>,
    lost: bool,
    /// The last boot time seen: one that goes back is a reboot (origin and streams again).
    last_boot_ms: Option<u32>,
    origin: OriginState,
    /// The streams asked for with MAV_CMD_SET_MESSAGE_INTERVAL, and how fast they came.
    pub streams: Vec<RequestedStream>,
    /// Fed from a recording: what goes out reaches no autopilot, so slow streams are not asked
    /// for again (another program may have recorded the log at its own rates), and there is no
    /// preflight check.
    pub replaying: bool,
    preflight: super::preflight::Preflight,
    /// The id of the last chunked STATUSTEXT.
    text_id: u16,
    /// The configured DVL position (x, y), which VISO_POS_X/Y must match.
    pub lever_arm: (f64, f64),
    /// When the next heartbeat, stream-rate check and TIMESYNC request are due.
    next_heartbeat: f64,
    next_rate_check: f64,
    next_timesync: f64,
    /// Our TIMESYNC request in flight (its ts1), and what the answers gave.
    pending_timesync: Option<i64>,
    pub timesync: TimesyncEstimate,
    /// Answers owed to the autopilot (its TIMESYNC requests), sent at the next poll.
    replies: Vec<mav::MavMessage>,
    /// Notices for the operator, sent as STATUSTEXT at most one a second, and what was sent in
    /// the last [`STATUS_REPEAT_S`] (not repeated).
    operator: VecDeque<Notice>,
    last_status: Option<f64>,
    recent_texts: VecDeque<(f64, String)>,
    /// Every notice (operator's and log's) since the caller last took them.
    pub notices: Vec<Notice>,
    /// What the operator was told last, oldest first.
    pub told: VecDeque<String>,
}

fn pressure_message(instance: u8) -> (u32, &'static str) {
    match instance {
        1 => (29, "SCALED_PRESSURE"),
        3 => (143, "SCALED_PRESSURE3"),
        _ => (137, "SCALED_PRESSURE2"),
    }
}

/// The autopilot's boot clock in the messages that carry it.
fn boot_time_ms(message: &mav::MavMessage) -> Option<u32> {
    match message {
        mav::MavMessage::ATTITUDE(m) => Some(m.time_boot_ms),
        mav::MavMessage::SYSTEM_TIME(m) => Some(m.time_boot_ms),
        _ => None,
    }
}

fn ns(t: f64) -> i64 {
    (t * 1e9).round() as i64
}

impl AutopilotSession {
    /// `magnetometer`: the SLAM's heading needs RAW_IMU too.
    pub fn new(config: AutopilotConfig, map_origin: Option<Georeference>, magnetometer: bool) -> Self {
        let (pid, pname) = pressure_message(config.pressure_instance);
        let stream = |message_id, name, rate_hz| RequestedStream {
            message_id,
            name,
            rate_hz,
            requested_at: None,
            window_start: 0.0,
            count: 0,
            measured_hz: 0.0,
            seen: 0,
            span: None,
        };
        let mut streams = vec![
            stream(30, "ATTITUDE", config.attitude_rate_hz),
            stream(116, "SCALED_IMU2", config.imu_rate_hz),
            stream(pid, pname, config.pressure_rate_hz),
        ];
        if magnetometer {
            streams.push(stream(27, "RAW_IMU", config.magnetometer_rate_hz));
        }
        Self {
            config,
            map_origin,
            autopilot: None,
            lost: false,
            last_boot_ms: None,
            origin: OriginState::Unknown,
            streams,
            replaying: false,
            preflight: Default::default(),
            text_id: 0,
            lever_arm: (0.0, 0.0),
            next_heartbeat: 0.0,
            next_rate_check: 0.0,
            next_timesync: 0.0,
            pending_timesync: None,
            timesync: TimesyncEstimate::default(),
            replies: Vec::new(),
            operator: VecDeque::new(),
            last_status: None,
            recent_texts: VecDeque::new(),
            notices: Vec::new(),
            told: VecDeque::new(),
        }
    }

    /// The system id the companion sends with: configured, or adopted from the autopilot.
    pub fn system_id(&self) -> Option<u8> {
        match self.config.system_id {
            0 => self.autopilot.map(|a| a.system_id),
            id => Some(id),
        }
    }

    pub fn component_id(&self) -> u8 {
        self.config.component_id
    }

    pub fn origin(&self) -> Option<EkfOrigin> {
        match self.origin {
            OriginState::Known(o) => Some(o),
            _ => None,
        }
    }

    /// Whether position estimates may go out: the autopilot is there, and the EKF origin is
    /// settled when there is a map to be georeferenced to.
    pub fn ready_for_estimates(&self, t: f64) -> bool {
        self.autopilot_alive(t) && (self.map_origin.is_none() || self.origin().is_some())
    }

    pub fn autopilot_alive(&self, t: f64) -> bool {
        self.autopilot.is_some_and(|a| t - a.last_heartbeat_s <= AUTOPILOT_TIMEOUT_S)
    }

    /// Queues a message for the operator (STATUSTEXT) and the log.
    pub fn say(&mut self, notice: Notice) {
        if notice.to_operator {
            self.operator.push_back(notice.clone());
            self.told.push_back(notice.text.clone());
            if self.told.len() > TOLD_KEPT {
                self.told.pop_front();
            }
        }
        self.notices.push(notice);
    }

    /// One message that arrived at `t` (companion seconds).
    pub fn handle(&mut self, t: f64, header: &MavHeader, message: &mav::MavMessage) {
        let from_autopilot = self.autopilot.is_some_and(|a| a.system_id as u32 == header.system_id);
        match message {
            mav::MavMessage::HEARTBEAT(h)
                if h.autopilot != mav::MavAutopilot::MAV_AUTOPILOT_INVALID
                    && h.mavtype != mav::MavType::MAV_TYPE_GCS
                    && header.system_id != 255 =>
            {
                let armed = h.base_mode.contains(mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                let info = AutopilotInfo {
                    system_id: header.system_id as u8,
                    component_id: header.component_id,
                    armed,
                    last_heartbeat_s: t,
                };
                match self.autopilot {
                    None => self.found(t, info, "found"),
                    Some(_) if self.lost => self.found(t, info, "back"),
                    Some(old) => {
                        if old.armed != armed {
                            self.say(Notice::log(if armed { "vehicle armed" } else { "vehicle disarmed" }));
                        }
                    }
                }
                self.autopilot = Some(info);
            }
            mav::MavMessage::PARAM_VALUE(v) if from_autopilot => self.preflight.answer(v),
            mav::MavMessage::GPS_GLOBAL_ORIGIN(o) if from_autopilot => {
                let known = self.origin();
                let (lat, lon, alt) = (o.latitude as f64 * 1e-7, o.longitude as f64 * 1e-7, o.altitude as f64 * 1e-3);
                let same = known.is_some_and(|k| (k.latitude_deg, k.longitude_deg, k.altitude_m) == (lat, lon, alt));
                let origin = EkfOrigin {
                    latitude_deg: lat,
                    longitude_deg: lon,
                    altitude_m: alt,
                    // The autopilot repeating the origin we set does not make it someone else's.
                    ours: matches!(self.origin, OriginState::Setting(_)) || (same && known.is_some_and(|k| k.ours)),
                };
                if !same {
                    self.say(Notice::info(format!(
                        "oislam: EKF origin {:.7} {:.7} ({})",
                        origin.latitude_deg,
                        origin.longitude_deg,
                        if origin.ours { "set from map" } else { "adopted" }
                    )));
                }
                self.origin = OriginState::Known(origin);
            }
            mav::MavMessage::TIMESYNC(ts) => {
                if ts.tc1 == 0 {
                    // A request (ArduPilot sends one every 10 s): answer with our clock.
                    self.replies.push(mav::MavMessage::TIMESYNC(mav::TIMESYNC_DATA {
                        tc1: ns(t),
                        ts1: ts.ts1,
                        target_system: header.system_id as u8,
                        target_component: header.component_id,
                    }));
                } else if Some(ts.ts1) == self.pending_timesync {
                    self.pending_timesync = None;
                    let now = ns(t);
                    self.timesync =
                        TimesyncEstimate { offset_ns: ts.tc1 - (ts.ts1 + now) / 2, round_trip_ns: now - ts.ts1 };
                    self.say(Notice::log(format!(
                        "timesync: autopilot clock {:+.3} s from ours, round trip {:.1} ms",
                        self.timesync.offset_ns as f64 * 1e-9,
                        self.timesync.round_trip_ns as f64 * 1e-6
                    )));
                }
            }
            mav::MavMessage::COMMAND_ACK(ack)
                if ack.command == mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && ack.result != mav::MavResult::MAV_RESULT_ACCEPTED =>
            {
                self.say(Notice::log(format!("SET_MESSAGE_INTERVAL answered {:?}", ack.result)));
            }
            _ => {}
        }
        if from_autopilot && let Some(boot_ms) = boot_time_ms(message) {
            if self.last_boot_ms.is_some_and(|last| boot_ms + 1000 < last) {
                self.say(Notice::warning("oislam: autopilot rebooted"));
                self.origin = OriginState::Unknown;
                for s in &mut self.streams {
                    s.requested_at = None;
                }
            }
            self.last_boot_ms = Some(boot_ms);
        }
        if from_autopilot {
            let id = mavlink::Message::message_id(message);
            if let Some(s) = self.streams.iter_mut().find(|s| s.message_id == id) {
                s.count += 1;
                s.seen += 1;
                s.span = Some(s.span.map_or((t, t), |(a, _)| (a, t)));
            }
        }
    }

    /// The streams SLAM reads, at the mean rates they came at (for a replay's one notice).
    pub fn stream_rates(&self) -> String {
        let rates: Vec<String> = self
            .streams
            .iter()
            .map(|s| match s.mean_hz() {
                Some(hz) => format!("{} {hz:.1} Hz", s.name),
                None => format!("{} absent", s.name),
            })
            .collect();
        format!("streams in the recording: {}", rates.join(", "))
    }

    fn found(&mut self, t: f64, info: AutopilotInfo, how: &str) {
        self.lost = false;
        self.say(Notice::log(format!("autopilot {how}: system {} component {}", info.system_id, info.component_id)));
        // Rates are asked again (a router or a reboot may have reset them); a known origin stays
        // until the autopilot is seen to reboot (its boot clock going back), which clears it.
        if self.origin().is_none() {
            self.origin = OriginState::Unknown;
        }
        for s in &mut self.streams {
            s.requested_at = None;
        }
        self.next_rate_check = t + RATE_CHECK_S;
        self.next_timesync = t;
    }

    /// Everything due at `t`, in sending order.
    pub fn poll(&mut self, t: f64) -> Vec<mav::MavMessage> {
        let mut out = std::mem::take(&mut self.replies);
        if t >= self.next_heartbeat && self.system_id().is_some() {
            out.push(companion_heartbeat());
            self.next_heartbeat = t + 1.0;
        }
        let Some(ap) = self.autopilot else { return out };
        if !self.autopilot_alive(t) {
            if !self.lost {
                self.lost = true;
                self.say(Notice::log(format!("autopilot lost: no heartbeat for {AUTOPILOT_TIMEOUT_S} s")));
            }
            return out;
        }
        let command = |command, p1: f32, p2: f32| {
            mav::MavMessage::COMMAND_LONG(mav::COMMAND_LONG_DATA {
                param1: p1,
                param2: p2,
                command,
                target_system: ap.system_id,
                target_component: ap.component_id,
                ..Default::default()
            })
        };
        if t >= self.next_rate_check {
            self.next_rate_check = t + RATE_CHECK_S;
            let mut slow = Vec::new();
            for s in &mut self.streams {
                let span = t - s.window_start;
                if span < RATE_CHECK_S * 0.5 {
                    continue;
                }
                s.measured_hz = s.count as f64 / span;
                s.window_start = t;
                s.count = 0;
                if s.measured_hz < 0.5 * s.rate_hz && !self.replaying {
                    slow.push(format!("{} {:.1}/{:.0} Hz", s.name, s.measured_hz, s.rate_hz));
                    s.requested_at = None;
                }
            }
            if !slow.is_empty() {
                self.say(Notice::log(format!("streams below the asked rate, asking again: {}", slow.join(", "))));
            }
        }
        for s in &mut self.streams {
            if s.requested_at.is_none() {
                out.push(command(
                    mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    s.message_id as f32,
                    (1e6 / s.rate_hz) as f32,
                ));
                s.requested_at = Some(t);
                s.window_start = t;
                s.count = 0;
            }
        }
        if !self.replaying {
            out.extend(self.preflight.requests(t, (ap.system_id, ap.component_id)));
            if let Some(wrong) = self.preflight.verdict(t, self.lever_arm) {
                if wrong.is_empty() {
                    self.say(Notice::info("oislam: preflight ok"));
                }
                for w in wrong {
                    self.say(Notice::warning(format!("oislam: {w}")));
                }
            }
        }
        if t >= self.next_timesync {
            self.next_timesync = t + TIMESYNC_PERIOD_S;
            self.pending_timesync = Some(ns(t));
            out.push(mav::MavMessage::TIMESYNC(mav::TIMESYNC_DATA {
                tc1: 0,
                ts1: ns(t),
                target_system: ap.system_id,
                target_component: ap.component_id,
            }));
        }
        match self.origin {
            OriginState::Unknown => {
                // MAV_CMD_REQUEST_MESSAGE for GPS_GLOBAL_ORIGIN (49): is one set already?
                out.push(command(mav::MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0));
                self.origin = OriginState::Queried(t);
            }
            OriginState::Queried(at) if t - at >= ORIGIN_QUERY_S => match self.map_origin {
                // A recording cannot answer: the origin we would set is taken as set.
                Some(g) if self.replaying => {
                    let deg = |v: f64| (v * 1e7).round() * 1e-7;
                    let (latitude_deg, longitude_deg) = (deg(g.latitude_deg), deg(g.longitude_deg));
                    self.origin =
                        OriginState::Known(EkfOrigin { latitude_deg, longitude_deg, altitude_m: 0.0, ours: true });
                    self.say(Notice::info(format!(
                        "oislam: EKF origin {latitude_deg:.7} {longitude_deg:.7} (set from map; a replay takes it as set)"
                    )));
                }
                Some(g) => {
                    out.push(set_origin(&g, ap.system_id, t));
                    self.origin = OriginState::Setting(t);
                }
                None => self.origin = OriginState::Unknown,
            },
            OriginState::Setting(at) if t - at >= ORIGIN_RETRY_S => {
                if let Some(g) = self.map_origin {
                    // Ours may have been lost, or the autopilot may hold one already (it then
                    // refuses ours, once per boot): ask for its origin as well.
                    out.push(command(mav::MavCmd::MAV_CMD_REQUEST_MESSAGE, 49.0, 0.0));
                    out.push(set_origin(&g, ap.system_id, t));
                    self.origin = OriginState::Setting(t);
                }
            }
            _ => {}
        }
        self.recent_texts.retain(|(at, _)| t - at < STATUS_REPEAT_S);
        if self.last_status.is_none_or(|l| t - l >= 1.0) {
            while let Some(n) = self.operator.pop_front() {
                if self.recent_texts.iter().any(|(_, s)| *s == n.text) {
                    continue;
                }
                // Longer texts go out in chunks (MAVLink 2), each text with its own id.
                self.text_id = self.text_id.checked_add(1).unwrap_or(1);
                out.extend(status_texts(n.severity, &n.text, self.text_id));
                self.recent_texts.push_back((t, n.text));
                self.last_status = Some(t);
                break;
            }
        }
        out
    }
}

/// The EKF origin at `g` (the sea surface) for autopilot `target`, sent at `t` seconds.
// The XML marks SET_GPS_GLOBAL_ORIGIN superseded (2025), but it is what ArduSub 4.5's
// handle_set_gps_global_origin takes; the command form is not relied on.
#[allow(deprecated)]
pub fn set_origin(g: &Georeference, target: u8, t: f64) -> mav::MavMessage {
    mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(mav::SET_GPS_GLOBAL_ORIGIN_DATA {
        latitude: (g.latitude_deg * 1e7).round() as i32,
        longitude: (g.longitude_deg * 1e7).round() as i32,
        // Millimetres; the sea surface.
        altitude: 0,
        target_system: target,
        time_usec: (t * 1e6) as u64,
    })
}

#[cfg(test)]
#[allow(deprecated)] // matches on SET_GPS_GLOBAL_ORIGIN, see set_origin
mod tests {
    use super::*;

    fn autopilot_heartbeat() -> (MavHeader, mav::MavMessage) {
        let h = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
        (
            h,
            crate::autopilot::MavlinkEncoder::message(&crate::autopilot::TelemetrySample::Heartbeat {
                time_boot_s: 0.0,
            })
            .1,
        )
    }

    fn map() -> Georeference {
        Georeference { latitude_deg: 40.746, longitude_deg: -74.0255, x_axis_heading_deg: 0.0 }
    }

    fn intervals(out: &[mav::MavMessage]) -> Vec<(u32, f32)> {
        out.iter()
            .filter_map(|m| match m {
                mav::MavMessage::COMMAND_LONG(c) if c.command == mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                    Some((c.param1 as u32, c.param2))
                }
                _ => None,
            })
            .collect()
    }

    #[test]
    fn finds_the_autopilot_asks_for_streams_and_sets_the_origin_once() {
        let mut s = AutopilotSession::new(AutopilotConfig::default(), Some(map()), false);
        // Heartbeat from the start; nothing else before the autopilot is heard.
        assert!(matches!(s.poll(0.0)[..], [mav::MavMessage::HEARTBEAT(_)]));
        let (h, hb) = autopilot_heartbeat();
        s.handle(0.5, &h, &hb);
        let out = s.poll(0.5);
        assert_eq!(intervals(&out), vec![(30, 40_000.0), (116, 40_000.0), (137, 100_000.0)]);
        assert!(out.iter().any(|m| matches!(m, mav::MavMessage::TIMESYNC(t) if t.tc1 == 0)));
        // With the heading from the magnetometer, RAW_IMU is asked too.
        let mut m = AutopilotSession::new(AutopilotConfig::default(), Some(map()), true);
        m.handle(0.5, &h, &hb);
        assert_eq!(intervals(&m.poll(0.5)).last(), Some(&(27, 100_000.0)));
        assert!(out.iter().any(
            |m| matches!(m, mav::MavMessage::COMMAND_LONG(c) if c.command == mav::MavCmd::MAV_CMD_REQUEST_MESSAGE && c.param1 == 49.0)
        ));
        assert!(!s.ready_for_estimates(0.5), "no estimates before the origin");
        // No GPS_GLOBAL_ORIGIN came back within 2 s: set the map's.
        s.handle(1.5, &h, &hb);
        let out = s.poll(2.6);
        let set: Vec<_> = out.iter().filter(|m| matches!(m, mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(_))).collect();
        assert_eq!(set.len(), 1);
        if let mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(o) = set[0] {
            assert_eq!((o.latitude, o.longitude, o.altitude), (407_460_000, -740_255_000, 0));
        }
        let echo = mav::MavMessage::GPS_GLOBAL_ORIGIN(mav::GPS_GLOBAL_ORIGIN_DATA {
            latitude: 407_460_000,
            longitude: -740_255_000,
            altitude: 0,
            time_usec: 0,
        });
        s.handle(2.7, &h, &echo);
        assert!(s.origin().is_some_and(|o| o.ours));
        assert!(s.ready_for_estimates(2.7));
        // The autopilot repeating it (as ArduSub does when asked again) is still ours: one notice.
        s.handle(5.0, &h, &echo);
        assert!(s.origin().is_some_and(|o| o.ours));
        let said: Vec<&str> =
            s.notices.iter().filter(|n| n.text.contains("EKF origin")).map(|n| n.text.as_str()).collect();
        assert_eq!(said, vec!["oislam: EKF origin 40.7460000 -74.0255000 (set from map)"]);
        // Settled: no more origin messages.
        let later = s.poll(10.0);
        assert!(!later.iter().any(|m| matches!(m, mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(_))));
    }

    #[test]
    fn adopts_an_existing_origin_and_re_requests_slow_streams() {
        let mut s = AutopilotSession::new(AutopilotConfig::default(), Some(map()), false);
        let (h, hb) = autopilot_heartbeat();
        s.handle(0.0, &h, &hb);
        s.poll(0.0);
        let theirs = mav::MavMessage::GPS_GLOBAL_ORIGIN(mav::GPS_GLOBAL_ORIGIN_DATA {
            latitude: 407_470_000,
            longitude: -740_250_000,
            altitude: -1500,
            time_usec: 0,
        });
        s.handle(0.3, &h, &theirs);
        let o = s.origin().unwrap();
        assert!(!o.ours && (o.latitude_deg - 40.747).abs() < 1e-9 && (o.altitude_m + 1.5).abs() < 1e-9);
        // ATTITUDE arrives at 25 Hz, the others not at all: only those are asked again.
        let att = mav::MavMessage::ATTITUDE(mav::ATTITUDE_DATA::default());
        for k in 0..125 {
            s.handle(k as f64 * 0.04, &h, &att);
            if k % 25 == 0 {
                s.handle(k as f64 * 0.04, &h, &hb);
            }
        }
        let out = s.poll(5.0);
        assert_eq!(intervals(&out).iter().map(|i| i.0).collect::<Vec<_>>(), vec![116, 137]);
        assert!(!out.iter().any(|m| matches!(m, mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(_))), "the origin is theirs");
    }

    #[test]
    fn a_lost_heartbeat_keeps_the_origin_a_reboot_clears_it_and_a_refused_set_asks_again() {
        let mut s = AutopilotSession::new(AutopilotConfig::default(), Some(map()), false);
        let (h, hb) = autopilot_heartbeat();
        let att = |ms| mav::MavMessage::ATTITUDE(mav::ATTITUDE_DATA { time_boot_ms: ms, ..Default::default() });
        s.handle(0.0, &h, &hb);
        s.handle(0.0, &h, &att(600_000));
        s.poll(0.0);
        let theirs = mav::MavMessage::GPS_GLOBAL_ORIGIN(mav::GPS_GLOBAL_ORIGIN_DATA {
            latitude: 407_460_000,
            longitude: -740_255_000,
            ..Default::default()
        });
        s.handle(0.5, &h, &theirs);
        assert!(s.origin().is_some());
        // Heartbeats lost for 5 s (a lossy link), then back: the origin is still known.
        s.poll(4.0);
        assert!(!s.autopilot_alive(4.0));
        s.handle(5.0, &h, &hb);
        s.handle(5.0, &h, &att(605_000));
        assert!(s.origin().is_some() && s.ready_for_estimates(5.0));
        // The boot clock starts again: a reboot, and the origin must be settled anew.
        s.handle(6.0, &h, &att(2_000));
        assert!(s.origin().is_none());
        s.poll(6.0);
        // Ours is refused (the autopilot got one elsewhere): every retry also asks for theirs.
        s.handle(8.0, &h, &hb);
        s.poll(8.1);
        s.handle(11.0, &h, &hb);
        let retry = s.poll(11.2);
        assert!(retry.iter().any(|m| matches!(m, mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(_))));
        assert!(retry.iter().any(
            |m| matches!(m, mav::MavMessage::COMMAND_LONG(c) if c.command == mav::MavCmd::MAV_CMD_REQUEST_MESSAGE && c.param1 == 49.0)
        ));
    }

    #[test]
    fn answers_timesync_and_measures_the_offset() {
        let mut s = AutopilotSession::new(AutopilotConfig::default(), None, false);
        let (h, hb) = autopilot_heartbeat();
        s.handle(0.0, &h, &hb);
        let ts1 = s
            .poll(1.0)
            .iter()
            .find_map(|m| match m {
                mav::MavMessage::TIMESYNC(t) => Some(t.ts1),
                _ => None,
            })
            .unwrap();
        // The autopilot's clock is 100 s ahead; the answer comes 10 ms later.
        let answer =
            mav::MavMessage::TIMESYNC(mav::TIMESYNC_DATA { tc1: ts1 + 100_005_000_000, ts1, ..Default::default() });
        s.handle(1.01, &h, &answer);
        assert_eq!(s.timesync.round_trip_ns, 10_000_000);
        assert_eq!(s.timesync.offset_ns, 100_000_000_000);
        // The autopilot's own request is answered with our clock, its ts1 echoed.
        let request = mav::MavMessage::TIMESYNC(mav::TIMESYNC_DATA { tc1: 0, ts1: 42, ..Default::default() });
        s.handle(2.0, &h, &request);
        let reply = s.poll(2.0);
        assert!(
            reply.iter().any(|m| matches!(m, mav::MavMessage::TIMESYNC(t) if t.ts1 == 42 && t.tc1 == 2_000_000_000))
        );
    }

    #[test]
    fn status_texts_are_rate_limited_and_not_repeated() {
        let mut s = AutopilotSession::new(AutopilotConfig::default(), None, false);
        let (h, hb) = autopilot_heartbeat();
        s.handle(0.0, &h, &hb);
        for _ in 0..5 {
            s.say(Notice::warning("oislam: sonar silent for 3 s"));
        }
        s.say(Notice::info("oislam: sonar pinging"));
        s.say(Notice::log("only for the log"));
        let texts = |out: Vec<mav::MavMessage>| -> Vec<String> {
            out.into_iter()
                .filter_map(|m| match m {
                    mav::MavMessage::STATUSTEXT(t) => Some(t.text.to_str().unwrap().to_string()),
                    _ => None,
                })
                .collect()
        };
        let mut sent = Vec::new();
        for k in 0..30 {
            let t = k as f64 * 0.1;
            s.handle(t, &h, &hb);
            let got = texts(s.poll(t));
            assert!(got.len() <= 1, "at most one STATUSTEXT per poll");
            sent.extend(got);
        }
        assert_eq!(sent, vec!["oislam: sonar silent for 3 s", "oislam: sonar pinging"]);
    }
}
