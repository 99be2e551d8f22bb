//! Fitting the export targets' parameters to Ward lobes (issue 10, item 1).
//!
//! **What is minimised.** For one Ward material `W` and a target model `T(x)`, the residuals
//! are `r = √w_p · (T(x)_c − W_c)` over a fixed direction set, per pair `p` and RGB channel
//! `c`, with both BRDFs cosine-weighted (`f · cos θ_l`: what a light produces). The reported
//! error is the relative RMSE `sqrt(Σ r² / Σ w_p W_c²)`.
//!
//! **The direction set** ([`DirectionSet::standard`]; fixed, deterministic): the pixels of
//! images of a sphere lit from the camera's side. No microfacet lobe follows Ward's across
//! light–camera angles (Ward's cosine-weighted peak is `ρs/(4πβ²)` at the mirror
//! configuration for every view, a microfacet peak grows as `1/cos θ_v`), so a fit can be
//! right for some range of lightings only, and the range sets what a render shows. The set
//! is the range the material was captured in and most renders use — lights in the
//! hemisphere on the camera's side of the object — measured as a render measures it:
//! - the camera far away along +z, `v = (0, 0, 1)`; [`FRONT_LIGHTS`] = 16 distant lights at
//!   angles ψ_j from the camera, `cos ψ_j = 1 − (j + ½)/16` (ψ from 10° to 88°: uniform over
//!   the camera's side of the sphere of light directions), each of weight `2π/16`;
//! - per light, [`NORMALS`] = 256 surface normals on a Fibonacci spiral about the half
//!   vector `h_j` of light and camera (where the highlight is): `s_i = (i + ½)/256`, polar
//!   angle from `h_j` `θ_i = π/2 · s_i²` (dense at the highlight), azimuth
//!   `φ_i = i · π(3 − √5)`, cell solid angle `(2π/256) · sin θ_i · π s_i`, times the
//!   normal's projected area `cos θ_v` (the pixels it covers in the image);
//! - pairs whose light or view is below the surface (`≤ 10⁻⁶`) are dropped
//!   ([`DirectionSet::standard`] keeps 3 631 of the 4 096).
//!
//! So the sums are quadratures of `∫_ψ ∫_image (f·cos θ_l)² dA dω_ψ` over front-lit sphere
//! images: the relative RMSE of an image of a sphere, pooled over the lightings.
//! [`DirectionSet::hemisphere`] is the other measure the reports quote: views weighted by
//! `cos θ_v` over the hemisphere and, for each, lights *anywhere* above the surface, so it
//! includes back- and rim-lit configurations that the standard set leaves out (and where
//! the fits do worse: docs/export.md has the figures for both, and renders at four
//! lightings).
//!
//! **Fitting**: [`spherefit::lm::minimize`] (the core's Levenberg–Marquardt) from a
//! rule-of-thumb start (α = β, F0 = ρs, ...), with box bounds by projection; gradients by
//! central differences (step 10⁻⁶ relative), so every model is fitted by the same code.
//!
//! **glTF mixtures** ([`GltfTable`]): glTF has no per-texel blend, so every texel's
//! mixture `Σ γ_m W_m` is baked into one glTF material. Per-texel fits would be slow, so the
//! mixture is split into its ratio `γ/Σγ` (a point of the (K−1)-simplex) and its scale
//! `S = Σγ`: a table holds fits at the lattice points `k/n` of the simplex (n = 32, 12, 8
//! for K = 2, 3, 4), interpolated linearly over the Kuhn triangulation, and `S` is folded
//! in by scaling `baseColor` and `specular` (which scales F0 and F90 together): exact for
//! the specular term and for the diffuse term up to the factor `(1 − S·max F)/(1 − max F)`
//! (a few 10⁻³ for `|S − 1| ≤ 0.1`, since max F ≈ 0.05 away from grazing).
//! [`GltfTable::table_error`] measures the table against direct fits.

use std::sync::OnceLock;

use spherefit::lm::{self, LmOptions, Residuals, Termination};
use spherefit::ward::Ward;

use super::model::{
    self, Angles, Distribution, GltfMaterial, MitsubaPrincipled, MitsubaRoughPlastic,
    RoughPlasticTables, StandardSurface,
};

/// Lights (angles from the camera) in the standard direction set.
pub const FRONT_LIGHTS: usize = 16;
/// Normals per light in the standard direction set.
pub const NORMALS: usize = 256;
/// Views in [`DirectionSet::hemisphere`].
pub const VIEW_COUNT: usize = 16;
/// Half vectors per view in [`DirectionSet::hemisphere`].
pub const HALF_COUNT: usize = 256;

/// One (light, view) pair with its quadrature weight.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    /// Unit light direction (surface frame, n = +z).
    pub light: [f64; 3],
    /// Unit view direction.
    pub view: [f64; 3],
    /// The dot products.
    pub angles: Angles,
    /// Quadrature weight (sr²).
    pub weight: f64,
}

/// A fixed set of (light, view) pairs the conversions are fitted or measured over (module
/// docs).
#[derive(Debug, Clone, PartialEq)]
pub struct DirectionSet {
    pairs: Vec<Pair>,
}

