//! `spherefit-rig`: the appliance's whole run, as a library function the binary and the tests
//! share.
//!
//! [`run`] loads the TOML config (`--config FILE`), applies the command-line device
//! overrides, opens the camera (V4L2, `replay:DIR` or the virtual rig's `synth:SCENE`), the
//! arm (GRBL over serial, the GPIO stepper or the virtual arm) and the console (the configured tty, or stdin/stdout with autostart when there is
//! none), then runs the one session [`Pipeline`] with a [`RecordingWriter`] journal into
//! `OUT/recording` and the results into `OUT`.
//!
//! Guarantees:
//! * Every failure is a [`RigError`], one variant per decision, that names the device, file
//!   or field (printed with its causes on one line by [`super::OneLine`]); nothing here
//!   panics on bad input.
//! * A new run refuses an existing `OUT/recording`; `--resume` reopens it, replays its
//!   committed positions through the pipeline (the recording's replay devices, no journal),
//!   then continues on the live devices from the first uncommitted position. Resumed and uninterrupted runs feed the
//!   pipeline the same frames in the same order.
//! * SIGTERM (the binary registers [`register_sigterm`]) and the console's `abort` take effect
//!   at the session's next checkpoint: the arm is stopped, the position in flight discarded,
//!   every committed position stays in the recording, and [`run`] returns
//!   `Outcome::Aborted`.
//! * Homing is the pipeline's first step ([`Pipeline::home`]), before `start` is awaited.
//! * systemd: `READY=1` once the arm is homed, `WATCHDOG=1` from the session's own progress
//!   ([`Watchdog`]), `STOPPING=1` at the end; all no-ops without `NOTIFY_SOCKET`.
//! * With a replay camera the plan (positions, bracket) and the header are the recording's
//!   (a replay camera can only serve what it holds); the live arm still makes every move.
//!   After the devices are opened nothing here asks which camera it has: the pipeline tells
//!   the camera each position it begins.
//!
//! Units: arm positions in the config's `arm.units`, exposures in seconds, settle time in ms.

use std::fmt;
use std::io::{Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use super::config::{ArmSource, CameraSource, Config, Overrides};
use super::console::{Console, ConsoleConfig};
use super::error::{Mismatch, OneLine, RigError};
use super::notify::{Notifier, Watchdog};
use crate::clock::StdClock;
use crate::device::{Arm, Camera, LightTrack, Settle};
use crate::session::{
    check_bracket, Control, Event, NoJournal, Observer, Outcome, Pipeline, Plan, Quiet,
    ResponsePlan, SessionError, State,
};
use crate::storage::replay::{self, ReplayCamera};
use crate::storage::{is_empty_recording, read_manifest, Header, RecordingWriter, MANIFEST};

/// The recording's directory under the output directory.
pub const RECORDING_DIR: &str = "recording";

/// `spherefit-rig` command line.
#[derive(Debug, Clone, PartialEq, Eq, clap::Parser)]
#[command(
    name = "spherefit-rig",
    version,
    about = "The spherefit capture appliance: moves the light arm through the configured \
             positions, takes an exposure bracket at each, records every frame to \
             OUT/recording and fits the materials as it goes (results in OUT).",
    after_help = "Status lines (key=value) and the commands status/start/pause/resume/abort/help \
                  go over the configured console tty, or stdout/stdin when the config has none \
                  (then the session starts at once). SIGTERM or `abort` stops the arm and keeps \
                  every committed position; run again with --resume to finish the session."
)]
pub struct RigArgs {
    /// The TOML config (see board/rig-pi.toml, board/rig-gpio.toml, board/rig-virtual.toml).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// Camera override: a V4L2 device (/dev/videoN), replay:DIR (a recording) or
    /// synth:stripes|synth:marble|synth:FILE.toml (the virtual rig's synthetic scene; needs
    /// --arm virtual).
    #[arg(long, value_name = "/dev/videoN|replay:DIR|synth:SCENE")]
    pub camera: Option<String>,
    /// Arm override: a GRBL controller on a serial port, grbl:TTY, or the simulated arm,
    /// virtual.
    #[arg(long, value_name = "grbl:TTY|virtual")]
    pub arm: Option<String>,
    /// Console override: the tty for status lines and commands.
    #[arg(long, value_name = "TTY")]
    pub console: Option<String>,
    /// Output directory override (recording in OUT/recording, results in OUT).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Plan override: fixed (the config's positions) or adaptive (the positions open the
    /// session, then each next one is chosen by the fit's predicted uncertainty among the
    /// config's candidates, until every rho and beta has relative sigma <= target_rel_sigma
    /// or max_positions; board/README.md, "Adaptive capture").
    #[arg(long, value_name = "fixed|adaptive", value_parser = parse_plan)]
    pub plan: Option<crate::app::config::PlanKind>,
    /// Continue the interrupted recording in OUT/recording from its last committed position.
    #[arg(long)]
    pub resume: bool,
}

