//! Issue 15, item 2: the damaged-input corpus, run in full against the built binaries.
//!
//! The cases are generated at test time by `spherefit_testkit::corpus::generate` (manifests,
//! frames, merged EXRs, times files, photometric sets, rig configs, calibration files; see
//! `tests/data/corpus/README.md`), each in its own directory with `in/` and `out/`. Every
//! case runs as a child process (`spherefit`, or `spherefit-rig` when it is built next to
//! it: `target/<profile>/spherefit-rig`, as `cargo test --workspace` builds it; otherwise
//! the rig cases run the rig's own config loader, `Config::load`, in a thread) with its
//! working directory in the case and a time bound, killed when it runs out. Per case it
//! asserts: no panic (exit 101 or "panicked"), no abort (death by a signal), no hang (the
//! bound), no write outside `out/` (the case directory and the corpus root are snapshotted
//! before and after), inputs unchanged (every file's bytes hashed before and after), and
//! the expected outcome. One table of counts is printed at the end.

use std::collections::BTreeMap;
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use spherefit_testkit::corpus::{self, Case, Expect, Tool};

use crate::util::{spherefit_bin, Dir};

/// Longest a case may run. Every case is a few kilobytes; the slowest valid one takes well
/// under a second, so this only catches hangs.
const CASE_TIMEOUT: Duration = Duration::from_secs(20);

/// What a path is, for the snapshots: the file type and, for regular files, size and a hash
/// of the bytes; symlinks by their target.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Entry {
    File(u64, u64),
    Dir,
    Link(PathBuf),
    Other(&'static str),
}

fn hash_file(p: &Path) -> u64 {
    let bytes = std::fs::read(p).unwrap_or_else(|e| panic!("hash {}: {e}", p.display()));
    let mut h = std::collections::hash_map::DefaultHasher::new();
    bytes.hash(&mut h);
    h.finish()
}

/// Every path under `root` except under `skip`, never following a symlink and never reading
/// a FIFO or device.
fn snapshot(root: &Path, skip: Option<&Path>, out: &mut BTreeMap<PathBuf, Entry>) {
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        if Some(p.as_path()) == skip {
            continue;
        }
        let m = std::fs::symlink_metadata(&p).expect("lstat");
        let ft = m.file_type();
        let entry = if ft.is_symlink() {
            Entry::Link(std::fs::read_link(&p).unwrap_or_default())
        } else if ft.is_dir() {
            snapshot(&p, skip, out);
            Entry::Dir
        } else if ft.is_file() {
            Entry::File(m.len(), hash_file(&p))
        } else {
            Entry::Other("special file")
        };
        out.insert(p, entry);
    }
}

/// How one case ended.
#[derive(Debug, Default)]
struct Verdict {
    panicked: bool,
    aborted: bool,
    hung: bool,
    wrote_outside: Vec<PathBuf>,
    inputs_changed: Vec<PathBuf>,
    outcome_wrong: Option<String>,
    elapsed: Duration,
    /// Exit status and the message's last line, for the per-case listing.
    said: String,
}

/// The `spherefit` under test: this build's, or `SPHEREFIT_CORPUS_BIN` (to see how another
/// build, e.g. the one before a fix, fares on the same corpus).
fn tool_bin() -> PathBuf {
    std::env::var_os("SPHEREFIT_CORPUS_BIN").map_or_else(spherefit_bin, PathBuf::from)
}

/// `spherefit-rig` next to the `spherefit` under test, if it was built.
fn rig_bin() -> Option<PathBuf> {
    let p = tool_bin().with_file_name("spherefit-rig");
    p.exists().then_some(p)
}

fn expand(args: &[String], case: &Case) -> Vec<String> {
    let (i, o) = (case.dir.join("in"), case.dir.join("out"));
    args.iter()
        .map(|a| {
            a.replace("{in}", &i.display().to_string())
                .replace("{out}", &o.display().to_string())
        })
        .collect()
}

/// Runs `bin args` in `cwd` with the time bound: (exit code, signal, stdout, stderr, hung).
fn run_bounded(
    bin: &Path,
    args: &[String],
    cwd: &Path,
    logs: &Path,
) -> (Option<i32>, Option<i32>, String, String, bool) {
    use std::os::unix::process::ExitStatusExt;
    let (so, se) = (logs.with_extension("stdout"), logs.with_extension("stderr"));
    let mut child = Command::new(bin)
        .args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&so).unwrap())
        .stderr(std::fs::File::create(&se).unwrap())
        .env("RUST_BACKTRACE", "0")
        .spawn()
        .unwrap_or_else(|e| panic!("spawn {}: {e}", bin.display()));
    let t0 = Instant::now();
    let (status, hung) = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break (Some(st), false);
        }
        if t0.elapsed() > CASE_TIMEOUT {
            let _ = child.kill();
            let _ = child.wait();
            break (None, true);
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let read =
        |p: &Path| String::from_utf8_lossy(&std::fs::read(p).unwrap_or_default()).into_owned();
    (
        status.and_then(|s| s.code()),
        status.and_then(|s| s.signal()),
        read(&so),
        read(&se),
        hung,
    )
}