impl DirectionSet {
    /// The set the fits minimise over (module docs: front-lit sphere images), built once.
    pub fn standard() -> &'static DirectionSet {
        static SET: OnceLock<DirectionSet> = OnceLock::new();
        SET.get_or_init(|| DirectionSet::front_lit(FRONT_LIGHTS, NORMALS))
    }

    /// Views over the hemisphere with lights anywhere above the surface (module docs),
    /// built once.
    pub fn hemisphere() -> &'static DirectionSet {
        static SET: OnceLock<DirectionSet> = OnceLock::new();
        SET.get_or_init(|| DirectionSet::all_lights(VIEW_COUNT, HALF_COUNT))
    }

    /// The standard set's construction at other sizes (the tests' convergence checks).
    pub fn front_lit(lights: usize, normals: usize) -> DirectionSet {
        use std::f64::consts::PI;
        let golden = PI * (3.0 - 5f64.sqrt());
        let mut pairs = Vec::with_capacity(lights * normals);
        let v0 = [0.0, 0.0, 1.0];
        let wl = 2.0 * PI / lights as f64;
        for j in 0..lights {
            let cp = 1.0 - (j as f64 + 0.5) / lights as f64;
            let l0 = [(1.0 - cp * cp).sqrt(), 0.0, cp];
            let h0 = unit3([l0[0], l0[1], l0[2] + 1.0]);
            let (t0, b0) = frame_of(h0);
            for i in 0..normals {
                let s = (i as f64 + 0.5) / normals as f64;
                let theta = 0.5 * PI * s * s;
                let phi = i as f64 * golden;
                let (st, ct) = theta.sin_cos();
                let n = unit3(
                    [0, 1, 2].map(|k| st * phi.cos() * t0[k] + st * phi.sin() * b0[k] + ct * h0[k]),
                );
                let (nv, nl) = (dot3(n, v0), dot3(n, l0));
                if nv <= 1e-6 || nl <= 1e-6 {
                    continue;
                }
                let (t, b) = frame_of(n);
                let local = |d: [f64; 3]| [dot3(d, t), dot3(d, b), dot3(d, n)];
                let (l, v) = (local(l0), local(v0));
                let Some(angles) = Angles::local(l, v) else {
                    continue;
                };
                let cell = 2.0 * PI / normals as f64 * st * PI * s;
                pairs.push(Pair {
                    light: l,
                    view: v,
                    angles,
                    weight: wl * cell * nv,
                });
            }
        }
        DirectionSet { pairs }
    }

    /// [`DirectionSet::hemisphere`]'s construction: `views` views `v_j = (sin θ_j, 0,
    /// cos θ_j)` with `cos² θ_j = (j + ½)/views` (uniform in projected solid angle, weight
    /// π/views each), and per view `halves` half vectors on the same spiral as the standard
    /// set's normals (about the normal), the light their mirror of the view `l = 2(v·h)h − v`
    /// with weight `cell · 4 (v·h)` (dω_l = 4 (v·h) dω_h); lights below the surface dropped.
    pub fn all_lights(views: usize, halves: usize) -> DirectionSet {
        use std::f64::consts::PI;
        let golden = PI * (3.0 - 5f64.sqrt());
        let mut pairs = Vec::with_capacity(views * halves);
        for j in 0..views {
            let mu = ((j as f64 + 0.5) / views as f64).sqrt();
            let v = [(1.0 - mu * mu).sqrt(), 0.0, mu];
            let wv = PI / views as f64;
            for i in 0..halves {
                let s = (i as f64 + 0.5) / halves as f64;
                let theta = 0.5 * PI * s * s;
                let phi = i as f64 * golden;
                let (st, ct) = theta.sin_cos();
                let h = [st * phi.cos(), st * phi.sin(), ct];
                let vh = dot3(v, h);
                if vh <= 0.0 {
                    continue;
                }
                let l = [0, 1, 2].map(|k| 2.0 * vh * h[k] - v[k]);
                if l[2] <= 1e-6 {
                    continue;
                }
                let Some(angles) = Angles::local(l, v) else {
                    continue;
                };
                let wh = 2.0 * PI / halves as f64 * st * PI * s;
                pairs.push(Pair {
                    light: l,
                    view: v,
                    angles,
                    weight: wv * wh * 4.0 * vh,
                });
            }
        }
        DirectionSet { pairs }
    }

    /// The pairs.
    pub fn pairs(&self) -> &[Pair] {
        &self.pairs
    }

    /// `sqrt(Σ w (a − b)² / Σ w b²)` over the set and channels, for cosine-weighted BRDFs
    /// `a` (the converted model) and `b` (the reference).
    pub fn relative_rmse(
        &self,
        a: impl Fn(&Angles) -> [f64; 3],
        b: impl Fn(&Angles) -> [f64; 3],
    ) -> f64 {
        let (mut num, mut den) = (0.0, 0.0);
        for p in &self.pairs {
            let (x, y) = (a(&p.angles), b(&p.angles));
            for c in 0..3 {
                num += p.weight * (x[c] - y[c]) * (x[c] - y[c]);
                den += p.weight * y[c] * y[c];
            }
        }
        (num / den).sqrt()
    }
}

