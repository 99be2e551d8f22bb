//! The serial console: one `key=value` status line per session event, and a tiny fixed
//! command set (`status`, `start`, `pause`, `resume`, `abort`, `help`).
//!
//! Output lines are machine-parseable and human-readable, e.g.
//! `event=exposure state=capturing light=3/7 exposure=0.040 objective=1.23e-3 eta=42s`.
//! Keys never contain spaces; values that may (`message`, `error`, `hint`) are double-quoted
//! with `\"` and `\\` escaped; unknown values print as `-`. `light` is 1-based (`k+1/n`).
//!
//! Guarantees:
//! * The console only ever acts on the six command words. It never runs a shell, never opens
//!   a path, never echoes a control character (unknown input is echoed escaped and truncated
//!   inside `error="unknown command: ..."`).
//! * Commands are answered at once by a reader thread, even while the session is busy in a
//!   move; `pause`/`abort` take effect at the session's next [`Observer::checkpoint`], which
//!   blocks while paused and returns [`Control::Abort`] on `abort` or when the stop flag (set by
//!   the rig's SIGTERM handler) is raised.
//! * ETA is the mean time per committed position so far × positions left, on the injected
//!   [`Clock`]; before the first commit it is `-`.

use std::io::{Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::clock::Clock;
use crate::session::{Control, Event, Observer, State};

/// Longest command line accepted, bytes; longer lines are refused whole.
pub const MAX_COMMAND_LINE: usize = 128;
/// Longest piece of unknown input echoed back in an error line, characters.
pub const MAX_ECHO: usize = 32;
/// How often a blocked checkpoint re-checks the stop flag.
pub const STOP_POLL: Duration = Duration::from_millis(50);

/// The commands, in the order `help` lists them.
pub const COMMANDS: [&str; 6] = ["status", "start", "pause", "resume", "abort", "help"];

/// Console behaviour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConsoleConfig {
    /// Start the session without waiting for `start` (a service that runs unattended).
    pub autostart: bool,
    /// End lines with `\r\n` (a raw serial tty) instead of `\n` (stdout, logs).
    pub crlf: bool,
}

impl Default for ConsoleConfig {
    fn default() -> Self {
        ConsoleConfig {
            autostart: false,
            crlf: true,
        }
    }
}

/// What the console shows about the session.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Snapshot {
    state: State,
    light: Option<(usize, usize)>,
    exposure: Option<f64>,
    objective: Option<f64>,
    eta: Option<Duration>,
}

impl Snapshot {
    fn fields(&self) -> String {
        let light = match self.light {
            Some((k, n)) => format!("{}/{}", k + 1, n),
            None => "-".into(),
        };
        let exposure = self.exposure.map_or("-".into(), |e| format!("{e:.3}"));
        let objective = self.objective.map_or("-".into(), |o| format!("{o:.2e}"));
        let eta = self.eta.map_or("-".into(), |d| {
            format!("{}s", d.as_secs_f64().round() as u64)
        });
        format!(
            "state={} light={light} exposure={exposure} objective={objective} eta={eta}",
            self.state
        )
    }
}

#[derive(Debug, Default)]
struct Flags {
    started: bool,
    pause: bool,
    abort: bool,
}

struct Shared {
    out: Mutex<Box<dyn Write + Send>>,
    snap: Mutex<Snapshot>,
    flags: Mutex<Flags>,
    wake: Condvar,
    eol: &'static str,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicked writer thread leaves plain data behind: keep using it.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl Shared {
    fn line(&self, text: &str) {
        let mut out = lock(&self.out);
        // A console that went away must not stop the session.
        let _ = out.write_all(text.as_bytes());
        let _ = out.write_all(self.eol.as_bytes());
        let _ = out.flush();
    }

