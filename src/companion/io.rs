//! What the companion's I/O tasks share, below all of them: the record each hands to the core,
//! and the back-off between reconnections. A leaf: it imports no other task.

use crate::record::Stream;
use std::time::Duration;

/// What the I/O tasks hand to the core, through one bounded channel.
#[derive(Debug)]
pub enum Input {
    /// Bytes of `stream` as they arrived at `t_ns` (the runtime's monotonic clock): the core
    /// records them unchanged before it parses them.
    Record { stream: Stream, t_ns: u64, bytes: Vec<u8> },
    /// The ticker's beat: heartbeats, requests, estimates at their rate, the recorder's flush.
    Tick(u64),
}

/// Grows 0.5 s, 1 s, 2 s, 4 s, 5 s, 5 s ... and starts again after a good session: a lost
/// peer is retried, never in a spin.
pub(crate) struct Backoff(u32);

impl Backoff {
    pub(crate) fn new() -> Self {
        Self(0)
    }
    pub(crate) fn reset(&mut self) {
        self.0 = 0;
    }
    pub(crate) fn next(&mut self) -> Duration {
        let d = Duration::from_millis(500u64 << self.0.min(4)).min(Duration::from_secs(5));
        self.0 += 1;
        d
    }
}
