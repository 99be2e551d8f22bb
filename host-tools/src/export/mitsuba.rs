//! The Mitsuba 3 export: `scene.xml`, `mesh.obj` and single-channel EXR weight textures.
//!
//! **The BSDF tree.** Each material `m` is `blendbsdf(weight w_m, diffuse(R_d),
//! roughconductor(material none, distribution, alpha, specular_reflectance R_s))`
//! (`model::MitsubaMaterial`: exactly the fitted sum `ρd'/π cos θ_l + k_s D G/(4 cos θ_v)`).
//! The K materials are mixed per texel by nested `blendbsdf`s, `B_m = (1 − u_m)·mat_m +
//! u_m·B_{m+1}`, `B_{K−1} = mat_{K−1}`, with `u_m = Σ_{j>m} γ_j / Σ_{j≥m} γ_j` from the
//! texture `blend-m.exr`, so `B_0 = Σ γ_m mat_m / Σγ`; the overall amount is one more
//! `blendbsdf` against a black `diffuse` with weight `c = Σγ / g` (`coverage.exr`). Mitsuba
//! clips blend weights to [0, 1], so weights whose sum exceeds 1 go through the global
//! factor `g = max(1, max Σγ, max_m(max ρd'_m + max k_s,m))` folded into the reflectances
//! (the last term keeps every reflectance ≤ 1, which Mitsuba requires). At texel centres
//! the tree is exactly `Σ γ_m mat_m`; between them Mitsuba interpolates `c` and the `u_m`
//! bilinearly (not the γ's), and [`super::shader::MitsubaShader`] does the same. Texels
//! without an observation get `c = 0` (black), as spherefit's renderer adds no radiance
//! there. The whole tree is wrapped in `twosided`, as spherefit's tracer shades the side
//! it sees.
//!
//! **Textures**: `bitmap` with `raw = true` (data, no sRGB decoding), `filter_type
//! bilinear`, `wrap_mode repeat`; EXR with one f32 channel `Y`. Mitsuba's OBJ loader flips
//! v (`uv.y = 1 − v`) and its bitmap puts `uv.y = 0` at row 0, so the texture is stored as
//! it is (row 0 at v = 1).
//!
//! **Scene**: `perspective` sensor (`fov_axis y`, the vertical field of view;
//! for the capture camera `principal_point_offset_x/y = ½ − cx/W, ½ − cy/H`, from fy),
//! `lookat` in the scene frame (mm), `hdrfilm` (RGB float32) with a `box` filter,
//! `stratified` sampler with `$spp` samples per pixel (default [`DEFAULT_SPP`]), `point`
//! emitters with RGB `intensity` (the same units: radiance = intensity / r² · BSDF), and
//! the `direct` integrator with emitter samples only (`bsdf_samples = 0`: point lights
//! cannot be hit by BSDF samples anyway).

use std::fmt::Write as _;
use std::path::Path;

use super::convert::MitsubaSum;
use super::model::MitsubaMaterial;
use super::{io_err, unit_normals, write_file, ExportError, ExportScene};

/// Samples per pixel when `scene.xml` is loaded without `spp`.
pub const DEFAULT_SPP: u32 = 64;