fn parse_plan(s: &str) -> Result<crate::app::config::PlanKind, String> {
    use crate::app::config::PlanKind;
    match s {
        "fixed" => Ok(PlanKind::Fixed),
        "adaptive" => Ok(PlanKind::Adaptive),
        _ => Err(format!("{s:?}: fixed or adaptive")),
    }
}

impl RigArgs {
    /// The device overrides for [`Config::apply_overrides`].
    pub fn overrides(&self) -> Overrides {
        Overrides {
            camera: self.camera.clone(),
            arm: self.arm.clone(),
            console: self.console.clone(),
            out: self.out.clone(),
            plan: self.plan,
        }
    }
}

/// Console streams supplied by the caller instead of the configured tty (tests).
pub struct ConsoleIo {
    /// Commands in.
    pub input: Box<dyn Read + Send>,
    /// Status lines out.
    pub output: Box<dyn Write + Send>,
    /// Start without `start`.
    pub autostart: bool,
}

impl fmt::Debug for ConsoleIo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ConsoleIo")
            .field("autostart", &self.autostart)
            .finish_non_exhaustive()
    }
}

/// What the caller plugs in instead of what the config names. `Hooks::default()` opens
/// everything from the config.
#[derive(Default)]
pub struct Hooks<'a> {
    /// An arm to use instead of the configured one (e.g. a stepper over mock pins).
    pub arm: Option<&'a mut dyn Arm>,
    /// Console streams instead of the configured tty / stdin-stdout.
    pub console: Option<ConsoleIo>,
    /// The stop flag (SIGTERM); a fresh one if `None`.
    pub stop: Option<Arc<AtomicBool>>,
    /// Wraps the camera the config opens (a tracer, a fault injector: middleware, as
    /// smoltcp's `phy` wrappers); `None` uses it as it is.
    pub wrap_camera: Option<CameraWrapper<'a>>,
}

/// What [`Hooks::wrap_camera`] holds: the opened camera in, the one the session uses out.
pub type CameraWrapper<'a> = Box<dyn FnOnce(Box<dyn Camera>) -> Box<dyn Camera> + 'a>;

impl fmt::Debug for Hooks<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Hooks")
            .field("arm", &self.arm.is_some())
            .field("console", &self.console)
            .field("wrap_camera", &self.wrap_camera.is_some())
            .finish_non_exhaustive()
    }
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Report {
    /// Completed, or aborted with the first uncommitted position.
    pub outcome: Outcome,
    /// Positions in the recording now.
    pub committed: usize,
    /// Positions planned.
    pub planned: usize,
    /// Positions replayed from the recording before going live (`--resume`).
    pub resumed_from: usize,
    /// The recording directory.
    pub recording: PathBuf,
    /// The output directory.
    pub out: PathBuf,
}

/// Registers SIGTERM and SIGINT to raise `stop` (the console turns it into an abort at the
/// next checkpoint).
pub fn register_sigterm(stop: &Arc<AtomicBool>) -> Result<(), RigError> {
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, stop.clone()).map_err(|source| RigError::Signal {
            signal: sig,
            source,
        })?;
    }
    Ok(())
}

/// Runs the rig as `spherefit-rig` does: devices and console from the config.
pub fn run(args: &RigArgs) -> Result<Report, RigError> {
    run_with(args, Hooks::default())
}

