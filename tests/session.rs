//! The rig's whole session (`spherefit_board::app::run_with`, what `spherefit-rig` runs) on
//! the example configs in `board/` as they are, with the device overrides a technician would
//! type (`--camera replay:DIR --arm grbl:PTY --out DIR`):
//!
//! * 7 positions × 5 exposures from a small `synth --scene stripes` recording, with the GRBL
//!   simulator on a pseudo-terminal, and with a step/dir stepper over test pins;
//! * `spherefit replay` of the recording the rig wrote gives the rig's `material.json` and
//!   `weights.exr`, byte for byte;
//! * a console transcript that passes through every state, `pause`/`resume` from the
//!   console, and `abort` mid-session followed by `--resume` to completion.
//!
//! Then the pipeline itself on the test kit's small ramp recording: replay, re-recording,
//! abort and resume, and a stop flag raised after a commit with the GRBL driver on the pty
//! peer and the console as observer.
//!
//! The test pins are plain state (not embedded-hal-mock expectation lists): a session makes
//! tens of thousands of steps, so the pins model the axis instead (step edges move a
//! position, DIR picks the sign, the home switch closes at a fixed position).

use std::convert::Infallible;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Instant;

use spherefit::fit::FitConfig;
use spherefit_board::app::{
    self, ConfigError, Console, ConsoleConfig, ConsoleIo, Hooks, OneLine, Report, RigArgs, RigError,
};
use spherefit_board::clock::StdClock;
use spherefit_board::device::{open_serial, Arm, GrblArm, StepperArm, DEFAULT_BAUD};
use spherefit_board::session::{
    Control, Event, NoJournal, Observer, Outcome, Pipeline, Plan, Quiet, ResponsePlan,
    MASK_SHADOW_COS,
};
use spherefit_board::storage::{
    imageio, read_manifest, replay, ErrorKind, Header, RecordingError, RecordingWriter,
};
use spherefit_host::synth::{render, write, Preset, Scene};
use spherefit_testkit::grbl_peer::{self, GrblPeer, PeerConfig};
use spherefit_testkit::recording::ramp;
use spherefit_testkit::transcript::{states, Keys, Transcript};

use crate::util;

/// Image size of the source recording: small enough that the 7 incremental fits stay
/// quick, large enough that the layout (target, balls, card) is found.
const W: u32 = 480;
const H: u32 = 360;

fn board_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../board")
        .join(name)
}

/// The synthetic stripes recording: 7 positions × 5 exposures, W×H.
fn source_recording(dir: &Path) -> Vec<f64> {
    let scene = Scene::preset(Preset::Stripes).with_size(W, H);
    let r = render(&scene, scene.seed);
    write(&scene, &r, dir).unwrap();
    let m = read_manifest(dir).unwrap();
    assert_eq!(m.positions.len(), 7);
    assert_eq!(m.header.exposures_s.len(), 5);
    m.positions.iter().map(|p| p.commanded).collect()
}

fn args(config: &str, src: &Path, arm: Option<&str>, out: &Path, resume: bool) -> RigArgs {
    RigArgs {
        config: board_file(config),
        camera: Some(format!("replay:{}", src.display())),
        arm: arm.map(|a| format!("grbl:{a}")),
        console: None,
        out: Some(out.to_path_buf()),
        resume,
        plan: None,
    }
}

fn homing_peer() -> GrblPeer {
    // rig-pi.toml has home = true: a controller with switches ($22=1, hard limits, travel
    // −200 … 0 after $H). Its positions reach +67.5: only the work origin keeps the arm off
    // the + switch (issue 11 item 11).
    GrblPeer::spawn(PeerConfig {
        rate_per_s: 2000.0,
        ..PeerConfig::with_switches()
    })
    .unwrap()
}

/// The fit's outputs that must come out bit-identical from the same frames.
const FIT_OUTPUTS: [&str; 3] = ["material.json", "weights.exr", "fit-history.json"];

/// Panics unless `a` and `b` hold the same [`FIT_OUTPUTS`], byte for byte.
#[track_caller]
fn assert_same_fit(a: &Path, b: &Path, what: &str) {
    for name in FIT_OUTPUTS {
        let (x, y) = (a.join(name), b.join(name));
        let read = |p: &Path| std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert!(
            read(&x) == read(&y),
            "{what}: {} and {} differ",
            x.display(),
            y.display()
        );
    }
}

/// `spherefit replay REC --out OUT`; returns OUT.
fn replay_outputs(rec: &Path, out: &Path) -> PathBuf {
    let o = Command::new(util::spherefit_bin())
        .arg("replay")
        .arg(rec)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "spherefit replay failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    out.to_path_buf()
}

fn console(autostart: bool) -> (ConsoleIo, mpsc::Sender<Vec<u8>>, Transcript) {
    let (keys, tx) = Keys::new();
    let out = Transcript::default();
    let io = ConsoleIo {
        input: Box::new(keys),
        output: Box::new(out.clone()),
        autostart,
    };
    (io, tx, out)
}

fn hooks(io: ConsoleIo) -> Hooks<'static> {
    Hooks {
        console: Some(io),
        ..Hooks::default()
    }
}

fn assert_outputs(out: &Path) {
    for f in [
        "material.json",
        "weights.exr",
        "lights.json",
        "hdr/light-06.exr",
    ] {
        assert!(out.join(f).is_file(), "missing {}", out.join(f).display());
    }
}

