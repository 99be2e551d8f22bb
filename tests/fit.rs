//! The fit (`spherefit::fit`) against synthetic truth rendered here with the core's own
//! Ward model, and against the real DiLiGenT ball with its true normals (held-out lights).
use spherefit::fit::{
    holdout_relative_rmse, FitConfig, Fitter, LightSource, Model, NoiseModel, SurfacePoint,
    LIT_COS_MIN,
};
use spherefit::ward::Ward;
use spherefit_host::photometric;
use spherefit_host::synth::{Preset, Scene};
use spherefit_testkit::synthetic::{Pattern, SphereScene, STRIPE_MATERIALS};

use crate::util::{self, rel_err};

/// ρd and ρs per channel, relative (issue 4 asked for 2%): measured at most 0.66% over the
/// synthetic cases below (7 lights on the BRDF subset), the bound twice that.
const TOL_RHO_REL: f64 = 0.0135;
/// β, relative (issue 4: 3%): measured at most 0.11%.
const TOL_BETA_REL: f64 = 0.0025;
/// Weight-map RMSE after matching material order (issue 4: 0.02): measured 0.0032 on the
/// stripes scenes (the vein scene is held to its true-BRDF floor instead).
const TOL_WEIGHT_RMSE: f64 = 0.0065;

/// The stripes scene of [`SphereScene`]: a unit sphere 10 units in front of a pinhole
/// camera, sampled on a `grid`×`grid` lattice, two materials in stripes with linear blends
/// between them and a darker band (shading factor 0.7, which lowers γ below 1), point
/// lights 6 units from the centre. Noise: 0.5 % relative plus 1e-4 absolute Gaussian,
/// XorShift64.
fn scene(n_lights: usize, grid: usize, seed: u64) -> SphereScene {
    SphereScene::new(STRIPE_MATERIALS, Pattern::Stripes, n_lights, grid, seed)
}

/// The `marble` preset's stone and veins (`spherefit synth --scene marble`).
fn marble_materials() -> [Ward; 2] {
    Scene::preset(Preset::Marble)
        .target
        .materials
        .map(Ward::from)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs()
}

fn check_synthetic(n_lights: usize) {
    check_synthetic_with(n_lights, FitConfig::default());
}

fn check_synthetic_with(n_lights: usize, config: FitConfig) {
    let (worst_rho, worst_beta, wrmse) = fit_scene(&scene(n_lights, 56, 7), config);
    assert!(worst_rho <= TOL_RHO_REL, "rho: {worst_rho}");
    assert!(worst_beta <= TOL_BETA_REL, "beta: {worst_beta}");
    assert!(wrmse <= TOL_WEIGHT_RMSE, "weights: {wrmse}");
}

/// Fits `sc` light by light; returns (worst ρ relative error, worst β relative error,
/// weight RMSE) after matching the material order.
fn fit_scene(sc: &SphereScene, config: FitConfig) -> (f64, f64, f64) {
    let n_lights = sc.lights.len();
    let mut f = Fitter::new(config, sc.points.clone()).unwrap();
    let valid = vec![true; sc.points.len()];
    for (l, o) in sc.lights.iter().zip(&sc.obs) {
        let e = f.add_light(*l, o, &valid).unwrap();
        println!(
            "lights {:2}: Q = {:.6e}, alternations {}, LM steps {}",
            e.lights, e.objective, e.iterations, e.lm_iterations
        );
    }
    let e = f.estimate().unwrap();
    // Match material order by ρd distance.
    let d = |a: &Ward, b: &Ward| (0..3).map(|c| (a.rho_d[c] - b.rho_d[c]).abs()).sum::<f64>();
    let swap = d(&e.materials[0], &sc.truth_m[1]) + d(&e.materials[1], &sc.truth_m[0])
        < d(&e.materials[0], &sc.truth_m[0]) + d(&e.materials[1], &sc.truth_m[1]);
    let order = if swap { [1, 0] } else { [0, 1] };
    let valid_pts = f.valid_points();
    let mut se = 0.0;
    let mut n = 0usize;
    for (i, tw) in sc.truth_w.iter().enumerate() {
        if !valid_pts[i] {
            continue;
        }
        for m in 0..2 {
            let d = e.weights[i * 2 + order[m]] - tw[m];
            se += d * d;
            n += 1;
        }
    }
    let wrmse = (se / n as f64).sqrt();
    let mut worst_rho: f64 = 0.0;
    let mut worst_beta: f64 = 0.0;
    for (m, &om) in order.iter().enumerate() {
        let got = e.materials[om];
        let want = sc.truth_m[m];
        println!("material {m}: got {got:?}\n            want {want:?}");
        for c in 0..3 {
            worst_rho = worst_rho
                .max(rel(got.rho_d[c], want.rho_d[c]))
                .max(rel(got.rho_s[c], want.rho_s[c]));
        }
        worst_beta = worst_beta.max(rel(got.beta, want.beta));
    }
    println!(
        "{n_lights} lights, {} points: worst rho rel err {worst_rho:.4}, worst beta rel err \
         {worst_beta:.4}, weight RMSE {wrmse:.4}",
        sc.points.len()
    );
    (worst_rho, worst_beta, wrmse)
}

