//! Issue 10: `spherefit export` checked by the target tools themselves — the glTF by the
//! Khronos glTF-Validator, the `.mtlx` by MaterialX's `Document.validate()`, and the Mitsuba
//! scenes rendered by Mitsuba 3 against `spherefit render` of the same scene — on the issue's
//! own results: the stripes and marble presets at 7 lights, `synth --seed 3`, replayed
//! (`util::replayed`).
//!
//! The tools are installed by `.ci/validators` (run by `.ci/setup`) under
//! `target/validators/`; a test whose tool is missing fails and names that script.
//!
//! The figures (`cargo test -p spherefit-host --test tests -- export:: --nocapture`) are
//! quoted in docs/export.md.

use std::path::{Path, PathBuf};
use std::process::Command;

use spherefit::ward::Ward;
use spherefit_host::cli::{Cli, Command as Sub};
use spherefit_host::export::convert::{self, GltfTable};
use spherefit_host::export::model::MitsubaMaterial;
use spherefit_host::export::report::{interior_pixels, relative_rmse};
use spherefit_host::export::shader::BlendShader;
use spherefit_host::export::{self as export, ExportScene};
use spherefit_host::render::camera::ViewSpec;
use spherefit_host::render::mesh::{self, SCENE_RADIUS_MM};
use spherefit_host::render::trace::{self, PointLight, RenderOptions, Scene};
use spherefit_host::shade::{read_exr, Rendered};
use spherefit_host::texture::Texture;

use crate::util::{self, read_json, Dir};

/// The workspace root.
fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A validator installed by `.ci/validators`, or a panic that says to run it.
fn tool(relative: &str) -> PathBuf {
    let path = root().join("target/validators").join(relative);
    assert!(
        path.exists(),
        "{} is missing: run `bash .ci/validators` (called by .ci/setup) to install the \
         pinned export validators",
        path.display()
    );
    path
}

fn python() -> PathBuf {
    tool("venv/bin/python")
}

