//! Evaluators of the export targets' BRDFs, each exact to its target's own definition, as
//! the cosine-weighted BRDF `f(l, v) · cos θ_l` per RGB channel (what a point light of unit
//! irradiance produces: the radiance is `I / r² ·` this).
//!
//! All vectors are unit vectors pointing away from the surface; [`Angles`] holds the dot
//! products an isotropic BRDF depends on. Every evaluator returns 0 where the light or the
//! viewer is below the surface (`cos θ_l ≤ 0` or `cos θ_v ≤ 0`), as every target does for
//! reflection from the front side.
//!
//! - [`GltfMaterial`]: glTF 2.0 metallic-roughness with metallic = 0 and
//!   `KHR_materials_specular` (spec Appendix B; the extension's README, "Implementation"):
//!   `f = F·V·D + (1 − max(F))·baseColor/π`, GGX `D` with α = roughness², the
//!   height-correlated Smith visibility `V`, Schlick `F = F0 + (F90 − F0)(1 − |v·h|)⁵` with
//!   `F0 = min(0.04·specularColor, 1)·specular` and `F90 = specular` (ior 1.5: no
//!   `KHR_materials_ior` is written).
//! - [`MitsubaMaterial`]: Mitsuba 3 `blendbsdf(weight w, diffuse(R_d),
//!   roughconductor(material="none", distribution, alpha, specular_reflectance R_s))`.
//!   `diffuse`'s eval is `R_d/π · cos θ_o` (Mitsuba's `wo` is toward the light);
//!   `roughconductor`'s is `F · D · G / (4 cos θ_i) · R_s` with `cos θ_i` the viewer's, so
//!   the cosine is included; `material = "none"` means η = 0, k = 1, for which Mitsuba's
//!   `fresnel_conductor` is exactly 1. `D` and the separable Smith `G = G1(v)·G1(l)` follow
//!   `include/mitsuba/render/microfacet.h` (Beckmann's G1 is Mitsuba's rational
//!   approximation, GGX's the exact one; `sample_visible` only changes sampling). The blend
//!   is `(1 − w)·diffuse + w·conductor`, so with `R_d = ρd/(1 − w)`, `R_s = k_s/w` the
//!   material is `ρd/π cos θ_l + k_s·D·G/(4 cos θ_v)` for any `w` in (0, 1).
//! - [`MitsubaPrincipled`], [`MitsubaRoughPlastic`]: the alternatives the choice above was
//!   compared with (`principled` with metallic = spec_tint = 0 and no sheen, clearcoat or
//!   transmission; `roughplastic` with `nonlinear = false`). Their diffuse terms are
//!   Mitsuba's; roughplastic's rough transmittance and internal reflectance are integrals
//!   Mitsuba tabulates at load time by its own quadrature, computed here by a finer
//!   deterministic quadrature of the same integrals (so they agree to ~1e-3, not bit for
//!   bit): these two serve the comparison only.
//! - [`StandardSurface`]: MaterialX `standard_surface` (1.39) with metalness, coat, sheen,
//!   subsurface, transmission and thin film at 0 and diffuse_roughness 0, as MaterialX's
//!   GLSL code generator evaluates it for a light (`mx_dielectric_bsdf` in reflection mode
//!   layered over `mx_oren_nayar_diffuse_bsdf` by `mx_layer_bsdf`):
//!   `specular·specular_color·D·F·G2·comp/(4 cos θ_v) + (1 − specular·E(cos θ_v)·comp)·base·
//!   base_color·cos θ_l/π`, with the exact dielectric Fresnel `F` of `specular_IOR`, GGX `D`
//!   (α = clamp(roughness², ε, 1)), the height-correlated `G2`, the directional albedo `E`
//!   from MaterialX's analytic fit and the Turquin energy compensation `comp`. That is the
//!   layering MaterialX itself ships (genglsl, genmsl); a renderer with its own layering
//!   (an OSL or MDL closure renderer) computes the diffuse attenuation from its own albedo,
//!   which differs from `E·comp` by the analytic fit's error (MaterialX documents it as a
//!   fit to Monte-Carlo data).

use std::f64::consts::{FRAC_1_PI, PI};

/// The dot products an isotropic BRDF depends on, for unit `n`, `l` (toward the light) and
/// `v` (toward the viewer); `h` is the unit half vector of `l` and `v`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Angles {
    /// n·l.
    pub nl: f64,
    /// n·v.
    pub nv: f64,
    /// n·h.
    pub nh: f64,
    /// v·h (= l·h).
    pub vh: f64,
}