    fn handle(&self, raw: &str) {
        let cmd = raw.trim().to_ascii_lowercase();
        let reply = match cmd.as_str() {
            "" => return,
            "status" => format!("event=status {}", lock(&self.snap).fields()),
            "help" => format!(
                "event=help commands=\"{}\" hint=\"one command per line\"",
                COMMANDS.join(" ")
            ),
            "start" | "pause" | "resume" | "abort" => {
                // The reply is written while the flags are still locked, so the session
                // (which reads them under the same lock) cannot print ahead of it.
                let mut f = lock(&self.flags);
                let reply = match cmd.as_str() {
                    "start" if f.started => error_line("already started", "type status"),
                    "start" => {
                        f.started = true;
                        "ok command=start".into()
                    }
                    "pause" if f.pause => error_line("already paused", "type resume"),
                    "pause" => {
                        f.pause = true;
                        "ok command=pause hint=\"pauses at the next step\"".into()
                    }
                    "resume" if !f.pause => error_line("not paused", "type pause"),
                    "resume" => {
                        f.pause = false;
                        "ok command=resume".into()
                    }
                    _ => {
                        f.abort = true;
                        "ok command=abort".into()
                    }
                };
                self.line(&reply);
                self.wake.notify_all();
                return;
            }
            _ => error_line(
                &format!("unknown command: {}", echo_safe(raw.trim())),
                "type help",
            ),
        };
        self.line(&reply);
    }
}

fn error_line(error: &str, hint: &str) -> String {
    format!("error={} hint={}", quote(error), quote(hint))
}

/// `"..."` with `\` and `"` escaped.
fn quote(s: &str) -> String {
    let mut q = String::with_capacity(s.len() + 2);
    q.push('"');
    for c in s.chars() {
        if c == '"' || c == '\\' {
            q.push('\\');
        }
        q.push(c);
    }
    q.push('"');
    q
}

/// User input made safe to echo: control characters become `?`, at most [`MAX_ECHO`]
/// characters (then `...`).
fn echo_safe(s: &str) -> String {
    let mut e: String = s
        .chars()
        .take(MAX_ECHO)
        .map(|c| if c.is_control() { '?' } else { c })
        .collect();
    if s.chars().count() > MAX_ECHO {
        e.push_str("...");
    }
    e
}

/// The serial console; an [`Observer`] for the session.
pub struct Console<C> {
    shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    clock: C,
    autostart: bool,
    /// Clock time and position index of the first position this run (a resumed run starts
    /// past 0).
    session_start: Option<(Duration, usize)>,
    reader: Option<JoinHandle<()>>,
}

impl<C> std::fmt::Debug for Console<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Console")
            .field("snapshot", &*lock(&self.shared.snap))
            .finish_non_exhaustive()
    }
}

impl<C: Clock> Console<C> {
    /// A console reading commands from `input` (in its own thread) and writing status lines
    /// to `output`. `stop` is the rig's SIGTERM flag.
    pub fn new<R, W>(
        input: R,
        output: W,
        stop: Arc<AtomicBool>,
        clock: C,
        cfg: ConsoleConfig,
    ) -> std::io::Result<Self>
    where
        R: Read + Send + 'static,
        W: Write + Send + 'static,
    {
        let shared = Arc::new(Shared {
            out: Mutex::new(Box::new(output)),
            snap: Mutex::new(Snapshot {
                state: State::Idle,
                light: None,
                exposure: None,
                objective: None,
                eta: None,
            }),
            flags: Mutex::new(Flags {
                started: cfg.autostart,
                ..Flags::default()
            }),
            wake: Condvar::new(),
            eol: if cfg.crlf { "\r\n" } else { "\n" },
        });
        shared.line(&format!(
            "event=hello program=spherefit-rig commands=\"{}\"",
            COMMANDS.join(" ")
        ));
        let reader = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name("console-reader".into())
                .spawn(move || read_commands(input, &shared))?
        };
        Ok(Console {
            shared,
            stop,
            clock,
            autostart: cfg.autostart,
            session_start: None,
            reader: Some(reader),
        })
    }

    /// Blocks until `start` (returns `Continue`), or `abort` / the stop flag (`Abort`).
    /// Returns at once with `autostart`.
    pub fn wait_for_start(&mut self) -> Control {
        if !lock(&self.shared.flags).started {
            self.shared.line(&format!(
                "event=waiting {} hint=\"type start\"",
                self.fields()
            ));
        }
        self.block_until(|f| f.started)
    }

    /// Whether the console was configured to start without `start`.
    pub fn autostart(&self) -> bool {
        self.autostart
    }

    /// Whether the reader thread still runs (false once the input hit EOF or an error).
    pub fn input_open(&self) -> bool {
        self.reader.as_ref().is_some_and(|r| !r.is_finished())
    }

    fn fields(&self) -> String {
        lock(&self.shared.snap).fields()
    }

    fn aborting(&self, f: &Flags) -> bool {
        f.abort || self.stop.load(Ordering::SeqCst)
    }

    /// Waits (re-checking the stop flag every [`STOP_POLL`]) until `ready` or an abort.
    fn block_until(&mut self, ready: impl Fn(&Flags) -> bool) -> Control {
        let mut f = lock(&self.shared.flags);
        loop {
            if self.aborting(&f) {
                return Control::Abort;
            }
            if ready(&f) {
                return Control::Continue;
            }
            f = self
                .shared
                .wake
                .wait_timeout(f, STOP_POLL)
                .map(|(g, _)| g)
                .unwrap_or_else(|p| p.into_inner().0);
        }
    }

    fn emit(&self, event: &str, extra: &str) {
        let mut line = format!("event={event} {}", self.fields());
        if !extra.is_empty() {
            line.push(' ');
            line.push_str(extra);
        }
        self.shared.line(&line);
    }
}

