//! The device seams of the rig binary (issue 15 items 1 and 4): every device wait bounded
//! and followed by a clean stop (arm stopped, recording resumable, non-zero exit, the reason
//! on the console and stderr), and SIGTERM honoured promptly in every wait, in the replay
//! phase of `--resume`, and never after homing the arm first.

use std::process::{Child, Command};
use std::time::{Duration, Instant};

use spherefit_board::storage::read_manifest;
use spherefit_testkit::grbl_peer::{GrblPeer, PeerConfig};

use super::*;

fn sigterm(child: &Child) {
    let ok = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -TERM {}", child.id());
}

/// Waits until `name.out` (the rig's stdout) contains `what`.
fn wait_for_line(rig: &Rig, child: &mut Child, name: &str, what: &str, limit: Duration) {
    let t0 = Instant::now();
    let path = rig.out.with_file_name(format!("{name}.out"));
    loop {
        if std::fs::read_to_string(&path).is_ok_and(|t| t.contains(what)) {
            return;
        }
        if let Some(s) = child.try_wait().unwrap() {
            panic!("{name} ended ({s}) before `{what}`\n{}", rig.log(name));
        }
        assert!(
            t0.elapsed() < limit,
            "{name}: no `{what}` within {limit:?}\n{}",
            rig.log(name)
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn setup(tmp: &Path, sim: &GrblPeer) -> Rig {
    let src = tmp.join("src");
    if !src.exists() {
        source_recording(&src);
    }
    std::fs::create_dir_all(tmp.join("run")).unwrap();
    Rig {
        config: config(tmp),
        src,
        tty: sim.path().to_string(),
        out: tmp.join("run").join("out"),
    }
}

/// Issue 15: the controller goes silent mid-move (after acknowledging the third move). The
/// driver used to log "timed out after 1000 ms waiting for `ok`" but the rig failed only
/// after the 120 s motion timeout. Now: within the reply timeout plus the bounded stop
/// (feed hold, soft reset), exit 1 with the reason on stderr and `state=failed` on the
/// console; the two committed positions stay, and `--resume` completes once the controller
/// answers again.
#[test]
fn faults_silent_controller_mid_move_fails_within_seconds_and_resume_completes() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = GrblPeer::spawn(PeerConfig {
        rate_per_s: 2000.0,
        silent_after_moves: Some(3),
        ..PeerConfig::with_switches()
    })
    .unwrap();
    let rig = setup(tmp.path(), &sim);
    let mut child = rig.spawn(rig.command(false), "silent");
    wait_for_line(
        &rig,
        &mut child,
        "silent",
        "event=position state=moving light=3/7",
        Duration::from_secs(120),
    );
    let t0 = Instant::now();
    let status = wait(&mut child, Duration::from_secs(60), "silent");
    let took = t0.elapsed();
    let log = rig.log("silent");
    assert_eq!(status.code(), Some(1), "{log}");
    // Reply timeout 1 s, then the stop: hold poll 1 s + banner 2 s, all bounded.
    assert!(took < Duration::from_secs(8), "took {took:?}\n{log}");
    let err = std::fs::read_to_string(rig.out.with_file_name("silent.err")).unwrap();
    assert!(
        err.contains("position 2") && err.contains("silent"),
        "stderr names the step and why: {err}"
    );
    let out = std::fs::read_to_string(rig.out.with_file_name("silent.out")).unwrap();
    assert!(
        out.lines()
            .any(|l| l.contains("state=failed") && l.contains("silent")),
        "{out}"
    );
    let rt = sim.log().realtime;
    let bang = rt.iter().rposition(|&b| b == b'!').expect("feed hold sent");
    assert!(
        rt[bang..].contains(&0x18),
        "soft reset after the hold: {rt:?}"
    );
    let rec = rig.out.join("recording");
    assert_eq!(read_manifest(&rec).unwrap().positions.len(), 2);
    assert!(!rec.join("frames/light-02").exists());

    sim.set_silent(false);
    let mut child = rig.spawn(rig.command(true), "silent-resume");
    let s = wait(&mut child, Duration::from_secs(300), "silent-resume");
    assert!(s.success(), "{}", rig.log("silent-resume"));
    assert_eq!(read_manifest(&rec).unwrap().positions.len(), 7);
    assert!(rig.out.join("material.json").is_file());
}

/// SIGTERM in the middle of a long move (the first move takes ~8 s at 20 units/s): the wait
/// ends at once, the arm gets feed hold then soft reset, and the rig exits 0 within a
/// second or so with nothing committed; SIGTERM while homing likewise.
#[test]
fn faults_sigterm_mid_move_and_mid_homing_stops_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = GrblPeer::spawn(PeerConfig {
        rate_per_s: 20.0,
        ..PeerConfig::with_switches()
    })
    .unwrap();
    let rig = setup(tmp.path(), &sim);
    let mut child = rig.spawn(rig.command(false), "term-move");
    wait_for_line(
        &rig,
        &mut child,
        "term-move",
        "event=position state=moving light=1/7",
        Duration::from_secs(120),
    );
    std::thread::sleep(Duration::from_millis(1000));
    let p0 = sim.position();
    sigterm(&child);
    let t0 = Instant::now();
    let status = wait(&mut child, Duration::from_secs(30), "term-move");
    let took = t0.elapsed();
    let log = rig.log("term-move");
    assert!(status.success(), "{log}");
    assert!(took < Duration::from_secs(2), "took {took:?}\n{log}");
    let p = sim.position();
    assert!(
        p < p0 && p > -160.0,
        "stopped mid-move (at {p}, was {p0} at SIGTERM; the target is -167.5)"
    );
    let rt = sim.log().realtime;
    let bang = rt.iter().rposition(|&b| b == b'!').expect("feed hold sent");
    assert_eq!(rt.last(), Some(&0x18), "{rt:?}");
    assert!(bang < rt.len() - 1);
    assert!(log.contains("state=aborted"), "{log}");

    // Mid-homing: a homing cycle of 20 s, SIGTERM after half a second.
    let sim = GrblPeer::spawn(PeerConfig {
        home_time: Duration::from_secs(20),
        ..PeerConfig::with_switches()
    })
    .unwrap();
    let rig = Rig {
        tty: sim.path().to_string(),
        out: tmp.path().join("run").join("out-home"),
        ..rig
    };
    let mut child = rig.spawn(rig.command(false), "term-home");
    wait_for_line(
        &rig,
        &mut child,
        "term-home",
        "state=homing",
        Duration::from_secs(120),
    );
    std::thread::sleep(Duration::from_millis(500));
    sigterm(&child);
    let t0 = Instant::now();
    let status = wait(&mut child, Duration::from_secs(30), "term-home");
    let took = t0.elapsed();
    let log = rig.log("term-home");
    assert!(status.success(), "{log}");
    assert!(took < Duration::from_secs(2), "took {took:?}\n{log}");
    assert!(sim.log().moves.is_empty(), "no move after the stop");
    assert!(
        !rig.out.join("recording/manifest.json").exists() || {
            read_manifest(&rig.out.join("recording"))
                .unwrap()
                .positions
                .is_empty()
        }
    );
}

/// SIGTERM during the replay phase of `--resume` (it used to be ignored until the replay
/// ended, and the arm was homed first): the rig exits 0 promptly, the live arm is never
/// homed, the recording is as it was.
#[test]
fn faults_sigterm_during_resume_replay_stops_without_homing() {
    let tmp = tempfile::tempdir().unwrap();
    let sim = peer();
    let rig = setup(tmp.path(), &sim);
    // An interrupted session: SIGTERM after the fourth commit.
    let mut child = rig.spawn(rig.command(false), "first");
    wait_for_line(
        &rig,
        &mut child,
        "first",
        "event=committed state=committing light=4/7",
        Duration::from_secs(120),
    );
    sigterm(&child);
    assert!(wait(&mut child, Duration::from_secs(30), "first").success());
    let rec = rig.out.join("recording");
    let before = files(&rec);
    let committed = read_manifest(&rec).unwrap().positions.len();
    assert!(committed >= 4, "{committed}");
    let homes_before = sim.log().lines.iter().filter(|l| *l == "$H").count();

    let mut child = rig.spawn(rig.command(true), "resume");
    wait_for_line(
        &rig,
        &mut child,
        "resume",
        "resuming: replaying",
        Duration::from_secs(60),
    );
    sigterm(&child);
    let t0 = Instant::now();
    let status = wait(&mut child, Duration::from_secs(60), "resume");
    let took = t0.elapsed();
    let log = rig.log("resume");
    assert!(status.success(), "{log}");
    // One position's replay (a merge and a fit update) at most.
    assert!(took < Duration::from_secs(3), "took {took:?}\n{log}");
    let homes = sim.log().lines.iter().filter(|l| *l == "$H").count();
    assert_eq!(
        homes, homes_before,
        "the arm was homed before the stop\n{log}"
    );
    assert!(!log.contains("state=homing"), "{log}");
    assert_eq!(files(&rec), before, "the recording changed");
}

// The fault table (issue 15 item 4): the whole session in-process (`app::run_with`, what
// the binary runs) with a fault-injecting wrapper around the GRBL transport or the camera,
// or with the output directory on a small tmpfs that fills up; then, with the fault gone,
// `--resume` to the end.

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use spherefit_board::app::{self, ConsoleIo, Hooks, OneLine, RigArgs};
use spherefit_board::clock::StdClock;
use spherefit_board::device::{open_serial, Camera, GrblArm, GrblConfig, DEFAULT_BAUD};
use spherefit_board::session::Outcome;
use spherefit_testkit::faults::{fill_disk, CameraFault, FaultyCamera, FaultyLink, LinkFault};
use spherefit_testkit::transcript::{states, Keys, Transcript};

/// Where the fault strikes.
#[derive(Debug, Clone, Copy)]
enum Fault {
    Link(LinkFault),
    Camera(CameraFault),
    /// The disk fills just before position 2's first frame is written.
    DiskFullFrame,
    /// The disk fills after position 2's last frame, just before its manifest is written.
    DiskFullManifest,
}

impl Fault {
    fn name(&self) -> String {
        match self {
            Fault::Link(LinkFault::Delay(d)) => {
                format!("GRBL link: every reply {} ms late", d.as_millis())
            }
            Fault::Link(f) => format!("GRBL link: {}", format!("{f:?}").to_lowercase()),
            Fault::Camera(f) => format!("camera: {}", format!("{f:?}").to_lowercase()),
            Fault::DiskFullFrame => "disk full (ENOSPC) writing a frame".into(),
            Fault::DiskFullManifest => "disk full (ENOSPC) writing the manifest".into(),
        }
    }
}

/// The rig's arm as `open_arm` makes it for rig-pi.toml, over `io`.
fn grbl<T>(io: T, stop: &Arc<AtomicBool>) -> GrblArm<T, StdClock>
where
    T: embedded_io::Read + embedded_io::Write + embedded_io::ReadReady,
{
    let cfg = GrblConfig {
        feed: Some(1800.0),
        home: true,
        work_origin: Some(-100.0),
        ..GrblConfig::default()
    };
    GrblArm::open_interruptible(io, StdClock::new(), cfg, Some(stop.clone())).unwrap()
}

struct Row {
    fault: String,
    result: String,
    console: String,
    arm: String,
    kept: String,
    resume: String,
    safe: bool,
}

fn run_case(fault: Fault, src: &Path, cfg: &Path, out: &Path, disk: Option<&Path>) -> Row {
    let sim = peer();
    let args = |resume| RigArgs {
        config: cfg.to_path_buf(),
        camera: Some(format!("replay:{}", src.display())),
        arm: None,
        console: None,
        out: Some(out.to_path_buf()),
        resume,
        plan: None,
    };
    let console = || {
        let (keys, _tx) = Keys::new();
        let t = Transcript::default();
        (
            ConsoleIo {
                input: Box::new(keys),
                output: Box::new(t.clone()),
                autostart: true,
            },
            t,
        )
    };
    let stop = Arc::new(AtomicBool::new(false));
    let port = || open_serial(sim.path(), DEFAULT_BAUD).unwrap();
    let (io, transcript) = console();
    // The fault: at position 2 (the third), after two committed positions.
    let disk_root = disk.map(Path::to_path_buf);
    let wrap: Option<app::CameraWrapper<'_>> = match fault {
        Fault::Camera(f) => Some(Box::new(move |c: Box<dyn Camera>| {
            Box::new(FaultyCamera::new(c, Some(f), 2, 1)) as Box<dyn Camera>
        })),
        Fault::DiskFullFrame | Fault::DiskFullManifest => {
            let root = disk_root.clone().unwrap();
            let manifest = matches!(fault, Fault::DiskFullManifest);
            Some(Box::new(move |c: Box<dyn Camera>| {
                let fill = move || {
                    fill_disk(&root).unwrap();
                };
                let cam = if manifest {
                    FaultyCamera::new(c, None, 2, 4).after(fill)
                } else {
                    FaultyCamera::new(c, None, 2, 0).before(fill)
                };
                Box::new(cam) as Box<dyn Camera>
            }))
        }
        Fault::Link(_) => None,
    };
    let before_rt = sim.log().realtime.len();
    let t0 = Instant::now();
    let result = match fault {
        Fault::Link(f) => {
            let mut arm = grbl(FaultyLink::new(port(), f, 3), &stop);
            app::run_with(
                &args(false),
                Hooks {
                    arm: Some(&mut arm),
                    console: Some(io),
                    stop: Some(stop.clone()),
                    wrap_camera: wrap,
                },
            )
        }
        _ => {
            let mut arm = grbl(port(), &stop);
            app::run_with(
                &args(false),
                Hooks {
                    arm: Some(&mut arm),
                    console: Some(io),
                    stop: Some(stop.clone()),
                    wrap_camera: wrap,
                },
            )
        }
    };
    let took = t0.elapsed();
    let text = transcript.text();
    let failed_line = text
        .lines()
        .rev()
        .find(|l| l.contains("state=failed"))
        .map(|l| {
            let at = l.find("error=").unwrap_or(0);
            l[at..].chars().take(150).collect::<String>()
        })
        .unwrap_or_else(|| {
            format!(
                "state={}",
                states(&text).last().cloned().unwrap_or_default()
            )
        });
    let (result, failed) = match &result {
        Ok(r) => (
            format!("Ok({:?}) in {:.1} s", r.outcome, took.as_secs_f64()),
            false,
        ),
        Err(e) => {
            let line = OneLine(e).to_string();
            (
                format!(
                    "exit 1 in {:.1} s: {}",
                    took.as_secs_f64(),
                    line.chars().take(140).collect::<String>()
                ),
                true,
            )
        }
    };
    let rt = sim.log().realtime;
    let after = &rt[before_rt.min(rt.len())..];
    let hold = after.iter().rposition(|&b| b == b'!');
    let reset = after.iter().rposition(|&b| b == 0x18);
    // At rest: the position unchanged over 100 ms, within 3 s of the end of the run (a
    // controller the stop cannot reach ends the one move in flight on its own: the rig
    // never queues more than a move and its dwell).
    let t_end = Instant::now();
    let still = loop {
        let p1 = sim.position();
        std::thread::sleep(Duration::from_millis(100));
        if (sim.position() - p1).abs() < 1e-9 {
            break true;
        }
        if t_end.elapsed() > Duration::from_secs(3) {
            break false;
        }
    };
    let rest_after = t_end.elapsed().saturating_sub(Duration::from_millis(100));
    let arm_stopped = matches!((hold, reset), (Some(h), Some(r)) if r > h) && still;
    let arm_state = if arm_stopped {
        "feed hold, soft reset; at rest".to_string()
    } else if still {
        format!(
            "stop could not reach the controller (link down): it ended the move in flight on its own, at rest {} ms after the rig's exit",
            rest_after.as_millis()
        )
    } else {
        "STILL MOVING".to_string()
    };
    let rec = out.join("recording");
    let at_fault = committed(&rec).ok();
    let n_fault = at_fault
        .as_ref()
        .and_then(|c| c.manifest.as_ref())
        .map_or(0, |m| m.positions.len());

    // The fault goes away; --resume.
    if let Some(root) = disk {
        std::fs::remove_file(root.join("filler")).unwrap();
    }
    let (io, transcript2) = console();
    let mut live = grbl(port(), &stop);
    let resumed = app::run_with(
        &args(true),
        Hooks {
            arm: Some(&mut live),
            console: Some(io),
            stop: Some(stop.clone()),
            wrap_camera: None,
        },
    );
    let after = committed(&rec).ok();
    let kept = match (&at_fault, &after) {
        (Some(a), Some(b)) => {
            let same_positions = match (&a.manifest, &b.manifest) {
                (Some(ma), Some(mb)) => mb.positions[..ma.positions.len()] == ma.positions[..],
                (None, _) => true,
                _ => false,
            };
            same_positions
                && a.frames
                    .iter()
                    .all(|(f, bytes)| b.frames.get(f) == Some(bytes))
        }
        _ => false,
    };
    let resume_ok = matches!(&resumed, Ok(r) if r.outcome == Outcome::Completed && r.committed == 7)
        && out.join("material.json").is_file();
    let resume = match &resumed {
        Ok(r) => format!(
            "{:?}, {} of 7 committed, from {}{}",
            r.outcome,
            r.committed,
            r.resumed_from,
            if out.join("material.json").is_file() {
                ", material.json"
            } else {
                ""
            }
        ),
        Err(e) => format!("FAILED: {}", OneLine(e)),
    };
    let _ = transcript2;
    Row {
        fault: fault.name(),
        safe: failed && failed_line.contains("error=") && kept && resume_ok && still,
        result,
        console: failed_line,
        arm: arm_state,
        kept: format!(
            "{n_fault} committed, {}",
            if kept { "all kept" } else { "LOST" }
        ),
        resume,
    }
}

