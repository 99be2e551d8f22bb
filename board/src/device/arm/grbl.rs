//! The light arm driven by a GRBL 1.1 controller over any byte transport.
//!
//! [`GrblArm`] implements [`Arm`] on top of the pure protocol in [`crate::protocol::gcode`]: it owns a
//! transport (`embedded_io::{Read, Write, ReadReady}`: a serial port on the rig, a pty or a
//! scripted buffer in tests) and an injected [`Clock`] for every timeout, so tests against
//! scripted peers never sleep.
//!
//! Guarantees:
//! * Bring-up ([`GrblArm::open`]) does not rely on the port open resetting the board: it polls
//!   `?` until GRBL answers (GRBL ignores input for about a second after power-up), then
//!   soft-resets with 0x18 and waits for the `Grbl 1.1` banner; each wait has a timeout that
//!   names what it was waiting for.
//! * [`Arm::move_to`] returns only after motion has *finished*: `ok` only means "queued", so a
//!   move is followed by `G4 P0` (whose `ok` waits for the planner to drain) and then `?` is
//!   polled until the machine reports `Idle`.
//! * `error:N` and `ALARM:N` become [`GrblError::Error`] / [`GrblError::Alarm`] with GRBL's
//!   meaning in `Display`. After ALARM:1/2 GRBL answers nothing (not even `?`) until 0x18;
//!   the arm remembers that and [`Arm::home`] soft-resets before unlocking or homing.
//! * [`Arm::stop`] sends feed hold `!`, waits (bounded) for the hold to complete, then soft
//!   reset 0x18 and waits for the banner.
//! * Every wait is bounded, and a silent controller is found within
//!   [`GrblConfig::reply_timeout`] even mid-move: while a move (or `$H`) runs, `?` is polled
//!   every [`GrblConfig::poll_interval`] and each must be answered in time; only a controller
//!   that keeps answering may take the whole [`GrblConfig::motion_timeout`].
//! * An interrupt flag ([`Arm::interrupt_on`], raised by SIGTERM/SIGINT on the rig) ends any
//!   wait within about a millisecond (a poll interval at most) with
//!   [`crate::device::Interrupted`]; only [`Arm::stop`]'s own bounded waits ignore it.
//! * Machine space: bring-up reads `$$` ([`GrblArm::machine`]). With homing on (`$22=1`)
//!   GRBL 1.1 sets machine coordinates at `$H` so that the travel is `−$130 … 0` whichever
//!   way it homes (`$23`): the switch is at MPos 0 when homing towards + (the default), at
//!   −$130 when towards −, and the pull-off `$27` leaves the arm that far inside. With hard
//!   limits (`$21=1`) touching the switch is `ALARM:1`, so the usable travel stops `$27`
//!   short of the switch end. The session's positions are *work* coordinates: after homing
//!   the arm sets the G54 origin to [`GrblConfig::work_origin`] (`G10 L2 P1 X…`), and
//!   [`GrblArm::check_plan`] refuses, before anything moves, a plan whose machine targets
//!   leave the usable travel.
//!
//! Units: positions are in the configured units of the one configured axis (mm, or degrees
//! when GRBL's steps/mm setting holds steps/degree); feeds in units/min; timeouts in
//! [`Duration`]s on the injected clock.

use core::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use embedded_io::{Read, ReadReady, Write};

use crate::clock::Clock;
use crate::device::{Arm, DeviceError, Interrupted};
use crate::protocol::gcode::{
    alarm_meaning, error_meaning, parse_line, Axis, CharCounter, Coords, FlowError, Line,
    MachineState, ParseError, Realtime, Response, StatusReport,
};

/// Longest line accepted from GRBL before the link gives up on it (GRBL's own are < 100).
pub const MAX_RX_LINE: usize = 256;

/// How the arm drives the controller.
#[derive(Debug, Clone, PartialEq)]
pub struct GrblConfig {
    /// The one axis the arm moves.
    pub axis: Axis,
    /// Feed in units/min for G1 moves; `None` uses G0 rapids at GRBL's max rate.
    pub feed: Option<f64>,
    /// `home()` runs the `$H` cycle (needs `$22=1`) instead of only unlocking with `$X`.
    pub home: bool,
    /// Bring-up: how long to poll `?` for a first answer.
    pub answer_timeout: Duration,
    /// Bring-up and stop: how long to wait for the banner after 0x18.
    pub banner_timeout: Duration,
    /// Per `ok`/`error:N` of a non-motion line, and per `?` answer.
    pub reply_timeout: Duration,
    /// Longest a single move (or the `$H` cycle) may take until `Idle`.
    pub motion_timeout: Duration,
    /// Interval between `?` polls while waiting.
    pub poll_interval: Duration,
    /// Machine coordinate (MPos) of the session's position 0: set as the G54 work origin
    /// after homing (`G10 L2 P1`); `None` leaves GRBL's work offset as it is.
    pub work_origin: Option<f64>,
}

impl Default for GrblConfig {
    fn default() -> Self {
        GrblConfig {
            axis: Axis::X,
            feed: None,
            home: false,
            answer_timeout: Duration::from_millis(3000),
            banner_timeout: Duration::from_millis(2000),
            reply_timeout: Duration::from_millis(1000),
            motion_timeout: Duration::from_secs(120),
            poll_interval: Duration::from_millis(50),
            work_origin: None,
        }
    }
}

/// Something the controller said that does not fit the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ProtocolError {
    /// A received line did not parse.
    Parse(ParseError),
    /// Flow control was violated (an `ok` with nothing in flight, a line too long).
    Flow(FlowError),
    /// The banner names a version other than 1.1.
    Version,
    /// A received line exceeded [`MAX_RX_LINE`] bytes or was not UTF-8.
    Garbled,
    /// A status report without a position for the configured axis.
    NoPosition,
}

impl fmt::Display for ProtocolError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ProtocolError::Parse(e) => write!(f, "unparseable line from GRBL: {e}"),
            ProtocolError::Flow(e) => write!(f, "flow control: {e}"),
            ProtocolError::Version => f.write_str("controller is not GRBL 1.1"),
            ProtocolError::Garbled => f.write_str("garbled line from the controller"),
            ProtocolError::NoPosition => f.write_str("status report lacks the arm's axis"),
        }
    }
}

