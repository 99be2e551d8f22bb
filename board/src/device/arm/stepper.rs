//! The light arm as a bare stepper driver: step/dir/enable outputs and a home limit switch,
//! generic over embedded-hal 1.0 `OutputPin` / `InputPin` / `DelayNs`.
//!
//! * Motion follows a trapezoid speed profile computed exactly for constant acceleration:
//!   from rest, step `k` is reached at `t_k = sqrt(2k/a)`, so the `i`-th interval of the ramp
//!   is `t_{i+1} − t_i`; the cruise interval is `1/v_max`; deceleration mirrors acceleration.
//!   Short moves get a triangle. [`trapezoid_intervals_ns`] is the pure profile, tested
//!   against the analytic move time.
//! * Each step is a `pulse_ns` high pulse on STEP followed by the rest of the interval low;
//!   DIR is set `dir_setup_ns` before the first pulse (driver setup time).
//! * While moving toward the switch the switch is read before every step; a pressed switch
//!   stops the move at once ([`StepperError::LimitHit`]) rather than crash the arm.
//! * Homing: seek toward the switch at `home_speed` (at most `home_travel`), back off slowly
//!   until it releases, re-seek slowly for a precise edge, then pull off by `pulloff`; that
//!   point is `home_position`.
//! * Energised only while it has to be: a failed homing or a limit hit disables the driver
//!   before the error returns, and [`Arm::park`] (the end of a session) and [`Arm::stop`]
//!   disable it; a move or homing enables it again.
//!
//! Units: positions in configured units (deg or mm) × `steps_per_unit` microsteps; speeds in
//! units/s, acceleration in units/s², pulse timings in nanoseconds. The blocking delays are the
//! time base: nothing here reads a clock.

use core::fmt;

use embedded_hal::delay::DelayNs;
use embedded_hal::digital::{ErrorKind, ErrorType, InputPin, OutputPin};

use crate::device::{Arm, DeviceError};

/// Stepper geometry and timing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepperConfig {
    /// Microsteps per unit (steps/degree or steps/mm).
    pub steps_per_unit: f64,
    /// Cruise speed, units/s.
    pub max_speed: f64,
    /// Acceleration, units/s².
    pub accel: f64,
    /// Homing seek speed, units/s.
    pub home_speed: f64,
    /// Slow re-seek and back-off speed, units/s.
    pub home_slow_speed: f64,
    /// Most travel searched for the switch, units.
    pub home_travel: f64,
    /// Pull-off distance after homing, units.
    pub pulloff: f64,
    /// Position assigned to the pulled-off point, units.
    pub home_position: f64,
    /// The switch is toward negative positions.
    pub home_negative: bool,
    /// The switch input reads low when pressed.
    pub home_active_low: bool,
    /// The driver's enable input is active low.
    pub enable_active_low: bool,
    /// Swap DIR's sense (motor wired the other way round).
    pub invert_dir: bool,
    /// STEP high time, ns (A4988 ≥ 1 µs, DRV8825 ≥ 1.9 µs).
    pub pulse_ns: u32,
    /// DIR setup time before the first pulse, ns.
    pub dir_setup_ns: u32,
}

impl StepperConfig {
    /// Defaults for the timing and switch sense, with the given motion parameters.
    pub fn new(steps_per_unit: f64, max_speed: f64, accel: f64) -> Self {
        StepperConfig {
            steps_per_unit,
            max_speed,
            accel,
            home_speed: max_speed / 4.0,
            home_slow_speed: max_speed / 20.0,
            home_travel: 400.0,
            pulloff: 1.0,
            home_position: 0.0,
            home_negative: true,
            home_active_low: true,
            enable_active_low: true,
            invert_dir: false,
            pulse_ns: 2_000,
            dir_setup_ns: 1_000,
        }
    }
}

/// Why the stepper arm failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum StepperError {
    /// A pin read or write failed.
    Pin(ErrorKind),
    /// The home switch was not found within `home_travel`.
    HomeNotFound,
    /// The switch stayed pressed while backing off.
    PulloffFailed,
    /// The limit switch was hit during a move; the arm stopped at `at_steps`.
    LimitHit {
        /// Position in microsteps where motion stopped.
        at_steps: i64,
    },
    /// A target that cannot be represented in steps (NaN, infinite, out of range).
    BadTarget,
}

impl fmt::Display for StepperError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StepperError::Pin(k) => write!(f, "stepper GPIO error: {k:?}"),
            StepperError::HomeNotFound => {
                f.write_str("home switch not found within the configured travel")
            }
            StepperError::PulloffFailed => {
                f.write_str("home switch still pressed after backing off (wiring or sense?)")
            }
            StepperError::LimitHit { at_steps } => {
                write!(f, "limit switch hit during a move at step {at_steps}")
            }
            StepperError::BadTarget => f.write_str("target position is not a finite step count"),
        }
    }
}