#[test]
fn session_grbl_pty_full_and_replay_gives_the_same_material() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    let positions = source_recording(&src);
    let sim = homing_peer();
    let out = tmp.path().join("rig");
    let (io, _keys, transcript) = console(true);
    let t0 = Instant::now();
    let report = app::run_with(
        &args("rig-pi.toml", &src, Some(sim.path()), &out, false),
        hooks(io),
    )
    .unwrap();
    let rig_s = t0.elapsed().as_secs_f64();
    let log = sim.shutdown();
    assert_eq!(report.outcome, Outcome::Completed, "{}", transcript.text());
    assert_eq!((report.committed, report.planned), (7, 7));
    assert_eq!(log.moves, positions);
    assert!(log.lines.iter().any(|l| l == "$H"), "{:?}", log.lines);
    // Every move is synced to the end of motion by a dwell (`G4 P0`).
    assert_eq!(log.lines.iter().filter(|l| *l == "G4 P0").count(), 7);
    let t = transcript.text();
    for state in [
        "homing",
        "moving",
        "capturing",
        "committing",
        "fitting",
        "done",
    ] {
        assert!(
            t.contains(&format!("event=state state={state}")),
            "no state={state} in\n{t}"
        );
    }
    assert!(
        t.contains("event=committed state=committing light=7/7"),
        "{t}"
    );
    assert!(t.contains(&format!("reported={:.3}", positions[6])), "{t}");
    let m = read_manifest(&out.join("recording")).unwrap();
    assert_eq!(m.positions.len(), 7);
    assert!(m.positions.iter().all(|p| p.frames.len() == 5));
    assert_outputs(&out);
    let t1 = Instant::now();
    let replayed = replay_outputs(&out.join("recording"), &tmp.path().join("replay"));
    println!(
        "grbl session: rig {rig_s:.1} s, spherefit replay {:.1} s",
        t1.elapsed().as_secs_f64()
    );
    assert_same_fit(
        &replayed,
        &out,
        "spherefit replay of the rig's recording against the rig",
    );
}

/// The stepper's axis as the test pins see it.
#[derive(Debug, Default)]
struct Axis {
    dir_high: bool,
    /// Physical position, microsteps (0 = where the arm was at power-up).
    steps: i64,
    pulses: u64,
    enabled_level: Option<bool>,
}
type Shared = Arc<Mutex<Axis>>;

struct StepPin(Shared);
struct DirPin(Shared);
struct EnablePin(Shared);
/// Closed at `switch_at` and beyond (toward negative when `negative`).
struct HomeSwitch {
    axis: Shared,
    switch_at: i64,
    negative: bool,
    active_low: bool,
}
/// Counts the time the driver would have spent waiting.
struct Delay(Arc<Mutex<u64>>);

impl embedded_hal::digital::ErrorType for StepPin {
    type Error = Infallible;
}
impl embedded_hal::digital::ErrorType for DirPin {
    type Error = Infallible;
}
impl embedded_hal::digital::ErrorType for EnablePin {
    type Error = Infallible;
}
impl embedded_hal::digital::ErrorType for HomeSwitch {
    type Error = Infallible;
}
impl embedded_hal::digital::OutputPin for StepPin {
    fn set_high(&mut self) -> Result<(), Infallible> {
        let mut a = self.0.lock().unwrap();
        a.steps += if a.dir_high { 1 } else { -1 };
        a.pulses += 1;
        Ok(())
    }
    fn set_low(&mut self) -> Result<(), Infallible> {
        Ok(())
    }
}
impl embedded_hal::digital::OutputPin for DirPin {
    fn set_high(&mut self) -> Result<(), Infallible> {
        self.0.lock().unwrap().dir_high = true;
        Ok(())
    }
    fn set_low(&mut self) -> Result<(), Infallible> {
        self.0.lock().unwrap().dir_high = false;
        Ok(())
    }
}
impl embedded_hal::digital::OutputPin for EnablePin {
    fn set_high(&mut self) -> Result<(), Infallible> {
        self.0.lock().unwrap().enabled_level = Some(true);
        Ok(())
    }
    fn set_low(&mut self) -> Result<(), Infallible> {
        self.0.lock().unwrap().enabled_level = Some(false);
        Ok(())
    }
}
impl embedded_hal::digital::InputPin for HomeSwitch {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        let s = self.axis.lock().unwrap().steps;
        let pressed = if self.negative {
            s <= self.switch_at
        } else {
            s >= self.switch_at
        };
        Ok(pressed != self.active_low)
    }
    fn is_low(&mut self) -> Result<bool, Infallible> {
        self.is_high().map(|h| !h)
    }
}
impl embedded_hal::delay::DelayNs for Delay {
    fn delay_ns(&mut self, ns: u32) {
        *self.0.lock().unwrap() += u64::from(ns);
    }
}

