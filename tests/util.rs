//! Shared helpers for the integration tests, as ripgrep's `tests/util.rs`: run the
//! `spherefit` binary and capture what it did ([`spherefit`], [`Cmd`], [`Output`]),
//! temporary directories to run it in ([`Dir`]), the shared data ([`shared_data`]) and
//! the readers and comparisons several topic modules need.
//!
//! A failing command panics with its whole command line, exit status, stdout and stderr, so
//! a red test says what was run and what it said.
#![allow(dead_code)]
use std::ffi::OsStr;
use std::fmt;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus};

use spherefit::geometry::{Circle, DetectedCircle};

/// The lights issue's (3) bounds, which every test of sphere detection and light calibration
/// checks (tests/lights.rs, tests/synth.rs, tests/accuracy.rs).
pub mod issue3 {
    /// Sphere image centre, pixels.
    pub const TOL_CENTRE_PX: f64 = 0.1;
    /// Sphere image radius, pixels.
    pub const TOL_RADIUS_PX: f64 = 0.2;
    /// Light position error as a fraction of the light's distance.
    pub const TOL_LIGHT_POSITION_FRACTION: f64 = 0.005;
    /// Light intensity, relative per channel.
    pub const TOL_INTENSITY_FRACTION: f64 = 0.01;
}

/// `../shared/data` relative to the workspace root.
pub fn shared_data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

/// The `spherefit` binary built for this test run.
pub fn spherefit_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_spherefit"))
}

/// `spherefit ARGS...`, not run yet.
pub fn spherefit<I, S>(args: I) -> Cmd
where
    I: IntoIterator<Item = S>,
    S: AsRef<OsStr>,
{
    let mut cmd = Cmd {
        cmd: Command::new(spherefit_bin()),
    };
    cmd.args(args);
    cmd
}

/// A `spherefit` command line being built (more arguments with [`Cmd::arg`],
/// [`Cmd::args`]), then run by [`Cmd::ok`], [`Cmd::fails`] or [`Cmd::output`].
pub struct Cmd {
    cmd: Command,
}

impl Cmd {
    /// Appends one argument.
    pub fn arg(&mut self, a: impl AsRef<OsStr>) -> &mut Cmd {
        self.cmd.arg(a);
        self
    }

    /// Sets an environment variable for the run.
    pub fn env(&mut self, key: impl AsRef<OsStr>, value: impl AsRef<OsStr>) -> &mut Cmd {
        self.cmd.env(key, value);
        self
    }

    /// Appends arguments.
    pub fn args<I, S>(&mut self, args: I) -> &mut Cmd
    where
        I: IntoIterator<Item = S>,
        S: AsRef<OsStr>,
    {
        self.cmd.args(args);
        self
    }

    /// The command line, shell-like, for messages.
    pub fn line(&self) -> String {
        std::iter::once(self.cmd.get_program())
            .chain(self.cmd.get_args())
            .map(|a| a.to_string_lossy().into_owned())
            .collect::<Vec<_>>()
            .join(" ")
    }

    /// Runs it and captures stdout, stderr and the status, whatever the status.
    pub fn output(&mut self) -> Output {
        let o = self
            .cmd
            .output()
            .unwrap_or_else(|e| panic!("could not run `{}`: {e}", self.line()));
        Output {
            line: self.line(),
            status: o.status,
            stdout: String::from_utf8_lossy(&o.stdout).into_owned(),
            stderr: String::from_utf8_lossy(&o.stderr).into_owned(),
        }
    }

    /// Runs it; panics, showing everything, unless it exits with success.
    #[track_caller]
    pub fn ok(&mut self) -> Output {
        let o = self.output();
        assert!(o.status.success(), "expected success:\n{o}");
        o
    }

    /// Runs it; panics, showing everything, unless it exits with failure and without a
    /// panic (bad input is an error message and a non-zero exit, never a panic).
    #[track_caller]
    pub fn fails(&mut self) -> Output {
        let o = self.output();
        assert!(!o.status.success(), "expected failure:\n{o}");
        assert!(
            !o.stderr.contains("panicked"),
            "expected an error, not a panic:\n{o}"
        );
        o
    }
}

/// What a run of `spherefit` did.
#[derive(Debug)]
pub struct Output {
    /// The command line.
    pub line: String,
    /// Its exit status.
    pub status: ExitStatus,
    /// Its stdout (lossy UTF-8).
    pub stdout: String,
    /// Its stderr (lossy UTF-8).
    pub stderr: String,
}

impl fmt::Display for Output {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "command: {}\nstatus: {}\n--- stdout ---\n{}\n--- stderr ---\n{}",
            self.line, self.status, self.stdout, self.stderr
        )
    }
}

/// A temporary directory, removed when dropped.
pub struct Dir {
    tmp: tempfile::TempDir,
}

