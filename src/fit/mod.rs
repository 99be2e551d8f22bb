//! The alternating fit of the paper's objective (1): K isotropic Ward BRDFs `α_m` and
//! per-pixel non-negative material weights `γ_{p,m}`,
//!
//! `Q(α, γ) = Σ_{l,p,c} (I_{l,p,c} − Σ_m γ_{p,m} f_c(n_p, L_l, v_p, α_m))²`,
//!
//! with the imaging model of [`crate::ward`]: `f_c = I_c · BRDF · cos θi / r²` for a point
//! light (`l = normalize(position − point)`, `r = |position − point|`) and
//! `f_c = E_c · BRDF · cos θi` for a directional light ([`LightSource::at`]).
//!
//! What it does, per update ([`Fitter::add_light`], [`Fitter::refit`]):
//! - **Samples.** A (point, light) sample enters Q only if the caller marked it valid (not
//!   clipped, not missing), its observation is finite, and it is lit: `n·l >`
//!   [`LIT_COS_MIN`] (attached shadows and grazing light are excluded) and `n·v > 0`.
//! - **Initialisation** (`init.rs`; paper section 3), from scratch while at most
//!   [`FitConfig::reinit_lights`] lights are known, else warm-started from the previous
//!   estimate: per pixel, samples near the mirror direction (half-vector angle below
//!   [`FitConfig::specular_exclusion_deg`]) are dropped and the per-channel median of
//!   `I / (E cos θi / π)` over the rest is the pixel's diffuse colour; its HSV without V,
//!   as `(cos 2πH, sin 2πH, S)`, is clustered by k-means into K groups; each group's ρd is
//!   the mean diffuse colour of its pixels and each pixel gets `γ = (d_p · ρd_g) / |ρd_g|²`
//!   for its own group and 0 for the others. The specular parameters come from a coarse β
//!   grid (ρs solved linearly, non-negative), then LM on (ρs, β) with ρd and γ held.
//! - **Alternation**, until Q falls by less than [`FitConfig::tolerance`] (relative) or
//!   after [`FitConfig::max_alternations`]: (a) `brdf.rs`, [`crate::lm::minimize`] on all
//!   BRDF parameters (normal equations accumulated sample by sample); (b) `weights.rs`, per
//!   pixel the exact non-negative least-squares weights with the BRDFs held (a K×K problem
//!   solved by enumerating active sets). With [`FitConfig::projected`] (the default) step
//!   (a) is variable projection: at every trial α the weights are re-solved per pixel and
//!   the Jacobian rows are Kaufman's projected rows `J_p = (I − A_S G_S⁻¹ A_Sᵀ) B_p` (`A_S`
//!   the pixel's active material columns, `B_p` the fixed-γ rows), so the step accounts for
//!   how γ follows α. With `projected = false` γ is held during (a), the paper's plain
//!   alternation.
//! - **Support penalty.** Q is nearly flat along `α_0 → α_0 − ε α_1`, `γ_1 → γ_1 + ε γ_0`,
//!   so plain NNLS lets pure pixels pick up noise-fitting weights of other materials. Step
//!   (b) therefore charges each nonzero weight of point p [`FitConfig::support_penalty`]
//!   `· σ̂²_rel · ō²_p` (2 = Akaike's criterion), with `σ̂²_rel = Σ residual² / Σ obs²` over
//!   all usable samples and `ō²_p` the mean squared observation of p's samples: a material
//!   enters a pixel only if it explains more than that pixel's (relative) noise. The
//!   reported objective is always plain (1).
//! - **Scale convention.** Q cannot tell `γ_{p,m}·α_m` from `(sγ_{p,m})·(α_m/s)` for the
//!   ρ's. After every update each material's weights are divided by their 99.5th
//!   percentile (nearest rank) over the valid points (at least one usable sample) and its
//!   ρd and ρs multiplied by the same factor, so a pure material has γ = 1 and the ρ's are
//!   absolute (in the units of the light intensities). If that percentile is 0 (a material
//!   in under 0.5 % of the points) the maximum is used instead.
//! - **BRDF subset.** With more than [`FitConfig::brdf_points`] points (default 8192, 0 =
//!   off) the initialisation and the alternation run on every ⌈n / cap⌉-th point (a fixed
//!   stride in the caller's order), then every point's weights are solved with those BRDFs
//!   (step (b), σ̂²_rel from the subset) and the scale convention applies over all points.
//!
//! - **Polish** ([`FitConfig::polish`], off by default): with K ≥ 2 and the support
//!   penalty on, each update ends with variable projection on objective (1) itself (plain NNLS weights) from
//!   the alternation's estimate, kept if it lowers (1); the delivered weights are then plain
//!   NNLS. It counts as one more alternation in [`Estimate::iterations`] and
//!   [`Estimate::convergence`].
//! - **K from the data** ([`Fitter::select_materials`], `select.rs`): held-out-light error
//!   over folds of the stored lights, each fold fitted as the delivered fit, with an energy
//!   bound on the materials; callers that fit in one batch at the end use it when
//!   [`FitConfig::select`] is set.
//! - **Uncertainty** ([`Fitter::covariance`], `covariance.rs`): the covariance of the 7K
//!   BRDF parameters and every weight's σ at the current estimate, from the projected
//!   normal equations, in the scale convention's gauge (its null direction removed, the
//!   percentile's own noise added); computed on demand, never during an update.
//! - **Design** ([`Fitter::design`], `design.rs`): the same uncertainty predicted for each of
//!   a set of candidate lights, from the rows the estimate predicts at each (highlights where
//!   the estimate puts them, clipped and dark samples left out): where to put the next light.
//! - **Blocks** (`crate::par`): the per-point passes (the LM's normal equations and cost in
//!   closed form per point, the weight solves, the objective) run over fixed blocks of
//!   points, on a thread pool with the `parallel` feature, and are summed in block order.
//!
//! Why these choices, with the measurements behind them (plain vs projected alternation,
//! relative vs absolute noise in the penalty, the marble weight noise floor, the subset's
//! cost): `docs/fit.md`.
//!
//! Guarantees:
//! - Deterministic: same input ⇒ same bits (fixed seeds, fixed loop orders, no hashing),
//!   with 1 or N threads and with or without the `parallel` feature (block boundaries depend
//!   only on the number of points).
//! - Memory: 12 + 1 bytes per stored sample (f32 RGB, a valid flag) plus O(points · K); no
//!   per-sample Jacobian is ever stored (rows are produced pixel by pixel).
//! - Bounds: ρd, ρs ≥ 0, β ∈ [[`FitConfig::beta_min`], [`FitConfig::beta_max`]], γ ≥ 0.
//! - On error nothing is stored ([`Fitter::add_light`]); bad input is a [`FitError`].
//!
//! Units: vectors in the camera frame (see [`crate::geometry`]); light positions in the
//! unit of [`SurfacePoint::position`]; observations and intensities in the same relative
//! radiance units, so ρd and ρs are albedos; β is dimensionless.

