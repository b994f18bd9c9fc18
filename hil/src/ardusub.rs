//! An emulated ArduSub autopilot on a MAVLink link: heartbeat as a submarine with the
//! ArduPilot autopilot type, the sensor streams at ArduSub-like default rates and at the rates
//! a client asks for with MAV_CMD_SET_MESSAGE_INTERVAL, the DVL's VISION_POSITION_DELTA as the
//! BlueOS extension posts it, the parameter protocol over a parameter file, the EKF origin
//! (once per boot), TIMESYNC, the checks EKF3 applies to VISION_POSITION_ESTIMATE and
//! ODOMETRY, and EKF_STATUS_REPORT saying whether it holds a position from them. Every accepted
//! estimate is kept with the truth at its arrival.

use oislam::autopilot::intake::MavlinkFramer;
use oislam::autopilot::{MavlinkEncoder, TelemetrySample};
use oislam::geometry::{Point2, wrap_angle};
use oislam::overhead::Georeference;
use oislam::sim::vehicle::VehicleState;
use serde::Serialize;
use std::collections::HashMap;

use mavlink::dialects::ardupilotmega as mav;

/// ArduSub's default stream rates for a GCS link (Hz), before anyone asks.
fn default_rate_hz(message_id: u32) -> f64 {
    match message_id {
        30 => 10.0,            // ATTITUDE (EXTRA1)
        27 | 116 | 137 => 2.0, // RAW_IMU, SCALED_IMU2, SCALED_PRESSURE2 (RAW_SENS)
        2 => 1.0,              // SYSTEM_TIME
        193 => 1.0,            // EKF_STATUS_REPORT (EXTRA3)
        _ => 0.0,
    }
}

fn message_id_of(sample: &TelemetrySample) -> Option<u32> {
    match sample {
        TelemetrySample::Attitude(_) => Some(30),
        TelemetrySample::Imu(_) => Some(116),
        TelemetrySample::RawImu(_) => Some(27),
        TelemetrySample::Pressure(_) => Some(137),
        TelemetrySample::SystemTime { .. } => Some(2),
        TelemetrySample::Heartbeat { .. } | TelemetrySample::Dvl(_) => None,
    }
}

/// An estimate as EKF3 took it, with the truth when it arrived.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ReceivedEstimate {
    /// Wall seconds since the start of the run.
    pub wall_s: f64,
    pub sim_s: f64,
    pub north: f64,
    pub east: f64,
    pub yaw: f64,
    pub true_north: f64,
    pub true_east: f64,
    pub true_yaw: f64,
    pub reset_counter: u8,
    /// The sigmas the companion stated for north, east and yaw; NaN if none.
    pub north_sigma_m: f64,
    pub east_sigma_m: f64,
    pub yaw_sigma_rad: f64,
}

impl ReceivedEstimate {
    /// The horizontal position sigma stated, sqrt(var north + var east).
    pub fn position_sigma_m(&self) -> f64 {
        self.north_sigma_m.hypot(self.east_sigma_m)
    }

    /// North, east and yaw each within 3 of their stated sigmas of the truth.
    pub fn is_consistent(&self) -> bool {
        let yaw_error = (self.yaw - self.true_yaw).sin().atan2((self.yaw - self.true_yaw).cos());
        [(self.north - self.true_north, self.north_sigma_m), (self.east - self.true_east, self.east_sigma_m)]
            .into_iter()
            .chain([(yaw_error, self.yaw_sigma_rad)])
            .all(|(e, s)| e.abs() <= 3.0 * s)
    }
}

/// What an estimate's covariance (x, y, z, roll, pitch, yaw, upper triangle by rows) states.
#[derive(Debug, Clone, Copy)]
struct StatedSigmas {
    north_m: f64,
    east_m: f64,
    yaw_rad: f64,
}

impl StatedSigmas {
    fn of(covariance: &[f32; 21]) -> Self {
        let [n, e, yaw] = [0, 6, 20].map(|i| covariance[i] as f64);
        Self { north_m: n.sqrt(), east_m: e.sqrt(), yaw_rad: yaw.sqrt() }
    }
}