/// The rig's config loader in a thread (when the rig binary is not built): the same code
/// the binary runs first, so the same errors, with panics caught and a time bound.
fn run_rig_in_process(args: &[String]) -> (Option<i32>, Option<i32>, String, String, bool) {
    let path = PathBuf::from(&args[1]);
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let r = std::panic::catch_unwind(|| spherefit_board::app::Config::load(&path));
        let _ = tx.send(r);
    });
    match rx.recv_timeout(CASE_TIMEOUT) {
        Err(_) => (None, None, String::new(), String::new(), true),
        Ok(Err(_)) => (Some(101), None, String::new(), "panicked".into(), false),
        Ok(Ok(Err(e))) => (
            Some(1),
            None,
            String::new(),
            format!("spherefit-rig: {e}"),
            false,
        ),
        // A valid config: the binary would go on to open the devices and fail at the arm.
        Ok(Ok(Ok(cfg))) => (
            Some(1),
            None,
            String::new(),
            format!("config ok; arm {:?}", cfg.arm.grbl),
            false,
        ),
    }
}

fn run_case(case: &Case, root: &Path, logs: &Path) -> Verdict {
    let out_dir = case.dir.join("out");
    let mut before = BTreeMap::new();
    snapshot(&case.dir, Some(&out_dir), &mut before);
    let mut root_before = BTreeMap::new();
    snapshot_top(root, &mut root_before);
    let args = expand(&case.args, case);
    let t0 = Instant::now();
    let (code, signal, stdout, stderr, hung) = match case.tool {
        Tool::Spherefit => run_bounded(&tool_bin(), &args, &case.dir, &logs.join(&case.name)),
        Tool::Rig => match rig_bin() {
            Some(bin) => run_bounded(&bin, &args, &case.dir, &logs.join(&case.name)),
            None => run_rig_in_process(&args),
        },
    };
    let mut v = Verdict {
        elapsed: t0.elapsed(),
        hung,
        aborted: signal.is_some() && !hung,
        panicked: code == Some(101) || stderr.contains("panicked"),
        ..Verdict::default()
    };
    let mut after = BTreeMap::new();
    snapshot(&case.dir, Some(&out_dir), &mut after);
    for (p, e) in &before {
        if after.get(p) != Some(e) {
            v.inputs_changed.push(p.clone());
        }
    }
    for p in after.keys() {
        if !before.contains_key(p) {
            v.wrote_outside.push(p.clone());
        }
    }
    let mut root_after = BTreeMap::new();
    snapshot_top(root, &mut root_after);
    for p in root_after.keys() {
        if !root_before.contains_key(p) {
            v.wrote_outside.push(p.clone());
        }
    }
    v.said = format!(
        "exit {code:?}{}: {}",
        signal.map_or(String::new(), |s| format!(" signal {s}")),
        stderr
            .lines()
            .rfind(|l| !l.trim().is_empty())
            .or_else(|| stdout.lines().rfind(|l| !l.trim().is_empty()))
            .unwrap_or("")
    );
    let said = || format!("exit {code:?} signal {signal:?}\nstdout: {stdout}\nstderr: {stderr}");
    v.outcome_wrong = match (&case.expect, code) {
        (_, None) => Some(format!("no exit status; {}", said())),
        (
            Expect::Ok {
                stdout: want,
                absent,
                present,
            },
            Some(0),
        ) => {
            let mut wrong = Vec::new();
            for w in want {
                if !stdout.contains(w.as_str()) {
                    wrong.push(format!("stdout lacks {w:?}"));
                }
            }
            for a in absent {
                if out_dir.join(a).exists() {
                    wrong.push(format!("out/{a} exists"));
                }
            }
            for p in present {
                if !out_dir.join(p).exists() {
                    wrong.push(format!("out/{p} is missing"));
                }
            }
            (!wrong.is_empty()).then(|| format!("{}; {}", wrong.join(", "), said()))
        }
        (Expect::Ok { .. }, Some(_)) => Some(format!("expected success; {}", said())),
        (Expect::Err(want), Some(c)) if c != 0 => {
            let line = stderr.lines().last().unwrap_or("");
            let missing: Vec<_> = want
                .iter()
                .filter(|w| !stderr.contains(w.as_str()))
                .collect();
            if !missing.is_empty() {
                Some(format!("error lacks {missing:?}; {}", said()))
            } else if line.is_empty() {
                Some(format!("no error message; {}", said()))
            } else {
                None
            }
        }
        (Expect::Err(_), Some(_)) => Some(format!("expected an error; {}", said())),
    };
    v
}