/// Why the arm failed; one variant per decision the caller can make.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum GrblError {
    /// Nothing useful arrived in time.
    Timeout {
        /// What the link was waiting for.
        waiting_for: &'static str,
        /// How long it waited, milliseconds.
        after_ms: u64,
    },
    /// `ALARM:N`: motion stopped, controller locked (1 hard limit, 2 soft limit, 3 reset
    /// during motion, 6..9 homing failures).
    Alarm(u8),
    /// `error:N`: the line was rejected.
    Error(u8),
    /// The controller said something that breaks the protocol.
    Protocol(ProtocolError),
    /// The transport failed.
    Io(embedded_io::ErrorKind),
    /// The interrupt flag was raised ([`Arm::interrupt_on`]): the wait was given up so the
    /// caller can stop the arm.
    Interrupted,
}

impl fmt::Display for GrblError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GrblError::Timeout {
                waiting_for,
                after_ms,
            } => write!(
                f,
                "GRBL: timed out after {after_ms} ms waiting for {waiting_for}"
            ),
            GrblError::Alarm(n) => write!(f, "GRBL ALARM:{n}: {}", alarm_meaning(*n)),
            GrblError::Error(n) => write!(f, "GRBL error:{n}: {}", error_meaning(*n)),
            GrblError::Protocol(p) => write!(f, "GRBL protocol: {p}"),
            GrblError::Io(k) => write!(f, "GRBL transport I/O error: {k:?}"),
            GrblError::Interrupted => f.write_str("GRBL: wait interrupted by a stop request"),
        }
    }
}

impl std::error::Error for GrblError {}

impl From<FlowError> for GrblError {
    fn from(e: FlowError) -> Self {
        GrblError::Protocol(ProtocolError::Flow(e))
    }
}

fn io_err<E: embedded_io::Error>(e: E) -> GrblError {
    GrblError::Io(e.kind())
}

/// The machine space as `$$` describes it (the settings the arm needs).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MachineSettings {
    /// `$20`: soft limits.
    pub soft_limits: bool,
    /// `$21`: hard limits (touching a switch raises `ALARM:1`).
    pub hard_limits: bool,
    /// `$22`: homing cycle enabled.
    pub homing: bool,
    /// `$23` bit of the arm's axis: homes towards − (the switch at −$130).
    pub homes_negative: bool,
    /// `$27`: homing pull-off, units.
    pub pulloff: f64,
    /// `$130 + axis`: maximum travel of the arm's axis, units.
    pub max_travel: Option<f64>,
}

impl MachineSettings {
    /// The machine coordinates the arm may be commanded to, when GRBL defines them (homing
    /// on and `$13x` known): `−$130 … 0`, less `$27` at the switch end with hard limits.
    pub fn usable_travel(&self) -> Option<(f64, f64)> {
        let travel = self.max_travel.filter(|_| self.homing)?;
        let (mut lo, mut hi) = (-travel, 0.0);
        if self.hard_limits {
            if self.homes_negative {
                lo += self.pulloff;
            } else {
                hi -= self.pulloff;
            }
        }
        Some((lo, hi))
    }
}

/// A planned position that would leave the machine's travel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutsideTravel {
    /// The session position (work coordinate).
    pub position: f64,
    /// Its machine coordinate (`work_origin + position`).
    pub machine: f64,
    /// The usable machine travel.
    pub travel: (f64, f64),
    /// The configured work origin.
    pub work_origin: Option<f64>,
}

impl fmt::Display for OutsideTravel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "position {} is machine X{} (work origin {}), outside the usable travel {} … {} ($130, $27, $21 as read by `$$`); set [arm] work_origin so that origin + every position lies inside",
            self.position,
            self.machine,
            self.work_origin.map_or("unset: 0".into(), |o| o.to_string()),
            self.travel.0,
            self.travel.1
        )
    }
}

impl std::error::Error for OutsideTravel {}

/// What a waiter decides about one received response.
enum Step<R> {
    Done(R),
    Fail(GrblError),
    Continue,
}

/// A GRBL 1.1 controller moving the light on one axis.
pub struct GrblArm<T, C> {
    io: T,
    clock: C,
    cfg: GrblConfig,
    flow: CharCounter,
    rx: Vec<u8>,
    wco: Option<Coords>,
    /// A critical alarm (ALARM:1/2, or anything before a `[MSG:Reset to continue]`): GRBL
    /// ignores everything but 0x18 until reset.
    needs_reset: Option<u8>,
    version: String,
    messages: Vec<String>,
    machine: MachineSettings,
    /// Raised (SIGTERM): every wait ends with [`GrblError::Interrupted`].
    interrupt: Option<Arc<AtomicBool>>,
    /// Inside [`Arm::stop`]: its waits are not interrupted (stopping is what was asked).
    stopping: bool,
}

impl<T, C> fmt::Debug for GrblArm<T, C> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("GrblArm")
            .field("cfg", &self.cfg)
            .field("version", &self.version)
            .field("needs_reset", &self.needs_reset)
            .finish_non_exhaustive()
    }
}