fn dot3(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn unit3(a: [f64; 3]) -> [f64; 3] {
    let n = dot3(a, a).sqrt();
    a.map(|x| x / n)
}

/// Two unit vectors completing `n` to an orthonormal frame.
fn frame_of(n: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let a = if n[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let t = unit3(super::cross(a, n));
    (t, super::cross(n, t))
}

/// A target model with a parameter vector, box bounds and a start from a Ward material.
trait Model {
    /// Parameter count.
    const N: usize;
    /// Cosine-weighted BRDF at parameters `x`.
    fn eval(&self, x: &[f64], a: &Angles) -> [f64; 3];
    /// Lower and upper bounds.
    fn bounds(&self) -> (Vec<f64>, Vec<f64>);
    /// Extra projection after the box (coupled constraints).
    fn project(&self, _x: &mut [f64]) {}
}

/// The least-squares problem of one fit.
struct Problem<'a, M: Model> {
    model: &'a M,
    set: &'a DirectionSet,
    /// The reference per pair, already scaled by √w / norm.
    reference: Vec<[f64; 3]>,
    /// √w / norm per pair.
    scale: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

impl<'a, M: Model> Problem<'a, M> {
    fn new(model: &'a M, set: &'a DirectionSet, target: impl Fn(&Angles) -> [f64; 3]) -> Self {
        let raw: Vec<[f64; 3]> = set.pairs.iter().map(|p| target(&p.angles)).collect();
        let norm2: f64 = set
            .pairs
            .iter()
            .zip(&raw)
            .map(|(p, y)| p.weight * (y[0] * y[0] + y[1] * y[1] + y[2] * y[2]))
            .sum();
        let norm = norm2.sqrt().max(1e-300);
        let scale: Vec<f64> = set.pairs.iter().map(|p| p.weight.sqrt() / norm).collect();
        let reference = raw
            .iter()
            .zip(&scale)
            .map(|(y, s)| y.map(|c| c * s))
            .collect();
        let (lo, hi) = model.bounds();
        Problem {
            model,
            set,
            reference,
            scale,
            lo,
            hi,
        }
    }
}

impl<M: Model> Residuals for Problem<'_, M> {
    fn params(&self) -> usize {
        M::N
    }

    fn for_each(&self, x: &[f64], row: &mut dyn FnMut(f64, &[f64])) {
        let n = M::N;
        // Central differences; steps stay inside the bounds by shifting the stencil.
        let mut steps = vec![0.0; n];
        let mut plus = vec![x.to_vec(); n];
        let mut minus = vec![x.to_vec(); n];
        for j in 0..n {
            let h = 1e-6 * x[j].abs().max(1e-3);
            let (mut up, mut dn) = (x[j] + h, x[j] - h);
            if up > self.hi[j] {
                up = x[j];
            }
            if dn < self.lo[j] {
                dn = x[j];
            }
            plus[j][j] = up;
            minus[j][j] = dn;
            steps[j] = up - dn;
        }
        let mut grads = vec![[0.0; 3]; n];
        let mut g = vec![0.0; n];
        for (k, p) in self.set.pairs.iter().enumerate() {
            let s = self.scale[k];
            let f = self.model.eval(x, &p.angles);
            for j in 0..n {
                if steps[j] == 0.0 {
                    grads[j] = [0.0; 3];
                    continue;
                }
                let a = self.model.eval(&plus[j], &p.angles);
                let b = self.model.eval(&minus[j], &p.angles);
                grads[j] = [0, 1, 2].map(|c| (a[c] - b[c]) / steps[j] * s);
            }
            for c in 0..3 {
                for j in 0..n {
                    g[j] = grads[j][c];
                }
                row(f[c] * s - self.reference[k][c], &g);
            }
        }
    }

    fn project(&self, x: &mut [f64]) {
        for j in 0..M::N {
            x[j] = x[j].clamp(self.lo[j], self.hi[j]);
        }
        self.model.project(x);
    }

    fn cost(&self, x: &[f64]) -> f64 {
        let mut sum = 0.0;
        for (k, p) in self.set.pairs.iter().enumerate() {
            let f = self.model.eval(x, &p.angles);
            for c in 0..3 {
                let r = f[c] * self.scale[k] - self.reference[k][c];
                sum += r * r;
            }
        }
        sum
    }
}

/// The solver settings of every conversion fit.
fn lm_options() -> LmOptions {
    LmOptions {
        max_iterations: 300,
        ftol: 1e-12,
        xtol: 1e-10,
        gtol: 1e-10,
        initial_lambda: 1e-3,
    }
}

/// A fitted conversion of one material.
#[derive(Debug, Clone, PartialEq)]
pub struct Fit<T> {
    /// The fitted target parameters.
    pub params: T,
    /// Relative RMSE of the cosine-weighted BRDFs over the direction set (module docs).
    pub relative_rmse: f64,
    /// LM steps taken.
    pub iterations: u32,
    /// Why LM stopped.
    pub termination: Termination,
}

fn run<M: Model>(
    model: &M,
    target: impl Fn(&Angles) -> [f64; 3],
    start: &[f64],
) -> (Vec<f64>, f64, u32, Termination) {
    run_over(DirectionSet::standard(), model, target, start)
}

fn run_over<M: Model>(
    set: &DirectionSet,
    model: &M,
    target: impl Fn(&Angles) -> [f64; 3],
    start: &[f64],
) -> (Vec<f64>, f64, u32, Termination) {
    let problem = Problem::new(model, set, target);
    let report = lm::minimize(&problem, start, &lm_options());
    let rel = report.cost.sqrt();
    (report.x, rel, report.iterations, report.termination)
}

fn max3(a: [f64; 3]) -> f64 {
    a[0].max(a[1]).max(a[2])
}

// ---------------------------------------------------------------------------------------
// glTF

/// Fit parameters: base colour (3), roughness, specular (= F90), and q (3) = F0/F90 =
/// min(0.04·specularColor, 1) — a plain box: every parameter in [0, 1].
struct GltfModel;

/// Lower bound on glTF roughness (α ≥ 10⁻³: the spec asks implementations to avoid α = 0).
pub const GLTF_MIN_ROUGHNESS: f64 = 0.0316;

impl GltfModel {
    fn material(x: &[f64]) -> GltfMaterial {
        GltfMaterial {
            base_color: [x[0], x[1], x[2]],
            roughness: x[3],
            specular: x[4],
            specular_color: [x[5], x[6], x[7]].map(|q| q / model::GLTF_DIELECTRIC_F0),
        }
    }
}

impl Model for GltfModel {
    const N: usize = 8;
    fn eval(&self, x: &[f64], a: &Angles) -> [f64; 3] {
        GltfModel::material(x).eval(a)
    }
    fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        (
            vec![0.0, 0.0, 0.0, GLTF_MIN_ROUGHNESS, 0.0, 0.0, 0.0, 0.0],
            vec![1.0; 8],
        )
    }
}

