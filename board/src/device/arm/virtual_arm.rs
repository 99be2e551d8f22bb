//! `VirtualArm`: a simulated rotary light arm, and the [`LightTrack`] that says where its
//! light is at any time (what a synthetic camera, `crate::synth::SynthCamera`, renders).
//!
//! The arm keeps the real arms' contract ([`Arm`]): [`Arm::home`] runs a homing cycle (a
//! seek to the switch at the low end of the travel, then a pull-off) when the arm is
//! configured to home, and a homing arm refuses to move before it (GRBL's alarm lock after
//! power-up with `$22=1`); [`Arm::move_to`] blocks until the motion has finished and
//! returns the position reached; a target outside the travel is refused before anything
//! moves (GRBL's soft limits, error 15), and [`VirtualArm::check_plan`] refuses a whole
//! plan up front, as the rig does with GRBL's `$$` travel.
//!
//! Motion: a trapezoidal profile (`accel` up to `speed`, rest to rest) for moves, constant
//! `home_speed` for the homing seek, all waited out on the injected [`Clock`]. After every
//! move the light rings down: it swings about the target by `vibration · (1 − τ/T)² ·
//! sin(2π f τ)` for τ < T = `settle`, then stands exactly at the target. A session whose
//! settle wait (`[session] settle_ms`, the [`crate::device::Settle`] wrapper) is shorter
//! than `settle` therefore captures the light still swinging, as on a real arm.
//!
//! Units: positions in the arm's units (degrees for the synthetic scene's arc), speeds in
//! units/s, acceleration in units/s², times on the clock's time base (for
//! [`crate::clock::StdClock`], `CLOCK_MONOTONIC`, the time base of frame timestamps).

use std::fmt;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use crate::clock::Clock;
use crate::device::{Arm, DeviceError};

/// The simulated arm's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualArmConfig {
    /// Cruise speed, units/s.
    pub speed: f64,
    /// Acceleration and deceleration, units/s².
    pub accel: f64,
    /// Homing seek speed, units/s.
    pub home_speed: f64,
    /// Travel (low, high), units; the home switch sits at the low end.
    pub travel: (f64, f64),
    /// Distance the homing cycle backs off the switch, units: after homing the arm stands
    /// at `travel.0 + pulloff`.
    pub pulloff: f64,
    /// Where the arm stands when it is switched on, units.
    pub power_up: f64,
    /// Run the homing cycle in [`Arm::home`] (and refuse moves before it).
    pub home: bool,
    /// How long the light swings after a move ends.
    pub settle: Duration,
    /// Swing amplitude at the end of a move, units.
    pub vibration: f64,
    /// Swing frequency, Hz.
    pub vibration_hz: f64,
}

impl Default for VirtualArmConfig {
    /// A bench arm: 120 °/s, 600 °/s², homing at 60 °/s onto a switch at −90°, travel
    /// −90 … 90°, 2° pull-off, a 0.3° swing at 6 Hz that rings down in 150 ms.
    fn default() -> Self {
        VirtualArmConfig {
            speed: 120.0,
            accel: 600.0,
            home_speed: 60.0,
            travel: (-90.0, 90.0),
            pulloff: 2.0,
            power_up: 0.0,
            home: true,
            settle: Duration::from_millis(150),
            vibration: 0.3,
            vibration_hz: 6.0,
        }
    }
}

impl VirtualArmConfig {
    /// Checks the parameters; returns the offending field's name and why.
    pub fn check(&self) -> Result<(), (&'static str, &'static str)> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.speed) {
            return Err(("speed", "must be positive"));
        }
        if !pos(self.accel) {
            return Err(("accel", "must be positive"));
        }
        if !pos(self.home_speed) {
            return Err(("home_speed", "must be positive"));
        }
        let (lo, hi) = self.travel;
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(("travel", "must be [low, high] with low < high"));
        }
        if !(self.pulloff.is_finite() && self.pulloff >= 0.0 && lo + self.pulloff <= hi) {
            return Err(("pulloff", "must be zero or positive and inside the travel"));
        }
        if !(self.power_up.is_finite() && (lo..=hi).contains(&self.power_up)) {
            return Err(("power_up", "must lie inside the travel"));
        }
        if !(self.vibration.is_finite() && self.vibration >= 0.0) {
            return Err(("vibration", "must be zero or positive"));
        }
        if !pos(self.vibration_hz) {
            return Err(("vibration_hz", "must be positive"));
        }
        Ok(())
    }
}

