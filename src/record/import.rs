//! Other people's recordings into ours: MAVLink telemetry logs (`.tlog`, as QGroundControl and
//! MAVProxy write them: each frame preceded by its receive time as a big-endian u64 of
//! microseconds since the Unix epoch), raw MAVLink serial captures (frames back to back, no
//! container, no times: timed from the autopilot's own boot-time fields) and raw Oculus TCP
//! dumps (messages back to back, no times). Every parser is push-bytes / pull-items, bounded
//! and resynchronising.

use super::{RecordError, RecordWriter, Stream};
use crate::autopilot::intake::MavlinkFramer;
use crate::sonar::Framer;
use mavlink::dialects::ardupilotmega as mav;
use std::io::{Read, Write};

const STX_V2: u8 = 0xFD;
const STX_V1: u8 = 0xFE;

/// Splits a tlog into (time in microseconds, MAVLink frame) pairs.
#[derive(Debug, Default)]
pub struct TlogReader {
    buf: Vec<u8>,
    /// Bytes dropped while resynchronising.
    pub skipped_bytes: u64,
    ended: bool,
}

/// How far past a frame the next entry is looked for before the frame is taken as it claims.
const TLOG_LOOKAHEAD: usize = 1 << 16;

impl TlogReader {
    pub fn push(&mut self, bytes: &[u8]) {
        self.buf.extend_from_slice(bytes);
    }

    /// No more bytes will come: the last entry needs nothing after it.
    pub fn end(&mut self) {
        self.ended = true;
    }

    /// Whether an entry plausibly starts at `i` (a time after 2000-01-01 and a frame start),
    /// or None when the bytes are not in yet.
    fn entry_at(&self, i: usize) -> Option<bool> {
        let head = self.buf.get(i..i + 9)?;
        let t = u64::from_be_bytes(head[..8].try_into().expect("8 bytes"));
        Some((946_684_800_000_000..4_102_444_800_000_000).contains(&t) && (head[8] == STX_V2 || head[8] == STX_V1))
    }

    /// The next entry, or `None` when more bytes are needed. A position that does not hold a
    /// plausible entry is skipped a byte at a time. An entry ends where its frame says unless
    /// no entry starts there and one starts earlier: a damaged length then costs its own frame
    /// (which the MAVLink decoder rejects), not the entries behind it.
    pub fn next_entry(&mut self) -> Option<(u64, Vec<u8>)> {
        loop {
            if self.buf.len() < 11 {
                return None;
            }
            if self.entry_at(0) != Some(true) {
                self.buf.drain(..1);
                self.skipped_bytes += 1;
                continue;
            }
            let t = u64::from_be_bytes(self.buf[..8].try_into().expect("8 bytes"));
            let len = if self.buf[8] == STX_V2 {
                12 + self.buf[9] as usize + if self.buf[10] & 1 != 0 { 13 } else { 0 }
            } else {
                8 + self.buf[9] as usize
            };
            let claimed = 8 + len;
            let end = match self.entry_at(claimed) {
                Some(true) => claimed,
                // The frame, or the header after it, is not all in yet.
                None if !self.ended => return None,
                after => {
                    let limit = (claimed + TLOG_LOOKAHEAD).min(self.buf.len().saturating_sub(8));
                    match (9..limit).find(|&i| self.entry_at(i) == Some(true)) {
                        Some(i) if i < claimed => i,
                        Some(_) => claimed,
                        // At the end: the last entry, or a cut-off tail.
                        None if after.is_none() => {
                            if self.buf.len() < claimed {
                                return None;
                            }
                            claimed
                        }
                        None if !self.ended && self.buf.len() < claimed + TLOG_LOOKAHEAD => return None,
                        None => claimed,
                    }
                }
            };
            let frame = self.buf[8..end].to_vec();
            self.buf.drain(..end);
            return Some((t, frame));
        }
    }
}

/// What an import read.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImportSummary {
    pub records: u64,
    pub skipped_bytes: u64,
    /// Records without a time of their own (raw captures): timed between their neighbours, or
    /// given the nearest timed frame's time before the first / after the last one.
    pub interpolated: u64,
}

