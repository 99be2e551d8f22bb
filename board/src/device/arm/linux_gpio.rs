//! Linux GPIO pins for the stepper arm (feature `gpio`): thin constructors over
//! `linux-embedded-hal`'s `CdevPin` (GPIO character device, `/dev/gpiochipN`).
//!
//! Lines are found by offset or by the name the kernel reports (`gpioinfo`), requested with
//! consumer label `spherefit`; outputs start low. The stepper logic above these pins is
//! tested with embedded-hal-mock in [`crate::device::StepperArm`]; the pins themselves, the
//! timing and the real-time priority run on a real kernel in the VM test (`tests/vm`).
//!
//! Step timing (a user-space pulse train has no hardware timer behind it):
//! * [`PulseDelay`] ends each delay at a *deadline* (the previous deadline plus the
//!   interval), so the time spent in the GPIO ioctls is not added to every step; it sleeps
//!   only up to [`SPIN_NS`] before the deadline and busy-waits the rest, since a sleeping
//!   thread wakes up late by the scheduler's latency. A deadline missed by more than
//!   [`RESYNC_NS`] (a preemption) restarts from now instead of bursting steps to catch up.
//! * [`RealtimeArm`] runs every move and homing with the calling thread at `SCHED_FIFO`
//!   (the old policy is restored after the move, so the fit never runs real-time) and locks
//!   the process's memory (`mlockall`) once, so a page fault cannot stall a pulse. Both need
//!   `CAP_SYS_NICE`/`CAP_IPC_LOCK` (root, or `LimitRTPRIO=`/`LimitMEMLOCK=` in the systemd
//!   unit); without them the arm still works and [`RealtimeArm::realtime`] says why not.

use core::fmt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use embedded_hal::delay::DelayNs;
use embedded_hal::digital::{ErrorType, OutputPin};
use linux_embedded_hal::gpio_cdev::{self, Chip, LineRequestFlags};
use linux_embedded_hal::{CdevPin, CdevPinError};
use thread_priority::{RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy};

use super::lines::{GpioLines, LineRef};
use super::stepper::{StepperArm, StepperConfig};
use crate::device::{Arm, DeviceError};

/// A delay shorter than this before its deadline is busy-waited rather than slept.
pub const SPIN_NS: u64 = 300_000;
/// A deadline missed by more than this restarts the pulse train's time base.
pub const RESYNC_NS: u64 = 500_000;
/// The `SCHED_FIFO` priority of a move (1..99; above the kernel's default IRQ threads' 50 it
/// would delay interrupts, so below).
pub const MOVE_PRIORITY: u8 = 40;

/// The stepper's delay on Linux: deadline-based, sleeping then spinning (module doc).
#[derive(Debug, Default)]
pub struct PulseDelay {
    deadline: Option<Instant>,
    resyncs: u64,
}

impl PulseDelay {
    /// A delay with no time base yet (the first delay starts from now).
    pub fn new() -> Self {
        Self::default()
    }

    /// Deadlines missed by more than [`RESYNC_NS`] so far (after a pause between moves,
    /// the first delay of the next move counts too).
    pub fn resyncs(&self) -> u64 {
        self.resyncs
    }
}

impl DelayNs for PulseDelay {
    fn delay_ns(&mut self, ns: u32) {
        let now = Instant::now();
        let d = Duration::from_nanos(u64::from(ns));
        let deadline = match self.deadline {
            Some(prev) if prev + d + Duration::from_nanos(RESYNC_NS) >= now => prev + d,
            Some(_) => {
                self.resyncs += 1;
                now + d
            }
            None => now + d,
        };
        self.deadline = Some(deadline);
        let spin = Duration::from_nanos(SPIN_NS);
        if let Some(left) = deadline.checked_duration_since(now) {
            if left > spin {
                std::thread::sleep(left - spin);
            }
        }
        while Instant::now() < deadline {
            std::hint::spin_loop();
        }
    }
}

