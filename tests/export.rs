//! Exports checked by the target tools themselves (issue 10): the glTF by the Khronos
//! glTF-Validator, the `.mtlx` by MaterialX's `Document.validate()`, and the Mitsuba scene
//! rendered by Mitsuba 3 against spherefit's tracer evaluating the same converted material.
//!
//! The tools are installed by `.ci/validators` (run by `.ci/setup`) under
//! `target/validators/`; a test whose tool is missing fails and names that script.

use std::path::{Path, PathBuf};
use std::process::Command;

use spherefit::ward::Ward;
use spherefit_host::export::convert::{self, GltfTable};
use spherefit_host::export::shader::{MitsubaShader, WardShader};
use spherefit_host::export::{self as export, ExportCamera, ExportScene, WeightTexture};
use spherefit_host::render::mesh::{self, Mesh, SCENE_RADIUS_MM};
use spherefit_host::render::trace::{self, Image, PointLight, RenderOptions, Scene};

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
    let out = cmd.output().expect("the validator starts");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{cmd:?} failed ({}):\n{stdout}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// The stripes preset's materials (light wood, dark grain).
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

/// The marble preset's materials (pale stone, veins).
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

/// A 2-material texture: stripes along u with soft edges (pure and mixed texels), Σγ
/// between 0.95 and 1.05, and an unobserved disc.
fn stripes_texture(size: u32) -> WeightTexture {
    let n = size as usize;
    let (mut m0, mut m1, mut valid) = (
        vec![0.0f32; n * n],
        vec![0.0f32; n * n],
        vec![1.0f32; n * n],
    );
    for row in 0..n {
        for col in 0..n {
            let u = (col as f64 + 0.5) / n as f64;
            let v = 1.0 - (row as f64 + 0.5) / n as f64;
            let s = (0.5 + 0.8 * (2.0 * std::f64::consts::PI * 3.0 * u).sin()).clamp(0.0, 1.0);
            let scale = 1.0 + 0.05 * (2.0 * std::f64::consts::PI * v).cos();
            let i = row * n + col;
            m0[i] = (s * scale) as f32;
            m1[i] = ((1.0 - s) * scale) as f32;
            if (u - 0.8).powi(2) + (v - 0.8).powi(2) < 0.01 {
                valid[i] = 0.0;
            }
        }
    }
    WeightTexture::new(size, &[&m0, &m1], &valid).unwrap()
}

fn teapot() -> Mesh {
    let mut pot = mesh::teapot(8);
    pot.normalize(SCENE_RADIUS_MM).unwrap();
    pot
}

fn camera() -> ExportCamera {
    ExportCamera::LookAt {
        eye: [0.0, 80.0, 350.0],
        look_at: [0.0, 0.0, 0.0],
        up: [0.0, 1.0, 0.0],
        fov_y_deg: 40.0,
    }
}

fn read_rgb(path: &Path) -> (u32, u32, Vec<[f32; 3]>) {
    let (w, h, ch) = spherefit_board::storage::imageio::read_exr_channels(path).unwrap();
    let find = |n: &str| &ch.iter().find(|(c, _)| c == n).unwrap().1;
    let (r, g, b) = (find("R"), find("G"), find("B"));
    (w, h, (0..r.len()).map(|i| [r[i], g[i], b[i]]).collect())
}

/// Pixels fully covered in `image` whose 8 neighbours are too (silhouettes excluded).
fn interior(image: &Image) -> Vec<usize> {
    let (w, h) = (image.width as usize, image.height as usize);
    let mut out = Vec::new();
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let all = (0..9).all(|k| image.coverage[(y + k / 3 - 1) * w + x + k % 3 - 1] == 1.0);
            if all {
                out.push(y * w + x);
            }
        }
    }
    out
}

/// `sqrt(Σ |a − b|² / Σ |b|²)` over `pixels`.
fn relative_rmse(a: &[[f32; 3]], b: &[[f32; 3]], pixels: &[usize]) -> f64 {
    let (mut num, mut den) = (0.0, 0.0);
    for &i in pixels {
        for c in 0..3 {
            let (x, y) = (f64::from(a[i][c]), f64::from(b[i][c]));
            num += (x - y) * (x - y);
            den += y * y;
        }
    }
    (num / den).sqrt()
}

/// Mitsuba against spherefit's tracer on the same converted scene, the renderer
/// difference alone (both evaluate the same converted BSDF tree and texture); measured:
/// see docs/export.md. The tolerance leaves room for Mitsuba's f32 arithmetic and its
/// jittered pixel samples against our regular 8×8 grid.
const RENDERER_TOLERANCE: f64 = 0.01;

