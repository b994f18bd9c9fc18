//! The one timing seam. The algorithms never read a clock: the stages that report how long
//! they took are handed a [`StageClock`], which reads 0 in deterministic runs ([`NoClock`]) and
//! the process's monotonic time in live ones ([`MonotonicClock`]), and time themselves with
//! [`timed`].

use std::sync::Arc;
use std::time::Instant;

/// Where measured time comes from for the per-stage timings in reports.
pub trait StageClock: Send {
    fn now_s(&self) -> f64;
}

/// A clock that always reads 0: deterministic runs and tests.
pub struct NoClock;

impl StageClock for NoClock {
    fn now_s(&self) -> f64 {
        0.0
    }
}

/// The process's monotonic clock, from when it was started: the live runtime's (every time
/// stamp of a live recording is on it, in nanoseconds) and the offline commands' stage timings.
#[derive(Debug, Clone)]
pub struct MonotonicClock(Arc<Instant>);

impl MonotonicClock {
    pub fn start() -> Self {
        Self(Arc::new(Instant::now()))
    }

    pub fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

impl StageClock for MonotonicClock {
    fn now_s(&self) -> f64 {
        self.now_ns() as f64 * 1e-9
    }
}

/// Runs `f`; its result and the seconds it took by `clock`.
pub fn timed<T>(clock: &dyn StageClock, f: impl FnOnce() -> T) -> (T, f64) {
    let t0 = clock.now_s();
    let out = f();
    (out, clock.now_s() - t0)
}