/// Loads and overrides the config as `spherefit-rig` does.
pub fn load_config(args: &RigArgs) -> Result<Config, RigError> {
    let mut cfg = Config::load(&args.config)?;
    cfg.apply_overrides(&args.overrides())?;
    Ok(cfg)
}

/// [`run`] with some devices plugged in by the caller.
pub fn run_with(args: &RigArgs, hooks: Hooks<'_>) -> Result<Report, RigError> {
    let cfg = load_config(args)?;
    let stop = hooks.stop.unwrap_or_default();
    let out = cfg.session.out.clone();
    let rec_dir = out.join(RECORDING_DIR);

    // Camera, and the header and plan that go with it. The track is where a virtual arm's
    // light is: the virtual arm moves it, the synthetic camera renders it; no other device
    // touches it.
    let track = LightTrack::new();
    let OpenedCamera {
        mut camera,
        header,
        positions,
        exposures_s,
    } = open_camera(&cfg, &track)?;
    if let Some(wrap) = hooks.wrap_camera {
        camera = wrap(camera);
    }
    // The bracket must be able to give the camera's response: checked now, before the arm
    // homes or moves (a one-exposure bracket on an 8-bit camera used to fail only after
    // homing, a move and a capture).
    let response = ResponsePlan::default_for(header.camera.bit_depth);
    check_bracket(&response, &exposures_s, header.camera.bit_depth)?;
    // Every position the plan may visit, which the arm's travel must hold.
    let reachable: Vec<f64> = match &header.plan {
        Some(a) => a.opening.iter().chain(&a.candidates).copied().collect(),
        None => positions.clone(),
    };
    // Fail early on the recording directory, before any device is touched. An empty
    // recording (a run that failed or stopped before its first commit) counts as absent.
    // `--resume` reopens a recording with a committed position; every other state a crash
    // can leave (no OUT, no OUT/recording, no manifest yet: killed before the first
    // manifest rename, or a manifest with no position) holds nothing committed, so the
    // session starts from the first position, as a plain run would.
    let manifest_path = rec_dir.join(MANIFEST);
    let has_commits = manifest_path.exists() && !is_empty_recording(&rec_dir);
    if !args.resume && has_commits {
        return Err(RigError::RecordingExists { dir: rec_dir });
    }
    let resuming = args.resume && has_commits;
    let report = |outcome, committed, resumed_from| Report {
        outcome,
        committed,
        planned: header
            .plan
            .as_ref()
            .map_or(positions.len(), |a| a.max_positions),
        resumed_from,
        recording: rec_dir.clone(),
        out: out.clone(),
    };
    let stopped = |next| report(Outcome::Aborted { next }, next, 0);
    let stop_raised = || stop.load(Ordering::SeqCst);
    if stop_raised() {
        return Ok(stopped(0));
    }

    // The arm, settling after each move; every wait of it ends on the stop flag.
    let mut owned_arm: Option<Box<dyn Arm>> = None;
    let live_arm: &mut dyn Arm = match hooks.arm {
        Some(a) => a,
        None => match open_arm(&cfg, &reachable, &track, &stop) {
            Ok(a) => owned_arm.insert(a).as_mut(),
            // SIGTERM during bring-up: nothing moved, nothing recorded.
            Err(_) if stop_raised() => return Ok(stopped(0)),
            Err(e) => return Err(e),
        },
    };
    live_arm.interrupt_on(stop.clone());
    let settle = Duration::from_millis(cfg.session.settle_ms);
    let mut arm = Settle::new(live_arm, settle, StdClock::new());

    // The console.
    let mut console = open_console(&cfg, hooks.console, stop.clone())?;
    if args.resume && !resuming {
        console.event(&Event::Warning(
            "--resume: nothing committed to resume; starting from the first position",
        ));
    }

    let notifier = Notifier::from_env();
    let plan = Plan {
        positions: positions.clone(),
        adaptive: header.plan.clone(),
        exposures_s,
        response,
        fit: cfg.session.materials.fit_config(),
    };
    let mut pipeline = Pipeline::new(header.clone(), plan, &out)?;

    // `--resume`: the committed prefix first, through the same pipeline steps on the
    // recording's own devices (no live device moves), stopping at once on the stop flag;
    // only then is the live arm homed.
    let mut reopened = None;
    if resuming {
        let w = match RecordingWriter::resume(&rec_dir)
            .map_err(|source| RigError::Recording {
                resume: true,
                source,
            })
            .and_then(|w| check_resumable(&w, &header, &positions).map(|()| w))
        {
            Ok(w) => w,
            Err(e) => return Err(failed(&mut console, &mut arm, e)),
        };
        let committed = w.manifest().positions.len();
        console.event(&Event::Warning(
            "resuming: replaying the committed positions from the recording",
        ));
        let (mut pcam, mut parm, _) =
            replay::from_manifest(&rec_dir, Arc::new(w.manifest().clone()));
        let replayed = pipeline
            .home(&mut parm, &mut Quiet)
            .and_then(|()| {
                pipeline.run_to(
                    committed,
                    &mut pcam,
                    &mut parm,
                    &mut NoJournal,
                    &mut StopOnly(&stop),
                )
            })
            .map_err(|source| RigError::Replay {
                dir: rec_dir.clone(),
                source,
            });
        match replayed {
            Ok(Outcome::Aborted { .. }) => {
                // The live arm has not moved: nothing to stop, the driver is left safe.
                console.event(&Event::State(State::Aborted));
                let _ = arm.park();
                return Ok(report(
                    Outcome::Aborted { next: committed },
                    committed,
                    committed,
                ));
            }
            Ok(_) => {}
            Err(e) => return Err(failed(&mut console, &mut arm, e)),
        }
        reopened = Some(w);
    }

    // Home (never once the stop flag is up), then the recording. The recording is only
    // created once the arm is homed: a failed homing leaves nothing behind.
    let resumed_from = reopened
        .as_ref()
        .map_or(0, |w| w.manifest().positions.len());
    if stop_raised() {
        console.event(&Event::State(State::Aborted));
        let _ = arm.park();
        return Ok(report(
            Outcome::Aborted { next: resumed_from },
            resumed_from,
            resumed_from,
        ));
    }
    match pipeline.home(&mut arm, &mut console) {
        Ok(()) => {}
        Err(e) if e.is_interrupted() => {
            // SIGTERM mid-homing: the arm is stopped where it is.
            let _ = console.checkpoint();
            let stopped = arm.stop();
            console.event(&Event::State(State::Aborted));
            let _ = arm.park();
            if let Err(source) = stopped {
                let e = RigError::Session(SessionError::Device {
                    during: "stopping the arm on abort".into(),
                    source,
                });
                return Err(failed(&mut console, &mut arm, e));
            }
            return Ok(report(
                Outcome::Aborted { next: resumed_from },
                resumed_from,
                resumed_from,
            ));
        }
        Err(e) => return Err(failed(&mut console, &mut arm, e.into())),
    }
    let opened = match reopened {
        Some(w) => Ok(w),
        None => RecordingWriter::create(&rec_dir, header.clone()).map_err(|source| {
            RigError::Recording {
                resume: false,
                source,
            }
        }),
    };
    let mut writer = match opened {
        Ok(w) => w,
        Err(e) => return Err(failed(&mut console, &mut arm, e)),
    };
    let committed = writer.manifest().positions.len();

    // Without a notify socket these are no-ops; a lost message only delays systemd.
    let _ = notifier.ready();
    console.event(&Event::State(State::Idle));
    let go = wait_for_start(&mut console, &notifier);

    let mut observer = Watchdog::new(console, Notifier::from_env(), StdClock::new());
    let result = if go == Control::Abort {
        let stopped = arm.stop();
        observer.event(&Event::State(State::Aborted));
        stopped
            .map(|()| Outcome::Aborted { next: committed })
            .map_err(|source| {
                RigError::Session(SessionError::Device {
                    during: "stopping the arm on abort".into(),
                    source,
                })
            })
    } else {
        pipeline
            .run(camera.as_mut(), &mut arm, &mut writer, &mut observer)
            .map_err(|e| {
                // The position in flight is not committed; the recording stays resumable.
                let _ = writer.discard_position();
                RigError::Session(e)
            })
    };
    let _ = notifier.stopping();
    let outcome = match result {
        Ok(o) => o,
        Err(e) => return Err(failed(&mut observer, &mut arm, e)),
    };
    // Done, no material, or aborted: the driver is not left energised.
    if let Err(source) = arm.park() {
        let e = RigError::Session(SessionError::Device {
            during: "parking the arm at the end of the session".into(),
            source,
        });
        return Err(failed(&mut observer, &mut arm, e));
    }
    Ok(report(
        outcome,
        writer.manifest().positions.len(),
        committed,
    ))
}