impl Angles {
    /// From unit vectors; `None` when the light or the viewer is not above the surface or
    /// `l = −v`.
    pub fn new(n: [f64; 3], l: [f64; 3], v: [f64; 3]) -> Option<Angles> {
        let nl = dot(n, l);
        let nv = dot(n, v);
        if !(nl > 0.0 && nv > 0.0) {
            return None;
        }
        let h = [l[0] + v[0], l[1] + v[1], l[2] + v[2]];
        let len = dot(h, h).sqrt();
        if !(len > 1e-12) {
            return None;
        }
        let h = [h[0] / len, h[1] / len, h[2] / len];
        Some(Angles {
            nl,
            nv,
            nh: dot(n, h).min(1.0),
            vh: dot(v, h).min(1.0),
        })
    }

    /// The same configuration with unit vectors in the surface's frame (n = +z).
    pub fn local(l: [f64; 3], v: [f64; 3]) -> Option<Angles> {
        Angles::new([0.0, 0.0, 1.0], l, v)
    }

    /// The sine² of the half vector's polar angle.
    fn sin2_h(&self) -> f64 {
        (1.0 - self.nh * self.nh).max(0.0)
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The isotropic Ward reference (`spherefit::ward`), cosine-weighted.
pub fn ward(w: &spherefit::ward::Ward, a: &Angles) -> [f64; 3] {
    let c2 = a.nh * a.nh;
    let g = spherefit::ward::Geometry {
        cos_i: a.nl,
        cos_r: a.nv,
        tan2_delta: ((1.0 - c2) / c2.max(1e-24)).max(0.0),
    };
    let f = w.brdf(&g);
    f.map(|x| x * a.nl)
}

/// A converted material as spherefit's tracer evaluates it for the exports' shaders
/// (`super::shader`): the cosine-weighted BSDF of the target's own definition.
pub trait CosineBsdf: Sync {
    /// `f(l, v) · cos θ_l` per RGB channel.
    fn eval_cos(&self, a: &Angles) -> [f64; 3];
}

impl CosineBsdf for GltfMaterial {
    fn eval_cos(&self, a: &Angles) -> [f64; 3] {
        self.eval(a)
    }
}

impl CosineBsdf for MitsubaMaterial {
    fn eval_cos(&self, a: &Angles) -> [f64; 3] {
        self.eval(a)
    }
}

impl CosineBsdf for StandardSurface {
    fn eval_cos(&self, a: &Angles) -> [f64; 3] {
        self.eval(a)
    }
}

/// A microfacet normal distribution.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Distribution {
    /// Trowbridge–Reitz / GGX.
    Ggx,
    /// Beckmann.
    Beckmann,
}

impl Distribution {
    /// The name Mitsuba's `distribution` parameter takes.
    pub fn mitsuba_name(self) -> &'static str {
        match self {
            Distribution::Ggx => "ggx",
            Distribution::Beckmann => "beckmann",
        }
    }
}

// ---------------------------------------------------------------------------------------
// glTF 2.0

/// The glTF 2.0 dielectric F0 at ior 1.5: ((1 − 1.5)/(1 + 1.5))².
pub const GLTF_DIELECTRIC_F0: f64 = 0.04;

/// One glTF 2.0 metallic-roughness material with metallic = 0 and `KHR_materials_specular`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GltfMaterial {
    /// `baseColorFactor` × texture, linear RGB in [0, 1].
    pub base_color: [f64; 3],
    /// Perceptual roughness in [0, 1] (α = roughness²).
    pub roughness: f64,
    /// `specularFactor` × texture (alpha) in [0, 1]: F90 and the F0 scale.
    pub specular: f64,
    /// `specularColorFactor` × texture, linear RGB ≥ 0 (F0 = min(0.04·this, 1)·specular).
    pub specular_color: [f64; 3],
}

impl GltfMaterial {
    /// F0 per channel.
    pub fn f0(&self) -> [f64; 3] {
        self.specular_color
            .map(|c| (GLTF_DIELECTRIC_F0 * c).min(1.0) * self.specular)
    }

    /// Cosine-weighted BRDF (module docs).
    pub fn eval(&self, a: &Angles) -> [f64; 3] {
        if !(a.nl > 0.0 && a.nv > 0.0) {
            return [0.0; 3];
        }
        let alpha = self.roughness * self.roughness;
        let a2 = alpha * alpha;
        // χ⁺(n·h): h is the half vector of two upper-hemisphere directions, so n·h > 0.
        let d_den = a.nh * a.nh * (a2 - 1.0) + 1.0;
        let d = if a.nh > 0.0 {
            a2 / (PI * d_den * d_den)
        } else {
            0.0
        };
        let vis_den = a.nv * (a2 + (1.0 - a2) * a.nl * a.nl).sqrt()
            + a.nl * (a2 + (1.0 - a2) * a.nv * a.nv).sqrt();
        let vis = if a.vh > 0.0 && vis_den > 0.0 {
            0.5 / vis_den
        } else {
            0.0
        };
        let w = (1.0 - a.vh.abs()).powi(5);
        let f0 = self.f0();
        let f90 = self.specular;
        let fr = f0.map(|f| f + (f90 - f) * w);
        let fmax = fr[0].max(fr[1]).max(fr[2]);
        let mut out = [0.0; 3];
        for c in 0..3 {
            out[c] = (fr[c] * vis * d + (1.0 - fmax) * self.base_color[c] * FRAC_1_PI) * a.nl;
        }
        out
    }
}

