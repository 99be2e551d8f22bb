//! Shaders for spherefit's tracer (`render::trace`) that evaluate an export's material, so
//! one scene can be rendered by the target renderer and by spherefit, and the difference
//! split into *renderer* (same converted material, two renderers) and *conversion*
//! (converted material against the Ward mixture, one renderer).
//!
//! - [`MitsubaShader`]: the Mitsuba tree of [`super::mitsuba::MitsubaScene`], with the
//!   texture looked up as Mitsuba's `bitmap` does (`uv' = (u, 1 − v)` after its OBJ
//!   loader's flip, position `uv'·N − ½`, bilinear between the four nearest texels, wrap
//!   `repeat`), each blend weight interpolated on its own and clipped to [0, 1].
//! - [`WardShader`]: the Ward mixture `Σ γ_m Ward_m` with γ interpolated the same way,
//!   declining texels without observations (all four neighbours invalid): the reference.
//!
//! Both take the shading point's normal as the tracer gives it (on the viewer's side, as
//! Mitsuba's `twosided` does) and return `I/r² · (BSDF · cos θ_l)`.

use spherefit::ward::Ward;

use super::mitsuba::MitsubaScene;
use super::model::{self, Angles, MitsubaMaterial};
use super::WeightTexture;
use crate::render::trace::{Incident, Shader, ShadingPoint};

/// Bilinear weights and texel indices of Mitsuba's lookup at `uv` on an `n × n` texture:
/// four (index, weight) pairs.
pub fn bilinear(uv: [f64; 2], n: u32) -> [(usize, f64); 4] {
    let nf = f64::from(n);
    let x = uv[0] * nf - 0.5;
    let y = (1.0 - uv[1]) * nf - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let wrap = |i: f64| (i.rem_euclid(nf)) as usize;
    let (c0, c1) = (wrap(x0), wrap(x0 + 1.0));
    let (r0, r1) = (wrap(y0), wrap(y0 + 1.0));
    let n = n as usize;
    [
        (r0 * n + c0, (1.0 - fx) * (1.0 - fy)),
        (r0 * n + c1, fx * (1.0 - fy)),
        (r1 * n + c0, (1.0 - fx) * fy),
        (r1 * n + c1, fx * fy),
    ]
}

fn sample(plane: &[f32], taps: &[(usize, f64); 4]) -> f64 {
    taps.iter().map(|&(i, w)| w * f64::from(plane[i])).sum()
}

/// The Mitsuba export's material in spherefit's tracer (module docs).
#[derive(Debug, Clone)]
pub struct MitsubaShader<'a> {
    tree: &'a MitsubaScene,
}

impl<'a> MitsubaShader<'a> {
    /// A shader over `tree`.
    pub fn new(tree: &'a MitsubaScene) -> Self {
        MitsubaShader { tree }
    }
}

/// The blend weights at a hit: coverage, then u_m.
#[derive(Debug, Clone)]
pub struct MitsubaWeights {
    coverage: f64,
    blends: Vec<f64>,
}

fn eval_tree(mats: &[MitsubaMaterial], blends: &[f64], a: &Angles) -> [f64; 3] {
    let mut acc = mats[mats.len() - 1].eval(a);
    for m in (0..mats.len() - 1).rev() {
        let u = blends[m].clamp(0.0, 1.0);
        let f = mats[m].eval(a);
        acc = [0, 1, 2].map(|c| (1.0 - u) * f[c] + u * acc[c]);
    }
    acc
}

impl Shader for MitsubaShader<'_> {
    type Surface = MitsubaWeights;

    fn surface(&self, point: &ShadingPoint) -> Option<MitsubaWeights> {
        let taps = bilinear(point.uv, self.tree.size);
        Some(MitsubaWeights {
            coverage: sample(&self.tree.coverage, &taps),
            blends: self.tree.blends.iter().map(|p| sample(p, &taps)).collect(),
        })
    }

    fn shade(&self, point: &ShadingPoint, w: &MitsubaWeights, light: &Incident) -> [f64; 3] {
        let Some(a) = Angles::new(point.normal, light.direction, point.view) else {
            return [0.0; 3];
        };
        let c = w.coverage.clamp(0.0, 1.0);
        if c == 0.0 {
            return [0.0; 3];
        }
        let f = eval_tree(&self.tree.materials, &w.blends, &a);
        let r2 = light.distance * light.distance;
        [0, 1, 2].map(|k| light.intensity[k] / r2 * c * f[k])
    }
}

/// The Ward mixture with bilinear γ (module docs): spherefit's own model of the texture.
#[derive(Debug, Clone)]
pub struct WardShader<'a> {
    texture: &'a WeightTexture,
    materials: &'a [Ward],
}

impl<'a> WardShader<'a> {
    /// A shader over `texture` with one material per channel.
    pub fn new(texture: &'a WeightTexture, materials: &'a [Ward]) -> Self {
        WardShader { texture, materials }
    }
}

impl Shader for WardShader<'_> {
    type Surface = Vec<f64>;

    fn surface(&self, point: &ShadingPoint) -> Option<Vec<f64>> {
        let n = self.texture.size();
        let taps = bilinear(point.uv, n);
        let k = self.texture.materials();
        let mut gamma = vec![0.0; k];
        let mut any = false;
        for &(i, w) in &taps {
            let (row, col) = ((i / n as usize) as u32, (i % n as usize) as u32);
            if w > 0.0 && self.texture.valid(row, col) {
                any = true;
            }
            for (m, g) in self.texture.weights(row, col).iter().enumerate() {
                gamma[m] += w * f64::from(*g);
            }
        }
        any.then_some(gamma)
    }

    fn shade(&self, point: &ShadingPoint, gamma: &Vec<f64>, light: &Incident) -> [f64; 3] {
        let Some(a) = Angles::new(point.normal, light.direction, point.view) else {
            return [0.0; 3];
        };
        let r2 = light.distance * light.distance;
        let mut out = [0.0; 3];
        for (w, g) in self.materials.iter().zip(gamma) {
            let f = model::ward(w, &a);
            for k in 0..3 {
                out[k] += light.intensity[k] / r2 * g * f[k];
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_follows_mitsubas_texel_centres() {
        // Texel (row 0, col 0) centre is at u = 0.5/n, v = 1 − 0.5/n.
        let n = 4;
        let t = bilinear([0.125, 0.875], n);
        assert_eq!(t[0], (0, 1.0));
        // Half way between columns 0 and 1 on row 3.
        let t = bilinear([0.25, 0.125], n);
        assert_eq!((t[0].0, t[1].0), (12, 13));
        assert!((t[0].1 - 0.5).abs() < 1e-12 && (t[1].1 - 0.5).abs() < 1e-12);
        // Wraps: u = 0 is half way between the last and the first column.
        let t = bilinear([0.0, 0.875], n);
        assert_eq!((t[0].0, t[1].0), (3, 0));
    }
}