fn gltf_start(w: &Ward) -> Vec<f64> {
    let f0 = w.rho_s.map(|r| r.clamp(0.0, 1.0));
    let s = max3(f0).clamp(0.04, 1.0);
    let bc = w.rho_d.map(|r| (r / (1.0 - max3(f0))).clamp(0.0, 1.0));
    vec![
        bc[0],
        bc[1],
        bc[2],
        w.beta.sqrt().clamp(GLTF_MIN_ROUGHNESS, 1.0),
        s,
        (f0[0] / s).min(1.0),
        (f0[1] / s).min(1.0),
        (f0[2] / s).min(1.0),
    ]
}

/// Fits a glTF metallic-roughness + `KHR_materials_specular` material to `w`.
pub fn fit_gltf(w: &Ward) -> Fit<GltfMaterial> {
    fit_gltf_to(|a| model::ward(w, a), &gltf_start(w))
}

fn fit_gltf_to(target: impl Fn(&Angles) -> [f64; 3], start: &[f64]) -> Fit<GltfMaterial> {
    let (x, rel, iterations, termination) = run(&GltfModel, target, start);
    Fit {
        params: GltfModel::material(&x),
        relative_rmse: rel,
        iterations,
        termination,
    }
}

/// The fit parameters of a material (q = min(0.04·specularColor, 1)).
fn gltf_params(m: &GltfMaterial) -> Vec<f64> {
    let q = m
        .specular_color
        .map(|c| (model::GLTF_DIELECTRIC_F0 * c).min(1.0));
    vec![
        m.base_color[0],
        m.base_color[1],
        m.base_color[2],
        m.roughness,
        m.specular,
        q[0],
        q[1],
        q[2],
    ]
}

// ---------------------------------------------------------------------------------------
// Mitsuba

/// Fit parameters: ρd' (3), k_s (3), α, for a fixed distribution.
struct MitsubaModel(Distribution);

/// Lower bound on Mitsuba's α in the fit.
pub const MITSUBA_MIN_ALPHA: f64 = 1e-3;

impl Model for MitsubaModel {
    const N: usize = 7;
    fn eval(&self, x: &[f64], a: &Angles) -> [f64; 3] {
        let lobe = model::mitsuba_lobe(self.0, x[6], a);
        [0, 1, 2].map(|c| x[c] * std::f64::consts::FRAC_1_PI * a.nl + x[3 + c] * lobe)
    }
    fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        (
            vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, MITSUBA_MIN_ALPHA],
            vec![1.0; 7],
        )
    }
}

/// A material converted to Mitsuba's diffuse + F = 1 conductor sum (before the blend
/// weights and the texture's global factor are chosen, `MitsubaMaterial::from_sum`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MitsubaSum {
    /// Diffuse albedo ρd'.
    pub rho_d: [f64; 3],
    /// The conductor's scale k_s.
    pub k_s: [f64; 3],
    /// The conductor's distribution.
    pub distribution: Distribution,
    /// The conductor's α.
    pub alpha: f64,
}

impl MitsubaSum {
    /// Cosine-weighted BSDF (`ρd'/π cos θ_l + k_s·D·G/(4 cos θ_v)`).
    pub fn eval(&self, a: &Angles) -> [f64; 3] {
        MitsubaModel(self.distribution).eval(
            &[
                self.rho_d[0],
                self.rho_d[1],
                self.rho_d[2],
                self.k_s[0],
                self.k_s[1],
                self.k_s[2],
                self.alpha,
            ],
            a,
        )
    }
}

/// Fits Mitsuba's diffuse + conductor sum with `distribution` to `w`.
pub fn fit_mitsuba_with(w: &Ward, distribution: Distribution) -> Fit<MitsubaSum> {
    fit_mitsuba_with_over(DirectionSet::standard(), w, distribution)
}

/// [`fit_mitsuba_with`] over another direction set (the comparison of the sets, tests and
/// docs/export.md).
pub fn fit_mitsuba_with_over(
    set: &DirectionSet,
    w: &Ward,
    distribution: Distribution,
) -> Fit<MitsubaSum> {
    let start = vec![
        w.rho_d[0],
        w.rho_d[1],
        w.rho_d[2],
        w.rho_s[0],
        w.rho_s[1],
        w.rho_s[2],
        w.beta.max(MITSUBA_MIN_ALPHA),
    ];
    let (x, rel, iterations, termination) = run_over(
        set,
        &MitsubaModel(distribution),
        |a| model::ward(w, a),
        &start,
    );
    Fit {
        params: MitsubaSum {
            rho_d: [x[0], x[1], x[2]],
            k_s: [x[3], x[4], x[5]],
            distribution,
            alpha: x[6],
        },
        relative_rmse: rel,
        iterations,
        termination,
    }
}

/// Fits both distributions and keeps the better (smaller relative RMSE).
pub fn fit_mitsuba(w: &Ward) -> Fit<MitsubaSum> {
    fit_mitsuba_over(DirectionSet::standard(), w)
}

/// [`fit_mitsuba`] over another direction set.
pub fn fit_mitsuba_over(set: &DirectionSet, w: &Ward) -> Fit<MitsubaSum> {
    let ggx = fit_mitsuba_with_over(set, w, Distribution::Ggx);
    let beckmann = fit_mitsuba_with_over(set, w, Distribution::Beckmann);
    if beckmann.relative_rmse < ggx.relative_rmse {
        beckmann
    } else {
        ggx
    }
}

/// principled: base colour (3), roughness, specular.
struct PrincipledModel;

impl Model for PrincipledModel {
    const N: usize = 5;
    fn eval(&self, x: &[f64], a: &Angles) -> [f64; 3] {
        MitsubaPrincipled {
            base_color: [x[0], x[1], x[2]],
            roughness: x[3],
            specular: x[4],
        }
        .eval(a)
    }
    fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![0.0, 0.0, 0.0, 0.01, 0.0], vec![1.0; 5])
    }
}