/// Why the virtual arm refused.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum VirtualArmError {
    /// A homing arm was asked to move before [`Arm::home`].
    NotHomed,
    /// The target lies outside the travel (nothing moved).
    OutsideTravel {
        /// The refused target.
        position: f64,
        /// The travel.
        travel: (f64, f64),
    },
    /// The target is not a number.
    BadTarget,
}

impl fmt::Display for VirtualArmError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            VirtualArmError::NotHomed => {
                write!(f, "virtual arm: not homed (it homes in its homing cycle)")
            }
            VirtualArmError::OutsideTravel { position, travel } => write!(
                f,
                "virtual arm: position {position} is outside the travel {} … {} ([arm.virtual] travel)",
                travel.0, travel.1
            ),
            VirtualArmError::BadTarget => write!(f, "virtual arm: the target is not a number"),
        }
    }
}

impl std::error::Error for VirtualArmError {}

/// One leg of motion: from `from` at `t0` to `to`, then the ring-down.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Leg {
    t0: Duration,
    from: f64,
    to: f64,
    /// Time spent accelerating (= decelerating), s.
    t_ramp: f64,
    /// Time at cruise, s.
    t_cruise: f64,
    /// Peak speed, units/s.
    v_peak: f64,
    accel: f64,
    /// The ring-down after the leg.
    settle: Duration,
    vibration: f64,
    vibration_hz: f64,
}

impl Leg {
    /// A rest-to-rest trapezoid (a triangle when the move is too short to reach `speed`).
    fn trapezoid(t0: Duration, from: f64, to: f64, speed: f64, accel: f64) -> Leg {
        let d = (to - from).abs();
        let d_ramp = speed * speed / (2.0 * accel);
        let (t_ramp, t_cruise, v_peak) = if 2.0 * d_ramp >= d {
            let t = (d / accel).sqrt();
            (t, 0.0, accel * t)
        } else {
            (speed / accel, (d - 2.0 * d_ramp) / speed, speed)
        };
        Leg {
            t0,
            from,
            to,
            t_ramp,
            t_cruise,
            v_peak,
            accel,
            settle: Duration::ZERO,
            vibration: 0.0,
            vibration_hz: 1.0,
        }
    }

    /// A constant-speed leg (the homing seek and pull-off).
    fn constant(t0: Duration, from: f64, to: f64, speed: f64) -> Leg {
        Leg {
            t0,
            from,
            to,
            t_ramp: 0.0,
            t_cruise: (to - from).abs() / speed,
            v_peak: speed,
            accel: f64::INFINITY,
            settle: Duration::ZERO,
            vibration: 0.0,
            vibration_hz: 1.0,
        }
    }

    fn with_ring(mut self, settle: Duration, vibration: f64, hz: f64) -> Leg {
        if self.to != self.from {
            self.settle = settle;
            self.vibration = vibration;
            self.vibration_hz = hz;
        }
        self
    }

    /// How long the motion takes (without the ring-down).
    fn duration(&self) -> Duration {
        Duration::from_secs_f64(2.0 * self.t_ramp + self.t_cruise)
    }

    /// The position at `t`: `from` before the leg, on the profile during it, the target
    /// plus the swing during the ring-down, exactly `to` after it.
    fn at(&self, t: Duration) -> f64 {
        let sign = if self.to >= self.from { 1.0 } else { -1.0 };
        let Some(dt) = t.checked_sub(self.t0) else {
            return self.from;
        };
        let s = dt.as_secs_f64();
        let total = 2.0 * self.t_ramp + self.t_cruise;
        if s < total {
            let a = self.accel;
            let travelled = if s < self.t_ramp {
                0.5 * a * s * s
            } else if s < self.t_ramp + self.t_cruise {
                0.5 * self.v_peak * self.t_ramp + self.v_peak * (s - self.t_ramp)
            } else {
                let r = total - s;
                let d = (self.to - self.from).abs();
                d - if self.t_ramp > 0.0 {
                    0.5 * a * r * r
                } else {
                    0.0
                }
            };
            return self.from + sign * travelled;
        }
        let tau = s - total;
        let ring = self.settle.as_secs_f64();
        if tau < ring && self.vibration > 0.0 {
            let env = 1.0 - tau / ring;
            let swing = self.vibration
                * env
                * env
                * (2.0 * core::f64::consts::PI * self.vibration_hz * tau).sin();
            return self.to + sign * swing;
        }
        self.to
    }
}