/// The weight RMSE of per-point plain NNLS with the *true* materials on the scene's noisy
/// observations (the estimator's floor: what perfect BRDFs would give), over the points
/// with a usable sample.
fn true_brdf_weight_rmse(sc: &SphereScene) -> (f64, f64) {
    let mut est: Vec<(usize, [f64; 2])> = Vec::new();
    for (i, p) in sc.points.iter().enumerate() {
        let (mut g, mut h) = ([[0.0f64; 2]; 2], [0.0f64; 2]);
        let mut usable = false;
        for (light, obs) in sc.lights.iter().zip(&sc.obs) {
            let Some((geo, irr)) = light.at(p) else {
                continue;
            };
            usable = true;
            let a = sc.truth_m.map(|m| m.radiance(&geo, irr));
            for c in 0..3 {
                for m in 0..2 {
                    h[m] += a[m][c] * obs[i][c] as f64;
                    for q in 0..2 {
                        g[m][q] += a[m][c] * a[q][c];
                    }
                }
            }
        }
        if !usable {
            continue;
        }
        let best = util::nnls2(g, h);
        est.push((i, best));
    }
    // The scale convention, as the fit applies it: each material's 99.5th percentile
    // (nearest rank) over these points is 1.
    let scale: [f64; 2] = std::array::from_fn(|m| {
        let mut col: Vec<f64> = est.iter().map(|(_, w)| w[m]).collect();
        util::nearest_rank(&mut col, 0.995)
    });
    let (mut se, mut se_scaled) = (0.0, 0.0);
    for (i, w) in &est {
        for m in 0..2 {
            se += (w[m] - sc.truth_w[*i][m]).powi(2);
            se_scaled += (w[m] / scale[m] - sc.truth_w[*i][m]).powi(2);
        }
    }
    let n = (2 * est.len()) as f64;
    ((se / n).sqrt(), (se_scaled / n).sqrt())
}

#[test]
fn synthetic_two_materials_7_point_lights() {
    check_synthetic(7);
}

#[test]
fn synthetic_two_materials_12_point_lights() {
    check_synthetic(12);
}

/// The BRDF step on a subset (every 4th of the ~2300 points), every point's weights
/// solved afterwards: the same tolerances as the full fit.
#[test]
fn synthetic_two_materials_7_point_lights_brdf_subset() {
    check_synthetic_with(
        7,
        FitConfig {
            brdf_points: 600,
            ..FitConfig::default()
        },
    );
}

/// A rare dark material in mixed fringes (the `marble` preset's stone and veins, veins
/// pure on ~5 % of the points, ~19 % mixed): ρ and β within [`TOL_RHO_REL`] and [`TOL_BETA_REL`], and
/// the weight RMSE at most [`TOL_WEIGHT_FLOOR_FACTOR`] × the floor that per-point plain
/// NNLS with the *true* BRDFs reaches on the same observations (0.0183: the dark material's
/// weights are the noisiest, above the issue's 0.02 target at this noise level).
#[test]
fn synthetic_rare_vein_material_7_point_lights() {
    /// The fit's weight RMSE over the true-BRDF floor (measured 0.0211 / 0.0183 = 1.15).
    const TOL_WEIGHT_FLOOR_FACTOR: f64 = 1.25;
    let sc = SphereScene::new(marble_materials(), Pattern::Veins, 7, 56, 11);
    let pure = sc.truth_w.iter().filter(|w| w[1] >= 0.999).count();
    let mixed = sc
        .truth_w
        .iter()
        .filter(|w| w[0] > 1e-3 && w[1] > 1e-3)
        .count();
    let (floor_raw, floor) = true_brdf_weight_rmse(&sc);
    println!(
        "veins: {pure} pure-vein and {mixed} mixed points of {}; true-BRDF NNLS weight RMSE \
         {floor_raw:.4}, {floor:.4} under the scale convention",
        sc.points.len()
    );
    let (worst_rho, worst_beta, wrmse) = fit_scene(&sc, FitConfig::default());
    assert!(worst_rho <= TOL_RHO_REL, "rho: {worst_rho}");
    assert!(worst_beta <= TOL_BETA_REL, "beta: {worst_beta}");
    assert!(
        wrmse <= TOL_WEIGHT_FLOOR_FACTOR * floor,
        "weights: {wrmse} against the true-BRDF floor {floor}"
    );
}

