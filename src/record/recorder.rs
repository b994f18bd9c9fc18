//! The live recorder: every byte received goes into a recording, flushed at least every
//! `flush_interval_s` of record time, so a kill -9 or a power cut loses at most that much. A
//! full disk or an unwritable path is reported once and recording stops; the caller (and the
//! vehicle) carries on.

use super::{RecordError, RecordWriter, Stream};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

pub struct Recorder {
    writer: Option<RecordWriter<BufWriter<File>>>,
    flush_interval_ns: u64,
    last_flush_ns: Option<u64>,
    /// Records written and made durable (flushed) so far.
    pub written: u64,
    pub flushed: u64,
    /// The first failure, after which nothing more is written.
    pub failure: Option<String>,
}

impl Recorder {
    /// Starts a recording at `path`. A failure here is returned: there is nothing to keep.
    pub fn create(
        path: &Path,
        created_unix_ns: u64,
        metadata: serde_json::Map<String, serde_json::Value>,
        flush_interval_s: f64,
    ) -> Result<Self, RecordError> {
        let name = path.display().to_string();
        let file = File::create(path).map_err(|source| RecordError::Io { path: name.clone(), source })?;
        let mut writer = RecordWriter::new(BufWriter::with_capacity(1 << 16, file), &name, created_unix_ns, metadata)?;
        writer.flush()?;
        Ok(Self {
            writer: Some(writer),
            flush_interval_ns: (flush_interval_s.clamp(0.001, 1.0) * 1e9) as u64,
            last_flush_ns: None,
            written: 0,
            flushed: 0,
            failure: None,
        })
    }

    fn fail(&mut self, e: RecordError) {
        self.failure.get_or_insert(e.to_string());
        self.writer = None;
    }

    /// Appends one record; flushes when `t_ns` is a flush interval past the last flush.
    pub fn write(&mut self, stream: Stream, t_ns: u64, bytes: &[u8]) {
        let Some(w) = self.writer.as_mut() else { return };
        if let Err(e) = w.write(stream, t_ns, bytes) {
            return self.fail(e);
        }
        self.written += 1;
        self.flush_if_due(t_ns);
    }

    /// Flushes when `t_ns` is a flush interval past the last flush (the caller's timer calls
    /// this when no bytes arrive, so a quiet link still gets its last record flushed).
    pub fn flush_if_due(&mut self, t_ns: u64) {
        let due = self.last_flush_ns.is_none_or(|last| t_ns.saturating_sub(last) >= self.flush_interval_ns);
        if due && self.flushed < self.written {
            self.flush(t_ns);
        }
    }

    /// Makes everything written so far durable.
    pub fn flush(&mut self, t_ns: u64) {
        let Some(w) = self.writer.as_mut() else { return };
        match w.flush() {
            Ok(()) => {
                self.flushed = self.written;
                self.last_flush_ns = Some(t_ns);
            }
            Err(e) => self.fail(e),
        }
    }

    /// Flushes and closes; the recording stays readable whether or not this runs.
    pub fn close(mut self, t_ns: u64) -> Option<String> {
        self.flush(t_ns);
        self.failure
    }
}