/// Fits Mitsuba's `principled` (the comparison candidate) to `w`.
pub fn fit_mitsuba_principled(w: &Ward) -> Fit<MitsubaPrincipled> {
    let start = vec![
        w.rho_d[0],
        w.rho_d[1],
        w.rho_d[2],
        w.beta.sqrt(),
        (max3(w.rho_s) / 0.08).clamp(0.0, 1.0),
    ];
    let (x, rel, iterations, termination) = run(&PrincipledModel, |a| model::ward(w, a), &start);
    Fit {
        params: MitsubaPrincipled {
            base_color: [x[0], x[1], x[2]],
            roughness: x[3],
            specular: x[4],
        },
        relative_rmse: rel,
        iterations,
        termination,
    }
}

/// roughplastic at a fixed (distribution, α, η): diffuse (3), specular (3). α and η enter
/// the tabulated integrals, so they are searched on a grid outside LM.
struct RoughPlasticModel {
    template: MitsubaRoughPlastic,
}

impl Model for RoughPlasticModel {
    const N: usize = 6;
    fn eval(&self, x: &[f64], a: &Angles) -> [f64; 3] {
        let mut m = self.template.clone();
        m.diffuse = [x[0], x[1], x[2]];
        m.specular = [x[3], x[4], x[5]];
        m.eval(a)
    }
    fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        (vec![0.0; 6], vec![1.0; 6])
    }
}

/// Fits Mitsuba's `roughplastic` (GGX; the comparison candidate) to `w`: LM on the
/// reflectances at each (α, η) of a small grid around (β, the η whose F0 is max ρs), the
/// best kept.
pub fn fit_mitsuba_roughplastic(w: &Ward) -> Fit<MitsubaRoughPlastic> {
    let f0 = max3(w.rho_s).clamp(0.02, 0.5);
    let eta0 = (1.0 + f0.sqrt()) / (1.0 - f0.sqrt());
    let mut best: Option<Fit<MitsubaRoughPlastic>> = None;
    for da in [0.8, 1.0, 1.25] {
        for de in [0.9, 1.0, 1.1] {
            let alpha = (w.beta * da).max(MITSUBA_MIN_ALPHA);
            let eta = 1.0 + (eta0 - 1.0) * de;
            let template = MitsubaRoughPlastic {
                diffuse: w.rho_d,
                specular: [1.0; 3],
                alpha,
                eta,
                tables: RoughPlasticTables::new(Distribution::Ggx, alpha, eta),
            };
            let model = RoughPlasticModel { template };
            let start = vec![w.rho_d[0], w.rho_d[1], w.rho_d[2], 1.0, 1.0, 1.0];
            let (x, rel, iterations, termination) = run(&model, |a| model::ward(w, a), &start);
            if best.as_ref().is_none_or(|b| rel < b.relative_rmse) {
                let mut params = model.template.clone();
                params.diffuse = [x[0], x[1], x[2]];
                params.specular = [x[3], x[4], x[5]];
                best = Some(Fit {
                    params,
                    relative_rmse: rel,
                    iterations,
                    termination,
                });
            }
        }
    }
    best.expect("the grid is not empty")
}

// ---------------------------------------------------------------------------------------
// MaterialX

/// standard_surface: base_color (3, with base = 1), specular, specular_color (3),
/// specular_roughness, specular_IOR.
struct StandardSurfaceModel;

impl StandardSurfaceModel {
    fn surface(x: &[f64]) -> StandardSurface {
        StandardSurface {
            base: 1.0,
            base_color: [x[0], x[1], x[2]],
            specular: x[3],
            specular_color: [x[4], x[5], x[6]],
            specular_roughness: x[7],
            specular_ior: x[8],
        }
    }
}

impl Model for StandardSurfaceModel {
    const N: usize = 9;
    fn eval(&self, x: &[f64], a: &Angles) -> [f64; 3] {
        StandardSurfaceModel::surface(x).eval(a)
    }
    fn bounds(&self) -> (Vec<f64>, Vec<f64>) {
        (
            vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0316, 1.05],
            vec![
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                1.0,
                STANDARD_SURFACE_MAX_IOR,
            ],
        )
    }
}

/// The largest `specular_IOR` the fit may use (F0 = 0.67; the input's soft range ends at 3,
/// its hard range is unbounded above).
pub const STANDARD_SURFACE_MAX_IOR: f64 = 10.0;

/// Fits a MaterialX `standard_surface` to `w` (base = 1; module docs of `model`).
pub fn fit_standard_surface(w: &Ward) -> Fit<StandardSurface> {
    let f0 = max3(w.rho_s).clamp(0.005, 0.24);
    let ior = (1.0 + f0.sqrt()) / (1.0 - f0.sqrt());
    let tint = w.rho_s.map(|r| (r / f0).clamp(0.0, 1.0));
    let start = vec![
        w.rho_d[0],
        w.rho_d[1],
        w.rho_d[2],
        1.0,
        tint[0],
        tint[1],
        tint[2],
        w.beta.sqrt().max(0.0316),
        ior.clamp(1.05, STANDARD_SURFACE_MAX_IOR),
    ];
    let (x, rel, iterations, termination) =
        run(&StandardSurfaceModel, |a| model::ward(w, a), &start);
    Fit {
        params: StandardSurfaceModel::surface(&x),
        relative_rmse: rel,
        iterations,
        termination,
    }
}

// ---------------------------------------------------------------------------------------
// glTF mixtures

/// Lattice resolution of [`GltfTable`] per material count (1..=4).
pub const GLTF_TABLE_RESOLUTION: [usize; 4] = [1, 32, 12, 8];

/// Fitted glTF materials on the lattice of mixture ratios (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct GltfTable {
    materials: Vec<Ward>,
    n: usize,
    /// Node parameters by lattice index (see `node_index`).
    nodes: Vec<GltfMaterial>,
    /// The worst node fit's relative RMSE.
    worst_node_rmse: f64,
}

