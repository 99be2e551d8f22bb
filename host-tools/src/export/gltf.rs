//! The glTF 2.0 export: `scene.gltf`, `mesh.bin` and PNG textures.
//!
//! **Material.** glTF has no per-texel blend of materials, so every texel's mixture
//! `Σ γ_m Ward_m` is baked into one metallic-roughness material (metallic = 0) with
//! `KHR_materials_specular`, from [`GltfTable::bake`] (fits on a lattice of mixture ratios,
//! the sum Σγ folded into `baseColor` and `specular`; `convert` module docs):
//! - `baseColor.png`: RGB, sRGB-encoded base colour (the `baseColorTexture`);
//! - `metallicRoughness.png`: RGB, linear, G = roughness, B = metallic = 0, R = 0
//!   (`metallicRoughnessTexture`, factors 1);
//! - `specular.png`: RGBA; RGB the sRGB-encoded `specularColor` divided by the
//!   `specularColorFactor` (the per-channel maximum over the texture, so the 8 bits cover
//!   the range used; F0 = 0.04·specularColor·specular reaches 1 at specularColor 25), A the
//!   linear `specular` (both `specularColorTexture` and `specularTexture`, factor 1).
//!
//! Texels without an observation are black (base colour and specular 0), as spherefit's
//! renderer adds no radiance there. 8-bit quantisation is part of the export; [`bake`]
//! measures the baked, quantised texels against the Ward mixtures ([`TexelError`]). The
//! sampler is linear with `REPEAT` for a tiled texture and `CLAMP_TO_EDGE` otherwise, as
//! spherefit reads the texture.
//!
//! **Geometry.** glTF's unit is the metre: positions are the scene frame's mm × 10⁻³.
//! UVs: glTF's origin is the top-left of the image (v down), so `TEXCOORD_0 = (u, 1 − v)`
//! and the images are stored as the texture is (row 0 at v = 1 is the top row). Normals
//! are unit (a vertex without one gets its faces' area-weighted normal), indices u32, the
//! material double-sided (spherefit shades the side it sees).
//!
//! **Camera and lights.** One perspective camera (yfov from the vertical field of view,
//! aspect W/H, znear 1 mm; the capture camera's principal point offset cannot be
//! expressed and is dropped: `export-report.json` says so, with its size).
//! Point lights through `KHR_lights_punctual`: `color = I / max(I)`, `intensity = max(I) ×
//! 10⁻⁶` so that `intensity / r²` with r in metres is the same irradiance number as
//! spherefit's `I / r²` with r in mm. The extension calls the unit candela; spherefit's
//! radiance unit is relative (the capture's), so a viewer's exposure is arbitrary.

use serde_json::{json, Value};
use std::path::Path;

use super::convert::{DirectionSet, GltfTable};
use super::model::{self, GltfMaterial};
use super::{
    camera_frame, cross, png_bytes, srgb8, srgb_to_linear, texel_weights, unorm8, write_file,
    ExportError, ExportScene,
};

/// glTF's metres per scene unit (mm).
pub const METRES_PER_SCENE_UNIT: f64 = 1e-3;

/// At most this many texels are measured by [`TexelError`] (a regular stride over the
/// valid texels).
pub const MEASURED_TEXELS: usize = 2048;

/// How far the baked, quantised texels are from the Ward mixtures they stand for
/// (relative RMSE over the conversion direction set, per texel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TexelError {
    /// Texels measured.
    pub texels: usize,
    /// Mean per-texel relative RMSE.
    pub mean: f64,
    /// Largest per-texel relative RMSE.
    pub max: f64,
    /// `sqrt(Σ num / Σ den)` over all measured texels and pairs.
    pub aggregate: f64,
}

/// The baked textures as a viewer decodes them (linear values per texel, row-major, row 0
/// at v = 1; unobserved texels black, roughness 1), with the texture's wrapping.
#[derive(Debug, Clone, PartialEq)]
pub struct GltfTextures {
    /// Texture side.
    pub size: u32,
    /// Lookups wrap (`REPEAT`) or clamp (`CLAMP_TO_EDGE`).
    pub tile: bool,
    /// The decoded material per texel.
    pub texels: Vec<GltfMaterial>,
}

