//! Injected time for the device drivers: a monotonic `now()` and a `sleep()`.
//!
//! Drivers that wait (the GRBL link polling `?`, the console computing an ETA) take a
//! [`Clock`] instead of calling `std::time` themselves, so tests can run them against a
//! [`ManualClock`] whose `sleep` only advances a counter: no test sleeps unless it talks to a
//! real peer thread. Time base: a [`Duration`] since an origin fixed per clock; for
//! [`StdClock`] that origin is the kernel's `CLOCK_MONOTONIC` zero (boot), the clock V4L2
//! stamps frame buffers with and ftrace's `mono` clock: a time the arm hands over (the end
//! of a move, [`crate::device::Arm::settled_at`]) compares directly with a frame's timestamp.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// A monotonic time source that can also wait.
pub trait Clock {
    /// Time since this clock's origin; never decreases.
    fn now(&mut self) -> Duration;
    /// Waits `d` (a manual clock just advances by `d`).
    fn sleep(&mut self, d: Duration);
}

/// The system's monotonic clock: `CLOCK_MONOTONIC` (time since boot, as V4L2 buffer
/// timestamps) and `std::thread::sleep`.
#[derive(Debug, Clone, Copy)]
pub struct StdClock {
    _private: (),
}

impl StdClock {
    /// The system clock (every `StdClock` reads the same `CLOCK_MONOTONIC`).
    pub fn new() -> Self {
        StdClock { _private: () }
    }
}

/// `CLOCK_MONOTONIC` now. It cannot fail on Linux for this clock id (EINVAL/EFAULT are the
/// only errors); should it, the time stays at zero, which only makes waits end early.
pub fn monotonic_now() -> Duration {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .map(Duration::from)
        .unwrap_or_default()
}

impl Default for StdClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for StdClock {
    fn now(&mut self) -> Duration {
        monotonic_now()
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

    #[test]
    fn std_clocks_share_one_origin() {
        // The time base is the system's CLOCK_MONOTONIC, not the construction of the clock:
        // a clock made later never reads earlier than one made before it.
        let mut first = StdClock::new();
        std::thread::sleep(Duration::from_millis(5));
        let mut second = StdClock::new();
        let a = first.now();
        let b = second.now();
        assert!(b >= a, "{b:?} < {a:?}");
        assert!(
            a > Duration::from_millis(5),
            "origin is boot, not construction"
        );
    }
}