impl<T, C> GrblArm<T, C>
where
    T: Read + Write + ReadReady,
    C: Clock,
{
    /// Brings the controller to a known state (see the module doc) and returns the arm.
    /// Does not home or unlock: that is [`Arm::home`].
    pub fn open(io: T, clock: C, cfg: GrblConfig) -> Result<Self, GrblError> {
        Self::open_interruptible(io, clock, cfg, None)
    }

    /// [`GrblArm::open`] whose bring-up waits already end when `interrupt` is raised
    /// ([`GrblError::Interrupted`]); the flag stays set for every later wait
    /// ([`Arm::interrupt_on`]).
    pub fn open_interruptible(
        io: T,
        clock: C,
        cfg: GrblConfig,
        interrupt: Option<Arc<AtomicBool>>,
    ) -> Result<Self, GrblError> {
        let mut arm = GrblArm {
            io,
            clock,
            cfg,
            flow: CharCounter::default(),
            rx: Vec::new(),
            wco: None,
            needs_reset: None,
            version: String::new(),
            messages: Vec::new(),
            machine: MachineSettings::default(),
            interrupt,
            stopping: false,
        };
        arm.bring_up()?;
        arm.read_settings()?;
        Ok(arm)
    }

    /// The machine space read by `$$` at bring-up.
    pub fn machine(&self) -> &MachineSettings {
        &self.machine
    }

    /// Refuses a plan whose positions (work coordinates) leave the usable machine travel
    /// ([`MachineSettings::usable_travel`]) once placed at [`GrblConfig::work_origin`];
    /// nothing to check when GRBL does not define its machine space (homing off).
    pub fn check_plan(&self, positions: &[f64]) -> Result<(), OutsideTravel> {
        let Some(travel) = self.machine.usable_travel() else {
            return Ok(());
        };
        let origin = self.cfg.work_origin;
        for &p in positions {
            let m = origin.unwrap_or(0.0) + p;
            // The controller rounds to 3 decimals; allow that.
            if m < travel.0 - 5e-4 || m > travel.1 + 5e-4 {
                return Err(OutsideTravel {
                    position: p,
                    machine: m,
                    travel,
                    work_origin: origin,
                });
            }
        }
        Ok(())
    }

    /// `$$`: the settings that define the machine space.
    fn read_settings(&mut self) -> Result<(), GrblError> {
        self.send_line(Line::Settings)?;
        let timeout = self.cfg.reply_timeout;
        let axis = self.cfg.axis.index();
        let mut m = MachineSettings::default();
        let on = |v: &str| v.trim().parse::<f64>().is_ok_and(|x| x != 0.0);
        let done = self.wait_for("`ok` after `$$`", timeout, |r| match r {
            Response::Setting { number, value } => {
                match *number {
                    20 => m.soft_limits = on(value),
                    21 => m.hard_limits = on(value),
                    22 => m.homing = on(value),
                    23 => {
                        let mask = value.trim().parse::<u32>().unwrap_or(0);
                        m.homes_negative = mask & (1 << axis) != 0;
                    }
                    27 => m.pulloff = value.trim().parse().unwrap_or(0.0),
                    n if usize::from(n) == 130 + axis => m.max_travel = value.trim().parse().ok(),
                    _ => {}
                }
                Step::Continue
            }
            Response::Ok => Step::Done(None),
            Response::Error(n) => Step::Done(Some(*n)),
            Response::Alarm(n) => Step::Fail(GrblError::Alarm(*n)),
            _ => Step::Continue,
        })?;
        self.flow.on_ack()?;
        if let Some(n) = done {
            return Err(GrblError::Error(n));
        }
        self.machine = m;
        Ok(())
    }

    /// GRBL version from the banner (`1.1h`).
    pub fn version(&self) -> &str {
        &self.version
    }

    /// `[MSG:...]` lines received so far, oldest first.
    pub fn messages(&self) -> &[String] {
        &self.messages
    }

    /// The transport, e.g. to inspect a test double.
    pub fn transport(&self) -> &T {
        &self.io
    }

    /// Asks `?` and returns the report.
    pub fn status(&mut self) -> Result<StatusReport, GrblError> {
        if let Some(n) = self.needs_reset {
            return Err(GrblError::Alarm(n));
        }
        self.write_realtime(Realtime::Status)?;
        let timeout = self.cfg.reply_timeout;
        self.wait_for("a status report (`?`)", timeout, |r| match r {
            Response::Status(s) => Step::Done(*s),
            Response::Alarm(n) => Step::Fail(GrblError::Alarm(*n)),
            _ => Step::Continue,
        })
    }

    fn bring_up(&mut self) -> Result<(), GrblError> {
        self.drain_input()?;
        // Phase 1: the board may still be booting (bootloader after a DTR reset, or GRBL's
        // own start-up) and drops input; keep asking until anything parseable comes back.
        let start = self.clock.now();
        let mut answered = false;
        while self.clock.now() - start < self.cfg.answer_timeout {
            self.write_realtime(Realtime::Status)?;
            let poll = self.cfg.poll_interval.max(Duration::from_millis(100));
            if self.read_response_within(poll)?.is_some() {
                answered = true;
                break;
            }
        }
        // Phase 2: soft reset, even with no answer (in a critical alarm `?` is ignored).
        match self.soft_reset() {
            Ok(()) => Ok(()),
            Err(GrblError::Timeout { after_ms, .. }) if !answered => Err(GrblError::Timeout {
                waiting_for: "any answer to `?` or a banner after soft reset (0x18)",
                after_ms: after_ms + self.cfg.answer_timeout.as_millis() as u64,
            }),
            Err(e) => Err(e),
        }
    }

    /// Sends 0x18 and waits for the `Grbl 1.1` banner.
    fn soft_reset(&mut self) -> Result<(), GrblError> {
        self.write_realtime(Realtime::SoftReset)?;
        self.flow.reset();
        let timeout = self.cfg.banner_timeout;
        let version = self.wait_for(
            "the `Grbl 1.1` banner after soft reset (0x18)",
            timeout,
            |r| match r {
                Response::Banner { version } => Step::Done(version.to_string()),
                _ => Step::Continue,
            },
        )?;
        if !version.starts_with("1.1") {
            return Err(GrblError::Protocol(ProtocolError::Version));
        }
        self.version = version;
        self.needs_reset = None;
        Ok(())
    }

    fn send_line(&mut self, line: Line) -> Result<(), GrblError> {
        let text = line.encode();
        while !self.flow.can_send(text.len()) && self.flow.pending() > 0 {
            let t = self.cfg.reply_timeout;
            self.wait_ack(t)?;
        }
        self.flow.on_send(text.len())?;
        self.io.write_all(text.as_bytes()).map_err(io_err)?;
        self.io.flush().map_err(io_err)
    }

    /// Waits for the `ok`/`error:N` of the oldest line in flight.
    fn wait_ack(&mut self, timeout: Duration) -> Result<(), GrblError> {
        let r = self.wait_for("`ok` from the controller", timeout, |r| match r {
            Response::Ok => Step::Done(None),
            Response::Error(n) => Step::Done(Some(*n)),
            Response::Alarm(n) => Step::Fail(GrblError::Alarm(*n)),
            _ => Step::Continue,
        })?;
        self.flow.on_ack()?;
        match r {
            None => Ok(()),
            Some(n) => Err(GrblError::Error(n)),
        }
    }

    /// Sends one line and waits for its acknowledgement.
    fn command(&mut self, line: Line, timeout: Duration) -> Result<(), GrblError> {
        self.send_line(line)?;
        self.wait_ack(timeout)
    }

    /// Polls `?` until `done(state)`; fails on `Alarm`.
    fn poll_until(
        &mut self,
        waiting_for: &'static str,
        timeout: Duration,
        done: impl Fn(MachineState) -> bool,
    ) -> Result<StatusReport, GrblError> {
        let start = self.clock.now();
        loop {
            let s = self.status()?;
            if done(s.state) {
                return Ok(s);
            }
            if s.state == MachineState::Alarm {
                return Err(GrblError::Alarm(self.needs_reset.unwrap_or(0)));
            }
            if self.clock.now() - start >= timeout {
                return Err(GrblError::Timeout {
                    waiting_for,
                    after_ms: timeout.as_millis() as u64,
                });
            }
            let p = self.cfg.poll_interval;
            self.pause(p)?;
        }
    }

    /// `Err(Interrupted)` once the interrupt flag is up (never inside [`Arm::stop`]).
    fn check_interrupt(&self) -> Result<(), GrblError> {
        match &self.interrupt {
            Some(f) if !self.stopping && f.load(Ordering::SeqCst) => Err(GrblError::Interrupted),
            _ => Ok(()),
        }
    }

    /// Waits for the acknowledgement of a line whose `ok` only comes once motion has
    /// finished (`G4 P0` after a move, `$H`): polls `?` every poll interval meanwhile, so a
    /// controller that stops answering is found within one reply timeout, not at the end of
    /// the motion timeout.
    fn wait_ack_while_moving(&mut self, waiting_for: &'static str) -> Result<(), GrblError> {
        let start = self.clock.now();
        let limit = self.cfg.motion_timeout;
        // GRBL acknowledges the line as soon as the machine is idle; idle for a whole reply
        // timeout without it means the `ok` was lost on the way.
        let mut idle_since = None;
        loop {
            self.write_realtime(Realtime::Status)?;
            let t = self.cfg.reply_timeout;
            // The line's own `ok`/`error:N`, or a status report: alive and still busy.
            enum Heard {
                Ack(Option<u8>),
                State(MachineState),
            }
            let heard = self.wait_for(
                "a status report (`?`) while the arm moves: the controller went silent",
                t,
                |r| match r {
                    Response::Ok => Step::Done(Heard::Ack(None)),
                    Response::Error(n) => Step::Done(Heard::Ack(Some(*n))),
                    Response::Status(s) => Step::Done(Heard::State(s.state)),
                    Response::Alarm(n) => Step::Fail(GrblError::Alarm(*n)),
                    _ => Step::Continue,
                },
            )?;
            match heard {
                Heard::Ack(ack) => {
                    self.flow.on_ack()?;
                    return match ack {
                        None => Ok(()),
                        Some(n) => Err(GrblError::Error(n)),
                    };
                }
                Heard::State(MachineState::Idle) => {
                    let now = self.clock.now();
                    if now - *idle_since.get_or_insert(now) >= self.cfg.reply_timeout {
                        return Err(GrblError::Timeout {
                            waiting_for:
                                "an `ok` that never came: the controller is Idle, the reply was lost",
                            after_ms: self.cfg.reply_timeout.as_millis() as u64,
                        });
                    }
                }
                Heard::State(_) => idle_since = None,
            }
            if self.clock.now() - start >= limit {
                return Err(GrblError::Timeout {
                    waiting_for,
                    after_ms: limit.as_millis() as u64,
                });
            }
            let p = self.cfg.poll_interval;
            self.pause(p)?;
        }
    }

    /// Sleeps `d` on the clock in steps of at most 10 ms, giving up on an interrupt.
    fn pause(&mut self, d: Duration) -> Result<(), GrblError> {
        let end = self.clock.now() + d;
        loop {
            self.check_interrupt()?;
            let now = self.clock.now();
            if now >= end {
                return Ok(());
            }
            self.clock.sleep((end - now).min(Duration::from_millis(10)));
        }
    }

    fn position_of(&self, s: &StatusReport) -> Result<f64, GrblError> {
        s.work_position(self.cfg.axis, self.wco)
            .ok_or(GrblError::Protocol(ProtocolError::NoPosition))
    }

    fn write_realtime(&mut self, r: Realtime) -> Result<(), GrblError> {
        self.io.write_all(&[r.byte()]).map_err(io_err)?;
        self.io.flush().map_err(io_err)
    }

    fn drain_input(&mut self) -> Result<(), GrblError> {
        let mut buf = [0u8; 64];
        while self.io.read_ready().map_err(io_err)? {
            if self.io.read(&mut buf).map_err(io_err)? == 0 {
                break;
            }
        }
        self.rx.clear();
        Ok(())
    }

    /// Reads until a complete line is assembled or `deadline` (clock time) passes.
    fn read_line_until(&mut self, deadline: Duration) -> Result<Option<String>, GrblError> {
        loop {
            if let Some(pos) = self.rx.iter().position(|&b| b == b'\n') {
                let mut line: Vec<u8> = self.rx.drain(..=pos).collect();
                line.pop();
                if line.last() == Some(&b'\r') {
                    line.pop();
                }
                if line.is_empty() {
                    continue;
                }
                return String::from_utf8(line)
                    .map(Some)
                    .map_err(|_| GrblError::Protocol(ProtocolError::Garbled));
            }
            if self.rx.len() > MAX_RX_LINE {
                self.rx.clear();
                return Err(GrblError::Protocol(ProtocolError::Garbled));
            }
            if self.io.read_ready().map_err(io_err)? {
                let mut buf = [0u8; 64];
                let n = self.io.read(&mut buf).map_err(io_err)?;
                self.rx.extend_from_slice(&buf[..n]);
                continue;
            }
            self.check_interrupt()?;
            if self.clock.now() >= deadline {
                return Ok(None);
            }
            self.clock.sleep(Duration::from_millis(1));
        }
    }

    /// Bookkeeping every received response goes through before a waiter sees it.
    fn note(&mut self, r: &Response<'_>) {
        match r {
            // Limits (1, 2) and failed homing leave GRBL waiting for a reset; 3 is
            // reported *after* a reset and only locks.
            Response::Alarm(n) if *n != 3 => self.needs_reset = Some(*n),
            Response::Status(s) => {
                if let Some(w) = s.wco {
                    self.wco = Some(w);
                }
            }
            Response::Message(m) => self.messages.push(m.to_string()),
            Response::Banner { .. } => self.needs_reset = None,
            _ => {}
        }
    }

    /// The next parseable response within `timeout`, or `None`. Unparseable lines are
    /// skipped (boot noise), not fatal.
    fn read_response_within(&mut self, timeout: Duration) -> Result<Option<()>, GrblError> {
        let deadline = self.clock.now() + timeout;
        while let Some(line) = self.read_line_until(deadline)? {
            if let Ok(r) = parse_line(&line) {
                self.note(&r);
                return Ok(Some(()));
            }
        }
        Ok(None)
    }

    fn wait_for<R>(
        &mut self,
        waiting_for: &'static str,
        timeout: Duration,
        mut f: impl FnMut(&Response<'_>) -> Step<R>,
    ) -> Result<R, GrblError> {
        let deadline = self.clock.now() + timeout;
        loop {
            let Some(line) = self.read_line_until(deadline)? else {
                return Err(GrblError::Timeout {
                    waiting_for,
                    after_ms: timeout.as_millis() as u64,
                });
            };
            let r = match parse_line(&line) {
                Ok(r) => r,
                // GRBL prints nothing else; a stray line is noise from a reboot.
                Err(ParseError::Empty | ParseError::Unrecognised) => continue,
                Err(e) => return Err(GrblError::Protocol(ProtocolError::Parse(e))),
            };
            self.note(&r);
            match f(&r) {
                Step::Done(v) => return Ok(v),
                Step::Fail(e) => return Err(e),
                Step::Continue => {
                    // An acknowledgement this waiter does not want still frees its line's
                    // bytes in GRBL's buffer; keep the counter in step.
                    if matches!(r, Response::Ok | Response::Error(_)) && self.flow.pending() > 0 {
                        let _ = self.flow.on_ack();
                    }
                }
            }
        }
    }

    fn home_impl(&mut self) -> Result<(), GrblError> {
        if self.needs_reset.is_some() {
            self.soft_reset()?;
        }
        let s = self.status()?;
        if self.cfg.home {
            self.send_line(Line::Home)?;
            self.wait_ack_while_moving("`ok` after the homing cycle (`$H`)")?;
        } else if s.state == MachineState::Alarm {
            let t = self.cfg.reply_timeout;
            self.command(Line::Unlock, t)?;
        }
        let t = self.cfg.reply_timeout;
        self.command(Line::Metric, t)?;
        if let Some(machine) = self.cfg.work_origin {
            let axis = self.cfg.axis;
            self.command(Line::WorkOrigin { axis, machine }, t)?;
            // The next status report carries the new WCO; until then use ours.
            let mut c = [0.0; crate::protocol::gcode::MAX_AXES];
            if let Some(w) = self.wco {
                c[..w.as_slice().len()].copy_from_slice(w.as_slice());
            }
            c[axis.index()] = machine;
            self.wco = Some(Coords::new(&c[..=axis.index().max(2)]));
        }
        let t = self.cfg.motion_timeout;
        self.poll_until("`Idle` after homing", t, |s| s == MachineState::Idle)?;
        Ok(())
    }

    fn move_impl(&mut self, position: f64) -> Result<f64, GrblError> {
        if let Some(n) = self.needs_reset {
            return Err(GrblError::Alarm(n));
        }
        let axis = self.cfg.axis;
        let feed = self.cfg.feed;
        self.send_line(Line::MoveAbs {
            axis,
            position,
            feed,
        })?;
        self.send_line(Line::SyncDwell)?;
        let t = self.cfg.reply_timeout;
        match self.wait_ack(t) {
            Ok(()) => {}
            // The move was refused: the dwell is still acknowledged (at once, nothing is
            // queued); a controller that said nothing in time is not waited for again.
            Err(e @ GrblError::Error(_)) => {
                let _ = self.wait_ack(t);
                return Err(e);
            }
            Err(e) => return Err(e),
        }
        // The dwell's `ok` arrives once the planner is empty: allow the whole move, as long
        // as the controller keeps answering `?`.
        self.wait_ack_while_moving("`ok` after the move (`G4 P0`)")?;
        let t = self.cfg.motion_timeout;
        let s = self.poll_until("`Idle` after the move", t, |s| s == MachineState::Idle)?;
        self.position_of(&s)
    }

    fn stop_impl(&mut self) -> Result<(), GrblError> {
        self.stopping = true;
        let r = self.stop_inner();
        self.stopping = false;
        r
    }

    fn stop_inner(&mut self) -> Result<(), GrblError> {
        self.write_realtime(Realtime::FeedHold)?;
        if self.needs_reset.is_none() {
            // Resetting after the hold completed keeps the position; a timeout here is not
            // fatal, the reset below stops the machine regardless.
            let t = self.cfg.reply_timeout;
            let _ = self.poll_until("feed hold to complete", t, |s| {
                matches!(s, MachineState::Hold(0) | MachineState::Idle)
            });
        }
        self.soft_reset()
    }
}

impl<T, C> Arm for GrblArm<T, C>
where
    T: Read + Write + ReadReady,
    C: Clock,
{
    fn home(&mut self) -> Result<(), DeviceError> {
        self.home_impl().map_err(boxed)
    }
    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        self.move_impl(position).map_err(boxed)
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        self.stop_impl().map_err(boxed)
    }
    fn interrupt_on(&mut self, flag: Arc<AtomicBool>) {
        self.interrupt = Some(flag);
    }
}

