//! The one TOML configuration of `oislam run`: the autopilot link, the sonar, the mountings,
//! the map, the output to EKF3, the recorder and the SLAM parameters. Unknown keys are errors
//! (with their line); impossible values are errors naming their key. `oislam config check`
//! prints every problem at once.

pub use crate::overhead::MapConfig;
use crate::slam::driver::SlamConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {}", problems.join("; "))]
    Invalid { path: String, problems: Vec<String> },
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutopilotConfig {
    /// `udpin:ADDR:PORT`, `udpout:ADDR:PORT`, `tcpin:ADDR:PORT`, `tcpout:ADDR:PORT` (BlueOS
    /// router endpoints, SITL) or `serial:DEVICE:BAUD`.
    pub connection: String,
    /// The vehicle's system id (0: adopt the autopilot's from its heartbeat). Never 255, the GCS's.
    pub system_id: u8,
    /// 197 = MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY.
    pub component_id: u8,
    /// Which SCALED_PRESSUREn carries the depth sensor (the Bar30 is usually the second baro).
    pub pressure_instance: u8,
    /// kg/m^3 (1025 sea water, 997 fresh): depth from pressure.
    pub water_density: f64,
    /// Air pressure at the surface, Pa: depth = (pressure - this) / (density g).
    pub surface_pressure_pa: f64,
    /// MAVLink 2 signing of everything sent, with the key the ground station tools derive from
    /// a passphrase (SHA-256 of it, as MAVProxy's and Mission Planner's `signing setup`); the
    /// same must be set up on the autopilot. None: unsigned.
    pub signing_passphrase: Option<String>,
    /// Requested rates (MAV_CMD_SET_MESSAGE_INTERVAL), Hz.
    pub attitude_rate_hz: f64,
    pub imu_rate_hz: f64,
    pub pressure_rate_hz: f64,
    /// RAW_IMU, asked only when the SLAM's heading comes from the magnetometer.
    pub magnetometer_rate_hz: f64,
}