/// What EKF3 would have said about the companion's messages.
#[derive(Debug, Clone, Default, Serialize)]
pub struct EkfChecks {
    pub vision_position_estimates: u64,
    pub odometry: u64,
    pub rejected_non_finite: u64,
    /// ODOMETRY with frames other than LOCAL_FRD / BODY_FRD: EKF3 drops them silently.
    pub rejected_frames: u64,
    pub rejected_time_not_increasing: u64,
    /// From a system id the autopilot does not accept (not its own, not 255).
    pub rejected_sender: u64,
    /// Faster than EKF3's 20 ms ExtNav interval.
    pub too_fast: u64,
    pub before_origin: u64,
    pub resets: u64,
    pub companion_heartbeats: u64,
    /// The companion's heartbeat identity (system, component, type).
    pub companion_identity: Option<(u32, u8, String)>,
    pub interval_requests: Vec<(u32, f64)>,
    pub origin_sets: u64,
    pub origin_refused: u64,
    pub timesync_requests: u64,
    pub status_texts: Vec<(f64, String)>,
}

pub struct AutopilotEmulator {
    pub system_id: u8,
    encoder: MavlinkEncoder,
    framer: MavlinkFramer,
    /// Interval per message id, seconds (0 = off).
    intervals: HashMap<u32, f64>,
    last_sent: HashMap<u32, f64>,
    params: Vec<(String, f32)>,
    pub origin: Option<Georeference>,
    world_georef: Georeference,
    last_estimate: Option<(u64, u8, f64)>,
    next_heartbeat: f64,
    next_idle_heartbeat: f64,
    next_timesync: f64,
    pub received: Vec<ReceivedEstimate>,
    pub checks: EkfChecks,
    /// Frames for the companion, waiting for the transport.
    pub outbox: Vec<Vec<u8>>,
    boot_offset_s: f64,
}

/// Reads a `NAME,VALUE` parameter file (Mission Planner / MAVProxy format, `#` comments).
pub fn parse_params(text: &str) -> Result<Vec<(String, f32)>, String> {
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.split('#').next().unwrap_or("").trim();
        if line.is_empty() {
            continue;
        }
        let (name, value) = line
            .split_once(',')
            .or_else(|| line.split_once(char::is_whitespace))
            .ok_or_else(|| format!("line {}: {line:?} is not NAME,VALUE", i + 1))?;
        let value: f32 = value.trim().parse().map_err(|_| format!("line {}: {value:?} is not a number", i + 1))?;
        if name.len() > 16 {
            return Err(format!("line {}: {name} is longer than MAVLink's 16 characters", i + 1));
        }
        out.push((name.trim().to_string(), value));
    }
    Ok(out)
}

fn param_name(id: &mavlink::types::CharArray<16>) -> String {
    id.to_str().unwrap_or("").to_string()
}

impl AutopilotEmulator {
    pub fn new(params: Vec<(String, f32)>, world_georef: Georeference, boot_offset_s: f64) -> Self {
        Self {
            system_id: 1,
            encoder: MavlinkEncoder::new(),
            framer: MavlinkFramer::new(),
            intervals: HashMap::new(),
            last_sent: HashMap::new(),
            params,
            origin: None,
            world_georef,
            last_estimate: None,
            next_heartbeat: 0.0,
            next_idle_heartbeat: 0.0,
            next_timesync: 5.0,
            received: Vec::new(),
            checks: EkfChecks::default(),
            outbox: Vec::new(),
            boot_offset_s,
        }
    }

    fn send(&mut self, message: &mav::MavMessage) {
        let frame = self.encoder.encode_message((self.system_id, 1), message);
        self.outbox.push(frame);
    }

    /// Before the mission starts: only the heartbeat, on the wall clock.
    pub fn idle(&mut self, wall_s: f64) {
        if wall_s >= self.next_idle_heartbeat {
            self.next_idle_heartbeat = wall_s + 1.0;
            self.next_heartbeat = 0.0;
            self.telemetry(0.0, &[], false);
        }
    }

