//! MAVLink intake: push bytes, pull decoded messages (framing separate from transports), and
//! the conversion of ArduSub's messages back into samples. Resynchronises after garbage; a
//! frame whose checksum fails costs one byte, not the stream.
#![warn(missing_docs)]

use super::samples::{AttitudeSample, DvlSample, ImuSample, PressureSample, RawImuSample, TelemetrySample};
use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MavHeader, MavlinkReader};

const STX_V2: u8 = 0xFD;
const STX_V1: u8 = 0xFE;
/// A MAVLink 2 frame is at most 280 bytes with its signature.
const MAX_FRAME: usize = 280;

/// Length of the frame that starts `buf` (from its header), if the header is in.
fn frame_len(buf: &[u8]) -> Option<usize> {
    match *buf.first()? {
        STX_V2 => Some(12 + *buf.get(1)? as usize + if buf.get(2)? & 0x01 != 0 { 13 } else { 0 }),
        STX_V1 => Some(8 + *buf.get(1)? as usize),
        _ => None,
    }
}

/// Splits a byte stream into MAVLink 1/2 frames and decodes them with the ArduPilot dialect.
#[derive(Debug, Default)]
pub struct MavlinkFramer {
    buf: Vec<u8>,
    /// Bytes dropped while searching for frames (garbage, bad checksums, unknown messages).
    pub skipped_bytes: u64,
    /// Frames decoded so far.
    pub frames: u64,
}

impl MavlinkFramer {
    /// A framer with nothing buffered.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes; [`MavlinkFramer::next_frame`] pulls what they complete.
    pub fn push(&mut self, bytes: &[u8]) {
        // Never hold more than a few frames of what earlier pushes left unread (the bytes just
        // pushed are all kept: a capture read in large chunks is whole frames).
        if self.buf.len() > 64 * MAX_FRAME && !self.buf.starts_with(&[STX_V2]) && !self.buf.starts_with(&[STX_V1]) {
            let keep = self.buf.len() - MAX_FRAME;
            self.skipped_bytes += keep as u64;
            self.buf.drain(..keep);
        }
        self.buf.extend_from_slice(bytes);
    }

    /// The whole, checksum-valid frame at the start of `buf`, decoded.
    fn decode_at(buf: &[u8]) -> Option<(MavHeader, MavMessage)> {
        let len = frame_len(buf)?;
        let v2 = buf[0] == STX_V2;
        let version = if v2 { mavlink::MavlinkVersion::V2 } else { mavlink::MavlinkVersion::V1 };
        let (header, message) = MavlinkReader::new(buf.get(..len)?).read_message::<MavMessage>(version).ok()?;
        // The reader resynchronises inside what it is given: a damaged frame at the start
        // could hand back a whole frame found behind it. Only the frame at the start counts.
        let (seq, ids, id) = if v2 {
            (buf[4], (buf[5], buf[6]), u32::from_le_bytes([buf[7], buf[8], buf[9], 0]))
        } else {
            (buf[2], (buf[3], buf[4]), buf[5] as u32)
        };
        use mavlink::Message;
        let at_start = header.sequence == seq
            && (header.system_id, header.component_id) == (ids.0 as u32, ids.1)
            && message.message_id() == id;
        at_start.then_some((header, message))
    }

    /// The next message, or `None` when more bytes are needed.
    pub fn next_message(&mut self) -> Option<(MavHeader, MavMessage)> {
        self.next_frame().map(|(_, header, message)| (header, message))
    }

