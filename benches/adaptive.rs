//! Adaptive capture against the fixed grids (issue 14 item 3): the virtual rig
//! (`--camera synth:SCENE --arm virtual`) runs each plan on the same scene and noise seed,
//! and each result is compared with the scene's truth (`spherefit report --truth`'s
//! comparison: ρd, ρs, β relative errors, worst over materials and channels; weight-map
//! RMSE, worst over materials).
//!
//!   cargo bench -p spherefit-host --bench adaptive              # stripes and marble, 5 seeds
//!   SPHEREFIT_BENCH_SCENES=stripes SPHEREFIT_BENCH_SEEDS=2 cargo bench ... # fewer
//!   SPHEREFIT_BENCH_SIZE=1280x960 ...                              # the presets' own size
//!
//! Plans (arm angles in degrees, the scene's light arc; 5 exposures as `board/rig-virtual.toml`;
//! K = 2 fixed, so every plan fits the same model):
//! - `fixed 7`: −60 … 60 every 20° (the paper's 7 positions, the presets' own);
//! - `fixed 12`: 12 evenly from −60 to 60;
//! - `adaptive ≤ N`: opening −60, 0, 60, then chosen among −85 … 85 every 2.5°, N positions
//!   (a target of 1e-6 that no σ reaches, so the count is N);
//! - `adaptive 1%`: the same with the default target (relative σ ≤ 1% of every ρ and β) and
//!   at most 12 positions: where the default stops, and what it reaches there.
//!
//! Prints one table per scene: per plan the mean over seeds of each error and of the
//! positions used, and whether each adaptive plan is no worse than the grid it is held to
//! (≤ 4 positions against the 7-grid, ≤ 7 against the 12-grid), per error and per seed.

use std::path::{Path, PathBuf};
use std::time::Instant;

use spherefit_board::app::{self, ConsoleIo, Hooks, OneLine, RigArgs};
use spherefit_board::session::Outcome;
use spherefit_host::report::{compare, MaterialMatch};
use spherefit_host::synth::{self as synth, Scene};
use spherefit_testkit::transcript::{Keys, Transcript};

/// A target no σ reaches here: the `adaptive <= N` plans take all N positions, so each is
/// held to its grid at exactly that count.
const NO_TARGET: f64 = 1e-6;

const EXPOSURES: &str = "[0.0005, 0.002, 0.00625, 0.025, 0.125]";

struct PlanSpec {
    name: &'static str,
    session: String,
}

fn plans() -> Vec<PlanSpec> {
    let grid = |n: usize| -> String {
        let v: Vec<String> = (0..n)
            .map(|i| format!("{:?}", -60.0 + 120.0 * i as f64 / (n - 1) as f64))
            .collect();
        format!("positions = [{}]\n", v.join(", "))
    };
    let adaptive = |max: usize, target: f64| {
        format!(
            "positions = [-60.0, 0.0, 60.0]\nplan = \"adaptive\"\ncandidates = [-85.0, 85.0]\ncandidate_step = 2.5\ntarget_rel_sigma = {target:?}\nmax_positions = {max}\n"
        )
    };
    vec![
        PlanSpec {
            name: "fixed 7",
            session: grid(7),
        },
        PlanSpec {
            name: "fixed 12",
            session: grid(12),
        },
        PlanSpec {
            name: "adaptive <= 4",
            session: adaptive(4, NO_TARGET),
        },
        PlanSpec {
            name: "adaptive <= 7",
            session: adaptive(7, NO_TARGET),
        },
        PlanSpec {
            name: "adaptive 1%",
            session: adaptive(12, 0.01),
        },
    ]
}

/// The rig config of one plan: `board/rig-virtual.toml`'s arm, the plan's `[session]`.
fn rig_config(session: &str, out: &Path) -> String {
    format!(
        "[camera]\nsynth = \"stripes\"\n\n[arm]\nunits = \"deg\"\nhome = true\n\n[arm.virtual]\nspeed = 120.0\naccel = 600.0\nhome_speed = 60.0\ntravel = [-90.0, 90.0]\npulloff = 2.0\nsettle_ms = 150\nvibration = 0.3\nvibration_hz = 6.0\n\n[session]\n{session}exposures_s = {EXPOSURES}\nsettle_ms = 150\nmaterials = 2\nout = {:?}\n",
        out.display().to_string()
    )
}

/// Errors of one run against the truth: worst ρd, ρs, β relative error, worst weight RMSE.
#[derive(Clone, Copy, Debug)]
struct Errors {
    rho_d: f64,
    rho_s: f64,
    beta: f64,
    weights: f64,
    positions: usize,
    seconds: f64,
}

