//! Reading a recording: a push-bytes / pull-records decoder, and a streaming file reader on it.

use super::{MAGIC, MAX_METADATA_LEN, MAX_RECORD_LEN, RECORD_HEADER_LEN, RecordError, SYNC, Stream, VERSION};
use std::io::Read;
use std::path::Path;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Record {
    pub stream: Stream,
    pub t_ns: u64,
    pub payload: Vec<u8>,
    /// Byte offset of the record in the file.
    pub offset: u64,
}

/// A stretch of the file skipped as damaged: where it starts and how long it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct DamagedRange {
    pub offset: u64,
    pub bytes: u64,
}

/// What was skipped, in words for a report: `None` when nothing was.
pub fn damage_summary(damage: &[DamagedRange]) -> Option<String> {
    if damage.is_empty() {
        return None;
    }
    let bytes: u64 = damage.iter().map(|d| d.bytes).sum();
    let at: Vec<String> = damage.iter().take(5).map(|d| format!("{} ({} bytes)", d.offset, d.bytes)).collect();
    Some(format!(
        "skipped {bytes} damaged bytes in {} place(s), reading on after each: at byte {}{}",
        damage.len(),
        at.join(", "),
        if damage.len() > 5 { ", ..." } else { "" }
    ))
}

/// Decodes a recording from bytes pushed in any chunking. A damaged record (bad sync, stream,
/// length or CRC) is skipped: decoding resynchronises on the next record whose header and CRC
/// check, and the skipped bytes are kept in `damage`.
#[derive(Debug)]
pub struct RecordDecoder {
    buf: Vec<u8>,
    start: usize,
    offset: u64,
    metadata: Option<serde_json::Map<String, serde_json::Value>>,
    path: String,
    /// Skipped ranges, adjacent skips merged, in file order.
    pub damage: Vec<DamagedRange>,
}

impl RecordDecoder {
    pub fn new(path: &str) -> Self {
        Self { buf: Vec::new(), start: 0, offset: 0, metadata: None, path: path.into(), damage: Vec::new() }
    }

    /// Skips `n` damaged bytes.
    fn skip(&mut self, n: usize) {
        match self.damage.last_mut() {
            Some(d) if d.offset + d.bytes == self.offset => d.bytes += n as u64,
            _ => self.damage.push(DamagedRange { offset: self.offset, bytes: n as u64 }),
        }
        self.take(n);
    }

    /// Skips the damaged record at the front: up to the next sync word after its first byte
    /// (or all but a last byte that may start one).
    fn resynchronise(&mut self) {
        let a = self.avail();
        let sync = SYNC.to_le_bytes();
        let next = a.windows(2).skip(1).position(|w| w == sync).map(|p| p + 1);
        let n = next.unwrap_or(a.len().saturating_sub(1).max(1));
        self.skip(n.min(a.len()));
    }