fn read_commands<R: Read>(mut input: R, shared: &Shared) {
    let mut line: Vec<u8> = Vec::new();
    let mut overlong = false;
    let mut buf = [0u8; 64];
    loop {
        let n = match input.read(&mut buf) {
            Ok(0) => return,
            Ok(n) => n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => continue,
            Err(_) => return,
        };
        for &b in &buf[..n] {
            if b == b'\n' || b == b'\r' {
                if overlong {
                    shared.line(&error_line(
                        &format!("line longer than {MAX_COMMAND_LINE} bytes"),
                        "type help",
                    ));
                } else if !line.is_empty() {
                    match std::str::from_utf8(&line) {
                        Ok(s) => shared.handle(s),
                        Err(_) => shared.line(&error_line("not UTF-8 text", "type help")),
                    }
                }
                line.clear();
                overlong = false;
            } else if line.len() >= MAX_COMMAND_LINE {
                overlong = true;
            } else {
                line.push(b);
            }
        }
    }
}

impl<C: Clock> Observer for Console<C> {
    fn event(&mut self, event: &Event<'_>) {
        let now = self.clock.now();
        let (name, extra) = {
            let mut s = lock(&self.shared.snap);
            match *event {
                Event::State(st) => {
                    s.state = st;
                    ("state", String::new())
                }
                Event::Position { k, n, commanded } => {
                    self.session_start.get_or_insert((now, k));
                    s.light = Some((k, n));
                    s.exposure = None;
                    ("position", format!("commanded={commanded:.3}"))
                }
                Event::Exposure {
                    k,
                    index,
                    count,
                    exposure_s,
                } => {
                    s.light = s.light.map(|(_, n)| (k, n)).or(Some((k, 0)));
                    s.exposure = Some(exposure_s);
                    ("exposure", format!("frame={}/{count}", index + 1))
                }
                Event::Committed { k, n, reported } => {
                    s.light = Some((k, n));
                    let (start, first) = *self.session_start.get_or_insert((now, k));
                    let done = (k + 1).saturating_sub(first).max(1) as u32;
                    let left = n.saturating_sub(k + 1) as u32;
                    s.eta = Some((now - start) / done * left);
                    ("committed", format!("reported={reported:.3}"))
                }
                Event::Fit {
                    k,
                    n,
                    objective,
                    iterations,
                } => {
                    s.light = Some((k, n));
                    s.objective = Some(objective);
                    ("fit", format!("iterations={iterations}"))
                }
                Event::Plan(m) => ("plan", format!("message={}", quote(&echo_all(m)))),
                Event::Warning(m) => ("warning", format!("message={}", quote(&echo_all(m)))),
                Event::Failed(reason) => {
                    s.state = State::Failed;
                    ("state", format!("error={}", quote(&echo_all(reason))))
                }
            }
        };
        self.emit(name, &extra);
    }