/// One item of another tool's log, as a record of ours.
#[derive(Debug, Clone, PartialEq)]
pub struct Imported {
    pub stream: Stream,
    pub t_ns: u64,
    pub bytes: Vec<u8>,
    /// Bytes of the input consumed so far (for progress).
    pub offset: u64,
}

const CHUNK: usize = 1 << 16;

/// An input read in chunks until its end, counting what was consumed.
struct Chunked<R: Read> {
    input: R,
    what: &'static str,
    offset: u64,
    done: bool,
}

impl<R: Read> Chunked<R> {
    fn new(input: R, what: &'static str) -> Self {
        Self { input, what, offset: 0, done: false }
    }

    /// The next chunk, `Ok(None)` at the end (and ever after), or the read error (once).
    fn next_chunk(&mut self) -> Result<Option<Vec<u8>>, RecordError> {
        if self.done {
            return Ok(None);
        }
        let mut chunk = vec![0u8; CHUNK];
        match self.input.read(&mut chunk) {
            Ok(0) => {
                self.done = true;
                Ok(None)
            }
            Ok(n) => {
                self.offset += n as u64;
                chunk.truncate(n);
                Ok(Some(chunk))
            }
            Err(source) => {
                self.done = true;
                Err(RecordError::Io { path: self.what.into(), source })
            }
        }
    }
}

/// A tlog, streamed: MAVLink records with times in nanoseconds on the log's clock, kept
/// monotonic where the log's wall clock stepped back.
pub struct TlogSource<R: Read> {
    input: R,
    tlog: TlogReader,
    last_t: u64,
    offset: u64,
    done: bool,
    pub summary: ImportSummary,
}

impl<R: Read> TlogSource<R> {
    pub fn new(input: R) -> Self {
        Self {
            input,
            tlog: TlogReader::default(),
            last_t: 0,
            offset: 0,
            done: false,
            summary: ImportSummary::default(),
        }
    }
}

impl<R: Read> Iterator for TlogSource<R> {
    type Item = Result<Imported, RecordError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some((t_us, frame)) = self.tlog.next_entry() {
                self.last_t = self.last_t.max(t_us.saturating_mul(1000));
                self.summary.records += 1;
                return Some(Ok(Imported {
                    stream: Stream::Mavlink,
                    t_ns: self.last_t,
                    bytes: frame,
                    offset: self.offset,
                }));
            }
            self.summary.skipped_bytes = self.tlog.skipped_bytes;
            if self.done {
                return None;
            }
            let mut chunk = vec![0u8; CHUNK];
            match self.input.read(&mut chunk) {
                Ok(0) => {
                    self.done = true;
                    self.tlog.end();
                    // What waited for bytes after it is now the last entry.
                    continue;
                }
                Ok(n) => {
                    self.offset += n as u64;
                    self.tlog.push(&chunk[..n]);
                }
                Err(source) => {
                    self.done = true;
                    return Some(Err(RecordError::Io { path: "tlog".into(), source }));
                }
            }
        }
    }
}

/// A raw Oculus TCP dump, streamed: it has no times, so its messages are spaced `interval_ns`
/// apart from `start_ns`.
pub struct OculusDumpSource<R: Read> {
    input: Chunked<R>,
    framer: Framer,
    start_ns: u64,
    interval_ns: u64,
    pub summary: ImportSummary,
}

impl<R: Read> OculusDumpSource<R> {
    pub fn new(input: R, start_ns: u64, interval_ns: u64) -> Self {
        let input = Chunked::new(input, "oculus dump");
        Self { input, framer: Framer::new(), start_ns, interval_ns, summary: ImportSummary::default() }
    }
}

