//! Other people's recordings into ours: MAVLink telemetry logs (`.tlog`, as QGroundControl and
//! MAVProxy write them: each frame preceded by its receive time as a big-endian u64 of
//! microseconds since the Unix epoch) and raw Oculus TCP dumps (messages back to back, no
//! times). Both parsers are push-bytes / pull-items, bounded and resynchronising.

use super::{RecordError, RecordWriter, Stream};
use crate::sonar::Framer;
use std::io::{Read, Write};

const STX_V2: u8 = 0xFD;
const STX_V1: u8 = 0xFE;

/// Splits a tlog into (time in microseconds, MAVLink frame) pairs.
#[derive(Debug, Default)]
pub struct TlogReader {
    buf: Vec<u8>,
    /// Bytes dropped while resynchronising.
    pub skipped_bytes: u64,
}

impl TlogReader {
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// The next entry, or `None` when more bytes are needed. A position that does not hold a
    /// plausible entry (a frame start 8 bytes on and a time after 2000-01-01) is skipped a
    /// byte at a time.
    pub fn next_entry(&mut self) -> Option<(u64, Vec<u8>)> {
        loop {
            if self.buf.len() < 10 {
                return None;
            }
            let t = u64::from_be_bytes(self.buf[..8].try_into().expect("8 bytes"));
            let stx = self.buf[8];
            let plausible_time = (946_684_800_000_000..4_102_444_800_000_000).contains(&t);
            let len = match stx {
                STX_V2 if plausible_time => {
                    if self.buf.len() < 11 {
                        return None;
                    }
                    12 + self.buf[9] as usize + if self.buf[10] & 1 != 0 { 13 } else { 0 }
                }
                STX_V1 if plausible_time => 8 + self.buf[9] as usize,
                _ => {
                    self.buf.drain(..1);
                    self.skipped_bytes += 1;
                    continue;
                }
            };
            if self.buf.len() < 8 + len {
                return None;
            }
            let frame = self.buf[8..8 + len].to_vec();
            self.buf.drain(..8 + len);
            return Some((t, frame));
        }
    }
}

/// What an import wrote.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImportSummary {
    pub records: u64,
    pub skipped_bytes: u64,
}

/// A tlog as a recording of the MAVLink stream; times become nanoseconds on the log's clock.
pub fn import_tlog<R: Read, W: Write>(mut input: R, output: RecordWriter<W>) -> Result<ImportSummary, RecordError> {
    let mut out = output;
    let mut tlog = TlogReader::default();
    let mut summary = ImportSummary::default();
    let mut chunk = vec![0u8; 1 << 16];
    let mut last_t = 0u64;
    loop {
        let n = input.read(&mut chunk).map_err(|source| RecordError::Io { path: "tlog".into(), source })?;
        tlog.push(&chunk[..n]);
        while let Some((t_us, frame)) = tlog.next_entry() {
            // Keep the recording's clock monotonic even where the log's wall clock stepped back.
            last_t = last_t.max(t_us.saturating_mul(1000));
            out.write(Stream::Mavlink, last_t, &frame)?;
            summary.records += 1;
        }
        if n == 0 {
            break;
        }
    }
    summary.skipped_bytes = tlog.skipped_bytes;
    out.flush()?;
    Ok(summary)
}

/// A raw Oculus TCP dump as a recording of the sonar stream: the dump has no times, so the
/// messages are spaced `interval_ns` apart from `start_ns`.
pub fn import_oculus_dump<R: Read, W: Write>(
    mut input: R,
    output: RecordWriter<W>,
    start_ns: u64,
    interval_ns: u64,
) -> Result<ImportSummary, RecordError> {
    let mut out = output;
    let mut framer = Framer::new();
    let mut summary = ImportSummary::default();
    let mut chunk = vec![0u8; 1 << 16];
    loop {
        let n = input.read(&mut chunk).map_err(|source| RecordError::Io { path: "oculus dump".into(), source })?;
        framer.push(&chunk[..n]);
        loop {
            match framer.next_frame() {
                Ok(Some(frame)) => {
                    out.write(Stream::OculusTcp, start_ns + summary.records * interval_ns, &frame)?;
                    summary.records += 1;
                }
                Ok(None) => break,
                Err(crate::sonar::FramingError::Garbage { skipped, .. }) => summary.skipped_bytes += skipped as u64,
                Err(crate::sonar::FramingError::Oversized { .. }) => summary.skipped_bytes += 2,
            }
        }
        if n == 0 {
            break;
        }
    }
    out.flush()?;
    Ok(summary)
}