/// Issue 11 items 3, 4, 5: a homing that never finds the switch fails with its reason on the
/// console, leaves the driver disabled and no recording, and the next run is not refused.
#[test]
fn session_gpio_failed_homing_says_why_disables_the_driver_and_leaves_no_recording() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    source_recording(&src);
    let out = tmp.path().join("rig");
    let a = args("rig-gpio.toml", &src, None, &out, false);
    let cfg = app::load_config(&a).unwrap();
    let mut sc = cfg.arm.gpio.clone().unwrap().stepper_config();
    sc.home_travel = 2.0;
    let axis = Shared::default();
    let pins = |axis: &Shared, switch_at| {
        StepperArm::new(
            StepPin(axis.clone()),
            DirPin(axis.clone()),
            EnablePin(axis.clone()),
            HomeSwitch {
                axis: axis.clone(),
                switch_at,
                negative: sc.home_negative,
                active_low: sc.home_active_low,
            },
            Delay(Arc::new(Mutex::new(0))),
            sc,
        )
    };
    // The switch is far beyond the 2 units searched.
    let mut arm = pins(&axis, -100_000);
    let (io, _keys, transcript) = console(true);
    let e = app::run_with(
        &a,
        Hooks {
            arm: Some(&mut arm),
            console: Some(io),
            stop: None,
            ..Hooks::default()
        },
    )
    .unwrap_err();
    let t = transcript.text();
    assert!(e.to_string().contains("homing"), "{e}");
    assert!(
        t.contains("state=failed") && t.contains("error=\"homing the arm: home switch not found"),
        "the console says why: {t}"
    );
    assert_eq!(
        axis.lock().unwrap().enabled_level,
        Some(sc.enable_active_low),
        "driver disabled after the failed homing"
    );
    assert!(
        !out.join("recording/manifest.json").exists(),
        "no recording left"
    );
    // The next run is not refused (stopped at once by its stop flag: nothing to commit).
    let mut arm = pins(&Shared::default(), -10);
    let (io, _keys, transcript) = console(true);
    let report = app::run_with(
        &a,
        Hooks {
            arm: Some(&mut arm),
            console: Some(io),
            stop: Some(Arc::new(std::sync::atomic::AtomicBool::new(true))),
            ..Hooks::default()
        },
    )
    .unwrap_or_else(|e| panic!("refused: {e}\n{}", transcript.text()));
    assert_eq!(report.outcome, Outcome::Aborted { next: 0 });
}

#[test]
fn session_gpio_stepper_full_and_replay_gives_the_same_material() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    let positions = source_recording(&src);
    let out = tmp.path().join("rig");
    let a = args("rig-gpio.toml", &src, None, &out, false);
    let cfg = app::load_config(&a).unwrap();
    let gpio = cfg.arm.gpio.clone().expect("rig-gpio.toml has [arm.gpio]");
    let sc = gpio.stepper_config();
    // The switch 30 units from where the arm happens to be, on the homing side.
    let switch_at = if sc.home_negative { -1 } else { 1 } * (30.0 * sc.steps_per_unit) as i64;
    let axis = Shared::default();
    let waited = Arc::new(Mutex::new(0u64));
    let mut arm = StepperArm::new(
        StepPin(axis.clone()),
        DirPin(axis.clone()),
        EnablePin(axis.clone()),
        HomeSwitch {
            axis: axis.clone(),
            switch_at,
            negative: sc.home_negative,
            active_low: sc.home_active_low,
        },
        Delay(waited.clone()),
        sc,
    );
    // invert_dir = false in rig-gpio.toml: DIR high is toward positive positions, as the
    // test pins assume.
    assert!(!sc.invert_dir);
    let (io, _keys, transcript) = console(true);
    let t0 = Instant::now();
    let report = app::run_with(
        &a,
        Hooks {
            arm: Some(&mut arm),
            console: Some(io),
            stop: None,
            ..Hooks::default()
        },
    )
    .unwrap();
    let rig_s = t0.elapsed().as_secs_f64();
    assert_eq!(report.outcome, Outcome::Completed, "{}", transcript.text());
    assert_eq!((report.committed, report.planned), (7, 7));
    let m = read_manifest(&out.join("recording")).unwrap();
    // Reported positions are whole microsteps of the commanded ones.
    for (rec, &p) in m.positions.iter().zip(&positions) {
        let want = (p * sc.steps_per_unit).round() / sc.steps_per_unit;
        assert_eq!(rec.reported, want, "commanded {p}");
    }
    // The axis really is there: home (switch + pull-off, = home_position) plus the way to
    // the last position.
    let a = axis.lock().unwrap();
    let pulloff = (sc.pulloff * sc.steps_per_unit).round() as i64;
    let home_phys = if sc.home_negative {
        switch_at + pulloff
    } else {
        switch_at - pulloff
    };
    let last = (positions[6] * sc.steps_per_unit).round() as i64;
    let home = (sc.home_position * sc.steps_per_unit).round() as i64;
    assert_eq!(a.steps - home_phys, last - home, "pulses={}", a.pulses);
    // Issue 11 item 4: a completed session parks the arm: the driver is disabled (active
    // low: high), not left energised.
    assert_eq!(a.enabled_level, Some(sc.enable_active_low));
    assert_outputs(&out);
    let t1 = Instant::now();
    let replayed = replay_outputs(&out.join("recording"), &tmp.path().join("replay"));
    println!(
        "gpio session: rig {rig_s:.1} s ({} step pulses, {:.1} s of simulated motion), spherefit replay {:.1} s",
        a.pulses,
        *waited.lock().unwrap() as f64 * 1e-9,
        t1.elapsed().as_secs_f64()
    );
    assert_same_fit(&replayed, &out, "gpio session: replay against the rig");
}