#[test]
fn same_input_same_bits() {
    let sc = scene(5, 24, 3);
    let run = || {
        let mut f = Fitter::new(FitConfig::default(), sc.points.clone()).unwrap();
        let valid = vec![true; sc.points.len()];
        for (l, o) in sc.lights.iter().zip(&sc.obs) {
            f.add_light(*l, o, &valid).unwrap();
        }
        f.estimate().unwrap().clone()
    };
    let a = run();
    let b = run();
    assert_eq!(a.objective.to_bits(), b.objective.to_bits());
    assert!(a
        .weights
        .iter()
        .zip(&b.weights)
        .all(|(x, y)| x.to_bits() == y.to_bits()));
    assert_eq!(a.materials, b.materials);
}

/// The per-point passes run on rayon's pool (the core's `parallel` feature, which this
/// crate enables): 1 thread and 3 threads give the same bits, on a scene of many blocks
/// (`spherefit::par::BLOCK` points each), incrementally and in one batch.
#[test]
fn one_thread_or_three_same_bits() {
    let sc = scene(6, 48, 5);
    assert!(
        sc.points.len() > 4 * spherefit::par::BLOCK,
        "{} points",
        sc.points.len()
    );
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            assert_eq!(rayon::current_num_threads(), threads);
            let valid = vec![true; sc.points.len()];
            let mut inc = Fitter::new(FitConfig::default(), sc.points.clone()).unwrap();
            let mut batch = Fitter::new(FitConfig::default(), sc.points.clone()).unwrap();
            for (l, o) in sc.lights.iter().zip(&sc.obs) {
                inc.add_light(*l, o, &valid).unwrap();
                batch.push_light(*l, o, &valid).unwrap();
            }
            batch.refit().unwrap();
            [inc, batch].map(|f| f.estimate().unwrap().clone())
        })
    };
    let (a, b) = (run(1), run(3));
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.objective.to_bits(), y.objective.to_bits());
        assert_eq!(x.weights.len(), y.weights.len());
        assert!(x
            .weights
            .iter()
            .zip(&y.weights)
            .all(|(p, q)| p.to_bits() == q.to_bits()));
        assert_eq!(x.materials, y.materials);
        assert_eq!(x.convergence, y.convergence);
    }
}

// ---------------------------------------------------------------- uncertainty (issue 14.2)

/// Reported σ against the observed spread over noise seeds: every BRDF parameter's mean
/// reported σ, and the median over points of each weight's, within ±30 % of the sample
/// standard deviation of the estimates (issue 14 item 2). With S seeds the sample std's own
/// relative error is ≈ 1/√(2(S − 1)) (0.11 at 40 seeds), so 0.3 is ≈ 2.7 of it.
const TOL_SIGMA_CALIBRATION: f64 = 0.3;
/// The one part that does not calibrate: ρd in a channel where the material is the minor
/// one (m0 blue, m1 red of the stripes), reported/observed held to this band instead.
/// Measured m0 blue 0.70 over these 40 seeds and 0.66 over 120, m1 red 1.02 and 1.03:
/// the support penalty switches small weights between seeds, which moves ρd along the
/// cross-talk direction; with the penalty off the same linearisation over-reports these
/// channels (1.5), so the support's treatment decides it (`docs/fit.md`, "Uncertainty").
const TOL_SIGMA_CROSSTALK: (f64, f64) = (0.5, 1.5);
/// Noise seeds of [`sigma_matches_the_spread_over_seeds`] (the issue asks for ≥ 20).
const SIGMA_SEEDS: u64 = 40;

