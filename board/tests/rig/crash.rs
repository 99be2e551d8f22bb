//! The crash campaign (issue 15 item 3): `spherefit-rig` killed with SIGKILL, then
//! `--resume`d, over and over.
//!
//! Kill points:
//! * the N-th `fsync` and the N-th `rename` of the run (every commit-protocol step: each
//!   frame's fsync and rename, each directory fsync, the manifest's fsync and rename, the
//!   outputs'), injected by `strace -f -e inject=SYSCALL:signal=KILL:when=N`: the process
//!   dies on entering that call, before it runs, as in a power cut just before it. The hook
//!   is outside the binary (CI checks the release binary holds no test support);
//! * random moments of the run (SIGKILL after a delay drawn from a seeded xorshift over the
//!   uninterrupted run's duration).
//!
//! Per trial, after the kill: whatever manifest is on disk must read back and list a prefix
//! of the uninterrupted run's positions, each frame it names byte-identical to that run's;
//! then `--resume` must exit 0 with the uninterrupted run's manifest (so no committed
//! position was lost or changed), every frame byte-identical and `material.json` byte for
//! byte the same.
//!
//! `SPHEREFIT_CRASH_TRIALS=N` sets the number of trials (default 20, as CI runs it);
//! `SPHEREFIT_CRASH_TRIALS=all` kills at every fsync and every rename plus 20 random
//! moments. `tests/crash/campaign.sh` runs the long campaign and prints the figures.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use spherefit_board::storage::Manifest;

use super::*;

/// What kills the rig.
#[derive(Debug, Clone, Copy)]
enum Kill {
    /// On entering the N-th (1-based) call of this syscall.
    Syscall(&'static str, usize),
    /// SIGKILL this long after the start.
    After(Duration),
}

impl std::fmt::Display for Kill {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Kill::Syscall(s, n) => write!(f, "{s}#{n}"),
            Kill::After(d) => write!(f, "after {} ms", d.as_millis()),
        }
    }
}

/// The renames the commit protocol makes (`std::fs::rename` is `rename(2)` on x86-64
/// glibc; the others are listed so another libc is counted too).
const RENAMES: &str = "rename,renameat,renameat2";

/// The uninterrupted run.
struct Baseline {
    manifest: Manifest,
    frames: BTreeMap<String, Vec<u8>>,
    material: Vec<u8>,
    fsyncs: usize,
    renames: usize,
    took: Duration,
}

fn strace() -> Command {
    let mut c = Command::new("strace");
    // Only the traced calls stop the process (seccomp-bpf): the rest runs at full speed.
    c.args(["-f", "-qq", "--seccomp-bpf"]);
    c
}

/// Calls of each traced syscall in an `strace -f -o` log, per thread; the injection
/// counts per thread, so every call of a syscall must come from one thread.
fn count_calls(log: &str, name: &str) -> usize {
    let mut per_tid: BTreeMap<&str, usize> = BTreeMap::new();
    for line in log.lines() {
        let mut it = line.split_whitespace();
        let (Some(tid), Some(call)) = (it.next(), it.next()) else {
            continue;
        };
        let syscall = call.split('(').next().unwrap_or("");
        let wanted = if name == "rename" {
            RENAMES.split(',').any(|r| r == syscall)
        } else {
            syscall == name
        };
        if wanted {
            *per_tid.entry(tid).or_default() += 1;
        }
    }
    assert!(
        per_tid.len() <= 1,
        "{name} is called from several threads {per_tid:?}: strace's per-thread count cannot name the N-th call of the run"
    );
    per_tid.values().sum()
}

fn baseline(dir: &Path, rig: &Rig) -> Baseline {
    let trace = dir.join("baseline.strace");
    let mut c = strace();
    c.arg("-o")
        .arg(&trace)
        .arg("-e")
        .arg(format!("trace=fsync,{RENAMES}"))
        .arg("--")
        .arg(rig_bin());
    rig.args(&mut c, false);
    let t0 = Instant::now();
    let mut child = rig.spawn(c, "baseline");
    let status = wait(
        &mut child,
        Duration::from_secs(300),
        "the uninterrupted run",
    );
    let took = t0.elapsed();
    assert!(
        status.success(),
        "uninterrupted run: {status}\n{}",
        rig.log("baseline")
    );
    let log = std::fs::read_to_string(&trace).unwrap();
    let rec = rig.out.join("recording");
    let c = committed(&rec).unwrap();
    let manifest = c.manifest.expect("the uninterrupted run wrote no manifest");
    assert_eq!(manifest.positions.len(), 7);
    Baseline {
        frames: c.frames,
        manifest,
        material: std::fs::read(rig.out.join("material.json")).unwrap(),
        fsyncs: count_calls(&log, "fsync"),
        renames: count_calls(&log, "rename"),
        took,
    }
}