/// Where a virtual arm's light is, over time: the arm writes each leg of its motion as it
/// starts it, and anyone holding a clone reads the position at a time on the same clock.
/// A track no arm has written to holds no position.
#[derive(Debug, Clone, Default)]
pub struct LightTrack {
    leg: Arc<Mutex<Option<Leg>>>,
}

impl LightTrack {
    /// A track no arm carries yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// The arm's actual position at `t` (moving, ringing down, or at rest); `None` if no
    /// arm has placed the light.
    pub fn position_at(&self, t: Duration) -> Option<f64> {
        self.lock().map(|leg| leg.at(t))
    }

    fn lock(&self) -> Option<Leg> {
        // A leg is plain data, written whole: a panic elsewhere cannot leave it torn.
        *self.leg.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn set(&self, leg: Leg) {
        *self.leg.lock().unwrap_or_else(PoisonError::into_inner) = Some(leg);
    }
}

/// The simulated arm (see the module doc).
#[derive(Debug)]
pub struct VirtualArm<C> {
    cfg: VirtualArmConfig,
    clock: C,
    track: LightTrack,
    position: f64,
    homed: bool,
}

impl<C: Clock> VirtualArm<C> {
    /// The arm at its power-up position, carrying the light of `track`. `cfg` must pass
    /// [`VirtualArmConfig::check`] (the rig's config does).
    pub fn new(cfg: VirtualArmConfig, mut clock: C, track: LightTrack) -> Self {
        let now = clock.now();
        track.set(Leg::constant(now, cfg.power_up, cfg.power_up, 1.0));
        VirtualArm {
            position: cfg.power_up,
            homed: !cfg.home,
            cfg,
            clock,
            track,
        }
    }

    /// The track its light moves on.
    pub fn track(&self) -> &LightTrack {
        &self.track
    }

    /// The position the last motion ended at.
    pub fn position(&self) -> f64 {
        self.position
    }

    /// Refuses a plan with a position outside the travel, before anything moves.
    pub fn check_plan(&self, positions: &[f64]) -> Result<(), VirtualArmError> {
        positions.iter().try_for_each(|&p| self.check_target(p))
    }

    fn check_target(&self, p: f64) -> Result<(), VirtualArmError> {
        if !p.is_finite() {
            return Err(VirtualArmError::BadTarget);
        }
        let (lo, hi) = self.cfg.travel;
        if p < lo || p > hi {
            return Err(VirtualArmError::OutsideTravel {
                position: p,
                travel: self.cfg.travel,
            });
        }
        Ok(())
    }

    /// Runs `leg` to its end on the clock.
    fn run(&mut self, leg: Leg) {
        self.track.set(leg);
        self.clock.sleep(leg.duration());
        self.position = leg.to;
    }
}

impl<C: Clock> Arm for VirtualArm<C> {
    fn home(&mut self) -> Result<(), DeviceError> {
        if !self.cfg.home {
            return Ok(());
        }
        let c = self.cfg;
        let switch = c.travel.0;
        let now = self.clock.now();
        self.run(Leg::constant(now, self.position, switch, c.home_speed));
        let now = self.clock.now();
        self.run(Leg::constant(
            now,
            switch,
            switch + c.pulloff,
            c.home_speed / 5.0,
        ));
        self.homed = true;
        Ok(())
    }

    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        if !self.homed {
            return Err(VirtualArmError::NotHomed.into());
        }
        self.check_target(position)?;
        let c = self.cfg;
        let now = self.clock.now();
        let leg = Leg::trapezoid(now, self.position, position, c.speed, c.accel).with_ring(
            c.settle,
            c.vibration,
            c.vibration_hz,
        );
        self.run(leg);
        Ok(self.position)
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        // Moves block the caller, so no motion is in flight here.
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;

    /// Float tolerance on positions computed from the profile.
    const TOL: f64 = 1e-9;

    fn arm(cfg: VirtualArmConfig) -> (VirtualArm<ManualClock>, ManualClock, LightTrack) {
        let clock = ManualClock::new();
        let track = LightTrack::new();
        (
            VirtualArm::new(cfg, clock.clone(), track.clone()),
            clock,
            track,
        )
    }