// Index loops over parallel small arrays (channels, materials, parameters) read clearer
// than zipped iterators in this numeric code.
#![allow(clippy::needless_range_loop)]

mod brdf;
mod covariance;
mod design;
mod init;
mod select;
mod weights;

pub use covariance::{Covariance, MaterialSigma, NoiseModel};
pub use design::{worst, Design, LightDesign, SampleRange};
pub use select::{max_energy, MaterialScore, SelectOptions, Selection};

pub use crate::geometry::{LightSource, SurfacePoint, LIT_COS_MIN};
use crate::lm::LmOptions;

use crate::linalg::dot;
use crate::par;
use crate::ward::{Geometry, Ward};
use alloc::vec;
use alloc::vec::Vec;
use core::fmt;
use weights::normalise_scale;

/// `f(point, geometry, irradiance, obs)` for one usable sample.
type SampleVisitor<'a> = dyn FnMut(usize, &Geometry, [f64; 3], &[f32; 3]) + 'a;

/// Largest supported number of materials (the weight step enumerates 2^K active sets).
pub const MAX_MATERIALS: usize = 8;

/// Which reflectance model the materials use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Model {
    /// Isotropic Ward (7 parameters per material).
    Ward,
    /// Lambertian only (ρd, 3 parameters per material; ρs = 0).
    Lambert,
}