/// What one trial saw.
struct Trial {
    kill: Kill,
    /// Positions committed when the rig died; `None`: it finished before the kill.
    committed_at_kill: Option<usize>,
}

/// Kills a run at `kill`, checks what is on disk, resumes, checks the result.
fn trial(base: &Baseline, rig: &Rig, name: &str, kill: Kill) -> Result<Trial, String> {
    let _ = std::fs::remove_dir_all(&rig.out);
    let (status, finished) = match kill {
        Kill::Syscall(call, n) => {
            let set = if call == "rename" { RENAMES } else { call };
            let mut c = strace();
            c.args(["-o", "/dev/null", "-e"])
                .arg(format!("trace={set}"))
                .arg("-e")
                .arg(format!("inject={set}:signal=KILL:when={n}"))
                .arg("--")
                .arg(rig_bin());
            rig.args(&mut c, false);
            let mut child = rig.spawn(c, name);
            let s = wait(&mut child, Duration::from_secs(300), name);
            (s, s.success())
        }
        Kill::After(d) => {
            let mut child = rig.spawn(rig.command(false), name);
            let t0 = Instant::now();
            while t0.elapsed() < d {
                if child.try_wait().unwrap().is_some() {
                    break;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            let _ = child.kill();
            let s = child.wait().unwrap();
            (s, s.success())
        }
    };
    if finished && matches!(kill, Kill::Syscall(..)) {
        return Err(format!(
            "{name} ({kill}): the run ended normally; the injection was never reached\n{}",
            rig.log(name)
        ));
    }
    let rec = rig.out.join("recording");
    let at_kill = committed(&rec).map_err(|e| format!("{name} ({kill}) after the kill: {e}"))?;
    let n_at_kill = at_kill.manifest.as_ref().map_or(0, |m| m.positions.len());
    if let Some(m) = &at_kill.manifest {
        if m.header != base.manifest.header
            || m.positions[..] != base.manifest.positions[..n_at_kill]
        {
            return Err(format!(
                "{name} ({kill}): the manifest left by the kill is not a prefix of the uninterrupted run's"
            ));
        }
    }
    for (f, bytes) in &at_kill.frames {
        if base.frames.get(f) != Some(bytes) {
            return Err(format!(
                "{name} ({kill}): committed frame {f} differs from the uninterrupted run's"
            ));
        }
    }

    // Resume (no fault) to the end.
    let resumed = format!("{name}-resume");
    let mut child = rig.spawn(rig.command(true), &resumed);
    let s = wait(&mut child, Duration::from_secs(300), &resumed);
    if !s.success() {
        return Err(format!(
            "{name} ({kill}, {n_at_kill} committed, killed: {status}): --resume failed: {s}\n{}",
            rig.log(&resumed)
        ));
    }
    let after = committed(&rec).map_err(|e| format!("{resumed}: {e}"))?;
    if after.manifest.as_ref() != Some(&base.manifest) {
        return Err(format!(
            "{resumed} ({kill}): the final manifest differs from the uninterrupted run's"
        ));
    }
    if after.frames != base.frames {
        return Err(format!(
            "{resumed} ({kill}): frames differ from the uninterrupted run's"
        ));
    }
    for (f, bytes) in &at_kill.frames {
        if after.frames.get(f) != Some(bytes) {
            return Err(format!(
                "{resumed} ({kill}): committed frame {f} was lost or changed"
            ));
        }
    }
    let material = std::fs::read(rig.out.join("material.json"))
        .map_err(|e| format!("{resumed} ({kill}): no material.json: {e}"))?;
    if material != base.material {
        return Err(format!(
            "{resumed} ({kill}): material.json differs from the uninterrupted run's"
        ));
    }
    // A rerun would refuse the recording now (it is complete); the stray temporary files of
    // the killed run must be gone or harmless: nothing but committed files and the manifest.
    let stray: Vec<_> = files(&rec)
        .into_keys()
        .filter(|p| {
            let s = p.to_string_lossy();
            s != "manifest.json" && !base.frames.contains_key(s.as_ref())
        })
        .collect();
    if !stray.is_empty() {
        return Err(format!("{resumed} ({kill}): stray files {stray:?}"));
    }
    Ok(Trial {
        kill,
        committed_at_kill: (!finished).then_some(n_at_kill),
    })
}

/// `n` indices spread evenly over `1..=count`, always with the first and the last.
fn spread(count: usize, n: usize) -> Vec<usize> {
    if n == 0 || count == 0 {
        return Vec::new();
    }
    if n >= count {
        return (1..=count).collect();
    }
    let mut v: Vec<usize> = (0..n)
        .map(|i| 1 + i * (count - 1) / (n - 1).max(1))
        .collect();
    v.dedup();
    v
}

fn xorshift(state: &mut u64) -> u64 {
    let mut x = *state;
    x ^= x << 13;
    x ^= x >> 7;
    x ^= x << 17;
    *state = x;
    x
}

#[test]
fn crash_campaign_sigkill_at_every_commit_step_and_at_random_then_resume() {
    let strace_ok = Command::new("strace")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        strace_ok,
        "strace is not installed (.ci/setup installs it): the crash campaign injects its kills with it and cannot run without"
    );
    let t0 = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("src");
    source_recording(&src);
    let sim = peer();
    let rig = Rig {
        config: config(tmp.path()),
        src,
        tty: sim.path().to_string(),
        out: tmp.path().join("run").join("out"),
    };
    std::fs::create_dir_all(tmp.path().join("run")).unwrap();
    let base = baseline(tmp.path(), &rig);

    let setting = std::env::var("SPHEREFIT_CRASH_TRIALS").unwrap_or_default();
    let mut kills = Vec::new();
    let random = if setting == "all" {
        kills.extend((1..=base.fsyncs).map(|n| Kill::Syscall("fsync", n)));
        kills.extend((1..=base.renames).map(|n| Kill::Syscall("rename", n)));
        20
    } else {
        let total: usize = if setting.is_empty() {
            20
        } else {
            setting
                .parse()
                .expect("SPHEREFIT_CRASH_TRIALS: a number or `all`")
        };
        // Two thirds at commit-protocol steps (half fsync, half rename), the rest random.
        let steps = total * 2 / 3;
        kills.extend(
            spread(base.fsyncs, steps / 2)
                .into_iter()
                .map(|n| Kill::Syscall("fsync", n)),
        );
        kills.extend(
            spread(base.renames, steps - steps / 2)
                .into_iter()
                .map(|n| Kill::Syscall("rename", n)),
        );
        total.saturating_sub(kills.len())
    };
    let mut seed = 0x5eed_15u64;
    for _ in 0..random {
        let ms = xorshift(&mut seed) % (base.took.as_millis() as u64).max(1);
        kills.push(Kill::After(Duration::from_millis(ms)));
    }

    let mut results = Vec::new();
    let mut failures = Vec::new();
    for (i, &kill) in kills.iter().enumerate() {
        match trial(&base, &rig, &format!("trial-{i:03}"), kill) {
            Ok(t) => results.push(t),
            Err(e) => failures.push(e),
        }
    }

    let by_kind = |f: &dyn Fn(&Kill) -> bool| kills.iter().filter(|k| f(k)).count();
    let mut at_kill: BTreeMap<usize, usize> = BTreeMap::new();
    for t in &results {
        if let Some(n) = t.committed_at_kill {
            *at_kill.entry(n).or_default() += 1;
        }
    }
    let finished_first = results
        .iter()
        .filter(|t| t.committed_at_kill.is_none())
        .count();
    let first_rename = results
        .iter()
        .any(|t| matches!(t.kill, Kill::Syscall("rename", 1)));
    println!(
        "crash campaign: {} trials: {} at the N-th fsync, {} at the N-th rename, {} at random moments",
        kills.len(),
        by_kind(&|k| matches!(k, Kill::Syscall("fsync", _))),
        by_kind(&|k| matches!(k, Kill::Syscall("rename", _))),
        by_kind(&|k| matches!(k, Kill::After(_))),
    );
    println!(
        "uninterrupted run: {} fsync, {} rename calls, {:.1} s",
        base.fsyncs,
        base.renames,
        base.took.as_secs_f64()
    );
    println!(
        "positions committed when killed (positions: trials): {}; finished before the random kill: {finished_first}",
        at_kill
            .iter()
            .map(|(k, v)| format!("{k}: {v}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "resumed to completion: {} of {}; committed positions lost: {}; committed frames changed: {}; final material.json byte-identical: {} of {}",
        results.len(),
        kills.len(),
        failures.iter().filter(|f| f.contains("lost") || f.contains("prefix")).count(),
        failures.iter().filter(|f| f.contains("frame")).count(),
        results.len(),
        kills.len()
    );
    println!(
        "killed at the first rename (the first manifest, nothing on disk yet) and resumed: {first_rename}; campaign took {:.0} s",
        t0.elapsed().as_secs_f64()
    );
    assert!(
        failures.is_empty(),
        "{} of {} trials failed:\n{}",
        failures.len(),
        kills.len(),
        failures.join("\n")
    );
}
