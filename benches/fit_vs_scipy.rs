//! Benchmark: time for `spherefit::fit` to converge on a synthetic problem of about 20k
//! points × 40 point lights (two Ward materials, striped weights, 0.5 % noise: the test-kit's
//! `SphereScene`, the generator `tests/fit.rs` uses), with `FitConfig::polish` (the minimum
//! of objective (1)), printed as `rust_seconds=... objective=... alternations=...
//! lm_steps=...`; then the default configuration's time and objective.
//!
//! `cargo bench --bench fit_vs_scipy -- --dump FILE` also writes the problem for
//! `benches/fit_vs_scipy.py`, which fits the same objective with scipy's `least_squares`
//! and prints both timings. File layout (little-endian): u64 points, u64 lights, then per
//! point 9 f64 (normal, view, position), per light 6 f64 (position, intensity), then
//! lights × points × 3 f32 observations, then 2 materials × 7 f64 of truth
//! (ρd rgb, ρs rgb, β) and points × 2 f64 true weights.
use spherefit::fit::{FitConfig, Fitter, LightSource};
use spherefit_testkit::synthetic::{Pattern, SphereScene, STRIPE_MATERIALS};
use std::io::Write;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dump = args
        .iter()
        .position(|a| a == "--dump")
        .and_then(|i| args.get(i + 1).cloned());
    let (grid, n_lights) = (164usize, 40usize);
    let SphereScene {
        points,
        truth_w: tw,
        truth_m: truth,
        lights,
        obs,
    } = SphereScene::new(STRIPE_MATERIALS, Pattern::Stripes, n_lights, grid, 11);
    if let Some(path) = dump {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&path).expect("create dump"));
        f.write_all(&(points.len() as u64).to_le_bytes()).unwrap();
        f.write_all(&(lights.len() as u64).to_le_bytes()).unwrap();
        for p in &points {
            for v in p.normal.iter().chain(&p.view).chain(&p.position) {
                f.write_all(&v.to_le_bytes()).unwrap();
            }
        }
        for l in &lights {
            let LightSource::Point {
                position,
                intensity,
            } = l
            else {
                unreachable!()
            };
            for v in position.iter().chain(intensity) {
                f.write_all(&v.to_le_bytes()).unwrap();
            }
        }
        for o in &obs {
            for s in o {
                for v in s {
                    f.write_all(&v.to_le_bytes()).unwrap();
                }
            }
        }
        for m in &truth {
            for v in m.rho_d.iter().chain(&m.rho_s).chain([&m.beta]) {
                f.write_all(&v.to_le_bytes()).unwrap();
            }
        }
        for w in &tw {
            for v in w {
                f.write_all(&v.to_le_bytes()).unwrap();
            }
        }
    }
    let valid = vec![true; points.len()];
    // The polish (variable projection on objective (1) itself after the alternation) is
    // what reaches (1)'s minimum; the default configuration keeps the support penalty's
    // weights (docs/fit.md, "The polish") and is printed after it.
    let fit = |config: FitConfig| {
        let t0 = Instant::now();
        let mut fitter = Fitter::new(config, points.clone()).expect("fitter");
        for (l, o) in lights.iter().zip(&obs) {
            fitter.push_light(*l, o, &valid).expect("light");
        }
        let e = fitter.refit().expect("fit").clone();
        (t0.elapsed().as_secs_f64(), e)
    };
    let (secs, e) = fit(FitConfig {
        polish: true,
        ..FitConfig::default()
    });
    println!(
        "points={} lights={} polish=true rust_seconds={secs:.3} objective={:.7e} alternations={} lm_steps={}",
        points.len(),
        lights.len(),
        e.objective,
        e.iterations,
        e.lm_iterations
    );
    for (m, w) in e.materials.iter().enumerate() {
        println!("material {m}: {w:?}");
    }
    let (secs, e) = fit(FitConfig::default());
    println!(
        "default config (polish=false): seconds={secs:.3} objective={:.7e} alternations={} lm_steps={}",
        e.objective, e.iterations, e.lm_iterations
    );
}
