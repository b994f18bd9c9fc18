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

/// Decodes a recording from bytes pushed in any chunking.
#[derive(Debug)]
pub struct RecordDecoder {
    buf: Vec<u8>,
    start: usize,
    offset: u64,
    metadata: Option<serde_json::Map<String, serde_json::Value>>,
    path: String,
}

impl RecordDecoder {
    pub fn new(path: &str) -> Self {
        Self { buf: Vec::new(), start: 0, offset: 0, metadata: None, path: path.into() }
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

    fn corrupt(&self, reason: String) -> RecordError {
        RecordError::Corrupt { path: self.path.clone(), offset: self.offset, reason }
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

    /// The next record, or `Ok(None)` when more bytes are needed.
    pub fn next_record(&mut self) -> Result<Option<Record>, RecordError> {
        if self.metadata.is_none() && !self.header()? {
            return Ok(None);
        }
        let a = self.avail();
        if a.len() < RECORD_HEADER_LEN {
            return Ok(None);
        }
        let sync = u16::from_le_bytes([a[0], a[1]]);
        if sync != SYNC {
            return Err(self.corrupt(format!("expected record sync 0x{SYNC:04x}, found 0x{sync:04x}")));
        }
        let Some(stream) = Stream::from_u8(a[2]) else {
            return Err(self.corrupt(format!("unknown stream id {}", a[2])));
        };
        let t_ns = u64::from_le_bytes(a[4..12].try_into().expect("8 bytes"));
        let len = u32::from_le_bytes(a[12..16].try_into().expect("4 bytes"));
        if len > MAX_RECORD_LEN {
            return Err(self.corrupt(format!("record length {len} exceeds {MAX_RECORD_LEN}")));
        }
        let crc = u32::from_le_bytes(a[16..20].try_into().expect("4 bytes"));
        let total = RECORD_HEADER_LEN + len as usize;
        if a.len() < total {
            return Ok(None);
        }
        let mut h = crc32fast::Hasher::new();
        h.update(&a[2..16]);
        h.update(&a[RECORD_HEADER_LEN..total]);
        if h.finalize() != crc {
            return Err(self.corrupt("CRC mismatch".into()));
        }
        let rec = Record { stream, t_ns, payload: a[RECORD_HEADER_LEN..total].to_vec(), offset: self.offset };
        self.take(total);
        Ok(Some(rec))
    }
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
    /// which sets `truncated_tail` to its offset).
    pub fn next_record(&mut self) -> Result<Option<Record>, RecordError> {
        loop {
            if let Some(r) = self.decoder.next_record()? {
                return Ok(Some(r));
            }
            if self.eof {
                if self.decoder.pending() > 0 {
                    self.truncated_tail = Some(self.decoder.offset);
                }
                return Ok(None);
            }
            self.fill()?;
        }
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