/// The Mitsuba material tree of an export, with the texture planes it reads (the same f32
/// values the EXR files hold).
#[derive(Debug, Clone, PartialEq)]
pub struct MitsubaScene {
    /// One blend per material, reflectances already multiplied by `gain`.
    pub materials: Vec<MitsubaMaterial>,
    /// The global factor `g` (module docs).
    pub gain: f64,
    /// Texture side.
    pub size: u32,
    /// `c = Σγ/g` per texel, row 0 at v = 1.
    pub coverage: Vec<f32>,
    /// `u_m` per texel for m = 0..K−1 (K − 1 planes).
    pub blends: Vec<Vec<f32>>,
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
    let gain = 1.0f64.max(scene.texture.max_sum()).max(energy);
    let materials = fits
        .iter()
        .enumerate()
        .map(|(m, f)| {
            MitsubaMaterial::from_sum(f.rho_d, f.k_s, f.distribution, f.alpha, gain).ok_or_else(
                || ExportError::Invalid(format!("material {m}: zero or non-finite reflectance")),
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    let size = scene.texture.size();
    let n = size as usize * size as usize;
    let mut coverage = vec![0.0f32; n];
    let mut blends = vec![vec![0.0f32; n]; k.saturating_sub(1)];
    for row in 0..size {
        for col in 0..size {
            if !scene.texture.valid(row, col) {
                continue;
            }
            let i = row as usize * size as usize + col as usize;
            let g: Vec<f64> = scene
                .texture
                .weights(row, col)
                .iter()
                .map(|&x| f64::from(x))
                .collect();
            let sum: f64 = g.iter().sum();
            coverage[i] = (sum / gain) as f32;
            for m in 0..k.saturating_sub(1) {
                let tail: f64 = g[m..].iter().sum();
                let rest: f64 = g[m + 1..].iter().sum();
                blends[m][i] = if tail > 0.0 {
                    (rest / tail) as f32
                } else {
                    0.0
                };
            }
        }
    }
    Ok(MitsubaScene {
        materials,
        gain,
        size,
        coverage,
        blends,
    })
}

/// What [`write()`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct MitsubaFiles {
    /// File names in the directory, `scene.xml` first.
    pub files: Vec<String>,
}

/// Writes `scene.xml`, `mesh.obj`, `coverage.exr` and `blend-M.exr` into `dir` (which must
/// exist) for `scene` and its tree `tree` (from [`build`]).
pub fn write(
    dir: &Path,
    scene: &ExportScene<'_>,
    tree: &MitsubaScene,
) -> Result<MitsubaFiles, ExportError> {
    scene.check()?;
    let mut files = vec!["scene.xml".to_string(), "mesh.obj".to_string()];
    write_file(dir, "mesh.obj", obj_text(scene).as_bytes())?;
    let mut textures = vec![("coverage.exr".to_string(), &tree.coverage)];
    for (m, plane) in tree.blends.iter().enumerate() {
        textures.push((format!("blend-{m}.exr"), plane));
    }
    for (name, plane) in &textures {
        let path = dir.join(name);
        spherefit_board::storage::imageio::write_exr_channels(&path, tree.size, tree.size, &[("Y", plane)])
            .map_err(|e| io_err(&path, e.what()))?;
        files.push(name.clone());
    }
    write_file(dir, "scene.xml", scene_xml(scene, tree)?.as_bytes())?;
    Ok(MitsubaFiles { files })
}

/// The mesh as OBJ: `v` (scene frame), `vt` (as stored: Mitsuba flips v on load), `vn`
/// (unit; a vertex without a normal gets its faces' area-weighted normal).
fn obj_text(scene: &ExportScene<'_>) -> String {
    let mesh = scene.mesh;
    let normals = unit_normals(mesh);
    let mut s = String::with_capacity(mesh.vertex_count() * 96);
    s.push_str("# spherefit export: scene frame (mm), UV origin bottom-left\n");
    for p in mesh.positions() {
        let _ = writeln!(s, "v {} {} {}", p[0], p[1], p[2]);
    }
    for t in mesh.uvs() {
        let _ = writeln!(s, "vt {} {}", t[0], t[1]);
    }
    for n in &normals {
        let _ = writeln!(s, "vn {} {} {}", n[0], n[1], n[2]);
    }
    for t in mesh.triangles() {
        let [a, b, c] = t.map(|i| i + 1);
        let _ = writeln!(s, "f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}");
    }
    s
}

fn v3(a: [f64; 3]) -> String {
    format!("{}, {}, {}", a[0], a[1], a[2])
}

fn scene_xml(scene: &ExportScene<'_>, tree: &MitsubaScene) -> Result<String, ExportError> {
    let cam = scene.camera.frame(scene.width, scene.height)?;
    let target = [
        cam.position[0] + cam.forward[0],
        cam.position[1] + cam.forward[1],
        cam.position[2] + cam.forward[2],
    ];
    let mut s = String::new();
    s.push_str("<?xml version=\"1.0\" encoding=\"utf-8\"?>\n");
    s.push_str(
        "<!-- spherefit export (docs/export.md): the recovered material as Mitsuba 3 BSDFs -->\n",
    );
    s.push_str("<scene version=\"3.0.0\">\n");
    let _ = writeln!(s, "  <default name=\"spp\" value=\"{DEFAULT_SPP}\"/>");
    s.push_str(
        "  <integrator type=\"direct\">\n    <integer name=\"emitter_samples\" value=\"1\"/>\n    <integer name=\"bsdf_samples\" value=\"0\"/>\n  </integrator>\n",
    );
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
    let _ = writeln!(
        s,
        "  <!-- global weight factor g = {}: reflectances are multiplied by it, coverage.exr holds sum(gamma)/g -->",
        tree.gain
    );
    s.push_str("  <bsdf type=\"twosided\" id=\"material\">\n");
    s.push_str("    <bsdf type=\"blendbsdf\">\n");
    s.push_str(&bitmap("coverage.exr", 6));
    s.push_str("      <bsdf type=\"diffuse\">\n        <rgb name=\"reflectance\" value=\"0, 0, 0\"/>\n      </bsdf>\n");
    s.push_str(&mix_xml(tree, 0, 6));
    s.push_str("    </bsdf>\n  </bsdf>\n");
    s.push_str(
        "  <shape type=\"obj\">\n    <string name=\"filename\" value=\"mesh.obj\"/>\n    <ref id=\"material\"/>\n  </shape>\n",
    );
    s.push_str("</scene>\n");
    Ok(s)
}

fn bitmap(file: &str, indent: usize) -> String {
    let p = " ".repeat(indent);
    format!(
        "{p}<texture type=\"bitmap\" name=\"weight\">\n{p}  <string name=\"filename\" value=\"{file}\"/>\n{p}  <boolean name=\"raw\" value=\"true\"/>\n{p}  <string name=\"filter_type\" value=\"bilinear\"/>\n{p}  <string name=\"wrap_mode\" value=\"repeat\"/>\n{p}</texture>\n"
    )
}

/// `B_m` (module docs).
fn mix_xml(tree: &MitsubaScene, m: usize, indent: usize) -> String {
    let p = " ".repeat(indent);
    if m + 1 == tree.materials.len() {
        return material_xml(&tree.materials[m], m, indent);
    }
    let mut s = format!("{p}<bsdf type=\"blendbsdf\">\n");
    s.push_str(&bitmap(&format!("blend-{m}.exr"), indent + 2));
    s.push_str(&material_xml(&tree.materials[m], m, indent + 2));
    s.push_str(&mix_xml(tree, m + 1, indent + 2));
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