// ---------------------------------------------------------------------------------------
// Mitsuba 3

/// Mitsuba's `MicrofacetDistribution::eval` for an isotropic α (the `1e-20` guard is
/// Mitsuba's).
pub fn mitsuba_d(dist: Distribution, alpha: f64, a: &Angles) -> f64 {
    let cos2 = a.nh * a.nh;
    let sin2 = a.sin2_h();
    let a2 = alpha * alpha;
    let d = match dist {
        Distribution::Beckmann => {
            if cos2 <= 0.0 {
                return 0.0;
            }
            (-(sin2 / a2) / cos2).exp() / (PI * a2 * cos2 * cos2)
        }
        Distribution::Ggx => {
            let q = sin2 / a2 + cos2;
            1.0 / (PI * a2 * q * q)
        }
    };
    if d * a.nh > 1e-20 {
        d
    } else {
        0.0
    }
}

/// Mitsuba's `smith_g1(v, m)` for a direction with `cos_v = n·v` and `vm = v·m` (isotropic).
pub fn mitsuba_g1(dist: Distribution, alpha: f64, cos_v: f64, vm: f64) -> f64 {
    if vm * cos_v <= 0.0 {
        return 0.0;
    }
    let xy_alpha_2 = alpha * alpha * (1.0 - cos_v * cos_v).max(0.0);
    if xy_alpha_2 == 0.0 {
        return 1.0;
    }
    let tan_theta_alpha_2 = xy_alpha_2 / (cos_v * cos_v);
    match dist {
        Distribution::Beckmann => {
            let a = 1.0 / tan_theta_alpha_2.sqrt();
            if a >= 1.6 {
                1.0
            } else {
                let a2 = a * a;
                (3.535 * a + 2.181 * a2) / (1.0 + 2.276 * a + 2.577 * a2)
            }
        }
        Distribution::Ggx => 2.0 / (1.0 + (1.0 + tan_theta_alpha_2).sqrt()),
    }
}

/// Mitsuba's `D · G / (4 cos θ_v)` (the `roughconductor` eval without Fresnel and
/// reflectance; the cosine of the light direction is included).
pub fn mitsuba_lobe(dist: Distribution, alpha: f64, a: &Angles) -> f64 {
    if !(a.nl > 0.0 && a.nv > 0.0) {
        return 0.0;
    }
    let d = mitsuba_d(dist, alpha, a);
    if d == 0.0 {
        return 0.0;
    }
    let g = mitsuba_g1(dist, alpha, a.nv, a.vh) * mitsuba_g1(dist, alpha, a.nl, a.vh);
    d * g / (4.0 * a.nv)
}

/// One material as a Mitsuba 3 BSDF: `blendbsdf(weight, diffuse(reflectance = diffuse),
/// roughconductor(material none, distribution, alpha, specular_reflectance = specular))`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MitsubaMaterial {
    /// The blend weight `w` of the conductor, in (0, 1).
    pub weight: f64,
    /// The diffuse BSDF's reflectance `R_d` (each ≤ 1: Mitsuba rejects more).
    pub diffuse: [f64; 3],
    /// The conductor's `specular_reflectance` `R_s` (each ≤ 1).
    pub specular: [f64; 3],
    /// The conductor's distribution.
    pub distribution: Distribution,
    /// The conductor's α.
    pub alpha: f64,
}

