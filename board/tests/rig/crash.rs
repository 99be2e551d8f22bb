//! The crash campaign (issue 15 item 3): `spherefit-rig` killed with SIGKILL, then
//! `--resume`d, over and over.
//!
//! Kill points:
//! * the N-th `fsync` and the N-th `rename` of the run (every commit-protocol step: each
//!   frame's fsync and rename, each directory fsync, the manifest's fsync and rename, the
//!   outputs'), by the test kit's LD_PRELOAD shim `tests/kit/shim/crashpoint.c` (built here
//!   with `cc`): the process gets SIGKILL on entering that call, before it runs, as in a
//!   power cut just before it. The hook is outside the binary (CI checks the release binary
//!   holds no test support). (`strace -e inject=…:signal=KILL` does the same, but ptrace stops the
//!   rig at every syscall, and with `--seccomp-bpf` strace 6.1 drops the signal.)
//! * random moments of the run (SIGKILL after a delay drawn from a seeded xorshift over the
//!   uninterrupted run's duration).
//!
//! Per trial, after the kill: whatever manifest is on disk must read back and list a prefix
//! of the uninterrupted run's positions, each frame it names byte-identical to that run's;
//! then `--resume` must exit 0 with the uninterrupted run's manifest (so no committed
//! position was lost or changed), every frame byte-identical and `material.json` byte for
//! byte the same.
//!
//! `SPHEREFIT_CRASH_TRIALS=N` sets the number of trials (default 20, as CI runs it: the
//! issue's short campaign: 158 s here, 10 trials 84 s);
//! `SPHEREFIT_CRASH_TRIALS=all` kills at every fsync and every rename plus 20 random
//! moments. `tests/crash/campaign.sh` runs the long campaign and prints the figures.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use spherefit_board::storage::Manifest;

use super::*;

/// Image size of the campaign's source recording.
const CRASH_W: u32 = 320;
const CRASH_H: u32 = 240;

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

/// The uninterrupted run.
struct Baseline {
    manifest: Manifest,
    frames: BTreeMap<String, Vec<u8>>,
    material: Vec<u8>,
    fsyncs: usize,
    renames: usize,
    took: Duration,
}

/// Builds the crashpoint shim into `dir`.
fn build_shim(dir: &Path) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/kit/shim/crashpoint.c");
    let lib = dir.join("libcrashpoint.so");
    let o = Command::new("cc")
        .args(["-shared", "-fPIC", "-O2", "-o"])
        .arg(&lib)
        .arg(&src)
        .arg("-ldl")
        .output()
        .expect("cc (the C compiler cargo links with) is needed to build the crashpoint shim");
    assert!(
        o.status.success(),
        "cc {}: {}",
        src.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    lib
}

fn baseline(dir: &Path, rig: &Rig, shim: &Path) -> Baseline {
    let log = dir.join("baseline.calls");
    let mut c = rig.command(false);
    c.env("LD_PRELOAD", shim).env("SPHEREFIT_CRASH_LOG", &log);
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
    let calls = std::fs::read(&log).unwrap();
    let rec = rig.out.join("recording");
    let c = committed(&rec).unwrap();
    let manifest = c.manifest.expect("the uninterrupted run wrote no manifest");
    assert_eq!(manifest.positions.len(), 7);
    let count = |k: u8| calls.iter().filter(|&&b| b == k).count();
    let (fsyncs, renames) = (count(b'f'), count(b'r'));
    // Each position: its frames' fsyncs and renames, and the commit's.
    assert!(
        fsyncs >= 7 * 6 && renames >= 7 * 6,
        "{fsyncs} fsync, {renames} rename: the shim saw too few"
    );
    Baseline {
        frames: c.frames,
        manifest,
        material: std::fs::read(rig.out.join("material.json")).unwrap(),
        fsyncs,
        renames,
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
fn trial(base: &Baseline, rig: &Rig, shim: &Path, name: &str, kill: Kill) -> Result<Trial, String> {
    let _ = std::fs::remove_dir_all(&rig.out);
    let (status, finished) = match kill {
        Kill::Syscall(call, n) => {
            let mut c = rig.command(false);
            c.env("LD_PRELOAD", shim)
                .env("SPHEREFIT_CRASH_AT", format!("{}:{n}", &call[..1]));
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
    let t0 = Instant::now();
    let tmp = tempfile::tempdir().unwrap();
    let shim = build_shim(tmp.path());
    let src = tmp.path().join("src");
    // Smaller than the other tests' (the campaign runs the session ~1.5 times per trial);
    // still large enough that the layout is found and a material is fitted.
    source_recording_sized(&src, CRASH_W, CRASH_H);
    let sim = peer();
    let rig = Rig {
        config: config(tmp.path()),
        src,
        tty: sim.path().to_string(),
        out: tmp.path().join("run").join("out"),
    };
    std::fs::create_dir_all(tmp.path().join("run")).unwrap();
    let base = baseline(tmp.path(), &rig, &shim);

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
    let mut seed = 0x005e_ed15_u64;
    for _ in 0..random {
        let ms = xorshift(&mut seed) % (base.took.as_millis() as u64).max(1);
        kills.push(Kill::After(Duration::from_millis(ms)));
    }

    let mut results = Vec::new();
    let mut failures = Vec::new();
    for (i, &kill) in kills.iter().enumerate() {
        match trial(&base, &rig, &shim, &format!("trial-{i:03}"), kill) {
            Ok(t) => {
                let at = t
                    .committed_at_kill
                    .map_or("finished first".to_string(), |n| format!("{n} committed"));
                println!(
                    "trial-{i:03} {kill}: {at}; resumed: same manifest, frames, material.json"
                );
                results.push(t)
            }
            Err(e) => {
                println!("trial-{i:03} {kill}: FAILED: {e}");
                failures.push(e)
            }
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