/// A driver error for the session; an interruption becomes the shared [`Interrupted`], which
/// the session treats as a stop request rather than a failure.
fn boxed(e: GrblError) -> DeviceError {
    match e {
        GrblError::Interrupted => Box::new(Interrupted),
        e => Box::new(e),
    }
}

/// A transport wrapper that copies the conversation to a readable dump: `> G90 G0 X1.000`
/// for lines sent, `> [?]` / `> [0x18]` for realtime bytes, `< ok` for lines received. Wraps
/// any transport, so tracing needs no flag in the arm (like smoltcp's `Tracer`).
#[derive(Debug)]
pub struct Trace<T, W> {
    inner: T,
    log: W,
    tx: Vec<u8>,
    rx: Vec<u8>,
}

impl<T, W: std::io::Write> Trace<T, W> {
    /// Traces `inner` into `log`.
    pub fn new(inner: T, log: W) -> Self {
        Trace {
            inner,
            log,
            tx: Vec::new(),
            rx: Vec::new(),
        }
    }
    /// The wrapped transport and the log.
    pub fn into_parts(self) -> (T, W) {
        (self.inner, self.log)
    }
    /// The log so far.
    pub fn log(&self) -> &W {
        &self.log
    }
    fn emit(&mut self, dir: char, bytes: &[u8]) {
        let text = String::from_utf8_lossy(bytes);
        // Tracing must never break the link: a failed log write is dropped.
        let _ = writeln!(self.log, "{dir} {}", text.trim_end_matches('\r'));
    }
}