    #[test]
    fn homing_seeks_the_switch_then_pulls_off_and_moves_take_the_profile_time() {
        let (mut a, clock, track) = arm(VirtualArmConfig::default());
        assert_eq!(track.position_at(clock.elapsed()), Some(0.0));
        // A homing arm refuses to move before homing, and nothing moves.
        let e = a.move_to(10.0).unwrap_err();
        assert!(e.to_string().contains("not homed"), "{e}");
        assert_eq!(clock.elapsed(), Duration::ZERO);
        a.home().unwrap();
        // 90° at 60 °/s, then 2° at 12 °/s.
        let homing = 90.0 / 60.0 + 2.0 / 12.0;
        assert!((clock.elapsed().as_secs_f64() - homing).abs() < 1e-6);
        assert_eq!(a.position(), -88.0);
        // −88 → 0: 88° with 12° ramps at each end (120²/(2·600)), 64° at cruise.
        let t0 = clock.elapsed();
        assert_eq!(a.move_to(0.0).unwrap(), 0.0);
        let want = 2.0 * 0.2 + 64.0 / 120.0;
        assert!(((clock.elapsed() - t0).as_secs_f64() - want).abs() < 1e-6);
        // Half way in time is half way in space (the profile is symmetric).
        let mid = t0 + Duration::from_secs_f64(want / 2.0);
        assert!((track.position_at(mid).unwrap() + 44.0).abs() < 1e-6);
        // A short move never reaches cruise: t = 2 √(d/a).
        let t1 = clock.elapsed();
        a.move_to(6.0).unwrap();
        let want = 2.0 * (6.0f64 / 600.0).sqrt();
        assert!(((clock.elapsed() - t1).as_secs_f64() - want).abs() < 1e-6);
    }

    #[test]
    fn the_light_swings_while_the_arm_settles_then_stands_exactly_at_the_target() {
        let (mut a, clock, track) = arm(VirtualArmConfig::default());
        a.home().unwrap();
        a.move_to(20.0).unwrap();
        let end = clock.elapsed();
        let at = |ms: f64| track.position_at(end + Duration::from_secs_f64(ms / 1000.0));
        // A quarter period of 6 Hz in: near the full (decayed) amplitude.
        let swing = at(1000.0 / 24.0).unwrap() - 20.0;
        let env = 1.0 - (1.0 / 24.0) / 0.15;
        assert!((swing - 0.3 * env * env).abs() < TOL, "{swing}");
        // From the end of the ring-down on: the target, bit for bit.
        assert_eq!(at(150.0), Some(20.0));
        assert_eq!(at(5000.0), Some(20.0));
    }

    #[test]
    fn targets_outside_the_travel_are_refused_before_anything_moves() {
        let cfg = VirtualArmConfig {
            home: false,
            ..VirtualArmConfig::default()
        };
        let (mut a, clock, _) = arm(cfg);
        a.home().unwrap();
        assert_eq!(
            clock.elapsed(),
            Duration::ZERO,
            "a non-homing arm stays put"
        );
        let e = a.check_plan(&[0.0, 45.0, 95.0]).unwrap_err();
        assert_eq!(
            e,
            VirtualArmError::OutsideTravel {
                position: 95.0,
                travel: (-90.0, 90.0)
            }
        );
        assert!(a.move_to(-91.0).is_err());
        assert!(a.move_to(f64::NAN).is_err());
        assert_eq!(clock.elapsed(), Duration::ZERO);
        assert_eq!(a.position(), 0.0);
        assert!(a.check_plan(&[-90.0, 90.0]).is_ok());
    }

    #[test]
    fn config_check_names_the_field() {
        let bad = |f: fn(&mut VirtualArmConfig)| {
            let mut c = VirtualArmConfig::default();
            f(&mut c);
            c.check().unwrap_err().0
        };
        assert!(VirtualArmConfig::default().check().is_ok());
        assert_eq!(bad(|c| c.speed = 0.0), "speed");
        assert_eq!(bad(|c| c.travel = (10.0, -10.0)), "travel");
        assert_eq!(bad(|c| c.power_up = 100.0), "power_up");
        assert_eq!(bad(|c| c.vibration_hz = f64::NAN), "vibration_hz");
    }
}
