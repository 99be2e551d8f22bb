//! The pipeline's cost per light and its latency (issue 12 items 2 and 3), measured on
//! `spherefit replay`'s own path: synthetic `stripes` recordings replayed in-process through
//! [`Pipeline`] with the recording's replay devices, the camera wrapped so that every
//! frame's hand-over is timestamped.
//!
//!   cargo bench -p spherefit-host --bench pipeline
//!   SPHEREFIT_BENCH_LIGHTS="7 14" SPHEREFIT_BENCH_SIZES=640x480 cargo bench ... # fewer
//!   SPHEREFIT_BENCH_MATERIALS="2" ...            # K values (`auto` = --materials auto)
//!   SPHEREFIT_BENCH_DIR=DIR ...                  # keep the recordings in DIR and reuse them
//!
//! Per case (size × lights × K):
//! - **per light**: from the last frame of position k handed over by the camera to the end
//!   of position k's processing (bracket merge, `hdr/` EXR, layout, light calibration, fit
//!   update): mean, the mean over the lights after the layout settled (the last rebuild
//!   before the last light), and the slowest;
//! - **latency**: from the last frame handed over to `material.json` written (its mtime),
//!   and to the end of all outputs;
//! - per-light cost against the first (smallest) light count of the same size and K, and
//!   per (pixel × light) against the first size: the baselines printed in the same run.
//!
//! Recordings are rendered first (a few seconds per light at 1280×960) and are not timed.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use spherefit::fit::FitConfig;
use spherefit_board::device::{Camera, CameraInfo, DeviceError, Frame};
use spherefit_board::session::{Event, NoJournal, Observer, Outcome, Pipeline, Plan, ResponsePlan};
use spherefit_board::storage::{replay, FitUpdateKind};
use spherefit_host::synth::{self as synth, Scene};

/// The camera under test, with the moment each frame is handed over.
struct Timed<C> {
    inner: C,
    last_frame: Option<(Instant, SystemTime)>,
}