/// The baked export of a scene: the three images (8-bit, as written) and what they decode to.
#[derive(Debug, Clone, PartialEq)]
pub struct GltfBake {
    base: Vec<u8>,
    mr: Vec<u8>,
    spec: Vec<u8>,
    /// `specularColorFactor`: the per-channel maximum of the baked specular colours.
    pub specular_color_factor: [f64; 3],
    /// Valid texels whose baked `baseColor` or `specular` was clamped to 1.
    pub clamped_texels: usize,
    /// The decoded textures.
    pub decoded: GltfTextures,
    /// The decoded texels against the Ward mixtures they stand for.
    pub texel_error: TexelError,
}

/// Bakes every texel of `scene.texture` through `table` (built for `scene.materials`) into
/// 8-bit textures, and measures what a viewer decodes against the Ward mixtures.
pub fn bake(scene: &ExportScene<'_>, table: &GltfTable) -> Result<GltfBake, ExportError> {
    scene.check()?;
    if table.materials() != scene.materials {
        return Err(ExportError::Invalid(
            "the glTF table was built for other materials".into(),
        ));
    }
    let tex = scene.texture;
    let size = tex.size();
    let k = tex.materials();
    let n = size as usize * size as usize;
    let mut baked: Vec<Option<GltfMaterial>> = Vec::with_capacity(n);
    let mut clamped = 0;
    for row in 0..size {
        for col in 0..size {
            let (g, valid) = texel_weights(tex, col, row);
            if !valid {
                baked.push(None);
                continue;
            }
            match table.bake(&g[..k]) {
                Some(b) => {
                    clamped += usize::from(b.clamped);
                    baked.push(Some(b.material));
                }
                None => baked.push(None),
            }
        }
    }
    let mut factor = [1e-6f64; 3];
    for m in baked.iter().flatten() {
        for c in 0..3 {
            factor[c] = factor[c].max(m.specular_color[c]);
        }
    }
    let mut base = Vec::with_capacity(n * 3);
    let mut mr = Vec::with_capacity(n * 3);
    let mut spec = Vec::with_capacity(n * 4);
    for m in &baked {
        match m {
            Some(m) => {
                base.extend(m.base_color.map(srgb8));
                mr.extend([0, unorm8(m.roughness), 0]);
                for c in 0..3 {
                    spec.push(srgb8(m.specular_color[c] / factor[c]));
                }
                spec.push(unorm8(m.specular));
            }
            None => {
                base.extend([0, 0, 0]);
                mr.extend([0, 255, 0]);
                spec.extend([0, 0, 0, 0]);
            }
        }
    }
    // What a viewer decodes.
    let texels: Vec<GltfMaterial> = (0..n)
        .map(|i| GltfMaterial {
            base_color: [0, 1, 2].map(|c| srgb_to_linear(base[3 * i + c])),
            roughness: f64::from(mr[3 * i + 1]) / 255.0,
            specular: f64::from(spec[4 * i + 3]) / 255.0,
            specular_color: [0, 1, 2].map(|c| srgb_to_linear(spec[4 * i + c]) * factor[c]),
        })
        .collect();
    let texel_error = measure(scene, &texels);
    Ok(GltfBake {
        base,
        mr,
        spec,
        specular_color_factor: factor,
        clamped_texels: clamped,
        decoded: GltfTextures {
            size,
            tile: tex.is_tiled(),
            texels,
        },
        texel_error,
    })
}

/// Writes the glTF export of `scene` (baked by [`bake`]) into `dir` (which must exist);
/// returns the file names, `scene.gltf` first.
pub fn write(
    dir: &Path,
    scene: &ExportScene<'_>,
    baked: &GltfBake,
) -> Result<Vec<String>, ExportError> {
    scene.check()?;
    let size = scene.texture.size();
    write_file(dir, "baseColor.png", &png_bytes(size, size, 3, &baked.base))?;
    write_file(
        dir,
        "metallicRoughness.png",
        &png_bytes(size, size, 3, &baked.mr),
    )?;
    write_file(dir, "specular.png", &png_bytes(size, size, 4, &baked.spec))?;
    let (bin, doc) = document(scene, baked.specular_color_factor)?;
    write_file(dir, "mesh.bin", &bin)?;
    let text = serde_json::to_string_pretty(&doc).expect("JSON of plain values");
    write_file(dir, "scene.gltf", text.as_bytes())?;
    Ok([
        "scene.gltf",
        "mesh.bin",
        "baseColor.png",
        "metallicRoughness.png",
        "specular.png",
    ]
    .map(String::from)
    .to_vec())
}

