//! End-to-end accuracy on synthetic recordings: `spherefit synth` then `spherefit replay`
//! through the CLI, compared with the renderer's truth by
//! [`spherefit_host::report::compare`], for the `stripes` and `marble` presets with 7 and
//! 12 lights.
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
//! Bounds: [`ISSUE`] holds the targets of issues 3 and 4. Where a case does not meet one,
//! its bound is the figure reached (measured with the commands in `docs/synth.md`, rounded
//! up by about 10%) and the comment says why; a regression past it fails.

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

/// Camera resolution of the accuracy scene (see the module doc).
const WIDTH: u32 = 1280;
/// See [`WIDTH`].
const HEIGHT: u32 = 960;

/// Renders `preset` at [`WIDTH`]×[`HEIGHT`] with `lights` positions, replays it and compares.
fn case(preset: &str, lights: usize) -> Comparison {
    let scene = format!("preset = \"{preset}\"\n[camera]\nwidth = {WIDTH}\nheight = {HEIGHT}\n");
    let (dir, rec) = util::synth(&scene, &["--lights", &lights.to_string()]);
    let out = dir.join("out");
    util::replay(&rec, &out, &[]);
    let c = compare(&rec.join("truth"), &out).unwrap();
    println!("{preset}, {lights} lights:\n{c}");
    c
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
    let c = case(preset, lights);
    assert_eq!(c.lights.len(), lights);
    let w = worst(&c);
    println!("{preset}, {lights} lights: worst {w:?}\n  bounds {bounds:?}\n  issue {ISSUE:?}");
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
}

// Met in every case: light positions within 0.5% of the distance (worst light 0.22–0.27%),
// intensities within 1% (0.37–0.52%), ρd and ρs within 2% (0.43–0.65%), β within 3%
// (≤ 0.12%); stripes' weight RMSE within 0.02 (0.0179 and 0.0133). Not met: marble's
// weight RMSE (0.0365 with 7 lights, 0.0270 with 12), all of it the vein material's, which
// is pure on 7.7% of the target and has a colour nearly parallel to the stone's (ρd 0.14
// 0.20 0.16 against 0.78 0.76 0.72), so the stone pixels' sensor noise reads as vein
// weight. That is the noise floor, not the fit: per-pixel NNLS given the true BRDFs, lights
// and geometry reaches 0.038–0.045 (7 lights) and 0.029 (12) on the same replayed HDR
// (`docs/fit.md`, "The marble's weight noise floor"). The bounds below are the figures reached.

#[test]
fn stripes_7_lights() {
    check("stripes", 7, ISSUE);
}

#[test]
fn stripes_12_lights() {
    check("stripes", 12, ISSUE);
}

#[test]
fn marble_7_lights() {
    check(
        "marble",
        7,
        Bounds {
            // Issue: 0.02; reached 0.0365 (the vein material, see above).
            weight_rmse: 0.040,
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
            // Issue: 0.02; reached 0.0270.
            weight_rmse: 0.030,
            ..ISSUE
        },
    );
}
