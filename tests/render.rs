//! Issue 9: the recovered material at work — `spherefit texture` and `spherefit render`
//! through the CLI on replayed synthetic recordings, against the renderer's truth.
//!
//! The fixtures are the stripes and marble presets at 1280×960 with 7 lights and noise seed
//! 3 (`util::replayed`), as the issue names them.

use std::path::Path;

use spherefit::fit::LIT_COS_MIN;
use spherefit::geometry::{surface, Camera, Intrinsics, Sphere};
use spherefit::linalg::{dot, normalize, sub};
use spherefit_board::storage::imageio::read_hdr_exr;
use spherefit_host::render::mesh::Mesh;
use spherefit_host::result::CaptureResult;
use spherefit_host::shade::{read_exr, Rendered};
use spherefit_host::texture::{cube_sphere_mesh, CubeFace};

use crate::util::{self, median, read_json, Dir};

/// Novel lights against the truth, median relative error over lit target pixels, worst
/// light: the target is 2%; measured 0.28% (stripes) and 0.24% (marble), set by the
/// fit's own accuracy (ρ within ~0.6%, light intensities within ~0.4%); bound at about 2×.
const TOL_NOVEL_MEDIAN: f64 = 0.006;
/// Texture round trip: the render of the texture on its own sphere may exceed the fit's
/// relative residual under that light by this much (resampling image → texture → image).
const TOL_ROUND_TRIP_EXTRA: f64 = 0.01;

/// The novel lights' arm angles (degrees): between and beyond the 7 capture angles
/// (−60, −40, …, 60).
const NOVEL_ARM_DEG: [f64; 9] = [-67.5, -50.0, -35.0, -20.0, -5.0, 10.0, 25.0, 45.0, 65.0];

fn rel_rgb(got: [f32; 3], want: [f32; 3]) -> f64 {
    let d: f64 = (0..3)
        .map(|c| (got[c] as f64 - want[c] as f64).powi(2))
        .sum();
    let w: f64 = (0..3).map(|c| (want[c] as f64).powi(2)).sum();
    (d / w).sqrt()
}

#[test]
fn render_under_the_results_own_lights_reproduces_restored() {
    let fx = util::replayed("stripes", 7, 3);
    let dir = Dir::new();
    let out = dir.join("own.exr");
    util::spherefit(["render"])
        .arg(&fx.result)
        .arg("--out")
        .arg(&out)
        .ok();
    let mut compared = 0usize;
    for k in 0..7 {
        let got = read_exr(&dir.join(format!("own-{k:02}.exr"))).unwrap();
        let (w, h, planes) = spherefit_board::storage::imageio::read_exr_channels(
            &fx.result.join(format!("restored/light-{k:02}.exr")),
        )
        .unwrap();
        assert_eq!((w, h), (got.width, got.height));
        let plane = |n: &str| &planes.iter().find(|(c, _)| c == n).unwrap().1;
        for i in 0..(w * h) as usize {
            if plane("valid")[i] != 1.0 {
                continue;
            }
            let want = [plane("R")[i], plane("G")[i], plane("B")[i]];
            assert_eq!(
                got.rgb[i].map(f32::to_bits),
                want.map(f32::to_bits),
                "light {k} pixel {i}: the render and restored/ differ"
            );
            compared += 1;
        }
    }
    println!("render vs restored/: {compared} pixel-lights compared, all bit-identical");
    assert!(compared > 7 * 100_000, "{compared}");
}

/// The truth's camera and target sphere (`truth/geometry.json`, mm).
fn truth_geometry(rec: &Path) -> (Camera, Sphere) {
    let g = read_json(&rec.join("truth/geometry.json"));
    let c = &g["camera"];
    let f = |k: &str| {
        c[k].as_f64()
            .unwrap_or_else(|| panic!("geometry.json camera.{k}"))
    };
    let camera = Camera::Pinhole(Intrinsics {
        fx: f("fx"),
        fy: f("fy"),
        cx: f("cx"),
        cy: f("cy"),
        dist: [0.0; 5],
    });
    let t = &g["target"];
    let sphere = Sphere {
        center: util::json_vec3(&t["centre_mm"]),
        radius: t["radius_mm"].as_f64().unwrap(),
    };
    (camera, sphere)
}