impl std::error::Error for StepperError {}

fn pin<E: embedded_hal::digital::Error>(e: E) -> StepperError {
    StepperError::Pin(e.kind())
}

/// Step intervals in ns for an `n`-step trapezoid move from rest to rest, at `accel`
/// steps/s² up to `vmax` steps/s. The first interval is `sqrt(2/accel)`.
pub fn trapezoid_intervals_ns(n: u64, vmax: f64, accel: f64) -> impl Iterator<Item = u32> {
    // Steps needed to reach vmax: v² = 2 a k.
    let k_full = (vmax * vmax / (2.0 * accel)).floor() as u64;
    let ramp = k_full.min(n / 2);
    let t = move |k: u64| (2.0 * k as f64 / accel).sqrt();
    let cruise = 1.0 / vmax;
    (0..n).map(move |i| {
        let j = i.min(n - 1 - i);
        let secs = if j < ramp { t(j + 1) - t(j) } else { cruise };
        (secs * 1e9).round().min(u32::MAX as f64) as u32
    })
}

/// Constant-speed intervals (homing): `n` steps at `v` steps/s.
fn constant_interval_ns(v: f64) -> u32 {
    (1e9 / v).round().min(u32::MAX as f64) as u32
}

/// An output that does nothing, for a driver whose enable is hard-wired.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoPin;

impl ErrorType for NoPin {
    type Error = core::convert::Infallible;
}