#[test]
fn session_console_transcript_every_state_pause_abort_and_resume() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    source_recording(&src);
    let out = tmp.path().join("rig");

    // Run 1: wait for `start`, pause after the second commit, resume, abort after the
    // fourth commit.
    let sim = homing_peer();
    let (io, keys, transcript) = console(false);
    let a1 = args("rig-pi.toml", &src, Some(sim.path()), &out, false);
    let report = std::thread::scope(|s| {
        let run = s.spawn(|| app::run_with(&a1, hooks(io)));
        transcript.wait_for("event=waiting state=idle");
        keys.send(b"start\n".to_vec()).unwrap();
        transcript.wait_for("event=committed state=committing light=2/7");
        keys.send(b"pause\n".to_vec()).unwrap();
        transcript.wait_for("state=paused");
        keys.send(b"status\n".to_vec()).unwrap();
        transcript.wait_for("event=status state=paused");
        keys.send(b"bogus\n".to_vec()).unwrap();
        transcript.wait_for("error=");
        keys.send(b"resume\n".to_vec()).unwrap();
        transcript.wait_for("event=committed state=committing light=4/7");
        keys.send(b"abort\n".to_vec()).unwrap();
        run.join().unwrap()
    })
    .unwrap();
    let log = sim.shutdown();
    let t1 = transcript.text();
    println!("--- run 1 ---\n{t1}");
    let Report {
        outcome, committed, ..
    } = report;
    // Abort lands at the checkpoint after the command: during position 5's bracket or
    // before position 6's move (fit time decides which).
    let Outcome::Aborted { next } = outcome else {
        panic!("not aborted: {outcome:?}\n{t1}");
    };
    assert!((4..=5).contains(&next), "next={next}");
    assert_eq!(committed, next);
    assert_eq!(
        read_manifest(&out.join("recording"))
            .unwrap()
            .positions
            .len(),
        next
    );
    // The arm was stopped: feed hold then soft reset, the last realtime bytes sent.
    let rt = &log.realtime;
    let bang = rt.iter().rposition(|&b| b == b'!').expect("no feed hold");
    assert_eq!(rt.last(), Some(&0x18), "{rt:?}");
    assert!(bang < rt.len() - 1);
    assert!(
        t1.contains("event=abort") && t1.contains("by=console"),
        "{t1}"
    );
    assert!(!out.join("material.json").exists());

    // The states, line by line: homing, idle (then waiting for start), then per position
    // moving → capturing → committing → fitting, paused/resumed where `pause` hit, aborted.
    let s1 = states(&t1);
    assert_eq!(&s1[..2], ["homing", "idle"], "{s1:?}");
    let lines: Vec<&str> = t1.lines().collect();
    let waiting = lines
        .iter()
        .position(|l| l.starts_with("event=waiting state=idle"))
        .expect("no waiting line");
    assert!(
        lines[waiting - 1].starts_with("event=state state=idle"),
        "{t1}"
    );
    assert_eq!(lines[waiting + 1], "ok command=start", "{t1}");
    let p = s1.iter().position(|s| s == "paused").expect("no paused");
    // After the pause the state line restores where it was (the checkpoint is inside
    // moving or capturing), and the session goes on.
    assert!(
        ["moving", "capturing", "fitting"].contains(&s1[p + 1].as_str()),
        "{s1:?}"
    );
    assert_eq!(s1.last().map(String::as_str), Some("aborted"), "{s1:?}");
    for k in 0..2 {
        let from = 2 + 4 * k;
        assert_eq!(
            &s1[from..from + 4],
            ["moving", "capturing", "committing", "fitting"],
            "position {k}: {s1:?}"
        );
    }

    // Run 2: --resume on a fresh controller completes the session.
    let sim = homing_peer();
    let (io, _keys, transcript) = console(true);
    let report = app::run_with(
        &args("rig-pi.toml", &src, Some(sim.path()), &out, true),
        hooks(io),
    )
    .unwrap();
    let log = sim.shutdown();
    let t2 = transcript.text();
    println!("--- run 2 (--resume) ---\n{t2}");
    assert_eq!(report.outcome, Outcome::Completed, "{t2}");
    assert_eq!((report.resumed_from, report.committed), (next, 7));
    // Only the uncommitted positions were moved to.
    assert_eq!(log.moves.len(), 7 - next);
    let m = read_manifest(&out.join("recording")).unwrap();
    assert_eq!(m.positions.len(), 7);
    assert!(m.positions.iter().all(|p| p.frames.len() == 5));
    assert_outputs(&out);
    let s2 = states(&t2);
    assert_eq!(&s2[..3], ["homing", "idle", "moving"], "{s2:?}");
    assert_eq!(s2.last().map(String::as_str), Some("done"), "{s2:?}");
    let every: Vec<&str> = s1.iter().chain(&s2).map(String::as_str).collect();
    for st in [
        "idle",
        "homing",
        "moving",
        "capturing",
        "committing",
        "fitting",
        "paused",
        "aborted",
        "done",
    ] {
        assert!(every.contains(&st), "no state={st}");
    }

    // Deterministic pipeline: the resumed session's material equals an uninterrupted run's
    // (`spherefit replay` of the source recording, which the GRBL test shows equals the
    // rig's own).
    let whole = replay_outputs(&src, &tmp.path().join("whole"));
    assert_same_fit(&out, &whole, "resumed session against an uninterrupted run");
}

#[test]
fn session_example_configs_parse_and_take_the_overrides() {
    for name in ["rig-pi.toml", "rig-gpio.toml"] {
        let a = RigArgs {
            config: board_file(name),
            camera: Some("replay:/some/recording".into()),
            arm: Some("grbl:/dev/pts/7".into()),
            console: Some("/dev/ttyS9".into()),
            out: Some("/tmp/x".into()),
            resume: false,
            plan: None,
        };
        let cfg = app::load_config(&a).unwrap();
        assert_eq!(
            cfg.camera.replay.as_deref(),
            Some(Path::new("/some/recording"))
        );
        assert_eq!(cfg.camera.device, None);
        assert_eq!(cfg.arm.grbl.as_deref(), Some("/dev/pts/7"));
        assert!(
            cfg.arm.gpio.is_none(),
            "{name}: --arm grbl: drops [arm.gpio]"
        );
        assert_eq!(
            cfg.console.as_ref().map(|c| c.tty.as_str()),
            Some("/dev/ttyS9")
        );
        assert_eq!(cfg.session.out, Path::new("/tmp/x"));
        assert_eq!(cfg.session.positions.len(), 7);
        assert_eq!(cfg.session.exposures_s.len(), 4);
        // As they are, without overrides.
        let plain = RigArgs {
            config: board_file(name),
            camera: None,
            arm: None,
            console: None,
            out: None,
            resume: false,
            plan: None,
        };
        app::load_config(&plain).unwrap();
    }
}

