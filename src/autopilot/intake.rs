//! MAVLink intake: push bytes, pull decoded messages (framing separate from transports), and
//! the conversion of ArduSub's messages back into samples. Resynchronises after garbage; a
//! frame whose checksum fails costs one byte, not the stream.

use super::samples::{AttitudeSample, DvlSample, ImuSample, PressureSample, TelemetrySample};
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
    pub frames: u64,
}

impl MavlinkFramer {
    pub fn new() -> Self {
        Self::default()
    }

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

/// Maps the autopilot's boot clock to the companion's monotonic clock by the smallest
/// observed (arrival - boot time): the transport latency's lower bound.
#[derive(Debug, Clone, Copy, Default)]
pub struct BootClock {
    offset: Option<f64>,
}

impl BootClock {
    /// Feeds one message's boot time with its arrival time (both seconds); returns the time of
    /// validity on the monotonic clock.
    pub fn to_monotonic(&mut self, time_boot_s: f64, arrival_s: f64) -> f64 {
        let d = arrival_s - time_boot_s;
        let off = self.offset.map_or(d, |o| o.min(d));
        self.offset = Some(off);
        time_boot_s + off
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
}