/// A tmpfs mounted for the test (unmounted on drop).
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Result<Tmpfs, String> {
        std::fs::create_dir_all(at).map_err(|e| e.to_string())?;
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .output()
            .map_err(|e| format!("cannot run mount: {e}"))?;
        if !o.status.success() {
            return Err(format!(
                "mount -t tmpfs failed ({}): {}",
                o.status,
                String::from_utf8_lossy(&o.stderr).trim()
            ));
        }
        Ok(Tmpfs(at.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn faults_table_every_device_seam_ends_in_a_safe_stop_and_resumes() {
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    // The crash campaign's smaller recording: 12 cases, each a session and a resume.
    source_recording_sized(&src, 320, 240);
    let cfg = config(tmp.path());
    // The disk-full cases need a small file system of their own. Mounting needs root (CI
    // runs as root); without it this test fails and says why: it never passes silently.
    let disk = Tmpfs::mount(&tmp.path().join("disk"), "256m").unwrap_or_else(|e| {
        panic!(
            "the disk-full cases need a tmpfs mounted by the test (as root): {e}; this test cannot run here"
        )
    });
    let faults = [
        Fault::Link(LinkFault::Drop),
        Fault::Link(LinkFault::Garble),
        Fault::Link(LinkFault::Delay(Duration::from_millis(1500))),
        Fault::Link(LinkFault::Stall),
        Fault::Link(LinkFault::Disconnect),
        Fault::Camera(CameraFault::Short),
        Fault::Camera(CameraFault::Zero),
        Fault::Camera(CameraFault::Corrupt),
        Fault::Camera(CameraFault::Timeout),
        Fault::Camera(CameraFault::Disconnect),
        Fault::DiskFullFrame,
        Fault::DiskFullManifest,
    ];
    let mut rows = Vec::new();
    for (i, f) in faults.iter().enumerate() {
        let (out, on_disk) = match f {
            Fault::DiskFullFrame | Fault::DiskFullManifest => {
                (disk.0.join(format!("out-{i}")), Some(disk.0.as_path()))
            }
            _ => (tmp.path().join(format!("out-{i}")), None),
        };
        rows.push(run_case(*f, &src, &cfg, &out, on_disk));
        if on_disk.is_some() {
            // Room for the next case.
            let _ = std::fs::remove_dir_all(&out);
        }
    }
    println!("| fault (at position 2 of 7) | what the rig did | console | arm | committed | --resume once the fault is gone |");
    println!("|---|---|---|---|---|---|");
    for r in &rows {
        println!(
            "| {} | {} | `{}` | {} | {} | {} |",
            r.fault, r.result, r.console, r.arm, r.kept, r.resume
        );
    }
    let unsafe_rows: Vec<&str> = rows
        .iter()
        .filter(|r| !r.safe)
        .map(|r| r.fault.as_str())
        .collect();
    assert!(unsafe_rows.is_empty(), "not a safe stop: {unsafe_rows:?}");
}