impl OutputPin for NoPin {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
    fn set_high(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}

/// A step/dir stepper arm with a home switch.
#[derive(Debug)]
pub struct StepperArm<STEP, DIR, EN, HOME, D> {
    step: STEP,
    dir: DIR,
    enable: EN,
    home: HOME,
    delay: D,
    cfg: StepperConfig,
    position: i64,
}

impl<STEP, DIR, EN, HOME, D> StepperArm<STEP, DIR, EN, HOME, D>
where
    STEP: OutputPin,
    DIR: OutputPin,
    EN: OutputPin,
    HOME: InputPin,
    D: DelayNs,
{
    /// The arm at position 0 (unhomed), driver not touched yet.
    pub fn new(step: STEP, dir: DIR, enable: EN, home: HOME, delay: D, cfg: StepperConfig) -> Self {
        StepperArm {
            step,
            dir,
            enable,
            home,
            delay,
            cfg,
            position: 0,
        }
    }

    /// Current position, microsteps.
    pub fn position_steps(&self) -> i64 {
        self.position
    }

    /// Current position, units.
    pub fn position(&self) -> f64 {
        self.position as f64 / self.cfg.steps_per_unit
    }

    /// Gives the pins and the delay back (tests call `.done()` on mocks).
    pub fn release(self) -> (STEP, DIR, EN, HOME, D) {
        (self.step, self.dir, self.enable, self.home, self.delay)
    }

    fn set_enabled(&mut self, on: bool) -> Result<(), StepperError> {
        let high = on != self.cfg.enable_active_low;
        if high {
            self.enable.set_high().map_err(pin)
        } else {
            self.enable.set_low().map_err(pin)
        }
    }

    fn switch_pressed(&mut self) -> Result<bool, StepperError> {
        let high = self.home.is_high().map_err(pin)?;
        Ok(high != self.cfg.home_active_low)
    }

    /// Sets DIR for motion toward positive (`true`) or negative positions.
    fn set_direction(&mut self, positive: bool) -> Result<(), StepperError> {
        if positive != self.cfg.invert_dir {
            self.dir.set_high().map_err(pin)?;
        } else {
            self.dir.set_low().map_err(pin)?;
        }
        self.delay.delay_ns(self.cfg.dir_setup_ns);
        Ok(())
    }

    fn pulse(&mut self, interval_ns: u32, positive: bool) -> Result<(), StepperError> {
        let high = self.cfg.pulse_ns;
        self.step.set_high().map_err(pin)?;
        self.delay.delay_ns(high);
        self.step.set_low().map_err(pin)?;
        self.delay.delay_ns(interval_ns.saturating_sub(high));
        self.position += if positive { 1 } else { -1 };
        Ok(())
    }

    fn towards_switch(&self, positive: bool) -> bool {
        positive != self.cfg.home_negative
    }

    /// `r`, with the driver disabled first if it is an error: a stalled or blocked arm must
    /// not stay energised (heat, and a motor holding against the switch).
    fn disable_on_error<T>(&mut self, r: Result<T, StepperError>) -> Result<T, StepperError> {
        if r.is_err() {
            // The original error is the one to report; a failing enable pin shows on the
            // next call anyway.
            let _ = self.set_enabled(false);
        }
        r
    }

    /// Moves to `target` microsteps along the trapezoid, watching the switch when moving
    /// toward it; on a limit hit the driver is disabled.
    pub fn move_steps(&mut self, target: i64) -> Result<(), StepperError> {
        let r = self.move_steps_inner(target);
        self.disable_on_error(r)
    }

    fn move_steps_inner(&mut self, target: i64) -> Result<(), StepperError> {
        let delta = target - self.position;
        if delta == 0 {
            return Ok(());
        }
        let positive = delta > 0;
        let watch = self.towards_switch(positive);
        self.set_enabled(true)?;
        self.set_direction(positive)?;
        let vmax = self.cfg.max_speed * self.cfg.steps_per_unit;
        let accel = self.cfg.accel * self.cfg.steps_per_unit;
        for interval in trapezoid_intervals_ns(delta.unsigned_abs(), vmax, accel) {
            if watch && self.switch_pressed()? {
                return Err(StepperError::LimitHit {
                    at_steps: self.position,
                });
            }
            self.pulse(interval, positive)?;
        }
        Ok(())
    }

    /// Steps at constant `speed` (units/s) in `positive` direction until the switch reads
    /// `until_pressed`, at most `max_steps`; returns whether the condition was met.
    fn seek(
        &mut self,
        positive: bool,
        speed: f64,
        until_pressed: bool,
        max_steps: u64,
    ) -> Result<bool, StepperError> {
        self.set_direction(positive)?;
        let interval = constant_interval_ns(speed * self.cfg.steps_per_unit);
        for _ in 0..max_steps {
            if self.switch_pressed()? == until_pressed {
                return Ok(true);
            }
            self.pulse(interval, positive)?;
        }
        Ok(self.switch_pressed()? == until_pressed)
    }

    /// The homing cycle (see the module doc); on failure the driver is disabled.
    pub fn home_cycle(&mut self) -> Result<(), StepperError> {
        let r = self.home_cycle_inner();
        self.disable_on_error(r)
    }

    fn home_cycle_inner(&mut self) -> Result<(), StepperError> {
        let spu = self.cfg.steps_per_unit;
        let toward = !self.cfg.home_negative;
        self.set_enabled(true)?;
        let travel = (self.cfg.home_travel * spu).ceil() as u64;
        if !self.seek(toward, self.cfg.home_speed, true, travel)? {
            return Err(StepperError::HomeNotFound);
        }
        // Back off until released: at most the pull-off plus a margin of 1 unit.
        let back = ((self.cfg.pulloff + 1.0) * spu).ceil() as u64;
        if !self.seek(!toward, self.cfg.home_slow_speed, false, back)? {
            return Err(StepperError::PulloffFailed);
        }
        if !self.seek(toward, self.cfg.home_slow_speed, true, back)? {
            return Err(StepperError::HomeNotFound);
        }
        let pull = (self.cfg.pulloff * spu).round() as u64;
        self.set_direction(!toward)?;
        let interval = constant_interval_ns(self.cfg.home_slow_speed * spu);
        for _ in 0..pull {
            self.pulse(interval, !toward)?;
        }
        self.position = (self.cfg.home_position * spu).round() as i64;
        Ok(())
    }

    fn to_steps(&self, position: f64) -> Result<i64, StepperError> {
        let s = (position * self.cfg.steps_per_unit).round();
        if s.is_finite() && s.abs() < 9.0e15 {
            Ok(s as i64)
        } else {
            Err(StepperError::BadTarget)
        }
    }
}

impl<STEP, DIR, EN, HOME, D> Arm for StepperArm<STEP, DIR, EN, HOME, D>
where
    STEP: OutputPin,
    DIR: OutputPin,
    EN: OutputPin,
    HOME: InputPin,
    D: DelayNs,
{
    fn home(&mut self) -> Result<(), DeviceError> {
        Ok(self.home_cycle()?)
    }
    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        let target = self.to_steps(position)?;
        self.move_steps(target)?;
        Ok(self.position())
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        // Moves block the caller, so there is no motion in flight here: de-energise.
        Ok(self.set_enabled(false)?)
    }
    fn park(&mut self) -> Result<(), DeviceError> {
        Ok(self.set_enabled(false)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::delay::{CheckedDelay, NoopDelay, Transaction as D};
    use embedded_hal_mock::eh1::digital::{Mock as Pin, State, Transaction as T};

    /// Discretisation of the ramp (whole steps) against the continuous trapezoid time:
    /// at most one cruise interval per ramp end, relative to moves of hundreds of steps.
    const TOL_RAMP_TIME: f64 = 0.01;
    /// Each interval is rounded to whole ns: ≤ 0.5 ns per step, over moves of ~0.1 s.
    const TOL_NS_ROUNDING: f64 = 1e-6;

    fn pulses(n: usize) -> Vec<T> {
        (0..n)
            .flat_map(|_| [T::set(State::High), T::set(State::Low)])
            .collect()
    }

    fn cfg() -> StepperConfig {
        StepperConfig::new(10.0, 100.0, 1000.0)
    }

    #[test]
    fn ramp_matches_analytic_trapezoid_time() {
        // 2000 steps, vmax 1000 steps/s, a 5000 steps/s²: accel 0.2 s over 100 steps.
        let (n, v, a) = (2000u64, 1000.0, 5000.0);
        let iv: Vec<u32> = trapezoid_intervals_ns(n, v, a).collect();
        assert_eq!(iv.len(), 2000);
        let total: f64 = iv.iter().map(|&x| x as f64 * 1e-9).sum();
        let analytic = n as f64 / v + v / a;
        assert!(
            ((total - analytic) / analytic).abs() < TOL_RAMP_TIME,
            "{total} vs {analytic}"
        );
        // First interval from rest, cruise in the middle, symmetric ends, monotone ramp.
        assert_eq!(iv[0], ((2.0 / a).sqrt() * 1e9).round() as u32);
        assert_eq!(iv[1000], 1_000_000);
        assert_eq!(
            iv[..100],
            iv[1900..].iter().rev().copied().collect::<Vec<_>>()[..]
        );
        assert!(iv[..100].windows(2).all(|w| w[0] > w[1]));
    }

    #[test]
    fn short_moves_are_triangles_never_reaching_vmax() {
        let (v, a) = (1000.0, 5000.0);
        let iv: Vec<u32> = trapezoid_intervals_ns(40, v, a).collect();
        assert!(iv.iter().all(|&x| x > 1_000_000), "reached cruise");
        let total: f64 = iv.iter().map(|&x| x as f64 * 1e-9).sum();
        // Triangle: accelerate over n/2 then decelerate: T = 2 sqrt(2 (n/2) / a).
        let analytic = 2.0 * (2.0 * 20.0 / a).sqrt();
        assert!(
            ((total - analytic) / analytic).abs() < TOL_NS_ROUNDING,
            "{total} vs {analytic}"
        );
        assert_eq!(trapezoid_intervals_ns(1, v, a).count(), 1);
        assert_eq!(trapezoid_intervals_ns(0, v, a).count(), 0);
    }

    #[test]
    fn positive_move_pulses_with_ramp_delays_and_no_switch_reads() {
        let c = cfg();
        let spu = c.steps_per_unit;
        let iv: Vec<u32> = trapezoid_intervals_ns(3, c.max_speed * spu, c.accel * spu).collect();
        let mut delays = vec![D::delay_ns(c.dir_setup_ns)];
        for &i in &iv {
            delays.push(D::delay_ns(c.pulse_ns));
            delays.push(D::delay_ns(i - c.pulse_ns));
        }
        let step = Pin::new(&pulses(3));
        let dir = Pin::new(&[T::set(State::High)]);
        let en = Pin::new(&[T::set(State::Low)]); // active low: enabled
        let home = Pin::new(&[]); // moving away from the switch: never read
        let delay = CheckedDelay::new(&delays);
        let mut arm = StepperArm::new(step, dir, en, home, delay, c);
        assert_eq!(arm.move_to(0.3).unwrap(), 0.3);
        assert_eq!(arm.position_steps(), 3);
        let (mut s, mut d, mut e, mut h, mut dl) = arm.release();
        s.done();
        d.done();
        e.done();
        h.done();
        dl.done();
    }

    #[test]
    fn negative_move_sets_dir_low_and_reads_switch_each_step() {
        let c = StepperConfig {
            invert_dir: false,
            ..cfg()
        };
        let step = Pin::new(&pulses(2));
        let dir = Pin::new(&[T::set(State::Low)]);
        let en = Pin::new(&[T::set(State::Low)]);
        let home = Pin::new(&[T::get(State::High), T::get(State::High)]); // not pressed
        let mut arm = StepperArm::new(step, dir, en, home, NoopDelay::new(), c);
        assert_eq!(arm.move_to(-0.2).unwrap(), -0.2);
        let (mut s, mut d, mut e, mut h, _) = arm.release();
        s.done();
        d.done();
        e.done();
        h.done();
    }

    #[test]
    fn inverted_dir_and_enable_sense() {
        let c = StepperConfig {
            invert_dir: true,
            enable_active_low: false,
            ..cfg()
        };
        let step = Pin::new(&pulses(1));
        let dir = Pin::new(&[T::set(State::Low)]);
        let en = Pin::new(&[T::set(State::High), T::set(State::Low)]);
        let home = Pin::new(&[]);
        let mut arm = StepperArm::new(step, dir, en, home, NoopDelay::new(), c);
        arm.move_to(0.1).unwrap();
        arm.stop().unwrap(); // disable: active-high enable goes low
        let (mut s, mut d, mut e, mut h, _) = arm.release();
        s.done();
        d.done();
        e.done();
        h.done();
    }

    #[test]
    fn limit_switch_stops_a_move_toward_it() {
        let step = Pin::new(&pulses(1));
        let dir = Pin::new(&[T::set(State::Low)]);
        // Enabled for the move, disabled (active low: high) when the switch stops it.
        let en = Pin::new(&[T::set(State::Low), T::set(State::High)]);
        // Free on the first step, pressed (active low) before the second.
        let home = Pin::new(&[T::get(State::High), T::get(State::Low)]);
        let mut arm = StepperArm::new(step, dir, en, home, NoopDelay::new(), cfg());
        let e = arm.move_steps(-5).unwrap_err();
        assert_eq!(e, StepperError::LimitHit { at_steps: -1 });
        assert_eq!(arm.position_steps(), -1);
        let (mut s, mut d, mut e, mut h, _) = arm.release();
        s.done();
        d.done();
        e.done();
        h.done();
    }

    #[test]
    fn homing_seeks_backs_off_reseeks_and_pulls_off() {
        let c = StepperConfig {
            pulloff: 0.2, // 2 steps
            home_position: -90.0,
            ..cfg()
        };
        // Seek: free, free, pressed (2 steps). Back off: pressed, free (1 step).
        // Re-seek: free, pressed (1 step). Pull-off: 2 steps, no reads.
        let home = Pin::new(&[
            T::get(State::High),
            T::get(State::High),
            T::get(State::Low),
            T::get(State::Low),
            T::get(State::High),
            T::get(State::High),
            T::get(State::Low),
        ]);
        let step = Pin::new(&pulses(2 + 1 + 1 + 2));
        let dir = Pin::new(&[
            T::set(State::Low),  // toward the switch (negative)
            T::set(State::High), // back off
            T::set(State::Low),  // re-seek
            T::set(State::High), // pull off
        ]);
        // Enabled for homing; parked (disabled) when the session is over.
        let en = Pin::new(&[T::set(State::Low), T::set(State::High)]);
        let mut arm = StepperArm::new(step, dir, en, home, NoopDelay::new(), c);
        arm.home().unwrap();
        assert_eq!(arm.position(), -90.0);
        arm.park().unwrap();
        let (mut s, mut d, mut e, mut h, _) = arm.release();
        s.done();
        d.done();
        e.done();
        h.done();
    }

    #[test]
    fn homing_gives_up_after_the_configured_travel() {
        let c = StepperConfig {
            home_travel: 0.3, // 3 steps
            ..cfg()
        };
        let home = Pin::new(&vec![T::get(State::High); 4]);
        let step = Pin::new(&pulses(3));
        let dir = Pin::new(&[T::set(State::Low)]);
        // Enabled to seek, disabled again when the switch was not found.
        let en = Pin::new(&[T::set(State::Low), T::set(State::High)]);
        let mut arm = StepperArm::new(step, dir, en, home, NoopDelay::new(), c);
        let e = arm.home_cycle().unwrap_err();
        assert_eq!(e, StepperError::HomeNotFound);
        let (mut s, mut d, mut e, mut h, _) = arm.release();
        s.done();
        d.done();
        e.done();
        h.done();
    }

    #[test]
    fn nan_target_is_refused_without_touching_pins() {
        let mut arm = StepperArm::new(
            Pin::new(&[]),
            Pin::new(&[]),
            Pin::new(&[]),
            Pin::new(&[]),
            NoopDelay::new(),
            cfg(),
        );
        let e = arm.move_to(f64::NAN).unwrap_err();
        assert_eq!(
            *e.downcast::<StepperError>().unwrap(),
            StepperError::BadTarget
        );
        let (mut s, mut d, mut e, mut h, _) = arm.release();
        s.done();
        d.done();
        e.done();
        h.done();
    }
}