impl<R: Read> Iterator for OculusDumpSource<R> {
    type Item = Result<Imported, RecordError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            match self.framer.next_frame() {
                Ok(Some(frame)) => {
                    let t_ns = self.start_ns + self.summary.records * self.interval_ns;
                    self.summary.records += 1;
                    let offset = self.input.offset;
                    return Some(Ok(Imported { stream: Stream::OculusTcp, t_ns, bytes: frame, offset }));
                }
                Ok(None) => {}
                Err(crate::sonar::FramingError::Garbage { skipped, .. }) => {
                    self.summary.skipped_bytes += skipped as u64;
                    continue;
                }
                Err(crate::sonar::FramingError::Oversized { .. }) => {
                    self.summary.skipped_bytes += 2;
                    continue;
                }
            }
            match self.input.next_chunk() {
                Ok(Some(chunk)) => self.framer.push(&chunk),
                Ok(None) => return None,
                Err(e) => return Some(Err(e)),
            }
        }
    }
}

/// The autopilot's boot time a message states (seconds), for the messages that carry one. Only
/// the autopilot's own (component 1): a GCS or a companion on the same link has another clock.
fn boot_time_s(header: &mavlink::MavHeader, message: &mav::MavMessage) -> Option<f64> {
    if header.component_id != 1 {
        return None;
    }
    let ms = match message {
        mav::MavMessage::ATTITUDE(m) => m.time_boot_ms,
        mav::MavMessage::SYSTEM_TIME(m) => m.time_boot_ms,
        mav::MavMessage::SCALED_PRESSURE(m) => m.time_boot_ms,
        mav::MavMessage::SCALED_PRESSURE2(m) => m.time_boot_ms,
        mav::MavMessage::SCALED_IMU(m) => m.time_boot_ms,
        mav::MavMessage::SCALED_IMU2(m) => m.time_boot_ms,
        mav::MavMessage::GLOBAL_POSITION_INT(m) => m.time_boot_ms,
        mav::MavMessage::RC_CHANNELS(m) => m.time_boot_ms,
        mav::MavMessage::NAMED_VALUE_FLOAT(m) => m.time_boot_ms,
        _ => return None,
    };
    Some(ms as f64 * 1e-3)
}

/// At most this many frames wait for the next timed one; beyond, they take the last time.
const MAX_UNTIMED: usize = 4096;
/// A boot time this far behind the last is a reboot: the clock carries on from where it was.
const REBOOT_S: f64 = 5.0;

/// A raw MAVLink capture (a serial link's bytes, no container), streamed: frames resynchronised
/// past garbage and damaged frames, timed from the autopilot's boot-time fields (continuous
/// across reboots) and, for frames without one, interpolated by position between the timed
/// frames around them.
pub struct MavlinkRawSource<R: Read> {
    input: Chunked<R>,
    framer: MavlinkFramer,
    /// Frames waiting for the next timed frame.
    untimed: std::collections::VecDeque<(Vec<u8>, u64)>,
    ready: std::collections::VecDeque<Imported>,
    /// The last timed frame's time on the output clock, and the boot time it was read from.
    last: Option<(f64, f64)>,
    /// Added to boot times: the clock before the last reboot.
    epoch_s: f64,
    pub summary: ImportSummary,
}

impl<R: Read> MavlinkRawSource<R> {
    pub fn new(input: R) -> Self {
        Self {
            input: Chunked::new(input, "mavlink capture"),
            framer: MavlinkFramer::new(),
            untimed: Default::default(),
            ready: Default::default(),
            last: None,
            epoch_s: 0.0,
            summary: ImportSummary::default(),
        }
    }

    fn emit(&mut self, bytes: Vec<u8>, t_s: f64, offset: u64) {
        self.summary.records += 1;
        let t_ns = (t_s.max(0.0) * 1e9).round() as u64;
        self.ready.push_back(Imported { stream: Stream::Mavlink, t_ns, bytes, offset });
    }