    /// The next frame's bytes with its message, or `None` when more bytes are needed.
    pub fn next_frame(&mut self) -> Option<(Vec<u8>, MavHeader, MavMessage)> {
        loop {
            let start = self.buf.iter().position(|&b| b == STX_V2 || b == STX_V1);
            match start {
                Some(0) => {}
                Some(n) => {
                    self.skipped_bytes += n as u64;
                    self.buf.drain(..n);
                }
                None => {
                    self.skipped_bytes += self.buf.len() as u64;
                    self.buf.clear();
                    return None;
                }
            }
            let len = frame_len(&self.buf)?;
            if self.buf.len() < len {
                // A stray start byte can claim more bytes than have come; a whole valid frame
                // behind it shows that it was garbage.
                let later = (1..self.buf.len()).find(|&i| {
                    (self.buf[i] == STX_V2 || self.buf[i] == STX_V1) && Self::decode_at(&self.buf[i..]).is_some()
                })?;
                self.skipped_bytes += later as u64;
                self.buf.drain(..later);
                continue;
            }
            match Self::decode_at(&self.buf[..len]) {
                Some((header, message)) => {
                    let bytes = self.buf.drain(..len).collect();
                    self.frames += 1;
                    return Some((bytes, header, message));
                }
                None => {
                    // Not a frame here after all (or a damaged one): resume one byte on.
                    self.skipped_bytes += 1;
                    self.buf.drain(..1);
                }
            }
        }
    }
}

/// A PARAM_VALUE's parameter name, without the id's NUL padding ("" if it is not UTF-8).
pub fn param_name(v: &mavlink::dialects::ardupilotmega::PARAM_VALUE_DATA) -> &str {
    v.param_id.to_str().unwrap_or("").trim_end_matches('\0')
}

/// The sample a message carries, if it is one the companion uses.
pub fn sample_of(message: &MavMessage) -> Option<TelemetrySample> {
    let s = |ms: u32| ms as f64 * 1e-3;
    const G: f64 = 9.80665;
    Some(match message {
        MavMessage::HEARTBEAT(_) => TelemetrySample::Heartbeat { time_boot_s: f64::NAN },
        MavMessage::SYSTEM_TIME(m) => {
            TelemetrySample::SystemTime { time_boot_s: s(m.time_boot_ms), unix_time_us: m.time_unix_usec }
        }
        MavMessage::ATTITUDE(m) => TelemetrySample::Attitude(AttitudeSample {
            time_boot_s: s(m.time_boot_ms),
            roll: m.roll as f64,
            pitch: m.pitch as f64,
            yaw: m.yaw as f64,
            roll_rate: m.rollspeed as f64,
            pitch_rate: m.pitchspeed as f64,
            yaw_rate: m.yawspeed as f64,
        }),
        MavMessage::SCALED_IMU2(m) => TelemetrySample::Imu(ImuSample {
            time_boot_s: s(m.time_boot_ms),
            accel: [m.xacc, m.yacc, m.zacc].map(|v| v as f64 * G / 1e3),
            gyro: [m.xgyro, m.ygyro, m.zgyro].map(|v| v as f64 / 1e3),
        }),
        // ArduPilot's RAW_IMU: boot time in microseconds, milli-g, mrad/s, the calibrated field in
        // milligauss.
        MavMessage::RAW_IMU(m) => TelemetrySample::RawImu(RawImuSample {
            time_boot_s: m.time_usec as f64 * 1e-6,
            accel: [m.xacc, m.yacc, m.zacc].map(|v| v as f64 * G / 1e3),
            gyro: [m.xgyro, m.ygyro, m.zgyro].map(|v| v as f64 / 1e3),
            field: [m.xmag, m.ymag, m.zmag].map(|v| v as f64 / 1e3),
        }),
        MavMessage::SCALED_PRESSURE2(m) => TelemetrySample::Pressure(PressureSample {
            time_boot_s: s(m.time_boot_ms),
            pressure_pa: m.press_abs as f64 * 100.0,
            temperature_c: m.temperature as f64 / 100.0,
        }),
        MavMessage::VISION_POSITION_DELTA(m) => TelemetrySample::Dvl(DvlSample {
            // The DVL extension sends time_usec = 0: the arrival time stands for it.
            time_boot_s: f64::NAN,
            dt_s: m.time_delta_usec as f64 * 1e-6,
            position_delta: m.position_delta.map(|v| v as f64),
            angle_delta: m.angle_delta.map(|v| v as f64),
            confidence: m.confidence as f64,
        }),
        _ => return None,
    })
}

