//! One export end to end ([`export`]): the fits, the format's files, `texture.exr` (the
//! weight texture the export used, so `spherefit render --texture` renders the same scene)
//! and `export-report.json`, which says what the conversion costs:
//!
//! - per material, the fitted parameters and the relative RMSE of the cosine-weighted BRDFs
//!   over the direction set (`convert` module docs);
//! - for the whole texture, the relative RMSE of a render of the exported material (as the
//!   format reads it: [`super::shader`]) against spherefit's own Ward render
//!   ([`crate::shade::TextureShader`], the fit's model) of the same scene: both through
//!   [`crate::render::trace::render`] in-process, the exported camera, all the scene's lights
//!   at once, shadows on, [`REPORT_SAMPLES_PER_SIDE`]² regular samples per pixel, over the
//!   [`interior_pixels`] (covered, off the silhouette, observed);
//! - what the format loses (`lost`).
//!
//! The comparison measures ([`interior_pixels`], [`relative_rmse`]) are the ones
//! `tests/export.rs` uses against Mitsuba's own renders.

use std::path::Path;

use serde_json::{json, Value};
use spherefit::ward::Ward;

use super::convert::{self, DirectionSet, GltfTable, FRONT_LIGHTS, NORMALS};
use super::model::{self, Angles};
use super::model::{MitsubaMaterial, StandardSurface};
use super::shader::{BlendShader, GltfShader};
use super::{camera_frame, gltf, io_err, materialx, mitsuba, write_file, ExportError, ExportScene};
use crate::render::camera::ViewSpec;
use crate::render::trace::{self, RenderOptions, Scene, Shader};
use crate::shade::{MaterialMix, Rendered, TextureShader};

/// Samples per side of each pixel in the report's renders (`spherefit render`'s default).
pub const REPORT_SAMPLES_PER_SIDE: u32 = crate::cmd::render::DEFAULT_SUPERSAMPLE;

/// An export format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Format {
    /// glTF 2.0 (`export::gltf`).
    Gltf,
    /// Mitsuba 3 (`export::mitsuba`).
    Mitsuba,
    /// MaterialX (`export::materialx`).
    Materialx,
}

impl Format {
    /// The formats' names, as `--format` takes them.
    pub const NAMES: [&'static str; 3] = ["gltf", "mitsuba", "materialx"];

    /// The name `--format` takes.
    pub fn name(self) -> &'static str {
        match self {
            Format::Gltf => "gltf",
            Format::Mitsuba => "mitsuba",
            Format::Materialx => "materialx",
        }
    }
}

impl std::str::FromStr for Format {
    type Err = String;
    fn from_str(s: &str) -> Result<Format, String> {
        match s {
            "gltf" => Ok(Format::Gltf),
            "mitsuba" => Ok(Format::Mitsuba),
            "materialx" => Ok(Format::Materialx),
            _ => Err(format!(
                "--format {s}: unknown format; one of {}",
                Format::NAMES.join(", ")
            )),
        }
    }
}

/// The pixels the comparisons use: fully covered in `reference`, all 8 neighbours too (so
/// silhouettes, where sampling patterns differ, are left out), and observed (no sample
/// declined by the texture: the formats cannot refuse such a lookup, spherefit does).
pub fn interior_pixels(reference: &Rendered) -> Vec<usize> {
    let (w, h) = (reference.width as usize, reference.height as usize);
    let mut out = Vec::new();
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let i = y * w + x;
            let all =
                (0..9).all(|k| reference.coverage[(y + k / 3 - 1) * w + x + k % 3 - 1] == 1.0);
            if all && reference.unobserved[i] == 0.0 {
                out.push(i);
            }
        }
    }
    out
}

/// `sqrt(Σ |a − b|² / Σ |b|²)` over `pixels` and the RGB channels (`b` the reference).
pub fn relative_rmse(a: &[[f32; 3]], b: &[[f32; 3]], pixels: &[usize]) -> f64 {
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

/// A render of a converted material against the Ward reference of the same scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The Ward render (spherefit's model).
    pub reference: Rendered,
    /// The converted material's render.
    pub converted: Rendered,
    /// The compared pixels ([`interior_pixels`] of the reference).
    pub pixels: Vec<usize>,
    /// [`relative_rmse`] of the converted render against the reference.
    pub relative_rmse: f64,
}

