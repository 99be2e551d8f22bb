//! Shaders for spherefit's tracer (`crate::render::trace`) that evaluate an export's
//! material as the target reads it, so one scene can be rendered by the target renderer and
//! by spherefit, and the difference split into *renderer* (same converted material, two
//! renderers) and *conversion* (converted material against the Ward mixture, one renderer:
//! `crate::shade::TextureShader` is the Ward side).
//!
//! - [`BlendShader`]: a blend tree over [`BlendPlanes`] (Mitsuba's nested `blendbsdf`s,
//!   MaterialX's `mix` nodes), each plane looked up on its own with the texture's bilinear
//!   rule ([`crate::texture::bilinear_taps`], as Mitsuba's `bitmap` and MaterialX's linear
//!   `image`) and clipped to [0, 1], over one converted BSDF per material.
//! - [`GltfShader`]: the baked, decoded glTF textures, each parameter interpolated
//!   bilinearly (what a GPU's linear sampler does with decoded sRGB and linear textures).
//!
//! Both take the shading point's normal as the tracer gives it (on the viewer's side, as
//! Mitsuba's `twosided` and glTF's `doubleSided` do) and return `I/r² · (BSDF · cos θ_l)`.
//! Neither declines a hit: a target has no notion of an unobserved texel (it reads weights
//! fading to 0), so comparisons leave out the pixels the Ward render marks unobserved.

use super::gltf::GltfTextures;
use super::model::{Angles, CosineBsdf, GltfMaterial};
use super::BlendPlanes;
use crate::render::trace::{Incident, Shader, ShadingPoint};
use crate::texture::bilinear_taps;

fn sample(plane: &[f32], taps: &[(usize, f64); 4]) -> f64 {
    taps.iter().map(|&(i, w)| w * f64::from(plane[i])).sum()
}

/// A blend tree `c · B_0`, `B_m = (1 − u_m)·mat_m + u_m·B_{m+1}`, `B_{K−1} = mat_{K−1}`
/// (module docs; [`BlendPlanes`]).
#[derive(Debug, Clone)]
pub struct BlendShader<'a, B> {
    materials: &'a [B],
    planes: &'a BlendPlanes,
}

impl<'a, B: CosineBsdf> BlendShader<'a, B> {
    /// A shader over `planes` with one material per texture channel (`planes.blends.len()
    /// + 1` of them; each already carries the planes' gain).
    pub fn new(materials: &'a [B], planes: &'a BlendPlanes) -> Self {
        assert_eq!(
            materials.len(),
            planes.blends.len() + 1,
            "one material per weight channel"
        );
        BlendShader { materials, planes }
    }
}

/// The blend weights at a hit: coverage, then u_m.
#[derive(Debug, Clone)]
pub struct BlendWeights {
    coverage: f64,
    blends: [f64; 3],
}

impl<B: CosineBsdf> Shader for BlendShader<'_, B> {
    type Surface = BlendWeights;

    fn surface(&self, point: &ShadingPoint) -> Option<BlendWeights> {
        let taps = bilinear_taps(point.uv, self.planes.size, self.planes.tile)?;
        let mut blends = [0.0; 3];
        for (b, p) in blends.iter_mut().zip(&self.planes.blends) {
            *b = sample(p, &taps).clamp(0.0, 1.0);
        }
        Some(BlendWeights {
            coverage: sample(&self.planes.coverage, &taps).clamp(0.0, 1.0),
            blends,
        })
    }

    fn shade(&self, point: &ShadingPoint, w: &BlendWeights, light: &Incident) -> [f64; 3] {
        let Some(a) = Angles::new(point.normal, light.direction, point.view) else {
            return [0.0; 3];
        };
        if w.coverage == 0.0 {
            return [0.0; 3];
        }
        let k = self.materials.len();
        let mut acc = self.materials[k - 1].eval_cos(&a);
        for m in (0..k - 1).rev() {
            let u = w.blends[m];
            let f = self.materials[m].eval_cos(&a);
            acc = [0, 1, 2].map(|c| (1.0 - u) * f[c] + u * acc[c]);
        }
        let r2 = light.distance * light.distance;
        [0, 1, 2].map(|c| light.intensity[c] / r2 * w.coverage * acc[c])
    }
}

/// The glTF export's decoded textures (module docs).
#[derive(Debug, Clone)]
pub struct GltfShader<'a> {
    textures: &'a GltfTextures,
}

impl<'a> GltfShader<'a> {
    /// A shader over the decoded textures of a bake.
    pub fn new(textures: &'a GltfTextures) -> Self {
        GltfShader { textures }
    }
}

impl Shader for GltfShader<'_> {
    type Surface = GltfMaterial;

    fn surface(&self, point: &ShadingPoint) -> Option<GltfMaterial> {
        let t = self.textures;
        let taps = bilinear_taps(point.uv, t.size, t.tile)?;
        let mut m = GltfMaterial {
            base_color: [0.0; 3],
            roughness: 0.0,
            specular: 0.0,
            specular_color: [0.0; 3],
        };
        for (i, w) in taps {
            let x = &t.texels[i];
            for c in 0..3 {
                m.base_color[c] += w * x.base_color[c];
                m.specular_color[c] += w * x.specular_color[c];
            }
            m.roughness += w * x.roughness;
            m.specular += w * x.specular;
        }
        Some(m)
    }

    fn shade(&self, point: &ShadingPoint, m: &GltfMaterial, light: &Incident) -> [f64; 3] {
        let Some(a) = Angles::new(point.normal, light.direction, point.view) else {
            return [0.0; 3];
        };
        let f = m.eval(&a);
        let r2 = light.distance * light.distance;
        [0, 1, 2].map(|c| light.intensity[c] / r2 * f[c])
    }
}