/// Fits the stripes scene (8 lights, 24×24 grid, ~430 points) for [`SIGMA_SEEDS`] noise
/// seeds and compares the covariance ([`Fitter::covariance`], both noise models) with the
/// spread of the estimates. Prints the table (`cargo test -p spherefit --test tests
/// sigma_matches -- --nocapture`).
#[test]
fn sigma_matches_the_spread_over_seeds() {
    let models = [NoiseModel::PerSample, NoiseModel::Uniform];
    // Per seed: the 14 parameters, their σ under each model; the weights and their σ.
    let mut params: Vec<[f64; 14]> = Vec::new();
    let mut sigmas: Vec<[[f64; 14]; 2]> = Vec::new();
    let mut weights: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut wsig: Vec<[Vec<[f64; 2]>; 2]> = Vec::new();
    let mut valid_all: Option<Vec<bool>> = None;
    let mut scale_sd = [0.0f64; 2];
    for seed in 0..SIGMA_SEEDS {
        let sc = scene(8, 24, 1000 + seed);
        let mut f = Fitter::new(FitConfig::default(), sc.points.clone()).unwrap();
        let valid = vec![true; sc.points.len()];
        for (l, o) in sc.lights.iter().zip(&sc.obs) {
            f.push_light(*l, o, &valid).unwrap();
        }
        let e = f.refit().unwrap().clone();
        let d = |a: &Ward, b: &Ward| (0..3).map(|c| (a.rho_d[c] - b.rho_d[c]).abs()).sum::<f64>();
        let swap = d(&e.materials[0], &sc.truth_m[1]) + d(&e.materials[1], &sc.truth_m[0])
            < d(&e.materials[0], &sc.truth_m[0]) + d(&e.materials[1], &sc.truth_m[1]);
        let order = if swap { [1, 0] } else { [0, 1] };
        let pack = |m: &Ward| {
            let mut v = [0.0; 7];
            v[..3].copy_from_slice(&m.rho_d);
            v[3..6].copy_from_slice(&m.rho_s);
            v[6] = m.beta;
            v
        };
        let mut x = [0.0; 14];
        for m in 0..2 {
            x[7 * m..7 * m + 7].copy_from_slice(&pack(&e.materials[order[m]]));
        }
        params.push(x);
        let mut s = [[0.0; 14]; 2];
        let mut ws: [Vec<[f64; 2]>; 2] = [Vec::new(), Vec::new()];
        for (mi, &model) in models.iter().enumerate() {
            let cov = f.covariance(model).expect("covariance");
            if mi == 0 {
                for m in 0..2 {
                    scale_sd[m] += cov.scale_variance[order[m]].sqrt() / SIGMA_SEEDS as f64;
                }
            }
            for m in 0..2 {
                let sg = cov.sigma(order[m]).unwrap();
                let mut v = [0.0; 7];
                v[..3].copy_from_slice(&sg.rho_d);
                v[3..6].copy_from_slice(&sg.rho_s);
                v[6] = sg.beta;
                s[mi][7 * m..7 * m + 7].copy_from_slice(&v);
            }
            let weight_sigma = f.weight_sigma(&cov).expect("weight sigmas");
            ws[mi] = (0..sc.points.len())
                .map(|i| [0, 1].map(|m| weight_sigma[i * 2 + order[m]]))
                .collect();
        }
        sigmas.push(s);
        weights.push(
            (0..sc.points.len())
                .map(|i| [0, 1].map(|m| e.weights[i * 2 + order[m]]))
                .collect(),
        );
        wsig.push(ws);
        valid_all.get_or_insert_with(|| f.valid_points());
    }
    let ns = params.len() as f64;
    let mean = |v: &mut dyn Iterator<Item = f64>| {
        let (s, c) = v.fold((0.0, 0.0), |(s, c), x| (s + x, c + 1.0));
        s / c
    };
    let names = [
        "rho_d r", "rho_d g", "rho_d b", "rho_s r", "rho_s g", "rho_s b", "beta",
    ];
    println!(
        "{SIGMA_SEEDS} seeds; parameter: mean estimate, observed sd, mean reported sigma \
         (per-sample noise, uniform noise), ratios reported/observed"
    );
    let mut worst: [f64; 2] = [0.0; 2];
    let truth = STRIPE_MATERIALS;
    for j in 0..14 {
        let mu = mean(&mut params.iter().map(|p| p[j]));
        let sd = (params.iter().map(|p| (p[j] - mu).powi(2)).sum::<f64>() / (ns - 1.0)).sqrt();
        let rep = [0, 1].map(|mi| mean(&mut sigmas.iter().map(|s| s[mi][j])));
        let ratio = rep.map(|r| r / sd);
        println!(
            "m{} {:8}: {mu:.5} sd {sd:.3e} reported {:.3e} {:.3e} ratio {:.3} {:.3}",
            j / 7,
            names[j % 7],
            rep[0],
            rep[1],
            ratio[0],
            ratio[1]
        );
        // A diffuse channel where this material is the minor one (its ρd under half the
        // other's) is set by the cross-talk direction α_m → α_m − ε α_other, along which
        // the support penalty switches small weights on and off between seeds: a
        // nonlinearity the fixed-support linearisation does not see.
        let (m, c) = (j / 7, j % 7);
        if c < 3 && truth[m].rho_d[c] < 0.5 * truth[1 - m].rho_d[c] {
            assert!(
                (TOL_SIGMA_CROSSTALK.0..=TOL_SIGMA_CROSSTALK.1).contains(&ratio[0]),
                "m{m} {}: cross-talk channel ratio {} outside {TOL_SIGMA_CROSSTALK:?}",
                names[c],
                ratio[0]
            );
            continue;
        }
        for mi in 0..2 {
            worst[mi] = worst[mi].max((ratio[mi] - 1.0).abs());
        }
    }
    // Weights: per point and material where the weight is in the support in every seed.
    println!(
        "mean reported sd of the percentile's relative scale: m0 {:.2e}, m1 {:.2e}",
        scale_sd[0], scale_sd[1]
    );
    let valid = valid_all.unwrap();
    let mut wworst: [f64; 2] = [0.0; 2];
    for m in 0..2 {
        let mut ratios: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
        for i in 0..valid.len() {
            if !valid[i] || weights.iter().any(|w| w[i][m] <= 0.0) {
                continue;
            }
            let mu = mean(&mut weights.iter().map(|w| w[i][m]));
            let sd =
                (weights.iter().map(|w| (w[i][m] - mu).powi(2)).sum::<f64>() / (ns - 1.0)).sqrt();
            for mi in 0..2 {
                let rep = mean(&mut wsig.iter().map(|w| w[mi][i][m]));
                ratios[mi].push(rep / sd);
            }
        }
        let count = ratios[0].len();
        assert!(
            count > 50,
            "material {m}: {count} points in every seed's support"
        );
        for mi in 0..2 {
            ratios[mi].sort_by(|a, b| a.total_cmp(b));
            let med = ratios[mi][count / 2];
            let (q1, q3) = (ratios[mi][count / 4], ratios[mi][3 * count / 4]);
            println!(
                "weights m{m} ({:?}): {count} points, reported/observed sigma median {med:.3} \
                 (quartiles {q1:.3} {q3:.3})",
                models[mi]
            );
            wworst[mi] = wworst[mi].max((med - 1.0).abs());
        }
    }
    println!(
        "worst |ratio - 1|: parameters {:.3} (per-sample) {:.3} (uniform); weights {:.3} {:.3}",
        worst[0], worst[1], wworst[0], wworst[1]
    );
    assert!(
        worst[0] <= TOL_SIGMA_CALIBRATION,
        "parameter sigma off by {}",
        worst[0]
    );
    assert!(
        wworst[0] <= TOL_SIGMA_CALIBRATION,
        "weight sigma off by {}",
        wworst[0]
    );
}