impl Dir {
    /// A new empty directory.
    pub fn new() -> Dir {
        Dir {
            tmp: tempfile::tempdir().expect("create a temporary directory"),
        }
    }

    /// Its path.
    pub fn path(&self) -> &Path {
        self.tmp.path()
    }

    /// `name` inside it.
    pub fn join(&self, name: impl AsRef<Path>) -> PathBuf {
        self.tmp.path().join(name)
    }

    /// Writes `contents` to `name` inside it (parents created) and returns the path.
    pub fn write(&self, name: impl AsRef<Path>, contents: impl AsRef<[u8]>) -> PathBuf {
        let p = self.join(name);
        if let Some(parent) = p.parent() {
            std::fs::create_dir_all(parent)
                .unwrap_or_else(|e| panic!("create {}: {e}", parent.display()));
        }
        std::fs::write(&p, contents).unwrap_or_else(|e| panic!("write {}: {e}", p.display()));
        p
    }
}

/// A new temporary directory with a synthetic recording in it: `scene_toml` written to
/// `DIR/scene.toml`, rendered by `spherefit synth --scene DIR/scene.toml --out DIR/rec
/// EXTRA...`. Returns the directory and the recording's path.
pub fn synth(scene_toml: &str, extra: &[&str]) -> (Dir, PathBuf) {
    let dir = Dir::new();
    let scene = dir.write("scene.toml", scene_toml);
    let rec = dir.join("rec");
    spherefit(["synth", "--scene"])
        .arg(&scene)
        .arg("--out")
        .arg(&rec)
        .args(extra)
        .ok();
    (dir, rec)
}

/// `spherefit replay REC --out OUT EXTRA...`, which must succeed.
pub fn replay(rec: &Path, out: &Path, extra: &[&str]) -> Output {
    spherefit(["replay"])
        .arg(rec)
        .arg("--out")
        .arg(out)
        .args(extra)
        .ok()
}

/// Reads and parses a JSON file; panics naming the file.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A JSON array of three numbers.
pub fn json_vec3(v: &serde_json::Value) -> [f64; 3] {
    [0, 1, 2].map(|i| {
        v[i].as_f64()
            .unwrap_or_else(|| panic!("{v}: not an array of 3 numbers"))
    })
}

/// Reads a `code,g_r,g_g,g_b` response CSV (`spherefit hdr`, `spherefit replay`, the synth
/// truth): per code, (g_r, g_g, g_b). Panics naming the file and line.
pub fn read_response_csv(path: &Path) -> Vec<[f64; 3]> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    text.lines()
        .enumerate()
        .skip(1)
        .map(|(i, l)| {
            let v: Vec<f64> = l
                .split(',')
                .map(|x| {
                    x.trim().parse().unwrap_or_else(|_| {
                        panic!("{}:{}: `{x}` is not a number", path.display(), i + 1)
                    })
                })
                .collect();
            assert_eq!(v.len(), 4, "{}:{}: {l}", path.display(), i + 1);
            [v[1], v[2], v[3]]
        })
        .collect()
}

/// The DiLiGenT ball's true normals (`diligent-ball/Normal_gt_f32le_512x612x3.raw`),
/// row-major, NaN off the ball.
pub fn diligent_ball_normals() -> Vec<[f64; 3]> {
    let path = shared_data().join("diligent-ball/Normal_gt_f32le_512x612x3.raw");
    let raw = std::fs::read(&path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    assert_eq!(raw.len(), 512 * 612 * 3 * 4, "{}", path.display());
    raw.chunks_exact(12)
        .map(|px| {
            core::array::from_fn(|c| {
                f32::from_le_bytes([px[4 * c], px[4 * c + 1], px[4 * c + 2], px[4 * c + 3]]) as f64
            })
        })
        .collect()
}

/// The median (upper middle for an even count) of `v`.
pub fn median(mut v: Vec<f64>) -> f64 {
    assert!(!v.is_empty(), "median of nothing");
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The relative error `|got / want − 1|` that every `TOL_*_REL` / `*_FRACTION` tolerance
/// of these tests bounds: the one approx-equality measure they share.
pub fn rel_err(got: f64, want: f64) -> f64 {
    (got / want - 1.0).abs()
}

/// Panics naming `what` and both values unless `|got − want| ≤ tol` (an absolute
/// tolerance: exact-by-construction values, pixels, millimetres).
#[track_caller]
pub fn assert_near(what: &str, got: f64, want: f64, tol: f64) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: {got} vs {want}, off by {:e} > {tol:e}",
        (got - want).abs()
    );
}

/// How far circle `got` is from the true circle (`cx`, `cy`, `r`): the centre distance and the
/// radius difference `got.r − r`, pixels.
pub fn circle_error(got: &Circle, cx: f64, cy: f64, r: f64) -> (f64, f64) {
    ((got.cx - cx).hypot(got.cy - cy), got.r - r)
}

