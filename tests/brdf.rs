//! The core's Ward (`spherefit::ward`) fitted through the core's LM (`spherefit::lm`) to
//! measured BRDFs: the four Cornell gonioreflectometer files in `../shared/data/brdf-cornell`
//! (ASTM E1392), against scipy's `least_squares` on the same objective
//! (`benches/brdf_cornell.py`, its results in `tests/data/reference/cornell_scipy.json`).
//!
//! Both sides convert each row's 31 spectral values to linear sRGB with the same table
//! (`tests/data/reference/cornell_rgb.csv`: CIE 1931 2° CMFs × D65 → XYZ → sRGB, written by
//! the script from colour-science), fit x = (ρd RGB, ρs RGB, β) to the residuals
//! `cos θi · (f_Ward(x) − f_measured)` per (row, channel) with ρ ≥ 0, β ∈ [0.005, 1], and
//! start from the best point of the same β grid (per channel non-negative (ρd, ρs)).
//! The fits and their residuals per material are in `docs/brdf-cornell.md`.

use spherefit::lm::{minimize, LmOptions, Residuals};
use spherefit::ward::{Geometry, Ward};

use crate::util::{self, read_json, rel_err};

/// Our parameters against scipy's, relative (the issue asked for 1%): measured worst 9.5e-5
/// (cayman's ρs, where ρd sits at its bound and both solvers stop on ftol in a flat
/// valley), 1e-7 or less on the two paints ...
const TOL_PARAM_REL: f64 = 2e-4;
/// ... or, where scipy's sits at the bound ρ = 0, below this (absolute; the ρ's that are not
/// at the bound are 0.007 and up).
const TOL_AT_BOUND: f64 = 1e-6;
/// Our cost against scipy's, relative: the same minimum (measured ≤ 2.1e-9, acryl_blue).
const TOL_COST_REL: f64 = 5e-9;
/// The bounds on β of both fits.
const BETA_MIN: f64 = 0.005;
const BETA_MAX: f64 = 1.0;

const MATERIALS: [&str; 4] = ["acryl_blue", "cayman", "garnet_red", "krylon_blue"];

/// One measurement row in RGB: the geometry (n = +z) and the BRDF per channel, 1/sr.
struct Row {
    g: Geometry,
    f: [f64; 3],
}

/// Reads an ASTM E1392 BRDF file with `VARS theta_i,phi_i,theta_s,phi_s,400nm..700nm` and
/// converts each row to RGB with `weights` (per wavelength, per channel). Panics naming the
/// file and line on anything else.
fn read_astm(path: &std::path::Path, weights: &[[f64; 3]]) -> Vec<Row> {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("read {}: {e}", path.display()));
    let mut rows = Vec::new();
    let (mut vars, mut declared) = (false, None);
    for (i, line) in text.lines().enumerate() {
        let at = || format!("{}:{}", path.display(), i + 1);
        let t = line.trim();
        if let Some(v) = t.strip_prefix("VARS ") {
            let names: Vec<&str> = v.split(',').collect();
            let want: Vec<String> = ["theta_i", "phi_i", "theta_s", "phi_s"]
                .map(String::from)
                .into_iter()
                .chain((400..=700).step_by(10).map(|nm| format!("{nm}nm")))
                .collect();
            assert_eq!(names, want, "{}: VARS", at());
            vars = true;
        } else if let Some(n) = t.strip_prefix("NUM_POINTS ") {
            declared = Some(n.trim().parse::<usize>().unwrap_or_else(|_| {
                panic!("{}: NUM_POINTS `{n}` is not a count", at());
            }));
        } else if t.starts_with(|c: char| c.is_ascii_digit() || c == '-') {
            assert!(vars, "{}: data before the VARS line", at());
            let v: Vec<f64> = t
                .split(',')
                .map(|x| {
                    x.trim()
                        .parse()
                        .unwrap_or_else(|_| panic!("{}: `{x}` is not a number", at()))
                })
                .collect();
            assert_eq!(v.len(), 4 + weights.len(), "{}: fields", at());
            let dir = |theta: f64, phi: f64| {
                [
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                ]
            };
            let (l, view) = (dir(v[0], v[1]), dir(v[2], v[3]));
            let Some(g) = Geometry::new([0.0, 0.0, 1.0], l, view) else {
                continue;
            };
            let mut f = [0.0; 3];
            for (s, w) in v[4..].iter().zip(weights) {
                for c in 0..3 {
                    f[c] += s * w[c];
                }
            }
            rows.push(Row { g, f });
        }
    }
    assert_eq!(
        Some(rows.len()),
        declared,
        "{}: rows vs NUM_POINTS",
        path.display()
    );
    rows
}

/// `tests/data/reference/cornell_rgb.csv`: per wavelength (400..700 nm), RGB per unit BRDF.
fn rgb_weights() -> Vec<[f64; 3]> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/data/reference/cornell_rgb.csv"
    );
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.starts_with('#') || line.starts_with("nm,") {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|x| {
                x.parse()
                    .unwrap_or_else(|_| panic!("{path}:{}: `{x}`", i + 1))
            })
            .collect();
        assert_eq!(v.len(), 4, "{path}:{}", i + 1);
        assert_eq!(v[0], (400 + 10 * out.len()) as f64, "{path}:{}: nm", i + 1);
        out.push([v[1], v[2], v[3]]);
    }
    assert_eq!(out.len(), 31, "{path}");
    out
}

/// The fit's problem: residual `cos θi · (f(x) − f_measured)` per (row, channel), the
/// gradient from the core's analytic `Ward::radiance_grad` under unit irradiance.
struct WardFit<'a> {
    rows: &'a [Row],
}