fn novel_lights(preset: &str) {
    let fx = util::replayed(preset, 7, 3);
    // The same scene (same sphere and texture) under 9 light positions none of the 7 had:
    // other arm angles, a higher elevation (35° instead of 20°) and a shorter arm (650 mm
    // instead of 800 mm).
    let dir = Dir::new();
    let scene = format!(
        "{}[light]\ncommanded_deg = {NOVEL_ARM_DEG:?}\nelevation_deg = 35.0\nradius_mm = 650.0\n",
        util::preset_scene(preset)
    );
    let scene = dir.write("novel.toml", scene);
    let rec9 = dir.join("rec9");
    util::spherefit(["synth", "--scene"])
        .arg(&scene)
        .arg("--out")
        .arg(&rec9)
        .args(["--seed", "3"])
        .ok();
    let out = dir.join("novel.exr");
    util::spherefit(["render"])
        .arg(&fx.result)
        .arg("--lights")
        .arg(rec9.join("truth/lights.json"))
        .arg("--out")
        .arg(&out)
        .ok();
    let (camera, sphere) = truth_geometry(&rec9);
    let (tw, _, tplanes) =
        spherefit_board::storage::imageio::read_exr_channels(&rec9.join("truth/weights.exr"))
            .unwrap();
    let truth_valid = &tplanes.iter().find(|(c, _)| c == "valid").unwrap().1;
    let lights = read_json(&rec9.join("truth/lights.json"));
    let mut worst = 0.0f64;
    println!("{preset}: 9 novel lights (elevation 35°, arm 650 mm, angles {NOVEL_ARM_DEG:?}), median relative error over lit target pixels");
    for k in 0..9 {
        let light = util::json_vec3(&lights["lights"][k]["position"]);
        let truth = read_hdr_exr(&rec9.join(format!("truth/hdr/light-{k:02}.exr"))).unwrap();
        let got: Rendered = read_exr(&dir.join(format!("novel-{k:02}.exr"))).unwrap();
        let (mut errs, mut unobserved) = (Vec::new(), 0usize);
        for (i, &tv) in truth_valid.iter().enumerate() {
            if tv != 1.0 || !truth.valid[i] {
                continue;
            }
            let (x, y) = ((i as u32 % tw) as f64 + 0.5, (i as u32 / tw) as f64 + 0.5);
            let Some(hit) = surface(&camera, &sphere, x, y) else {
                continue;
            };
            if dot(hit.normal, normalize(sub(light, hit.point))) <= LIT_COS_MIN {
                continue;
            }
            if got.unobserved[i] > 0.0 {
                unobserved += 1;
                continue;
            }
            errs.push(rel_rgb(got.rgb[i], truth.rgb[i]));
        }
        let n = errs.len();
        let med = median(errs);
        worst = worst.max(med);
        println!("  light {k}: median {:.3}% over {n} lit pixels ({unobserved} lit but unobserved: the fit's limb margin)", 100.0 * med);
        assert!(n > 30_000, "light {k}: only {n} lit pixels");
    }
    println!(
        "  worst light: {:.3}% (target {:.1}%)",
        100.0 * worst,
        100.0 * TOL_NOVEL_MEDIAN
    );
    assert!(worst <= TOL_NOVEL_MEDIAN, "{preset}: worst median {worst}");
}

#[test]
fn novel_lights_stripes_match_the_truth() {
    novel_lights("stripes");
}

#[test]
fn novel_lights_marble_match_the_truth() {
    novel_lights("marble");
}

