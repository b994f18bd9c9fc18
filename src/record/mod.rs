//! The recording format: one append-only file for everything the companion receives.
//!
//! ```text
//! file    = header record*
//! header  = "OISLAMREC\0" (10 bytes)  u16 version (=1)  u32 n  n bytes of UTF-8 JSON metadata
//!           u32 CRC-32 of the preceding header bytes
//! record  = u16 sync 0xC5A5  u8 stream  u8 flags (0)  u64 t_ns  u32 len  u32 CRC-32  len bytes
//!           (CRC over stream, flags, t_ns, len and the payload; all integers little-endian)
//! ```
//!
//! `t_ns` is the companion's monotonic clock when the bytes arrived. Streams: 1 MAVLink bytes
//! from the autopilot link, 2 Oculus TCP bytes, 3 Oculus UDP status datagrams (one datagram per
//! record), 4 simulator ground truth ([`GroundTruth`], simulation only). The metadata JSON
//! holds `created_unix_ns`, `tool` and free-form keys (world, seed, ...). A reader streams in
//! constant memory, treats a cut-off last record as the end (a power cut), and skips a damaged
//! record (a failing card, a bad copy): it resynchronises on the next record whose header and
//! CRC check and reports the skipped bytes with their offsets.

pub mod import;
mod reader;
mod recorder;
mod writer;

pub use reader::{DamagedRange, Record, RecordDecoder, RecordReader, damage_summary};
pub use recorder::Recorder;
pub use writer::RecordWriter;

use thiserror::Error;

pub const MAGIC: &[u8; 10] = b"OISLAMREC\0";
pub const VERSION: u16 = 1;
pub const SYNC: u16 = 0xC5A5;
pub const RECORD_HEADER_LEN: usize = 20;
/// Records larger than this are corruption (the largest Oculus message is a few MiB).
pub const MAX_RECORD_LEN: u32 = 32 << 20;
pub const MAX_METADATA_LEN: u32 = 1 << 20;

/// The streams a recording interleaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[repr(u8)]
pub enum Stream {
    Mavlink = 1,
    OculusTcp = 2,
    OculusStatus = 3,
    GroundTruth = 4,
    /// A request the pilot made on the page (JSON), recorded so that a replay follows it too.
    PilotRequest = 5,
}

impl Stream {
    pub fn from_u8(v: u8) -> Option<Stream> {
        Some(match v {
            1 => Stream::Mavlink,
            2 => Stream::OculusTcp,
            3 => Stream::OculusStatus,
            4 => Stream::GroundTruth,
            5 => Stream::PilotRequest,
            _ => return None,
        })
    }
}

#[derive(Debug, Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: not an oislam recording (bad magic)")]
    NotARecording { path: String },
    #[error("{path}: recording format version {version} is not supported (this build reads {VERSION})")]
    UnsupportedVersion { path: String, version: u16 },
    #[error("{path}: header is damaged: {reason}")]
    BadHeader { path: String, reason: String },
    #[error("{path}: {reason}")]
    Unreadable { path: String, reason: String },
}

/// One ground-truth sample: the true state in NED from the georeference origin.
/// Payload: u8 version (1), then f64 LE north, east, depth, roll, pitch, yaw (rad), surge,
/// sway (m/s), yaw rate (rad/s).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct GroundTruth {
    pub north: f64,
    pub east: f64,
    pub depth: f64,
    pub roll: f64,
    pub pitch: f64,
    pub yaw: f64,
    pub surge: f64,
    pub sway: f64,
    pub yaw_rate: f64,
}

impl GroundTruth {
    pub const LEN: usize = 1 + 9 * 8;

    pub fn encode(&self) -> Vec<u8> {
        let mut b = Vec::with_capacity(Self::LEN);
        b.push(1);
        for v in
            [self.north, self.east, self.depth, self.roll, self.pitch, self.yaw, self.surge, self.sway, self.yaw_rate]
        {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    pub fn decode(b: &[u8]) -> Option<Self> {
        if b.len() != Self::LEN || b[0] != 1 {
            return None;
        }
        let f = |i: usize| f64::from_le_bytes(b[1 + 8 * i..9 + 8 * i].try_into().expect("8 bytes"));
        Some(Self {
            north: f(0),
            east: f(1),
            depth: f(2),
            roll: f(3),
            pitch: f(4),
            yaw: f(5),
            surge: f(6),
            sway: f(7),
            yaw_rate: f(8),
        })
    }
}