fn ward_of(x: &[f64]) -> Ward {
    Ward {
        rho_d: [x[0], x[1], x[2]],
        rho_s: [x[3], x[4], x[5]],
        beta: x[6],
    }
}

impl Residuals for WardFit<'_> {
    fn params(&self) -> usize {
        7
    }
    fn for_each(&self, x: &[f64], row: &mut dyn FnMut(f64, &[f64])) {
        let w = ward_of(x);
        for r in self.rows {
            let rg = w.radiance_grad(&r.g, [1.0; 3]);
            for c in 0..3 {
                let mut grad = [0.0; 7];
                grad[c] = rg.d_rho_d[c];
                grad[3 + c] = rg.d_rho_s[c];
                grad[6] = rg.d_beta[c];
                row(rg.value[c] - r.g.cos_i * r.f[c], &grad);
            }
        }
    }
    fn project(&self, x: &mut [f64]) {
        for v in &mut x[..6] {
            *v = v.max(0.0);
        }
        x[6] = x[6].clamp(BETA_MIN, BETA_MAX);
    }
}

/// The start both fits use: over β = 0.005 · 2^(k/4), k = 0..30, per channel the
/// non-negative least-squares (ρd, ρs); the β with the smallest total cost.
fn start(rows: &[Row]) -> [f64; 7] {
    let mut best: Option<(f64, [f64; 7])> = None;
    for k in 0..31 {
        let beta = BETA_MIN * 2f64.powf(k as f64 / 4.0);
        let w = Ward {
            rho_d: [0.0; 3],
            rho_s: [0.0; 3],
            beta,
        };
        let mut x = [0.0; 7];
        x[6] = beta;
        let mut total = 0.0;
        for c in 0..3 {
            // Columns a = cos θi/π (ρd), b = cos θi · lobe (ρs); target y = cos θi · f.
            let (mut aa, mut ab, mut bb, mut ay, mut by, mut yy) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
            for r in rows {
                let a = r.g.cos_i / std::f64::consts::PI;
                let b = r.g.cos_i * w.specular_lobe(&r.g);
                let y = r.g.cos_i * r.f[c];
                (aa, ab, bb) = (aa + a * a, ab + a * b, bb + b * b);
                (ay, by, yy) = (ay + a * y, by + b * y, yy + y * y);
            }
            let [p, q] = util::nnls2([[aa, ab], [ab, bb]], [ay, by]);
            let cost = yy - 2.0 * (p * ay + q * by) + p * p * aa + 2.0 * p * q * ab + q * q * bb;
            x[c] = p;
            x[3 + c] = q;
            total += cost;
        }
        if best.is_none_or(|(b, _)| total < b) {
            best = Some((total, x));
        }
    }
    best.unwrap().1
}

#[test]
fn cornell_ward_fits_match_scipy() {
    let weights = rgb_weights();
    let reference = read_json(&std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/data/reference/cornell_scipy.json"
    )));
    let opts = LmOptions {
        max_iterations: 10_000,
        ftol: 1e-15,
        xtol: 1e-15,
        gtol: 1e-15,
        ..LmOptions::default()
    };
    let names = ["ρd R", "ρd G", "ρd B", "ρs R", "ρs G", "ρs B", "β"];
    let mut failures = Vec::new();
    for name in MATERIALS {
        let path = util::shared_data().join(format!("brdf-cornell/{name}.astm"));
        let rows = read_astm(&path, &weights);
        let r = &reference["materials"][name];
        let want: Vec<f64> = ["rho_d", "rho_s"]
            .iter()
            .flat_map(|k| (0..3).map(move |c| r[*k][c].as_f64().unwrap()))
            .chain([r["beta"].as_f64().unwrap()])
            .collect();
        let want_cost = r["cost"].as_f64().unwrap();
        assert_eq!(rows.len() as u64, r["rows"].as_u64().unwrap(), "{name}");
        let x0 = start(&rows);
        let scipy_start: Vec<f64> = (0..7).map(|i| r["start"][i].as_f64().unwrap()).collect();
        for i in 0..7 {
            assert!(
                (x0[i] - scipy_start[i]).abs() <= 1e-9 * scipy_start[i].abs().max(1e-3),
                "{name}: start {} {} vs scipy's {}",
                names[i],
                x0[i],
                scipy_start[i]
            );
        }
        let prob = WardFit { rows: &rows };
        let fit = minimize(&prob, &x0, &opts);
        let sq: f64 = rows
            .iter()
            .flat_map(|r| r.f.map(|f| (r.g.cos_i * f).powi(2)))
            .sum();
        println!(
            "{name}: {} rows, cost {:.6e} (scipy {want_cost:.6e}, relative difference {:.1e}), \
             relative RMS {:.4}, {} LM steps, {:?}",
            rows.len(),
            fit.cost,
            rel_err(fit.cost, want_cost),
            (fit.cost / sq).sqrt(),
            fit.iterations,
            fit.termination
        );
        assert!(fit.termination.converged(), "{name}: {:?}", fit.termination);
        for i in 0..7 {
            let (got, w) = (fit.x[i], want[i]);
            println!("  {:<5} ours {got:.6e}  scipy {w:.6e}", names[i]);
            let ok = if w.abs() < TOL_AT_BOUND {
                got.abs() < TOL_AT_BOUND
            } else {
                rel_err(got, w) <= TOL_PARAM_REL
            };
            if !ok {
                failures.push(format!("{name} {}: {got} vs scipy {w}", names[i]));
            }
        }
        if rel_err(fit.cost, want_cost) > TOL_COST_REL {
            failures.push(format!("{name} cost: {} vs scipy {want_cost}", fit.cost));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}
