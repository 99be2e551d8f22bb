//! An arm wrapper that waits after each move, so the light has stopped swinging before the
//! bracket starts (`[session] settle_ms`). A wrapper, not a flag in each driver; the wait
//! is on the injected [`Clock`], so tests run it without sleeping. It is also the one that
//! knows when the arm came to rest: [`Arm::settled_at`] is the clock's time after the wait
//! (with [`crate::clock::StdClock`], `CLOCK_MONOTONIC`, comparable with V4L2 timestamps).

use std::time::Duration;

use crate::clock::Clock;
use crate::device::{Arm, DeviceError};

/// `arm`, plus a wait of `settle` after every successful move. Homing and stopping pass
/// straight through.
#[derive(Debug)]
pub struct Settle<A, C> {
    arm: A,
    settle: Duration,
    clock: C,
    settled_at: Option<Duration>,
}

impl<A: Arm, C: Clock> Settle<A, C> {
    /// Wraps `arm`; `settle` may be zero (no wait).
    pub fn new(arm: A, settle: Duration, clock: C) -> Self {
        Settle {
            arm,
            settle,
            clock,
            settled_at: None,
        }
    }

    /// The wrapped arm.
    pub fn into_inner(self) -> A {
        self.arm
    }
}

impl<A: Arm, C: Clock> Arm for Settle<A, C> {
    fn home(&mut self) -> Result<(), DeviceError> {
        self.arm.home()
    }
    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        self.settled_at = None;
        let reported = self.arm.move_to(position)?;
        if !self.settle.is_zero() {
            self.clock.sleep(self.settle);
        }
        self.settled_at = Some(self.clock.now());
        Ok(reported)
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        self.settled_at = None;
        self.arm.stop()
    }
    fn settled_at(&self) -> Option<Duration> {
        self.settled_at
    }
    fn park(&mut self) -> Result<(), DeviceError> {
        self.arm.park()
    }
    fn interrupt_on(&mut self, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) {
        self.arm.interrupt_on(flag)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;

    /// Records calls; every move arrives 0.25 units short of the target.
    #[derive(Default)]
    struct Log(Vec<String>);
    impl Arm for Log {
        fn home(&mut self) -> Result<(), DeviceError> {
            self.0.push("home".into());
            Ok(())
        }
        fn move_to(&mut self, p: f64) -> Result<f64, DeviceError> {
            if p < 0.0 {
                return Err("out of range".into());
            }
            self.0.push(format!("move {p}"));
            Ok(p - 0.25)
        }
        fn stop(&mut self) -> Result<(), DeviceError> {
            self.0.push("stop".into());
            Ok(())
        }
    }

    #[test]
    fn waits_after_each_move_only() {
        let clock = ManualClock::new();
        let mut arm = Settle::new(Log::default(), Duration::from_millis(500), clock.clone());
        arm.home().unwrap();
        assert_eq!(clock.elapsed(), Duration::ZERO);
        assert_eq!(arm.settled_at(), None, "no move yet");
        assert_eq!(arm.move_to(10.0).unwrap(), 9.75);
        assert_eq!(arm.settled_at(), Some(Duration::from_millis(500)));
        assert_eq!(arm.move_to(20.0).unwrap(), 19.75);
        assert_eq!(clock.elapsed(), Duration::from_secs(1));
        // The end of the move plus the wait: what the camera gates frames on.
        assert_eq!(arm.settled_at(), Some(Duration::from_secs(1)));
        // A failed move does not wait, and leaves no rest time to trust.
        assert!(arm.move_to(-1.0).is_err());
        assert_eq!(arm.settled_at(), None);
        arm.stop().unwrap();
        assert_eq!(clock.elapsed(), Duration::from_secs(1));
        assert_eq!(arm.into_inner().0, ["home", "move 10", "move 20", "stop"]);
    }
}
