//! Encoding of samples into MAVLink 2 frames exactly as a BlueOS vehicle delivers them: the
//! autopilot (sysid 1, compid 1) sends HEARTBEAT, SYSTEM_TIME, ATTITUDE, SCALED_IMU2, RAW_IMU
//! (its magnetometer) and SCALED_PRESSURE2; the Water Linked DVL extension posts VISION_POSITION_DELTA through
//! mavlink2rest with sysid 255, compid 0, `time_usec` 0 and the DVL's own interval.

use super::samples::TelemetrySample;
use mavlink::dialects::ardupilotmega as mav;
use mavlink::{MavHeader, MavlinkVersion};
use std::collections::HashMap;

pub const AUTOPILOT_SYSID: u8 = 1;
pub const AUTOPILOT_COMPID: u8 = 1;
pub const DVL_SYSID: u8 = 255;
pub const DVL_COMPID: u8 = 0;

const G: f64 = 9.80665;

/// Turns samples into MAVLink 2 frames, keeping one sequence counter per sender; signs them
/// (MAVLink 2 message signing) when given a key.
#[derive(Default)]
pub struct MavlinkEncoder {
    sequence: HashMap<(u8, u8), u8>,
    signing: Option<mavlink::SigningData>,
}

fn ms(t: f64) -> u32 {
    (t.max(0.0) * 1e3).round() as u32
}

fn sat_i16(v: f64) -> i16 {
    v.round().clamp(i16::MIN as f64, i16::MAX as f64) as i16
}

/// Each of `v` times `per_unit`, saturated to i16.
fn scaled(v: [f64; 3], per_unit: f64) -> [i16; 3] {
    v.map(|x| sat_i16(x * per_unit))
}

impl MavlinkEncoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// An encoder that signs every frame with `secret_key` on `link_id` (the signature's time
    /// stamp is the wall clock, as the MAVLink signing specification requires).
    pub fn signing(secret_key: [u8; 32], link_id: u8) -> Self {
        let config = mavlink::SigningConfig::new(secret_key, link_id, true, false);
        Self { sequence: HashMap::new(), signing: Some(mavlink::SigningData::from_config(config)) }
    }

    /// The sender and message ArduSub (or the DVL extension) would send for this sample.
    pub fn message(sample: &TelemetrySample) -> ((u8, u8), mav::MavMessage) {
        let ap = (AUTOPILOT_SYSID, AUTOPILOT_COMPID);
        match *sample {
            TelemetrySample::Heartbeat { .. } => (
                ap,
                mav::MavMessage::HEARTBEAT(mav::HEARTBEAT_DATA {
                    custom_mode: 19, // ArduSub MANUAL
                    mavtype: mav::MavType::MAV_TYPE_SUBMARINE,
                    autopilot: mav::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base_mode: mav::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                        | mav::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                        | mav::MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                        | mav::MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED,
                    system_status: mav::MavState::MAV_STATE_ACTIVE,
                    mavlink_version: 3,
                }),
            ),
            TelemetrySample::SystemTime { time_boot_s, unix_time_us } => (
                ap,
                mav::MavMessage::SYSTEM_TIME(mav::SYSTEM_TIME_DATA {
                    time_unix_usec: unix_time_us,
                    time_boot_ms: ms(time_boot_s),
                }),
            ),
            TelemetrySample::Attitude(a) => (
                ap,
                mav::MavMessage::ATTITUDE(mav::ATTITUDE_DATA {
                    time_boot_ms: ms(a.time_boot_s),
                    roll: a.roll as f32,
                    pitch: a.pitch as f32,
                    yaw: a.yaw as f32,
                    rollspeed: a.roll_rate as f32,
                    pitchspeed: a.pitch_rate as f32,
                    yawspeed: a.yaw_rate as f32,
                }),
            ),
            TelemetrySample::Imu(i) => {
                // milli-g and mrad/s, as ArduPilot scales SCALED_IMU*.
                let ([xacc, yacc, zacc], [xgyro, ygyro, zgyro]) = (scaled(i.accel, 1e3 / G), scaled(i.gyro, 1e3));
                (
                    ap,
                    mav::MavMessage::SCALED_IMU2(mav::SCALED_IMU2_DATA {
                        time_boot_ms: ms(i.time_boot_s),
                        xacc,
                        yacc,
                        zacc,
                        xgyro,
                        ygyro,
                        zgyro,
                        temperature: 3500,
                        ..Default::default()
                    }),
                )
            }
            TelemetrySample::RawImu(m) => {
                // milli-g, mrad/s and milligauss.
                let ([xacc, yacc, zacc], [xgyro, ygyro, zgyro], [xmag, ymag, zmag]) =
                    (scaled(m.accel, 1e3 / G), scaled(m.gyro, 1e3), scaled(m.field, 1e3));
                (
                    ap,
                    mav::MavMessage::RAW_IMU(mav::RAW_IMU_DATA {
                        time_usec: (m.time_boot_s.max(0.0) * 1e6).round() as u64,
                        xacc,
                        yacc,
                        zacc,
                        xgyro,
                        ygyro,
                        zgyro,
                        xmag,
                        ymag,
                        zmag,
                        ..Default::default()
                    }),
                )
            }
            TelemetrySample::Pressure(p) => (
                ap,
                mav::MavMessage::SCALED_PRESSURE2(mav::SCALED_PRESSURE2_DATA {
                    time_boot_ms: ms(p.time_boot_s),
                    press_abs: (p.pressure_pa / 100.0) as f32,
                    press_diff: 0.0,
                    temperature: sat_i16(p.temperature_c * 100.0),
                    temperature_press_diff: 0,
                }),
            ),
            TelemetrySample::Dvl(d) => (
                (DVL_SYSID, DVL_COMPID),
                mav::MavMessage::VISION_POSITION_DELTA(mav::VISION_POSITION_DELTA_DATA {
                    time_usec: 0,
                    time_delta_usec: (d.dt_s * 1e6).round() as u64,
                    angle_delta: d.angle_delta.map(|v| v as f32),
                    position_delta: d.position_delta.map(|v| v as f32),
                    confidence: d.confidence as f32,
                }),
            ),
        }
    }

    /// The MAVLink 2 frame for a sample.
    pub fn encode(&mut self, sample: &TelemetrySample) -> Vec<u8> {
        let (sender, msg) = Self::message(sample);
        self.encode_message(sender, &msg)
    }

    /// The MAVLink 2 frame of any message from `(system, component)`.
    pub fn encode_message(&mut self, (sys, comp): (u8, u8), msg: &mav::MavMessage) -> Vec<u8> {
        let seq = self.sequence.entry((sys, comp)).or_insert(0);
        let header = MavHeader { system_id: sys as _, component_id: comp, sequence: *seq };
        *seq = seq.wrapping_add(1);
        let mut out = Vec::with_capacity(64);
        mavlink::write_versioned_msg_signed(&mut out, MavlinkVersion::V2, header, msg, self.signing.as_ref())
            .expect("writing to a Vec");
        out
    }
}