/// Renders `scene` with the Ward mixture and with `converted`, `samples_per_side`² regular
/// samples per pixel, shadows on, and compares them.
pub fn compare<S: Shader>(
    scene: &ExportScene<'_>,
    converted: &S,
    samples_per_side: u32,
) -> Result<Comparison, ExportError> {
    let view = scene.view()?;
    let traced = Scene::new(scene.mesh.clone());
    let options = RenderOptions {
        samples_per_side,
        shadows: true,
    };
    let mix = MaterialMix::new(scene.materials);
    let ward = TextureShader::new(&mix, scene.texture, scene.lights);
    let reference =
        Rendered::from_trace(trace::render(&traced, scene.lights, &view, &ward, &options));
    let converted = Rendered::from_trace(trace::render(
        &traced,
        scene.lights,
        &view,
        converted,
        &options,
    ));
    let pixels = interior_pixels(&reference);
    let relative_rmse = relative_rmse(&converted.rgb, &reference.rgb, &pixels);
    Ok(Comparison {
        reference,
        converted,
        pixels,
        relative_rmse,
    })
}

/// What [`export`] did: the report it wrote, and its headline figures.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportReport {
    /// `export-report.json`'s content.
    pub json: Value,
    /// Per material, the conversion's relative RMSE over the direction set.
    pub material_rmse: Vec<f64>,
    /// The whole texture's render comparison.
    pub render_rmse: f64,
    /// Pixels compared.
    pub render_pixels: usize,
    /// Files written, the format's main file first, `export-report.json` last.
    pub files: Vec<String>,
}

/// One material's entry: the Ward material, the fitted parameters under `key`, the fit's
/// relative RMSE, and the same over [`DirectionSet::hemisphere`] (lights anywhere above the
/// surface, back and rim light included: what the fit does not aim at).
fn material_entry(
    w: &Ward,
    key: &str,
    params: Value,
    relative_rmse: f64,
    converted: impl Fn(&Angles) -> [f64; 3],
) -> Value {
    let all = DirectionSet::hemisphere().relative_rmse(converted, |a| model::ward(w, a));
    let mut entry = json!({
        "ward": {"rho_d": w.rho_d, "rho_s": w.rho_s, "beta": w.beta},
        "relative_rmse": relative_rmse,
        "relative_rmse_all_lights": all,
    });
    entry[key] = params;
    entry
}