// ---------------------------------------------------------------- DiLiGenT ball

/// Every `DILIGENT_STRIDE`-th mask pixel (row-major order) is used, to keep the test fast.
const DILIGENT_STRIDE: usize = 8;
/// The core's K = 1 fits against scipy's on the same samples and objective
/// (`benches/diligent_holdout.py`), relative: the held-out error (measured 1.1e-5 apart for
/// Ward, 2.1e-6 for Lambert) ...
const TOL_DILIGENT_HOLDOUT_VS_SCIPY: f64 = 2.5e-5;
/// ... and the objective, bounded by the core LM's own stopping rule (the fit's
/// `LmOptions::ftol`, 1e-7 since the inner LM stopped solving each alternation's step to
/// 1e-10; measured 5.9e-9 apart for Ward, and 6e-12 with ftol 1e-10): the same minimum.
const TOL_DILIGENT_OBJECTIVE_VS_SCIPY: f64 = 1e-7;

#[test]
fn diligent_ball_holdout_odd_true_normals() {
    let dir = util::shared_data().join("diligent-ball");
    // The set through the production loader (its text files and mask), the true normals
    // from the benchmark's raw file.
    let set = photometric::load(&dir).unwrap();
    assert_eq!(set.files.len(), 96);
    let (w, h) = (set.width as usize, set.height as usize);
    let mask = set.mask.clone().expect("diligent-ball has mask.png");
    let normals = util::diligent_ball_normals();
    assert_eq!(normals.len(), w * h);
    let mut pix = Vec::new();
    let mut points = Vec::new();
    let mut k = 0usize;
    for idx in 0..w * h {
        if !mask[idx] {
            continue;
        }
        k += 1;
        if k % DILIGENT_STRIDE != 0 {
            continue;
        }
        let n = normals[idx];
        let nn = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        if nn.is_nan() || nn <= 0.5 {
            continue;
        }
        pix.push(idx);
        points.push(SurfacePoint {
            normal: n.map(|x| x / nn),
            view: [0.0, 0.0, 1.0],
            position: [0.0; 3],
        });
    }
    println!(
        "{} mask px, {} used (stride {DILIGENT_STRIDE})",
        k,
        points.len()
    );
    // Load every image once: (light, obs, valid) with clipped (65535) samples invalid (the
    // loader's raw codes, exact in f32).
    let mut all = Vec::new();
    for j in 0..set.files.len() {
        let img = set.image(j).unwrap();
        let mut obs = Vec::with_capacity(pix.len());
        let mut valid = Vec::with_capacity(pix.len());
        for &idx in &pix {
            let s = img.rgb[idx];
            valid.push(img.valid[idx]);
            obs.push(core::array::from_fn(|c| {
                (s[c] as f64 / 65535.0 / set.intensities[j][c]) as f32
            }));
        }
        let light = LightSource::Directional {
            direction: set.directions[j],
            irradiance: [1.0; 3],
        };
        all.push((light, obs, valid));
    }
    // --holdout odd: keep the 1st, 3rd, ... lights, hold out the 2nd, 4th, ...
    let kept: Vec<_> = all.iter().step_by(2).collect();
    let held: Vec<_> = all.iter().skip(1).step_by(2).collect();
    // The scipy reference on these same pixels and samples (benches/diligent_holdout.py,
    // variable projection over the weights, least_squares on the BRDF).
    let reference = util::read_json(&std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/data/reference/diligent_holdout.json"
    )));
    assert_eq!(
        reference["pixels"].as_u64(),
        Some(points.len() as u64),
        "the reference was made on other pixels"
    );
    let first: Vec<u64> = pix.iter().take(5).map(|&i| i as u64).collect();
    assert_eq!(
        reference["first_pixels"],
        serde_json::json!(first),
        "the reference was made on other pixels"
    );
    let mut results = Vec::new();
    for (label, key, model) in [
        ("Ward K=1", "ward", Model::Ward),
        ("Lambert K=1", "lambert", Model::Lambert),
    ] {
        let cfg = FitConfig {
            materials: 1,
            model,
            ..FitConfig::default()
        };
        let mut f = Fitter::new(cfg, points.clone()).unwrap();
        // Batch: store the kept lights, fit once (the incremental path is covered by the
        // synthetic tests).
        for (l, o, v) in &kept {
            f.push_light(*l, o, v).unwrap();
        }
        f.refit().unwrap();
        let lights: Vec<LightSource> = held.iter().map(|x| x.0).collect();
        let obs: Vec<&[[f32; 3]]> = held.iter().map(|x| x.1.as_slice()).collect();
        let valid: Vec<&[bool]> = held.iter().map(|x| x.2.as_slice()).collect();
        let rr = holdout_relative_rmse(&f, &lights, &obs, &valid).unwrap();
        let e = f.estimate().unwrap();
        let want = &reference["models"][key];
        let (want_rr, want_q) = (
            want["holdout_relative_rmse"].as_f64().unwrap(),
            want["objective"].as_f64().unwrap(),
        );
        println!(
            "{label}: held-out relative RMSE {rr:.6} (scipy {want_rr:.6}, {:.1e} apart), \
             Q {:.6e} (scipy {want_q:.6e}, {:.1e} apart), materials {:?}",
            rel_err(rr, want_rr),
            e.objective,
            rel_err(e.objective, want_q),
            e.materials
        );
        assert!(
            rel_err(rr, want_rr) <= TOL_DILIGENT_HOLDOUT_VS_SCIPY,
            "{label}: held-out {rr} vs scipy's {want_rr}"
        );
        assert!(
            rel_err(e.objective, want_q) <= TOL_DILIGENT_OBJECTIVE_VS_SCIPY,
            "{label}: objective {} vs scipy's {want_q}",
            e.objective
        );
        results.push(rr);
    }
    let _ = LIT_COS_MIN;
    // Ward must beat Lambert clearly (measured 0.0843 against 0.1346: 0.63).
    assert!(results[0] <= 0.7 * results[1], "Ward not ≤ 0.7 × Lambert");
    // K = 2 is not run here: on this single-material ball with its true normals the second
    // material degenerates into a β = beta_min spike that overfits the kept lights
    // (held-out 4.4). The default options, whatever they are, are held to a measured figure
    // through the CLI in `diligent_ball_cli_default_options_holdout_odd`.
}