/// The SLAM's clock: the companion's monotonic clock from the autopilot's first message on,
/// paced by the autopilot's boot clock, which travels in the data (ATTITUDE.time_boot_ms). A
/// log played in faster than it was recorded therefore gives the times its replay gives.
///
/// Messages with a boot time are timed by it. Data without a time of its own (DVL reports,
/// pings) is timed from the recent boot times and the arrival since them, at the autopilot's
/// pace against the companion's clock over the last seconds (1 live, 4 for a log played at 4x).
#[derive(Debug, Clone, Default)]
pub struct AutopilotClock {
    /// Boot time minus this clock: set by the first message, moved at a reboot.
    boot_offset: Option<f64>,
    /// Recent (arrival, boot time) pairs.
    recent: std::collections::VecDeque<(f64, f64)>,
    /// The last time handed out: the clock never goes back.
    last: f64,
}

/// A boot time more than this behind the clock is a reboot: the clock carries on.
const REBOOT_S: f64 = 1.0;
/// The autopilot's pace is measured over this much arrival time...
const PACE_WINDOW_S: f64 = 10.0;
/// ...once there is at least this much of it.
const PACE_MIN_SPAN_S: f64 = 0.1;
/// Messages this recent say where the autopilot's clock is.
const ENVELOPE_S: f64 = 1.0;

impl AutopilotClock {
    /// Feeds one message's boot time with its arrival time (both seconds); returns its time
    /// of validity.
    pub fn observe(&mut self, time_boot_s: f64, arrival_s: f64) -> f64 {
        let now = self.predict(arrival_s).max(self.last);
        let offset = *self.boot_offset.get_or_insert(time_boot_s - now);
        if time_boot_s - offset < now - REBOOT_S {
            self.boot_offset = Some(time_boot_s - now);
            self.recent.clear();
        }
        self.recent.push_back((arrival_s, time_boot_s));
        while self.recent.front().is_some_and(|&(a, _)| a < arrival_s - PACE_WINDOW_S) {
            self.recent.pop_front();
        }
        let t = (time_boot_s - self.boot_offset.unwrap_or(offset)).max(self.last);
        self.last = t;
        t
    }

    /// The time of something that arrived at `arrival_s` and carries no time of its own. A
    /// function of the arrival alone: the sonar's and the autopilot's links reach the core
    /// through separate tasks, and a record handed over after later ones keeps its own time.
    pub fn at(&self, arrival_s: f64) -> f64 {
        self.predict(arrival_s)
    }

    /// The boot time at `arrival_s` by the messages of the last second, each carried forward
    /// at the autopilot's pace: the one that came quickest says it (the lower bound of the
    /// transport's latency, as NTP takes it), so one late message moves nothing.
    fn predict(&self, arrival_s: f64) -> f64 {
        let (Some(offset), Some(&(latest, _))) = (self.boot_offset, self.recent.back()) else { return arrival_s };
        let pace = self.pace();
        let boot = self
            .recent
            .iter()
            .rev()
            .take_while(|&&(a, _)| a >= latest - ENVELOPE_S)
            .map(|&(a, b)| b + pace * (arrival_s - a))
            .fold(f64::NEG_INFINITY, f64::max);
        boot - offset
    }