impl<C: Camera> Camera for Timed<C> {
    fn info(&self) -> CameraInfo {
        self.inner.info()
    }
    fn begin_position(
        &mut self,
        k: usize,
        commanded: f64,
        settled_at: Option<Duration>,
    ) -> Result<(), DeviceError> {
        self.inner.begin_position(k, commanded, settled_at)
    }
    fn set_exposure(&mut self, seconds: f64) -> Result<f64, DeviceError> {
        self.inner.set_exposure(seconds)
    }
    fn capture(&mut self, consume: &mut dyn FnMut(&Frame<'_>)) -> Result<(), DeviceError> {
        let last = &mut self.last_frame;
        self.inner.capture(&mut |f| {
            *last = Some((Instant::now(), SystemTime::now()));
            consume(f)
        })
    }
}

/// When each position started (`Event::Position`: the previous position's processing is
/// over).
#[derive(Default)]
struct Clock {
    position: Vec<Instant>,
}

impl Observer for Clock {
    fn event(&mut self, e: &Event<'_>) {
        if let Event::Position { .. } = e {
            self.position.push(Instant::now());
        }
    }
}

struct Case {
    width: u32,
    height: u32,
    lights: usize,
    materials: Option<usize>,
}

struct Figures {
    per_light: f64,
    settled_per_light: f64,
    settled_lights: usize,
    max_per_light: f64,
    latency_material: f64,
    latency_outputs: f64,
    target_points: usize,
}

fn recording(root: &Path, width: u32, height: u32, lights: usize) -> PathBuf {
    let dir = root.join(format!("stripes-{width}x{height}-{lights}"));
    if dir.join("manifest.json").is_file() {
        return dir;
    }
    let scene_file = root.join(format!("stripes-{width}x{height}.toml"));
    std::fs::write(
        &scene_file,
        format!("preset = \"stripes\"\n[camera]\nwidth = {width}\nheight = {height}\n"),
    )
    .expect("write the scene");
    let mut scene = Scene::named(&scene_file.display().to_string()).expect("scene");
    scene.set_light_count(lights);
    scene.validate().expect("scene");
    let t = Instant::now();
    let rendered = synth::render(&scene, scene.seed);
    synth::write(&scene, &rendered, &dir).expect("write the recording");
    eprintln!(
        "rendered {} ({:.0} s, not timed below)",
        dir.display(),
        t.elapsed().as_secs_f64()
    );
    dir
}

fn run(rec: &Path, out: &Path, materials: Option<usize>) -> Figures {
    let (camera, mut arm, manifest) = replay::open(rec).expect("open the recording");
    let (positions, exposures_s) = replay::plan_of(&manifest);
    let n = positions.len();
    let plan = Plan {
        adaptive: None,
        response: ResponsePlan::default_for(manifest.header.camera.bit_depth),
        positions,
        exposures_s,
        fit: match materials {
            None => FitConfig::default(),
            Some(k) => FitConfig {
                materials: k,
                select: None,
                ..FitConfig::default()
            },
        },
    };
    let _ = std::fs::remove_dir_all(out);
    let mut pipeline = Pipeline::new(manifest.header.clone(), plan, out).expect("pipeline");
    let mut camera = Timed {
        inner: camera,
        last_frame: None,
    };
    let mut clock = Clock::default();
    pipeline.home(&mut arm, &mut clock).expect("home");
    // Position k's processing ends where position k + 1 begins; the last one's where the
    // outputs are written. `run_to` the last position but one, then the last alone, so
    // the last frame's hand-over is known.
    let mut last_frames = Vec::with_capacity(n);
    for k in 0..n {
        let done = pipeline
            .run_to(k + 1, &mut camera, &mut arm, &mut NoJournal, &mut clock)
            .expect("replay");
        assert!(
            matches!(done, Outcome::Completed),
            "the replay completes position {k}"
        );
        last_frames.push(camera.last_frame.expect("a frame was captured"));
    }
    let ended = Instant::now();
    let material = std::fs::metadata(out.join("material.json"))
        .and_then(|m| m.modified())
        .expect("material.json written");
    let (last_instant, last_system) = *last_frames.last().expect("positions");
    let latency_material = material
        .duration_since(last_system)
        .unwrap_or_default()
        .as_secs_f64();
    let latency_outputs = (ended - last_instant).as_secs_f64();
    // Per light: last frame of k → the next position's start (k < n − 1).
    let per: Vec<f64> = (0..n - 1)
        .map(|k| (clock.position[k + 1] - last_frames[k].0).as_secs_f64())
        .collect();
    // Where the layout settled: the first light after which every update was incremental.
    let history = pipeline.history();
    let settled = history[..n - 1]
        .iter()
        .rposition(|u| !matches!(u.kind, FitUpdateKind::Incremental))
        .map_or(0, |i| i + 1);
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    let settled_part: Vec<f64> = per[settled..].to_vec();
    Figures {
        per_light: mean(&per),
        settled_per_light: mean(&settled_part),
        settled_lights: settled_part.len(),
        max_per_light: per.iter().fold(0.0f64, |m, &v| m.max(v)),
        latency_material,
        latency_outputs,
        target_points: pipeline.fitter().map_or(0, |(f, _)| f.points().len()),
    }
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else is taken from the command line.
    let env = |k: &str, d: &str| std::env::var(k).unwrap_or_else(|_| d.into());
    let lights: Vec<usize> = env("SPHEREFIT_BENCH_LIGHTS", "7 12 14 28")
        .split_whitespace()
        .map(|s| s.parse().expect("SPHEREFIT_BENCH_LIGHTS: numbers"))
        .collect();
    let sizes: Vec<(u32, u32)> = env("SPHEREFIT_BENCH_SIZES", "640x480 1280x960")
        .split_whitespace()
        .map(|s| {
            s.split_once('x')
                .and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?)))
                .expect("SPHEREFIT_BENCH_SIZES: WIDTHxHEIGHT ...")
        })
        .collect();
    let materials: Vec<Option<usize>> = env("SPHEREFIT_BENCH_MATERIALS", "2 auto")
        .split_whitespace()
        .map(|s| match s {
            "auto" => None,
            k => Some(
                k.parse()
                    .expect("SPHEREFIT_BENCH_MATERIALS: numbers or auto"),
            ),
        })
        .collect();
    let tmp;
    let root = match std::env::var_os("SPHEREFIT_BENCH_DIR") {
        Some(d) => PathBuf::from(d),
        None => {
            tmp = tempfile::tempdir().expect("temporary directory");
            tmp.path().to_path_buf()
        }
    };
    std::fs::create_dir_all(&root).expect("bench directory");
    let mut cases = Vec::new();
    for &(width, height) in &sizes {
        for &m in &materials {
            for &l in &lights {
                cases.push(Case {
                    width,
                    height,
                    lights: l,
                    materials: m,
                });
            }
        }
    }
    for c in &cases {
        recording(&root, c.width, c.height, c.lights);
    }
    println!(
        "load average {} on {} cores (stripes, 5 exposures per light; times in s)",
        std::fs::read_to_string("/proc/loadavg")
            .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
            .unwrap_or_default(),
        std::thread::available_parallelism().map_or(0, |n| n.get())
    );
    println!(
        "{:>9} {:>5} {:>6} {:>7} {:>9} {:>10} {:>8} {:>7} {:>9} {:>9} {:>8} {:>11}",
        "size",
        "K",
        "lights",
        "points",
        "per light",
        "settled(n)",
        "max",
        "/first",
        "latency",
        "outputs",
        "<= 1 s",
        "per px·light"
    );
    let mut first_light: Vec<((u32, Option<usize>), f64)> = Vec::new();
    let mut first_size: Vec<((usize, Option<usize>), f64)> = Vec::new();
    for c in &cases {
        let rec = recording(&root, c.width, c.height, c.lights);
        let out = root.join(format!(
            "out-{}x{}-{}-{}",
            c.width,
            c.height,
            c.lights,
            c.materials.map_or("auto".to_string(), |k| k.to_string())
        ));
        let f = run(&rec, &out, c.materials);
        let key = (c.width, c.materials);
        let base = match first_light.iter().find(|(k, _)| *k == key) {
            Some((_, b)) => *b,
            None => {
                first_light.push((key, f.per_light));
                f.per_light
            }
        };
        // Per (target point × light), against the first size at the same lights and K.
        let unit = f.per_light / f.target_points.max(1) as f64;
        let skey = (c.lights, c.materials);
        let sbase = match first_size.iter().find(|(k, _)| *k == skey) {
            Some((_, b)) => *b,
            None => {
                first_size.push((skey, unit));
                unit
            }
        };
        let settled = if f.settled_lights == 0 {
            "-".to_string()
        } else {
            format!("{:.3}({})", f.settled_per_light, f.settled_lights)
        };
        println!(
            "{:>9} {:>5} {:>6} {:>7} {:>9.3} {:>10} {:>8.3} {:>7.2} {:>9.3} {:>9.3} {:>8} {:>11.2}",
            format!("{}x{}", c.width, c.height),
            c.materials.map_or("auto".to_string(), |k| k.to_string()),
            c.lights,
            f.target_points,
            f.per_light,
            settled,
            f.max_per_light,
            f.per_light / base,
            f.latency_material,
            f.latency_outputs,
            if f.latency_material <= 1.0 {
                "yes"
            } else {
                "no"
            },
            unit / sbase,
        );
    }
    println!(
        "per light: last frame of a position to the next position's start (merge, hdr/ EXR, layout, \
         lights, fit update), mean over every light but the last; settled(n): the same over the n \
         lights after the last batch rebuild before the last light; max: the slowest light; /first: per light against \
         the first light count of the same size and K; latency: last frame to material.json \
         written; outputs: last frame to every output written; per px·light: per light per target \
         point against the first size's (same lights and K)"
    );
}
