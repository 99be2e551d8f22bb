//! The Mitsuba 3 export: two scenes over one mesh, camera and lights.
//!
//! - `scene.xml`, **portable** (stock Mitsuba plugins only): the material converted to a
//!   microfacet BSDF per material, mixed per texel by `blendbsdf`s.
//! - `scene-ward.xml` with `ward.py` ([`WARD_PLUGIN`]), **exact**: the Ward BRDFs themselves
//!   as a Python BSDF plugin (`spherefit_ward`, registered by `import ward`) that reads the
//!   weight textures `weight-M.exr` (γ_m itself) and sums `Σ γ_m Ward_m`: spherefit's own
//!   model, with no conversion.
//!
//! **The portable BSDF tree.** Each material `m` is `blendbsdf(weight w_m, diffuse(R_d),
//! roughconductor(material none, distribution, alpha, specular_reflectance R_s))`
//! (`model::MitsubaMaterial`: exactly the fitted sum `ρd'/π cos θ_l + k_s D G/(4 cos θ_v)`).
//! The K materials are mixed per texel by nested `blendbsdf`s over the texture's
//! [`BlendPlanes`] (`blend-m.exr`), and the overall amount by one more `blendbsdf` against a
//! black `diffuse` with weight `c = Σγ / g` (`coverage.exr`), the global factor `g` folded
//! into the reflectances. Mitsuba clips blend weights to [0, 1], so `g` should be at least
//! the largest Σγ; and it refuses reflectances above 1, so `g·(max ρd'_m + max k_s,m) ≤ 1` for
//! every material: `g = min(max Σγ, 1 / max_m(max ρd'_m + max k_s,m))`. Where the second
//! bound is the smaller, texels with Σγ > g are clipped to `c = 1` (the report counts them
//! and says by how much: a material of total albedo 0.87 leaves room for Σγ up to 1.15).
//! At texel centres the tree is otherwise exactly `Σ γ_m mat_m`; between them Mitsuba interpolates `c` and the `u_m` bilinearly (not
//! the γ's), and [`super::shader::BlendShader`] does the same. Texels without an
//! observation get `c = 0` (black). The whole tree is wrapped in `twosided`, as spherefit's
//! tracer shades the side it sees.
//!
//! **Textures**: `bitmap` with `raw = true` (data, no sRGB decoding), `filter_type
//! bilinear`, `wrap_mode` `repeat` for a tiled texture and `clamp` otherwise (as
//! [`crate::texture::Texture::sample`]); EXR with one f32 channel `Y`. Mitsuba's OBJ loader
//! flips v (`uv.y = 1 − v`) and its bitmap puts `uv.y = 0` at row 0, so the texture is stored
//! as it is (row 0 at v = 1). What Mitsuba cannot do is refuse a lookup that touches an
//! unobserved texel, as spherefit's renderer does (it marks the sample unobserved): there the
//! weights fade to 0 over one texel; comparisons leave those pixels out.
//!
//! **Scene**: `perspective` sensor (`fov_axis y`, the vertical field of view; for the capture
//! camera `principal_point_offset_x/y = ½ − cx/W, ½ − cy/H`, from fy), `lookat` in the scene
//! frame (mm), `hdrfilm` (RGB float32) with a `box` filter, `stratified` sampler with `$spp`
//! samples per pixel (default [`DEFAULT_SPP`]), `point` emitters with RGB `intensity` (the
//! same units: radiance = intensity / r² · BSDF), and the `direct` integrator with emitter
//! samples only (`bsdf_samples = 0`: point lights cannot be hit by BSDF samples anyway).
//! Mitsuba's `direct` integrator picks one light at random per sample, so a scene with many
//! lights needs many samples (or one render per light, summed, as the tests do).

use std::fmt::Write as _;
use std::path::Path;

use super::convert::MitsubaSum;
use super::model::MitsubaMaterial;
use super::{
    camera_frame, texel_weights, write_file, write_plane, BlendPlanes, ExportError, ExportScene,
};

/// Samples per pixel when a scene is loaded without `spp`.
pub const DEFAULT_SPP: u32 = 64;

/// The Python plugin `ward.py` (module docs): the Ward mixture as a Mitsuba 3 BSDF.
pub const WARD_PLUGIN: &str = include_str!("ward.py");

/// The portable Mitsuba material tree of an export, with the texture planes it reads (the
/// same f32 values the EXR files hold).
#[derive(Debug, Clone, PartialEq)]
pub struct MitsubaScene {
    /// One blend per material, reflectances already multiplied by the planes' gain.
    pub materials: Vec<MitsubaMaterial>,
    /// Coverage and blend weights; `planes.gain` is `g` (module docs).
    pub planes: BlendPlanes,
}