impl Default for AutopilotConfig {
    fn default() -> Self {
        Self {
            connection: "udpin:0.0.0.0:14770".into(),
            system_id: 1,
            component_id: 197,
            pressure_instance: 2,
            water_density: 1025.0,
            surface_pressure_pa: 101_325.0,
            signing_passphrase: None,
            attitude_rate_hz: 25.0,
            imu_rate_hz: 25.0,
            pressure_rate_hz: 10.0,
            magnetometer_rate_hz: 10.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PingRate {
    Normal,
    High,
    Highest,
    Low,
    Lowest,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SonarConfig {
    /// The sonar's IPv4 address, or "auto" to take it from its status broadcasts.
    pub address: String,
    /// The Oculus's TCP data port (52100) and the UDP port its status broadcasts reach (52102).
    pub data_port: u16,
    pub status_port: u16,
    /// 1 = 750 kHz (130 deg), 2 = 1.2 MHz.
    pub master_mode: u8,
    /// The range asked of the sonar, metres, and its gain, percent.
    pub range_m: f64,
    pub gain_percent: f64,
    /// Gamma x 255.
    pub gamma: u8,
    pub ping_rate: PingRate,
    /// 256 or 512 beams across the fan.
    pub beams: u16,
    /// 0: the sonar computes it from the salinity.
    pub speed_of_sound_mps: f64,
    /// Parts per thousand (35 sea water, 0 fresh).
    pub salinity_ppt: f64,
    /// Re-send the fire message at least this often (the device's keep-alive).
    pub keepalive_s: f64,
    /// No ping for this long: reconnect.
    pub silence_timeout_s: f64,
}

impl Default for SonarConfig {
    fn default() -> Self {
        Self {
            address: "auto".into(),
            data_port: 52100,
            status_port: 52102,
            master_mode: 1,
            range_m: 30.0,
            gain_percent: 50.0,
            gamma: 127,
            ping_rate: PingRate::Low,
            beams: 512,
            speed_of_sound_mps: 0.0,
            salinity_ppt: 35.0,
            keepalive_s: 1.0,
            silence_timeout_s: 3.0,
        }
    }
}

impl SonarConfig {
    /// The SimpleFire configuration this section asks for: metres, simple return, 8-bit.
    pub fn fire(&self) -> crate::sonar::protocol::FireConfig {
        use crate::sonar::protocol::{FireConfig, flags};
        let mut f = FireConfig {
            master_mode: self.master_mode,
            ping_rate: match self.ping_rate {
                PingRate::Normal => 0,
                PingRate::High => 1,
                PingRate::Highest => 2,
                PingRate::Low => 3,
                PingRate::Lowest => 4,
            },
            gamma: self.gamma,
            flags: flags::RANGE_IN_METRES | flags::SIMPLE_RETURN | flags::GAIN_ASSIST,
            range: self.range_m,
            gain_percent: self.gain_percent,
            speed_of_sound: self.speed_of_sound_mps,
            salinity: self.salinity_ppt,
            ..FireConfig::default()
        };
        if self.beams == 512 {
            f.flags |= flags::BEAMS_512;
        }
        f
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputMessage {
    VisionPositionEstimate,
    Odometry,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// VISION_POSITION_ESTIMATE or ODOMETRY (with the DVL's velocity).
    pub message: OutputMessage,
    /// Estimates a second at least (pings send theirs at once; ticks fill in between).
    pub rate_hz: f64,
    /// A correction larger than this is sent as a reset (reset_counter incremented).
    pub reset_distance_m: f64,
    /// A correction beyond this many sigmas of the stated covariance is not sent without a reset.
    pub gate_sigmas: f64,
    /// Added to the stated sigmas of every estimate in a map's frame (metres, degrees): what
    /// the graph's marginal leaves out. Its overhead-image factors share one map and one way of
    /// registering to it, so their errors are not independent as the graph takes them; on
    /// ArduSub SITL whole routes the estimate after a run of them erred by up to 0.7 m and
    /// 2.5 deg where the marginal said 0.2 m and 0.7 deg.
    pub map_sigma_floor_m: f64,
    pub map_sigma_floor_deg: f64,
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            message: OutputMessage::VisionPositionEstimate,
            rate_hz: 10.0,
            reset_distance_m: 1.0,
            gate_sigmas: 3.0,
            map_sigma_floor_m: 0.3,
            map_sigma_floor_deg: 0.75,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Where each run's recording (`oislam-<unix time>.oisrec`) is written.
    pub directory: String,
    /// At most this long (s) of records may sit unwritten: what a power cut loses.
    pub flush_interval_s: f64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self { directory: "recordings".into(), flush_interval_s: 1.0 }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct CompanionConfig {
    /// The MAVLink link to ArduSub and what is asked of it.
    pub autopilot: AutopilotConfig,
    /// The Oculus: where it is and how it is fired.
    pub sonar: SonarConfig,
    /// Where the sonar sits on the vehicle (the SLAM's projection takes it from here).
    pub mounting: crate::sim::sonar::SonarMounting,
    /// The harbour's overhead map, georeference and initial fix: none, and the SLAM runs in
    /// its own frame without overhead-image factors.
    pub map: Option<MapConfig>,
    /// What goes to EKF3, how often, and when a correction is a reset.
    pub output: OutputConfig,
    pub recorder: RecorderConfig,
    /// The pilot's web page (`oislam run --http` overrides the address).
    pub http: super::web::HttpConfig,
    /// Every SLAM parameter (`[slam.*]`), as `oislam slam --config` takes them.
    pub slam: SlamConfig,
}

fn need(problems: &mut Vec<String>, ok: bool, message: String) {
    if !ok {
        problems.push(message);
    }
}

impl AutopilotConfig {
    /// The signing key: SHA-256 of the passphrase.
    pub fn signing_key(&self) -> Option<[u8; 32]> {
        use sha2::Digest;
        self.signing_passphrase.as_ref().map(|p| sha2::Sha256::digest(p.as_bytes()).into())
    }
}

impl CompanionConfig {
    /// The SLAM parameters as run: the sonar's mounting is configured once, in `[mounting]`.
    pub fn effective_slam(&self) -> SlamConfig {
        let mut slam = self.slam.clone();
        let p = &mut slam.projection;
        (p.sonar_x_m, p.sonar_y_m, p.sonar_yaw_deg) = (self.mounting.x_m, self.mounting.y_m, self.mounting.yaw_deg);
        slam
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: name.clone(), source })?;
        let mut c = Self::parse(&text, &name)?;
        // The map's files are named relative to the configuration file.
        if let Some(m) = &mut c.map {
            m.resolve_paths(path.parent().unwrap_or(Path::new(".")));
        }
        Ok(c)
    }

    pub fn parse(text: &str, name: &str) -> Result<Self, ConfigError> {
        let c: CompanionConfig =
            toml::from_str(text).map_err(|e| ConfigError::Parse { path: name.into(), message: e.to_string() })?;
        let problems = c.problems();
        if problems.is_empty() { Ok(c) } else { Err(ConfigError::Invalid { path: name.into(), problems }) }
    }

    /// Every impossible value, each naming its key.
    pub fn problems(&self) -> Vec<String> {
        let mut p = Vec::new();
        let a = &self.autopilot;
        if let Err(e) = super::link::Endpoint::parse(&a.connection) {
            p.push(format!("autopilot.connection: {e}"));
        }
        need(
            &mut p,
            !self.http.enabled || self.http.listen.parse::<std::net::SocketAddr>().is_ok(),
            format!("http.listen: {:?} is not an address and port (e.g. 0.0.0.0:8095)", self.http.listen),
        );
        need(
            &mut p,
            a.system_id != 255,
            "autopilot.system_id: 255 is the ground station's; use the vehicle's (1) or 0 to adopt it".into(),
        );
        need(
            &mut p,
            a.component_id != 0,
            "autopilot.component_id: 0 is not a component; 197 is VISUAL_INERTIAL_ODOMETRY".into(),
        );
        need(
            &mut p,
            (1..=3).contains(&a.pressure_instance),
            format!("autopilot.pressure_instance: {} is not 1, 2 or 3", a.pressure_instance),
        );
        need(
            &mut p,
            (990.0..=1050.0).contains(&a.water_density),
            format!("autopilot.water_density: {} kg/m^3 is not water", a.water_density),
        );
        need(
            &mut p,
            (80_000.0..=110_000.0).contains(&a.surface_pressure_pa),
            format!("autopilot.surface_pressure_pa: {} Pa is not air pressure at sea level", a.surface_pressure_pa),
        );
        if a.signing_passphrase.as_ref().is_some_and(|p| p.is_empty()) {
            p.push("autopilot.signing_passphrase: empty; leave it out for unsigned MAVLink".into());
        }
        for (k, v) in [
            ("attitude_rate_hz", a.attitude_rate_hz),
            ("imu_rate_hz", a.imu_rate_hz),
            ("pressure_rate_hz", a.pressure_rate_hz),
            ("magnetometer_rate_hz", a.magnetometer_rate_hz),
        ] {
            need(&mut p, (0.5..=100.0).contains(&v), format!("autopilot.{k}: {v} Hz is outside 0.5..=100"));
        }
        let s = &self.sonar;
        if s.address != "auto" && s.address.parse::<std::net::Ipv4Addr>().is_err() {
            p.push(format!("sonar.address: {:?} is neither \"auto\" nor an IPv4 address", s.address));
        }
        let max_range = if s.master_mode == 2 { 40.0 } else { 120.0 };
        need(
            &mut p,
            s.master_mode == 1 || s.master_mode == 2,
            format!("sonar.master_mode: {} is not 1 (750 kHz) or 2 (1.2 MHz)", s.master_mode),
        );
        need(
            &mut p,
            (0.1..=max_range).contains(&s.range_m),
            format!("sonar.range_m: {} m is beyond the M750d's {max_range} m in this mode", s.range_m),
        );
        need(
            &mut p,
            (0.0..=100.0).contains(&s.gain_percent),
            format!("sonar.gain_percent: {} is not 0..=100", s.gain_percent),
        );
        need(&mut p, s.beams == 256 || s.beams == 512, format!("sonar.beams: {} is not 256 or 512", s.beams));
        need(
            &mut p,
            s.speed_of_sound_mps == 0.0 || (1400.0..=1600.0).contains(&s.speed_of_sound_mps),
            format!("sonar.speed_of_sound_mps: {} is neither 0 (automatic) nor 1400..=1600", s.speed_of_sound_mps),
        );
        need(
            &mut p,
            (0.0..=45.0).contains(&s.salinity_ppt),
            format!("sonar.salinity_ppt: {} is not 0..=45", s.salinity_ppt),
        );
        need(
            &mut p,
            s.keepalive_s > 0.0 && s.keepalive_s <= 1.0,
            format!("sonar.keepalive_s: {} s; the fire must be re-sent at least once a second", s.keepalive_s),
        );
        need(
            &mut p,
            s.silence_timeout_s >= 1.0 && s.silence_timeout_s <= 30.0,
            format!("sonar.silence_timeout_s: {} is outside 1..=30 s", s.silence_timeout_s),
        );
        need(&mut p, s.data_port != 0 && s.status_port != 0, "sonar ports must not be 0".into());
        let m = &self.mounting;
        for (k, v) in [("x_m", m.x_m), ("y_m", m.y_m), ("z_m", m.z_m)] {
            if !(v.is_finite() && v.abs() <= 2.0) {
                p.push(format!("mounting.{k}: {v} m is not on a BlueROV2-sized vehicle"));
            }
        }
        if !(0.0..=60.0).contains(&m.tilt_deg) {
            p.push(format!("mounting.tilt_deg: {} is outside 0..=60 (downwards)", m.tilt_deg));
        }
        if let Some(map) = &self.map {
            p.extend(map.problems().into_iter().map(|m| format!("map.{m}")));
        }
        let o = &self.output;
        if !(4.0..=50.0).contains(&o.rate_hz) {
            p.push(format!("output.rate_hz: {} Hz; EKF3 wants at least 4 and takes at most 50", o.rate_hz));
        }
        if !(o.reset_distance_m > 0.0 && o.reset_distance_m.is_finite()) {
            p.push(format!("output.reset_distance_m: {} must be positive", o.reset_distance_m));
        }
        if !(o.gate_sigmas >= 1.0 && o.gate_sigmas <= 10.0) {
            p.push(format!("output.gate_sigmas: {} is outside 1..=10", o.gate_sigmas));
        }
        for (name, v) in [("map_sigma_floor_m", o.map_sigma_floor_m), ("map_sigma_floor_deg", o.map_sigma_floor_deg)] {
            if !(v >= 0.0 && v.is_finite()) {
                p.push(format!("output.{name}: {v} must be 0 or more"));
            }
        }
        let r = &self.recorder;
        if r.directory.is_empty() {
            p.push("recorder.directory: empty".into());
        }
        if !(r.flush_interval_s > 0.0 && r.flush_interval_s <= 1.0) {
            p.push(format!(
                "recorder.flush_interval_s: {} s; at most 1 s may be lost in a power cut",
                r.flush_interval_s
            ));
        }
        p
    }
}