fn measure(scene: &ExportScene<'_>, decoded: &[GltfMaterial]) -> TexelError {
    let tex = scene.texture;
    let size = tex.size();
    let observed = |i: usize| {
        let (c, r) = ((i % size as usize) as u32, (i / size as usize) as u32);
        let (g, valid) = texel_weights(tex, c, r);
        (valid && g.iter().any(|&x| x > 0.0)).then_some(g)
    };
    let valid: Vec<usize> = (0..size as usize * size as usize)
        .filter(|&i| observed(i).is_some())
        .collect();
    let stride = valid.len().div_ceil(MEASURED_TEXELS).max(1);
    let set = DirectionSet::standard();
    let (mut count, mut sum, mut max, mut num, mut den) = (0, 0.0, 0.0f64, 0.0, 0.0);
    for &i in valid.iter().step_by(stride) {
        let g = observed(i).expect("filtered");
        let m = &decoded[i];
        let (mut tn, mut td) = (0.0, 0.0);
        for p in set.pairs() {
            let a = m.eval(&p.angles);
            let mut b = [0.0; 3];
            for (w, gm) in scene.materials.iter().zip(g) {
                let f = model::ward(w, &p.angles);
                for k in 0..3 {
                    b[k] += gm * f[k];
                }
            }
            for k in 0..3 {
                tn += p.weight * (a[k] - b[k]) * (a[k] - b[k]);
                td += p.weight * b[k] * b[k];
            }
        }
        let e = (tn / td).sqrt();
        count += 1;
        sum += e;
        max = max.max(e);
        num += tn;
        den += td;
    }
    TexelError {
        texels: count,
        mean: if count > 0 { sum / count as f64 } else { 0.0 },
        max,
        aggregate: if den > 0.0 { (num / den).sqrt() } else { 0.0 },
    }
}

/// A unit quaternion (x, y, z, w) of the rotation whose matrix has columns `x`, `y`, `z`.
fn quaternion(x: [f64; 3], y: [f64; 3], z: [f64; 3]) -> [f64; 4] {
    let (m00, m11, m22) = (x[0], y[1], z[2]);
    let trace = m00 + m11 + m22;
    let q = if trace > 0.0 {
        let s = (trace + 1.0).sqrt() * 2.0;
        [
            (y[2] - z[1]) / s,
            (z[0] - x[2]) / s,
            (x[1] - y[0]) / s,
            0.25 * s,
        ]
    } else if m00 > m11 && m00 > m22 {
        let s = (1.0 + m00 - m11 - m22).sqrt() * 2.0;
        [
            0.25 * s,
            (y[0] + x[1]) / s,
            (z[0] + x[2]) / s,
            (y[2] - z[1]) / s,
        ]
    } else if m11 > m22 {
        let s = (1.0 + m11 - m00 - m22).sqrt() * 2.0;
        [
            (y[0] + x[1]) / s,
            0.25 * s,
            (z[1] + y[2]) / s,
            (z[0] - x[2]) / s,
        ]
    } else {
        let s = (1.0 + m22 - m00 - m11).sqrt() * 2.0;
        [
            (z[0] + x[2]) / s,
            (z[1] + y[2]) / s,
            0.25 * s,
            (x[1] - y[0]) / s,
        ]
    };
    let len = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    q.map(|v| v / len)
}

fn push_f32(bin: &mut Vec<u8>, v: f64) {
    bin.extend((v as f32).to_le_bytes());
}