impl MitsubaMaterial {
    /// The BSDF for the sum `ρd/π cos θ_l + k_s·D·G/(4 cos θ_v)`, scaled by `gain` (the
    /// weights' global factor, module docs of `export::mitsuba`), with the blend weight
    /// chosen so both reflectances are as far below 1 as they can be together:
    /// `w = max k_s / (max ρd + max k_s)` (½ for a black material). `None` when
    /// `gain·(max ρd + max k_s) > 1`: no weight keeps both reflectances ≤ 1, which Mitsuba
    /// requires.
    pub fn from_sum(
        rho_d: [f64; 3],
        k_s: [f64; 3],
        distribution: Distribution,
        alpha: f64,
        gain: f64,
    ) -> Option<MitsubaMaterial> {
        let md = rho_d.iter().fold(0.0f64, |m, x| m.max(*x)) * gain;
        let ms = k_s.iter().fold(0.0f64, |m, x| m.max(*x)) * gain;
        if !(md + ms <= 1.0 + 1e-12) {
            return None;
        }
        // Keep w strictly inside (0, 1) so both children stay defined.
        let w = if md + ms > 0.0 {
            (ms / (md + ms)).clamp(1e-6, 1.0 - 1e-6)
        } else {
            0.5
        };
        Some(MitsubaMaterial {
            weight: w,
            diffuse: rho_d.map(|x| (x * gain / (1.0 - w)).min(1.0)),
            specular: k_s.map(|x| (x * gain / w).min(1.0)),
            distribution,
            alpha,
        })
    }

    /// Cosine-weighted BSDF as Mitsuba evaluates the tree.
    pub fn eval(&self, a: &Angles) -> [f64; 3] {
        if !(a.nl > 0.0 && a.nv > 0.0) {
            return [0.0; 3];
        }
        let lobe = mitsuba_lobe(self.distribution, self.alpha, a);
        let w = self.weight.clamp(0.0, 1.0);
        let mut out = [0.0; 3];
        for c in 0..3 {
            out[c] = (1.0 - w) * self.diffuse[c] * FRAC_1_PI * a.nl + w * self.specular[c] * lobe;
        }
        out
    }
}

/// Mitsuba's `fresnel(cos_theta_i, eta)` reflectance for a real η (unpolarised).
pub fn fresnel_dielectric(cos_theta_i: f64, eta: f64) -> f64 {
    let (eta, cos_i) = if cos_theta_i >= 0.0 {
        (eta, cos_theta_i)
    } else {
        (1.0 / eta, -cos_theta_i)
    };
    let inv = 1.0 / eta;
    let cos_t2 = 1.0 - (1.0 - cos_i * cos_i) * inv * inv;
    if cos_t2 <= 0.0 {
        return 1.0;
    }
    let cos_t = cos_t2.sqrt();
    let a_s = (cos_i - eta * cos_t) / (cos_i + eta * cos_t);
    let a_p = (eta * cos_i - cos_t) / (eta * cos_i + cos_t);
    0.5 * (a_s * a_s + a_p * a_p)
}

/// Mitsuba 3 `principled` with metallic, spec_tint, spec_trans, sheen, clearcoat and
/// flatness at 0 (the comparison candidate; module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MitsubaPrincipled {
    /// `base_color`.
    pub base_color: [f64; 3],
    /// `roughness` (α = roughness², Mitsuba clamps it at 1e-4).
    pub roughness: f64,
    /// `specular` in [0, 1]: η = 2/(1 − √(0.08·specular)) − 1.
    pub specular: f64,
}

impl MitsubaPrincipled {
    /// Cosine-weighted BSDF.
    pub fn eval(&self, a: &Angles) -> [f64; 3] {
        if !(a.nl > 0.0 && a.nv > 0.0) {
            return [0.0; 3];
        }
        let eta = 2.0 / (1.0 - (0.08 * self.specular).sqrt()) - 1.0;
        let alpha = (self.roughness * self.roughness).max(1e-4);
        let d = mitsuba_d(Distribution::Ggx, alpha, a);
        let g = mitsuba_g1(Distribution::Ggx, alpha, a.nv, a.vh)
            * mitsuba_g1(Distribution::Ggx, alpha, a.nl, a.vh);
        let f = fresnel_dielectric(a.vh, eta);
        let spec = f * d * g / (4.0 * a.nv);
        let sw = |c: f64| {
            let m = (1.0 - c).clamp(0.0, 1.0);
            m * m * m * m * m
        };
        let (fo, fi) = (sw(a.nl), sw(a.nv));
        let f_diff = (1.0 - 0.5 * fi) * (1.0 - 0.5 * fo);
        let rr = 2.0 * self.roughness * a.vh * a.vh;
        let f_retro = rr * (fo + fi + fo * fi * (rr - 1.0));
        self.base_color
            .map(|b| spec + a.nl * b * FRAC_1_PI * (f_diff + f_retro))
    }
}

/// Mitsuba 3 `roughplastic` (`nonlinear = false`), with its rough transmittance and
/// internal reflectance tabulated by [`RoughPlasticTables`] (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct MitsubaRoughPlastic {
    /// `diffuse_reflectance`.
    pub diffuse: [f64; 3],
    /// `specular_reflectance` (≤ 1).
    pub specular: [f64; 3],
    /// The distribution's α.
    pub alpha: f64,
    /// `int_ior / ext_ior`.
    pub eta: f64,
    /// The transmittance table and internal reflectance for (distribution, α, η).
    pub tables: RoughPlasticTables,
}