impl<T: embedded_io::ErrorType, W> embedded_io::ErrorType for Trace<T, W> {
    type Error = T::Error;
}

impl<T: Read, W: std::io::Write> Read for Trace<T, W> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let n = self.inner.read(buf)?;
        for &b in &buf[..n] {
            if b == b'\n' {
                let line = std::mem::take(&mut self.rx);
                if !line.iter().all(|c| c.is_ascii_whitespace()) {
                    self.emit('<', &line);
                }
            } else {
                self.rx.push(b);
            }
        }
        Ok(n)
    }
}

impl<T: ReadReady, W: std::io::Write> ReadReady for Trace<T, W> {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        self.inner.read_ready()
    }
}

impl<T: Write, W: std::io::Write> Write for Trace<T, W> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        let n = self.inner.write(buf)?;
        for &b in &buf[..n] {
            if b == b'\n' {
                let line = std::mem::take(&mut self.tx);
                self.emit('>', &line);
            } else if self.tx.is_empty() && Realtime::from_byte(b).is_some() {
                let name = if b == 0x18 {
                    "[0x18]".to_string()
                } else {
                    format!("[{}]", b as char)
                };
                self.emit('>', name.as_bytes());
            } else {
                self.tx.push(b);
            }
        }
        Ok(n)
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        self.inner.flush()
    }
}

