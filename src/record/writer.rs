//! Appending to a recording.

use super::{MAGIC, RecordError, SYNC, Stream, VERSION};
use std::io::Write;

/// Writes a recording to any byte sink. The live recorder wraps a file and flushes it at least
/// every second; the simulator writes into a buffered file.
pub struct RecordWriter<W: Write> {
    out: W,
    path: String,
}

fn io(path: &str) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io { path: path.into(), source }
}

impl<W: Write> RecordWriter<W> {
    /// Writes the header. `metadata` is a JSON object; `created_unix_ns` and `tool` are added.
    pub fn new(
        mut out: W,
        path: &str,
        created_unix_ns: u64,
        mut metadata: serde_json::Map<String, serde_json::Value>,
    ) -> Result<Self, RecordError> {
        metadata.insert("created_unix_ns".into(), created_unix_ns.into());
        metadata.insert("tool".into(), format!("oislam {}", env!("CARGO_PKG_VERSION")).into());
        let json = serde_json::to_vec(&metadata).expect("JSON map serialises");
        let mut h = Vec::with_capacity(MAGIC.len() + 10 + json.len());
        h.extend_from_slice(MAGIC);
        h.extend_from_slice(&VERSION.to_le_bytes());
        h.extend_from_slice(&(json.len() as u32).to_le_bytes());
        h.extend_from_slice(&json);
        let crc = crc32fast::hash(&h);
        h.extend_from_slice(&crc.to_le_bytes());
        out.write_all(&h).map_err(io(path))?;
        Ok(Self { out, path: path.into() })
    }

    /// Appends one record.
    pub fn write(&mut self, stream: Stream, t_ns: u64, payload: &[u8]) -> Result<(), RecordError> {
        let mut h = [0u8; super::RECORD_HEADER_LEN];
        h[0..2].copy_from_slice(&SYNC.to_le_bytes());
        h[2] = stream as u8;
        h[3] = 0;
        h[4..12].copy_from_slice(&t_ns.to_le_bytes());
        h[12..16].copy_from_slice(&(payload.len() as u32).to_le_bytes());
        let mut crc = crc32fast::Hasher::new();
        crc.update(&h[2..16]);
        crc.update(payload);
        h[16..20].copy_from_slice(&crc.finalize().to_le_bytes());
        self.out.write_all(&h).map_err(io(&self.path))?;
        self.out.write_all(payload).map_err(io(&self.path))
    }

    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.out.flush().map_err(io(&self.path))
    }
}