/// Fit settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitConfig {
    /// Number of materials K (1..=[`MAX_MATERIALS`]); the paper uses 2.
    pub materials: usize,
    /// Reflectance model.
    pub model: Model,
    /// Upper bound on (a)/(b) alternations per update.
    pub max_alternations: u32,
    /// Stop alternating when Q decreases by less than this fraction.
    pub tolerance: f64,
    /// LM settings for step (a) (and the specular initialisation).
    pub lm: LmOptions,
    /// Seed of the k-means++ initialisation.
    pub seed: u64,
    /// Half-vector angle (degrees) below which a sample counts as specular when the
    /// initial diffuse colours are estimated.
    pub specular_exclusion_deg: f64,
    /// Lower bound on β.
    pub beta_min: f64,
    /// Upper bound on β.
    pub beta_max: f64,
    /// While at most this many lights are known, each update starts from scratch.
    pub reinit_lights: usize,
    /// Weight-step support penalty, in units of the pixel's noise variance per sample
    /// (relative noise: the current `Σ residual² / Σ obs²` times the pixel's mean squared
    /// observation): a material enters a pixel's support only if it lowers that pixel's
    /// squared error by more than this (2 = Akaike). 0 gives plain NNLS on objective (1).
    pub support_penalty: f64,
    /// Step (a) by variable projection: the LM sees the weights re-solved (NNLS) at every
    /// trial α and uses the Kaufman Jacobian (module doc). `false` holds the weights
    /// fixed during (a), the plain alternation.
    pub projected: bool,
    /// At most this many points enter the BRDF step: with more, every ⌈n / cap⌉-th point
    /// (in the caller's order, a deterministic stride) forms the subset on which the whole
    /// update (initialisation, alternation) runs, and then every point's weights are solved
    /// with the subset's BRDFs held (the exact per-point step (b)) and the scale convention
    /// is applied over all points. 0 = no cap (every point in every step). The BRDFs are 7K
    /// parameters fitted from `cap · lights · 3` samples, so a few thousand points constrain
    /// them as well as all of them would, at a fraction of the cost.
    pub brdf_points: usize,
    /// K from the data: when set, a caller that fits in one batch at the end (`spherefit
    /// fit`, the session pipeline's final update) first runs
    /// [`Fitter::select_materials`] with these options and then fits the chosen K;
    /// `materials` is then only the K of the incremental updates before that. The fitter
    /// itself never reads it.
    pub select: Option<SelectOptions>,
    /// End every update with a polish: variable projection on objective (1) itself (plain
    /// NNLS weights, no support penalty) from the alternation's estimate, kept if it lowers
    /// (1); the delivered weights are then plain NNLS (every point's, with the subset).
    /// The support penalty still steers the alternation (which materials a pixel uses
    /// while the BRDFs move); the polish makes the answer the minimum of (1) near it. Off
    /// by default: on the marble replays it raised the weight RMSE to 1.4–1.7 × the
    /// true-BRDF floor and the ρs error to 1–2 % (`docs/fit.md`, "The polish").
    pub polish: bool,
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            materials: 2,
            model: Model::Ward,
            max_alternations: 30,
            tolerance: 1e-4,
            // Step (a) is one step of an alternation that stops at `tolerance` (1e-4) on Q:
            // solving it to 1e-10 took 20–28 LM steps per alternation for nothing the
            // result shows (docs/fit.md, "Cost per light and latency").
            lm: LmOptions {
                max_iterations: 50,
                ftol: 1e-7,
                xtol: 1e-7,
                ..LmOptions::default()
            },
            seed: 0x05EE_DF17,
            specular_exclusion_deg: 25.0,
            beta_min: 0.01,
            beta_max: 1.0,
            reinit_lights: 3,
            support_penalty: 2.0,
            projected: true,
            brdf_points: 8192,
            select: Some(SelectOptions::DEFAULT),
            polish: false,
        }
    }
}

/// Why a fit could not be set up or updated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum FitError {
    /// No surface points.
    NoPoints,
    /// `materials` outside 1..=[`MAX_MATERIALS`], or bad bounds/tolerances.
    BadConfig,
    /// An observation or validity slice does not have one entry per point.
    Length {
        /// Entries needed (points).
        need: usize,
        /// Entries given.
        got: usize,
    },
    /// A surface point or light has a non-finite or zero-length vector.
    BadGeometry,
    /// Not a single usable (valid, lit) sample so far.
    NoUsableSamples,
}

impl fmt::Display for FitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FitError::NoPoints => write!(f, "no surface points to fit"),
            FitError::BadConfig => write!(
                f,
                "bad fit configuration (materials must be 1..={MAX_MATERIALS}, 0 < beta_min < beta_max)"
            ),
            FitError::Length { need, got } => {
                write!(f, "{got} observations given, one per point ({need}) needed")
            }
            FitError::BadGeometry => write!(f, "non-finite or zero-length normal, view or light"),
            FitError::NoUsableSamples => write!(f, "no valid, lit sample to fit"),
        }
    }
}

impl core::error::Error for FitError {}