/// What [`GltfTable::bake`] made of one texel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BakedTexel {
    /// The glTF parameters (the table's interpolation with Σγ folded in).
    pub material: GltfMaterial,
    /// A parameter had to be clamped to its range (`baseColor` or `specular` above 1).
    pub clamped: bool,
}

/// Accuracy of a [`GltfTable`] against direct per-mixture fits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableError {
    /// Mixtures compared.
    pub samples: usize,
    /// Largest relative RMSE of the baked texel against the Ward mixture.
    pub table_max: f64,
    /// Mean of the same.
    pub table_mean: f64,
    /// Largest relative RMSE of the direct fit against the Ward mixture.
    pub direct_max: f64,
    /// Mean of the same.
    pub direct_mean: f64,
}

impl GltfTable {
    /// Fits the table for `materials` (1 to 4), continuing each node's fit from its
    /// lattice predecessor's result so neighbouring nodes land in the same basin.
    pub fn build(materials: &[Ward]) -> GltfTable {
        let k = materials.len();
        assert!((1..=4).contains(&k), "1 to 4 materials");
        let n = GLTF_TABLE_RESOLUTION[k - 1];
        let points = lattice(k, n);
        let mut nodes: Vec<GltfMaterial> = Vec::with_capacity(points.len());
        let mut worst = 0.0f64;
        for (idx, p) in points.iter().enumerate() {
            let ratio: Vec<f64> = p.iter().map(|&c| c as f64 / n as f64).collect();
            let mix = mixture(materials, &ratio);
            // Warm start: the previous lattice point differs by one step along one edge.
            let start = if idx == 0 {
                let wsum = mix_ward_start(materials, &ratio);
                gltf_start(&wsum)
            } else {
                gltf_params(&nodes[predecessor(&points, idx)])
            };
            let fit = fit_gltf_to(|a| mix_eval(&mix, a), &start);
            worst = worst.max(fit.relative_rmse);
            nodes.push(fit.params);
        }
        GltfTable {
            materials: materials.to_vec(),
            n,
            nodes,
            worst_node_rmse: worst,
        }
    }

    /// The lattice resolution.
    pub fn resolution(&self) -> usize {
        self.n
    }

    /// The worst node's fitted relative RMSE.
    pub fn worst_node_rmse(&self) -> f64 {
        self.worst_node_rmse
    }

    /// The materials the table was built for.
    pub fn materials(&self) -> &[Ward] {
        &self.materials
    }

    /// The glTF material for weights `gamma` (one per material, ≥ 0), or `None` when they
    /// are all 0.
    pub fn bake(&self, gamma: &[f64]) -> Option<BakedTexel> {
        let k = self.materials.len();
        let g: Vec<f64> = (0..k)
            .map(|m| gamma.get(m).copied().unwrap_or(0.0).max(0.0))
            .collect();
        let s: f64 = g.iter().sum();
        if !(s > 0.0) {
            return None;
        }
        let ratio: Vec<f64> = g.iter().map(|x| x / s).collect();
        let m = self.interpolate(&ratio);
        let mut clamped = false;
        let mut clamp1 = |x: f64| {
            if x > 1.0 {
                clamped = true;
            }
            x.min(1.0)
        };
        let base_color = m.base_color.map(|c| clamp1(c * s));
        let specular = clamp1(m.specular * s);
        Some(BakedTexel {
            material: GltfMaterial {
                base_color,
                roughness: m.roughness,
                specular,
                specular_color: m.specular_color,
            },
            clamped,
        })
    }

    /// Linear interpolation over the Kuhn simplex containing `ratio` (summing to 1).
    fn interpolate(&self, ratio: &[f64]) -> GltfMaterial {
        let k = ratio.len();
        if k == 1 {
            return self.nodes[0];
        }
        // Cumulative coordinates x_j = n·Σ_{i ≥ j} ratio_i, j = 1..k−1: n ≥ x_1 ≥ … ≥ 0.
        let n = self.n as f64;
        let mut x = vec![0.0; k - 1];
        let mut acc = 0.0;
        for j in (1..k).rev() {
            acc += ratio[j];
            x[j - 1] = (acc * n).clamp(0.0, n);
        }
        let base: Vec<usize> = x
            .iter()
            .map(|&v| (v.floor() as usize).min(self.n - 1))
            .collect();
        let frac: Vec<f64> = x
            .iter()
            .zip(&base)
            .map(|(&v, &b)| (v - b as f64).clamp(0.0, 1.0))
            .collect();
        let mut order: Vec<usize> = (0..k - 1).collect();
        order.sort_by(|&a, &b| frac[b].total_cmp(&frac[a]).then(a.cmp(&b)));
        // Vertices: base, then +e_order[0], +e_order[1], …; weights from sorted fractions.
        let mut vertex = base.clone();
        let mut acc_params = vec![0.0; 8];
        let mut add = |vertex: &[usize], w: f64| {
            if w == 0.0 {
                return;
            }
            let p = gltf_params(&self.nodes[self.node_index(vertex)]);
            for i in 0..8 {
                acc_params[i] += w * p[i];
            }
        };
        let mut prev = 1.0;
        for step in 0..k - 1 {
            let f = frac[order[step]];
            add(&vertex, prev - f);
            prev = f;
            vertex[order[step]] += 1;
        }
        add(&vertex, prev);
        GltfModel::material(&acc_params)
    }

    /// Index of the lattice node with cumulative coordinates `x` (monotone, ≤ n).
    fn node_index(&self, x: &[usize]) -> usize {
        let k = x.len() + 1;
        // Back to counts per material: c_0 = n − x_1, c_j = x_j − x_{j+1}, c_{k−1} = x_{k−1}.
        let mut counts = vec![0usize; k];
        counts[0] = self.n - x[0];
        for j in 1..k - 1 {
            counts[j] = x[j - 1] - x[j];
        }
        counts[k - 1] = x[k - 2];
        lattice_index(&counts, self.n)
    }