#[test]
fn session_errors_name_the_device_or_file() {
    let tmp = tempfile::tempdir().unwrap();
    let missing = tmp.path().join("nope");
    let mut a = args(
        "rig-pi.toml",
        &missing,
        Some("/dev/null"),
        tmp.path(),
        false,
    );
    // Each failure is a variant the caller can act on; printed with its causes on one line
    // (as spherefit-rig prints it), it names the device, file or field.
    let e = app::run(&a).unwrap_err();
    let line = OneLine(&e).to_string();
    let RigError::Device { device, source } = &e else {
        panic!("not a device error: {e:?}");
    };
    assert_eq!(device, "replay camera");
    let rec = source
        .downcast_ref::<RecordingError>()
        .expect("a recording error");
    assert_eq!(rec.kind(), ErrorKind::Io, "{line}");
    assert!(
        line.contains("replay camera") && line.contains("nope"),
        "{line}"
    );
    a.config = tmp.path().join("absent.toml");
    let e = app::run(&a).unwrap_err();
    assert!(
        matches!(e, RigError::Config(ConfigError::Io { .. })),
        "{e:?}"
    );
    assert!(e.to_string().contains("absent.toml"), "{e}");
    let src = tmp.path().join("src");
    source_recording(&src);
    // A bad arm port names the port.
    let a = args(
        "rig-pi.toml",
        &src,
        Some("/dev/nonexistent-tty"),
        &tmp.path().join("o"),
        false,
    );
    let e = app::run(&a).unwrap_err();
    assert!(
        matches!(&e, RigError::Device { device, .. } if device == "arm"),
        "{e:?}"
    );
    let line = OneLine(&e).to_string();
    assert!(line.contains("/dev/nonexistent-tty"), "{line}");
    // Over an existing recording, a new run is refused (and names it).
    let out = tmp.path().join("twice");
    std::fs::create_dir_all(out.join("recording")).unwrap();
    std::fs::copy(
        src.join("manifest.json"),
        out.join("recording/manifest.json"),
    )
    .unwrap();
    let a = args(
        "rig-pi.toml",
        &src,
        Some("/dev/nonexistent-tty"),
        &out,
        false,
    );
    let e = app::run(&a).unwrap_err();
    assert!(matches!(e, RigError::RecordingExists { .. }), "{e:?}");
    assert!(e.to_string().contains("--resume"), "{e}");
}

/// `--resume` continues a recording only on the camera, bracket and positions it was made
/// with: an interrupted 2-position recording of a 3-position plan is refused, with the
/// reason, by a plan with another image size, another bracket, another position 1, or
/// fewer positions than it holds; the refused recording is left as it was.
#[test]
fn session_resume_refuses_another_camera_bracket_or_positions() {
    use spherefit_board::app::Mismatch;
    let tmp = tempfile::tempdir().unwrap();
    let scene = |w: u32, exposures: usize, deg: Vec<f64>| {
        let mut s = Scene::preset(Preset::Stripes).with_size(w, w * 3 / 4);
        s.exposures.count = exposures;
        s.light.commanded_deg = Some(deg);
        s
    };
    let mut plan = Scene::preset(Preset::Stripes);
    plan.set_light_count(3);
    let deg = plan.commanded_deg();
    let record = |s: &Scene, dir: &Path| write(s, &render(s, 1), dir).unwrap();
    // The interrupted session: the plan's first two positions committed.
    let out = tmp.path().join("rig");
    record(&scene(96, 3, deg[..2].to_vec()), &out.join("recording"));
    let manifest = std::fs::read(out.join("recording/manifest.json")).unwrap();
    let moved = vec![deg[0], deg[1] + 5.0, deg[2]];
    let cases: [(&str, Scene, Mismatch); 4] = [
        (
            "camera",
            scene(128, 3, deg.clone()),
            Mismatch::CameraOrBracket,
        ),
        (
            "bracket",
            scene(96, 2, deg.clone()),
            Mismatch::CameraOrBracket,
        ),
        (
            "positions",
            scene(96, 3, moved.clone()),
            Mismatch::Position {
                k: 1,
                recorded: deg[1],
                planned: moved[1],
            },
        ),
        (
            "fewer",
            scene(96, 3, deg[..1].to_vec()),
            Mismatch::TooManyPositions {
                recorded: 2,
                planned: 1,
            },
        ),
    ];
    for (what, plan, want) in cases {
        let src = tmp.path().join(what);
        record(&plan, &src);
        let (_, mut arm, _) = replay::open(&src).unwrap();
        let (io, _keys, _transcript) = console(true);
        let e = app::run_with(
            &args("rig-pi.toml", &src, None, &out, true),
            Hooks {
                arm: Some(&mut arm),
                console: Some(io),
                stop: None,
                wrap_camera: None,
            },
        )
        .unwrap_err();
        let line = OneLine(&e).to_string();
        match &e {
            RigError::NotResumable { dir, why } => {
                assert_eq!(why, &want, "{what}: {line}");
                assert_eq!(dir, &out.join("recording"), "{what}");
            }
            other => panic!("{what}: not a NotResumable: {other:?}"),
        }
        assert!(
            line.starts_with("--resume:") && line.contains("rig/recording"),
            "{what}: {line}"
        );
        assert_eq!(
            std::fs::read(out.join("recording/manifest.json")).unwrap(),
            manifest,
            "{what}: the refused recording changed"
        );
        assert!(!out.join("material.json").exists(), "{what}");
    }
}

