//! A GRBL-1.1-like controller on a real pseudo-terminal, for tests of the arm and of whole
//! sessions.
//!
//! [`GrblPeer::spawn`] opens a pty pair, runs the peer on the master side in a thread and
//! hands back the slave path (`/dev/pts/N`), which the code under test opens exactly as the
//! rig opens `/dev/ttyUSB0` ([`spherefit_board::device::open_serial`]).
//!
//! What it simulates (real time, not a model of acceleration):
//! * power-up: input is dropped for [`PeerConfig::boot_ignore`], then, if
//!   [`PeerConfig::banner_at_boot`] (a board reset by DTR on open), the banner is printed;
//! * `?` status reports (`<Idle|MPos:..|FS:..>`, `Run`, `Hold:1`/`Hold:0`, `Alarm`, `Home`);
//! * 0x18: banner (plus `ALARM:3` first if reset during motion); `!` hold / `~` resume;
//! * moves (`G90 G0/G1 X..`) at [`PeerConfig::rate_per_s`], `ok` when queued; `G4 P0`
//!   acknowledged only once motion is finished; `$X`, `$H` (error:5 without `$22=1`), `$$`;
//! * alarms: a target outside [`PeerConfig::soft_limits`] → `ALARM:2`, crossing
//!   [`PeerConfig::hard_limit_at`] → `ALARM:1`; both followed by `[MSG:Reset to continue]`
//!   and silence (even to `?`) until 0x18, after which the machine is alarm-locked;
//! * G-code while locked → `error:9`; unknown lines → `error:20`;
//! * silence: never a word ([`PeerConfig::silent`]), from the N-th acknowledged move on
//!   ([`PeerConfig::silent_after_moves`]: a controller dying mid-move), or on demand
//!   ([`GrblPeer::set_silent`], which also brings it back);
//! * an RX-buffer check: more than 128 unacknowledged line bytes sets [`PeerLog::overflow`];
//! * machine space ([`PeerConfig::machine`], [`Machine`]), as GRBL 1.1 has it: the carriage
//!   sits somewhere on a rail whose ends are limit switches; power-up calls that spot MPos 0;
//!   `$H` seeks the switch `$23` names, pulls off `$27` and sets MPos so the travel is
//!   `−$130 … 0` (switch at 0 when homing towards +); with `$21=1` reaching either switch is
//!   `ALARM:1` (then silence until 0x18), with `$20=1` a target outside the travel is
//!   `ALARM:2`; `G10 L2 P1 X…` sets the work origin, reported as `WCO:` and used for every
//!   `X` target, and `$$` prints the settings.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serialport::{SerialPort, TTYPort};

use spherefit_board::device::GrblConfig;
use spherefit_board::protocol::gcode::{Axis, EOL, RX_BUFFER_SIZE};

/// How the simulated controller behaves.
#[derive(Debug, Clone, PartialEq)]
pub struct PeerConfig {
    /// Input is ignored this long after spawn (GRBL's ~1 s boot).
    pub boot_ignore: Duration,
    /// Print the banner when boot ends (the board was reset by opening the port); `false`
    /// is a board that was already running and says nothing until asked.
    pub banner_at_boot: bool,
    /// `$22=1`: `$H` works and the board boots alarm-locked.
    pub homing_enabled: bool,
    /// Axis speed, units/s.
    pub rate_per_s: f64,
    /// Allowed travel `(min, max)`; a target outside gives ALARM:2.
    pub soft_limits: Option<(f64, f64)>,
    /// A limit switch at this position; motion crossing it gives ALARM:1.
    pub hard_limit_at: Option<f64>,
    /// Never answer anything (a dead or wrongly-wired controller).
    pub silent: bool,
    /// Go silent (as [`GrblPeer::set_silent`]) right after acknowledging the N-th move
    /// line (1-based): a controller that dies mid-move. The motion itself goes on.
    pub silent_after_moves: Option<usize>,
    /// How long `$H` takes.
    pub home_time: Duration,
    /// The axis it moves.
    pub axis: Axis,
    /// A physical rail with switches at both ends (`None`: an endless axis whose only
    /// limits are [`PeerConfig::soft_limits`] / [`PeerConfig::hard_limit_at`]).
    pub machine: Option<Machine>,
}