/// `spherefit fit --photometric ../shared/data/diligent-ball --holdout odd` through the CLI
/// with every other option at its default (the production path behind the README's
/// `fit` row: the loader, the sphere found in the images, every pixel, the default K and
/// model): the held-out relative RMSE it writes to `residuals.json`, and the stdout line.
#[test]
fn diligent_ball_cli_default_options_holdout_odd() {
    /// Measured 0.0840 with the defaults of this commit (`--materials auto`, which picks
    /// K = 1 on this one-material ball; Ward; the 8192-point BRDF subset of the 15.8k pixels
    /// of the found circle); the bound is issue 12's target (was 0.121 with the old default
    /// K = 2, whose held-out error was 0.1097).
    const TOL_CLI_HOLDOUT: f64 = 0.085;
    let dir = util::Dir::new();
    let out = dir.join("out");
    let o = util::spherefit(["fit", "--photometric"])
        .arg(util::shared_data().join("diligent-ball"))
        .arg("--out")
        .arg(&out)
        .args(["--holdout", "odd"])
        .ok();
    let res = util::read_json(&out.join("residuals.json"));
    let h = res["holdout_relative_rmse"]
        .as_f64()
        .unwrap_or_else(|| panic!("no holdout_relative_rmse in residuals.json:\n{o}"));
    println!("{}\nheld-out relative RMSE {h:.4}", o.stdout);
    assert!(
        o.stdout
            .contains(&format!("held-out relative RMSE (48 lights): {h:.4}")),
        "{o}"
    );
    assert!(h <= TOL_CLI_HOLDOUT, "held-out relative RMSE {h}");
    // K from the data: one material, and the choice explained on stdout and on file.
    let mat = util::read_json(&out.join("material.json"));
    assert_eq!(mat["materials"].as_array().map(Vec::len), Some(1), "{mat}");
    let sel = util::read_json(&out.join("materials-selection.json"));
    assert_eq!(sel["chosen"].as_u64(), Some(1), "{sel}");
    assert!(o.stdout.contains("materials auto: chose K=1"), "{o}");
    let k1 = sel["candidates"][0]["holdout_relative_rmse"].as_f64();
    assert!(k1.is_some_and(|v| v > 0.0 && v < 0.1), "{sel}");
    for f in [
        "material.json",
        "weights.exr",
        "geometry.json",
        "normals.exr",
    ] {
        assert!(out.join(f).is_file(), "no {f}");
    }
}