    /// Times the waiting frames between the last timed frame and one at `t_s` (or at the last
    /// time when `t_s` is None: the end, or too many waiting).
    fn release(&mut self, t_s: Option<f64>) {
        let n = self.untimed.len();
        let from = self.last.map(|l| l.0);
        for (i, (bytes, offset)) in std::mem::take(&mut self.untimed).into_iter().enumerate() {
            let t = match (from, t_s) {
                (Some(a), Some(b)) => a + (b - a) * (i + 1) as f64 / (n + 1) as f64,
                (Some(a), None) => a,
                (None, Some(b)) => b,
                (None, None) => 0.0,
            };
            self.summary.interpolated += 1;
            self.emit(bytes, t, offset);
        }
    }

    fn take(&mut self, bytes: Vec<u8>, header: mavlink::MavHeader, message: mav::MavMessage) {
        let offset = self.input.offset;
        let Some(boot) = boot_time_s(&header, &message) else {
            self.untimed.push_back((bytes, offset));
            if self.untimed.len() >= MAX_UNTIMED {
                self.release(None);
            }
            return;
        };
        if let Some((t, last_boot)) = self.last
            && boot < last_boot - REBOOT_S
        {
            self.epoch_s = t;
        }
        // Fields of different messages are sampled at different instants: never step back.
        let t = (self.epoch_s + boot).max(self.last.map_or(f64::NEG_INFINITY, |l| l.0));
        self.release(Some(t));
        self.last = Some((t, boot));
        self.emit(bytes, t, offset);
    }
}

impl<R: Read> Iterator for MavlinkRawSource<R> {
    type Item = Result<Imported, RecordError>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some(r) = self.ready.pop_front() {
                return Some(Ok(r));
            }
            if let Some((bytes, header, message)) = self.framer.next_frame() {
                self.take(bytes, header, message);
                continue;
            }
            self.summary.skipped_bytes = self.framer.skipped_bytes;
            match self.input.next_chunk() {
                Ok(Some(chunk)) => self.framer.push(&chunk),
                Ok(None) if !self.untimed.is_empty() => self.release(None),
                Ok(None) => return None,
                Err(e) => return Some(Err(e)),
            }
        }
    }
}

/// Two time-ordered sources as one, in time order.
pub fn merge<A, B>(a: A, b: B) -> impl Iterator<Item = Result<Imported, RecordError>>
where
    A: Iterator<Item = Result<Imported, RecordError>>,
    B: Iterator<Item = Result<Imported, RecordError>>,
{
    let (mut a, mut b) = (a.peekable(), b.peekable());
    std::iter::from_fn(move || match (a.peek(), b.peek()) {
        (Some(Ok(x)), Some(Ok(y))) => {
            if x.t_ns <= y.t_ns {
                a.next()
            } else {
                b.next()
            }
        }
        (Some(Err(_)), _) | (_, None) => a.next(),
        _ => b.next(),
    })
}

fn write_all<W: Write>(
    source: impl Iterator<Item = Result<Imported, RecordError>>,
    mut out: RecordWriter<W>,
) -> Result<(), RecordError> {
    for item in source {
        let r = item?;
        out.write(r.stream, r.t_ns, &r.bytes)?;
    }
    out.flush()
}

/// A tlog as a recording of the MAVLink stream.
pub fn import_tlog<R: Read, W: Write>(input: R, output: RecordWriter<W>) -> Result<ImportSummary, RecordError> {
    let mut source = TlogSource::new(input);
    write_all(source.by_ref(), output)?;
    Ok(source.summary)
}

/// A raw MAVLink capture as a recording of the MAVLink stream.
pub fn import_mavlink_raw<R: Read, W: Write>(input: R, output: RecordWriter<W>) -> Result<ImportSummary, RecordError> {
    let mut source = MavlinkRawSource::new(input);
    write_all(source.by_ref(), output)?;
    Ok(source.summary)
}

/// A raw Oculus TCP dump as a recording of the sonar stream.
pub fn import_oculus_dump<R: Read, W: Write>(
    input: R,
    output: RecordWriter<W>,
    start_ns: u64,
    interval_ns: u64,
) -> Result<ImportSummary, RecordError> {
    let mut source = OculusDumpSource::new(input, start_ns, interval_ns);
    write_all(source.by_ref(), output)?;
    Ok(source.summary)
}