    fn checkpoint(&mut self) -> Control {
        if self.wait_for_start() == Control::Abort {
            return self.aborted();
        }
        let pause = lock(&self.shared.flags).pause;
        if pause {
            let before = lock(&self.shared.snap).state;
            lock(&self.shared.snap).state = State::Paused;
            self.emit("state", "hint=\"type resume\"");
            let c = self.block_until(|f| !f.pause);
            if c == Control::Abort {
                return self.aborted();
            }
            // A checkpoint is between steps. Inside a bracket the session goes on
            // capturing; before a move the last position's work (committing, fitting) is
            // over, and the session's next state line (`moving`) follows at once: no stale
            // `state=fitting` in between.
            if before == State::Capturing {
                lock(&self.shared.snap).state = before;
                self.emit("state", "");
            }
        }
        if self.aborting(&lock(&self.shared.flags)) {
            return self.aborted();
        }
        Control::Continue
    }
}

impl<C: Clock> Console<C> {
    fn aborted(&self) -> Control {
        let why = if self.stop.load(Ordering::SeqCst) {
            "signal"
        } else {
            "console"
        };
        // What the session does from here on is stopping: the line says so, not the state
        // of the step before the checkpoint.
        lock(&self.shared.snap).state = State::Aborted;
        self.emit("abort", &format!("by={why}"));
        Control::Abort
    }
}

/// Opens a console tty (raw, 8N1) and returns a reader and a writer on it, for
/// [`Console::new`]. Input already waiting in the tty (typed before this session, or left
/// over from an earlier one while something else held the tty open) is discarded
/// (`tcflush(TCIFLUSH)`): a stale `start` or `abort` must never act.
#[cfg(feature = "serial")]
pub fn open_tty(
    path: &str,
    baud: u32,
) -> Result<(serialport::TTYPort, serialport::TTYPort), crate::device::SerialOpenError> {
    let err = |source| crate::device::SerialOpenError {
        path: path.to_string(),
        source,
    };
    let writer = serialport::new(path, baud)
        // Long reads: the reader thread just waits for the next keystroke.
        .timeout(Duration::from_secs(3600))
        .open_native()
        .map_err(err)?;
    serialport::SerialPort::clear(&writer, serialport::ClearBuffer::Input).map_err(err)?;
    let reader = writer.try_clone_native().map_err(err)?;
    Ok((reader, writer))
}