/// roughplastic's precomputed integrals for one (distribution, α, η).
#[derive(Debug, Clone, PartialEq)]
pub struct RoughPlasticTables {
    distribution: Distribution,
    /// External transmittance at μ = i/(n − 1) (μ ≥ 1e-6), as Mitsuba tabulates it.
    transmittance: Vec<f64>,
    /// `2 · mean_i(R(μ_i, 1/η) μ_i)` over the same μ_i, as Mitsuba computes it.
    internal_reflectance: f64,
}

/// The resolution of roughplastic's transmittance table (Mitsuba's
/// `MI_ROUGH_TRANSMITTANCE_RES`).
const RP_RES: usize = 64;

impl RoughPlasticTables {
    /// Tabulates Mitsuba's two integrals over the visible-normal distribution
    /// `D_v(m) = G1(wi, m) (wi·m) D(m) / μ` (`eval_transmittance`: `(1 − F) G1(wo_t)` for the
    /// refracted `wo_t`; `eval_reflectance`: `F G1(wo_r)` for the reflected `wo_r`), by a
    /// midpoint rule over the microfacet normal's hemisphere instead of Mitsuba's
    /// Gauss–Legendre nodes over the VNDF sampler's square.
    pub fn new(distribution: Distribution, alpha: f64, eta: f64) -> RoughPlasticTables {
        let mus: Vec<f64> = (0..RP_RES)
            .map(|i| (i as f64 / (RP_RES - 1) as f64).max(1e-6))
            .collect();
        let transmittance = mus
            .iter()
            .map(|&mu| rough_transmittance(distribution, alpha, mu, eta))
            .collect();
        let internal = mus
            .iter()
            .map(|&mu| rough_reflectance(distribution, alpha, mu, 1.0 / eta) * mu)
            .sum::<f64>()
            * 2.0
            / RP_RES as f64;
        RoughPlasticTables {
            distribution,
            transmittance,
            internal_reflectance: internal,
        }
    }

    fn lerp(&self, mu: f64) -> f64 {
        let x = mu.clamp(0.0, 1.0) * (RP_RES - 1) as f64;
        let i = (x.floor() as usize).min(RP_RES - 2);
        let t = x - i as f64;
        self.transmittance[i] * (1.0 - t) + self.transmittance[i + 1] * t
    }
}

/// Integrates `g(m)` over the microfacet normal's upper hemisphere (solid angle measure):
/// midpoint rule on `192 × 96` cells, the polar angle mapped as θ = π/2·s² to resolve
/// narrow lobes.
fn integrate_normals(mut g: impl FnMut([f64; 3]) -> f64) -> f64 {
    let nt = 192;
    let np = 96;
    let mut sum = 0.0;
    for i in 0..nt {
        let s = (i as f64 + 0.5) / nt as f64;
        let theta = 0.5 * PI * s * s;
        let dtheta = PI * s / nt as f64;
        let (st, ct) = theta.sin_cos();
        for j in 0..np {
            let phi = 2.0 * PI * (j as f64 + 0.5) / np as f64;
            let m = [st * phi.cos(), st * phi.sin(), ct];
            sum += g(m) * st * dtheta * (2.0 * PI / np as f64);
        }
    }
    sum
}

/// The visible-normal density `G1(wi, m) (wi·m) D(m) / μ` for `wi` at `μ` in the x–z
/// plane, with `wi·m`.
fn visible_normal(dist: Distribution, alpha: f64, mu: f64, m: [f64; 3]) -> (f64, f64) {
    let wi = [(1.0 - mu * mu).max(0.0).sqrt(), 0.0, mu];
    let im = dot(wi, m);
    if im <= 0.0 {
        return (0.0, im);
    }
    let a = Angles {
        nl: mu,
        nv: mu,
        nh: m[2],
        vh: im,
    };
    let d = mitsuba_d(dist, alpha, &a);
    (mitsuba_g1(dist, alpha, mu, im) * im * d / mu, im)
}

/// Mitsuba's `eval_reflectance`: `∫ D_v(m) F(wi·m, η) G1(wo_r, m) dω_m`, `wo_r` above.
fn rough_reflectance(dist: Distribution, alpha: f64, mu: f64, eta: f64) -> f64 {
    integrate_normals(|m| {
        let (dv, im) = visible_normal(dist, alpha, mu, m);
        if dv == 0.0 {
            return 0.0;
        }
        let wo_z = 2.0 * im * m[2] - mu;
        if wo_z <= 0.0 {
            return 0.0;
        }
        dv * fresnel_dielectric(im, eta) * mitsuba_g1(dist, alpha, wo_z, im)
    })
}