/// [`Fitter::design`]'s prediction, against what adding each light does: the relative σ it
/// predicts for a candidate light and the one the covariance reports after the light was
/// added and the fit updated, per parameter, as a ratio predicted / after (per-sample
/// noise, as `material.json` reports). Measured on this scene (4 lights fitted, 8
/// candidates, 14 parameters; print with `cargo test -p spherefit-host --test tests
/// design_predicts -- --nocapture`): per parameter 0.52–1.46 (the after-the-fact σ is
/// itself an estimate from each sample's own residual), the largest relative σ (what the
/// plan decides by) within 12%. The bounds: per parameter 0.5–2, the largest ±25%.
const TOL_DESIGN_RATIO: (f64, f64) = (0.5, 2.0);
/// Predicted / after for the largest relative σ of each candidate.
const TOL_DESIGN_WORST: f64 = 0.25;
/// The candidate predicted best must be among the best after the fact: its worst relative σ
/// after adding it at most this factor above the best candidate's.
const TOL_DESIGN_CHOICE: f64 = 1.25;

#[test]
fn design_predicts_the_uncertainty_a_light_adds() {
    use spherefit::fit::{worst, SampleRange};
    let sc = scene(12, 24, 5);
    let valid = vec![true; sc.points.len()];
    let mut f = Fitter::new(FitConfig::default(), sc.points.clone()).unwrap();
    for l in 0..4 {
        f.push_light(sc.lights[l], &sc.obs[l], &valid).unwrap();
    }
    f.refit().unwrap();
    let cov = f.covariance(NoiseModel::PerSample).unwrap();
    let cands: Vec<LightSource> = sc.lights[4..].to_vec();
    let design = f.design(&cov, &cands, SampleRange::ALL).unwrap();
    // With no light added the prediction is the covariance itself.
    let e = f.estimate().unwrap().clone();
    for m in 0..2 {
        let s = cov.sigma(m).unwrap();
        let vals = [
            e.materials[m].rho_d,
            e.materials[m].rho_s,
            [e.materials[m].beta; 3],
        ];
        let sig = [s.rho_d, s.rho_s, [s.beta; 3]];
        for j in 0..7 {
            let (g, c) = (j / 3, j % 3);
            let want = sig[g.min(2)][if j == 6 { 0 } else { c }]
                / vals[g.min(2)][if j == 6 { 0 } else { c }].abs();
            let got = design.now[7 * m + j];
            assert!(
                (got / want - 1.0).abs() < 1e-9,
                "material {m} parameter {j}: now {got} vs covariance {want}"
            );
        }
    }
    println!("candidate: samples, predicted worst rel sigma, after, ratio range over parameters");
    let mut after_worst = Vec::new();
    for (ci, d) in design.candidates.iter().enumerate() {
        let mut g = f.clone();
        g.add_light(cands[ci], &sc.obs[4 + ci], &valid).unwrap();
        let c2 = g.covariance(NoiseModel::PerSample).unwrap();
        let e2 = g.estimate().unwrap();
        let mut rel = vec![0.0; 14];
        for m in 0..2 {
            let s = c2.sigma(m).unwrap();
            let mt = &e2.materials[m];
            for c in 0..3 {
                rel[7 * m + c] = s.rho_d[c] / mt.rho_d[c].abs();
                rel[7 * m + 3 + c] = s.rho_s[c] / mt.rho_s[c].abs();
            }
            rel[7 * m + 6] = s.beta / mt.beta.abs();
        }
        // Materials may come back in the other order after the update.
        let swapped = (e2.materials[0].rho_d[0] - e.materials[1].rho_d[0]).abs()
            < (e2.materials[0].rho_d[0] - e.materials[0].rho_d[0]).abs();
        if swapped {
            rel.rotate_left(7);
        }
        let ratios: Vec<f64> = (0..14).map(|j| d.rel_sigma[j] / rel[j]).collect();
        let (lo, hi) = ratios
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(a, b), &r| (a.min(r), b.max(r)));
        println!(
            "{ci}: {} samples, predicted {:.4}, after {:.4}, ratios {lo:.3}..{hi:.3}",
            d.samples,
            d.worst().0,
            worst(&rel).0
        );
        assert!(
            lo >= TOL_DESIGN_RATIO.0 && hi <= TOL_DESIGN_RATIO.1,
            "candidate {ci}: predicted/after ratios {lo}..{hi}"
        );
        assert!(
            (d.worst().0 / worst(&rel).0 - 1.0).abs() <= TOL_DESIGN_WORST,
            "candidate {ci}: largest relative sigma predicted {} after {}",
            d.worst().0,
            worst(&rel).0
        );
        after_worst.push(worst(&rel).0);
    }
    let chosen = (0..cands.len())
        .min_by(|&a, &b| {
            design.candidates[a]
                .worst()
                .0
                .total_cmp(&design.candidates[b].worst().0)
        })
        .unwrap();
    let best = after_worst.iter().cloned().fold(f64::INFINITY, f64::min);
    println!(
        "chosen {chosen}: after {:.4}, best after {best:.4}",
        after_worst[chosen]
    );
    assert!(after_worst[chosen] <= TOL_DESIGN_CHOICE * best);
}
