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