fn run(cmd: &mut Command) -> String {
    let out = cmd
        .output()
        .unwrap_or_else(|e| panic!("{cmd:?} does not start: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// The issue's teapot scene: the built-in teapot (60k triangles) under two novel point lights
/// at about 50° from the camera (intensity: the result's mean), a look-at camera at 256×192.
const TEAPOT: [&str; 12] = [
    "--mesh",
    "teapot",
    "--eye",
    "0,80,350",
    "--fov",
    "40",
    "--size",
    "256x192",
    "--light",
    "200,300,250",
    "--light=-250,100,150",
    "--tile",
];

/// `spherefit export RESULT --format FORMAT --out OUT ARGS...`, which must succeed; prints
/// its output and returns the report.
fn export_cli(result: &Path, format: &str, out: &Path, args: &[&str]) -> serde_json::Value {
    let o = util::spherefit(["export"])
        .arg(result)
        .args(["--format", format, "--out"])
        .arg(out)
        .args(args)
        .ok();
    eprint!("{}", o.stdout);
    read_json(&out.join("export-report.json"))
}

/// The same export's scene, assembled in-process from the same command line.
fn prepared(result: &Path, out: &Path, args: &[&str]) -> spherefit_host::cmd::export::Prepared {
    use clap::Parser;
    let mut line: Vec<String> = ["spherefit", "export"].map(String::from).to_vec();
    line.push(result.display().to_string());
    line.extend(["--format", "mitsuba", "--out"].map(String::from));
    line.push(out.display().to_string());
    line.extend(args.iter().map(|a| a.to_string()));
    let Sub::Export(a) = Cli::parse_from(line).command else {
        unreachable!("parsed as export")
    };
    spherefit_host::cmd::export::prepare(&a).unwrap()
}

/// Renders `scene` with Mitsuba 3 (tests/export/mitsuba_render.py: one light at a time,
/// summed) at `spp` samples per pixel.
fn mitsuba(scene: &Path, out: &Path, spp: u32) -> Rendered {
    let printed = run(Command::new(python())
        .arg(root().join("tests/export/mitsuba_render.py"))
        .arg(scene)
        .arg(out)
        .arg(spp.to_string()));
    eprint!("{printed}");
    read_exr(out).unwrap()
}

/// Mitsuba's samples per pixel in the scene comparisons (stratified: 8×8 jittered), and
/// spherefit's regular sub-samples per side: measured, the Ward plugin's difference with
/// spherefit falls from 1.3% at 16 spp to 0.3% at 64 (marble, whose veins vary inside a
/// pixel), so the comparison is not limited by pixel sampling noise at 64.
const MITSUBA_SPP: u32 = 64;
const SPHEREFIT_SAMPLES_PER_SIDE: &str = "8";

/// Mitsuba against spherefit on the same material: the *renderer* difference. Measured
/// 0.2–0.3% (docs/export.md) for both the portable scene (Mitsuba's stock BSDFs against
/// spherefit's evaluation of the same tree) and the exact one (the Ward plugin against
/// `spherefit render`); bound at about 3×, leaving room for Mitsuba's f32 arithmetic and its
/// jittered samples against spherefit's regular grid.
const RENDERER_TOLERANCE: f64 = 0.01;
/// The issue's target for Mitsuba's render of the exported scene against `spherefit
/// render`; met by the exact (Ward plugin) scene.
const ISSUE_TARGET: f64 = 0.05;
/// The portable scene's conversion cost in the render (the fitted microfacet material
/// against Ward in spherefit's renderer), measured 1.0% (stripes) and 1.4% (marble) in this
/// scene; bound at 2× the larger, so a regression of the fit shows.
const PORTABLE_CONVERSION_BOUND: f64 = 0.03;
/// The report's own figure (2×2 samples per pixel) against the same at 8×8.
const REPORT_SAMPLING: f64 = 0.003;

fn mitsuba_teapot(preset: &str) {
    let fx = util::replayed(preset, 7, 3);
    let dir = Dir::new();
    let out = dir.join("mitsuba");
    let report = export_cli(&fx.result, "mitsuba", &out, &TEAPOT);
    for f in report["files"].as_array().unwrap() {
        assert!(out.join(f.as_str().unwrap()).is_file(), "{f}");
    }
    // spherefit render of the same scene: the report's own command line, 8×8 sub-samples.
    let line = report["provenance"]["render_equivalent"].as_str().unwrap();
    let ward_exr = dir.join("ward.exr");
    let words: Vec<String> = line
        .split_whitespace()
        .skip(2)
        .map(|w| {
            if w == "IMG.exr" {
                ward_exr.display().to_string()
            } else {
                w.to_string()
            }
        })
        .collect();
    let o = util::spherefit(["render"])
        .args(&words)
        .args(["--supersample", SPHEREFIT_SAMPLES_PER_SIDE])
        .ok();
    eprint!("{}", o.stdout);
    let ward = read_exr(&ward_exr).unwrap();
    // spherefit's own evaluation of scene.xml's converted tree, same sampling.
    let p = prepared(&fx.result, &dir.join("unused"), &TEAPOT);
    let scene = p.scene();
    let fits: Vec<_> = scene
        .materials
        .iter()
        .map(|w| convert::fit_mitsuba(w).params)
        .collect();
    let tree = export::mitsuba::build(&scene, &fits).unwrap();
    let view = scene.view().unwrap();
    let options = RenderOptions {
        samples_per_side: 8,
        shadows: true,
    };
    let converted = Rendered::from_trace(trace::render(
        &Scene::new(scene.mesh.clone()),
        scene.lights,
        &view,
        &BlendShader::<MitsubaMaterial>::new(&tree.materials, &tree.planes),
        &options,
    ));
    let portable = mitsuba(
        &out.join("scene.xml"),
        &dir.join("portable.exr"),
        MITSUBA_SPP,
    );
    let exact = mitsuba(
        &out.join("scene-ward.xml"),
        &dir.join("exact.exr"),
        MITSUBA_SPP,
    );
    let pixels = interior_pixels(&ward);
    let e = |a: &Rendered, b: &Rendered| relative_rmse(&a.rgb, &b.rgb, &pixels);
    let (renderer, conversion, total) = (
        e(&portable, &converted),
        e(&converted, &ward),
        e(&portable, &ward),
    );
    let exact_total = e(&exact, &ward);
    let report_conversion = report["render"]["relative_rmse"].as_f64().unwrap();
    let fit_errors: Vec<f64> = report["materials"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["relative_rmse"].as_f64().unwrap())
        .collect();
    eprintln!(
        "{preset} teapot {}x{}, 2 lights, {} interior px, Mitsuba {MITSUBA_SPP} spp vs spherefit \
         {s}x{s}:\n  exact (scene-ward.xml, Ward plugin) vs spherefit render: {exact_total:.4}\n  \
         portable (scene.xml) vs spherefit render: {total:.4} = conversion {conversion:.4} \
         (spherefit: converted vs Ward; the report's 2x2 figure {report_conversion:.4}) + \
         renderers {renderer:.4} (Mitsuba vs spherefit, same converted BSDF)\n  per-material \
         BRDF fits {fit_errors:.4?}",
        ward.width,
        ward.height,
        pixels.len(),
        s = SPHEREFIT_SAMPLES_PER_SIDE
    );
    // Most of the image is surface, and it is lit.
    assert!(pixels.len() > 4000, "{}", pixels.len());
    let lit = pixels.iter().filter(|&&i| ward.rgb[i][0] > 0.0).count();
    assert!(lit > pixels.len() / 2, "{lit} lit of {}", pixels.len());
    assert!(
        exact_total < RENDERER_TOLERANCE,
        "{preset}: Ward plugin {exact_total}"
    );
    assert!(exact_total < ISSUE_TARGET);
    assert!(
        renderer < RENDERER_TOLERANCE,
        "{preset}: renderer {renderer}"
    );
    assert!(
        conversion < PORTABLE_CONVERSION_BOUND,
        "{preset}: conversion {conversion}"
    );
    assert!(
        (report_conversion - conversion).abs() < REPORT_SAMPLING,
        "{preset}: report {report_conversion} vs {conversion}"
    );
}

#[test]
fn mitsuba_renders_the_exported_stripes_teapot_as_spherefit_renders_it() {
    mitsuba_teapot("stripes");
}

#[test]
fn mitsuba_renders_the_exported_marble_teapot_as_spherefit_renders_it() {
    mitsuba_teapot("marble");
}

/// Lightings of the teapot (camera at 0,80,350) at growing angles ψ between light and camera
/// (as seen from the origin): the conversion's cost depends on it.
const LIGHTINGS: [(&str, &[&str]); 4] = [
    ("front, psi 8", &["--light", "50,120,400"]),
    (
        "two lights, psi 45 and 57",
        &["--light", "200,300,250", "--light=-250,100,150"],
    ),
    ("side, psi 90", &["--light", "350,0,0"]),
    ("back, psi 127", &["--light", "0,250,-300"]),
];

#[test]
fn the_front_lit_direction_set_lowers_the_render_error_of_front_lit_scenes() {
    // Issue 10's question (a): the Mitsuba conversion fitted over the standard (front-lit
    // sphere images) and over the hemisphere set (lights anywhere above the surface), each
    // rendered against Ward in the teapot scene under four lightings.
    let base = [
        "--mesh", "teapot", "--eye", "0,80,350", "--fov", "40", "--size", "256x192", "--tile",
    ];
    let dir = Dir::new();
    for preset in ["stripes", "marble"] {
        let fx = util::replayed(preset, 7, 3);
        for (name, lights) in LIGHTINGS {
            let args: Vec<&str> = base.iter().chain(lights.iter()).copied().collect();
            let p = prepared(&fx.result, &dir.join("unused"), &args);
            let scene = p.scene();
            let error = |set: &convert::DirectionSet| {
                let fits: Vec<_> = scene
                    .materials
                    .iter()
                    .map(|w| convert::fit_mitsuba_over(set, w).params)
                    .collect();
                let tree = export::mitsuba::build(&scene, &fits).unwrap();
                let shader = BlendShader::<MitsubaMaterial>::new(&tree.materials, &tree.planes);
                export::report::compare(&scene, &shader, 2)
                    .unwrap()
                    .relative_rmse
            };
            let front = error(convert::DirectionSet::standard());
            let all = error(convert::DirectionSet::hemisphere());
            eprintln!(
                "{preset} teapot, {name}: render conversion (Mitsuba) fitted over front-lit spheres {front:.4}, over the hemisphere {all:.4}"
            );
            if name.starts_with("front") || name.starts_with("two") {
                assert!(front < all, "{preset}, {name}: {front} vs {all}");
            }
        }
    }
}

/// The exported Ward plugin against spherefit's Ward: Mitsuba evaluates it in f32.
const TOL_PLUGIN_F32: f64 = 1e-5;

#[test]
fn the_mitsuba_ward_plugin_is_spherefits_ward_brdf() {
    let w = STRIPES[1];
    let mut rng = spherefit::rng::XorShift64::new(10);
    let mut dir = || {
        let z = 2.0 * rng.next_f64() - 1.0;
        let phi = 2.0 * std::f64::consts::PI * rng.next_f64();
        let r = (1.0 - z * z).sqrt();
        [r * phi.cos(), r * phi.sin(), z]
    };
    let pairs: Vec<[[f64; 3]; 2]> = (0..400).map(|_| [dir(), dir()]).collect();
    let cases = serde_json::json!({
        "material": {"rho_d": w.rho_d, "rho_s": w.rho_s, "beta": w.beta},
        "pairs": pairs,
    });
    let dir = Dir::new();
    let plugin = dir.write("ward.py", export::mitsuba::WARD_PLUGIN);
    let mut child = Command::new(python())
        .arg(root().join("tests/export/ward_eval.py"))
        .arg(plugin.parent().unwrap())
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("python starts");
    {
        use std::io::Write;
        let mut stdin = child.stdin.take().unwrap();
        stdin.write_all(cases.to_string().as_bytes()).unwrap();
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    let got: Vec<[f64; 3]> = serde_json::from_slice(&out.stdout).unwrap();
    let (mut worst, mut lit) = (0.0f64, 0);
    for ([wi, wo], g) in pairs.iter().zip(&got) {
        // Two-sided: the viewer's side is the front.
        let n = if wi[2] < 0.0 {
            [0.0, 0.0, -1.0]
        } else {
            [0.0, 0.0, 1.0]
        };
        let want = match spherefit::ward::Geometry::new(n, *wo, *wi) {
            Some(geo) => {
                lit += 1;
                w.brdf(&geo).map(|f| f * geo.cos_i)
            }
            None => [0.0; 3],
        };
        for c in 0..3 {
            let e = (g[c] - want[c]).abs() / want[c].abs().max(1e-3);
            worst = worst.max(e);
        }
    }
    eprintln!("ward.py against spherefit::ward at {} pairs ({lit} lit): worst relative difference {worst:.2e}", pairs.len());
    assert!(lit > 50, "{lit}");
    assert!(worst < TOL_PLUGIN_F32, "{worst}");
}

fn gltf_report(file: &Path) -> serde_json::Value {
    let npm = tool("npm/node_modules/gltf-validator").join("../..");
    let text = run(Command::new("node")
        .arg(root().join("tests/export/gltf_validate.mjs"))
        .arg(npm)
        .arg(file));
    serde_json::from_str(&text).expect("the validator prints JSON")
}

/// Prints the validator's counts; panics unless 0 errors and 0 warnings.
fn assert_gltf_clean(name: &str, file: &Path) {
    let report = gltf_report(file);
    let issues = &report["issues"];
    eprintln!(
        "{name}: glTF-Validator {}: {} errors, {} warnings, {} infos, {} hints {}",
        report["validatorVersion"],
        issues["numErrors"],
        issues["numWarnings"],
        issues["numInfos"],
        issues["numHints"],
        issues["messages"]
    );
    assert_eq!(issues["numErrors"], 0, "{}", issues["messages"]);
    assert_eq!(issues["numWarnings"], 0, "{}", issues["messages"]);
    // The validator saw the whole asset: the mesh, the textures and the extensions.
    let info = &report["info"];
    assert_eq!(info["drawCallCount"], 1, "{info}");
    assert_eq!(info["materialCount"], 1, "{info}");
    assert!(
        info["extensionsUsed"]
            .as_array()
            .is_some_and(|e| e.len() == 2),
        "{info}"
    );
    let resources = info["resources"].as_array().unwrap();
    assert_eq!(
        resources
            .iter()
            .filter(|r| r["pointer"].as_str().unwrap().starts_with("/images/"))
            .count(),
        3,
        "{info}"
    );
}

#[test]
fn gltf_of_the_stripes_and_marble_results_validates_with_no_errors_or_warnings() {
    for preset in ["stripes", "marble"] {
        let fx = util::replayed(preset, 7, 3);
        let dir = Dir::new();
        let out = dir.join("gltf");
        let report = export_cli(&fx.result, "gltf", &out, &TEAPOT);
        let mix = &report["format_details"]["mixtures"];
        eprintln!(
            "{preset} glTF: render conversion {:.4}; baked texels mean {:.4} max {:.4}, {} clamped; table worst node {:.4}",
            report["render"]["relative_rmse"].as_f64().unwrap(),
            mix["baked_texel_relative_rmse_mean"].as_f64().unwrap(),
            mix["baked_texel_relative_rmse_max"].as_f64().unwrap(),
            mix["clamped_texels"],
            mix["table_worst_node_relative_rmse"].as_f64().unwrap()
        );
        assert_gltf_clean(preset, &out.join("scene.gltf"));
    }
}

#[test]
fn materialx_of_the_stripes_and_marble_results_validates() {
    for preset in ["stripes", "marble"] {
        let fx = util::replayed(preset, 7, 3);
        let dir = Dir::new();
        let out = dir.join("mtlx");
        let report = export_cli(&fx.result, "materialx", &out, &TEAPOT);
        let printed = run(Command::new(python())
            .arg(root().join("tests/export/mtlx_validate.py"))
            .arg(out.join("material.mtlx")));
        eprint!(
            "{preset} MaterialX: render conversion {:.4}; {printed}",
            report["render"]["relative_rmse"].as_f64().unwrap()
        );
        assert!(printed.contains(" valid; "), "{printed}");
        // Two materials and the black shader, each resolved and compiled.
        assert!(printed.contains(" 3 standard_surface, "), "{printed}");
    }
}

#[test]
fn export_defaults_are_renders_defaults_and_texture_size_resamples() {
    let fx = util::replayed("stripes", 7, 3);
    let dir = Dir::new();
    // No scene option: the captured sphere, the capture camera, every light of the result.
    let p = prepared(&fx.result, &dir.join("unused"), &[]);
    let result = spherefit_host::result::CaptureResult::open(&fx.result).unwrap();
    let r = result.geometry.sphere.radius;
    assert!(p
        .mesh
        .positions()
        .iter()
        .all(|x| ((x[0] * x[0] + x[1] * x[1] + x[2] * x[2]).sqrt() / r - 1.0).abs() < 1e-9));
    assert!(p.mesh.triangles().len() >= 60_000);
    assert_eq!(p.lights.len(), result.lights.len());
    assert!(matches!(p.camera, ViewSpec::Capture { .. }));
    assert_eq!(
        (p.width, p.height),
        (result.geometry.width, result.geometry.height)
    );
    assert_eq!(p.texture.size(), spherefit_host::texture::DEFAULT_SIZE);
    // The whole default export.
    let out = dir.join("default");
    let report = export_cli(&fx.result, "mitsuba", &out, &[]);
    let pixels = report["render"]["pixels"].as_u64().unwrap();
    eprintln!(
        "default export (captured sphere, capture camera, the 7 capture lights): render conversion {:.4} over {pixels} px",
        report["render"]["relative_rmse"].as_f64().unwrap()
    );
    assert!(pixels > 50_000, "{pixels}");
    // --texture-size: the weight map unwrapped at N, or a given texture resampled to N.
    let small = dir.join("small");
    export_cli(
        &fx.result,
        "mitsuba",
        &small,
        &[
            "--mesh",
            "sphere",
            "--texture-size",
            "64",
            "--size",
            "64x48",
        ],
    );
    let t64 = Texture::read_exr(&small.join("texture.exr")).unwrap();
    assert_eq!(t64.size(), 64);
    let again = dir.join("again");
    export_cli(
        &fx.result,
        "mitsuba",
        &again,
        &[
            "--mesh",
            "sphere",
            "--size",
            "64x48",
            "--texture",
            &small.join("texture.exr").display().to_string(),
            "--texture-size",
            "32",
        ],
    );
    let t32 = Texture::read_exr(&again.join("texture.exr")).unwrap();
    assert_eq!(t32.size(), 32);
    // A 2×2 block average at texel centres of the coarser grid (bilinear halfway).
    let mut w64 = [0.0; 4];
    let mut w32 = [0.0; 4];
    assert!(t64.sample([0.5 + 1.0 / 64.0, 0.5 + 1.0 / 64.0], &mut w64));
    assert!(t32.sample([0.5 + 1.0 / 64.0, 0.5 + 1.0 / 64.0], &mut w32));
    assert!((w64[0] - w32[0]).abs() < 1e-6, "{w64:?} {w32:?}");
}

/// Bad input: one clear line on stderr, exit status 1, nothing left as if complete.
fn refused(result: &Path, format: &str, out: &Path, want: &str) {
    let o = util::spherefit(["export"])
        .arg(result)
        .args(["--format", format, "--out"])
        .arg(out)
        .args(["--mesh", "sphere", "--size", "32x24"])
        .fails();
    let err = &o.stderr;
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one line: {err}");
    assert!(err.contains(want), "expected '{want}' in: {err}");
    let mut partial = out.as_os_str().to_owned();
    partial.push(".partial");
    assert!(
        !Path::new(&partial).exists(),
        "a staging directory was left"
    );
}

#[test]
fn export_refuses_bad_input_in_one_line() {
    let fx = util::replayed("stripes", 7, 3);
    let dir = Dir::new();
    // A result without weights.
    let bare = dir.join("bare");
    std::fs::create_dir(&bare).unwrap();
    for f in ["material.json", "lights.json", "scene.json"] {
        std::fs::copy(fx.result.join(f), bare.join(f)).unwrap();
    }
    let out = dir.join("out");
    refused(&bare, "gltf", &out, "no weight map in this result");
    assert!(!out.exists());
    refused(&fx.result, "obj", &out, "--format obj: unknown format");
    assert!(!out.exists());
    // An existing non-empty directory is left as it was.
    let full = dir.write("full/keep.txt", "mine");
    refused(
        &fx.result,
        "mitsuba",
        full.parent().unwrap(),
        "exists and is not empty",
    );
    assert_eq!(std::fs::read_to_string(&full).unwrap(), "mine");
    assert_eq!(
        std::fs::read_dir(full.parent().unwrap()).unwrap().count(),
        1
    );
    let file = dir.write("a-file", "x");
    refused(
        &fx.result,
        "mitsuba",
        &file,
        "exists and is not a directory",
    );
}

#[test]
fn mitsuba_capture_camera_has_the_principal_point_where_spherefit_has_it() {
    // An off-centre principal point: a sign error in principal_point_offset would move the
    // sphere by 2 × 12 px and fail the comparison at its silhouette and shading.
    let mut mesh = mesh::Builtin::Sphere.mesh(4000);
    mesh.normalize(SCENE_RADIUS_MM).unwrap();
    let n = 32usize;
    let mut w = vec![0.0f32; n * n * 2];
    for t in 0..n * n {
        let u = ((t % n) as f64 + 0.5) / n as f64;
        let s = (0.5 + 0.8 * (2.0 * std::f64::consts::PI * 3.0 * u).sin()).clamp(0.0, 1.0);
        w[2 * t] = s as f32;
        w[2 * t + 1] = (1.0 - s) as f32;
    }
    let texture = Texture::from_texels(n as u32, 2, w, vec![true; n * n], true).unwrap();
    let lights = [PointLight::new([-150.0, 200.0, 400.0], [2.0e5; 3]).unwrap()];
    let camera = ViewSpec::Capture {
        camera: spherefit::geometry::Camera::Pinhole(spherefit::geometry::Intrinsics {
            fx: 180.0,
            fy: 180.0,
            cx: 60.0,
            cy: 40.0,
            dist: [0.0; 5],
        }),
        translation: [0.0, 0.0, 500.0],
    };
    let scene = ExportScene {
        mesh: &mesh,
        texture: &texture,
        materials: &STRIPES,
        camera,
        width: 96,
        height: 72,
        lights: &lights,
    };
    let dir = Dir::new();
    let out = dir.join("mitsuba");
    export::write_staged(&out, |d| {
        export::report::export(
            d,
            &scene,
            export::report::Format::Mitsuba,
            serde_json::json!({}),
        )
    })
    .unwrap();
    let fits: Vec<_> = STRIPES
        .iter()
        .map(|w| convert::fit_mitsuba(w).params)
        .collect();
    let tree = export::mitsuba::build(&scene, &fits).unwrap();
    let ours = Rendered::from_trace(trace::render(
        &Scene::new(mesh.clone()),
        &lights,
        &scene.view().unwrap(),
        &BlendShader::<MitsubaMaterial>::new(&tree.materials, &tree.planes),
        &RenderOptions {
            samples_per_side: 8,
            shadows: true,
        },
    ));
    let theirs = mitsuba(&out.join("scene.xml"), &dir.join("m.exr"), MITSUBA_SPP);
    let pixels = interior_pixels(&ours);
    let renderer = relative_rmse(&theirs.rgb, &ours.rgb, &pixels);
    eprintln!(
        "capture-camera sphere 96x72, principal point (60, 40): Mitsuba vs spherefit (same converted BSDF) {renderer:.4} over {} px",
        pixels.len()
    );
    assert!(pixels.len() > 1000);
    assert!(renderer < RENDERER_TOLERANCE, "{renderer}");
}

/// The stripes preset's true materials (light wood, dark grain).
const STRIPES: [Ward; 2] = [
    Ward {
        rho_d: [0.55, 0.38, 0.22],
        rho_s: [0.05; 3],
        beta: 0.22,
    },
    Ward {
        rho_d: [0.24, 0.12, 0.05],
        rho_s: [0.09, 0.08, 0.07],
        beta: 0.14,
    },
];

/// The marble preset's true materials (pale stone, veins).
const MARBLE: [Ward; 2] = [
    Ward {
        rho_d: [0.78, 0.76, 0.72],
        rho_s: [0.12; 3],
        beta: 0.09,
    },
    Ward {
        rho_d: [0.14, 0.2, 0.16],
        rho_s: [0.08; 3],
        beta: 0.12,
    },
];

/// The presets' conversion errors (relative RMSE of the cosine-weighted BRDFs over the
/// standard direction set, `convert` module docs), measured: docs/export.md. The bound is
/// the largest measured (the glTF veins) with a margin; the check that matters is the
/// ranking below.
const CONVERSION_BOUND: f64 = 0.15;

#[test]
fn preset_conversions_are_fitted_and_the_mitsuba_choice_is_the_best_candidate() {
    let names = [
        "stripes light wood",
        "stripes dark grain",
        "marble pale stone",
        "marble veins",
    ];
    let materials = [STRIPES[0], STRIPES[1], MARBLE[0], MARBLE[1]];
    let all = convert::DirectionSet::hemisphere();
    for (name, w) in names.iter().zip(&materials) {
        let gltf = convert::fit_gltf(w);
        let mitsuba = convert::fit_mitsuba(w);
        let mx = convert::fit_standard_surface(w);
        let principled = convert::fit_mitsuba_principled(w);
        let plastic = convert::fit_mitsuba_roughplastic(w);
        let other = match mitsuba.params.distribution {
            export::model::Distribution::Ggx => export::model::Distribution::Beckmann,
            _ => export::model::Distribution::Ggx,
        };
        let other = convert::fit_mitsuba_with(w, other);
        let ward = |a: &export::model::Angles| export::model::ward(w, a);
        eprintln!(
            "{name}: glTF {:.4} (all lights {:.4}) {:?} | Mitsuba diffuse+conductor {:?} {:.4} \
             (all lights {:.4}) {:?}, other distribution {:.4}, principled {:.4}, roughplastic \
             {:.4} | standard_surface {:.4} (all lights {:.4}) {:?}",
            gltf.relative_rmse,
            all.relative_rmse(|a| gltf.params.eval(a), ward),
            gltf.params,
            mitsuba.params.distribution,
            mitsuba.relative_rmse,
            all.relative_rmse(|a| mitsuba.params.eval(a), ward),
            mitsuba.params,
            other.relative_rmse,
            principled.relative_rmse,
            plastic.relative_rmse,
            mx.relative_rmse,
            all.relative_rmse(|a| mx.params.eval(a), ward),
            mx.params
        );
        for e in [gltf.relative_rmse, mitsuba.relative_rmse, mx.relative_rmse] {
            assert!(e < CONVERSION_BOUND, "{name}: {e}");
        }
        assert!(mitsuba.relative_rmse <= other.relative_rmse);
        assert!(mitsuba.relative_rmse < principled.relative_rmse, "{name}");
        assert!(mitsuba.relative_rmse < plastic.relative_rmse, "{name}");
    }
}

/// The glTF mixture table against direct per-mixture fits (measured: docs/export.md): the
/// interpolated table may cost at most this much relative RMSE over a direct fit, on
/// average over the sampled mixtures.
const TABLE_EXCESS: f64 = 0.01;

#[test]
fn gltf_mixture_table_is_close_to_direct_fits() {
    for (name, mats) in [("stripes", STRIPES), ("marble", MARBLE)] {
        let table = GltfTable::build(&mats);
        let e = table.table_error(12);
        eprintln!(
            "{name}: table ({} nodes fitted, worst node {:.4}) over {} mixtures: mean {:.4} max {:.4}; \
             direct fits mean {:.4} max {:.4}",
            table.resolution() + 1,
            table.worst_node_rmse(),
            e.samples,
            e.table_mean,
            e.table_max,
            e.direct_mean,
            e.direct_max
        );
        assert!(
            e.table_mean <= e.direct_mean + TABLE_EXCESS,
            "{name}: {e:?}"
        );
        assert!(
            e.direct_mean <= e.table_mean + 1e-9,
            "{name}: a direct fit is no worse"
        );
    }
}