/// Mitsuba's `eval_transmittance`: `∫ D_v(m) (1 − F(wi·m, η)) G1(wo_t, m) dω_m`, `wo_t`
/// the refracted direction (below).
fn rough_transmittance(dist: Distribution, alpha: f64, mu: f64, eta: f64) -> f64 {
    let wi = [(1.0 - mu * mu).max(0.0).sqrt(), 0.0, mu];
    integrate_normals(|m| {
        let (dv, im) = visible_normal(dist, alpha, mu, m);
        if dv == 0.0 {
            return 0.0;
        }
        let f = fresnel_dielectric(im, eta);
        let cos_t2 = 1.0 - (1.0 - im * im) / (eta * eta);
        if cos_t2 <= 0.0 {
            return 0.0;
        }
        let cos_t = -cos_t2.sqrt();
        let eta_ti = 1.0 / eta;
        // Mitsuba's refract(): m (cosθ_i η_ti + cosθ_t) − wi η_ti.
        let k = im * eta_ti + cos_t;
        let wo = [
            m[0] * k - wi[0] * eta_ti,
            m[1] * k - wi[1] * eta_ti,
            m[2] * k - wi[2] * eta_ti,
        ];
        if wo[2] * mu >= 0.0 {
            return 0.0;
        }
        let wom = dot(wo, m);
        dv * (1.0 - f) * mitsuba_g1(dist, alpha, wo[2], wom)
    })
}

impl MitsubaRoughPlastic {
    /// Cosine-weighted BSDF.
    pub fn eval(&self, a: &Angles) -> [f64; 3] {
        if !(a.nl > 0.0 && a.nv > 0.0) {
            return [0.0; 3];
        }
        let d = mitsuba_d(self.tables.distribution, self.alpha, a);
        let g = mitsuba_g1(self.tables.distribution, self.alpha, a.nv, a.vh)
            * mitsuba_g1(self.tables.distribution, self.alpha, a.nl, a.vh);
        let f = fresnel_dielectric(a.vh, self.eta);
        let spec = f * d * g / (4.0 * a.nv);
        let t = self.tables.lerp(a.nv) * self.tables.lerp(a.nl);
        let inv_eta2 = 1.0 / (self.eta * self.eta);
        let mut out = [0.0; 3];
        for c in 0..3 {
            let diff = self.diffuse[c] / (1.0 - self.tables.internal_reflectance);
            out[c] = spec * self.specular[c] + diff * FRAC_1_PI * inv_eta2 * a.nl * t;
        }
        out
    }
}

// ---------------------------------------------------------------------------------------
// MaterialX standard_surface (genglsl)

/// MaterialX's `M_FLOAT_EPS`.
const MX_EPS: f64 = 1e-8;

/// MaterialX `standard_surface` inputs that the export sets (module docs: every other
/// input at its neutral value, `diffuse_roughness` 0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StandardSurface {
    /// `base` (diffuse weight).
    pub base: f64,
    /// `base_color`.
    pub base_color: [f64; 3],
    /// `specular` (the dielectric layer's weight).
    pub specular: f64,
    /// `specular_color` (tint of the layer's response, not of its albedo).
    pub specular_color: [f64; 3],
    /// `specular_roughness` (α = roughness²).
    pub specular_roughness: f64,
    /// `specular_IOR`.
    pub specular_ior: f64,
}

/// MaterialX's `mx_fresnel_dielectric`.
pub fn mx_fresnel_dielectric(cos_theta: f64, ior: f64) -> f64 {
    let c = cos_theta;
    let g2 = ior * ior + c * c - 1.0;
    if g2 < 0.0 {
        return 1.0;
    }
    let g = g2.sqrt();
    let a = (g - c) / (g + c);
    let b = ((g + c) * c - 1.0) / ((g - c) * c + 1.0);
    0.5 * a * a * (1.0 + b * b)
}

/// MaterialX's `mx_ggx_dir_albedo_analytic` for scalar F0 and F90.
pub fn mx_ggx_dir_albedo(nv: f64, alpha: f64, f0: f64, f90: f64) -> f64 {
    let (x, y) = (nv, alpha);
    let (x2, y2) = (x * x, y * y);
    let c = |k: [f64; 9]| {
        k[0] + k[1] * x
            + k[2] * y
            + k[3] * x * y
            + k[4] * x2
            + k[5] * y2
            + k[6] * x2 * y
            + k[7] * x * y2
            + k[8] * x2 * y2
    };
    let r0 = c([
        0.1003, -0.6303, 9.748, -2.038, 29.34, -8.245, -26.44, 19.99, -5.448,
    ]);
    let r1 = c([
        0.9345, -2.323, 2.229, -3.748, 1.424, -0.7684, 1.436, 0.2913, 0.6286,
    ]);
    let r2 = c([
        1.0, -1.765, 8.263, 11.53, 28.96, -7.507, -36.11, 15.86, 33.37,
    ]);
    let r3 = c([
        1.0, 0.2281, 15.94, -55.83, 13.08, 41.26, 54.9, 300.2, -285.1,
    ]);
    let ab_x = (r0 / r2).clamp(0.0, 1.0);
    let ab_y = (r1 / r3).clamp(0.0, 1.0);
    f0 * ab_x + f90 * ab_y
}

