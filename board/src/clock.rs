//! Injected time for the device drivers: a monotonic `now()` and a `sleep()`.
//!
//! Drivers that wait (the GRBL link polling `?`, the console computing an ETA) take a
//! [`Clock`] instead of calling `std::time` themselves, so tests can run them against a
//! [`ManualClock`] whose `sleep` only advances a counter: no test sleeps unless it talks to a
//! real peer thread. Time base: a [`Duration`] since an arbitrary origin fixed per clock.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// A monotonic time source that can also wait.
pub trait Clock {
    /// Time since this clock's origin; never decreases.
    fn now(&mut self) -> Duration;
    /// Waits `d` (a manual clock just advances by `d`).
    fn sleep(&mut self, d: Duration);
}

/// The wall clock: `Instant` since construction and `std::thread::sleep`.
#[derive(Debug, Clone, Copy)]
pub struct StdClock {
    origin: Instant,
}

impl StdClock {
    /// A clock whose origin is now.
    pub fn new() -> Self {
        StdClock {
            origin: Instant::now(),
        }
    }
}

impl Default for StdClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for StdClock {
    fn now(&mut self) -> Duration {
        self.origin.elapsed()
    }
    fn sleep(&mut self, d: Duration) {
        std::thread::sleep(d)
    }
}

/// A clock that moves only when slept on or advanced; clones share one counter (a test
/// keeps a clone to advance time or read how long the driver waited).
#[derive(Debug, Clone, Default)]
pub struct ManualClock {
    nanos: Arc<AtomicU64>,
}

impl ManualClock {
    /// A clock at zero.
    pub fn new() -> Self {
        Self::default()
    }
    /// Moves time forward by `d`.
    pub fn advance(&self, d: Duration) {
        self.nanos.fetch_add(d.as_nanos() as u64, Ordering::SeqCst);
    }
    /// Current reading without needing `&mut`.
    pub fn elapsed(&self) -> Duration {
        Duration::from_nanos(self.nanos.load(Ordering::SeqCst))
    }
}

impl Clock for ManualClock {
    fn now(&mut self) -> Duration {
        self.elapsed()
    }
    fn sleep(&mut self, d: Duration) {
        self.advance(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn manual_clock_advances_only_on_sleep_and_clones_share_time() {
        let mut c = ManualClock::new();
        let watcher = c.clone();
        assert_eq!(c.now(), Duration::ZERO);
        c.sleep(Duration::from_millis(250));
        assert_eq!(watcher.elapsed(), Duration::from_millis(250));
        watcher.advance(Duration::from_millis(750));
        assert_eq!(c.now(), Duration::from_secs(1));
    }

    #[test]
    fn std_clock_is_monotonic() {
        let mut c = StdClock::new();
        let a = c.now();
        c.sleep(Duration::from_millis(2));
        assert!(c.now() >= a + Duration::from_millis(2));
    }
}
