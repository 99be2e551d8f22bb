//! End-to-end accuracy on synthetic recordings: `spherefit synth` then `spherefit replay`
//! through the CLI (the shared `util::replayed` fixtures, noise seed 3), compared with the
//! renderer's truth by [`spherefit_host::report::compare`], for the `stripes` and `marble`
//! presets with 7 and 12 lights.
//!
//! The scene is each preset with the camera at 1280×960, written out in the scene file so
//! that the check does not move with the presets' size (the presets' 200 mm lens and 36 mm
//! sensor, so fx ≈ 7111 px; balls ≈ 96 px radius, target ≈ 190 px, 113k target pixels):
//! a lab's 1.2 MP sensor. At 640×480 the balls are 48 px and triangulated the 800 mm light
//! to only 1.5–4.3% of its distance (measured on stripes, 7 lights, earlier code). Ball
//! circles drop dim limb edges (`src/geometry/detect.rs`, `DIM_LIMB_FRACTION`). The fit
//! runs its BRDF step on the default [`spherefit::fit::FitConfig::brdf_points`] subset (8192
//! points, a deterministic stride) and solves every pixel's weights afterwards, which keeps
//! a replay at 10–35 s in release.
//!
//! Bounds: each case's own, twice the figure it reaches (rounded up), and never looser than
//! [`ISSUE`], the targets of issues 3 and 4. The weight maps are held to the floor this
//! test computes itself, [`true_brdf_weight_floor`]: per-pixel NNLS given the true BRDFs,
//! lights and geometry on the same replayed HDR; the fit must stay within
//! [`TOL_WEIGHT_FLOOR_FACTOR`] of it, per material.

use std::path::Path;

use spherefit::fit::{LightSource, SurfacePoint};
use spherefit::geometry::{Camera, Intrinsics};
use spherefit::ward::Ward;
use spherefit::HdrImage;
use spherefit_board::storage::imageio;
use spherefit_host::report::{compare, Comparison};

use crate::util;
use crate::util::issue3::{TOL_INTENSITY_FRACTION, TOL_LIGHT_POSITION_FRACTION};

/// Largest allowed error of each figure (fractions).
#[derive(Debug, Clone, Copy)]
struct Bounds {
    /// Light position error / light distance, worst light.
    light_position: f64,
    /// Light intensity, worst channel and light (up to the response's per-channel scale).
    intensity: f64,
    /// ρd, worst channel and material.
    rho_d: f64,
    /// ρs, worst channel and material.
    rho_s: f64,
    /// β, worst material.
    beta: f64,
    /// Weight-map RMSE (absolute, weights under the 99.5th-percentile convention).
    weight_rmse: f64,
}

/// Each material's weight RMSE over the true-BRDF floor ([`true_brdf_weight_floor`]):
/// measured 0.92–0.98.
const TOL_WEIGHT_FLOOR_FACTOR: f64 = 1.05;

/// The issues' targets: lights (issue 3) within 0.5% of the distance and 1% in intensity;
/// materials (issue 4) ρd and ρs within 2% per channel, β within 3%, weight RMSE ≤ 0.02.
const ISSUE: Bounds = Bounds {
    light_position: TOL_LIGHT_POSITION_FRACTION,
    intensity: TOL_INTENSITY_FRACTION,
    rho_d: 0.02,
    rho_s: 0.02,
    beta: 0.03,
    weight_rmse: 0.02,
};

/// Noise seed of the accuracy recordings: the render tests' (`util::replayed`), so the
/// stripes fixture is made once per run.
const SEED: u64 = 3;

/// `preset` at 1280×960 with `lights` positions (`util::preset_scene`), replayed, compared,
/// with the true-BRDF weight floor of each truth material on the same replay.
fn case(preset: &str, lights: usize) -> (Comparison, [f64; 2]) {
    let fx = util::replayed(preset, lights, SEED);
    let truth = fx.recording.join("truth");
    let c = compare(&truth, &fx.result).unwrap();
    println!("{preset}, {lights} lights:\n{c}");
    let floor = true_brdf_weight_floor(&truth, &fx.result);
    (c, floor)
}