impl StandardSurface {
    /// The layer's F0 from `specular_IOR` (`mx_ior_to_f0`).
    pub fn f0(&self) -> f64 {
        let r = (self.specular_ior - 1.0) / (self.specular_ior + 1.0);
        r * r
    }

    /// Cosine-weighted BSDF as MaterialX's GLSL evaluates it for a light (module docs).
    pub fn eval(&self, a: &Angles) -> [f64; 3] {
        if !(a.nl > 0.0 && a.nv > 0.0) {
            return [0.0; 3];
        }
        let nv = a.nv.clamp(MX_EPS, 1.0);
        let nl = a.nl.clamp(MX_EPS, 1.0);
        let vh = a.vh.clamp(MX_EPS, 1.0);
        let alpha = (self.specular_roughness * self.specular_roughness).clamp(MX_EPS, 1.0);
        let (mut response, mut throughput) = ([0.0; 3], 1.0);
        if self.specular >= MX_EPS {
            let f0 = self.f0();
            let f = mx_fresnel_dielectric(vh, self.specular_ior);
            let a2 = alpha * alpha;
            let q = (1.0 - a.nh * a.nh).max(0.0) / a2 + a.nh * a.nh;
            let d = 1.0 / (PI * a2 * q * q);
            let ll = (a2 + (1.0 - a2) * nl * nl).sqrt();
            let lv = (a2 + (1.0 - a2) * nv * nv).sqrt();
            let g = 2.0 * nl * nv / (ll * nv + lv * nl);
            let fss = f0 + (1.0 - f0) / 21.0;
            let ess = mx_ggx_dir_albedo(nv, alpha, 1.0, 1.0);
            let comp = 1.0 + fss * (1.0 - ess) / ess;
            let dir_albedo = mx_ggx_dir_albedo(nv, alpha, f0, 1.0) * comp;
            throughput = 1.0 - dir_albedo * self.specular;
            for c in 0..3 {
                response[c] =
                    d * f * g * comp * self.specular_color[c].max(0.0) * self.specular / (4.0 * nv);
            }
        }
        let mut out = [0.0; 3];
        for c in 0..3 {
            let diffuse = if self.base >= MX_EPS {
                self.base_color[c].max(0.0) * self.base * nl * FRAC_1_PI
            } else {
                0.0
            };
            out[c] = response[c] + diffuse * throughput;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(theta_deg: f64, phi_deg: f64) -> [f64; 3] {
        let (t, p) = (theta_deg.to_radians(), phi_deg.to_radians());
        [t.sin() * p.cos(), t.sin() * p.sin(), t.cos()]
    }

    /// Direct formula evaluations in f64 agree to rounding.
    const EXACT: f64 = 1e-12;

    #[test]
    fn angles_of_a_mirror_pair() {
        let a = Angles::local(dir(30.0, 0.0), dir(30.0, 180.0)).unwrap();
        assert!((a.nh - 1.0).abs() < EXACT);
        assert!((a.vh - 30f64.to_radians().cos()).abs() < EXACT);
        assert!(Angles::local(dir(95.0, 0.0), dir(10.0, 0.0)).is_none());
    }

    #[test]
    fn gltf_at_normal_incidence_matches_the_spec_by_hand() {
        // l = v = n: D = 1/(πα²), V = 1/(4α... ) → V = 1/(2(1·1 + 1·1)) = 1/4, F = F0.
        let m = GltfMaterial {
            base_color: [0.5, 0.4, 0.3],
            roughness: 0.5,
            specular: 0.8,
            specular_color: [1.0, 2.0, 30.0],
        };
        let a = Angles::local([0.0, 0.0, 1.0], [0.0, 0.0, 1.0]).unwrap();
        let alpha: f64 = 0.25;
        let d = 1.0 / (PI * alpha * alpha);
        let f0 = [0.04 * 0.8, 0.08 * 0.8, 1.0 * 0.8];
        let out = m.eval(&a);
        for c in 0..3 {
            let want = f0[c] * 0.25 * d + (1.0 - 0.8) * m.base_color[c] / PI;
            assert!((out[c] - want).abs() < EXACT, "{c}: {} vs {want}", out[c]);
        }
    }

    #[test]
    fn mitsuba_blend_is_the_sum_for_any_weight() {
        let a = Angles::local(dir(40.0, 10.0), dir(25.0, 200.0)).unwrap();
        let sum = |m: &MitsubaMaterial| m.eval(&a);
        let rho_d = [0.3, 0.2, 0.1];
        let k_s = [0.05, 0.06, 0.07];
        let want: Vec<f64> = (0..3)
            .map(|c| rho_d[c] / PI * a.nl + k_s[c] * mitsuba_lobe(Distribution::Ggx, 0.2, &a))
            .collect();
        let m = MitsubaMaterial::from_sum(rho_d, k_s, Distribution::Ggx, 0.2, 1.0).unwrap();
        let got = sum(&m);
        for c in 0..3 {
            assert!((got[c] - want[c]).abs() < EXACT);
        }
        assert!(m.diffuse.iter().chain(&m.specular).all(|x| *x <= 1.0));
        // Too much energy for reflectances ≤ 1.
        assert!(
            MitsubaMaterial::from_sum([0.9; 3], [0.2; 3], Distribution::Ggx, 0.2, 1.0).is_none()
        );
    }

    /// Midpoint quadrature over the hemisphere: a few 1e-4 relative here.
    const QUADRATURE: f64 = 2e-3;

    /// ∫ f cos dω_l over the light hemisphere by the normal-space quadrature.
    fn albedo(eval: impl Fn(&Angles) -> f64, mu: f64) -> f64 {
        let v = [(1.0 - mu * mu).sqrt(), 0.0, mu];
        integrate_normals(|m| {
            let vm = dot(v, m);
            if vm <= 0.0 {
                return 0.0;
            }
            let l = [
                2.0 * vm * m[0] - v[0],
                2.0 * vm * m[1] - v[1],
                2.0 * vm * m[2] - v[2],
            ];
            match Angles::local(l, v) {
                Some(a) => eval(&a) * 4.0 * vm,
                None => 0.0,
            }
        })
    }

    #[test]
    fn mitsuba_ggx_lobe_with_unit_fresnel_conserves_energy_at_normal_view() {
        // A GGX conductor with F = 1 reflects ∫ D G1 G1 /(4 μ) ≤ 1, close to 1 for low α
        // at normal view (single scattering loses a little to masking).
        let e = albedo(|a| mitsuba_lobe(Distribution::Ggx, 0.1, a), 1.0);
        assert!(e > 0.97 && e <= 1.0 + QUADRATURE, "{e}");
        let e = albedo(|a| mitsuba_lobe(Distribution::Beckmann, 0.1, a), 1.0);
        assert!(e > 0.97 && e <= 1.0 + QUADRATURE, "{e}");
        // A Lambertian of albedo 1.
        let m = MitsubaMaterial::from_sum([1.0; 3], [0.0; 3], Distribution::Ggx, 0.1, 1.0).unwrap();
        let e = albedo(|a| m.eval(a)[0], 0.6);
        assert!((e - 1.0).abs() < QUADRATURE, "{e}");
    }

    #[test]
    fn standard_surface_dir_albedo_fit_tracks_the_integral() {
        // MaterialX's analytic E(μ, α) against the quadrature of its own G2 lobe with F = 1:
        // the fit is MaterialX's approximation; this bounds its size where we use it.
        for &(mu, alpha) in &[(0.9, 0.05), (0.5, 0.1), (0.3, 0.3)] {
            let s = StandardSurface {
                base: 0.0,
                base_color: [0.0; 3],
                specular: 1.0,
                specular_color: [1.0; 3],
                specular_roughness: f64::sqrt(alpha),
                specular_ior: 1e9,
            };
            // ior → ∞: F → 1 everywhere, comp uses Fss ≈ 1; divide it out.
            let ess = mx_ggx_dir_albedo(mu, alpha, 1.0, 1.0);
            let fss = 1.0;
            let comp = 1.0 + fss * (1.0 - ess) / ess;
            let e = albedo(|a| s.eval(a)[0], mu) / comp;
            assert!((e - ess).abs() < 0.02, "μ {mu} α {alpha}: {e} vs fit {ess}");
        }
    }

    #[test]
    fn fresnel_forms_agree() {
        for &c in &[1.0, 0.8, 0.4, 0.1] {
            let a = fresnel_dielectric(c, 1.5);
            let b = mx_fresnel_dielectric(c, 1.5);
            assert!((a - b).abs() < 1e-12, "{c}: {a} {b}");
        }
        assert!((fresnel_dielectric(1.0, 1.5) - 0.04).abs() < 1e-12);
    }
}