/// GRBL 1.1's machine space on a rail with a limit switch at each end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Machine {
    /// `$130`: the axis's travel, units (the rail between the switches).
    pub max_travel: f64,
    /// `$27`: homing pull-off, units.
    pub pulloff: f64,
    /// `$23` bit of the axis: home towards − (the switch at the rail's − end).
    pub homes_negative: bool,
    /// `$21`: reaching a switch raises `ALARM:1`.
    pub hard_limits: bool,
    /// `$20`: a target outside `−$130 … 0` raises `ALARM:2`.
    pub soft_limits: bool,
    /// Where the carriage is at power-up, as distance from the + switch (units, > 0).
    pub start_from_plus_switch: f64,
}

impl Default for Machine {
    /// A typical rotary arm: 200 units of travel, 1 unit pull-off, homing towards +, hard
    /// limits on, soft limits off, powered up 37 units inside the + switch.
    fn default() -> Self {
        Machine {
            max_travel: 200.0,
            pulloff: 1.0,
            homes_negative: false,
            hard_limits: true,
            soft_limits: false,
            start_from_plus_switch: 37.0,
        }
    }
}

impl Default for PeerConfig {
    fn default() -> Self {
        PeerConfig {
            boot_ignore: Duration::from_millis(300),
            banner_at_boot: false,
            homing_enabled: false,
            rate_per_s: 200.0,
            soft_limits: None,
            hard_limit_at: None,
            silent: false,
            silent_after_moves: None,
            home_time: Duration::from_millis(100),
            axis: Axis::X,
            machine: None,
        }
    }
}

impl PeerConfig {
    /// A GRBL as shipped on a machine with switches: `$22=1` (boots alarm-locked), the
    /// [`Machine::default`] rail, hard limits on.
    pub fn with_switches() -> Self {
        PeerConfig {
            homing_enabled: true,
            machine: Some(Machine::default()),
            ..PeerConfig::default()
        }
    }
}

/// What the simulator received, for assertions.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PeerLog {
    /// Complete lines received (without `\n`), including ones dropped while booting.
    pub lines: Vec<String>,
    /// Realtime bytes received after boot, in order (`?`, `!`, `~`, 0x18).
    pub realtime: Vec<u8>,
    /// Bytes dropped during the boot window.
    pub ignored_bytes: usize,
    /// Soft resets handled.
    pub resets: usize,
    /// The host overran GRBL's 128-byte receive buffer at some point.
    pub overflow: bool,
    /// Target positions of the moves executed, in order.
    pub moves: Vec<f64>,
}

/// A running simulator. Dropping it stops the thread.
pub struct GrblPeer {
    path: String,
    stop: Arc<AtomicBool>,
    log: Arc<Mutex<PeerLog>>,
    position: Arc<Mutex<f64>>,
    mute: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    // Held open so the master never sees a hang-up between the test's opens.
    _slave: TTYPort,
}

impl std::fmt::Debug for GrblPeer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GrblPeer")
            .field("path", &self.path)
            .finish()
    }
}

