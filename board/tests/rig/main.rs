//! The `spherefit-rig` binary itself (built by cargo for this test, the same code as the
//! appliance), driven as a technician or a failing machine would: a replay camera
//! (`--camera replay:SRC`, a synthetic stripes recording), the test kit's GRBL peer on a
//! pseudo-terminal (`--arm grbl:PTY`), status lines on stdout.
//!
//! * [`crash`]: the crash campaign (issue 15 item 3): the rig killed with SIGKILL at random
//!   moments and at the N-th `fsync`/`rename` of the commit protocol (injected from outside
//!   by an LD_PRELOAD shim, so nothing of the hook is in the binary), then
//!   `--resume`d; nothing committed may be lost or changed, and the final `material.json`
//!   must be the uninterrupted run's, byte for byte.
//! * [`faults`]: the device seams (issue 15 items 1 and 4): a controller that goes silent
//!   mid-move, SIGTERM during each wait and during the replay phase of `--resume`, and the
//!   fault table (the test kit's fault wrappers on the GRBL link and the camera, a full
//!   disk), each case ending in a safe stop and a `--resume` that completes.

mod crash;
mod faults;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use spherefit_board::storage::{read_manifest, Manifest};
use spherefit_host::synth::{render, write, Preset, Scene};
use spherefit_testkit::grbl_peer::{GrblPeer, PeerConfig};

/// Image size of the source recording (as tests/session.rs: the layout is found, the fits
/// stay quick).
const W: u32 = 480;
const H: u32 = 360;

/// The binary under test.
fn rig_bin() -> &'static str {
    env!("CARGO_BIN_EXE_spherefit-rig")
}

/// The synthetic stripes recording: 7 positions × 5 exposures, W×H.
fn source_recording(dir: &Path) {
    source_recording_sized(dir, W, H);
}

/// The stripes recording at another size.
fn source_recording_sized(dir: &Path, w: u32, h: u32) {
    let scene = Scene::preset(Preset::Stripes).with_size(w, h);
    let r = render(&scene, scene.seed);
    write(&scene, &r, dir).unwrap();
}

/// A GRBL with switches, as rig-pi.toml expects (`home = true`, work origin −100), fast.
fn peer() -> GrblPeer {
    GrblPeer::spawn(PeerConfig {
        rate_per_s: 2000.0,
        ..PeerConfig::with_switches()
    })
    .unwrap()
}

/// rig-pi.toml as it is, without its console tty (status lines on stdout, the session
/// starts at once) and with a short settle time.
fn config(dir: &Path) -> PathBuf {
    let pi =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("rig-pi.toml")).unwrap();
    let mut text = String::new();
    let mut in_console = false;
    for line in pi.lines() {
        if line.starts_with('[') {
            in_console = line.trim() == "[console]";
        }
        if in_console {
            continue;
        }
        if line.starts_with("settle_ms") {
            text.push_str("settle_ms = 20\n");
        } else if line.starts_with("materials") {
            // K fixed: these tests are about the commit protocol and the devices, and the
            // K = 1..4 selection would triple the fit's cost in every run (the crash
            // campaign runs the session ~1.5 times per trial).
            text.push_str("materials = 2\n");
        } else {
            text.push_str(line);
            text.push('\n');
        }
    }
    assert!(
        text.contains("settle_ms = 20") && text.contains("materials = 2"),
        "rig-pi.toml has no settle_ms or no materials"
    );
    let path = dir.join("rig.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// One rig session's command line.
struct Rig {
    config: PathBuf,
    src: PathBuf,
    tty: String,
    out: PathBuf,
}

impl Rig {
    fn command(&self, resume: bool) -> Command {
        let mut c = Command::new(rig_bin());
        self.args(&mut c, resume);
        c
    }
    fn args(&self, c: &mut Command, resume: bool) {
        c.arg("--config")
            .arg(&self.config)
            .arg("--camera")
            .arg(format!("replay:{}", self.src.display()))
            .arg("--arm")
            .arg(format!("grbl:{}", self.tty))
            .arg("--out")
            .arg(&self.out);
        if resume {
            c.arg("--resume");
        }
    }
    /// Starts `cmd` with stdin closed and stdout/stderr into files `name.out` / `name.err`
    /// next to OUT.
    fn spawn(&self, mut cmd: Command, name: &str) -> Child {
        let log = |ext: &str| {
            std::fs::File::create(self.out.with_file_name(format!("{name}.{ext}"))).unwrap()
        };
        cmd.stdin(Stdio::null())
            .stdout(log("out"))
            .stderr(log("err"))
            .spawn()
            .unwrap()
    }
    fn log(&self, name: &str) -> String {
        let read = |ext: &str| {
            std::fs::read_to_string(self.out.with_file_name(format!("{name}.{ext}")))
                .unwrap_or_default()
        };
        format!(
            "--- stdout\n{}--- stderr\n{}",
            tail(&read("out")),
            read("err")
        )
    }
}

fn tail(s: &str) -> String {
    let lines: Vec<&str> = s.lines().collect();
    let from = lines.len().saturating_sub(15);
    lines[from..].iter().map(|l| format!("{l}\n")).collect()
}

/// Waits for `child` at most `limit`; kills it and panics if it is still running.
fn wait(child: &mut Child, limit: Duration, what: &str) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!("{what}: still running after {limit:?} (hang)");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Every file of a recording (relative path → bytes), the manifest's temporary file
/// excepted.
fn files(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut m = BTreeMap::new();
    fn walk(root: &Path, d: &Path, m: &mut BTreeMap<PathBuf, Vec<u8>>) {
        let Ok(rd) = std::fs::read_dir(d) else { return };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, m);
            } else {
                m.insert(
                    p.strip_prefix(root).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    walk(dir, dir, &mut m);
    m
}

/// The committed part of a recording: its manifest (if one is there) and the bytes of
/// every frame it names.
struct Committed {
    manifest: Option<Manifest>,
    frames: BTreeMap<String, Vec<u8>>,
}

fn committed(rec: &Path) -> Result<Committed, String> {
    if !rec.join("manifest.json").exists() {
        return Ok(Committed {
            manifest: None,
            frames: BTreeMap::new(),
        });
    }
    let m = read_manifest(rec).map_err(|e| format!("committed manifest unreadable: {e}"))?;
    let mut frames = BTreeMap::new();
    for p in &m.positions {
        for f in &p.frames {
            let bytes = std::fs::read(rec.join(&f.file))
                .map_err(|e| format!("committed frame {} missing: {e}", f.file))?;
            frames.insert(f.file.clone(), bytes);
        }
    }
    Ok(Committed {
        manifest: Some(m),
        frames,
    })
}