#[cfg(feature = "serial")]
pub use serial::{open_serial, SerialOpenError, SerialTransport, DEFAULT_BAUD};

#[cfg(feature = "serial")]
mod serial {
    //! A `serialport` TTY wrapped for `embedded_io`.
    use super::*;
    use std::io::{Read as _, Write as _};

    /// GRBL 1.1's default baud rate.
    pub const DEFAULT_BAUD: u32 = 115_200;

    /// A serial port (raw mode, 8N1, no flow control) as an `embedded_io` transport.
    #[derive(Debug)]
    pub struct SerialTransport(pub serialport::TTYPort);

    impl embedded_io::ErrorType for SerialTransport {
        type Error = embedded_io::ErrorKind;
    }

    impl embedded_io::Read for SerialTransport {
        fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
            loop {
                match self.0.read(buf) {
                    Ok(n) => return Ok(n),
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                    Err(e) => return Err(e.kind().into()),
                }
            }
        }
    }

    impl embedded_io::ReadReady for SerialTransport {
        fn read_ready(&mut self) -> Result<bool, Self::Error> {
            use serialport::SerialPort;
            self.0
                .bytes_to_read()
                .map(|n| n > 0)
                .map_err(|_| embedded_io::ErrorKind::Other)
        }
    }

    impl embedded_io::Write for SerialTransport {
        fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
            self.0.write(buf).map_err(|e| e.kind().into())
        }
        fn flush(&mut self) -> Result<(), Self::Error> {
            self.0.flush().map_err(|e| e.kind().into())
        }
    }

    /// Opening a serial port failed.
    #[derive(Debug)]
    pub struct SerialOpenError {
        /// The device path.
        pub path: String,
        /// What serialport said.
        pub source: serialport::Error,
    }

    impl fmt::Display for SerialOpenError {
        fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
            write!(f, "cannot open serial port {}", self.path)
        }
    }

    impl std::error::Error for SerialOpenError {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            Some(&self.source)
        }
    }

    /// Opens `path` at `baud` (8N1, raw, no flow control) and discards stale input.
    pub fn open_serial(path: &str, baud: u32) -> Result<SerialTransport, SerialOpenError> {
        use serialport::SerialPort;
        let err = |source| SerialOpenError {
            path: path.to_string(),
            source,
        };
        let port = serialport::new(path, baud)
            .timeout(Duration::from_millis(100))
            .open_native()
            .map_err(err)?;
        port.clear(serialport::ClearBuffer::Input).map_err(err)?;
        Ok(SerialTransport(port))
    }
}

#[cfg(test)]
mod tests {
    //! Against a scripted peer: each line the arm writes may trigger canned replies; time is a
    //! [`ManualClock`], so timeouts are exercised without sleeping. The pty tests against the
    //! GRBL peer are with the peer, in the test kit (`spherefit_testkit::grbl_peer`).
    use super::*;
    use crate::clock::ManualClock;
    use std::collections::VecDeque;

    /// A peer that answers each realtime byte / line with replies from a rule list.
    struct Scripted {
        written: Vec<u8>,
        pending_line: Vec<u8>,
        out: VecDeque<u8>,
        rules: Vec<(Vec<u8>, VecDeque<&'static str>)>,
    }

    impl Scripted {
        fn new(rules: &[(&[u8], &[&'static str])]) -> Self {
            Scripted {
                written: Vec::new(),
                pending_line: Vec::new(),
                out: VecDeque::new(),
                rules: rules
                    .iter()
                    .map(|(k, v)| (k.to_vec(), v.iter().copied().collect()))
                    .collect(),
            }
        }
        fn react(&mut self, key: &[u8]) {
            if key == b"$$" && !self.rules.iter().any(|(k, _)| k == key) {
                // Bring-up reads the settings; a script that does not care lists none.
                self.out.extend(b"ok\r\n");
                return;
            }
            if let Some((_, replies)) = self.rules.iter_mut().find(|(k, _)| k == key) {
                // The last reply repeats, so `?` can be polled any number of times.
                let r = if replies.len() > 1 {
                    replies.pop_front()
                } else {
                    replies.front().copied()
                };
                if let Some(r) = r {
                    for l in r.split('\n') {
                        self.out.extend(l.bytes().chain(*b"\r\n"));
                    }
                }
            }
        }
    }

    impl embedded_io::ErrorType for Scripted {
        type Error = embedded_io::ErrorKind;
    }
    impl Read for Scripted {
        fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
            let n = buf.len().min(self.out.len());
            for b in buf.iter_mut().take(n) {
                *b = self.out.pop_front().unwrap();
            }
            Ok(n)
        }
    }
    impl ReadReady for Scripted {
        fn read_ready(&mut self) -> Result<bool, Self::Error> {
            Ok(!self.out.is_empty())
        }
    }
    impl Write for Scripted {
        fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
            for &b in buf {
                self.written.push(b);
                if Realtime::from_byte(b).is_some() && self.pending_line.is_empty() {
                    self.react(&[b]);
                } else if b == b'\n' {
                    let line = std::mem::take(&mut self.pending_line);
                    self.react(&line);
                } else {
                    self.pending_line.push(b);
                }
            }
            Ok(buf.len())
        }
        fn flush(&mut self) -> Result<(), Self::Error> {
            Ok(())
        }
    }

    const BANNER: &str = "Grbl 1.1h ['$' for help]";
    const IDLE: &str = "<Idle|MPos:0.000,0.000,0.000|FS:0,0>";

    fn fast_cfg() -> GrblConfig {
        GrblConfig {
            motion_timeout: Duration::from_secs(5),
            ..GrblConfig::default()
        }
    }