/// Fits, writes and measures the export of `scene` in `format` into `dir` (which must exist:
/// use [`super::write_staged`]). `provenance` is copied into the report as it is (what the
/// export was made from, e.g. the command's options).
pub fn export(
    dir: &Path,
    scene: &ExportScene<'_>,
    format: Format,
    provenance: Value,
) -> Result<ExportReport, ExportError> {
    scene.check()?;
    let cam = camera_frame(&scene.camera, scene.width, scene.height)?;
    let mut lost: Vec<String> = Vec::new();
    if cam.distortion_dropped {
        lost.push("the capture camera's lens distortion (no target has it)".into());
    }
    let mut materials = Vec::new();
    let mut material_rmse = Vec::new();
    let mut extra = json!({});
    let (mut files, comparison, converted_by) = match format {
        Format::Gltf => {
            let fits: Vec<_> = scene.materials.iter().map(convert::fit_gltf).collect();
            for (w, f) in scene.materials.iter().zip(&fits) {
                let p = &f.params;
                let params = json!({"base_color": p.base_color, "roughness": p.roughness,
                    "specular": p.specular, "specular_color": p.specular_color,
                    "f0": p.f0(), "metallic": 0.0});
                materials.push(material_entry(w, "gltf", params, f.relative_rmse, |a| {
                    p.eval(a)
                }));
                material_rmse.push(f.relative_rmse);
            }
            let table = GltfTable::build(scene.materials);
            let baked = gltf::bake(scene, &table)?;
            let files = gltf::write(dir, scene, &baked)?;
            extra = json!({"mixtures": {
                "table_resolution": table.resolution(),
                "table_worst_node_relative_rmse": table.worst_node_rmse(),
                "baked_texels_measured": baked.texel_error.texels,
                "baked_texel_relative_rmse_mean": baked.texel_error.mean,
                "baked_texel_relative_rmse_max": baked.texel_error.max,
                "clamped_texels": baked.clamped_texels,
                "specular_color_factor": baked.specular_color_factor,
            }});
            lost.push("the per-texel blend of materials: each texel is one fitted glTF material (baked from a table of mixture fits)".into());
            lost.push("precision: 8-bit textures".into());
            if cam.principal_offset != [0.0, 0.0] {
                lost.push(format!(
                    "the capture camera's principal point offset ({:.4}, {:.4} of the image): glTF cameras are centred",
                    cam.principal_offset[0], cam.principal_offset[1]
                ));
            }
            let cmp = compare(
                scene,
                &GltfShader::new(&baked.decoded),
                REPORT_SAMPLES_PER_SIDE,
            )?;
            (files, cmp, "the decoded glTF textures, bilinear, glTF 2.0 metallic-roughness + KHR_materials_specular (export::model::GltfMaterial)")
        }
        Format::Mitsuba => {
            let fits: Vec<_> = scene.materials.iter().map(convert::fit_mitsuba).collect();
            let sums: Vec<_> = fits.iter().map(|f| f.params).collect();
            let tree = mitsuba::build(scene, &sums)?;
            for ((w, f), mat) in scene.materials.iter().zip(&fits).zip(&tree.materials) {
                let p = &f.params;
                let params = json!({"diffuse_albedo": p.rho_d, "conductor_scale": p.k_s,
                    "distribution": p.distribution.mitsuba_name(), "alpha": p.alpha,
                    "blendbsdf_weight": mat.weight, "diffuse_reflectance": mat.diffuse,
                    "specular_reflectance": mat.specular});
                materials.push(material_entry(w, "mitsuba", params, f.relative_rmse, |a| {
                    p.eval(a)
                }));
                material_rmse.push(f.relative_rmse);
            }
            let files = mitsuba::write(dir, scene, &tree)?;
            if tree.planes.clipped > 0 {
                lost.push(format!(
                    "scene.xml: {} texels whose weights sum to more than Mitsuba's reflectance bound allows (up to {:.4}× the bound) are clipped to it",
                    tree.planes.clipped, tree.planes.max_ratio
                ));
            }
            extra = json!({
                "global_weight_factor": tree.planes.gain,
                "clipped_texels": tree.planes.clipped,
                "variants": {
                    "scene.xml": "portable: stock plugins, the fitted diffuse + roughconductor per material, mixed by blendbsdf (the figures here)",
                    "scene-ward.xml": "exact: the Ward BRDFs themselves through the Python plugin ward.py (import it before loading), mixed by the weight textures: no conversion",
                },
            });
            let cmp = compare(
                scene,
                &BlendShader::<MitsubaMaterial>::new(&tree.materials, &tree.planes),
                REPORT_SAMPLES_PER_SIDE,
            )?;
            (
                files,
                cmp,
                "scene.xml's BSDF tree with Mitsuba's bitmap lookups (export::shader::BlendShader)",
            )
        }
        Format::Materialx => {
            let fits: Vec<_> = scene
                .materials
                .iter()
                .map(convert::fit_standard_surface)
                .collect();
            for (w, f) in scene.materials.iter().zip(&fits) {
                let p = &f.params;
                let params = json!({"base": p.base, "base_color": p.base_color,
                    "specular": p.specular, "specular_color": p.specular_color,
                    "specular_roughness": p.specular_roughness, "specular_IOR": p.specular_ior});
                materials.push(material_entry(
                    w,
                    "standard_surface",
                    params,
                    f.relative_rmse,
                    |a| p.eval(a),
                ));
                material_rmse.push(f.relative_rmse);
            }
            let surfaces: Vec<_> = fits.iter().map(|f| f.params).collect();
            let written = materialx::write(dir, scene, &surfaces)?;
            let g = written.planes.gain;
            // The document carries the gain in base and specular_color (linear in both).
            let scaled: Vec<StandardSurface> = surfaces
                .iter()
                .map(|s| StandardSurface {
                    base: s.base * g,
                    specular_color: s.specular_color.map(|x| x * g),
                    ..*s
                })
                .collect();
            extra = json!({"global_weight_factor": g});
            lost.push("geometry, camera and lights: MaterialX describes materials only (mesh.obj is written beside it)".into());
            let cmp = compare(
                scene,
                &BlendShader::new(&scaled, &written.planes),
                REPORT_SAMPLES_PER_SIDE,
            )?;
            (written.files, cmp, "the standard_surface mix as MaterialX's GLSL generator evaluates it (export::model::StandardSurface)")
        }
    };
    let texture_path = dir.join("texture.exr");
    scene
        .texture
        .write_exr(&texture_path)
        .map_err(|e| io_err(&texture_path, e))?;
    files.push("texture.exr".into());
    let set = DirectionSet::standard();
    let camera = match scene.camera {
        ViewSpec::LookAt {
            eye,
            look_at,
            up,
            fov_deg,
        } => json!({"look_at": {"eye": eye, "look_at": look_at, "up": up, "fov_deg": fov_deg}}),
        _ => json!({"capture": {"position": cam.position, "fov_y_deg": cam.fov_y_deg,
                                "principal_point_offset": cam.principal_offset,
                                "lens_distortion_dropped": cam.distortion_dropped}}),
    };
    let lights: Vec<Value> = scene
        .lights
        .iter()
        .map(|l| json!({"position": l.position(), "intensity": l.intensity()}))
        .collect();
    let tex = scene.texture;
    let json = json!({
        "format": format.name(),
        "provenance": provenance,
        "direction_set": {
            "lights": FRONT_LIGHTS,
            "normals_per_light": NORMALS,
            "pairs": set.pairs().len(),
            "measure": "images of a sphere lit from the camera's side: a distant camera, 16 distant lights at angles ψ from it with cos ψ uniform in (0, 1), per light 256 normals on a spiral about the half vector weighted by solid angle × cos θv (their pixels); docs/export.md",
            "error": "relative_rmse: sqrt(Σ w (converted − ward)² / Σ w ward²) of f·cos θl, RGB, over that set (the fit's objective); relative_rmse_all_lights: the same over views cos θv-weighted on the hemisphere with lights anywhere above the surface (back and rim light included)",
        },
        "materials": materials,
        "texture": {
            "size": tex.size(),
            "materials": tex.materials(),
            "tiled": tex.is_tiled(),
            "observed_fraction": tex.valid_fraction(),
            "max_weight_sum": super::max_weight_sum(tex),
            "file": "texture.exr",
        },
        "render": {
            "engine": "spherefit's tracer (render::trace), in-process",
            "reference": "the Ward mixture, spherefit::fit::relight with the texture's bilinear weights (shade::TextureShader): what `spherefit render --texture texture.exr` renders",
            "converted": converted_by,
            "camera": camera,
            "width": scene.width,
            "height": scene.height,
            "samples_per_pixel": format!("{0}x{0} regular", REPORT_SAMPLES_PER_SIDE),
            "lights": lights,
            "shadows": true,
            "pixels": comparison.pixels.len(),
            "pixels_rule": "fully covered, 8 neighbours covered, observed in the reference",
            "relative_rmse": comparison.relative_rmse,
        },
        "format_details": extra,
        "lost": lost,
        "files": files,
    });
    let text = serde_json::to_string_pretty(&json).expect("JSON of plain values") + "\n";
    write_file(dir, "export-report.json", text.as_bytes())?;
    files.push("export-report.json".into());
    Ok(ExportReport {
        json,
        material_rmse,
        render_rmse: comparison.relative_rmse,
        render_pixels: comparison.pixels.len(),
        files,
    })
}
