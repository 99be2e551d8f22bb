//! The isotropic Ward BRDF (paper eq. 2) and the imaging model built on it.
//!
//! `f(n, l, v) = ρd/π + ρs · exp(−tan²δ / β²) / (4π β² √(cos θi cos θr))`, with δ the angle
//! between the normal and the half vector. Units: the BRDF is in 1/sr; ρd, ρs are
//! per-channel albedos (dimensionless), β is the RMS slope (dimensionless).
//!
//! The imaging model (what a camera pixel measures, in the same relative units as the
//! light intensity): `L = I · f · cos θi / r²` for a point light of intensity `I` at distance
//! `r`, and `L = E · f · cos θi` for a distant light of irradiance `E`.
//!
//! All vectors are unit vectors in the camera frame, pointing *away* from the surface point
//! (`l` toward the light, `v` toward the viewer).

// Index loops over parallel small arrays (channels, materials, parameters) read clearer
// than zipped iterators in this numeric code.
#![allow(clippy::needless_range_loop)]

use crate::linalg::{add, dot, norm};

/// One isotropic Ward material: 7 numbers (ρd RGB, ρs RGB, β).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ward {
    /// Diffuse albedo per channel.
    pub rho_d: [f64; 3],
    /// Specular albedo per channel.
    pub rho_s: [f64; 3],
    /// Roughness (RMS slope of the microfacets).
    pub beta: f64,
}

/// The angle terms of one (n, l, v) configuration that the BRDF needs, computed once and
/// shared by all channels and materials. `None` from [`Geometry::new`] when the point is
/// not lit or not seen (cos θi ≤ 0 or cos θr ≤ 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// cos θi = n·l.
    pub cos_i: f64,
    /// cos θr = n·v.
    pub cos_r: f64,
    /// tan²δ, δ the angle between n and the half vector.
    pub tan2_delta: f64,
}

impl Geometry {
    /// Angle terms for unit vectors `n`, `l`, `v`.
    pub fn new(n: [f64; 3], l: [f64; 3], v: [f64; 3]) -> Option<Self> {
        let cos_i = dot(n, l);
        let cos_r = dot(n, v);
        if cos_i <= 0.0 || cos_r <= 0.0 {
            return None;
        }
        let h = add(l, v);
        let hn = norm(h);
        if hn <= 0.0 {
            return None;
        }
        let cos_d = (dot(n, h) / hn).clamp(1e-12, 1.0);
        let c2 = cos_d * cos_d;
        Some(Geometry {
            cos_i,
            cos_r,
            tan2_delta: ((1.0 - c2) / c2).max(0.0),
        })
    }
}

impl Ward {
    /// BRDF value per channel, in 1/sr.
    pub fn brdf(&self, g: &Geometry) -> [f64; 3] {
        let s = self.specular_lobe(g);
        core::array::from_fn(|c| self.rho_d[c] * core::f64::consts::FRAC_1_PI + self.rho_s[c] * s)
    }

    /// The specular lobe without ρs: `exp(−tan²δ/β²) / (4π β² √(cos θi cos θr))`.
    pub fn specular_lobe(&self, g: &Geometry) -> f64 {
        let b2 = self.beta * self.beta;
        libm::exp(-g.tan2_delta / b2)
            / (4.0 * core::f64::consts::PI * b2 * libm::sqrt(g.cos_i * g.cos_r))
    }

    /// What the camera sees: `irradiance · f · cos θi` per channel, where `irradiance` is
    /// `I / r²` for a point light or `E` for a distant one.
    pub fn radiance(&self, g: &Geometry, irradiance: [f64; 3]) -> [f64; 3] {
        let f = self.brdf(g);
        core::array::from_fn(|c| irradiance[c] * f[c] * g.cos_i)
    }
}

/// What the camera sees of a mix of materials: `Σ_m weights[m] · materials[m].radiance(g,
/// irradiance)`, materials with weight 0 skipped. The fit's prediction and every render use
/// this one sum.
pub fn mix_radiance(
    materials: &[Ward],
    weights: &[f64],
    g: &Geometry,
    irradiance: [f64; 3],
) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (mat, &w) in materials.iter().zip(weights) {
        if w == 0.0 {
            continue;
        }
        let r = mat.radiance(g, irradiance);
        for c in 0..3 {
            out[c] += w * r[c];
        }
    }
    out
}

/// Radiance per channel with its partial derivatives (see [`Ward::radiance_grad`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RadianceGrad {
    /// Radiance per channel (as [`Ward::radiance`]).
    pub value: [f64; 3],
    /// ∂L_c/∂ρd_c (the other channels' ρd do not enter L_c).
    pub d_rho_d: [f64; 3],
    /// ∂L_c/∂ρs_c.
    pub d_rho_s: [f64; 3],
    /// ∂L_c/∂β.
    pub d_beta: [f64; 3],
}