    /// At the end of the input: the bytes left do not form a record. If a record that checks
    /// follows somewhere in them, the front is damage and decoding goes on (true); otherwise
    /// they are a cut-off last record (false).
    pub fn resynchronise_at_end(&mut self) -> bool {
        let a = self.avail();
        let sync = SYNC.to_le_bytes();
        let found = (1..a.len().saturating_sub(1)).find(|&p| a[p..p + 2] == sync && record_checks(&a[p..]));
        match found {
            Some(p) => {
                self.skip(p);
                true
            }
            None => false,
        }
    }

    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start * 2 > self.buf.len() {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    fn avail(&self) -> &[u8] {
        &self.buf[self.start..]
    }

    fn take(&mut self, n: usize) {
        self.start += n;
        self.offset += n as u64;
    }

    /// Bytes held that do not yet form a whole record.
    pub fn pending(&self) -> usize {
        self.avail().len()
    }

    pub fn metadata(&self) -> Option<&serde_json::Map<String, serde_json::Value>> {
        self.metadata.as_ref()
    }

    /// Parses the header once enough bytes are in. `Ok(false)`: need more.
    fn header(&mut self) -> Result<bool, RecordError> {
        let a = self.avail();
        let fixed = MAGIC.len() + 6;
        if !MAGIC.starts_with(&a[..a.len().min(MAGIC.len())]) {
            return Err(RecordError::NotARecording { path: self.path.clone() });
        }
        if a.len() < fixed {
            return Ok(false);
        }
        let version = u16::from_le_bytes([a[10], a[11]]);
        if version != VERSION {
            return Err(RecordError::UnsupportedVersion { path: self.path.clone(), version });
        }
        let n = u32::from_le_bytes(a[12..16].try_into().expect("4 bytes"));
        if n > MAX_METADATA_LEN {
            return Err(RecordError::BadHeader { path: self.path.clone(), reason: format!("metadata length {n}") });
        }
        let total = fixed + n as usize + 4;
        if a.len() < total {
            return Ok(false);
        }
        let crc = u32::from_le_bytes(a[total - 4..total].try_into().expect("4 bytes"));
        if crc32fast::hash(&a[..total - 4]) != crc {
            return Err(RecordError::BadHeader { path: self.path.clone(), reason: "CRC mismatch".into() });
        }
        let meta: serde_json::Value = serde_json::from_slice(&a[fixed..total - 4])
            .map_err(|e| RecordError::BadHeader { path: self.path.clone(), reason: e.to_string() })?;
        let serde_json::Value::Object(meta) = meta else {
            return Err(RecordError::BadHeader { path: self.path.clone(), reason: "metadata is not an object".into() });
        };
        self.metadata = Some(meta);
        self.take(total);
        Ok(true)
    }

    /// The next record, or `Ok(None)` when more bytes are needed. Damaged records are skipped
    /// (see `damage`); only a bad file header is an error.
    pub fn next_record(&mut self) -> Result<Option<Record>, RecordError> {
        if self.metadata.is_none() && !self.header()? {
            return Ok(None);
        }
        loop {
            let a = self.avail();
            if a.len() < RECORD_HEADER_LEN {
                return Ok(None);
            }
            let Some((stream, t_ns, total)) = record_header(a) else {
                self.resynchronise();
                continue;
            };
            if a.len() < total {
                return Ok(None);
            }
            if !record_checks(a) {
                self.resynchronise();
                continue;
            }
            let rec = Record { stream, t_ns, payload: a[RECORD_HEADER_LEN..total].to_vec(), offset: self.offset };
            self.take(total);
            return Ok(Some(rec));
        }
    }
}

/// Stream, time and whole length of the record header at the front of `a`, if it is one.
fn record_header(a: &[u8]) -> Option<(Stream, u64, usize)> {
    if a.len() < RECORD_HEADER_LEN || u16::from_le_bytes([a[0], a[1]]) != SYNC || a[3] != 0 {
        return None;
    }
    let stream = Stream::from_u8(a[2])?;
    let t_ns = u64::from_le_bytes(a[4..12].try_into().ok()?);
    let len = u32::from_le_bytes(a[12..16].try_into().ok()?);
    (len <= MAX_RECORD_LEN).then_some((stream, t_ns, RECORD_HEADER_LEN + len as usize))
}

/// Whether `a` starts with a whole record whose CRC checks.
fn record_checks(a: &[u8]) -> bool {
    let Some((_, _, total)) = record_header(a) else { return false };
    if a.len() < total {
        return false;
    }
    let crc = u32::from_le_bytes([a[16], a[17], a[18], a[19]]);
    let mut h = crc32fast::Hasher::new();
    h.update(&a[2..16]);
    h.update(&a[RECORD_HEADER_LEN..total]);
    h.finalize() == crc
}

/// Streams the records of a file in constant memory.
pub struct RecordReader<R: Read> {
    input: R,
    decoder: RecordDecoder,
    eof: bool,
    failed: bool,
    /// Set when the file ended inside a record (a cut-off recording).
    pub truncated_tail: Option<u64>,
}

impl RecordReader<std::io::BufReader<std::fs::File>> {
    pub fn open(path: &Path) -> Result<Self, RecordError> {
        let name = path.display().to_string();
        let f = std::fs::File::open(path).map_err(|source| RecordError::Io { path: name.clone(), source })?;
        let mut r = Self::new(std::io::BufReader::with_capacity(1 << 16, f), &name);
        r.fill_header()?;
        Ok(r)
    }
}

impl<R: Read> RecordReader<R> {
    pub fn new(input: R, path: &str) -> Self {
        Self { input, decoder: RecordDecoder::new(path), eof: false, failed: false, truncated_tail: None }
    }

    fn fill(&mut self) -> Result<(), RecordError> {
        let mut chunk = [0u8; 1 << 16];
        let n = self
            .input
            .read(&mut chunk)
            .map_err(|source| RecordError::Io { path: self.decoder.path.clone(), source })?;
        if n == 0 {
            self.eof = true;
        }
        self.decoder.push(&chunk[..n]);
        Ok(())
    }

    fn fill_header(&mut self) -> Result<(), RecordError> {
        while self.decoder.metadata.is_none() {
            if self.eof {
                return Err(RecordError::BadHeader {
                    path: self.decoder.path.clone(),
                    reason: "file ends inside the header".into(),
                });
            }
            self.fill()?;
            if self.decoder.header_ready()? {
                break;
            }
        }
        Ok(())
    }

    pub fn metadata(&mut self) -> Result<&serde_json::Map<String, serde_json::Value>, RecordError> {
        self.fill_header()?;
        Ok(self.decoder.metadata.as_ref().expect("header read"))
    }

    /// The next record; `Ok(None)` at the end of the file (also after a cut-off last record,
    /// which sets `truncated_tail` to its offset). Damaged records are skipped (`damage`).
    pub fn next_record(&mut self) -> Result<Option<Record>, RecordError> {
        loop {
            if let Some(r) = self.decoder.next_record()? {
                return Ok(Some(r));
            }
            if self.eof {
                // A length field made larger by the damage waits for bytes that never come:
                // look for a whole record further on before calling the rest a cut-off tail.
                if self.decoder.pending() > 0 && self.decoder.resynchronise_at_end() {
                    continue;
                }
                if self.decoder.pending() > 0 {
                    self.truncated_tail = Some(self.decoder.offset);
                }
                return Ok(None);
            }
            self.fill()?;
        }
    }

    /// The ranges skipped as damaged so far.
    pub fn damage(&self) -> &[DamagedRange] {
        &self.decoder.damage
    }
}

impl RecordDecoder {
    fn header_ready(&mut self) -> Result<bool, RecordError> {
        if self.metadata.is_some() { Ok(true) } else { self.header() }
    }
}

impl<R: Read> Iterator for RecordReader<R> {
    type Item = Result<Record, RecordError>;
    /// Ends after the first error: damage is reported once, not forever.
    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let r = self.next_record().transpose();
        self.failed = matches!(r, Some(Err(_)));
        r
    }
}