#[test]
fn session_sigterm_stops_the_arm_and_keeps_the_committed_positions() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    source_recording(&src);
    let out = tmp.path().join("rig");
    let sim = homing_peer();
    let (io, _keys, transcript) = console(true);
    let a = args("rig-pi.toml", &src, Some(sim.path()), &out, false);
    // The binary's handler, installed in this test process: SIGTERM only raises the flag.
    let stop = Arc::new(AtomicBool::new(false));
    app::register_sigterm(&stop).unwrap();
    let report = std::thread::scope(|s| {
        let run = s.spawn(|| {
            app::run_with(
                &a,
                Hooks {
                    arm: None,
                    console: Some(io),
                    stop: Some(stop.clone()),
                    wrap_camera: None,
                },
            )
        });
        transcript.wait_for("event=committed state=committing light=2/7");
        signal_hook::low_level::raise(signal_hook::consts::SIGTERM).unwrap();
        run.join().unwrap()
    })
    .unwrap();
    let log = sim.shutdown();
    let t = transcript.text();
    let Outcome::Aborted { next } = report.outcome else {
        panic!("not aborted: {:?}\n{t}", report.outcome);
    };
    // The flag is seen at the checkpoint before position 3's move or inside its bracket.
    assert!((2..=3).contains(&next), "next={next}\n{t}");
    assert_eq!(report.committed, next);
    assert!(t.contains("event=abort") && t.contains("by=signal"), "{t}");
    assert_eq!(states(&t).last().map(String::as_str), Some("aborted"));
    let rt = &log.realtime;
    let bang = rt.iter().rposition(|&b| b == b'!').expect("no feed hold");
    assert_eq!(rt.last(), Some(&0x18), "{rt:?}");
    assert!(bang < rt.len() - 1);
    let rec = out.join("recording");
    assert_eq!(read_manifest(&rec).unwrap().positions.len(), next);
    // The position in flight left no frames behind.
    assert!(!rec.join(format!("frames/light-{next:02}")).exists());
}

// The pipeline itself, on the ramp recording of the test kit (16×4, linear 16-bit, three
// exposures): replay, re-recording, abort and resume; then with the GRBL driver on the pty
// peer and the console as observer.

/// Relative tolerance of a linear merge of unclipped 16-bit codes: quantisation of the
/// brightest exposure that is still under the shoulder.
const TOL_LINEAR_MERGE: f32 = 2e-3;

fn ramp_plan(dir: &Path) -> (Header, Plan) {
    let m = read_manifest(dir).unwrap();
    let (positions, exposures_s) = replay::plan_of(&m);
    (
        m.header.clone(),
        Plan {
            positions,
            adaptive: None,
            exposures_s,
            response: ResponsePlan::Linear,
            fit: FitConfig::default(),
        },
    )
}

#[test]
fn session_pipeline_replay_merges_each_position_and_rerecording_is_lossless() {
    let rec = tempfile::tempdir().unwrap();
    let truth = ramp(rec.path(), 3);
    let out = tempfile::tempdir().unwrap();
    let (header, plan) = ramp_plan(rec.path());
    let (mut cam, mut arm, _) = replay::open(rec.path()).unwrap();
    let mut p = Pipeline::new(header.clone(), plan.clone(), out.path()).unwrap();
    p.home(&mut arm, &mut Quiet).unwrap();
    let outcome = p
        .run(&mut cam, &mut arm, &mut NoJournal, &mut Quiet)
        .unwrap();
    // A ramp shows no sphere: every position merged, no material (issue 11 item 7).
    assert_eq!(outcome, Outcome::NoMaterial);
    assert_eq!(p.processed(), 3);
    // Linear response in full-scale units: radiance = code / max / t.
    for (k, frame) in p.frames().iter().enumerate() {
        // No layout was ever found: every frame is kept whole (nothing says what to keep).
        let img = frame
            .as_whole()
            .expect("without a layout the frames are kept whole");
        for (i, px) in img.rgb.iter().enumerate() {
            let want = truth[k][i] / 65535.0;
            let rel = (px[0] - want).abs() / want;
            assert!(
                img.valid[i] && rel < TOL_LINEAR_MERGE,
                "k={k} i={i} rel={rel}"
            );
        }
        let on_disk =
            imageio::read_hdr_exr(&out.path().join(format!("hdr/light-{k:02}.exr"))).unwrap();
        assert_eq!(&on_disk, img);
    }
    // The rig's path: the same pipeline, a recording journal, into rec2.
    let rec2 = tempfile::tempdir().unwrap();
    let out2 = tempfile::tempdir().unwrap();
    let (mut cam, mut arm, _) = replay::open(rec.path()).unwrap();
    let mut writer = RecordingWriter::create(rec2.path(), header.clone()).unwrap();
    let mut p2 = Pipeline::new(header.clone(), plan.clone(), out2.path()).unwrap();
    p2.home(&mut arm, &mut Quiet).unwrap();
    p2.run(&mut cam, &mut arm, &mut writer, &mut Quiet).unwrap();
    drop(writer);
    assert_eq!(p2.frames(), p.frames());
    // Lossless: rec2 holds the same positions and frames, byte for byte ...
    let (m1, m2) = (
        read_manifest(rec.path()).unwrap(),
        read_manifest(rec2.path()).unwrap(),
    );
    assert_eq!(m2.header, m1.header);
    assert_eq!(m2.positions.len(), 3);
    let mut frames = 0;
    for (a, b) in m1.positions.iter().zip(&m2.positions) {
        assert_eq!((a.commanded, a.frames.len()), (b.commanded, b.frames.len()));
        for (fa, fb) in a.frames.iter().zip(&b.frames) {
            assert_eq!(fa.exposure_requested_s, fb.exposure_requested_s);
            let (x, y) = (rec.path().join(&fa.file), rec2.path().join(&fb.file));
            assert!(
                std::fs::read(&x).unwrap() == std::fs::read(&y).unwrap(),
                "{} and {} differ",
                x.display(),
                y.display()
            );
            frames += 1;
        }
    }
    assert_eq!(frames, 9);
    // ... and replaying rec2 (not rec) gives the same HDR images, in memory and on disk.
    let out3 = tempfile::tempdir().unwrap();
    let (mut cam, mut arm, _) = replay::open(rec2.path()).unwrap();
    let mut p3 = Pipeline::new(header, plan, out3.path()).unwrap();
    p3.home(&mut arm, &mut Quiet).unwrap();
    let outcome = p3
        .run(&mut cam, &mut arm, &mut NoJournal, &mut Quiet)
        .unwrap();
    // A ramp shows no sphere: every position merged, no material (issue 11 item 7).
    assert_eq!(outcome, Outcome::NoMaterial);
    assert_eq!(p3.frames(), p.frames());
    for k in 0..3 {
        let name = format!("hdr/light-{k:02}.exr");
        assert!(
            std::fs::read(out.path().join(&name)).unwrap()
                == std::fs::read(out3.path().join(&name)).unwrap(),
            "{name}: replay of the re-recording differs"
        );
    }
}