/// The session stopped on `e`: the console shows `state=failed` with the reason, the arm is
/// stopped (GRBL: feed hold, then soft reset; bounded waits, so a dead controller costs a
/// few seconds at most) and parked (a stepper driver de-energised), and `e` is handed back
/// for the exit status.
fn failed(observer: &mut dyn Observer, arm: &mut dyn Arm, e: RigError) -> RigError {
    let reason = OneLine(&e).to_string();
    observer.event(&Event::Failed(&reason));
    // The session's own error is the one to report.
    let _ = arm.stop();
    let _ = arm.park();
    e
}

/// The replay phase's observer: shows nothing, and stops at the next checkpoint once the
/// stop flag is raised.
struct StopOnly<'a>(&'a AtomicBool);

impl Observer for StopOnly<'_> {
    fn event(&mut self, _: &Event<'_>) {}
    fn checkpoint(&mut self) -> Control {
        if self.0.load(Ordering::SeqCst) {
            Control::Abort
        } else {
            Control::Continue
        }
    }
}

/// A recording can be resumed by this config only if it was made with the same camera,
/// bracket and the committed positions are a prefix of the plan.
fn check_resumable(
    w: &RecordingWriter,
    header: &Header,
    positions: &[f64],
) -> Result<(), RigError> {
    let m = w.manifest();
    let mismatch = |why| RigError::NotResumable {
        dir: w.dir().to_path_buf(),
        why,
    };
    if m.header.camera != header.camera || m.header.exposures_s != header.exposures_s {
        return Err(mismatch(Mismatch::CameraOrBracket));
    }
    if m.header.plan != header.plan {
        return Err(mismatch(Mismatch::Plan));
    }
    if let Some(plan) = &header.plan {
        // The plan chose every position after the opening ones; replaying the prefix
        // through the same plan checks each choice against the recording.
        if m.positions.len() > plan.max_positions {
            return Err(mismatch(Mismatch::TooManyPositions {
                recorded: m.positions.len(),
                planned: plan.max_positions,
            }));
        }
        return Ok(());
    }
    if m.positions.len() > positions.len() {
        return Err(mismatch(Mismatch::TooManyPositions {
            recorded: m.positions.len(),
            planned: positions.len(),
        }));
    }
    for (k, (rec, &want)) in m.positions.iter().zip(positions).enumerate() {
        if rec.commanded != want {
            return Err(mismatch(Mismatch::Position {
                k,
                recorded: rec.commanded,
                planned: want,
            }));
        }
    }
    Ok(())
}

