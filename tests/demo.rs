//! The README's first command, `spherefit demo --out DIR`, as it is (the default scene:
//! `stripes`, 7 lights, 1280×960): it must synthesise, replay, print a comparison that is
//! `spherefit report`'s on its own outputs, meet the issues' accuracy targets, and render
//! Fig. 3 into `result/fig3/`. Then its refusal of a directory it did not make.

use spherefit_board::storage::imageio;
use spherefit_host::report::compare;

use crate::util::{self, spherefit, Dir};

/// The issues' targets (issues 3 and 4), which the default scene meets (measured, seed 1:
/// light positions 0.26%, intensities 0.37%, ρd and ρs 0.65%, β 0.12%, weights 0.0179;
/// `tests/accuracy.rs` holds another seed to twice its figures).
const TOL_LIGHT_POSITION: f64 = util::issue3::TOL_LIGHT_POSITION_FRACTION;
const TOL_INTENSITY: f64 = util::issue3::TOL_INTENSITY_FRACTION;
const TOL_RHO: f64 = 0.02;
const TOL_BETA: f64 = 0.03;
const TOL_WEIGHT_RMSE: f64 = 0.02;
/// Each Fig. 3 tile shows its object: at least this fraction of its pixels is lit (measured
/// 14–29%).
const MIN_LIT_FRACTION: f64 = 0.10;

#[test]
fn readme_demo_runs_and_renders_fig3() {
    let dir = Dir::new();
    let out = dir.join("demo");
    let o = spherefit(["demo", "--out"]).arg(&out).ok();
    let (rec, result) = (out.join("recording"), out.join("result"));
    for f in [
        "material.json",
        "weights.exr",
        "weights.png",
        "lights.json",
        "residuals.json",
        "scene.json",
        "reference-spheres/material-0.png",
        "reference-spheres/material-1.png",
        "restored/light-00.exr",
        "hdr/light-06.exr",
        "fig3/fig3.png",
    ] {
        assert!(result.join(f).is_file(), "no result/{f}:\n{o}");
    }
    // What it printed is the comparison of its own outputs, as `spherefit report` prints it.
    let c = compare(&rec.join("truth"), &result).unwrap();
    assert!(
        o.stdout
            .contains(&format!("recovered vs truth (stripes):\n{c}")),
        "{o}"
    );
    let report = spherefit(["report"])
        .arg(&result)
        .arg("--truth")
        .arg(rec.join("truth"))
        .ok();
    assert_eq!(report.stdout, c.to_string());
    assert_eq!(c.lights.len(), 7);
    for (k, l) in c.lights.iter().enumerate() {
        let (p, i) = (l.position_rel.unwrap(), l.intensity_rel.unwrap());
        assert!(p <= TOL_LIGHT_POSITION, "light {k}: position {p}");
        assert!(i <= TOL_INTENSITY, "light {k}: intensity {i}");
    }
    for (m, mm) in c.materials.iter().enumerate() {
        assert!(
            mm.rho_d_rel() <= TOL_RHO && mm.rho_s_rel() <= TOL_RHO,
            "material {m}: {mm:?}"
        );
        assert!(mm.beta_rel() <= TOL_BETA, "material {m}: {mm:?}");
        assert!(mm.weight_rmse <= TOL_WEIGHT_RMSE, "material {m}: {mm:?}");
    }
    // Fig. 3: teapot and torus under each of the two novel lights, and the 2×2 montage,
    // each tile showing its object.
    for mesh in ["teapot", "torus"] {
        for tag in ["a", "b"] {
            for ext in ["exr", "png"] {
                let p = result.join(format!("fig3/{mesh}-{tag}.{ext}"));
                assert!(p.is_file(), "no {}", p.display());
            }
        }
    }
    let fig = imageio::read_png(&result.join("fig3/fig3.png")).unwrap();
    let (w, h) = (fig.width as usize, fig.height as usize);
    assert_eq!(fig.channels, 3);
    for (ty, tx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
        let (mut lit, mut all) = (0usize, 0usize);
        for y in ty * h / 2..(ty + 1) * h / 2 {
            for x in tx * w / 2..(tx + 1) * w / 2 {
                let px = &fig.data[(y * w + x) * 3..(y * w + x) * 3 + 3];
                lit += px.iter().any(|&v| v > 10) as usize;
                all += 1;
            }
        }
        let frac = lit as f64 / all as f64;
        println!("fig3 tile ({ty}, {tx}): {:.1}% lit", 100.0 * frac);
        assert!(frac >= MIN_LIT_FRACTION, "fig3 tile ({ty}, {tx}): {frac}");
    }
    assert!(
        o.stdout.contains("fig3/fig3.png"),
        "the demo names Fig. 3:\n{o}"
    );
}

/// `demo --out` over a directory it did not make is refused, naming it, and nothing in it
/// changes.
#[test]
fn demo_refuses_a_directory_it_did_not_make() {
    let dir = Dir::new();
    let keep = dir.write("mine/notes.txt", "not a demo");
    let o = spherefit(["demo", "--out"]).arg(dir.join("mine")).fails();
    assert!(
        o.stderr.contains("mine") && o.stderr.contains("not made by `spherefit demo`"),
        "{o}"
    );
    assert_eq!(std::fs::read_to_string(keep).unwrap(), "not a demo");
    assert_eq!(std::fs::read_dir(dir.join("mine")).unwrap().count(), 1);
}