/// The current solution.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// The K materials (for [`Model::Lambert`], ρs = 0).
    pub materials: Vec<Ward>,
    /// Weights, `points × K`, row-major (`weights[p * K + m]`), under the scale convention
    /// of the module doc. Points without a usable sample have all weights 0.
    pub weights: Vec<f64>,
    /// Q (objective (1)) at this estimate.
    pub objective: f64,
    /// Alternations run in the last update.
    pub iterations: u32,
    /// LM steps run in the last update (all LM calls together).
    pub lm_iterations: u32,
    /// Number of lights used.
    pub lights: usize,
    /// How the last update converged: the relative RMSE `sqrt(Q / Σ obs²)` over the usable
    /// samples of the points the alternation ran on (the BRDF subset when capped), after the
    /// initialisation or warm start and after each alternation.
    pub convergence: Vec<f64>,
}

/// Squared-error sums of a prediction against observations (see
/// [`Fitter::residual_sums`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ResidualSums {
    /// Σ (pred − obs)².
    pub sq_error: f64,
    /// Σ obs².
    pub sq_obs: f64,
    /// Number of (point, channel) samples summed.
    pub samples: usize,
}

impl ResidualSums {
    /// Adds another set of sums.
    pub fn add(&mut self, o: &ResidualSums) {
        self.sq_error += o.sq_error;
        self.sq_obs += o.sq_obs;
        self.samples += o.samples;
    }
    /// sqrt(Σ(pred − obs)² / Σ obs²), `None` without samples or signal.
    pub fn relative_rmse(&self) -> Option<f64> {
        (self.samples > 0 && self.sq_obs > 0.0).then(|| libm::sqrt(self.sq_error / self.sq_obs))
    }
    /// sqrt(Σ(pred − obs)² / samples), `None` without samples.
    pub fn rmse(&self) -> Option<f64> {
        (self.samples > 0).then(|| libm::sqrt(self.sq_error / self.samples as f64))
    }
}

/// The incremental fitter: owns the points and every light's observations.
#[derive(Debug, Clone)]
pub struct Fitter {
    config: FitConfig,
    points: Vec<SurfacePoint>,
    lights: Vec<LightSource>,
    /// Light-major: `obs[l * points + p]`.
    obs: Vec<[f32; 3]>,
    valid: Vec<bool>,
    estimate: Option<Estimate>,
    /// BRDFs the next update starts from instead of the estimate's or the initialisation
    /// ([`Fitter::warm_start`]); cleared by the update.
    start: Option<Vec<Ward>>,
}