    /// Sensor samples of this simulation step, decimated to the stream rates in force.
    pub fn telemetry(&mut self, sim_t: f64, samples: &[TelemetrySample], dvl_dropout: bool) {
        if sim_t >= self.next_heartbeat {
            self.next_heartbeat = sim_t + 1.0;
            let (_, heartbeat) = MavlinkEncoder::message(&TelemetrySample::Heartbeat { time_boot_s: sim_t });
            self.send(&heartbeat);
        }
        if sim_t >= self.next_timesync {
            // ArduPilot's own TIMESYNC request every 10 s.
            self.next_timesync = sim_t + 10.0;
            let ts1 = ((sim_t + self.boot_offset_s) * 1e9) as i64;
            self.send(&mav::MavMessage::TIMESYNC(mav::TIMESYNC_DATA {
                tc1: 0,
                ts1,
                target_system: 0,
                target_component: 0,
            }));
        }
        self.ekf_status(sim_t);
        for sample in samples {
            match message_id_of(sample) {
                Some(id) => {
                    let interval = *self.intervals.entry(id).or_insert_with(|| {
                        let r = default_rate_hz(id);
                        if r > 0.0 { 1.0 / r } else { 0.0 }
                    });
                    let due = interval > 0.0 && self.last_sent.get(&id).is_none_or(|&l| sim_t - l >= interval - 1e-6);
                    if due {
                        self.last_sent.insert(id, sim_t);
                        self.outbox.push(self.encoder.encode(sample));
                    }
                }
                None if matches!(sample, TelemetrySample::Dvl(_)) && !dvl_dropout => {
                    self.outbox.push(self.encoder.encode(sample));
                }
                None => {}
            }
        }
    }

    /// EKF_STATUS_REPORT at its stream's rate: attitude, velocity and depth always (AHRS, DVL,
    /// barometer); a horizontal position, relative and absolute, while external navigation is
    /// fresh (an accepted estimate within the last second, after the origin). The emulator has
    /// no filter: the variance fields (ArduPilot's innovation test ratios) are sent as 0.
    fn ekf_status(&mut self, sim_t: f64) {
        const EKF_STATUS_REPORT: u32 = 193;
        let interval = *self.intervals.entry(EKF_STATUS_REPORT).or_insert(1.0 / default_rate_hz(EKF_STATUS_REPORT));
        if interval <= 0.0 || self.last_sent.get(&EKF_STATUS_REPORT).is_some_and(|&l| sim_t - l < interval - 1e-6) {
            return;
        }
        self.last_sent.insert(EKF_STATUS_REPORT, sim_t);
        use mav::EkfStatusFlags as F;
        let mut flags = F::EKF_ATTITUDE | F::EKF_VELOCITY_HORIZ | F::EKF_VELOCITY_VERT | F::EKF_POS_VERT_ABS;
        if self.origin.is_some() && self.received.last().is_some_and(|r| sim_t - r.sim_s < 1.0) {
            flags |= F::EKF_POS_HORIZ_REL | F::EKF_POS_HORIZ_ABS;
        }
        self.send(&mav::MavMessage::EKF_STATUS_REPORT(mav::EKF_STATUS_REPORT_DATA {
            velocity_variance: 0.0,
            pos_horiz_variance: 0.0,
            pos_vert_variance: 0.0,
            compass_variance: 0.0,
            terrain_alt_variance: 0.0,
            flags,
            airspeed_variance: 0.0,
        }));
    }

    /// Bytes from the companion.
    pub fn receive(&mut self, bytes: &[u8], wall_s: f64, sim_t: f64, truth: &VehicleState) {
        self.framer.push(bytes);
        while let Some((header, message)) = self.framer.next_message() {
            self.handle(&header, &message, wall_s, sim_t, truth);
        }
    }

    /// The true pose in NED from the EKF origin (north, east, yaw).
    fn truth_ned(&self, s: &VehicleState) -> (f64, f64, f64) {
        let ned = self.world_georef.local_to_ned(s.pose.translation());
        let yaw = wrap_angle(s.pose.yaw + self.world_georef.x_axis_heading_deg.to_radians());
        match self.origin {
            Some(o) => {
                let off = o.geodetic_to_ned(self.world_georef.latitude_deg, self.world_georef.longitude_deg);
                (ned.x + off.x, ned.y + off.y, yaw)
            }
            None => (ned.x, ned.y, yaw),
        }
    }