/// The detection nearest the true circle (`cx`, `cy`, `r`) (matches a true sphere to what a
/// detector found) and its [`circle_error`].
pub fn match_detection(
    found: &[DetectedCircle],
    cx: f64,
    cy: f64,
    r: f64,
) -> (&DetectedCircle, f64, f64) {
    let d = found
        .iter()
        .min_by(|a, b| {
            let da = (a.circle.cx - cx).hypot(a.circle.cy - cy);
            let db = (b.circle.cx - cx).hypot(b.circle.cy - cy);
            da.total_cmp(&db)
        })
        .expect("at least one circle detected");
    let (ce, re) = circle_error(&d.circle, cx, cy, r);
    (d, ce, re)
}

/// A synthetic preset recorded and replayed once per test run, shared by every test that
/// asks for the same (preset, lights, seed): `spherefit synth` of the preset at 1280×960
/// (`--lights N --seed S`) into `recording`, `spherefit replay` into `result`. Kept under
/// cargo's `CARGO_TARGET_TMPDIR` (wiped and remade on first use in a run).
#[derive(Debug)]
pub struct Replayed {
    /// The scene file both were made from.
    pub scene: PathBuf,
    /// The recording (with `truth/`).
    pub recording: PathBuf,
    /// The replay's output directory.
    pub result: PathBuf,
}

/// The scene of the accuracy and render tests: a preset with the camera at 1280×960.
pub fn preset_scene(preset: &str) -> String {
    format!("preset = \"{preset}\"\n[camera]\nwidth = 1280\nheight = 960\n")
}

/// The shared [`Replayed`] fixture of `preset` with `lights` positions and noise seed `seed`.
pub fn replayed(preset: &str, lights: usize, seed: u64) -> &'static Replayed {
    use std::collections::HashMap;
    use std::sync::{Mutex, OnceLock};
    static CACHE: OnceLock<Mutex<HashMap<String, &'static Replayed>>> = OnceLock::new();
    let key = format!("{preset}-{lights}-seed{seed}");
    // Held while a fixture is made, so two tests never make the same one twice.
    let mut cache = CACHE
        .get_or_init(|| Mutex::new(HashMap::new()))
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    if let Some(r) = cache.get(&key) {
        return r;
    }
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("replayed-{key}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("create {}: {e}", dir.display()));
    let scene = dir.join("scene.toml");
    std::fs::write(&scene, preset_scene(preset)).unwrap();
    let recording = dir.join("rec");
    spherefit(["synth", "--scene"])
        .arg(&scene)
        .arg("--out")
        .arg(&recording)
        .args(["--lights", &lights.to_string(), "--seed", &seed.to_string()])
        .ok();
    let result = dir.join("out");
    replay(&recording, &result, &[]);
    let r: &'static Replayed = Box::leak(Box::new(Replayed {
        scene,
        recording,
        result,
    }));
    cache.insert(key, r);
    r
}

/// Non-negative least squares on two unknowns: `argmin wᵀGw − 2hᵀw` over `w ≥ 0` for the
/// symmetric positive semi-definite `g`, by comparing the best point of each support
/// ({}, {0}, {1}, {0, 1}): the exact optimum of this convex problem. The estimator of the
/// tests' true-BRDF weight floors and of the Cornell fit's start.
pub fn nnls2(g: [[f64; 2]; 2], h: [f64; 2]) -> [f64; 2] {
    let cost = |w: [f64; 2]| {
        g[0][0] * w[0] * w[0] + 2.0 * g[0][1] * w[0] * w[1] + g[1][1] * w[1] * w[1]
            - 2.0 * (h[0] * w[0] + h[1] * w[1])
    };
    let mut cands = vec![[0.0, 0.0]];
    if g[0][0] > 0.0 {
        cands.push([(h[0] / g[0][0]).max(0.0), 0.0]);
    }
    if g[1][1] > 0.0 {
        cands.push([0.0, (h[1] / g[1][1]).max(0.0)]);
    }
    let det = g[0][0] * g[1][1] - g[0][1] * g[0][1];
    if det > 0.0 {
        let w = [
            (g[1][1] * h[0] - g[0][1] * h[1]) / det,
            (g[0][0] * h[1] - g[0][1] * h[0]) / det,
        ];
        if w[0] >= 0.0 && w[1] >= 0.0 {
            cands.push(w);
        }
    }
    cands
        .into_iter()
        .filter(|w| w.iter().all(|x| x.is_finite()))
        .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
        .expect("w = 0 is always a candidate")
}

/// The `q` quantile by nearest rank of `v` (sorted in place): the fit's scale convention
/// uses q = 0.995.
pub fn nearest_rank(v: &mut [f64], q: f64) -> f64 {
    assert!(!v.is_empty(), "quantile of nothing");
    v.sort_by(f64::total_cmp);
    let rank = (q * v.len() as f64).ceil() as usize;
    v[rank.clamp(1, v.len()) - 1]
}
