//! Benchmark: time for `spherefit::fit` to converge on a synthetic problem of about 20k
//! points × 40 point lights (two Ward materials, striped weights, 0.5 % noise), printed as
//! `rust_seconds=... objective=... alternations=... lm_steps=...`.
//!
//! `cargo bench --bench fit_vs_scipy -- --dump FILE` also writes the problem for
//! `benches/fit_vs_scipy.py`, which fits the same objective with scipy's `least_squares`
//! and prints both timings. File layout (little-endian): u64 points, u64 lights, then per
//! point 9 f64 (normal, view, position), per light 6 f64 (position, intensity), then
//! lights × points × 3 f32 observations, then 2 materials × 7 f64 of truth
//! (ρd rgb, ρs rgb, β) and points × 2 f64 true weights.
use spherefit::fit::{FitConfig, Fitter, LightSource, SurfacePoint};
use spherefit::rng::XorShift64;
use spherefit::ward::Ward;
use std::io::Write;
use std::time::Instant;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dump = args
        .iter()
        .position(|a| a == "--dump")
        .and_then(|i| args.get(i + 1).cloned());
    let (grid, n_lights) = (164usize, 40usize);
    let centre = [0.0, 0.0, -10.0];
    let truth = [
        Ward {
            rho_d: [0.55, 0.25, 0.12],
            rho_s: [0.25, 0.22, 0.20],
            beta: 0.12,
        },
        Ward {
            rho_d: [0.12, 0.25, 0.50],
            rho_s: [0.10, 0.12, 0.15],
            beta: 0.25,
        },
    ];
    let mut points = Vec::new();
    let mut tw = Vec::new();
    for j in 0..grid {
        for i in 0..grid {
            let u = (i as f64 + 0.5) / grid as f64 * 2.0 - 1.0;
            let v = (j as f64 + 0.5) / grid as f64 * 2.0 - 1.0;
            let r2 = u * u + v * v;
            if r2 > 0.95 {
                continue;
            }
            let n = [u, v, (1.0 - r2).sqrt()];
            let pos = [centre[0] + n[0], centre[1] + n[1], centre[2] + n[2]];
            let l = (pos[0] * pos[0] + pos[1] * pos[1] + pos[2] * pos[2]).sqrt();
            points.push(SurfacePoint {
                normal: n,
                view: pos.map(|x| -x / l),
                position: pos,
            });
            let t = (((5.0 * u + 1.5 * v).sin() + 0.4) / 0.8).clamp(0.0, 1.0);
            let shade = if v > 0.45 { 0.7 } else { 1.0 };
            tw.push([shade * t, shade * (1.0 - t)]);
        }
    }
    let mut lights = Vec::new();
    for l in 0..n_lights {
        let phi = 2.0 * std::f64::consts::PI * l as f64 / n_lights as f64 + 0.3;
        let theta = (0.25 + 0.7 * ((l * 7 % n_lights) as f64 / n_lights as f64)).min(0.95);
        let d = [
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        ];
        lights.push(LightSource::Point {
            position: [
                centre[0] + 6.0 * d[0],
                centre[1] + 6.0 * d[1],
                centre[2] + 6.0 * d[2],
            ],
            intensity: [30.0, 28.0, 26.0],
        });
    }
    let mut rng = XorShift64::new(11);
    let mut obs = Vec::new();
    for light in &lights {
        let o: Vec<[f32; 3]> = points
            .iter()
            .zip(&tw)
            .map(|(p, w)| {
                let mut val = [0.0f64; 3];
                if let Some((g, irr)) = light.at(p) {
                    for m in 0..2 {
                        let r = truth[m].radiance(&g, irr);
                        for c in 0..3 {
                            val[c] += w[m] * r[c];
                        }
                    }
                }
                val.map(|x| (x * (1.0 + 0.005 * rng.normal()) + 1e-4 * rng.normal()) as f32)
            })
            .collect();
        obs.push(o);
    }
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
    let t0 = Instant::now();
    let mut fitter = Fitter::new(FitConfig::default(), points.clone()).expect("fitter");
    for (l, o) in lights.iter().zip(&obs) {
        fitter.push_light(*l, o, &valid).expect("light");
    }
    let e = fitter.refit().expect("fit").clone();
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "points={} lights={} rust_seconds={secs:.3} objective={:.6e} alternations={} lm_steps={}",
        points.len(),
        lights.len(),
        e.objective,
        e.iterations,
        e.lm_iterations
    );
    for (m, w) in e.materials.iter().enumerate() {
        println!("material {m}: {w:?}");
    }
}