/// Session-supplied text with control characters made visible (no truncation).
fn echo_all(s: &str) -> String {
    s.chars()
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::ManualClock;
    use spherefit_testkit::transcript::{Keys, Transcript};
    use std::sync::mpsc;

    fn console(
        cfg: ConsoleConfig,
    ) -> (
        Console<ManualClock>,
        mpsc::Sender<Vec<u8>>,
        Transcript,
        ManualClock,
        Arc<AtomicBool>,
    ) {
        let (keys, tx) = Keys::new();
        let out = Transcript::default();
        let clock = ManualClock::new();
        let stop = Arc::new(AtomicBool::new(false));
        let c = Console::new(
            keys,
            out.clone(),
            stop.clone(),
            clock.clone(),
            ConsoleConfig { crlf: false, ..cfg },
        )
        .unwrap();
        (c, tx, out, clock, stop)
    }

    fn send(tx: &mpsc::Sender<Vec<u8>>, s: &str) {
        tx.send(s.as_bytes().to_vec()).unwrap();
    }

    /// Parses `key=value` / `key="quoted value"` pairs.
    fn pairs(line: &str) -> Vec<(String, String)> {
        let mut out = Vec::new();
        let mut rest = line.trim();
        while !rest.is_empty() {
            let (k, v) = rest.split_once('=').expect("key=value");
            let (val, after) = if let Some(q) = v.strip_prefix('"') {
                let mut val = String::new();
                let mut chars = q.char_indices();
                let mut end = q.len();
                while let Some((i, c)) = chars.next() {
                    match c {
                        '\\' => val.push(chars.next().unwrap().1),
                        '"' => {
                            end = i + 1;
                            break;
                        }
                        c => val.push(c),
                    }
                }
                (val, &q[end..])
            } else {
                let end = v.find(' ').unwrap_or(v.len());
                (v[..end].to_string(), &v[end..])
            };
            out.push((k.to_string(), val));
            rest = after.trim_start();
        }
        out
    }

    #[test]
    fn status_lines_are_key_value_per_event_with_eta() {
        let (mut c, _tx, out, clock, _) = console(ConsoleConfig {
            autostart: true,
            ..ConsoleConfig::default()
        });
        c.event(&Event::State(State::Moving));
        c.event(&Event::Position {
            k: 2,
            n: 7,
            commanded: 30.0,
        });
        c.event(&Event::State(State::Capturing));
        c.event(&Event::Exposure {
            k: 2,
            index: 1,
            count: 4,
            exposure_s: 0.04,
        });
        clock.advance(Duration::from_secs(21));
        c.event(&Event::Committed {
            k: 2,
            n: 7,
            reported: 29.998,
        });
        c.event(&Event::Fit {
            k: 2,
            n: 7,
            objective: 1.234e-3,
            iterations: 12,
        });
        c.event(&Event::Warning("dim \"frame\"\n"));
        let l = out.lines();
        assert!(l[0].starts_with("event=hello"));
        assert_eq!(
            l[4],
            "event=exposure state=capturing light=3/7 exposure=0.040 objective=- eta=- frame=2/4"
        );
        // 21 s for the first position committed, 4 left → 84 s.
        assert_eq!(
            l[5],
            "event=committed state=capturing light=3/7 exposure=0.040 objective=- eta=84s reported=29.998"
        );
        assert!(
            l[6].contains("objective=1.23e-3 eta=84s iterations=12"),
            "{}",
            l[6]
        );
        let w = pairs(&l[7]);
        assert_eq!(
            w.last().unwrap(),
            &("message".into(), "dim \"frame\"?".into())
        );
        for line in &l {
            assert!(!pairs(line).is_empty());
        }
    }

    #[test]
    fn commands_help_status_and_unknown_input() {
        let (_c, tx, out, _, _) = console(ConsoleConfig::default());
        send(&tx, "help\n");
        let h = out.wait_for("event=help");
        assert!(pairs(&h).contains(&(
            "commands".into(),
            "status start pause resume abort help".into()
        )));
        send(&tx, "STATUS\r\n");
        assert!(out.wait_for("event=status").contains("state=idle light=-"));
        send(&tx, "foo\n");
        assert_eq!(
            out.wait_for("foo"),
            "error=\"unknown command: foo\" hint=\"type help\""
        );
        // Shell-looking input is just an unknown command, escaped and truncated.
        send(
            &tx,
            "sh -c \"rm -rf /\" \x1b[2J; cat /etc/passwd > /dev/null\n",
        );
        let e = out.wait_for("unknown command: sh");
        let p = pairs(&e);
        assert_eq!(
            p[0].1,
            "unknown command: sh -c \"rm -rf /\" ?[2J; cat /etc/..."
        );
        assert!(!e.contains('\x1b'));
        send(&tx, &"x".repeat(MAX_COMMAND_LINE + 10));
        send(&tx, "\n");
        out.wait_for("line longer than 128 bytes");
        send(&tx, "resume\n");
        out.wait_for("error=\"not paused\"");
    }

    #[test]
    fn checkpoint_waits_for_start_then_pause_blocks_until_resume() {
        let (c, tx, out, _, _) = console(ConsoleConfig::default());
        let (go_tx, go_rx) = mpsc::channel::<()>();
        let session = std::thread::spawn(move || {
            let mut c = c;
            let first = c.checkpoint();
            c.event(&Event::State(State::Capturing));
            go_rx.recv().unwrap();
            let second = c.checkpoint();
            c.event(&Event::State(State::Committing));
            (first, second)
        });
        out.wait_for("event=waiting");
        std::thread::sleep(Duration::from_millis(30));
        assert!(!session.is_finished(), "checkpoint returned before start");
        assert!(!out.lines().iter().any(|l| l.contains("state=capturing")));
        send(&tx, "start\n");
        out.wait_for("event=state state=capturing");
        // `pause` arrives while the session is busy; the next checkpoint blocks.
        send(&tx, "pause\n");
        out.wait_for("ok command=pause");
        go_tx.send(()).unwrap();
        out.wait_for("state=paused");
        std::thread::sleep(Duration::from_millis(60));
        assert!(!session.is_finished(), "checkpoint returned while paused");
        assert!(!out.lines().iter().any(|l| l.contains("state=committing")));
        send(&tx, "resume\n");
        let (first, second) = session.join().unwrap();
        assert_eq!((first, second), (Control::Continue, Control::Continue));
        // After resume the console shows the state it paused in, then the session goes on.
        let l = out.lines();
        let p = l.iter().position(|l| l.contains("state=paused")).unwrap();
        assert!(l[p + 1..]
            .iter()
            .any(|l| l.starts_with("event=state state=capturing")));
        assert!(l
            .last()
            .unwrap()
            .starts_with("event=state state=committing"));
    }

    #[test]
    fn pause_then_abort_returns_abort_and_stop_flag_aborts() {
        let (mut c, tx, out, _, stop) = console(ConsoleConfig {
            autostart: true,
            ..ConsoleConfig::default()
        });
        send(&tx, "pause\n");
        out.wait_for("ok command=pause");
        let session = std::thread::spawn(move || {
            let r = c.checkpoint();
            (r, c)
        });
        out.wait_for("state=paused");
        send(&tx, "abort\n");
        let (r, mut c) = session.join().unwrap();
        assert_eq!(r, Control::Abort);
        assert!(out.wait_for("event=abort").contains("by=console"));

        let (mut c2, _tx2, out2, _, stop2) = console(ConsoleConfig {
            autostart: true,
            ..ConsoleConfig::default()
        });
        assert_eq!(c2.checkpoint(), Control::Continue);
        stop2.store(true, Ordering::SeqCst);
        assert_eq!(c2.checkpoint(), Control::Abort);
        assert!(out2.wait_for("event=abort").contains("by=signal"));
        // The first console keeps answering after the abort.
        let _ = (&mut c, stop);
        send(&tx, "status\n");
        out.wait_for("event=status");
    }

    #[cfg(feature = "serial")]
    #[test]
    fn console_over_a_pty() {
        use serialport::{SerialPort, TTYPort};
        let (mut master, slave) = TTYPort::pair().unwrap();
        master.set_timeout(Duration::from_millis(20)).unwrap();
        // Opened by path, exactly as the rig opens its console tty.
        let (reader, slave) = open_tty(&slave.name().unwrap(), 115_200).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let mut c = Console::new(
            reader,
            slave,
            stop,
            ManualClock::new(),
            ConsoleConfig::default(),
        )
        .unwrap();
        let mut master_w = master.try_clone_native().unwrap();
        // Reads from the master until `needle` has arrived (bounded: 100 × 20 ms).
        let mut read_until = |needle: &str| {
            let mut got = Vec::new();
            let mut buf = [0u8; 256];
            for _ in 0..100 {
                match master.read(&mut buf) {
                    Ok(n) => got.extend_from_slice(&buf[..n]),
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                    Err(e) => panic!("{e}"),
                }
                if String::from_utf8_lossy(&got).contains(needle) {
                    break;
                }
            }
            String::from_utf8(got).unwrap()
        };
        let hello = read_until("\r\n");
        assert!(hello.starts_with("event=hello"), "{hello:?}");
        master_w.write_all(b"status\r").unwrap();
        let text = read_until("eta=-\r\n");
        assert_eq!(
            text,
            "event=status state=idle light=- exposure=- objective=- eta=-\r\n"
        );
        c.event(&Event::State(State::Homing));
        let text = read_until("\r\n");
        assert!(text.starts_with("event=state state=homing"), "{text:?}");
    }

    /// Issue 11 item 8: bytes typed into the tty before the session opened it (a stale
    /// `abort`, a fragment `rt`) never act.
    #[cfg(feature = "serial")]
    #[test]
    fn stale_input_waiting_in_the_tty_is_discarded_at_open() {
        use serialport::{SerialPort, TTYPort};
        let (mut master, slave) = TTYPort::pair().unwrap();
        master.set_timeout(Duration::from_millis(20)).unwrap();
        // The slave stays open (as a getty would hold it): input waits in its buffer.
        let mut raw = slave;
        raw.set_timeout(Duration::from_millis(20)).unwrap();
        master.write_all(b"abort\rrt\r").unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let (reader, writer) = open_tty(&raw.name().unwrap(), 115_200).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let mut c = Console::new(
            reader,
            writer,
            stop,
            ManualClock::new(),
            ConsoleConfig {
                autostart: true,
                crlf: true,
            },
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(c.checkpoint(), Control::Continue, "a stale abort acted");
        master.write_all(b"status\r").unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 256];
        for _ in 0..100 {
            if let Ok(n) = master.read(&mut buf) {
                got.extend_from_slice(&buf[..n]);
            }
            if String::from_utf8_lossy(&got).contains("event=status") {
                break;
            }
        }
        let text = String::from_utf8_lossy(&got);
        assert!(text.contains("event=status"), "{text}");
        assert!(!text.contains("command=abort"), "{text}");
        assert!(!text.contains("unknown command"), "{text}");
    }

    /// Issue 11 items 3 and 9: `state=failed` carries the reason; after `resume` at a
    /// checkpoint between positions no stale `state=fitting` is shown; the abort line says
    /// `state=aborted`.
    #[test]
    fn failed_has_its_reason_resume_after_fitting_and_abort_show_no_stale_state() {
        let (mut c, _tx, out, _, _) = console(ConsoleConfig {
            autostart: true,
            ..ConsoleConfig::default()
        });
        c.event(&Event::Failed(
            "position 3: move to 30: GRBL ALARM:1: hard limit",
        ));
        let l = out.wait_for("state=failed");
        assert!(
            l.ends_with("error=\"position 3: move to 30: GRBL ALARM:1: hard limit\""),
            "{l}"
        );

        let (c, tx, out, _, _) = console(ConsoleConfig {
            autostart: true,
            ..ConsoleConfig::default()
        });
        let (go_tx, go_rx) = mpsc::channel::<()>();
        let session = std::thread::spawn(move || {
            let mut c = c;
            c.event(&Event::State(State::Fitting));
            go_rx.recv().unwrap();
            // The checkpoint before the next move.
            let r = c.checkpoint();
            c.event(&Event::State(State::Moving));
            go_rx.recv().unwrap();
            let r2 = c.checkpoint();
            (r, r2)
        });
        out.wait_for("state=fitting");
        send(&tx, "pause\n");
        out.wait_for("ok command=pause");
        go_tx.send(()).unwrap();
        out.wait_for("state=paused");
        send(&tx, "resume\n");
        out.wait_for("state=moving");
        let l = out.lines();
        let p = l.iter().position(|l| l.contains("state=paused")).unwrap();
        assert!(
            !l[p..].iter().any(|l| l.contains("state=fitting")),
            "stale fitting after resume: {l:?}"
        );
        send(&tx, "abort\n");
        out.wait_for("ok command=abort");
        go_tx.send(()).unwrap();
        let (r, r2) = session.join().unwrap();
        assert_eq!((r, r2), (Control::Continue, Control::Abort));
        let a = out.wait_for("event=abort");
        assert!(a.starts_with("event=abort state=aborted"), "{a}");
    }
}