/// The weight RMSE per truth material that per-pixel NNLS reaches given the *true* BRDFs,
/// lights and geometry (`truth/`), on the replay's own HDR images (`OUT/hdr/`): the
/// estimator's floor at this noise, which perfect BRDFs would give (`docs/fit.md`, "The
/// marble's weight noise floor"). Samples as the fit takes them (`LightSource::at`: n·l >
/// `LIT_COS_MIN`, valid HDR); the HDR's per-channel scale (a recovered response fixes
/// radiance only up to one) from the median ratio to the noiseless `truth/hdr/`; weights
/// under the scale convention (99.5th percentile); RMSE over the pixels `compare` scores.
fn true_brdf_weight_floor(truth: &Path, out: &Path) -> [f64; 2] {
    let geo = util::read_json(&truth.join("geometry.json"));
    let cam = &geo["camera"];
    let f = |k: &str| cam[k].as_f64().unwrap();
    let w = cam["width"].as_u64().unwrap() as usize;
    let intr = Intrinsics {
        fx: f("fx"),
        fy: f("fy"),
        cx: f("cx"),
        cy: f("cy"),
        dist: std::array::from_fn(|i| cam["dist"][i].as_f64().unwrap()),
    };
    let camera = Camera::Pinhole(intr);
    let centre = util::json_vec3(&geo["target"]["centre_mm"]);
    let radius = geo["target"]["radius_mm"].as_f64().unwrap();
    let mats: Vec<Ward> = util::read_json(&truth.join("material.json"))["materials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| Ward {
            rho_d: util::json_vec3(&m["rho_d"]),
            rho_s: util::json_vec3(&m["rho_s"]),
            beta: m["beta"].as_f64().unwrap(),
        })
        .collect();
    let lights: Vec<LightSource> = util::read_json(&truth.join("lights.json"))["lights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| LightSource::Point {
            position: util::json_vec3(&l["position"]),
            intensity: util::json_vec3(&l["intensity"]),
        })
        .collect();
    let channels = |p: &Path| {
        let (_, _, ch) = imageio::read_exr_channels(p).unwrap();
        move |name: &str| ch.iter().find(|(n, _)| n == name).unwrap().1.clone()
    };
    let tw = channels(&truth.join("weights.exr"));
    let (t0, t1, tvalid) = (tw("m0"), tw("m1"), tw("valid"));
    let gvalid = channels(&out.join("weights.exr"))("valid");
    let hdr = |dir: &Path, k: usize| {
        imageio::read_hdr_exr(&dir.join(format!("hdr/light-{k:02}.exr"))).unwrap()
    };
    let got: Vec<HdrImage> = (0..lights.len()).map(|k| hdr(out, k)).collect();
    let noiseless: Vec<HdrImage> = (0..lights.len()).map(|k| hdr(truth, k)).collect();
    // The truth pixels' surface points (ray–sphere, nearest root).
    let pixels: Vec<(usize, SurfacePoint)> = (0..tvalid.len())
        .filter(|&i| tvalid[i] > 0.5)
        .map(|i| {
            let (o, d) = camera.ray((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            let oc: [f64; 3] = std::array::from_fn(|a| o[a] - centre[a]);
            let b = oc[0] * d[0] + oc[1] * d[1] + oc[2] * d[2];
            let disc = b * b - (oc.iter().map(|x| x * x).sum::<f64>() - radius * radius);
            assert!(disc >= 0.0, "truth pixel {i} misses the target");
            let t = -b - disc.sqrt();
            let x: [f64; 3] = std::array::from_fn(|a| o[a] + t * d[a]);
            let point = SurfacePoint {
                normal: std::array::from_fn(|a| (x[a] - centre[a]) / radius),
                view: d.map(|v| -v),
                position: x,
            };
            (i, point)
        })
        .collect();
    let scale: [f64; 3] = std::array::from_fn(|c| {
        let mut r: Vec<f64> = (0..lights.len())
            .flat_map(|k| {
                let (g, n) = (&got[k], &noiseless[k]);
                pixels
                    .iter()
                    .filter(move |(i, _)| g.valid[*i] && n.rgb[*i][c] > 0.0)
                    .map(move |(i, _)| g.rgb[*i][c] as f64 / n.rgb[*i][c] as f64)
            })
            .collect();
        util::median(std::mem::take(&mut r))
    });
    let mut est: Vec<(usize, [f64; 2])> = Vec::new();
    for (i, p) in &pixels {
        let (mut g, mut h, mut usable) = ([[0.0f64; 2]; 2], [0.0f64; 2], false);
        for (k, light) in lights.iter().enumerate() {
            let Some((geom, irr)) = light.at(p) else {
                continue;
            };
            if !got[k].valid[*i] {
                continue;
            }
            usable = true;
            let a = [mats[0].radiance(&geom, irr), mats[1].radiance(&geom, irr)];
            for c in 0..3 {
                let o = got[k].rgb[*i][c] as f64 / scale[c];
                for m in 0..2 {
                    h[m] += a[m][c] * o;
                    for q in 0..2 {
                        g[m][q] += a[m][c] * a[q][c];
                    }
                }
            }
        }
        if usable {
            est.push((*i, util::nnls2(g, h)));
        }
    }
    let norm: [f64; 2] = std::array::from_fn(|m| {
        let mut col: Vec<f64> = est.iter().map(|(_, w)| w[m]).collect();
        util::nearest_rank(&mut col, 0.995)
    });
    let scored: Vec<&(usize, [f64; 2])> = est.iter().filter(|(i, _)| gvalid[*i] > 0.5).collect();
    let truth_w = [&t0, &t1];
    std::array::from_fn(|m| {
        let se: f64 = scored
            .iter()
            .map(|(i, w)| (w[m] / norm[m] - truth_w[m][*i] as f64).powi(2))
            .sum();
        (se / scored.len() as f64).sqrt()
    })
}

/// The worst figures of a comparison, as [`Bounds`].
fn worst(c: &Comparison) -> Bounds {
    let fold = |it: &mut dyn Iterator<Item = f64>| it.fold(0.0f64, f64::max);
    let pos: Vec<f64> = c
        .lights
        .iter()
        .map(|l| l.position_rel.expect("light position recovered"))
        .collect();
    let int: Vec<f64> = c
        .lights
        .iter()
        .map(|l| l.intensity_rel.expect("light intensity recovered"))
        .collect();
    Bounds {
        light_position: fold(&mut pos.into_iter()),
        intensity: fold(&mut int.into_iter()),
        rho_d: fold(&mut c.materials.iter().map(|m| m.rho_d_rel())),
        rho_s: fold(&mut c.materials.iter().map(|m| m.rho_s_rel())),
        beta: fold(&mut c.materials.iter().map(|m| m.beta_rel())),
        weight_rmse: fold(&mut c.materials.iter().map(|m| m.weight_rmse)),
    }
}

fn check(preset: &str, lights: usize, bounds: Bounds) {
    let (c, floor) = case(preset, lights);
    assert_eq!(c.lights.len(), lights);
    let w = worst(&c);
    println!("{preset}, {lights} lights: worst {w:?}\n  bounds {bounds:?}\n  issue {ISSUE:?}");
    for (m, mm) in c.materials.iter().enumerate() {
        println!(
            "{preset}, {lights} lights, material {m}: weight RMSE {:.4}, true-BRDF floor {:.4}, ratio {:.3}",
            mm.weight_rmse,
            floor[m],
            mm.weight_rmse / floor[m]
        );
    }
    println!(
        "{preset}, {lights} lights: coverage {:.4}",
        c.coverage.fraction()
    );
    let checks = [
        ("light position", w.light_position, bounds.light_position),
        ("intensity", w.intensity, bounds.intensity),
        ("rho_d", w.rho_d, bounds.rho_d),
        ("rho_s", w.rho_s, bounds.rho_s),
        ("beta", w.beta, bounds.beta),
        ("weight RMSE", w.weight_rmse, bounds.weight_rmse),
    ];
    for (what, got, bound) in checks {
        assert!(
            got <= bound,
            "{preset}, {lights} lights: {what} {got:.5} above the bound {bound:.5}"
        );
    }
    for (m, mm) in c.materials.iter().enumerate() {
        assert!(
            mm.weight_rmse <= TOL_WEIGHT_FLOOR_FACTOR * floor[m],
            "{preset}, {lights} lights, material {m}: weight RMSE {} above {TOL_WEIGHT_FLOOR_FACTOR} x the true-BRDF floor {}",
            mm.weight_rmse,
            floor[m]
        );
    }
}

// Measured (seed 3, `cargo test -p spherefit-host --test tests -- accuracy:: --nocapture`):
//
// | case        | position | intensity | ρd    | ρs    | β      | weight RMSE / floor (material 0, 1) |
// |-------------|----------|-----------|-------|-------|--------|-------------------------------------|
// | stripes, 7  | 0.17%    | 0.65%     | 0.66% | 0.53% | 0.19%  | 0.0074 / 0.0076, 0.0175 / 0.0187    |
// | stripes, 12 | 0.31%    | 0.72%     | 0.57% | 0.40% | 0.081% | 0.0058 / 0.0061, 0.0137 / 0.0149    |
// | marble, 7   | 0.18%    | 0.66%     | 0.59% | 0.40% | 0.11%  | 0.0106 / 0.0109, 0.0358 / 0.0369    |
// | marble, 12  | 0.31%    | 0.57%     | 0.48% | 0.42% | 0.029% | 0.0083 / 0.0086, 0.0273 / 0.0287    |
//
// Marble's vein weights miss the issue's 0.02: the vein is pure on 7.7% of the target and
// its colour is nearly parallel to the stone's (ρd 0.14 0.20 0.16 against 0.78 0.76 0.72),
// so the stone pixels' sensor noise reads as vein weight. That is the noise floor, not the
// fit: NNLS with the true BRDFs does no better (it does a little worse: the fit's support
// penalty keeps pure pixels pure), so the bound is the floor (`docs/fit.md`, "The marble's
// weight noise floor").

#[test]
fn stripes_7_lights() {
    check(
        "stripes",
        7,
        Bounds {
            light_position: 0.0034,
            rho_d: 0.013,
            rho_s: 0.011,
            beta: 0.004,
            ..ISSUE
        },
    );
}

#[test]
fn stripes_12_lights() {
    check(
        "stripes",
        12,
        Bounds {
            rho_d: 0.012,
            rho_s: 0.008,
            beta: 0.0017,
            ..ISSUE
        },
    );
}

#[test]
fn marble_7_lights() {
    check(
        "marble",
        7,
        Bounds {
            light_position: 0.0037,
            rho_d: 0.012,
            rho_s: 0.0081,
            beta: 0.0022,
            // Issue: 0.02 (see above); the floor factor holds it.
            weight_rmse: 0.072,
            ..ISSUE
        },
    );
}

#[test]
fn marble_12_lights() {
    check(
        "marble",
        12,
        Bounds {
            rho_d: 0.0096,
            rho_s: 0.0085,
            beta: 0.0006,
            // Issue: 0.02 (see above); the floor factor holds it.
            weight_rmse: 0.055,
            ..ISSUE
        },
    );
}