fn run_plan(scene_file: &Path, truth: &Path, plan: &PlanSpec, dir: &Path) -> Errors {
    let out = dir.join(plan.name.replace([' ', '<', '='], "_"));
    let cfg = dir.join(format!("{}.toml", plan.name.replace([' ', '<', '='], "_")));
    std::fs::write(&cfg, rig_config(&plan.session, &out)).expect("write the rig config");
    let (keys, _tx) = Keys::new();
    let transcript = Transcript::default();
    let hooks = Hooks {
        console: Some(ConsoleIo {
            input: Box::new(keys),
            output: Box::new(transcript.clone()),
            autostart: true,
        }),
        ..Hooks::default()
    };
    let args = RigArgs {
        config: cfg,
        camera: Some(format!("synth:{}", scene_file.display())),
        arm: Some("virtual".into()),
        console: None,
        out: Some(out.clone()),
        plan: None,
        resume: false,
    };
    let t0 = Instant::now();
    let report = app::run_with(&args, hooks)
        .unwrap_or_else(|e| panic!("{}: {}\n{}", plan.name, OneLine(&e), transcript.text()));
    let seconds = t0.elapsed().as_secs_f64();
    assert_eq!(report.outcome, Outcome::Completed, "{}", transcript.text());
    let c = compare(truth, &out).unwrap_or_else(|e| panic!("{}: comparison: {e:#}", plan.name));
    let worst = |f: &dyn Fn(&MaterialMatch) -> f64| c.materials.iter().map(f).fold(0.0, f64::max);
    Errors {
        rho_d: worst(&|m| m.rho_d_rel()),
        rho_s: worst(&|m| m.rho_s_rel()),
        beta: worst(&|m| m.beta_rel()),
        weights: worst(&|m| m.weight_rmse),
        positions: report.committed,
        seconds,
    }
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else is taken from the command line.
    let scenes: Vec<String> = std::env::var("SPHEREFIT_BENCH_SCENES")
        .unwrap_or_else(|_| "stripes,marble".into())
        .split(',')
        .map(str::to_string)
        .collect();
    let seeds: u64 = std::env::var("SPHEREFIT_BENCH_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(5);
    let size = std::env::var("SPHEREFIT_BENCH_SIZE").unwrap_or_else(|_| "960x720".into());
    let (w, h) = size
        .split_once('x')
        .and_then(|(a, b)| Some((a.parse::<u32>().ok()?, b.parse::<u32>().ok()?)))
        .expect("SPHEREFIT_BENCH_SIZE as WIDTHxHEIGHT");
    let tmp = tempfile::tempdir().expect("temporary directory");
    let plans = plans();
    for scene_name in &scenes {
        let mut rows: Vec<Vec<Errors>> = vec![Vec::new(); plans.len()];
        for seed in 1..=seeds {
            let dir: PathBuf = tmp.path().join(format!("{scene_name}-{seed}"));
            std::fs::create_dir_all(&dir).expect("run directory");
            let scene_file = dir.join("scene.toml");
            std::fs::write(
                &scene_file,
                format!("preset = \"{scene_name}\"\nseed = {seed}\n[camera]\nwidth = {w}\nheight = {h}\n"),
            )
            .expect("write the scene");
            // The truth (materials, weight maps) does not depend on the lights: one light
            // renders it.
            let truth_scene = dir.join("truth-scene.toml");
            std::fs::write(
                &truth_scene,
                format!("preset = \"{scene_name}\"\nseed = {seed}\n[camera]\nwidth = {w}\nheight = {h}\n[light]\ncommanded_deg = [0.0]\n"),
            )
            .expect("write the truth scene");
            let scene = Scene::named(&truth_scene.display().to_string()).expect("scene");
            let rendered = synth::render(&scene, scene.seed);
            let truth = dir.join("truth");
            synth::write_truth(&scene, &rendered, &truth).expect("truth");
            for (p, plan) in plans.iter().enumerate() {
                let e = run_plan(&scene_file, &truth, plan, &dir);
                eprintln!(
                    "{scene_name} seed {seed} {:<14} positions {:>2}  rho_d {:.4}  rho_s {:.4}  beta {:.4}  weights {:.4}  ({:.0} s)",
                    plan.name, e.positions, e.rho_d, e.rho_s, e.beta, e.weights, e.seconds
                );
                rows[p].push(e);
            }
        }
        let mean = |v: &[Errors], f: &dyn Fn(&Errors) -> f64| {
            v.iter().map(f).sum::<f64>() / v.len() as f64
        };
        println!("\n{scene_name} at {w}x{h}, {seeds} seeds (means; errors relative, worst over materials and channels):");
        println!(
            "{:<14} {:>9} {:>9} {:>9} {:>9} {:>11} {:>8}",
            "plan", "positions", "rho_d", "rho_s", "beta", "weight RMSE", "s/run"
        );
        for (plan, r) in plans.iter().zip(&rows) {
            println!(
                "{:<14} {:>9.1} {:>9.4} {:>9.4} {:>9.4} {:>11.4} {:>8.1}",
                plan.name,
                mean(r, &|e| e.positions as f64),
                mean(r, &|e| e.rho_d),
                mean(r, &|e| e.rho_s),
                mean(r, &|e| e.beta),
                mean(r, &|e| e.weights),
                mean(r, &|e| e.seconds),
            );
        }
        for (adaptive, grid) in [(2usize, 0usize), (3, 1)] {
            let (a, g) = (&rows[adaptive], &rows[grid]);
            let verdict = |f: &dyn Fn(&Errors) -> f64| {
                let (ma, mg) = (mean(a, f), mean(g, f));
                let seeds_ok = a.iter().zip(g).filter(|(x, y)| f(x) <= f(y)).count();
                format!(
                    "{} (mean {:.2}x the grid's; no worse on {seeds_ok}/{} seeds)",
                    if ma <= mg { "no worse" } else { "WORSE" },
                    ma / mg,
                    a.len()
                )
            };
            println!(
                "{} vs {}: rho_d {}; rho_s {}; beta {}; weights {}",
                plans[adaptive].name,
                plans[grid].name,
                verdict(&|e| e.rho_d),
                verdict(&|e| e.rho_s),
                verdict(&|e| e.beta),
                verdict(&|e| e.weights)
            );
        }
    }
}