#[test]
fn the_texture_on_its_own_sphere_reproduces_the_capture() {
    let fx = util::replayed("stripes", 7, 3);
    let dir = Dir::new();
    let tex = dir.join("tex.exr");
    let o = util::spherefit(["texture"])
        .arg(&fx.result)
        .arg("--out")
        .arg(&tex)
        .ok();
    println!("{}", o.stdout.trim());
    assert!(dir.join("tex.png").is_file());
    let result = CaptureResult::open(&fx.result).unwrap();
    let face = CubeFace::of(&result.geometry);
    let mesh: Mesh = cube_sphere_mesh(&face, 96);
    let obj = dir.write("cube-sphere.obj", mesh.to_obj());
    // One capture light, in the lights.json format.
    let k = 3;
    let all = read_json(&fx.result.join("lights.json"));
    let one = serde_json::json!({ "lights": [all["lights"][k].clone()] });
    let lights = dir.write("one.json", one.to_string());
    let out = dir.join("rt.exr");
    util::spherefit(["render"])
        .arg(&fx.result)
        .arg("--mesh")
        .arg(&obj)
        .arg("--texture")
        .arg(&tex)
        .args([
            "--radius",
            &result.geometry.sphere.radius.to_string(),
            "--supersample",
            "1",
        ])
        .arg("--lights")
        .arg(&lights)
        .arg("--out")
        .arg(&out)
        .ok();
    let got = read_exr(&out).unwrap();
    let hdr = read_hdr_exr(&fx.result.join(format!("hdr/light-{k:02}.exr"))).unwrap();
    let g = &result.geometry;
    let light = result.lights[k];
    let (mut err, mut norm, mut n) = (0.0f64, 0.0f64, 0usize);
    for y in 0..g.height {
        for x in 0..g.width {
            let i = (y * g.width + x) as usize;
            let Some(hit) = surface(&g.camera, &g.sphere, x as f64 + 0.5, y as f64 + 0.5) else {
                continue;
            };
            let on_face = face
                .uv(hit.normal)
                .is_some_and(|[u, v]| (0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&v));
            let p = spherefit::fit::SurfacePoint::from(hit);
            if !on_face || !hdr.valid[i] || light.at(&p).is_none() || got.unobserved[i] > 0.0 {
                continue;
            }
            assert!(
                got.coverage[i] > 0.0,
                "pixel {x},{y} on the face is not covered"
            );
            for c in 0..3 {
                err += (got.rgb[i][c] as f64 - hdr.rgb[i][c] as f64).powi(2);
                norm += (hdr.rgb[i][c] as f64).powi(2);
            }
            n += 1;
        }
    }
    let rel = (err / norm).sqrt();
    let residuals = read_json(&fx.result.join("residuals.json"));
    let fit_rel = residuals["per_light"][k]["relative_rmse"].as_f64().unwrap();
    println!(
        "texture round trip, light {k}: relative RMSE {:.4} over {n} pixels of the face; the fit's own {:.4} (+{} allowed)",
        rel, fit_rel, TOL_ROUND_TRIP_EXTRA
    );
    assert!(n > 50_000, "{n}");
    assert!(rel <= fit_rel + TOL_ROUND_TRIP_EXTRA, "{rel} vs {fit_rel}");
}

/// Bad input: one clear line on stderr, exit status 1, nothing written.
fn refused(args: &[&std::ffi::OsStr], want: &str) {
    let o = util::spherefit(["render"]).args(args).fails();
    let err = &o.stderr;
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    assert!(err.contains(want), "expected '{want}' in: {err}");
}

#[test]
fn render_refuses_bad_input_in_one_line() {
    let fx = util::replayed("stripes", 7, 3);
    let dir = Dir::new();
    let r = fx.result.as_os_str();
    let out = dir.join("x.exr");
    let o = out.as_os_str();
    refused(
        &[
            r,
            "--out".as_ref(),
            o,
            "--mesh".as_ref(),
            "dodecahedron".as_ref(),
        ],
        "unknown built-in mesh 'dodecahedron'",
    );
    refused(
        &[
            r,
            "--out".as_ref(),
            o,
            "--light".as_ref(),
            "0,100,nan".as_ref(),
        ],
        "--light 0,100,nan",
    );
    let no_uv = dir.write("no-uv.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n");
    refused(
        &[r, "--out".as_ref(), o, "--mesh".as_ref(), no_uv.as_os_str()],
        "no-uv.obj: the mesh has no texture coordinates",
    );
    let tex1 = dir.join("one-material.exr");
    spherefit_board::storage::imageio::write_exr_channels(
        &tex1,
        4,
        4,
        &[("m0", &[0.5; 16]), ("valid", &[1.0; 16])],
    )
    .unwrap();
    refused(
        &[
            r,
            "--out".as_ref(),
            o,
            "--mesh".as_ref(),
            "torus".as_ref(),
            "--texture".as_ref(),
            tex1.as_os_str(),
        ],
        "the texture has 1 material channels, the result 2",
    );
    refused(
        &[r, "--out".as_ref(), dir.path().as_os_str()],
        "is a directory",
    );
    refused(
        &[dir.path().as_os_str(), "--out".as_ref(), o],
        "material.json",
    );
    assert!(!out.exists(), "a refused render wrote its output");
}