    /// Compares the table with direct per-mixture fits at `samples` deterministic
    /// mixtures (a xorshift stream over the simplex, Σγ in [0.8, 1.1]).
    pub fn table_error(&self, samples: usize) -> TableError {
        let k = self.materials.len();
        let mut rng = spherefit::rng::XorShift64::new(0x5eed_0010);
        let set = DirectionSet::standard();
        let (mut tmax, mut tsum, mut dmax, mut dsum) = (0.0f64, 0.0, 0.0f64, 0.0);
        for _ in 0..samples {
            // Uniform on the simplex: sorted uniforms' gaps.
            let mut u: Vec<f64> = (0..k - 1).map(|_| rng.next_f64()).collect();
            u.sort_by(f64::total_cmp);
            let mut ratio = Vec::with_capacity(k);
            let mut last = 0.0;
            for &x in &u {
                ratio.push(x - last);
                last = x;
            }
            ratio.push(1.0 - last);
            let s = 0.8 + 0.3 * rng.next_f64();
            let gamma: Vec<f64> = ratio.iter().map(|r| r * s).collect();
            let mix = mixture(&self.materials, &gamma);
            let baked = self.bake(&gamma).expect("Σγ > 0").material;
            let t = set.relative_rmse(|a| baked.eval(a), |a| mix_eval(&mix, a));
            let start = gltf_params(&baked);
            let direct = fit_gltf_to(|a| mix_eval(&mix, a), &start);
            tmax = tmax.max(t);
            tsum += t;
            dmax = dmax.max(direct.relative_rmse);
            dsum += direct.relative_rmse;
        }
        let n = samples.max(1) as f64;
        TableError {
            samples,
            table_max: tmax,
            table_mean: tsum / n,
            direct_max: dmax,
            direct_mean: dsum / n,
        }
    }
}

/// `Σ γ_m W_m` as a list of (γ, material).
fn mixture(materials: &[Ward], gamma: &[f64]) -> Vec<(f64, Ward)> {
    materials
        .iter()
        .zip(gamma)
        .filter(|(_, g)| **g > 0.0)
        .map(|(w, g)| (*g, *w))
        .collect()
}

fn mix_eval(mix: &[(f64, Ward)], a: &Angles) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (g, w) in mix {
        let f = model::ward(w, a);
        for c in 0..3 {
            out[c] += g * f[c];
        }
    }
    out
}

/// A Ward material whose start values describe the mixture (for the first node only).
fn mix_ward_start(materials: &[Ward], ratio: &[f64]) -> Ward {
    let mut w = Ward {
        rho_d: [0.0; 3],
        rho_s: [0.0; 3],
        beta: 0.0,
    };
    for (m, r) in materials.iter().zip(ratio) {
        for c in 0..3 {
            w.rho_d[c] += r * m.rho_d[c];
            w.rho_s[c] += r * m.rho_s[c];
        }
        w.beta += r * m.beta;
    }
    w
}

/// All count vectors of `k` non-negative integers summing to `n`, in lexicographic order of
/// the counts reversed (the last material's count varies slowest), so consecutive points
/// differ by moving one unit between two materials.
fn lattice(k: usize, n: usize) -> Vec<Vec<usize>> {
    let mut out = Vec::new();
    let mut cur = vec![0usize; k];
    fn rec(j: usize, left: usize, cur: &mut Vec<usize>, out: &mut Vec<Vec<usize>>) {
        if j == 0 {
            cur[0] = left;
            out.push(cur.clone());
            return;
        }
        for c in 0..=left {
            cur[j] = c;
            rec(j - 1, left - c, cur, out);
        }
    }
    rec(k - 1, n, &mut cur, &mut out);
    out
}

/// Position of `counts` in [`lattice`]'s order.
fn lattice_index(counts: &[usize], n: usize) -> usize {
    // Counts the points before `counts`: for j from k−1 down to 1, every smaller value of
    // counts[j] (with the same higher counts) contributes the number of compositions of the
    // rest into j parts.
    let k = counts.len();
    let mut idx = 0;
    let mut left = n;
    for j in (1..k).rev() {
        for c in 0..counts[j] {
            idx += compositions(left - c, j);
        }
        left -= counts[j];
    }
    idx
}

/// Number of ways to write `n` as an ordered sum of `parts` non-negative integers.
fn compositions(n: usize, parts: usize) -> usize {
    // C(n + parts − 1, parts − 1).
    let mut r = 1usize;
    for i in 1..parts {
        r = r * (n + i) / i;
    }
    r
}