impl Ward {
    /// ∂(specular lobe)/∂β = lobe · (2 tan²δ/β³ − 2/β).
    pub fn specular_lobe_dbeta(&self, g: &Geometry) -> f64 {
        let b = self.beta;
        self.specular_lobe(g) * (2.0 * g.tan2_delta / (b * b * b) - 2.0 / b)
    }

    /// Radiance and its analytic derivatives in ρd, ρs, β, for `irradiance` as in
    /// [`Ward::radiance`].
    pub fn radiance_grad(&self, g: &Geometry, irradiance: [f64; 3]) -> RadianceGrad {
        let lobe = self.specular_lobe(g);
        let b = self.beta;
        let dlobe = lobe * (2.0 * g.tan2_delta / (b * b * b) - 2.0 / b);
        let mut out = RadianceGrad {
            value: [0.0; 3],
            d_rho_d: [0.0; 3],
            d_rho_s: [0.0; 3],
            d_beta: [0.0; 3],
        };
        for c in 0..3 {
            let e = irradiance[c] * g.cos_i;
            out.d_rho_d[c] = e * core::f64::consts::FRAC_1_PI;
            out.d_rho_s[c] = e * lobe;
            out.d_beta[c] = e * self.rho_s[c] * dlobe;
            out.value[c] = self.rho_d[c] * out.d_rho_d[c] + self.rho_s[c] * out.d_rho_s[c];
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lambertian_part_is_albedo_over_pi() {
        let w = Ward {
            rho_d: [0.5, 0.25, 0.1],
            rho_s: [0.0; 3],
            beta: 0.2,
        };
        let g = Geometry::new([0.0, 0.0, 1.0], [0.0, 0.6, 0.8], [0.0, 0.0, 1.0]).unwrap();
        let f = w.brdf(&g);
        assert!((f[0] - 0.5 / core::f64::consts::PI).abs() < 1e-12);
        let l = w.radiance(&g, [1.0; 3]);
        assert!((l[1] - 0.25 / core::f64::consts::PI * 0.8).abs() < 1e-12);
    }

    #[test]
    fn mirror_configuration_peaks_the_lobe() {
        let w = Ward {
            rho_d: [0.0; 3],
            rho_s: [1.0; 3],
            beta: 0.1,
        };
        let n = [0.0, 0.0, 1.0];
        let v = [0.0, 0.0, 1.0];
        let peak = w.specular_lobe(&Geometry::new(n, v, v).unwrap());
        let off = w.specular_lobe(&Geometry::new(n, [0.0, 0.2, 0.9798], v).unwrap());
        // At δ = 0 the lobe is 1/(4πβ²).
        assert!((peak - 1.0 / (4.0 * core::f64::consts::PI * 0.01)).abs() < 1e-9);
        assert!(off < peak);
        assert!(Geometry::new(n, [0.0, 0.0, -1.0], v).is_none());
    }

    /// Central differences with step 1e-6 are accurate to about 1e-8 relative here.
    const TOL_FD: f64 = 1e-6;

    #[test]
    fn derivatives_match_central_differences() {
        let w = Ward {
            rho_d: [0.5, 0.3, 0.2],
            rho_s: [0.2, 0.25, 0.3],
            beta: 0.15,
        };
        let n = [0.1, 0.2, 0.9747];
        let l = [0.3, 0.1, 0.9487];
        let v = [0.0, 0.0, 1.0];
        let g = Geometry::new(n, l, v).unwrap();
        let e = [1.2, 0.9, 0.7];
        let rg = w.radiance_grad(&g, e);
        let direct = w.radiance(&g, e);
        for c in 0..3 {
            assert!((rg.value[c] - direct[c]).abs() <= 1e-12 * direct[c]);
        }
        let h = 1e-6;
        let fd = |f: &dyn Fn(&mut Ward, f64), c: usize| {
            let mut a = w;
            let mut b = w;
            f(&mut a, h);
            f(&mut b, -h);
            (a.radiance(&g, e)[c] - b.radiance(&g, e)[c]) / (2.0 * h)
        };
        let close = |a: f64, b: f64| (a - b).abs() <= TOL_FD * b.abs().max(1e-3);
        for c in 0..3 {
            let d = fd(&|w: &mut Ward, h| w.rho_d[c] += h, c);
            assert!(
                close(rg.d_rho_d[c], d),
                "rho_d {c}: {} vs {d}",
                rg.d_rho_d[c]
            );
            let d = fd(&|w: &mut Ward, h| w.rho_s[c] += h, c);
            assert!(
                close(rg.d_rho_s[c], d),
                "rho_s {c}: {} vs {d}",
                rg.d_rho_s[c]
            );
            let d = fd(&|w: &mut Ward, h| w.beta += h, c);
            assert!(close(rg.d_beta[c], d), "beta {c}: {} vs {d}", rg.d_beta[c]);
        }
    }
}