/// The camera the config names, with the header and plan that go with it.
struct OpenedCamera {
    camera: Box<dyn Camera>,
    header: Header,
    positions: Vec<f64>,
    exposures_s: Vec<f64>,
}

/// Opens the configured camera. This is the one place the rig tells a recording from a
/// device, as [`open_arm`] tells GRBL from GPIO: a V4L2 camera gets the config's header and
/// plan; a replay camera can only serve what its recording holds, so it brings the
/// recording's; the synthetic camera brings its scene's header (camera, intrinsics,
/// geometry) with the config's plan, and renders the light on `track`. From here on the
/// pipeline sees a [`Camera`].
fn open_camera(cfg: &Config, track: &LightTrack) -> Result<OpenedCamera, RigError> {
    match cfg.camera.source() {
        CameraSource::Synth(name) => {
            use crate::synth::{recording_header, Scene, SynthCamera};
            let what = || format!("camera synth:{name}");
            let scene = Scene::named(name).map_err(|e| device(what(), e))?;
            let cam = SynthCamera::new(scene, track.clone(), StdClock::new())
                .map_err(|e| device(what(), e))?;
            let exposures_s = cfg.session.exposures_s.clone();
            let mut header = recording_header(cam.scene(), exposures_s.clone());
            header.plan = cfg.session.adaptive();
            Ok(OpenedCamera {
                header,
                camera: Box::new(cam),
                positions: cfg.session.positions.clone(),
                exposures_s,
            })
        }
        CameraSource::Replay(dir) => {
            let manifest = read_manifest(dir).map_err(|e| device("replay camera".into(), e))?;
            if manifest.positions.is_empty() {
                return Err(RigError::EmptyRecording {
                    dir: dir.to_path_buf(),
                });
            }
            let (mut positions, exposures_s) = replay::plan_of(&manifest);
            if let Some(a) = &manifest.header.plan {
                // An adaptive recording: the same plan chooses the rest again.
                positions = a.opening.clone();
            }
            if positions != cfg.session.positions || exposures_s != cfg.session.exposures_s {
                eprintln!(
                    "spherefit-rig: note: the replay camera serves the recording's positions {positions:?} and bracket {exposures_s:?} s (the config's [session] lists others)"
                );
            }
            let header = manifest.header.clone();
            Ok(OpenedCamera {
                camera: Box::new(ReplayCamera::new(dir, Arc::new(manifest))),
                header,
                positions,
                exposures_s,
            })
        }
        #[cfg(feature = "v4l")]
        CameraSource::Device(path) => {
            use crate::device::{V4lCamera, V4lConfig};
            let mut v = V4lConfig::new(path);
            if let Some(f) = &cfg.camera.pixel_format {
                let b = f.as_bytes();
                v.fourcc = Some([b[0], b[1], b[2], b[3]]);
            }
            v.width = cfg.camera.width;
            v.height = cfg.camera.height;
            v.buffers = cfg.camera.buffers;
            v.lag_frames = cfg.camera.lag_frames;
            let cam =
                V4lCamera::open(v).map_err(|e| device(format!("camera {}", path.display()), e))?;
            Ok(OpenedCamera {
                header: Header {
                    camera: cam.info(),
                    intrinsics: cfg.intrinsics,
                    geometry: cfg.geometry.clone(),
                    exposures_s: cfg.session.exposures_s.clone(),
                    arm_units: cfg.arm.units.name().into(),
                    plan: cfg.session.adaptive(),
                },
                camera: Box::new(cam),
                positions: cfg.session.positions.clone(),
                exposures_s: cfg.session.exposures_s.clone(),
            })
        }
        #[cfg(not(feature = "v4l"))]
        CameraSource::Device(path) => Err(RigError::Unsupported {
            device: format!("camera {} (or use --camera replay:DIR)", path.display()),
            feature: "v4l",
        }),
    }
}