/// The buffer and the JSON document.
fn document(scene: &ExportScene<'_>, factor: [f64; 3]) -> Result<(Vec<u8>, Value), ExportError> {
    let mesh = scene.mesh;
    let s = METRES_PER_SCENE_UNIT;
    let count = mesh.vertex_count();
    let mut bin = Vec::new();
    let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
    for p in mesh.positions() {
        for k in 0..3 {
            let v = (p[k] * s) as f32;
            lo[k] = lo[k].min(v);
            hi[k] = hi[k].max(v);
            bin.extend(v.to_le_bytes());
        }
    }
    let normals_at = bin.len();
    for n in mesh.unit_normals() {
        // Renormalised in f32 so the validator's unit-length check holds.
        let f = n.map(|x| x as f32);
        let len = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
        for k in 0..3 {
            bin.extend((f[k] / len).to_le_bytes());
        }
    }
    let uvs_at = bin.len();
    for t in mesh.uvs() {
        push_f32(&mut bin, t[0]);
        push_f32(&mut bin, 1.0 - t[1]);
    }
    let indices_at = bin.len();
    for t in mesh.triangles() {
        for i in t {
            bin.extend(i.to_le_bytes());
        }
    }
    let total = bin.len();
    let index_count = mesh.triangles().len() * 3;
    let cam = camera_frame(&scene.camera, scene.width, scene.height)?;
    // REPEAT or CLAMP_TO_EDGE, as the texture is looked up by spherefit.
    let wrap = if scene.texture.is_tiled() {
        10497
    } else {
        33071
    };
    let right = cross(cam.forward, cam.up);
    let back = cam.forward.map(|x| -x);
    let rotation = quaternion(right, cam.up, back);
    let mut nodes = vec![
        json!({"name": "spherefit mesh", "mesh": 0}),
        json!({
            "name": "camera",
            "camera": 0,
            "translation": cam.position.map(|x| x * s),
            "rotation": rotation,
        }),
    ];
    let mut lights = Vec::new();
    for (i, l) in scene.lights.iter().enumerate() {
        let int = l.intensity();
        let peak = int[0].max(int[1]).max(int[2]);
        let color = if peak > 0.0 {
            int.map(|c| c / peak)
        } else {
            [1.0; 3]
        };
        lights.push(json!({
            "name": format!("light {i}"),
            "type": "point",
            "color": color,
            "intensity": peak * s * s,
        }));
        nodes.push(json!({
            "name": format!("light {i}"),
            "translation": l.position().map(|x| x * s),
            "extensions": {"KHR_lights_punctual": {"light": i}},
        }));
    }
    let node_ids: Vec<usize> = (0..nodes.len()).collect();
    let doc = json!({
        "asset": {"version": "2.0", "generator": "spherefit export (docs/export.md)"},
        "extensionsUsed": ["KHR_materials_specular", "KHR_lights_punctual"],
        "extensions": {"KHR_lights_punctual": {"lights": lights}},
        "scene": 0,
        "scenes": [{"nodes": node_ids}],
        "nodes": nodes,
        "cameras": [{
            "type": "perspective",
            "perspective": {
                "yfov": cam.fov_y_deg.to_radians(),
                "aspectRatio": f64::from(scene.width) / f64::from(scene.height),
                "znear": 1.0 * s,
            },
        }],
        "meshes": [{
            "primitives": [{
                "attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
                "indices": 3,
                "material": 0,
                "mode": 4,
            }],
        }],
        "materials": [{
            "name": "spherefit material (baked mixture)",
            "doubleSided": true,
            "pbrMetallicRoughness": {
                "baseColorTexture": {"index": 0},
                "metallicRoughnessTexture": {"index": 1},
                "metallicFactor": 1.0,
                "roughnessFactor": 1.0,
            },
            "extensions": {"KHR_materials_specular": {
                "specularFactor": 1.0,
                "specularTexture": {"index": 2},
                "specularColorFactor": factor,
                "specularColorTexture": {"index": 2},
            }},
        }],
        "textures": [
            {"sampler": 0, "source": 0},
            {"sampler": 0, "source": 1},
            {"sampler": 0, "source": 2},
        ],
        "samplers": [{"magFilter": 9729, "minFilter": 9729, "wrapS": wrap, "wrapT": wrap}],
        "images": [
            {"uri": "baseColor.png"},
            {"uri": "metallicRoughness.png"},
            {"uri": "specular.png"},
        ],
        "buffers": [{"uri": "mesh.bin", "byteLength": total}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": normals_at, "target": 34962},
            {"buffer": 0, "byteOffset": normals_at, "byteLength": uvs_at - normals_at, "target": 34962},
            {"buffer": 0, "byteOffset": uvs_at, "byteLength": indices_at - uvs_at, "target": 34962},
            {"buffer": 0, "byteOffset": indices_at, "byteLength": total - indices_at, "target": 34963},
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": count, "type": "VEC3",
             "min": lo, "max": hi},
            {"bufferView": 1, "componentType": 5126, "count": count, "type": "VEC3"},
            {"bufferView": 2, "componentType": 5126, "count": count, "type": "VEC2"},
            {"bufferView": 3, "componentType": 5125, "count": index_count, "type": "SCALAR"},
        ],
    });
    Ok((bin, doc))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_of_the_identity_and_a_quarter_turn() {
        let q = quaternion([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]);
        assert_eq!(q, [0.0, 0.0, 0.0, 1.0]);
        // 90° about +y: x → −z, z → x.
        let q = quaternion([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]);
        let h = std::f64::consts::FRAC_1_SQRT_2;
        assert!(
            (q[1] - h).abs() < 1e-12 && (q[3] - h).abs() < 1e-12,
            "{q:?}"
        );
    }
}
