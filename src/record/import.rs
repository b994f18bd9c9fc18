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

/// What an import read.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImportSummary {
    pub records: u64,
    pub skipped_bytes: u64,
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
                Ok(0) => self.done = true,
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