/// Opens the configured arm; a GRBL arm also checks that `positions` stay inside the
/// machine's travel (read by `$$`) before anything moves, the virtual arm inside its
/// `[arm.virtual] travel`; the virtual arm carries the light of `track`.
fn open_arm(
    cfg: &Config,
    positions: &[f64],
    track: &LightTrack,
    stop: &Arc<AtomicBool>,
) -> Result<Box<dyn Arm>, RigError> {
    match cfg.arm.source() {
        ArmSource::Virtual(v) => {
            let arm = crate::device::VirtualArm::new(
                v.arm_config(cfg.arm.home),
                StdClock::new(),
                track.clone(),
            );
            arm.check_plan(positions)
                .map_err(|e| device("arm: virtual: session.positions".into(), e))?;
            Ok(Box::new(arm))
        }
        #[cfg(feature = "serial")]
        ArmSource::Grbl(tty) => {
            use crate::device::{open_serial, GrblArm, GrblConfig};
            let port = open_serial(tty, cfg.arm.baud).map_err(|e| device("arm".into(), e))?;
            let g = GrblConfig {
                axis: cfg.arm.axis,
                feed: cfg.arm.feed,
                home: cfg.arm.home,
                work_origin: cfg.arm.work_origin,
                ..GrblConfig::default()
            };
            let arm = GrblArm::open_interruptible(port, StdClock::new(), g, Some(stop.clone()))
                .map_err(|e| device(format!("arm: GRBL on {tty}"), e))?;
            arm.check_plan(positions)
                .map_err(|e| device(format!("arm: GRBL on {tty}: session.positions"), e))?;
            Ok(Box::new(arm))
        }
        #[cfg(not(feature = "serial"))]
        ArmSource::Grbl(tty) => {
            // Only a GRBL arm knows its machine travel.
            let _ = (positions, stop);
            Err(RigError::Unsupported {
                device: format!("arm grbl:{tty}"),
                feature: "serial",
            })
        }
        #[cfg(feature = "gpio")]
        ArmSource::Gpio(g) => {
            let arm = crate::device::open_gpio_arm(&g.lines(), g.stepper_config())
                .map_err(|e| device("arm: GPIO".into(), e))?;
            let rt = arm.realtime();
            if let Err(why) = rt.fifo.as_ref().and(rt.locked.as_ref()) {
                eprintln!(
                    "spherefit-rig: note: step pulses are not real-time ({why}); run as root or give the service LimitRTPRIO=40 and LimitMEMLOCK=infinity"
                );
            }
            Ok(Box::new(arm))
        }
        #[cfg(not(feature = "gpio"))]
        ArmSource::Gpio(g) => Err(RigError::Unsupported {
            device: format!("arm: GPIO on {}", g.chip.display()),
            feature: "gpio",
        }),
    }
}