impl GrblPeer {
    /// The pty slave path to open as the controller's serial port.
    pub fn path(&self) -> &str {
        &self.path
    }
    /// A snapshot of what was received so far.
    pub fn log(&self) -> PeerLog {
        self.log.lock().map(|l| l.clone()).unwrap_or_default()
    }
    /// Current simulated machine position of the axis.
    pub fn position(&self) -> f64 {
        self.position.lock().map(|p| *p).unwrap_or(f64::NAN)
    }
    /// Silences the controller from now on (`true`: it hears everything and answers
    /// nothing, not even `?`) or brings it back (`false`, as after a power cycle of a
    /// loose cable: it answers again, its state is as it was).
    pub fn set_silent(&self, silent: bool) {
        self.mute.store(silent, Ordering::SeqCst);
    }
    /// Stops the simulator and returns the final log.
    pub fn shutdown(mut self) -> PeerLog {
        self.stop_thread();
        self.log()
    }
    fn stop_thread(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for GrblPeer {
    fn drop(&mut self) {
        self.stop_thread();
    }
}

impl GrblPeer {
    /// Opens a pty pair and runs a simulated GRBL 1.1 on its master side.
    pub fn spawn(cfg: PeerConfig) -> std::io::Result<GrblPeer> {
        let (mut master, slave) = TTYPort::pair().map_err(std::io::Error::from)?;
        master
            .set_timeout(Duration::from_millis(2))
            .map_err(std::io::Error::from)?;
        let path = slave
            .name()
            .ok_or_else(|| std::io::Error::other("pty slave has no name"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(PeerLog::default()));
        let position = Arc::new(Mutex::new(0.0));
        let mute = Arc::new(AtomicBool::new(false));
        let thread = {
            let (stop, log, position) = (stop.clone(), log.clone(), position.clone());
            let mute = mute.clone();
            std::thread::Builder::new()
                .name("grbl-peer".into())
                .spawn(move || {
                    let mut sim = Sim::new(cfg, log, position);
                    sim.mute = mute;
                    sim.run(&mut master, &stop);
                })?
        };
        Ok(GrblPeer {
            path,
            stop,
            log,
            position,
            mute,
            thread: Some(thread),
            _slave: slave,
        })
    }
}

const BANNER: &str = "Grbl 1.1h ['$' for help]";

#[derive(Debug, Clone, Copy, PartialEq)]
enum Mode {
    Booting,
    Idle,
    /// Locked by an alarm: answers `?` with `Alarm`, needs `$X`/`$H`.
    Locked,
    /// Critical alarm: only 0x18 is heard.
    Critical,
    Homing {
        until: Instant,
    },
    /// Feed hold: `decel_until` while decelerating (Hold:1), then Hold:0.
    Hold {
        decel_until: Instant,
        target: f64,
    },
}

#[derive(Debug, Clone, Copy)]
struct Motion {
    from: f64,
    to: f64,
    start: Instant,
    duration: Duration,
}

struct Sim {
    cfg: PeerConfig,
    mode: Mode,
    boot_until: Instant,
    pos: f64,
    motion: Option<Motion>,
    queue: VecDeque<f64>,
    lines: VecDeque<String>,
    partial: Vec<u8>,
    unacked_bytes: VecDeque<usize>,
    out: Vec<u8>,
    log: Arc<Mutex<PeerLog>>,
    shared_pos: Arc<Mutex<f64>>,
    /// Physical carriage position (distance from the + switch, ≤ 0) minus MPos.
    rail_offset: f64,
    /// G54 work origin of the axis (MPos of work 0).
    wco: f64,
    /// Answers nothing while set ([`GrblPeer::set_silent`]).
    mute: Arc<AtomicBool>,
    /// Move lines acknowledged so far.
    moves_acked: usize,
}

impl Sim {
    fn new(cfg: PeerConfig, log: Arc<Mutex<PeerLog>>, shared_pos: Arc<Mutex<f64>>) -> Self {
        let boot_until = Instant::now() + cfg.boot_ignore;
        // Power-up calls wherever the carriage is MPos 0.
        let rail_offset = cfg.machine.map_or(0.0, |m| -m.start_from_plus_switch);
        Sim {
            cfg,
            mode: Mode::Booting,
            boot_until,
            pos: 0.0,
            motion: None,
            queue: VecDeque::new(),
            lines: VecDeque::new(),
            partial: Vec::new(),
            unacked_bytes: VecDeque::new(),
            out: Vec::new(),
            log,
            shared_pos,
            rail_offset,
            wco: 0.0,
            mute: Arc::new(AtomicBool::new(false)),
            moves_acked: 0,
        }
    }

    fn with_log(&self, f: impl FnOnce(&mut PeerLog)) {
        if let Ok(mut l) = self.log.lock() {
            f(&mut l)
        }
    }

    fn say(&mut self, s: &str) {
        if !self.cfg.silent && !self.mute.load(Ordering::SeqCst) {
            self.out.extend_from_slice(s.as_bytes());
            self.out.extend_from_slice(EOL.as_bytes());
        }
    }

    fn run(&mut self, port: &mut TTYPort, stop: &AtomicBool) {
        let mut buf = [0u8; 256];
        while !stop.load(Ordering::SeqCst) {
            match port.read(&mut buf) {
                Ok(n) => {
                    for &b in &buf[..n] {
                        self.on_byte(b);
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(_) => std::thread::sleep(Duration::from_millis(2)),
            }
            self.tick();
            // Publish the position before the replies, so a test that has read a reply
            // sees the position it describes.
            if let Ok(mut p) = self.shared_pos.lock() {
                *p = self.pos;
            }
            if !self.out.is_empty() {
                let _ = port.write_all(&self.out);
                let _ = port.flush();
                self.out.clear();
            }
        }
    }

    fn booting(&mut self) -> bool {
        if self.mode == Mode::Booting {
            if Instant::now() < self.boot_until {
                return true;
            }
            self.mode = if self.cfg.homing_enabled {
                Mode::Locked
            } else {
                Mode::Idle
            };
            if self.cfg.banner_at_boot {
                self.banner();
            }
        }
        false
    }

    fn banner(&mut self) {
        self.say("");
        self.say(BANNER);
        if self.mode == Mode::Locked {
            self.say("[MSG:'$H'|'$X' to unlock]");
        }
    }

    fn on_byte(&mut self, b: u8) {
        if self.booting() {
            self.with_log(|l| l.ignored_bytes += 1);
            if b == b'\n' {
                let line = String::from_utf8_lossy(&std::mem::take(&mut self.partial)).into();
                self.with_log(|l| l.lines.push(line));
            } else if !matches!(b, b'?' | b'!' | b'~' | 0x18) {
                self.partial.push(b);
            }
            return;
        }
        match b {
            b'?' | b'!' | b'~' | 0x18 => {
                self.with_log(|l| l.realtime.push(b));
                self.realtime(b);
            }
            b'\n' => {
                let raw = std::mem::take(&mut self.partial);
                let line = String::from_utf8_lossy(&raw).trim().to_string();
                self.with_log(|l| l.lines.push(line.clone()));
                if self.mode == Mode::Critical {
                    return;
                }
                self.unacked_bytes.push_back(raw.len() + 1);
                if self.unacked_bytes.iter().sum::<usize>() > RX_BUFFER_SIZE {
                    self.with_log(|l| l.overflow = true);
                }
                self.lines.push_back(line);
            }
            b'\r' => {}
            _ => self.partial.push(b),
        }
    }

    fn status_word(&self) -> String {
        match self.mode {
            Mode::Booting | Mode::Critical => String::new(),
            Mode::Idle if self.motion.is_some() || !self.queue.is_empty() => "Run".into(),
            Mode::Idle => "Idle".into(),
            Mode::Locked => "Alarm".into(),
            Mode::Homing { .. } => "Home".into(),
            Mode::Hold { decel_until, .. } => {
                if Instant::now() < decel_until {
                    "Hold:1".into()
                } else {
                    "Hold:0".into()
                }
            }
        }
    }

    fn realtime(&mut self, b: u8) {
        match b {
            0x18 => {
                self.with_log(|l| l.resets += 1);
                let moving = self.motion.is_some() && matches!(self.mode, Mode::Idle);
                let homing = matches!(self.mode, Mode::Homing { .. });
                let critical = self.mode == Mode::Critical;
                let hold_done = matches!(self.mode, Mode::Hold { decel_until, .. } if Instant::now() >= decel_until);
                let hold_decel = matches!(self.mode, Mode::Hold { .. }) && !hold_done;
                self.motion = None;
                self.queue.clear();
                self.lines.clear();
                self.partial.clear();
                self.unacked_bytes.clear();
                if moving || hold_decel {
                    self.say("ALARM:3");
                    self.mode = Mode::Locked;
                } else if homing {
                    self.say("ALARM:6");
                    self.mode = Mode::Locked;
                } else if critical {
                    self.mode = Mode::Locked;
                } else if self.mode != Mode::Locked {
                    self.mode = Mode::Idle;
                }
                self.banner();
            }
            b'?' => {
                if self.mode == Mode::Critical {
                    return;
                }
                let feed = if self.motion.is_some() {
                    self.cfg.rate_per_s * 60.0
                } else {
                    0.0
                };
                let mut coords = [0.0f64; 3];
                let mut wco = [0.0f64; 3];
                if let Some(c) = coords.get_mut(self.cfg.axis.index()) {
                    *c = self.pos;
                }
                if let Some(c) = wco.get_mut(self.cfg.axis.index()) {
                    *c = self.wco;
                }
                let s = format!(
                    "<{}|MPos:{:.3},{:.3},{:.3}|FS:{:.0},0|WCO:{:.3},{:.3},{:.3}>",
                    self.status_word(),
                    coords[0],
                    coords[1],
                    coords[2],
                    feed,
                    wco[0],
                    wco[1],
                    wco[2]
                );
                self.say(&s);
            }
            b'!' if self.mode == Mode::Idle => {
                if let Some(m) = self.motion.take() {
                    self.queue.clear();
                    self.mode = Mode::Hold {
                        decel_until: Instant::now() + Duration::from_millis(30),
                        target: m.to,
                    };
                }
            }
            b'~' => {
                if let Mode::Hold { target, .. } = self.mode {
                    self.mode = Mode::Idle;
                    self.start_motion(target);
                }
            }
            _ => {}
        }
    }

    fn ack(&mut self, reply: &str) {
        self.unacked_bytes.pop_front();
        self.say(reply);
    }

    fn critical(&mut self, alarm: u8) {
        self.motion = None;
        self.queue.clear();
        self.lines.clear();
        self.unacked_bytes.clear();
        self.say(&format!("ALARM:{alarm}"));
        self.say("[MSG:Reset to continue]");
        self.mode = Mode::Critical;
    }

    fn start_motion(&mut self, to: f64) {
        let d = (to - self.pos).abs();
        self.motion = Some(Motion {
            from: self.pos,
            to,
            start: Instant::now(),
            duration: Duration::from_secs_f64(d / self.cfg.rate_per_s),
        });
    }

    fn tick(&mut self) {
        if self.booting() {
            return;
        }
        let now = Instant::now();
        // Motion.
        if let Some(m) = self.motion {
            let f = if m.duration.is_zero() {
                1.0
            } else {
                ((now - m.start).as_secs_f64() / m.duration.as_secs_f64()).min(1.0)
            };
            let p = m.from + (m.to - m.from) * f;
            if let Some(rail) = self.cfg.machine {
                // The switches are at the rail's ends: physical 0 (+) and −$130 (−).
                let phys = p + self.rail_offset;
                let end = if phys >= 0.0 {
                    Some(0.0)
                } else if phys <= -rail.max_travel {
                    Some(-rail.max_travel)
                } else {
                    None
                };
                if let Some(end) = end {
                    self.pos = end - self.rail_offset;
                    if rail.hard_limits {
                        self.critical(1);
                        return;
                    }
                    // No hard limits: the carriage stalls against the end stop.
                    self.motion = None;
                    return;
                }
            }
            if let Some(limit) = self.cfg.hard_limit_at {
                let crossed = (m.from - limit) * (p - limit) <= 0.0 && m.from != limit;
                if crossed {
                    self.pos = limit;
                    self.critical(1);
                    return;
                }
            }
            self.pos = p;
            if f >= 1.0 {
                self.motion = None;
            }
        }
        if self.motion.is_none() && self.mode == Mode::Idle {
            if let Some(next) = self.queue.pop_front() {
                self.start_motion(next);
            }
        }
        if let Mode::Homing { until } = self.mode {
            if now >= until {
                match self.cfg.machine {
                    // GRBL 1.1 (HOMING_FORCE_SET_ORIGIN off): the travel becomes −$130 … 0;
                    // after the pull-off the carriage is $27 inside the switch it homed to.
                    Some(rail) => {
                        let (phys, mpos) = if rail.homes_negative {
                            (
                                -rail.max_travel + rail.pulloff,
                                -rail.max_travel + rail.pulloff,
                            )
                        } else {
                            (-rail.pulloff, -rail.pulloff)
                        };
                        self.pos = mpos;
                        self.rail_offset = phys - mpos;
                    }
                    None => self.pos = 0.0,
                }
                self.mode = Mode::Idle;
                self.ack("ok");
            }
        }
        // Lines, in order; G4 and `$` commands wait for motion to finish.
        while let Some(line) = self.lines.front().cloned() {
            if !matches!(self.mode, Mode::Idle | Mode::Locked) {
                break;
            }
            let busy = self.motion.is_some() || !self.queue.is_empty();
            let upper = line.to_ascii_uppercase();
            if (upper.starts_with("G4") || upper.starts_with('$')) && busy {
                break;
            }
            self.lines.pop_front();
            self.execute(&upper);
        }
    }

    fn execute(&mut self, line: &str) {
        let locked = self.mode == Mode::Locked;
        match line {
            "" => self.ack("ok"),
            "$X" => {
                self.mode = Mode::Idle;
                self.ack("ok");
                if locked {
                    self.say("[MSG:Caution: Unlocked]");
                }
            }
            "$H" => {
                if !self.cfg.homing_enabled {
                    self.ack("error:5");
                } else {
                    self.mode = Mode::Homing {
                        until: Instant::now() + self.cfg.home_time,
                    };
                }
            }
            "$$" => {
                let h = u8::from(self.cfg.homing_enabled);
                let rail = self.cfg.machine.unwrap_or(Machine {
                    hard_limits: false,
                    soft_limits: false,
                    ..Machine::default()
                });
                self.say(&format!("$20={}", u8::from(rail.soft_limits)));
                self.say(&format!("$21={}", u8::from(rail.hard_limits)));
                self.say(&format!("$22={h}"));
                let mask = if rail.homes_negative {
                    1u32 << self.cfg.axis.index()
                } else {
                    0
                };
                self.say(&format!("$23={mask}"));
                self.say(&format!("$27={:.3}", rail.pulloff));
                self.say(&format!("$110={:.3}", self.cfg.rate_per_s * 60.0));
                self.say(&format!(
                    "${}={:.3}",
                    130 + self.cfg.axis.index(),
                    rail.max_travel
                ));
                self.ack("ok");
            }
            _ if locked => self.ack("error:9"),
            _ if line.starts_with('$') => self.ack("error:3"),
            _ => self.gcode(line),
        }
    }

    fn gcode(&mut self, line: &str) {
        let mut target = None;
        let mut ok = true;
        let words: Vec<&str> = line.split_whitespace().collect();
        if words.first() == Some(&"G10") {
            // G10 L2 P1 X…: the G54 work origin, in machine coordinates.
            let axis = self.cfg.axis.letter();
            let value = words.iter().find_map(|w| w.strip_prefix(axis));
            let origin = value.and_then(|v| v.parse::<f64>().ok());
            match (words.get(1), words.get(2), origin) {
                (Some(&"L2"), Some(&"P1"), Some(o)) => {
                    self.wco = o;
                    self.ack("ok");
                }
                _ => self.ack("error:20"),
            }
            return;
        }
        for word in words {
            let (letter, value) = word.split_at(1);
            match letter {
                "G" if matches!(value, "0" | "1" | "4" | "21" | "54" | "90") => {}
                "F" | "P" if value.parse::<f64>().is_ok() => {}
                l if l.starts_with(self.cfg.axis.letter()) => match value.parse::<f64>() {
                    Ok(v) => target = Some(v),
                    Err(_) => ok = false,
                },
                _ => ok = false,
            }
        }
        if !ok {
            self.ack("error:20");
            return;
        }
        if let Some(t) = target {
            // Work coordinates in, machine coordinates inside.
            let machine = t + self.wco;
            if let Some((lo, hi)) = self.cfg.soft_limits {
                if machine < lo || machine > hi {
                    self.critical(2);
                    return;
                }
            }
            if let Some(rail) = self.cfg.machine {
                if rail.soft_limits && !(-rail.max_travel..=0.0).contains(&machine) {
                    self.critical(2);
                    return;
                }
            }
            self.with_log(|l| l.moves.push(t));
            self.queue.push_back(machine);
            self.ack("ok");
            self.moves_acked += 1;
            if self.cfg.silent_after_moves == Some(self.moves_acked) {
                self.mute.store(true, Ordering::SeqCst);
            }
            return;
        }
        self.ack("ok");
    }
}

/// How an arm under test talks to this peer: generous timeouts (a passing test never waits
/// them out, since the peer answers within milliseconds, but a loaded CI machine may
/// deschedule the peer's thread) and a 10 ms status poll.
pub fn arm_config() -> GrblConfig {
    GrblConfig {
        answer_timeout: Duration::from_secs(10),
        banner_timeout: Duration::from_secs(5),
        reply_timeout: Duration::from_secs(5),
        motion_timeout: Duration::from_secs(20),
        poll_interval: Duration::from_millis(10),
        ..GrblConfig::default()
    }
}

#[cfg(test)]
mod tests {
    //! The arm (`spherefit_board::device::GrblArm`) against the peer over a real pty, opened
    //! through the same `serialport` path as `/dev/ttyUSB0` on the rig: the driver's tier-b
    //! tests, here because the peer is.
    use super::*;
    use spherefit_board::clock::StdClock;
    use spherefit_board::device::{
        open_serial, Arm, GrblArm, GrblError, SerialTransport, DEFAULT_BAUD,
    };

    fn cfg() -> GrblConfig {
        arm_config()
    }

    fn open(
        sim: &GrblPeer,
        c: GrblConfig,
    ) -> Result<GrblArm<SerialTransport, StdClock>, GrblError> {
        let port = open_serial(sim.path(), DEFAULT_BAUD).expect("open pty slave via serialport");
        GrblArm::open(port, StdClock::new(), c)
    }

    #[test]
    fn bring_up_waits_out_the_boot_window_then_resets() {
        let sim = GrblPeer::spawn(PeerConfig::default()).unwrap();
        let t0 = Instant::now();
        let arm = open(&sim, cfg()).unwrap();
        let took = t0.elapsed();
        assert_eq!(arm.version(), "1.1h");
        assert!(
            took >= Duration::from_millis(300),
            "answered inside the boot window: {took:?}"
        );
        let log = sim.shutdown();
        assert!(log.ignored_bytes >= 1, "no `?` was sent during boot");
        assert_eq!(log.resets, 1);
        assert_eq!(log.realtime.last(), Some(&0x18));
    }

    #[test]
    fn moves_are_synced_to_idle_and_report_position() {
        let sim = GrblPeer::spawn(PeerConfig {
            banner_at_boot: true,
            ..PeerConfig::default()
        })
        .unwrap();
        let mut arm = open(&sim, cfg()).unwrap();
        arm.home().unwrap();
        for target in [12.5, 40.0, -7.25] {
            let reported = arm.move_to(target).unwrap();
            // The sim reports 3 decimals; the arm must not return before motion ended.
            assert!((reported - target).abs() < 1e-9, "{reported} vs {target}");
            assert!((sim.position() - target).abs() < 1e-9);
        }
        let log = sim.shutdown();
        assert_eq!(log.moves, vec![12.5, 40.0, -7.25]);
        assert!(log.lines.iter().any(|l| l == "G90 G0 X12.500"));
        assert_eq!(log.lines.iter().filter(|l| *l == "G4 P0").count(), 3);
        assert!(!log.overflow);
    }

    #[test]
    fn homing_cycle_and_unlock_when_22_is_set() {
        let sim = GrblPeer::spawn(PeerConfig {
            homing_enabled: true,
            ..PeerConfig::default()
        })
        .unwrap();
        let mut arm = open(
            &sim,
            GrblConfig {
                home: true,
                ..cfg()
            },
        )
        .unwrap();
        arm.move_to(5.0).unwrap_err(); // locked at boot: error:9
        arm.home().unwrap();
        assert_eq!(arm.move_to(5.0).unwrap(), 5.0);
        let log = sim.shutdown();
        assert!(log.lines.iter().any(|l| l == "$H"));
    }

    #[test]
    fn locked_controller_gives_error_9() {
        let sim = GrblPeer::spawn(PeerConfig {
            homing_enabled: true,
            ..PeerConfig::default()
        })
        .unwrap();
        let mut arm = open(&sim, cfg()).unwrap();
        let e = arm.move_to(5.0).unwrap_err();
        let e = e.downcast::<GrblError>().unwrap();
        assert_eq!(*e, GrblError::Error(9));
        // `$X` unlock (home = false) then the move works.
        arm.home().unwrap();
        assert_eq!(arm.move_to(5.0).unwrap(), 5.0);
    }

    #[test]
    fn soft_and_hard_limit_alarms_then_recovery_by_home() {
        let sim = GrblPeer::spawn(PeerConfig {
            soft_limits: Some((-100.0, 100.0)),
            hard_limit_at: Some(50.0),
            ..PeerConfig::default()
        })
        .unwrap();
        let mut arm = open(&sim, cfg()).unwrap();
        arm.home().unwrap();
        let e = arm
            .move_to(150.0)
            .unwrap_err()
            .downcast::<GrblError>()
            .unwrap();
        assert_eq!(*e, GrblError::Alarm(2));
        assert!(e.to_string().contains("soft limit"));
        arm.home().unwrap(); // soft reset + $X
        let e = arm
            .move_to(80.0)
            .unwrap_err()
            .downcast::<GrblError>()
            .unwrap();
        assert_eq!(*e, GrblError::Alarm(1));
        assert!(
            (sim.position() - 50.0).abs() < 1e-9,
            "stopped at the switch"
        );
        arm.home().unwrap();
        assert_eq!(arm.move_to(10.0).unwrap(), 10.0);
        let log = sim.shutdown();
        assert_eq!(log.resets, 3, "bring-up + one reset per critical alarm");
    }

    /// Issue 11: with switches (`$22=1`, `$21=1`, homing towards +) the travel after `$H` is
    /// −$130 … 0. Positions commanded as machine coordinates run into the + switch as soon
    /// as one is ≥ 0 (the rig's −60 … 60 plan: ALARM:1 at the fourth position); the arm now
    /// reads `$$`, refuses such a plan up front, and a work origin places it in the travel.
    #[test]
    fn machine_space_switch_at_zero_plan_refused_or_placed_by_the_work_origin() {
        let plan = [-60.0, -30.0, -10.0, 10.0, 30.0, 60.0];
        let sim = GrblPeer::spawn(PeerConfig::with_switches()).unwrap();
        let mut arm = open(
            &sim,
            GrblConfig {
                home: true,
                ..cfg()
            },
        )
        .unwrap();
        let m = *arm.machine();
        assert!(m.homing && m.hard_limits && !m.homes_negative, "{m:?}");
        assert_eq!(m.max_travel, Some(200.0));
        assert_eq!(m.usable_travel(), Some((-200.0, -1.0)));
        let e = arm.check_plan(&plan).unwrap_err();
        assert_eq!(e.position, 10.0, "the first position past −$27: {e}");
        // What the rig used to do: the positions as machine coordinates.
        arm.home().unwrap();
        assert!(
            (sim.position() - -1.0).abs() < 1e-9,
            "pulled off the + switch"
        );
        for &p in &plan[..2] {
            assert_eq!(arm.move_to(p).unwrap(), p);
        }
        arm.move_to(plan[2]).unwrap();
        let e = arm
            .move_to(plan[3])
            .unwrap_err()
            .downcast::<GrblError>()
            .unwrap();
        assert_eq!(*e, GrblError::Alarm(1), "the + switch at MPos 0");
        assert!(sim.position().abs() < 1e-9, "stopped on the switch");
        drop(arm);
        let log = sim.shutdown();
        assert!(
            log.lines.iter().any(|l| l == "$$"),
            "settings read at bring-up"
        );

        // With a work origin the same plan stays inside: machine −160 … −40.
        let sim = GrblPeer::spawn(PeerConfig::with_switches()).unwrap();
        let mut arm = open(
            &sim,
            GrblConfig {
                home: true,
                work_origin: Some(-100.0),
                ..cfg()
            },
        )
        .unwrap();
        arm.check_plan(&plan).unwrap();
        arm.home().unwrap();
        for &p in &plan {
            let reported = arm.move_to(p).unwrap();
            assert!(
                (reported - p).abs() < 1e-9,
                "work position {reported} vs {p}"
            );
            assert!(
                (sim.position() - (p - 100.0)).abs() < 1e-9,
                "machine {}",
                sim.position()
            );
        }
        let log = sim.shutdown();
        assert!(
            log.lines.iter().any(|l| l == "G10 L2 P1 X-100.000"),
            "{:?}",
            log.lines
        );
    }

    #[test]
    fn machine_space_homing_towards_minus_puts_the_switch_at_minus_travel() {
        let sim = GrblPeer::spawn(PeerConfig {
            machine: Some(Machine {
                homes_negative: true,
                ..Machine::default()
            }),
            ..PeerConfig::with_switches()
        })
        .unwrap();
        let mut arm = open(
            &sim,
            GrblConfig {
                home: true,
                ..cfg()
            },
        )
        .unwrap();
        assert_eq!(arm.machine().usable_travel(), Some((-199.0, 0.0)));
        arm.home().unwrap();
        assert!((sim.position() - -199.0).abs() < 1e-9, "{}", sim.position());
        // Past the − switch: ALARM:1, and `?` gets no answer until 0x18.
        let e = arm
            .move_to(-250.0)
            .unwrap_err()
            .downcast::<GrblError>()
            .unwrap();
        assert_eq!(*e, GrblError::Alarm(1));
        assert!((sim.position() - -200.0).abs() < 1e-9);
        arm.home().unwrap(); // soft reset, then $H again
        assert_eq!(arm.move_to(-100.0).unwrap(), -100.0);
    }

    #[test]
    fn silent_controller_times_out() {
        let sim = GrblPeer::spawn(PeerConfig {
            silent: true,
            ..PeerConfig::default()
        })
        .unwrap();
        let c = GrblConfig {
            answer_timeout: Duration::from_millis(400),
            banner_timeout: Duration::from_millis(200),
            ..cfg()
        };
        let e = open(&sim, c).unwrap_err();
        assert!(
            matches!(e, GrblError::Timeout { waiting_for, after_ms: 600 } if waiting_for.contains("`?`")),
            "{e:?}"
        );
    }

    #[test]
    fn stop_during_motion_sends_hold_then_reset() {
        let sim = GrblPeer::spawn(PeerConfig {
            rate_per_s: 20.0,
            ..PeerConfig::default()
        })
        .unwrap();
        // A move that takes 5 s, given 100 ms to finish: move_to gives up waiting (timeout)
        // with the machine still in motion, and stop() meets it there. Only the public API.
        let mut arm = open(
            &sim,
            GrblConfig {
                motion_timeout: Duration::from_millis(100),
                ..cfg()
            },
        )
        .unwrap();
        arm.home().unwrap();
        let e = arm
            .move_to(100.0)
            .unwrap_err()
            .downcast::<GrblError>()
            .unwrap();
        assert!(matches!(*e, GrblError::Timeout { .. }), "{e}");
        arm.stop().unwrap();
        let p = sim.position();
        // The whole move takes 5 s; stopping after ~0.1 s leaves it far from 100.
        assert!(p > 0.5 && p < 50.0, "stopped early, at {p}");
        std::thread::sleep(Duration::from_millis(100));
        assert!((sim.position() - p).abs() < 1e-9, "no motion after stop");
        let log = sim.shutdown();
        let rt = &log.realtime;
        let bang = rt.iter().rposition(|&b| b == b'!').expect("feed hold sent");
        assert_eq!(rt.last(), Some(&0x18), "soft reset last: {rt:?}");
        assert!(bang < rt.len() - 1);
        assert_eq!(log.resets, 2);
    }
}