    /// Autopilot seconds per companion second.
    fn pace(&self) -> f64 {
        match (self.recent.front(), self.recent.back()) {
            (Some(&(a0, b0)), Some(&(a1, b1))) if a1 - a0 >= PACE_MIN_SPAN_S => {
                ((b1 - b0) / (a1 - a0)).clamp(0.05, 50.0)
            }
            _ => 1.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::autopilot::MavlinkEncoder;

    #[test]
    fn frames_survive_garbage_and_splitting() {
        let mut enc = MavlinkEncoder::new();
        let att = TelemetrySample::Attitude(AttitudeSample {
            time_boot_s: 12.5,
            roll: 0.0,
            pitch: 0.0,
            yaw: 1.0,
            roll_rate: 0.0,
            pitch_rate: 0.0,
            yaw_rate: 0.1,
        });
        let mut stream = vec![0xFD, 3, 0, 0xFE, 1, 2];
        stream.extend(enc.encode(&att));
        let mut bad = enc.encode(&att);
        bad[12] ^= 0xFF;
        stream.extend(bad);
        stream.extend(enc.encode(&att));
        let mut f = MavlinkFramer::new();
        let mut got = Vec::new();
        for b in stream.chunks(5) {
            f.push(b);
            while let Some((_, m)) = f.next_message() {
                got.push(sample_of(&m).unwrap());
            }
        }
        assert_eq!(got.len(), 2);
        assert!(matches!(got[0], TelemetrySample::Attitude(a) if (a.yaw - 1.0).abs() < 1e-6 && a.time_boot_s == 12.5));
        assert!(f.skipped_bytes > 0);
    }

    #[test]
    fn raw_imu_carries_milli_g_mrad_s_and_milligauss_on_the_boot_clock() {
        let mag = TelemetrySample::RawImu(RawImuSample {
            time_boot_s: 81.25,
            accel: [0.0, 0.0, -9.80665],
            gyro: [0.001, -0.002, 0.125],
            field: [0.215, -0.031, 0.402],
        });
        let mut f = MavlinkFramer::new();
        f.push(&MavlinkEncoder::new().encode(&mag));
        let (_, m) = f.next_message().unwrap();
        assert!(
            matches!(m, MavMessage::RAW_IMU(ref r) if (r.time_usec, r.zacc, r.zgyro, r.xmag, r.ymag, r.zmag) == (81_250_000, -1000, 125, 215, -31, 402))
        );
        assert_eq!(sample_of(&m), Some(mag));
    }
}

#[cfg(test)]
mod clock_tests {
    use super::AutopilotClock;

    #[test]
    fn the_clock_keeps_the_autopilot_s_pace_whatever_the_arrival_pace() {
        // Live: boot time 100 s ahead of arrival, 2-3 ms of latency.
        let mut live = AutopilotClock::default();
        for i in 0..100 {
            let boot = 100.0 + i as f64 * 0.04;
            let t = live.observe(boot, boot - 100.0 + 0.002 + (i % 2) as f64 * 0.001);
            assert!((t - (boot - 99.998)).abs() < 1e-9, "{i}: {t}");
        }
        let last_arrival = 99.0 * 0.04 + 0.003;
        // The quickest message of the last second says where the clock is: the 3 ms one is late.
        assert!((live.at(last_arrival + 0.01) - (last_arrival + 0.01)).abs() < 1e-4);
        // Four times faster: the same boot times arrive a quarter as far apart, and 10 ms of
        // arrival after a message is 40 ms of the autopilot's time.
        let mut fast = AutopilotClock::default();
        for i in 0..100 {
            let boot = 100.0 + i as f64 * 0.04;
            let t = fast.observe(boot, i as f64 * 0.01);
            assert!((t - i as f64 * 0.04).abs() < 1e-9, "{i}: {t}");
        }
        assert!((fast.at(0.99 + 0.0025) - (3.96 + 0.01)).abs() < 1e-9);
        // A reboot: the boot clock starts again and this clock carries on, never back.
        let before = fast.at(1.0);
        let t = fast.observe(2.0, 1.0);
        assert!(t >= before && (t - before).abs() < 1e-9, "{before} {t}");
        let t2 = fast.observe(2.04, 1.04);
        assert!((t2 - (t + 0.04)).abs() < 1e-9, "{t} {t2}");
    }
}