/// Renders `scene` with Mitsuba (through the export) and with spherefit's tracer (the same
/// converted tree, and the Ward mixture); returns (renderer, conversion, total) relative
/// RMSEs over interior pixels and prints them.
fn mitsuba_against_spherefit(name: &str, scene: &ExportScene<'_>, spp: u32) -> (f64, f64, f64) {
    let fits: Vec<_> = scene.materials.iter().map(convert::fit_mitsuba).collect();
    let sums: Vec<_> = fits.iter().map(|f| f.params).collect();
    let tree = export::mitsuba::build(scene, &sums).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mitsuba");
    let files = export::write_staged(&out, |d| export::mitsuba::write(d, scene, &tree)).unwrap();
    assert_eq!(files.files[0], "scene.xml");
    let exr = dir.path().join("mitsuba.exr");
    let printed = run(Command::new(python())
        .arg(root().join("tests/export/mitsuba_render.py"))
        .arg(out.join("scene.xml"))
        .arg(&exr)
        .arg(spp.to_string()));
    eprint!("{printed}");
    let (w, h, mitsuba) = read_rgb(&exr);
    assert_eq!((w, h), (scene.width, scene.height));
    let view = scene.camera.view(scene.width, scene.height).unwrap();
    let traced = Scene::new(scene.mesh.clone());
    // 8 × 8 regular sub-samples against Mitsuba's stratified (jittered) samples.
    let options = RenderOptions {
        samples_per_side: 8,
        shadows: true,
    };
    let ours = trace::render(
        &traced,
        scene.lights,
        &view,
        &MitsubaShader::new(&tree),
        &options,
    );
    let ward = trace::render(
        &traced,
        scene.lights,
        &view,
        &WardShader::new(scene.texture, scene.materials),
        &options,
    );
    let pixels = interior(&ours);
    let renderer = relative_rmse(&mitsuba, &ours.rgb, &pixels);
    let conversion = relative_rmse(&ours.rgb, &ward.rgb, &pixels);
    let total = relative_rmse(&mitsuba, &ward.rgb, &pixels);
    eprintln!(
        "{name} {}x{}, {} interior px, Mitsuba {spp} spp: Mitsuba vs spherefit (same converted \
         BSDF) {renderer:.4}; converted vs Ward (spherefit) {conversion:.4}; Mitsuba vs Ward \
         {total:.4}; BRDF fits {:?}",
        scene.width,
        scene.height,
        pixels.len(),
        fits.iter().map(|f| f.relative_rmse).collect::<Vec<_>>()
    );
    // Enough of the image is surface, and it is lit.
    assert!(pixels.len() > scene.width as usize * scene.height as usize / 20);
    let lit = pixels.iter().filter(|&&i| mitsuba[i][0] > 0.0).count();
    assert!(lit > pixels.len() / 2, "{lit} lit of {}", pixels.len());
    (renderer, conversion, total)
}

#[test]
fn mitsuba_renders_the_exported_teapot_as_spherefit_does() {
    let mesh = teapot();
    let texture = stripes_texture(64);
    let lights = [PointLight::new([200.0, 300.0, 250.0], [1.0e5, 0.9e5, 0.8e5]).unwrap()];
    for (name, materials) in [("stripes teapot", &STRIPES), ("marble teapot", &MARBLE)] {
        let scene = ExportScene {
            mesh: &mesh,
            texture: &texture,
            materials,
            camera: camera(),
            width: 256,
            height: 192,
            lights: &lights,
        };
        let (renderer, _, _) = mitsuba_against_spherefit(name, &scene, 64);
        assert!(
            renderer < RENDERER_TOLERANCE,
            "{name}: renderer difference {renderer}"
        );
    }
}

#[test]
fn mitsuba_capture_camera_has_the_principal_point_where_spherefit_has_it() {
    // An off-centre principal point: a sign error in principal_point_offset would move the
    // sphere by 2 × 12 px and fail the comparison at its silhouette and shading.
    let mut mesh = mesh::Builtin::Sphere.mesh(4000);
    mesh.normalize(SCENE_RADIUS_MM).unwrap();
    let texture = stripes_texture(32);
    let lights = [PointLight::new([-150.0, 200.0, 400.0], [2.0e5; 3]).unwrap()];
    let intrinsics = spherefit::geometry::Intrinsics {
        fx: 180.0,
        fy: 180.0,
        cx: 60.0,
        cy: 40.0,
        dist: [0.0; 5],
    };
    let scene = ExportScene {
        mesh: &mesh,
        texture: &texture,
        materials: &STRIPES,
        camera: ExportCamera::Capture {
            intrinsics,
            translation: [0.0, 0.0, 500.0],
        },
        width: 96,
        height: 72,
        lights: &lights,
    };
    let (renderer, _, _) = mitsuba_against_spherefit("capture-camera sphere", &scene, 64);
    assert!(
        renderer < RENDERER_TOLERANCE,
        "renderer difference {renderer}"
    );
}