    #[test]
    fn bring_up_polls_resets_and_reads_banner() {
        let peer = Scripted::new(&[(b"?", &[IDLE]), (&[0x18], &[BANNER])]);
        let clock = ManualClock::new();
        let arm = GrblArm::open(peer, clock.clone(), fast_cfg()).unwrap();
        assert_eq!(arm.version(), "1.1h");
        // `$$` after the banner: the machine space (an empty settings list here).
        assert_eq!(arm.transport().written, b"?\x18$$\n");
        assert!(clock.elapsed() < Duration::from_millis(100));
    }

    #[test]
    fn silent_peer_times_out_naming_both_waits() {
        let peer = Scripted::new(&[]);
        let clock = ManualClock::new();
        let err = GrblArm::open(peer, clock.clone(), fast_cfg()).unwrap_err();
        let GrblError::Timeout {
            waiting_for,
            after_ms,
        } = err
        else {
            panic!("{err:?}");
        };
        assert!(waiting_for.contains("answer to `?`"), "{waiting_for}");
        assert_eq!(after_ms, 5000);
        // It waited the configured 3 s of polling plus 2 s for the banner, on the fake clock.
        assert!(clock.elapsed() >= Duration::from_secs(5));
        assert!(err.to_string().starts_with("GRBL: timed out after 5000 ms"));
    }

    #[test]
    fn wrong_version_is_a_protocol_error() {
        let peer = Scripted::new(&[(b"?", &[IDLE]), (&[0x18], &["Grbl 0.9j ['$' for help]"])]);
        let err = GrblArm::open(peer, ManualClock::new(), fast_cfg()).unwrap_err();
        assert_eq!(err, GrblError::Protocol(ProtocolError::Version));
    }

    #[test]
    fn move_sends_absolute_move_then_dwell_and_polls_until_idle() {
        let peer = Scripted::new(&[
            (
                b"?",
                &[
                    IDLE,
                    "<Run|MPos:5.000,0.000,0.000|FS:500,0>",
                    "<Idle|MPos:12.500,0.000,0.000|FS:0,0>",
                ],
            ),
            (&[0x18], &[BANNER]),
            (b"G90 G0 X12.500", &["ok"]),
            (b"G4 P0", &["ok"]),
        ]);
        let mut arm = GrblArm::open(peer, ManualClock::new(), fast_cfg()).unwrap();
        assert_eq!(arm.move_to(12.5).unwrap(), 12.5);
        let w = String::from_utf8(arm.transport().written.clone()).unwrap();
        // The first `?` after the dwell is the liveness probe while waiting for its `ok`.
        assert_eq!(w, "?\x18$$\nG90 G0 X12.500\nG4 P0\n???");
    }

    #[test]
    fn error_n_is_typed_and_the_dwell_ack_is_consumed() {
        let peer = Scripted::new(&[
            (b"?", &[IDLE]),
            (&[0x18], &[BANNER]),
            (b"G90 G0 X1.000", &["error:9"]),
            (b"G4 P0", &["ok"]),
        ]);
        let mut arm = GrblArm::open(peer, ManualClock::new(), fast_cfg()).unwrap();
        let e = arm.move_impl(1.0).unwrap_err();
        assert_eq!(e, GrblError::Error(9));
        assert!(e.to_string().contains("locked out during alarm"));
        assert_eq!(arm.flow.pending(), 0, "both lines acknowledged");
    }

    #[test]
    fn alarm_during_motion_then_home_resets_and_unlocks() {
        let peer = Scripted::new(&[
            // The second `?` (the liveness probe mid-move) meets the critical alarm: GRBL
            // answers nothing.
            (
                b"?",
                &[IDLE, "", "<Alarm|MPos:3.000,0.000,0.000|FS:0,0>", IDLE],
            ),
            (
                &[0x18],
                &[
                    BANNER,
                    "Grbl 1.1h ['$' for help]\n[MSG:'$H'|'$X' to unlock]",
                ],
            ),
            (b"G90 G0 X50.000", &["ok\nALARM:1\n[MSG:Reset to continue]"]),
            (b"G4 P0", &[]),
            (b"$X", &["ok\n[MSG:Caution: Unlocked]"]),
            (b"G21", &["ok"]),
        ]);
        let mut arm = GrblArm::open(peer, ManualClock::new(), fast_cfg()).unwrap();
        assert_eq!(arm.move_impl(50.0).unwrap_err(), GrblError::Alarm(1));
        // GRBL now answers nothing but 0x18: the arm does not even ask.
        assert_eq!(arm.status().unwrap_err(), GrblError::Alarm(1));
        assert_eq!(arm.move_impl(0.0).unwrap_err(), GrblError::Alarm(1));
        arm.home_impl().unwrap();
        let w = String::from_utf8(arm.transport().written.clone()).unwrap();
        // The `?` after the dwell is the liveness probe (ignored by GRBL in a critical alarm).
        assert!(w.ends_with("G4 P0\n?\x18?$X\nG21\n?"), "{w:?}");
        assert!(arm.messages().iter().any(|m| m == "Reset to continue"));
    }

    #[test]
    fn homing_cycle_without_22_is_error_5() {
        let peer = Scripted::new(&[(b"?", &[IDLE]), (&[0x18], &[BANNER]), (b"$H", &["error:5"])]);
        let cfg = GrblConfig {
            home: true,
            ..fast_cfg()
        };
        let mut arm = GrblArm::open(peer, ManualClock::new(), cfg).unwrap();
        let e = arm.home_impl().unwrap_err();
        assert_eq!(e, GrblError::Error(5));
        assert!(e.to_string().contains("$22=1"));
    }

    #[test]
    fn stop_sends_feed_hold_then_soft_reset() {
        let peer = Scripted::new(&[
            (
                b"?",
                &[
                    IDLE,
                    "<Hold:1|MPos:3.000,0.000,0.000|FS:0,0>",
                    "<Hold:0|MPos:3.100,0.000,0.000|FS:0,0>",
                ],
            ),
            (&[0x18], &[BANNER]),
        ]);
        let mut arm = GrblArm::open(peer, ManualClock::new(), fast_cfg()).unwrap();
        arm.stop_impl().unwrap();
        assert_eq!(arm.transport().written, b"?\x18$$\n!??\x18");
    }

    #[test]
    fn stop_resets_even_if_the_hold_never_completes_and_takes_alarm_3() {
        let peer = Scripted::new(&[
            (b"?", &[IDLE, "<Hold:1|MPos:3.000,0.000,0.000|FS:0,0>"]),
            (
                &[0x18],
                &[
                    BANNER,
                    "ALARM:3\nGrbl 1.1h ['$' for help]\n[MSG:'$H'|'$X' to unlock]",
                ],
            ),
        ]);
        let clock = ManualClock::new();
        let mut arm = GrblArm::open(peer, clock.clone(), fast_cfg()).unwrap();
        let t0 = clock.elapsed();
        arm.stop_impl().unwrap();
        // Waited the bounded reply timeout for Hold:0, then reset anyway.
        assert!(clock.elapsed() - t0 >= fast_cfg().reply_timeout);
        let w = arm.transport().written.clone();
        assert_eq!((w[5], *w.last().unwrap()), (b'!', 0x18));
        // ALARM:3 only locks: no reset is pending, status is asked normally.
        assert_eq!(arm.needs_reset, None);
    }