/// Issue 12 item 1: once the layout is found the pipeline keeps, per light, only the regions
/// the layout reads (target, balls, card, grown by the margin), never the whole frame; and
/// those parts read exactly as the whole frame (on disk, `hdr/light-NN.exr`) does: the same
/// pixels, the same recalibrated light, the same masks, on the final layout.
#[test]
fn session_pipeline_keeps_per_light_only_the_regions_the_layout_reads() {
    use spherefit::image::HdrPixels;
    let rec = tempfile::tempdir().unwrap();
    source_recording(rec.path());
    let m = read_manifest(rec.path()).unwrap();
    let (positions, exposures_s) = replay::plan_of(&m);
    let plan = Plan {
        positions,
        adaptive: None,
        exposures_s,
        response: ResponsePlan::default_for(m.header.camera.bit_depth),
        fit: FitConfig {
            materials: 2,
            select: None,
            ..FitConfig::default()
        },
    };
    let out = tempfile::tempdir().unwrap();
    let (mut cam, mut arm, _) = replay::open(rec.path()).unwrap();
    let mut p = Pipeline::new(m.header.clone(), plan, out.path()).unwrap();
    p.home(&mut arm, &mut Quiet).unwrap();
    let outcome = p
        .run(&mut cam, &mut arm, &mut NoJournal, &mut Quiet)
        .unwrap();
    assert_eq!(outcome, Outcome::Completed);
    let layout = p.layout().expect("the stripes scene has a layout").clone();
    let (fitter, pixels) = p.fitter().unwrap();
    assert_eq!(p.frames().len(), 7);
    let whole_bytes = (W * H) as usize * 13;
    for (k, frame) in p.frames().iter().enumerate() {
        assert!(frame.as_whole().is_none(), "light {k} kept whole");
        // The regions of this scene (target r ≈ 71 px, balls ≈ 36 px) are well under half
        // the frame; a frame kept whole by mistake is 13 B per pixel.
        assert!(
            frame.bytes() < whole_bytes / 2,
            "light {k}: {} B kept of a {whole_bytes} B frame",
            frame.bytes()
        );
        let path = out.path().join(format!("hdr/light-{k:02}.exr"));
        let disk = imageio::read_hdr_exr(&path).unwrap();
        // The fit's samples, the calibrated light and the masks, from the parts and from
        // the whole frame, on the final layout.
        let (obs, valid) = frame.samples(pixels).expect("the target is kept");
        assert_eq!(fitter.observations(k).0, &obs[..], "light {k} samples");
        for (i, &px) in pixels.iter().enumerate() {
            assert_eq!(valid[i], disk.valid[px as usize], "light {k} pixel {px}");
            assert_eq!(obs[i], disk.rgb[px as usize], "light {k} pixel {px}");
        }
        assert_eq!(layout.light(frame), layout.light(&disk), "light {k}");
        assert_eq!(layout.light(frame).unwrap(), p.lights()[k], "light {k}");
        let source = p.lights()[k].source();
        let masks = |img: &dyn HdrPixels| {
            spherefit::geometry::masks(
                img,
                &layout.camera,
                &layout.target,
                &source,
                MASK_SHADOW_COS,
                0.0,
            )
        };
        assert_eq!(masks(frame), masks(&disk), "light {k} masks");
    }
}

