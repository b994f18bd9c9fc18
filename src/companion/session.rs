//! The companion's side of the conversation with ArduSub, as a pure state machine: it is told
//! what arrived and when (`handle`), and asked what is due (`poll`). It finds the autopilot by
//! its heartbeat, sends the companion's own heartbeat at 1 Hz, asks for the streams SLAM needs
//! with MAV_CMD_SET_MESSAGE_INTERVAL and checks that they arrive, keeps a TIMESYNC estimate of
//! the autopilot's clock, answers the autopilot's TIMESYNC requests, settles the EKF origin once
//! per boot (adopts an existing one, or sets the map's), and rate-limits STATUSTEXT.

use super::config::AutopilotConfig;
use crate::autopilot::output::{companion_heartbeat, status_text};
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
    pub requests: u32,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TimesyncEstimate {
    /// Autopilot clock minus companion clock, nanoseconds.
    pub offset_ns: i64,
    pub round_trip_ns: i64,
    pub exchanges: u64,
}

pub struct AutopilotSession {
    config: AutopilotConfig,
    /// The map origin we would set, if there is a map.
    map_origin: Option<Georeference>,
    pub autopilot: Option<AutopilotInfo>,
    lost: bool,
    origin: OriginState,
    pub streams: Vec<RequestedStream>,
    next_heartbeat: f64,
    next_rate_check: f64,
    next_timesync: f64,
    pending_timesync: Option<i64>,
    pub timesync: TimesyncEstimate,
    replies: Vec<mav::MavMessage>,
    operator: VecDeque<Notice>,
    last_status: Option<f64>,
    recent_texts: VecDeque<(f64, String)>,
    pub notices: Vec<Notice>,
}

fn pressure_message(instance: u8) -> (u32, &'static str) {
    match instance {
        1 => (29, "SCALED_PRESSURE"),
        3 => (143, "SCALED_PRESSURE3"),
        _ => (137, "SCALED_PRESSURE2"),
    }
}

fn ns(t: f64) -> i64 {
    (t * 1e9).round() as i64
}

impl AutopilotSession {
    pub fn new(config: AutopilotConfig, map_origin: Option<Georeference>) -> Self {
        let (pid, pname) = pressure_message(config.pressure_instance);
        let stream = |message_id, name, rate_hz| RequestedStream {
            message_id,
            name,
            rate_hz,
            requested_at: None,
            window_start: 0.0,
            count: 0,
            measured_hz: 0.0,
            requests: 0,
        };
        let streams = vec![
            stream(30, "ATTITUDE", config.attitude_rate_hz),
            stream(116, "SCALED_IMU2", config.imu_rate_hz),
            stream(pid, pname, config.pressure_rate_hz),
        ];
        Self {
            config,
            map_origin,
            autopilot: None,
            lost: false,
            origin: OriginState::Unknown,
            streams,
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
            mav::MavMessage::GPS_GLOBAL_ORIGIN(o) if from_autopilot => {
                let origin = EkfOrigin {
                    latitude_deg: o.latitude as f64 * 1e-7,
                    longitude_deg: o.longitude as f64 * 1e-7,
                    altitude_m: o.altitude as f64 * 1e-3,
                    ours: matches!(self.origin, OriginState::Setting(_)),
                };
                if self.origin() != Some(origin) {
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
                    self.timesync = TimesyncEstimate {
                        offset_ns: ts.tc1 - (ts.ts1 + now) / 2,
                        round_trip_ns: now - ts.ts1,
                        exchanges: self.timesync.exchanges + 1,
                    };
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
        if from_autopilot {
            let id = mavlink::Message::message_id(message);
            if let Some(s) = self.streams.iter_mut().find(|s| s.message_id == id) {
                s.count += 1;
            }
        }
    }

    fn found(&mut self, t: f64, info: AutopilotInfo, how: &str) {
        self.lost = false;
        self.say(Notice::log(format!("autopilot {how}: system {} component {}", info.system_id, info.component_id)));
        // A new autopilot session (or a reboot): rates and origin must be settled again.
        self.origin = OriginState::Unknown;
        for s in &mut self.streams {
            s.requested_at = None;
            s.requests = 0;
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
                s.requests += 1;
            }
        }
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
                if s.measured_hz < 0.5 * s.rate_hz {
                    slow.push(format!("{} {:.1}/{:.0} Hz", s.name, s.measured_hz, s.rate_hz));
                    s.requested_at = None;
                }
            }
            if !slow.is_empty() {
                self.say(Notice::log(format!("streams below the asked rate, asking again: {}", slow.join(", "))));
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
                Some(g) => {
                    out.push(self.set_origin(&g, ap.system_id, t));
                    self.origin = OriginState::Setting(t);
                }
                None => self.origin = OriginState::Unknown,
            },
            OriginState::Setting(at) if t - at >= ORIGIN_RETRY_S => {
                if let Some(g) = self.map_origin {
                    out.push(self.set_origin(&g, ap.system_id, t));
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
                out.push(status_text(n.severity, &n.text));
                self.recent_texts.push_back((t, n.text));
                self.last_status = Some(t);
                break;
            }
        }
        out
    }

    // The XML marks SET_GPS_GLOBAL_ORIGIN superseded (2025), but it is what ArduSub 4.5's
    // handle_set_gps_global_origin takes; the command form is not relied on.
    #[allow(deprecated)]
    fn set_origin(&self, g: &Georeference, target: u8, t: f64) -> mav::MavMessage {
        mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(mav::SET_GPS_GLOBAL_ORIGIN_DATA {
            latitude: (g.latitude_deg * 1e7).round() as i32,
            longitude: (g.longitude_deg * 1e7).round() as i32,
            // Millimetres; the sea surface.
            altitude: 0,
            target_system: target,
            time_usec: (t * 1e6) as u64,
        })
    }
}