/// Builds the tree for `scene` from the fitted sums (one per material).
pub fn build(scene: &ExportScene<'_>, fits: &[MitsubaSum]) -> Result<MitsubaScene, ExportError> {
    scene.check()?;
    let k = scene.texture.materials();
    if fits.len() != k {
        return Err(ExportError::Invalid(format!(
            "{} Mitsuba fits for {k} materials",
            fits.len()
        )));
    }
    let max3 = |a: [f64; 3]| a[0].max(a[1]).max(a[2]);
    let energy = fits
        .iter()
        .map(|f| max3(f.rho_d) + max3(f.k_s))
        .fold(0.0f64, f64::max);
    let gain = if energy > 0.0 {
        BlendPlanes::unclipped_gain(scene.texture).min(1.0 / energy)
    } else {
        BlendPlanes::unclipped_gain(scene.texture)
    };
    let materials = fits
        .iter()
        .enumerate()
        .map(|(m, f)| {
            MitsubaMaterial::from_sum(f.rho_d, f.k_s, f.distribution, f.alpha, gain).ok_or_else(
                || ExportError::Invalid(format!("material {m}: non-finite reflectance")),
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(MitsubaScene {
        materials,
        planes: BlendPlanes::new(scene.texture, gain),
    })
}

/// Writes both scenes, `ward.py`, `mesh.obj` and the textures into `dir` (which must
/// exist) for `scene` and its tree `tree` (from [`build`]); returns the file names,
/// `scene.xml` first.
pub fn write(
    dir: &Path,
    scene: &ExportScene<'_>,
    tree: &MitsubaScene,
) -> Result<Vec<String>, ExportError> {
    scene.check()?;
    let mut files = vec![
        "scene.xml".to_string(),
        "scene-ward.xml".to_string(),
        "ward.py".to_string(),
        "mesh.obj".to_string(),
    ];
    write_file(dir, "mesh.obj", scene.mesh.to_obj().as_bytes())?;
    files.extend(tree.planes.write(dir)?);
    let tex = scene.texture;
    let size = tex.size();
    for m in 0..tex.materials() {
        let mut plane = vec![0.0f32; size as usize * size as usize];
        for row in 0..size {
            for col in 0..size {
                plane[(row * size + col) as usize] = texel_weights(tex, col, row).0[m] as f32;
            }
        }
        let name = format!("weight-{m}.exr");
        write_plane(dir, &name, size, &plane)?;
        files.push(name);
    }
    write_file(dir, "ward.py", WARD_PLUGIN.as_bytes())?;
    let wrap = if tex.is_tiled() { "repeat" } else { "clamp" };
    let common = scene_common(scene)?;
    let mut portable = common.clone();
    let _ = writeln!(
        portable,
        "  <!-- global weight factor g = {}: reflectances are multiplied by it, coverage.exr holds sum(gamma)/g -->",
        tree.planes.gain
    );
    portable.push_str("  <bsdf type=\"twosided\" id=\"material\">\n");
    portable.push_str("    <bsdf type=\"blendbsdf\">\n");
    portable.push_str(&bitmap("weight", "coverage.exr", wrap, 6));
    portable.push_str("      <bsdf type=\"diffuse\">\n        <rgb name=\"reflectance\" value=\"0, 0, 0\"/>\n      </bsdf>\n");
    portable.push_str(&mix_xml(tree, 0, wrap, 6));
    portable.push_str("    </bsdf>\n  </bsdf>\n");
    portable.push_str(SHAPE);
    write_file(dir, "scene.xml", portable.as_bytes())?;
    let mut exact = common;
    exact.push_str(
        "  <!-- the Ward BRDFs themselves: `import ward` (ward.py, beside this file) before loading -->\n",
    );
    exact.push_str("  <bsdf type=\"spherefit_ward\" id=\"material\">\n");
    for (m, w) in scene.materials.iter().enumerate() {
        let _ = writeln!(
            exact,
            "    <!-- material {m} -->\n    <rgb name=\"rho_d_{m}\" value=\"{}\"/>\n    <rgb name=\"rho_s_{m}\" value=\"{}\"/>\n    <float name=\"beta_{m}\" value=\"{}\"/>",
            v3(w.rho_d),
            v3(w.rho_s),
            w.beta
        );
        exact.push_str(&bitmap(
            &format!("weight_{m}"),
            &format!("weight-{m}.exr"),
            wrap,
            4,
        ));
    }
    exact.push_str("  </bsdf>\n");
    exact.push_str(SHAPE);
    write_file(dir, "scene-ward.xml", exact.as_bytes())?;
    Ok(files)
}

const SHAPE: &str = "  <shape type=\"obj\">\n    <string name=\"filename\" value=\"mesh.obj\"/>\n    <ref id=\"material\"/>\n  </shape>\n</scene>\n";

fn v3(a: [f64; 3]) -> String {
    format!("{}, {}, {}", a[0], a[1], a[2])
}

/// The header, integrator, sensor and emitters both scenes share.
fn scene_common(scene: &ExportScene<'_>) -> Result<String, ExportError> {
    let cam = camera_frame(&scene.camera, scene.width, scene.height)?;
    let target = [
        cam.position[0] + cam.forward[0],
        cam.position[1] + cam.forward[1],
        cam.position[2] + cam.forward[2],
    ];
    let mut s = String::new();
    s.push_str("<?xml version=\"1.0\" encoding=\"utf-8\"?>\n");
    s.push_str("<!-- spherefit export (docs/export.md): the recovered material in Mitsuba 3 -->\n");
    s.push_str("<scene version=\"3.0.0\">\n");
    let _ = writeln!(s, "  <default name=\"spp\" value=\"{DEFAULT_SPP}\"/>");
    s.push_str(
        "  <integrator type=\"direct\">\n    <integer name=\"emitter_samples\" value=\"1\"/>\n    <integer name=\"bsdf_samples\" value=\"0\"/>\n  </integrator>\n",
    );
    if cam.distortion_dropped {
        s.push_str("  <!-- the capture camera's lens distortion is not exported -->\n");
    }
    s.push_str("  <sensor type=\"perspective\">\n");
    let _ = writeln!(s, "    <float name=\"fov\" value=\"{}\"/>", cam.fov_y_deg);
    s.push_str("    <string name=\"fov_axis\" value=\"y\"/>\n");
    if cam.principal_offset != [0.0, 0.0] {
        let _ = writeln!(
            s,
            "    <float name=\"principal_point_offset_x\" value=\"{}\"/>\n    <float name=\"principal_point_offset_y\" value=\"{}\"/>",
            cam.principal_offset[0], cam.principal_offset[1]
        );
    }
    let _ = writeln!(
        s,
        "    <transform name=\"to_world\">\n      <lookat origin=\"{}\" target=\"{}\" up=\"{}\"/>\n    </transform>",
        v3(cam.position),
        v3(target),
        v3(cam.up)
    );
    s.push_str("    <sampler type=\"stratified\">\n      <integer name=\"sample_count\" value=\"$spp\"/>\n    </sampler>\n");
    let _ = writeln!(
        s,
        "    <film type=\"hdrfilm\">\n      <integer name=\"width\" value=\"{}\"/>\n      <integer name=\"height\" value=\"{}\"/>\n      <string name=\"pixel_format\" value=\"rgb\"/>\n      <string name=\"component_format\" value=\"float32\"/>\n      <rfilter type=\"box\"/>\n    </film>",
        scene.width, scene.height
    );
    s.push_str("  </sensor>\n");
    for light in scene.lights {
        let _ = writeln!(
            s,
            "  <emitter type=\"point\">\n    <point name=\"position\" value=\"{}\"/>\n    <rgb name=\"intensity\" value=\"{}\"/>\n  </emitter>",
            v3(light.position()),
            v3(light.intensity())
        );
    }
    Ok(s)
}

fn bitmap(name: &str, file: &str, wrap: &str, indent: usize) -> String {
    let p = " ".repeat(indent);
    format!(
        "{p}<texture type=\"bitmap\" name=\"{name}\">\n{p}  <string name=\"filename\" value=\"{file}\"/>\n{p}  <boolean name=\"raw\" value=\"true\"/>\n{p}  <string name=\"filter_type\" value=\"bilinear\"/>\n{p}  <string name=\"wrap_mode\" value=\"{wrap}\"/>\n{p}</texture>\n"
    )
}

/// `B_m` (module docs).
fn mix_xml(tree: &MitsubaScene, m: usize, wrap: &str, indent: usize) -> String {
    let p = " ".repeat(indent);
    if m + 1 == tree.materials.len() {
        return material_xml(&tree.materials[m], m, indent);
    }
    let mut s = format!("{p}<bsdf type=\"blendbsdf\">\n");
    s.push_str(&bitmap(
        "weight",
        &format!("blend-{m}.exr"),
        wrap,
        indent + 2,
    ));
    s.push_str(&material_xml(&tree.materials[m], m, indent + 2));
    s.push_str(&mix_xml(tree, m + 1, wrap, indent + 2));
    s.push_str(&format!("{p}</bsdf>\n"));
    s
}

fn material_xml(mat: &MitsubaMaterial, m: usize, indent: usize) -> String {
    let p = " ".repeat(indent);
    format!(
        "{p}<!-- material {m} -->\n{p}<bsdf type=\"blendbsdf\">\n{p}  <float name=\"weight\" value=\"{}\"/>\n{p}  <bsdf type=\"diffuse\">\n{p}    <rgb name=\"reflectance\" value=\"{}\"/>\n{p}  </bsdf>\n{p}  <bsdf type=\"roughconductor\">\n{p}    <string name=\"material\" value=\"none\"/>\n{p}    <string name=\"distribution\" value=\"{}\"/>\n{p}    <float name=\"alpha\" value=\"{}\"/>\n{p}    <rgb name=\"specular_reflectance\" value=\"{}\"/>\n{p}  </bsdf>\n{p}</bsdf>\n",
        mat.weight,
        v3(mat.diffuse),
        mat.distribution.mitsuba_name(),
        mat.alpha,
        v3(mat.specular)
    )
}