/// Aborts at the checkpoint after `0` more continues.
struct AbortAfter(usize);
impl Observer for AbortAfter {
    fn event(&mut self, _: &Event<'_>) {}
    fn checkpoint(&mut self) -> Control {
        if self.0 == 0 {
            Control::Abort
        } else {
            self.0 -= 1;
            Control::Continue
        }
    }
}

#[test]
fn session_pipeline_abort_discards_the_position_in_flight_and_resume_completes() {
    let rec = tempfile::tempdir().unwrap();
    ramp(rec.path(), 3);
    let (header, plan) = ramp_plan(rec.path());
    let rig = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let (mut cam, mut arm, _) = replay::open(rec.path()).unwrap();
    let mut writer = RecordingWriter::create(rig.path(), header.clone()).unwrap();
    let mut p = Pipeline::new(header.clone(), plan.clone(), out.path()).unwrap();
    p.home(&mut arm, &mut Quiet).unwrap();
    // Checkpoints: one before each move and each exposure (4 per position): abort in
    // the middle of the second position's bracket.
    let outcome = p
        .run(&mut cam, &mut arm, &mut writer, &mut AbortAfter(6))
        .unwrap();
    assert_eq!(outcome, Outcome::Aborted { next: 1 });
    assert_eq!(read_manifest(rig.path()).unwrap().positions.len(), 1);
    assert!(!rig.path().join("frames/light-01").exists());
    drop(writer);

    // --resume: a fresh pipeline replays the committed prefix from the rig's own
    // recording, then continues on the live devices into the reopened recording.
    let out2 = tempfile::tempdir().unwrap();
    let mut writer = RecordingWriter::resume(rig.path()).unwrap();
    let committed = writer.manifest().positions.len();
    let (mut pcam, mut parm, _) = replay::open(rig.path()).unwrap();
    let mut p2 = Pipeline::new(header.clone(), plan.clone(), out2.path()).unwrap();
    p2.home(&mut parm, &mut Quiet).unwrap();
    p2.run_to(committed, &mut pcam, &mut parm, &mut NoJournal, &mut Quiet)
        .unwrap();
    // The live devices: a fresh camera, told by the pipeline to begin at position 1; the
    // arm (replay: it reports the recorded positions in order) still where the abort left
    // it, after its first move.
    let (mut cam, mut arm, _) = replay::open(rec.path()).unwrap();
    arm.move_to(plan.positions[0]).unwrap();
    p2.home(&mut arm, &mut Quiet).unwrap();
    let outcome = p2.run(&mut cam, &mut arm, &mut writer, &mut Quiet).unwrap();
    assert_eq!(
        outcome,
        Outcome::NoMaterial,
        "a ramp: no sphere, no material"
    );
    assert_eq!(read_manifest(rig.path()).unwrap().positions.len(), 3);

    // Same result as an uninterrupted run.
    let out3 = tempfile::tempdir().unwrap();
    let (mut cam, mut arm, _) = replay::open(rec.path()).unwrap();
    let mut p3 = Pipeline::new(header, plan, out3.path()).unwrap();
    p3.home(&mut arm, &mut Quiet).unwrap();
    p3.run(&mut cam, &mut arm, &mut NoJournal, &mut Quiet)
        .unwrap();
    assert_eq!(p2.frames(), p3.frames());
}

/// Raises the stop flag (as the SIGTERM handler would) once `after` positions committed.
struct SignalAfter<O> {
    inner: O,
    after: usize,
    stop: Arc<AtomicBool>,
}
impl<O: Observer> Observer for SignalAfter<O> {
    fn event(&mut self, e: &Event<'_>) {
        if let Event::Committed { k, .. } = e {
            if k + 1 == self.after {
                self.stop.store(true, Ordering::SeqCst);
            }
        }
        self.inner.event(e);
    }
    fn checkpoint(&mut self) -> Control {
        self.inner.checkpoint()
    }
}

#[test]
fn session_pipeline_stop_flag_after_a_commit_stops_the_grbl_arm_before_the_next_move() {
    let rec = tempfile::tempdir().unwrap();
    ramp(rec.path(), 3);
    let (header, plan) = ramp_plan(rec.path());
    // A replay camera with a live arm, as `spherefit-rig --camera replay:DIR` runs: the
    // camera is told each position, the arm is the GRBL driver on the pty peer.
    let (mut cam, _, _) = replay::open(rec.path()).unwrap();
    let sim = GrblPeer::spawn(PeerConfig::default()).unwrap();
    let port = open_serial(sim.path(), DEFAULT_BAUD).unwrap();
    let mut arm = GrblArm::open(port, StdClock::new(), grbl_peer::arm_config()).unwrap();
    let (keys, _typing) = Keys::new();
    let out = Transcript::default();
    let stop = Arc::new(AtomicBool::new(false));
    let console = Console::new(
        keys,
        out.clone(),
        stop.clone(),
        StdClock::new(),
        ConsoleConfig {
            autostart: true,
            crlf: false,
        },
    )
    .unwrap();
    let mut observer = SignalAfter {
        inner: console,
        after: 2,
        stop,
    };
    let rec2 = tempfile::tempdir().unwrap();
    let outdir = tempfile::tempdir().unwrap();
    let mut writer = RecordingWriter::create(rec2.path(), header.clone()).unwrap();
    let mut p = Pipeline::new(header, plan.clone(), outdir.path()).unwrap();
    p.home(&mut arm, &mut observer).unwrap();
    let outcome = p
        .run(&mut cam, &mut arm, &mut writer, &mut observer)
        .unwrap();
    drop(writer);
    let log = sim.shutdown();
    let t = out.text();
    // The flag was raised at the second commit: the next checkpoint (before the third
    // move) stops the session.
    assert_eq!(outcome, Outcome::Aborted { next: 2 }, "{t}");
    assert_eq!(read_manifest(rec2.path()).unwrap().positions.len(), 2);
    assert!(t.contains("event=abort") && t.contains("by=signal"), "{t}");
    assert!(t.contains("event=state state=aborted"), "{t}");
    assert_eq!(&states(&t)[..2], ["homing", "moving"], "{t}");
    // stop(): feed hold, then soft reset, after the bring-up reset; no third move.
    let rt = &log.realtime;
    let bang = rt.iter().rposition(|&b| b == b'!').expect("no feed hold");
    assert_eq!(rt.last(), Some(&0x18), "{rt:?}");
    assert!(bang < rt.len() - 1);
    assert_eq!(log.resets, 2);
    assert_eq!(log.moves, plan.positions[..2].to_vec());
}