fn finite3(v: [f64; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl Fitter {
    /// A fitter for these points. Errors on an empty point set, a bad config or
    /// non-finite geometry.
    pub fn new(config: FitConfig, points: Vec<SurfacePoint>) -> Result<Self, FitError> {
        if points.is_empty() {
            return Err(FitError::NoPoints);
        }
        if config.materials == 0
            || config.materials > MAX_MATERIALS
            || !(config.beta_min > 0.0 && config.beta_min < config.beta_max)
            || config.tolerance.is_nan()
            || config.tolerance < 0.0
        {
            return Err(FitError::BadConfig);
        }
        for p in &points {
            if !finite3(p.normal)
                || !finite3(p.view)
                || !finite3(p.position)
                || dot(p.normal, p.normal) <= 0.0
                || dot(p.view, p.view) <= 0.0
            {
                return Err(FitError::BadGeometry);
            }
        }
        Ok(Fitter {
            config,
            points,
            lights: Vec::new(),
            obs: Vec::new(),
            valid: Vec::new(),
            estimate: None,
            start: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &FitConfig {
        &self.config
    }
    /// The surface points.
    pub fn points(&self) -> &[SurfacePoint] {
        &self.points
    }
    /// The lights added so far.
    pub fn lights(&self) -> &[LightSource] {
        &self.lights
    }
    /// Observations and validity of light `l` (one per point).
    pub fn observations(&self, l: usize) -> (&[[f32; 3]], &[bool]) {
        let n = self.points.len();
        (
            &self.obs[l * n..(l + 1) * n],
            &self.valid[l * n..(l + 1) * n],
        )
    }
    /// The current estimate (none before the first successful update).
    pub fn estimate(&self) -> Option<&Estimate> {
        self.estimate.as_ref()
    }

    /// Adds one light position's radiance (`obs[i]` for `points[i]`; `valid[i] == false`
    /// marks a clipped or otherwise unusable sample) and updates the estimate from the
    /// previous one. On error nothing is stored.
    pub fn add_light(
        &mut self,
        light: LightSource,
        obs: &[[f32; 3]],
        valid: &[bool],
    ) -> Result<&Estimate, FitError> {
        self.push_light(light, obs, valid)?;
        let n = self.points.len();
        match self.update() {
            Ok(e) => {
                self.estimate = Some(e);
                self.start = None;
                Ok(self.estimate.as_ref().expect("just set"))
            }
            Err(e) => {
                self.lights.pop();
                self.obs.truncate(self.obs.len() - n);
                self.valid.truncate(self.valid.len() - n);
                Err(e)
            }
        }
    }

    /// Re-fits from the stored lights: from scratch when there is no estimate yet (or at
    /// most [`FitConfig::reinit_lights`] lights), else warm-started. With
    /// [`push_light`](Fitter::push_light) this is the batch path (one fit after all lights).
    pub fn refit(&mut self) -> Result<&Estimate, FitError> {
        let e = self.update()?;
        self.estimate = Some(e);
        self.start = None;
        Ok(self.estimate.as_ref().expect("just set"))
    }

    /// Makes the next update ([`refit`](Fitter::refit) or [`add_light`](Fitter::add_light))
    /// start from these BRDFs, every weight solved for them, as an update after a light
    /// starts from the previous estimate: for a fitter rebuilt on a slightly moved layout
    /// (new points, the same lights recalibrated), whose earlier estimate is close to the
    /// answer, so the rebuild costs a few alternations instead of an initialisation and a
    /// fit from scratch. Like the estimate's own warm start, it applies once more than
    /// [`FitConfig::reinit_lights`] lights are stored (fewer are initialised from scratch).
    /// Errors with [`FitError::BadConfig`] unless there are [`FitConfig::materials`] of
    /// them with finite, non-negative ρ's and β within the config's bounds; nothing changes
    /// then.
    pub fn warm_start(&mut self, materials: &[Ward]) -> Result<(), FitError> {
        let ok = materials.len() == self.config.materials
            && materials.iter().all(|m| {
                m.rho_d
                    .iter()
                    .chain(&m.rho_s)
                    .all(|x| x.is_finite() && *x >= 0.0)
                    && m.beta >= self.config.beta_min
                    && m.beta <= self.config.beta_max
            });
        if !ok {
            return Err(FitError::BadConfig);
        }
        self.start = Some(materials.to_vec());
        Ok(())
    }

    /// Stores one light's observations (validated as in [`add_light`](Fitter::add_light))
    /// without updating the estimate.
    pub fn push_light(
        &mut self,
        light: LightSource,
        obs: &[[f32; 3]],
        valid: &[bool],
    ) -> Result<(), FitError> {
        let n = self.points.len();
        if obs.len() != n {
            return Err(FitError::Length {
                need: n,
                got: obs.len(),
            });
        }
        if valid.len() != n {
            return Err(FitError::Length {
                need: n,
                got: valid.len(),
            });
        }
        let ok = match light {
            LightSource::Point {
                position,
                intensity,
            } => finite3(position) && finite3(intensity),
            LightSource::Directional {
                direction,
                irradiance,
            } => finite3(direction) && finite3(irradiance) && dot(direction, direction) > 0.0,
        };
        if !ok {
            return Err(FitError::BadGeometry);
        }
        let light = match light {
            LightSource::Directional {
                direction,
                irradiance,
            } => {
                let r = libm::sqrt(dot(direction, direction));
                LightSource::Directional {
                    direction: direction.map(|x| x / r),
                    irradiance,
                }
            }
            p => p,
        };
        self.lights.push(light);
        self.obs.extend_from_slice(obs);
        // A non-finite observation is never usable.
        self.valid.extend(
            valid
                .iter()
                .zip(obs)
                .map(|(&v, o)| v && o.iter().all(|x| x.is_finite())),
        );
        Ok(())
    }

    /// What the current estimate predicts for `point` under `light` (0 before the first
    /// estimate, or when the sample is not lit).
    pub fn predict(&self, point: usize, light: &LightSource) -> [f64; 3] {
        let (Some(e), Some(p)) = (self.estimate.as_ref(), self.points.get(point)) else {
            return [0.0; 3];
        };
        let k = self.config.materials;
        match light.at(p) {
            Some((g, irr)) => predict_with(
                &e.materials,
                &e.weights[point * k..(point + 1) * k],
                &g,
                irr,
            ),
            None => [0.0; 3],
        }
    }

    /// Residual sums of the current estimate against one light's observations, over the
    /// samples that are valid and lit (`n·l > LIT_COS_MIN`), every channel. The light need
    /// not be one that was fitted (held-out validation).
    pub fn residual_sums(
        &self,
        light: &LightSource,
        obs: &[[f32; 3]],
        valid: &[bool],
    ) -> ResidualSums {
        let mut s = ResidualSums::default();
        let Some(e) = self.estimate.as_ref() else {
            return s;
        };
        let k = self.config.materials;
        for (i, p) in self.points.iter().enumerate() {
            if !valid.get(i).copied().unwrap_or(false) {
                continue;
            }
            let Some(o) = obs.get(i) else { continue };
            if !o.iter().all(|x| x.is_finite()) {
                continue;
            }
            let Some((g, irr)) = light.at(p) else {
                continue;
            };
            let pred = predict_with(&e.materials, &e.weights[i * k..(i + 1) * k], &g, irr);
            for c in 0..3 {
                let d = pred[c] - o[c] as f64;
                s.sq_error += d * d;
                s.sq_obs += (o[c] as f64) * (o[c] as f64);
                s.samples += 1;
            }
        }
        s
    }

    /// The per-point validity used by the scale convention: at least one usable sample.
    pub fn valid_points(&self) -> Vec<bool> {
        let n = self.points.len();
        let mut out = vec![false; n];
        for (l, light) in self.lights.iter().enumerate() {
            for (i, p) in self.points.iter().enumerate() {
                if !out[i] && self.valid[l * n + i] && light.at(p).is_some() {
                    out[i] = true;
                }
            }
        }
        out
    }

    fn update(&self) -> Result<Estimate, FitError> {
        let n = self.points.len();
        let cap = self.config.brdf_points;
        if cap == 0 || n <= cap {
            return self.update_all();
        }
        let stride = n.div_ceil(cap);
        let k = self.config.materials;
        let idx: Vec<usize> = (0..n).step_by(stride).collect();
        let mut obs = Vec::with_capacity(idx.len() * self.lights.len());
        let mut valid = Vec::with_capacity(idx.len() * self.lights.len());
        for l in 0..self.lights.len() {
            obs.extend(idx.iter().map(|&i| self.obs[l * n + i]));
            valid.extend(idx.iter().map(|&i| self.valid[l * n + i]));
        }
        let sub = Fitter {
            config: FitConfig {
                brdf_points: 0,
                ..self.config
            },
            points: idx.iter().map(|&i| self.points[i]).collect(),
            lights: self.lights.clone(),
            obs,
            valid,
            estimate: self.estimate.as_ref().map(|e| Estimate {
                weights: idx
                    .iter()
                    .flat_map(|&i| e.weights[i * k..(i + 1) * k].iter().copied())
                    .collect(),
                ..e.clone()
            }),
            start: self.start.clone(),
        };
        let se = sub.update_all()?;
        let mut materials = se.materials;
        let mut weights = vec![0.0; n * k];
        // The support penalty's σ̂²_rel from the subset's own residuals (the full set's
        // weights are not known yet).
        let penalty = if self.polishes() {
            0.0
        } else {
            sub.penalty_value(&materials, &se.weights)
        };
        self.solve_weights_with(&materials, &mut weights, penalty);
        normalise_scale(&mut materials, &mut weights, &self.valid_points(), k);
        Ok(Estimate {
            objective: self.objective(&materials, &weights),
            materials,
            weights,
            iterations: se.iterations,
            lm_iterations: se.lm_iterations,
            lights: self.lights.len(),
            convergence: se.convergence,
        })
    }

    fn update_all(&self) -> Result<Estimate, FitError> {
        let k = self.config.materials;
        let valid_pts = self.valid_points();
        if !valid_pts.iter().any(|&v| v) {
            return Err(FitError::NoUsableSamples);
        }
        let warm = self.lights.len() > self.config.reinit_lights;
        let mut lm_iterations = 0;
        let (mut materials, mut weights) = match (&self.start, &self.estimate) {
            (Some(m), _) if warm => {
                // BRDFs only (`warm_start`): the support penalty's σ̂²_rel from their plain
                // NNLS weights, then the weights with it.
                let mut w = vec![0.0; self.points.len() * k];
                self.solve_weights_with(m, &mut w, 0.0);
                self.solve_weights(m, &mut w);
                (m.clone(), w)
            }
            (_, Some(e)) if warm => {
                let mut w = e.weights.clone();
                self.solve_weights(&e.materials, &mut w);
                (e.materials.clone(), w)
            }
            _ => {
                let (m, w, it) = self.initialise(&valid_pts);
                lm_iterations += it;
                (m, w)
            }
        };
        let mut objective = self.objective(&materials, &weights);
        let sq_obs = self.sq_obs();
        let relative = |q: f64| {
            if sq_obs > 0.0 {
                libm::sqrt(q / sq_obs)
            } else {
                0.0
            }
        };
        let mut convergence = vec![relative(objective)];
        let mut iterations = 0;
        while iterations < self.config.max_alternations {
            iterations += 1;
            // (a) all BRDF parameters, weights held.
            let free: Vec<usize> = (0..k * self.params_per_material())
                .map(|i| self.full_index(i))
                .collect();
            let r = self.fit_brdf(&materials, &weights, &free, None);
            lm_iterations += r.1;
            if r.2 <= objective {
                materials = r.0;
            }
            // (b) weights, BRDFs held.
            self.solve_weights(&materials, &mut weights);
            let q = self.objective(&materials, &weights);
            convergence.push(relative(q));
            let done = objective - q <= self.config.tolerance * objective;
            objective = q.min(objective);
            if done {
                break;
            }
        }
        if self.polishes() {
            // Polish: objective (1) itself, jointly over (α, γ) by variable projection with
            // plain NNLS weights (no support penalty), from the alternation's estimate.
            let free: Vec<usize> = (0..k * self.params_per_material())
                .map(|i| self.full_index(i))
                .collect();
            let (m, it, _) = self.fit_brdf(&materials, &weights, &free, Some(0.0));
            lm_iterations += it;
            let mut w = weights.clone();
            self.solve_weights_with(&m, &mut w, 0.0);
            let q = self.objective(&m, &w);
            // Plain weights with the alternation's BRDFs, for the comparison.
            self.solve_weights_with(&materials, &mut weights, 0.0);
            if q <= self.objective(&materials, &weights) {
                (materials, weights) = (m, w);
            }
            // The polish counts as one more alternation (one value in `convergence`).
            iterations += 1;
            convergence.push(relative(self.objective(&materials, &weights)));
        }
        normalise_scale(&mut materials, &mut weights, &valid_pts, k);
        Ok(Estimate {
            objective: self.objective(&materials, &weights),
            materials,
            weights,
            iterations,
            lm_iterations,
            lights: self.lights.len(),
            convergence,
        })
    }

    /// Whether updates end with the polish ([`FitConfig::polish`]; only where the support
    /// penalty made the weights differ from objective (1)'s).
    fn polishes(&self) -> bool {
        self.config.polish
            && self.config.projected
            && self.config.support_penalty > 0.0
            && self.config.materials > 1
    }

    /// Σ obs² over the usable samples.
    fn sq_obs(&self) -> f64 {
        self.block_sums(&|range| {
            let mut oo = 0.0;
            self.for_usable_in(range, &mut |_, _, _, o| {
                for &x in o {
                    oo += (x as f64) * (x as f64);
                }
            });
            [oo, 0.0]
        })[0]
    }

    /// Calls `f(point, geometry, irradiance, obs)` for every usable sample, light outer,
    /// point inner (the storage order).
    fn for_usable(&self, f: &mut SampleVisitor<'_>) {
        let n = self.points.len();
        for (l, light) in self.lights.iter().enumerate() {
            for (i, p) in self.points.iter().enumerate() {
                if !self.valid[l * n + i] {
                    continue;
                }
                if let Some((g, irr)) = light.at(p) {
                    f(i, &g, irr, &self.obs[l * n + i]);
                }
            }
        }
    }

    /// Calls `f(point, geometry, irradiance, obs)` for every usable sample of the points in
    /// `range`, point outer, light inner.
    fn for_usable_in(&self, range: core::ops::Range<usize>, f: &mut SampleVisitor<'_>) {
        let n = self.points.len();
        for i in range {
            let p = &self.points[i];
            for (l, light) in self.lights.iter().enumerate() {
                if !self.valid[l * n + i] {
                    continue;
                }
                if let Some((g, irr)) = light.at(p) {
                    f(i, &g, irr, &self.obs[l * n + i]);
                }
            }
        }
    }

    /// Two sums over the points, computed per [`par`] block and added in block order
    /// (the same bits on any number of threads).
    fn block_sums(&self, f: &(dyn Fn(core::ops::Range<usize>) -> [f64; 2] + Sync)) -> [f64; 2] {
        let n = self.points.len();
        par::map(par::blocks(n), |b| f(par::block_range(b, n)))
            .into_iter()
            .fold([0.0; 2], |a, v| [a[0] + v[0], a[1] + v[1]])
    }

    /// Objective (1).
    pub fn objective_of(&self, e: &Estimate) -> f64 {
        self.objective(&e.materials, &e.weights)
    }

    fn objective(&self, materials: &[Ward], weights: &[f64]) -> f64 {
        self.residual_and_obs(materials, weights)[0]
    }

    /// [Σ residual², Σ obs²] over the usable samples.
    fn residual_and_obs(&self, materials: &[Ward], weights: &[f64]) -> [f64; 2] {
        let k = materials.len();
        self.block_sums(&|range| {
            let (mut q, mut oo) = (0.0, 0.0);
            self.for_usable_in(range, &mut |i, g, irr, o| {
                let pred = predict_with(materials, &weights[i * k..(i + 1) * k], g, irr);
                for c in 0..3 {
                    let d = pred[c] - o[c] as f64;
                    q += d * d;
                    oo += (o[c] as f64) * (o[c] as f64);
                }
            });
            [q, oo]
        })
    }

    /// `support_penalty · σ̂²_rel` (module doc): σ̂²_rel = Σ residual² / Σ obs², the
    /// relative noise level; a point's penalty is this times its mean squared observation
    /// ([`point_penalty`]).
    fn penalty_value(&self, materials: &[Ward], weights: &[f64]) -> f64 {
        let k = materials.len();
        if self.config.support_penalty <= 0.0 || k < 2 {
            return 0.0;
        }
        let [q, oo] = self.residual_and_obs(materials, weights);
        if oo > 0.0 {
            self.config.support_penalty * q / oo
        } else {
            0.0
        }
    }
}

fn predict_with(materials: &[Ward], w: &[f64], g: &Geometry, irr: [f64; 3]) -> [f64; 3] {
    crate::ward::mix_radiance(materials, w, g, irr)
}

/// The radiance toward the viewer of a point with material weights `weights` under
/// `light`: objective (1)'s model `Σ_m γ_m · E · f_m · cos θi`, lit wherever `n·l > 0` (a
/// render's light, unlike the fit's samples, is not cut at [`LIT_COS_MIN`]) and 0 where the
/// light is behind the surface or the point faces away. What `spherefit render` and a
/// result's `restored/` images are made of.
pub fn relight(
    materials: &[Ward],
    weights: &[f64],
    point: &SurfacePoint,
    light: &LightSource,
) -> [f64; 3] {
    match light.at_above(point, 0.0) {
        Some((g, irr)) => crate::ward::mix_radiance(materials, weights, &g, irr),
        None => [0.0; 3],
    }
}

/// Held-out validation: relative RMSE `sqrt(Σ(pred − obs)² / Σ obs²)` of the fitter's
/// current estimate over the given lights' valid, lit samples (all channels), or `None`
/// when there is nothing to compare. `obs[j]` and `valid[j]` belong to `lights[j]`.
pub fn holdout_relative_rmse(
    fitter: &Fitter,
    lights: &[LightSource],
    obs: &[&[[f32; 3]]],
    valid: &[&[bool]],
) -> Option<f64> {
    let mut s = ResidualSums::default();
    for ((l, o), v) in lights.iter().zip(obs).zip(valid) {
        s.add(&fitter.residual_sums(l, o, v));
    }
    s.relative_rmse()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_input_is_rejected() {
        let p = SurfacePoint {
            normal: [0.0, 0.0, 1.0],
            view: [0.0, 0.0, 1.0],
            position: [0.0; 3],
        };
        assert_eq!(
            Fitter::new(FitConfig::default(), vec![]).err(),
            Some(FitError::NoPoints)
        );
        let cfg = FitConfig {
            materials: 0,
            ..FitConfig::default()
        };
        assert_eq!(Fitter::new(cfg, vec![p]).err(), Some(FitError::BadConfig));
        let mut f = Fitter::new(FitConfig::default(), vec![p]).unwrap();
        let l = LightSource::Directional {
            direction: [0.0, 0.0, 1.0],
            irradiance: [1.0; 3],
        };
        assert_eq!(
            f.add_light(l, &[], &[]).err(),
            Some(FitError::Length { need: 1, got: 0 })
        );
        assert_eq!(
            f.add_light(l, &[[0.1; 3]], &[false]).err(),
            Some(FitError::NoUsableSamples)
        );
        assert!(f.lights().is_empty());
    }
}