    #[allow(deprecated)]
    fn handle(
        &mut self,
        header: &mavlink::MavHeader,
        message: &mav::MavMessage,
        wall_s: f64,
        sim_t: f64,
        truth: &VehicleState,
    ) {
        let accepted_sender = header.system_id == self.system_id as u32 || header.system_id == 255;
        match message {
            mav::MavMessage::HEARTBEAT(h) => {
                self.checks.companion_heartbeats += 1;
                self.checks.companion_identity =
                    Some((header.system_id, header.component_id, format!("{:?}", h.mavtype)));
            }
            mav::MavMessage::COMMAND_LONG(c) => {
                let result = match c.command {
                    mav::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                        let id = c.param1 as u32;
                        let interval = match c.param2 {
                            v if v < 0.0 => 0.0,
                            0.0 => {
                                let r = default_rate_hz(id);
                                if r > 0.0 { 1.0 / r } else { 0.0 }
                            }
                            v => v as f64 * 1e-6,
                        };
                        self.checks.interval_requests.push((id, if interval > 0.0 { 1.0 / interval } else { 0.0 }));
                        self.intervals.insert(id, interval);
                        mav::MavResult::MAV_RESULT_ACCEPTED
                    }
                    mav::MavCmd::MAV_CMD_REQUEST_MESSAGE if c.param1 as u32 == 49 => {
                        if let Some(o) = self.origin {
                            self.send_origin(&o);
                        }
                        mav::MavResult::MAV_RESULT_ACCEPTED
                    }
                    _ => mav::MavResult::MAV_RESULT_UNSUPPORTED,
                };
                self.send(&mav::MavMessage::COMMAND_ACK(mav::COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                    ..Default::default()
                }));
            }
            mav::MavMessage::SET_GPS_GLOBAL_ORIGIN(o) => {
                let lat = o.latitude as f64 * 1e-7;
                let lon = o.longitude as f64 * 1e-7;
                if self.origin.is_some() {
                    self.checks.origin_refused += 1;
                    self.send(&oislam::autopilot::output::status_text(
                        mav::MavSeverity::MAV_SEVERITY_WARNING,
                        "EKF3: origin already set",
                    ));
                } else if (-90.0..=90.0).contains(&lat) && (-180.0..=180.0).contains(&lon) && (lat, lon) != (0.0, 0.0) {
                    self.checks.origin_sets += 1;
                    let g = Georeference { latitude_deg: lat, longitude_deg: lon, x_axis_heading_deg: 0.0 };
                    self.origin = Some(g);
                    self.send_origin(&g);
                }
            }
            mav::MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                self.checks.timesync_requests += 1;
                let tc1 = ((sim_t + self.boot_offset_s) * 1e9) as i64;
                self.send(&mav::MavMessage::TIMESYNC(mav::TIMESYNC_DATA {
                    tc1,
                    ts1: t.ts1,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                }));
            }
            mav::MavMessage::PARAM_REQUEST_LIST(_) => {
                for i in 0..self.params.len() {
                    self.send_param(i);
                }
            }
            mav::MavMessage::PARAM_REQUEST_READ(r) => {
                let i = if r.param_index >= 0 {
                    Some(r.param_index as usize).filter(|&i| i < self.params.len())
                } else {
                    let name = param_name(&r.param_id);
                    self.params.iter().position(|(n, _)| *n == name)
                };
                if let Some(i) = i {
                    self.send_param(i);
                }
            }
            mav::MavMessage::PARAM_SET(p) => {
                let name = param_name(&p.param_id);
                let i = match self.params.iter().position(|(n, _)| *n == name) {
                    Some(i) => i,
                    None => {
                        self.params.push((name, p.param_value));
                        self.params.len() - 1
                    }
                };
                self.params[i].1 = p.param_value;
                self.send_param(i);
            }
            mav::MavMessage::STATUSTEXT(s) => {
                let text = s.text.to_str().unwrap_or("").to_string();
                self.checks.status_texts.push((wall_s, text));
            }
            mav::MavMessage::VISION_POSITION_ESTIMATE(v) => {
                self.checks.vision_position_estimates += 1;
                self.take_estimate(
                    accepted_sender,
                    v.usec,
                    [v.x, v.y, v.z, v.yaw],
                    v.reset_counter,
                    StatedSigmas::of(&v.covariance),
                    wall_s,
                    sim_t,
                    truth,
                );
            }
            mav::MavMessage::ODOMETRY(o) => {
                self.checks.odometry += 1;
                if o.frame_id != mav::MavFrame::MAV_FRAME_LOCAL_FRD
                    || o.child_frame_id != mav::MavFrame::MAV_FRAME_BODY_FRD
                {
                    self.checks.rejected_frames += 1;
                    return;
                }
                let [w, x, y, z] = o.q;
                let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
                self.take_estimate(
                    accepted_sender,
                    o.time_usec,
                    [o.x, o.y, o.z, yaw],
                    o.reset_counter,
                    StatedSigmas::of(&o.pose_covariance),
                    wall_s,
                    sim_t,
                    truth,
                );
            }
            _ => {}
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn take_estimate(
        &mut self,
        accepted_sender: bool,
        usec: u64,
        xyzyaw: [f32; 4],
        reset_counter: u8,
        sigmas: StatedSigmas,
        wall_s: f64,
        sim_t: f64,
        truth: &VehicleState,
    ) {
        if !accepted_sender {
            self.checks.rejected_sender += 1;
            return;
        }
        if xyzyaw.iter().any(|v| !v.is_finite()) {
            self.checks.rejected_non_finite += 1;
            return;
        }
        if let Some((last_usec, last_reset, last_wall)) = self.last_estimate {
            if usec <= last_usec {
                self.checks.rejected_time_not_increasing += 1;
                return;
            }
            if wall_s - last_wall < 0.02 {
                self.checks.too_fast += 1;
            }
            if reset_counter != last_reset {
                self.checks.resets += 1;
            }
        }
        if self.origin.is_none() {
            self.checks.before_origin += 1;
        }
        self.last_estimate = Some((usec, reset_counter, wall_s));
        let (tn, te, tyaw) = self.truth_ned(truth);
        // As EKF3 does (CorrectExtNavForSensorOffset): the estimate is of the point at
        // VISO_POS_X/Y; the vehicle is that lever arm back.
        let arm =
            Point2::new(self.param("VISO_POS_X") as f64, self.param("VISO_POS_Y") as f64).rotate(xyzyaw[3] as f64);
        self.received.push(ReceivedEstimate {
            wall_s,
            sim_s: sim_t,
            north: xyzyaw[0] as f64 - arm.x,
            east: xyzyaw[1] as f64 - arm.y,
            yaw: xyzyaw[3] as f64,
            true_north: tn,
            true_east: te,
            true_yaw: tyaw,
            reset_counter,
            north_sigma_m: sigmas.north_m,
            east_sigma_m: sigmas.east_m,
            yaw_sigma_rad: sigmas.yaw_rad,
        });
    }

    fn param(&self, name: &str) -> f32 {
        self.params.iter().find(|(n, _)| n == name).map_or(0.0, |p| p.1)
    }

    fn send_origin(&mut self, g: &Georeference) {
        self.send(&mav::MavMessage::GPS_GLOBAL_ORIGIN(mav::GPS_GLOBAL_ORIGIN_DATA {
            latitude: (g.latitude_deg * 1e7).round() as i32,
            longitude: (g.longitude_deg * 1e7).round() as i32,
            altitude: 0,
            time_usec: 0,
        }));
    }

    fn send_param(&mut self, i: usize) {
        let (name, value) = self.params[i].clone();
        self.send(&mav::MavMessage::PARAM_VALUE(mav::PARAM_VALUE_DATA {
            param_value: value,
            param_count: self.params.len() as u16,
            param_index: i as u16,
            param_id: name.as_str().into(),
            param_type: mav::MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
    }
}