    #[test]
    fn trace_wrapper_dumps_the_conversation() {
        let peer = Scripted::new(&[
            (b"?", &[IDLE]),
            (&[0x18], &[BANNER]),
            (b"G90 G0 X2.000", &["ok"]),
            (b"G4 P0", &["ok"]),
        ]);
        let traced = Trace::new(peer, Vec::<u8>::new());
        let mut arm = GrblArm::open(traced, ManualClock::new(), fast_cfg()).unwrap();
        assert_eq!(arm.move_impl(2.0).unwrap(), 0.0); // the script reports MPos 0
        let dump = String::from_utf8(arm.transport().log().clone()).unwrap();
        assert_eq!(
            dump,
            "> [?]\n< <Idle|MPos:0.000,0.000,0.000|FS:0,0>\n> [0x18]\n< Grbl 1.1h ['$' for help]\n\
             > $$\n< ok\n> G90 G0 X2.000\n> G4 P0\n< ok\n< ok\n> [?]\n> [?]\n< <Idle|MPos:0.000,0.000,0.000|FS:0,0>\n"
        );
    }

    /// Issue 15: a controller that goes silent mid-move is found within one reply timeout
    /// (it used to be the whole 120 s motion timeout, after "timed out after 1000 ms").
    #[test]
    fn controller_silent_mid_move_fails_within_the_reply_timeout() {
        const RUN: &str = "<Run|MPos:1.000,0.000,0.000|FS:500,0>";
        // Silent after acknowledging the move: no `ok` for the dwell, no status reports.
        let peer = Scripted::new(&[
            (b"?", &[IDLE, ""]),
            (&[0x18], &[BANNER]),
            (b"G90 G0 X10.000", &["ok"]),
        ]);
        let clock = ManualClock::new();
        let cfg = GrblConfig::default();
        let mut arm = GrblArm::open(peer, clock.clone(), cfg.clone()).unwrap();
        let t0 = clock.elapsed();
        let e = arm.move_impl(10.0).unwrap_err();
        let took = clock.elapsed() - t0;
        assert!(
            matches!(e, GrblError::Timeout { waiting_for, after_ms: 1000 } if waiting_for.contains("went silent")),
            "{e:?}"
        );
        assert!(took <= cfg.reply_timeout + cfg.poll_interval, "{took:?}");
        // Silent from the move line on: the move's own `ok` times out, and nothing more is
        // waited for.
        let peer = Scripted::new(&[(b"?", &[IDLE]), (&[0x18], &[BANNER])]);
        let clock = ManualClock::new();
        let mut arm = GrblArm::open(peer, clock.clone(), cfg.clone()).unwrap();
        let t0 = clock.elapsed();
        let e = arm.move_impl(10.0).unwrap_err();
        assert_eq!(
            e,
            GrblError::Timeout {
                waiting_for: "`ok` from the controller",
                after_ms: 1000
            }
        );
        assert!(clock.elapsed() - t0 <= cfg.reply_timeout + Duration::from_millis(2));
        // A controller that keeps answering `?` may take the whole motion timeout.
        let peer = Scripted::new(&[
            (b"?", &[IDLE, RUN]),
            (&[0x18], &[BANNER]),
            (b"G90 G0 X10.000", &["ok"]),
        ]);
        let clock = ManualClock::new();
        let mut arm = GrblArm::open(peer, clock.clone(), fast_cfg()).unwrap();
        let t0 = clock.elapsed();
        let e = arm.move_impl(10.0).unwrap_err();
        assert!(
            matches!(e, GrblError::Timeout { waiting_for, .. } if waiting_for.contains("G4 P0")),
            "{e:?}"
        );
        assert!(clock.elapsed() - t0 >= fast_cfg().motion_timeout);
    }

    #[test]
    fn interrupt_ends_a_move_wait_at_once_and_stop_still_runs() {
        const RUN: &str = "<Run|MPos:1.000,0.000,0.000|FS:500,0>";
        let peer = Scripted::new(&[
            (
                b"?",
                &[IDLE, RUN, RUN, "<Hold:0|MPos:1.000,0.000,0.000|FS:0,0>"],
            ),
            (&[0x18], &[BANNER]),
            (b"G90 G0 X10.000", &["ok"]),
        ]);
        let clock = ManualClock::new();
        let flag = Arc::new(AtomicBool::new(false));
        let mut arm =
            GrblArm::open_interruptible(peer, clock.clone(), fast_cfg(), Some(flag.clone()))
                .unwrap();
        flag.store(true, Ordering::SeqCst);
        let t0 = clock.elapsed();
        let e = Arm::move_to(&mut arm, 10.0).unwrap_err();
        assert!(crate::device::is_interrupted(&e), "{e}");
        assert!(
            clock.elapsed() - t0 <= fast_cfg().poll_interval,
            "{:?}",
            clock.elapsed() - t0
        );
        // Stopping is what the interrupt asks for: its waits are not interrupted.
        Arm::stop(&mut arm).unwrap();
        let w = arm.transport().written.clone();
        assert_eq!(w.last(), Some(&0x18), "soft reset sent");
        assert!(w.contains(&b'!'), "feed hold sent");
        // Homing is interrupted the same way.
        assert!(crate::device::is_interrupted(
            &Arm::home(&mut arm).unwrap_err()
        ));
    }

    #[test]
    fn move_that_never_reaches_idle_times_out() {
        let peer = Scripted::new(&[
            (b"?", &[IDLE, "<Run|MPos:1.000,0.000,0.000|FS:500,0>"]),
            (&[0x18], &[BANNER]),
            (b"G90 G0 X10.000", &["ok"]),
            (b"G4 P0", &["ok"]),
        ]);
        let clock = ManualClock::new();
        let mut arm = GrblArm::open(peer, clock.clone(), fast_cfg()).unwrap();
        let e = arm.move_impl(10.0).unwrap_err();
        assert_eq!(
            e,
            GrblError::Timeout {
                waiting_for: "`Idle` after the move",
                after_ms: 5000
            }
        );
    }
}