/// The lattice point fitted just before point `idx` whose parameters are the best warm
/// start: the nearest earlier point (fewest unit moves).
fn predecessor(points: &[Vec<usize>], idx: usize) -> usize {
    let p = &points[idx];
    let mut best = idx - 1;
    let mut best_d = usize::MAX;
    for (j, q) in points[..idx].iter().enumerate().rev() {
        let d: usize = p.iter().zip(q).map(|(a, b)| a.abs_diff(*b)).sum();
        if d < best_d {
            best_d = d;
            best = j;
            if d <= 2 {
                break;
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// The quadrature's error on smooth integrands at the standard size.
    const QUADRATURE: f64 = 5e-3;
    /// The same where the integrand is cut at a terminator (cells straddle it).
    const QUADRATURE_TERMINATOR: f64 = 0.02;

    #[test]
    fn standard_set_measures_the_lit_part_of_sphere_images() {
        let set = DirectionSet::standard();
        assert_eq!(set.pairs().len(), 3631, "the documented pair count");
        // Per light at ψ the weights sum to the lit part of the unit sphere's image: half
        // the disc plus half an ellipse of semi-axes 1 and cos ψ, π(1 + cos ψ)/2; over the
        // lights (2π/16 each, cos ψ uniform in (0, 1)) that is 2π · π · 3/4.
        let all: f64 = set.pairs().iter().map(|p| p.weight).sum();
        let want = 2.0 * PI * PI * 0.75;
        assert!(
            (all / want - 1.0).abs() < QUADRATURE_TERMINATOR,
            "{all} vs {want}"
        );
        for p in set.pairs() {
            assert!(p.light[2] > 0.0 && p.view[2] > 0.0 && p.weight > 0.0);
            // The view is the camera's: the light is at ψ < 90° from it.
            assert!(dot3(p.light, p.view) > 0.0);
        }
        // A finer set gives the same fit error to 10⁻³ (the quadrature has converged where
        // it matters).
        let fine = DirectionSet::front_lit(32, 1024);
        let fit = fit_mitsuba(&LIGHT_WOOD);
        let e = |s: &DirectionSet| {
            s.relative_rmse(|a| fit.params.eval(a), |a| model::ward(&LIGHT_WOOD, a))
        };
        assert!((e(set) - e(&fine)).abs() < 1e-3, "{} {}", e(set), e(&fine));
    }

    #[test]
    fn hemisphere_set_integrates_a_lambertian_and_the_pair_measure() {
        let set = DirectionSet::hemisphere();
        assert_eq!(set.pairs().len(), 2825, "the documented pair count");
        // Σ w cos θ_l / π over lights = 1 per view, so over views = π (projected solid
        // angle of the hemisphere).
        let lambert: f64 = set
            .pairs()
            .iter()
            .map(|p| p.weight * p.angles.nl / PI)
            .sum();
        assert!((lambert / PI - 1.0).abs() < QUADRATURE, "{lambert}");
        // Σ w = π · 2π (every light of the hemisphere for every view).
        let all: f64 = set.pairs().iter().map(|p| p.weight).sum();
        assert!((all / (2.0 * PI * PI) - 1.0).abs() < 0.02, "{all}");
        for p in set.pairs() {
            assert!(p.light[2] > 0.0 && p.view[2] > 0.0 && p.weight > 0.0);
        }
    }

    #[test]
    fn lattice_indexing_round_trips() {
        for (k, n) in [(2, 32), (3, 12), (4, 8)] {
            let pts = lattice(k, n);
            assert_eq!(pts.len(), compositions(n, k));
            for (i, p) in pts.iter().enumerate() {
                assert_eq!(lattice_index(p, n), i);
                assert_eq!(p.iter().sum::<usize>(), n);
            }
        }
    }

    const LIGHT_WOOD: Ward = Ward {
        rho_d: [0.55, 0.38, 0.22],
        rho_s: [0.05; 3],
        beta: 0.22,
    };

    #[test]
    fn a_model_fits_itself_exactly() {
        // Fitting the Mitsuba sum to a Ward-shaped target made of a Mitsuba sum must return
        // it: the fit machinery (LM, bounds, finite differences) recovers known parameters.
        let truth = MitsubaSum {
            rho_d: [0.4, 0.3, 0.2],
            k_s: [0.08, 0.07, 0.06],
            distribution: Distribution::Ggx,
            alpha: 0.15,
        };
        let start = vec![0.5, 0.5, 0.5, 0.05, 0.05, 0.05, 0.25];
        let (x, rel, _, _) = run(&MitsubaModel(Distribution::Ggx), |a| truth.eval(a), &start);
        assert!(rel < 1e-6, "{rel}");
        assert!((x[6] - 0.15).abs() < 1e-5, "{x:?}");
    }

    #[test]
    fn fits_reduce_the_error_from_the_rule_of_thumb() {
        let w = LIGHT_WOOD;
        let set = DirectionSet::standard();
        let gltf = fit_gltf(&w);
        let naive = GltfModel::material(&gltf_start(&w));
        let naive_err = set.relative_rmse(|a| naive.eval(a), |a| model::ward(&w, a));
        assert!(
            gltf.relative_rmse < naive_err,
            "{} {naive_err}",
            gltf.relative_rmse
        );
        assert!(gltf.relative_rmse < 0.1, "{}", gltf.relative_rmse);
        // The reported error is the one the direction set measures.
        let again = set.relative_rmse(|a| gltf.params.eval(a), |a| model::ward(&w, a));
        assert!((again - gltf.relative_rmse).abs() < 1e-9);
        let mi = fit_mitsuba(&w);
        assert!(mi.relative_rmse < 0.1, "{}", mi.relative_rmse);
        let mx = fit_standard_surface(&w);
        assert!(mx.relative_rmse < 0.1, "{}", mx.relative_rmse);
    }

    #[test]
    fn table_interpolates_its_nodes_exactly_and_folds_the_scale() {
        let dark = Ward {
            rho_d: [0.24, 0.12, 0.05],
            rho_s: [0.09, 0.08, 0.07],
            beta: 0.14,
        };
        let table = GltfTable::build(&[LIGHT_WOOD, dark]);
        // At a node the interpolation is the node.
        let node = table.nodes[5];
        let t = table.interpolate(&[1.0 - 5.0 / 32.0, 5.0 / 32.0]);
        assert!((t.roughness - node.roughness).abs() < 1e-12);
        // Pure material 0 is its own fit (the first node is fitted from the rule of thumb).
        let pure = table.bake(&[1.0, 0.0]).unwrap().material;
        let direct = fit_gltf(&LIGHT_WOOD);
        assert!((pure.roughness - direct.params.roughness).abs() < 1e-3);
        // Σγ scales base colour and specular.
        let half = table.bake(&[0.5, 0.0]).unwrap().material;
        assert!((half.base_color[0] - 0.5 * pure.base_color[0]).abs() < 1e-12);
        assert!((half.specular - 0.5 * pure.specular).abs() < 1e-12);
        assert!(table.bake(&[0.0, 0.0]).is_none());
    }
}