/// The corpus root's own entries (not recursing: the cases are checked one by one).
fn snapshot_top(root: &Path, out: &mut BTreeMap<PathBuf, Entry>) {
    if let Ok(entries) = std::fs::read_dir(root) {
        for e in entries.flatten() {
            out.insert(e.path(), Entry::Dir);
        }
    }
}

#[test]
fn issue15_damaged_input_corpus_every_case_a_clear_error_or_a_defined_result() {
    let tmp = Dir::new();
    // SPHEREFIT_CORPUS_KEEP=DIR: generate (and run) the corpus in DIR and leave it there,
    // to look at the cases or seed the fuzz targets with them.
    let root =
        std::env::var_os("SPHEREFIT_CORPUS_KEEP").map_or_else(|| tmp.join("corpus"), PathBuf::from);
    let t0 = Instant::now();
    let cases = corpus::generate(&root);
    let generated = t0.elapsed();
    let logs = tmp.join("logs");
    std::fs::create_dir_all(&logs).unwrap();
    // Two workers (the CI machine has two cores); each case is independent.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(usize, Verdict)> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|_| {
                s.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                        let Some(case) = cases.get(i) else { break };
                        mine.push((i, run_case(case, &root, &logs)));
                    }
                    mine
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().expect("a corpus worker"))
            .collect()
    });
    let mut results = results;
    results.sort_by_key(|(i, _)| *i);
    assert_eq!(results.len(), cases.len());

    // The table: per format and in total.
    let mut formats: BTreeMap<&str, [usize; 7]> = BTreeMap::new();
    let mut failures = Vec::new();
    let mut slowest = (Duration::ZERO, "");
    for (i, v) in &results {
        let c = &cases[*i];
        let row = formats.entry(c.format).or_default();
        row[0] += 1;
        row[1] += v.panicked as usize;
        row[2] += v.aborted as usize;
        row[3] += v.hung as usize;
        row[4] += !v.wrote_outside.is_empty() as usize;
        row[5] += !v.inputs_changed.is_empty() as usize;
        row[6] += v.outcome_wrong.is_some() as usize;
        if v.elapsed > slowest.0 {
            slowest = (v.elapsed, &c.name);
        }
        let bad = v.panicked
            || v.aborted
            || v.hung
            || !v.wrote_outside.is_empty()
            || !v.inputs_changed.is_empty()
            || v.outcome_wrong.is_some();
        if bad {
            failures.push(format!(
                "{}: panicked {} aborted {} hung {} wrote outside {:?} inputs changed {:?}\n    {}",
                c.name,
                v.panicked,
                v.aborted,
                v.hung,
                v.wrote_outside,
                v.inputs_changed,
                v.outcome_wrong.as_deref().unwrap_or("outcome as expected")
            ));
        }
    }
    // SPHEREFIT_CORPUS_VERBOSE=1: every case and what it said.
    if std::env::var_os("SPHEREFIT_CORPUS_VERBOSE").is_some() {
        for (i, v) in &results {
            println!("{:<55} {}", cases[*i].name, v.said);
        }
    }
    let mut total = [0usize; 7];
    println!(
        "corpus ({} cases, generated in {:.2} s, run in {:.2} s; rig cases through {}; slowest case {} {:.2} s)",
        cases.len(),
        generated.as_secs_f64(),
        (t0.elapsed() - generated).as_secs_f64(),
        rig_bin().map_or("Config::load in-process (spherefit-rig not built)".into(), |p| p.display().to_string()),
        slowest.1,
        slowest.0.as_secs_f64()
    );
    println!(
        "{:<12} {:>5} {:>7} {:>6} {:>5} {:>14} {:>14} {:>13}",
        "format",
        "cases",
        "panics",
        "aborts",
        "hangs",
        "writes outside",
        "inputs changed",
        "wrong outcome"
    );
    for (f, row) in &formats {
        for (t, r) in total.iter_mut().zip(row) {
            *t += r;
        }
        println!(
            "{f:<12} {:>5} {:>7} {:>6} {:>5} {:>14} {:>14} {:>13}",
            row[0], row[1], row[2], row[3], row[4], row[5], row[6]
        );
    }
    println!(
        "{:<12} {:>5} {:>7} {:>6} {:>5} {:>14} {:>14} {:>13}",
        "total", total[0], total[1], total[2], total[3], total[4], total[5], total[6]
    );
    assert!(cases.len() >= 100, "the issue asks for at least 100 cases");
    for f in [
        "manifest",
        "frame",
        "exr",
        "times",
        "photometric",
        "rig-config",
        "calibration",
    ] {
        assert!(formats.contains_key(f), "no case for {f}");
    }
    assert!(
        failures.is_empty(),
        "{} of {} corpus cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}
