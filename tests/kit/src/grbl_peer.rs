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
//! * an RX-buffer check: more than 128 unacknowledged line bytes sets [`PeerLog::overflow`].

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
    /// How long `$H` takes.
    pub home_time: Duration,
    /// The axis it moves.
    pub axis: Axis,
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
            home_time: Duration::from_millis(100),
            axis: Axis::X,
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
        let thread = {
            let (stop, log, position) = (stop.clone(), log.clone(), position.clone());
            std::thread::Builder::new()
                .name("grbl-peer".into())
                .spawn(move || {
                    let mut sim = Sim::new(cfg, log, position);
                    sim.run(&mut master, &stop);
                })?
        };
        Ok(GrblPeer {
            path,
            stop,
            log,
            position,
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
}

impl Sim {
    fn new(cfg: PeerConfig, log: Arc<Mutex<PeerLog>>, shared_pos: Arc<Mutex<f64>>) -> Self {
        let boot_until = Instant::now() + cfg.boot_ignore;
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
        }
    }

    fn with_log(&self, f: impl FnOnce(&mut PeerLog)) {
        if let Ok(mut l) = self.log.lock() {
            f(&mut l)
        }
    }

    fn say(&mut self, s: &str) {
        if !self.cfg.silent {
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
                if let Some(c) = coords.get_mut(self.cfg.axis.index()) {
                    *c = self.pos;
                }
                let s = format!(
                    "<{}|MPos:{:.3},{:.3},{:.3}|FS:{:.0},0>",
                    self.status_word(),
                    coords[0],
                    coords[1],
                    coords[2],
                    feed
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
                self.pos = 0.0;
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
                self.say(&format!("$22={h}"));
                self.say(&format!("$110={:.3}", self.cfg.rate_per_s * 60.0));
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
        for word in line.split_whitespace() {
            let (letter, value) = word.split_at(1);
            match letter {
                "G" if matches!(value, "0" | "1" | "4" | "21" | "90") => {}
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
            if let Some((lo, hi)) = self.cfg.soft_limits {
                if t < lo || t > hi {
                    self.critical(2);
                    return;
                }
            }
            self.with_log(|l| l.moves.push(t));
            self.queue.push_back(t);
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