/// Whether moves run real-time, and if not, why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RealtimeStatus {
    /// `SCHED_FIFO` could be set (probed when the arm was opened).
    pub fifo: Result<(), String>,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)` succeeded.
    pub locked: Result<(), String>,
}

/// An arm whose moves run at `SCHED_FIFO` [`MOVE_PRIORITY`] (module doc).
#[derive(Debug)]
pub struct RealtimeArm<A> {
    arm: A,
    status: RealtimeStatus,
}

fn fifo() -> ThreadSchedulePolicy {
    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo)
}

/// The calling thread's policy and priority, to restore after a move.
type Saved = (ThreadSchedulePolicy, thread_priority::ScheduleParams);

fn enter_fifo() -> Result<Saved, String> {
    let me = thread_priority::thread_native_id();
    let saved = thread_priority::thread_schedule_policy_param(me).map_err(|e| format!("{e:?}"))?;
    let prio = ThreadPriority::from_posix(thread_priority::ScheduleParams {
        sched_priority: i32::from(MOVE_PRIORITY),
    });
    thread_priority::set_thread_priority_and_policy(me, prio, fifo())
        .map_err(|e| format!("SCHED_FIFO: {e:?}"))?;
    Ok(saved)
}

fn leave_fifo(saved: Saved) {
    let me = thread_priority::thread_native_id();
    let (policy, params) = saved;
    let prio = match policy {
        ThreadSchedulePolicy::Realtime(_) => ThreadPriority::from_posix(params),
        // Normal policies take static priority 0; the nice value was never changed.
        _ => ThreadPriority::from_posix(thread_priority::ScheduleParams { sched_priority: 0 }),
    };
    // Restoring a lower priority never needs a privilege; should it fail, the thread stays
    // real-time until the next move restores it, which only costs the fit some fairness.
    let _ = thread_priority::set_thread_priority_and_policy(me, prio, policy);
}

impl<A: Arm> RealtimeArm<A> {
    /// Wraps `arm`: locks memory and probes `SCHED_FIFO` now.
    pub fn new(arm: A) -> Self {
        use nix::sys::mman::{mlockall, MlockAllFlags};
        let locked = mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
            .map_err(|e| format!("mlockall: {e}"));
        let fifo = enter_fifo().map(leave_fifo);
        RealtimeArm {
            arm,
            status: RealtimeStatus { fifo, locked },
        }
    }

    /// Whether moves run real-time.
    pub fn realtime(&self) -> &RealtimeStatus {
        &self.status
    }

    /// The wrapped arm.
    pub fn into_inner(self) -> A {
        self.arm
    }

    fn timed<T>(&mut self, f: impl FnOnce(&mut A) -> T) -> T {
        let saved = enter_fifo().ok();
        let r = f(&mut self.arm);
        if let Some(s) = saved {
            leave_fifo(s);
        }
        r
    }
}

impl<A: Arm> Arm for RealtimeArm<A> {
    fn home(&mut self) -> Result<(), DeviceError> {
        self.timed(|a| a.home())
    }
    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        self.timed(|a| a.move_to(position))
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        self.arm.stop()
    }
    fn park(&mut self) -> Result<(), DeviceError> {
        self.arm.park()
    }
}

/// Consumer label the lines are requested with (shown by `gpioinfo`).
pub const CONSUMER: &str = "spherefit";

/// A driver-enable output that may be absent (enable hard-wired on the driver board).
pub struct OptionalPin(pub Option<CdevPin>);

impl fmt::Debug for OptionalPin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(if self.0.is_some() {
            "OptionalPin(Some)"
        } else {
            "OptionalPin(None)"
        })
    }
}

impl ErrorType for OptionalPin {
    type Error = CdevPinError;
}

impl OutputPin for OptionalPin {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        self.0.as_mut().map_or(Ok(()), |p| p.set_low())
    }
    fn set_high(&mut self) -> Result<(), Self::Error> {
        self.0.as_mut().map_or(Ok(()), |p| p.set_high())
    }
}

/// The stepper arm on Linux GPIO, its moves real-time where permitted.
pub type GpioStepperArm =
    RealtimeArm<StepperArm<CdevPin, CdevPin, OptionalPin, CdevPin, PulseDelay>>;

/// The chip could not be opened, or a line not found or requested.
#[derive(Debug)]
#[non_exhaustive]
pub enum GpioError {
    /// The character device could not be opened.
    Chip {
        /// The chip.
        chip: PathBuf,
        /// The kernel's answer.
        source: gpio_cdev::Error,
    },
    /// No line of that name on the chip (see `gpioinfo`).
    NoSuchLine {
        /// The chip.
        chip: PathBuf,
        /// The line asked for.
        line: LineRef,
    },
    /// The line exists but could not be requested (busy, out of range, permissions).
    Request {
        /// The chip.
        chip: PathBuf,
        /// The line.
        line: LineRef,
        /// Why.
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
}

impl fmt::Display for GpioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GpioError::Chip { chip, .. } => write!(f, "{}: cannot open the chip", chip.display()),
            GpioError::NoSuchLine { chip, line } => {
                write!(
                    f,
                    "{} {line}: no line with this name on the chip",
                    chip.display()
                )
            }
            GpioError::Request { chip, line, .. } => {
                write!(f, "{} {line}: cannot request it", chip.display())
            }
        }
    }
}

impl std::error::Error for GpioError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            GpioError::Chip { source, .. } => Some(source),
            GpioError::Request { source, .. } => Some(source.as_ref()),
            GpioError::NoSuchLine { .. } => None,
        }
    }
}

/// Requests `line` on `chip` as an output (initially low) or an input.
pub fn request_line(
    chip: &mut Chip,
    path: &Path,
    line: &LineRef,
    output: bool,
) -> Result<CdevPin, GpioError> {
    let err = |source: Box<dyn std::error::Error + Send + Sync + 'static>| GpioError::Request {
        chip: path.to_path_buf(),
        line: line.clone(),
        source,
    };
    let l = match line {
        LineRef::Offset(o) => chip.get_line(*o).map_err(|e| err(Box::new(e)))?,
        LineRef::Name(n) => chip
            .lines()
            .find(|l| {
                l.info()
                    .ok()
                    .and_then(|i| i.name().map(|s| s == n))
                    .unwrap_or(false)
            })
            .ok_or_else(|| GpioError::NoSuchLine {
                chip: path.to_path_buf(),
                line: line.clone(),
            })?,
    };
    let flags = if output {
        LineRequestFlags::OUTPUT
    } else {
        LineRequestFlags::INPUT
    };
    let handle = l
        .request(flags, 0, CONSUMER)
        .map_err(|e| err(Box::new(e)))?;
    CdevPin::new(handle).map_err(|e| err(Box::new(e)))
}

/// Opens the chip, requests the step, dir, enable and home `lines`, and drives them with
/// the stepper's parameters `cfg`.
pub fn open_gpio_arm(lines: &GpioLines, cfg: StepperConfig) -> Result<GpioStepperArm, GpioError> {
    let mut chip = Chip::new(&lines.chip).map_err(|source| GpioError::Chip {
        chip: lines.chip.clone(),
        source,
    })?;
    let step = request_line(&mut chip, &lines.chip, &lines.step, true)?;
    let dir = request_line(&mut chip, &lines.chip, &lines.dir, true)?;
    let enable = match &lines.enable {
        Some(l) => OptionalPin(Some(request_line(&mut chip, &lines.chip, l, true)?)),
        None => OptionalPin(None),
    };
    let home = request_line(&mut chip, &lines.chip, &lines.home, false)?;
    Ok(RealtimeArm::new(StepperArm::new(
        step,
        dir,
        enable,
        home,
        PulseDelay::new(),
        cfg,
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A delay may end late by the scheduler's wake-up latency on a loaded CI machine; it
    /// must never end early.
    #[test]
    fn pulse_delay_keeps_deadlines_and_absorbs_the_time_between_delays() {
        let mut d = PulseDelay::new();
        let t0 = Instant::now();
        d.delay_ns(500_000);
        let first = d.deadline.expect("a deadline");
        for _ in 1..200 {
            // Work between delays (the GPIO ioctls) is absorbed by the next deadline.
            let w = Instant::now();
            while w.elapsed() < Duration::from_micros(50) {}
            d.delay_ns(500_000);
        }
        let took = t0.elapsed();
        assert!(took >= Duration::from_millis(100), "ended early: {took:?}");
        if d.resyncs() == 0 {
            // 200 × 0.5 ms on one time base, not 200 × 0.55 ms (relative delays drift).
            let last = d.deadline.expect("a deadline");
            assert_eq!(last - first, Duration::from_micros(199 * 500));
        }
    }

    #[test]
    fn pulse_delay_resyncs_after_a_stall_instead_of_bursting() {
        let mut d = PulseDelay::new();
        d.delay_ns(100_000);
        std::thread::sleep(Duration::from_millis(20)); // a preemption
        let t = Instant::now();
        d.delay_ns(1_000_000);
        assert!(
            t.elapsed() >= Duration::from_millis(1),
            "burst: {:?}",
            t.elapsed()
        );
        assert_eq!(d.resyncs(), 1);
    }

    #[test]
    fn missing_chip_names_the_path() {
        let lines = GpioLines {
            chip: "/dev/gpiochip-nonexistent".into(),
            step: LineRef::Offset(17),
            dir: LineRef::Offset(27),
            enable: None,
            home: LineRef::Name("GPIO23".into()),
        };
        let Err(e) = open_gpio_arm(&lines, StepperConfig::new(10.0, 10.0, 10.0)) else {
            panic!("opened a nonexistent chip");
        };
        assert!(matches!(e, GpioError::Chip { .. }), "{e:?}");
        assert_eq!(
            e.to_string(),
            "/dev/gpiochip-nonexistent: cannot open the chip"
        );
        assert!(
            std::error::Error::source(&e).is_some(),
            "the kernel's answer"
        );
    }
}