fn gltf_report(file: &Path) -> serde_json::Value {
    let npm = tool("npm/node_modules/gltf-validator").join("../..");
    let text = run(Command::new("node")
        .arg(root().join("tests/export/gltf_validate.mjs"))
        .arg(npm)
        .arg(file));
    serde_json::from_str(&text).expect("the validator prints JSON")
}

/// Counts the report's issues and prints them; panics unless 0 errors and 0 warnings.
fn assert_gltf_clean(file: &Path) {
    let report = gltf_report(file);
    let issues = &report["issues"];
    eprintln!(
        "glTF-Validator {}: {} errors, {} warnings, {} infos, {} hints: {}",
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
    assert!(
        info["extensionsUsed"]
            .as_array()
            .is_some_and(|e| e.len() == 2),
        "{info}"
    );
}

#[test]
fn gltf_of_a_teapot_with_two_materials_validates_cleanly() {
    let mesh = teapot();
    let texture = stripes_texture(64);
    let lights = [
        PointLight::new([200.0, 300.0, 250.0], [1.0e5, 0.9e5, 0.8e5]).unwrap(),
        PointLight::new([-250.0, 100.0, 150.0], [3.0e4; 3]).unwrap(),
    ];
    let scene = ExportScene {
        mesh: &mesh,
        texture: &texture,
        materials: &STRIPES,
        camera: camera(),
        width: 640,
        height: 480,
        lights: &lights,
    };
    let table = GltfTable::build(&STRIPES);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("gltf");
    let report = export::write_staged(&out, |d| export::gltf::write(d, &scene, &table)).unwrap();
    eprintln!(
        "glTF stripes: texel error mean {:.4} max {:.4} aggregate {:.4} over {} texels, {} clamped; \
         table nodes worst {:.4}",
        report.texel_error.mean,
        report.texel_error.max,
        report.texel_error.aggregate,
        report.texel_error.texels,
        report.clamped_texels,
        table.worst_node_rmse()
    );
    for f in &report.files {
        assert!(out.join(f).is_file(), "{f}");
    }
    assert_gltf_clean(&out.join("scene.gltf"));
}

#[test]
fn materialx_document_of_two_materials_validates() {
    let mesh = teapot();
    let texture = stripes_texture(32);
    let lights = [PointLight::new([200.0, 300.0, 250.0], [1.0e5; 3]).unwrap()];
    let scene = ExportScene {
        mesh: &mesh,
        texture: &texture,
        materials: &MARBLE,
        camera: camera(),
        width: 320,
        height: 240,
        lights: &lights,
    };
    let surfaces: Vec<_> = MARBLE
        .iter()
        .map(|w| convert::fit_standard_surface(w).params)
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mtlx");
    let files =
        export::write_staged(&out, |d| export::materialx::write(d, &scene, &surfaces)).unwrap();
    for f in &files.files {
        assert!(out.join(f).is_file(), "{f}");
    }
    let printed = run(Command::new(python())
        .arg(root().join("tests/export/mtlx_validate.py"))
        .arg(out.join("material.mtlx")));
    eprint!("{printed}");
    assert!(printed.contains("valid; "), "{printed}");
    // Two materials and the black shader, each resolved and compiled.
    assert!(printed.contains(" 3 standard_surface, "), "{printed}");
}

/// The presets' conversion errors (relative RMSE of the cosine-weighted BRDFs over the
/// direction set, `convert` module docs), measured: docs/export.md. The bound is the
/// largest measured (marble veins, glTF) with a margin; the check that matters is the
/// ranking below.
const CONVERSION_BOUND: f64 = 0.32;

#[test]
fn preset_conversions_are_fitted_and_the_mitsuba_choice_is_the_best_candidate() {
    let names = [
        "stripes light wood",
        "stripes dark grain",
        "marble pale stone",
        "marble veins",
    ];
    let materials = [STRIPES[0], STRIPES[1], MARBLE[0], MARBLE[1]];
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
        eprintln!(
            "{name}: glTF {:.4} ({:?}) | Mitsuba diffuse+conductor {:?} {:.4} ({:?}), other \
             distribution {:.4}, principled {:.4}, roughplastic {:.4} | standard_surface {:.4} ({:?})",
            gltf.relative_rmse,
            gltf.params,
            mitsuba.params.distribution,
            mitsuba.relative_rmse,
            mitsuba.params,
            other.relative_rmse,
            principled.relative_rmse,
            plastic.relative_rmse,
            mx.relative_rmse,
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