fn open_console(
    cfg: &Config,
    io: Option<ConsoleIo>,
    stop: Arc<AtomicBool>,
) -> Result<Console<StdClock>, RigError> {
    let err = |what: &str, e: std::io::Error| device(format!("console {what}"), e);
    if let Some(io) = io {
        let c = ConsoleConfig {
            autostart: io.autostart,
            crlf: false,
        };
        return Console::new(io.input, io.output, stop, StdClock::new(), c)
            .map_err(|e| err("(supplied)", e));
    }
    match &cfg.console {
        #[cfg(feature = "serial")]
        Some(section) => {
            let (r, w) = crate::app::open_tty(&section.tty, section.baud)
                .map_err(|e| device("console".into(), e))?;
            let c = ConsoleConfig {
                autostart: section.autostart,
                crlf: true,
            };
            Console::new(r, w, stop, StdClock::new(), c).map_err(|e| err(&section.tty, e))
        }
        #[cfg(not(feature = "serial"))]
        Some(section) => Err(RigError::Unsupported {
            device: format!("console {}", section.tty),
            feature: "serial",
        }),
        None => {
            let c = ConsoleConfig {
                autostart: true,
                crlf: false,
            };
            Console::new(
                std::io::stdin(),
                std::io::stdout(),
                stop,
                StdClock::new(),
                c,
            )
            .map_err(|e| err("stdin/stdout", e))
        }
    }
}

/// A device failed to open: `device` names it, `e` is why.
fn device(device: String, e: impl std::error::Error + Send + Sync + 'static) -> RigError {
    RigError::Device {
        device,
        source: Box::new(e),
    }
}

/// Waits for the console's `start` (at once with autostart); keeps the systemd watchdog fed
/// meanwhile, since an idle rig waiting for its operator is not hung.
fn wait_for_start(console: &mut Console<StdClock>, notifier: &Notifier) -> Control {
    let Some(every) = notifier.watchdog_interval() else {
        return console.wait_for_start();
    };
    let done = AtomicBool::new(false);
    std::thread::scope(|s| {
        s.spawn(|| {
            while !done.load(Ordering::SeqCst) {
                let _ = notifier.watchdog();
                let t0 = std::time::Instant::now();
                while t0.elapsed() < every && !done.load(Ordering::SeqCst) {
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        });
        let c = console.wait_for_start();
        done.store(true, Ordering::SeqCst);
        c
    })
}
