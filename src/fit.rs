//! The alternating fit of the paper's objective (1): K isotropic Ward BRDFs `α_m` and
//! per-pixel non-negative material weights `γ_{p,m}`,
//!
//! `Q(α, γ) = Σ_{l,p,c} (I_{l,p,c} − Σ_m γ_{p,m} f_c(n_p, L_l, v_p, α_m))²`,
//!
//! with the imaging model of [`crate::ward`]: `f_c = I_c · BRDF · cos θi / r²` for a point
//! light (`l = normalize(position − point)`, `r = |position − point|`) and
//! `f_c = E_c · BRDF · cos θi` for a directional light.
//!
//! **Samples.** A (point, light) sample enters the objective only if the caller marked it
//! valid (not clipped, not missing) and it is lit: `n·l > ` [`LIT_COS_MIN`] (attached
//! shadows and grazing light are excluded) and `n·v > 0`.
//!
//! **Initialisation** (paper section 3): per pixel, samples near the mirror direction
//! (half-vector angle below [`FitConfig::specular_exclusion_deg`]) are dropped and the
//! per-channel median of `I / (E cos θi / π)` over the rest is the pixel's diffuse colour;
//! its HSV with V dropped, as `(cos 2πH, sin 2πH, S)`, is clustered by k-means into K
//! groups; each group's ρd is the mean diffuse colour of its pixels and each pixel gets
//! `γ = (d_p · ρd_g) / |ρd_g|²` for its own group and 0 for the others. The specular
//! parameters are then found by a coarse β grid (ρs solved linearly, non-negative) followed
//! by Levenberg–Marquardt on (ρs, β) with ρd and γ held.
//!
//! **Alternation**: (a) [`crate::lm::minimize`] on all BRDF parameters (normal equations
//! accumulated sample by sample, no Jacobian is stored), (b) per pixel, the exact
//! non-negative least-squares weights with the BRDFs held (a K×K problem solved by
//! enumerating active sets), until the relative decrease of Q is below
//! [`FitConfig::tolerance`] or [`FitConfig::max_alternations`] is reached. By default
//! ([`FitConfig::projected`]) step (a) is a variable-projection LM: at every trial α the
//! weights are re-solved per pixel and the Jacobian rows are Kaufman's projected rows, so
//! the LM step accounts for how γ follows α; with `projected = false` γ is held fixed
//! during (a), the paper's plain alternation. Measured on the synthetic two-material scene
//! (tests/fit.rs, 12 lights): plain alternation drifts to 6.5 % ρ error in 30 alternations
//! per light, variable projection reaches 0.5 % in 1–7.
//!
//! **Mixing ambiguity and the support penalty.** Objective (1) is nearly flat along
//! `α_0 → α_0 − ε α_1` with `γ_1 → γ_1 + ε γ_0` (exact for the diffuse part), and plain
//! NNLS lets pure pixels pick up small noise-fitting weights of the other materials, which
//! drags the materials' colours along that direction (measured: ρ errors grow from 1 % to
//! 6 % as alternations continue on a synthetic scene). The weight step therefore charges
//! each nonzero weight of point p [`FitConfig::support_penalty`] `· σ̂²_rel · ō²_p`
//! (2 = Akaike's criterion), with `σ̂²_rel = Σ residual² / Σ obs²` the current relative
//! noise level over all usable samples and `ō²_p` the mean squared observation of p's
//! samples: a material enters a pixel only if it explains more than that pixel's noise.
//! The noise is modelled as relative (shot noise, exposure and response errors all scale
//! with the radiance), so a dark pixel is charged for its own noise, not for the bright
//! pixels' (an absolute σ̂², the mean squared residual, is dominated by the bright and
//! specular samples). Measured on the synthetic marble at 1280×960 (`spherefit synth` +
//! `replay`, 7 lights): with the absolute σ̂², pixels 93 % vein + 6 % stone lost their
//! stone weight and got a vein weight of 1.17 (pure vein = 1); they filled the vein's top
//! 0.5 %, so the scale convention below put the pure veins at 0.88 and the vein ρd
//! 14.5 % high (weight RMSE 0.076); with the relative σ̂² the vein ρd error is 2.2 %, the
//! weight RMSE 0.035 (12 lights: 10.6 % → 1.5 %, 0.061 → 0.026). The reported objective
//! is always plain (1).
//!
//! **Weight noise floor.** On the marble preset the vein's weight RMSE is set by the
//! sensor noise, not by the fit: the vein's colour is nearly parallel to the stone's
//! (ρd 0.14 0.20 0.16 against 0.78 0.76 0.72), so a stone pixel's noise reads as vein
//! weight. Measured at 1280×960 (replayed HDR: 0.78 % relative noise per sample and
//! channel, per-light colour bias under 0.05 %): per-pixel NNLS given the *true* BRDFs,
//! lights and geometry reaches vein weight RMSE 0.0376 (7 lights) and 0.0294 (12) on the
//! replayed HDR, and 0.0367 / 0.0283 on the noiseless truth radiance with 0.78 % Gaussian
//! noise added; this fit gets 0.0365 / 0.0270, at that floor. The floor scales with the
//! noise: 0.39 % added noise gives 0.0185 (7 lights), and a marble recording with 4× the
//! photo-electrons and half the read noise (HDR noise 0.48 %) gives this fit 0.0218. The
//! truth is self-consistent: its weights reproduce its noiseless radiance within 1e-7
//! relative on every lit sample.
//!
//! **Scale convention.** Q cannot tell `γ_{p,m}·α_m` from `(sγ_{p,m})·(α_m/s)` for the ρ's.
//! After every update each material's weights are divided by their 99.5th percentile
//! (nearest rank) over the valid pixels (pixels with at least one usable sample) and that
//! material's ρd and ρs are multiplied by the same factor, so a pure material has γ = 1 and
//! the ρ's are absolute (in the units of the light intensities). If that percentile is 0
//! (a material present in under 0.5 % of the pixels) the maximum is used instead.
//!
//! **Incremental.** [`Fitter::add_light`] stores one light's observations (f32, one valid
//! flag per sample) and updates the estimate: from scratch while at most
//! [`FitConfig::reinit_lights`] lights are known, then warm-started from the previous
//! estimate.
//!
//! **BRDF subset.** With more than [`FitConfig::brdf_points`] points (default 8192), each
//! update runs the initialisation and the alternation on every ⌈n / cap⌉-th point (a fixed
//! stride in the caller's order, so deterministic), then solves every point's weights
//! with those BRDFs (step (b), the support penalty's σ̂²_rel from the subset) and applies
//! the scale convention over all points. The 7K BRDF parameters are well determined by a few
//! thousand points; the cost of step (a) no longer grows with the image. Measured: a
//! 1280×960 synthetic replay (113k target pixels, 7 lights) in 9.5 s instead of ~80 s for
//! 28k pixels without the cap. 0 turns it off.
//!
//! **Guarantees.** Deterministic: same input ⇒ same bits (fixed seeds, fixed loop orders,
//! no hashing). Memory: 12 + 1 bytes per stored sample plus O(points · K); no per-sample
//! Jacobian. Bounds: ρd, ρs ≥ 0, β ∈ [`FitConfig::beta_min`, `FitConfig::beta_max`], γ ≥ 0.

// Index loops over parallel small arrays (channels, materials, parameters) read clearer
// than zipped iterators in this numeric code.
#![allow(clippy::needless_range_loop)]

use crate::kmeans::{chroma_feature, kmeans};
use crate::lm::{minimize, LmOptions, Residuals};
use crate::ward::{dot, Geometry, Ward};
use alloc::vec;
use alloc::vec::Vec;
use core::fmt;

/// `f(point, geometry, irradiance, obs)` for one usable sample.
type SampleVisitor<'a> = dyn FnMut(usize, &Geometry, [f64; 3], &[f32; 3]) + 'a;
/// `f(point, samples)` with all usable (geometry, irradiance, obs) samples of one point.
type PointVisitor<'a> = dyn FnMut(usize, &[(Geometry, [f64; 3], [f32; 3])]) + 'a;

/// Samples with `n·l` at or below this are attached shadow or grazing: excluded.
pub const LIT_COS_MIN: f64 = 0.05;
/// Largest supported number of materials (the weight step enumerates 2^K active sets).
pub const MAX_MATERIALS: usize = 8;

/// One visible point of the sphere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// Unit outward normal (camera frame).
    pub normal: [f64; 3],
    /// Unit vector toward the camera.
    pub view: [f64; 3],
    /// Position in the camera frame, in the units of the light positions (ignored for
    /// directional lights).
    pub position: [f64; 3],
}

/// One light position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightSource {
    /// An isotropic point light: radiance falls off as `intensity / r²`.
    Point {
        /// Position in the camera frame.
        position: [f64; 3],
        /// Radiant intensity per channel (relative units).
        intensity: [f64; 3],
    },
    /// A distant light.
    Directional {
        /// Unit vector toward the light.
        direction: [f64; 3],
        /// Irradiance per channel on a surface facing the light.
        irradiance: [f64; 3],
    },
}

impl LightSource {
    /// The angle terms and the irradiance (`I/r²` or `E`) at `p`, or `None` when the
    /// sample is not usable: `n·l ≤ LIT_COS_MIN`, `n·v ≤ 0`, or the light is at the point.
    pub fn at(&self, p: &SurfacePoint) -> Option<(Geometry, [f64; 3])> {
        let (l, e) = match *self {
            LightSource::Directional {
                direction,
                irradiance,
            } => (direction, irradiance),
            LightSource::Point {
                position,
                intensity,
            } => {
                let d = [
                    position[0] - p.position[0],
                    position[1] - p.position[1],
                    position[2] - p.position[2],
                ];
                let r2 = dot(d, d);
                if r2 <= 0.0 || !r2.is_finite() {
                    return None;
                }
                let r = libm::sqrt(r2);
                (d.map(|x| x / r), intensity.map(|i| i / r2))
            }
        };
        if dot(p.normal, l) <= LIT_COS_MIN {
            return None;
        }
        Geometry::new(p.normal, l, p.view).map(|g| (g, e))
    }
}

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
}

impl Default for FitConfig {
    fn default() -> Self {
        FitConfig {
            materials: 2,
            model: Model::Ward,
            max_alternations: 30,
            tolerance: 1e-4,
            lm: LmOptions {
                max_iterations: 50,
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
        Ok(self.estimate.as_ref().expect("just set"))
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

    fn params_per_material(&self) -> usize {
        match self.config.model {
            Model::Ward => 7,
            Model::Lambert => 3,
        }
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
        };
        let se = sub.update_all()?;
        let mut materials = se.materials;
        let mut weights = vec![0.0; n * k];
        // The support penalty's σ̂²_rel from the subset's own residuals (the full set's
        // weights are not known yet).
        let penalty = sub.penalty_value(&materials, &se.weights);
        self.solve_weights_with(&materials, &mut weights, penalty);
        normalise_scale(&mut materials, &mut weights, &self.valid_points(), k);
        Ok(Estimate {
            objective: self.objective(&materials, &weights),
            materials,
            weights,
            iterations: se.iterations,
            lm_iterations: se.lm_iterations,
            lights: self.lights.len(),
        })
    }

    fn update_all(&self) -> Result<Estimate, FitError> {
        let k = self.config.materials;
        let valid_pts = self.valid_points();
        if !valid_pts.iter().any(|&v| v) {
            return Err(FitError::NoUsableSamples);
        }
        let warm = match &self.estimate {
            Some(e) if self.lights.len() > self.config.reinit_lights => Some(e.clone()),
            _ => None,
        };
        let mut lm_iterations = 0;
        let (mut materials, mut weights) = match warm {
            Some(e) => {
                let mut w = e.weights;
                self.solve_weights(&e.materials, &mut w);
                (e.materials, w)
            }
            None => {
                let (m, w, it) = self.initialise(&valid_pts);
                lm_iterations += it;
                (m, w)
            }
        };
        let mut objective = self.objective(&materials, &weights);
        let mut iterations = 0;
        while iterations < self.config.max_alternations {
            iterations += 1;
            // (a) all BRDF parameters, weights held.
            let free: Vec<usize> = (0..k * self.params_per_material())
                .map(|i| self.full_index(i))
                .collect();
            let r = self.fit_brdf(&materials, &weights, &free);
            lm_iterations += r.1;
            if r.2 <= objective {
                materials = r.0;
            }
            // (b) weights, BRDFs held.
            self.solve_weights(&materials, &mut weights);
            let q = self.objective(&materials, &weights);
            let done = objective - q <= self.config.tolerance * objective;
            objective = q.min(objective);
            if done {
                break;
            }
        }
        normalise_scale(&mut materials, &mut weights, &valid_pts, k);
        Ok(Estimate {
            objective: self.objective(&materials, &weights),
            materials,
            weights,
            iterations,
            lm_iterations,
            lights: self.lights.len(),
        })
    }

    /// Index into the 7K full parameter vector of the i-th model parameter.
    fn full_index(&self, i: usize) -> usize {
        match self.config.model {
            Model::Ward => i,
            Model::Lambert => (i / 3) * 7 + i % 3,
        }
    }

    /// Runs LM over the `free` entries of the 7K parameter vector; returns (materials,
    /// LM steps, cost).
    fn fit_brdf(
        &self,
        materials: &[Ward],
        weights: &[f64],
        free: &[usize],
    ) -> (Vec<Ward>, u32, f64) {
        let base = pack(materials);
        let problem = BrdfProblem {
            fitter: self,
            weights,
            base: &base,
            free,
        };
        let x0: Vec<f64> = free.iter().map(|&i| base[i]).collect();
        let r = if self.config.projected {
            let pp = ProjectedProblem {
                inner: problem,
                penalty: self.penalty_value(materials, weights),
            };
            minimize(&pp, &x0, &self.config.lm)
        } else {
            minimize(&problem, &x0, &self.config.lm)
        };
        let mut full = base.clone();
        for (j, &i) in free.iter().enumerate() {
            full[i] = r.x[j];
        }
        (unpack(&full), r.iterations, r.cost)
    }

    /// Calls `f(point, light, geometry, irradiance, obs)` for every usable sample, light
    /// outer, point inner (the storage order).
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

    /// Objective (1).
    pub fn objective_of(&self, e: &Estimate) -> f64 {
        self.objective(&e.materials, &e.weights)
    }

    fn objective(&self, materials: &[Ward], weights: &[f64]) -> f64 {
        let k = materials.len();
        let mut q = 0.0;
        self.for_usable(&mut |i, g, irr, o| {
            let pred = predict_with(materials, &weights[i * k..(i + 1) * k], g, irr);
            for c in 0..3 {
                let d = pred[c] - o[c] as f64;
                q += d * d;
            }
        });
        q
    }

    /// `support_penalty · σ̂²_rel` (module doc): σ̂²_rel = Σ residual² / Σ obs², the
    /// relative noise level; a point's penalty is this times its mean squared observation
    /// ([`point_penalty`]).
    fn penalty_value(&self, materials: &[Ward], weights: &[f64]) -> f64 {
        let k = materials.len();
        if self.config.support_penalty <= 0.0 || k < 2 {
            return 0.0;
        }
        let mut q = 0.0;
        let mut oo = 0.0;
        self.for_usable(&mut |i, g, irr, o| {
            let pred = predict_with(materials, &weights[i * k..(i + 1) * k], g, irr);
            for c in 0..3 {
                let d = pred[c] - o[c] as f64;
                q += d * d;
                oo += (o[c] as f64) * (o[c] as f64);
            }
        });
        if oo > 0.0 {
            self.config.support_penalty * q / oo
        } else {
            0.0
        }
    }

    /// Step (b): exact per-point NNLS for the weights.
    fn solve_weights(&self, materials: &[Ward], weights: &mut [f64]) {
        let penalty = self.penalty_value(materials, weights);
        self.solve_weights_with(materials, weights, penalty);
    }

    /// Step (b) with a given relative support penalty (as [`Self::penalty_value`]; each
    /// point is charged it times its mean squared observation, [`point_penalty`]).
    fn solve_weights_with(&self, materials: &[Ward], weights: &mut [f64], penalty: f64) {
        let k = materials.len();
        let n = self.points.len();
        // Per point: the upper triangle of G (K(K+1)/2) then h (K), packed.
        let tri = k * (k + 1) / 2;
        let stride = tri + k + 2;
        let mut acc = vec![0.0f64; n * stride];
        self.for_usable(&mut |i, g, irr, o| {
            let mut a = [[0.0f64; 3]; MAX_MATERIALS];
            for (m, w) in materials.iter().enumerate() {
                a[m] = w.radiance(g, irr);
            }
            let row = &mut acc[i * stride..(i + 1) * stride];
            let mut t = 0;
            for m in 0..k {
                for q in m..k {
                    row[t] += a[m][0] * a[q][0] + a[m][1] * a[q][1] + a[m][2] * a[q][2];
                    t += 1;
                }
                row[tri + m] +=
                    a[m][0] * o[0] as f64 + a[m][1] * o[1] as f64 + a[m][2] * o[2] as f64;
            }
            row[tri + k] += o.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>();
            row[tri + k + 1] += 3.0;
        });
        for i in 0..n {
            let row = &acc[i * stride..(i + 1) * stride];
            let mut gm = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
            let mut h = [0.0f64; MAX_MATERIALS];
            let mut t = 0;
            for m in 0..k {
                for q in m..k {
                    gm[m][q] = row[t];
                    gm[q][m] = row[t];
                    t += 1;
                }
                h[m] = row[tri + m];
            }
            let pen = point_penalty(penalty, row[tri + k], row[tri + k + 1]);
            let w = nnls_small(&gm, &h, k, pen);
            weights[i * k..(i + 1) * k].copy_from_slice(&w[..k]);
        }
    }

    /// Initialisation (module doc); returns (materials, weights, LM steps).
    fn initialise(&self, valid_pts: &[bool]) -> (Vec<Ward>, Vec<f64>, u32) {
        let k = self.config.materials;
        let n = self.points.len();
        let nl = self.lights.len();
        let cos_spec =
            libm::cos(self.config.specular_exclusion_deg * core::f64::consts::PI / 180.0);
        let tan2_spec = (1.0 - cos_spec * cos_spec) / (cos_spec * cos_spec);
        // Per-pixel diffuse colour: per-channel median albedo over non-specular samples.
        let mut diffuse = vec![[0.0f64; 3]; n];
        let mut buf: [Vec<f64>; 3] = [
            Vec::with_capacity(nl),
            Vec::with_capacity(nl),
            Vec::with_capacity(nl),
        ];
        let mut all: [Vec<f64>; 3] = [
            Vec::with_capacity(nl),
            Vec::with_capacity(nl),
            Vec::with_capacity(nl),
        ];
        for (i, p) in self.points.iter().enumerate() {
            if !valid_pts[i] {
                continue;
            }
            for c in 0..3 {
                buf[c].clear();
                all[c].clear();
            }
            for (l, light) in self.lights.iter().enumerate() {
                if !self.valid[l * n + i] {
                    continue;
                }
                let Some((g, irr)) = light.at(p) else {
                    continue;
                };
                let o = self.obs[l * n + i];
                let spec = self.config.model == Model::Ward && g.tan2_delta < tan2_spec;
                for c in 0..3 {
                    let e = irr[c] * g.cos_i * core::f64::consts::FRAC_1_PI;
                    if e > 0.0 {
                        let a = o[c] as f64 / e;
                        all[c].push(a);
                        if !spec {
                            buf[c].push(a);
                        }
                    }
                }
            }
            for c in 0..3 {
                let src = if buf[c].is_empty() {
                    &mut all[c]
                } else {
                    &mut buf[c]
                };
                diffuse[i][c] = median(src).max(0.0);
            }
        }
        let idx: Vec<usize> = (0..n).filter(|&i| valid_pts[i]).collect();
        let feats: Vec<[f64; 3]> = idx.iter().map(|&i| chroma_feature(diffuse[i])).collect();
        let cl = kmeans(&feats, k, self.config.seed, 100);
        let mut sums = vec![[0.0f64; 3]; k];
        let mut counts = vec![0usize; k];
        for (j, &i) in idx.iter().enumerate() {
            let g = cl.labels[j];
            counts[g] += 1;
            for c in 0..3 {
                sums[g][c] += diffuse[i][c];
            }
        }
        let mut materials: Vec<Ward> = (0..k)
            .map(|g| {
                let rd = if counts[g] > 0 {
                    sums[g].map(|s| s / counts[g] as f64)
                } else {
                    [0.5; 3]
                };
                Ward {
                    rho_d: rd,
                    rho_s: [0.0; 3],
                    beta: 0.1f64.clamp(self.config.beta_min, self.config.beta_max),
                }
            })
            .collect();
        let mut weights = vec![0.0f64; n * k];
        for (j, &i) in idx.iter().enumerate() {
            let g = cl.labels[j];
            let rd = materials[g].rho_d;
            let nn = dot(rd, rd);
            weights[i * k + g] = if nn > 0.0 {
                (dot(diffuse[i], rd) / nn).max(0.0)
            } else {
                0.0
            };
        }
        let mut lm_steps = 0;
        if self.config.model == Model::Ward {
            // Coarse β grid, ρs per channel by non-negative linear least squares, all
            // materials sharing the grid β; then LM on (ρs, β).
            let grid: [f64; 9] = [0.02, 0.04, 0.07, 0.1, 0.15, 0.22, 0.32, 0.45, 0.65];
            let mut best: Option<(f64, Vec<Ward>)> = None;
            for &b in &grid {
                let b = b.clamp(self.config.beta_min, self.config.beta_max);
                let mut trial = materials.clone();
                for w in trial.iter_mut() {
                    w.beta = b;
                    w.rho_s = [0.0; 3];
                }
                self.solve_rho_s(&mut trial, &weights);
                let q = self.objective(&trial, &weights);
                if best.as_ref().is_none_or(|(bq, _)| q < *bq) {
                    best = Some((q, trial));
                }
            }
            if let Some((_, m)) = best {
                materials = m;
            }
            let free: Vec<usize> = (0..k)
                .flat_map(|m| (3..7).map(move |j| m * 7 + j))
                .collect();
            let (m, it, _) = self.fit_brdf(&materials, &weights, &free);
            materials = m;
            lm_steps += it;
        }
        (materials, weights, lm_steps)
    }

    /// With β and ρd held, ρs is linear: per channel a K×K non-negative least squares on
    /// the residual after the diffuse part.
    fn solve_rho_s(&self, materials: &mut [Ward], weights: &[f64]) {
        let k = materials.len();
        let mut gram = [[[0.0f64; MAX_MATERIALS]; MAX_MATERIALS]; 3];
        let mut rhs = [[0.0f64; MAX_MATERIALS]; 3];
        self.for_usable(&mut |i, g, irr, o| {
            let w = &weights[i * k..(i + 1) * k];
            let mut a = [0.0f64; MAX_MATERIALS];
            let mut diff = [0.0f64; 3];
            for (m, mat) in materials.iter().enumerate() {
                a[m] = w[m] * mat.specular_lobe(g) * g.cos_i;
                for c in 0..3 {
                    diff[c] +=
                        w[m] * mat.rho_d[c] * core::f64::consts::FRAC_1_PI * g.cos_i * irr[c];
                }
            }
            for c in 0..3 {
                let t = o[c] as f64 - diff[c];
                for m in 0..k {
                    let am = a[m] * irr[c];
                    rhs[c][m] += am * t;
                    for q in 0..k {
                        gram[c][m][q] += am * a[q] * irr[c];
                    }
                }
            }
        });
        for c in 0..3 {
            let s = nnls_small(&gram[c], &rhs[c], k, 0.0);
            for m in 0..k {
                materials[m].rho_s[c] = s[m];
            }
        }
    }
}

/// A point's support penalty: the relative one times the point's mean squared
/// observation (`oo` summed over `count` sample channels).
fn point_penalty(rel: f64, oo: f64, count: f64) -> f64 {
    if count > 0.0 {
        rel * oo / count
    } else {
        0.0
    }
}

fn predict_with(materials: &[Ward], w: &[f64], g: &Geometry, irr: [f64; 3]) -> [f64; 3] {
    let mut out = [0.0; 3];
    for (m, mat) in materials.iter().enumerate() {
        if w[m] == 0.0 {
            continue;
        }
        let r = mat.radiance(g, irr);
        for c in 0..3 {
            out[c] += w[m] * r[c];
        }
    }
    out
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn pack(materials: &[Ward]) -> Vec<f64> {
    let mut x = Vec::with_capacity(materials.len() * 7);
    for m in materials {
        x.extend_from_slice(&m.rho_d);
        x.extend_from_slice(&m.rho_s);
        x.push(m.beta);
    }
    x
}

fn unpack(x: &[f64]) -> Vec<Ward> {
    x.chunks_exact(7)
        .map(|c| Ward {
            rho_d: [c[0], c[1], c[2]],
            rho_s: [c[3], c[4], c[5]],
            beta: c[6],
        })
        .collect()
}

/// Scale convention (module doc).
fn normalise_scale(materials: &mut [Ward], weights: &mut [f64], valid_pts: &[bool], k: usize) {
    let mut col: Vec<f64> = Vec::with_capacity(valid_pts.len());
    for m in 0..k {
        col.clear();
        col.extend(
            valid_pts
                .iter()
                .enumerate()
                .filter(|(_, &v)| v)
                .map(|(i, _)| weights[i * k + m]),
        );
        if col.is_empty() {
            continue;
        }
        col.sort_by(|a, b| a.total_cmp(b));
        let rank = libm::ceil(0.995 * col.len() as f64) as usize;
        let mut s = col[rank.clamp(1, col.len()) - 1];
        if s <= 0.0 {
            s = col[col.len() - 1];
        }
        if s <= 0.0 || !s.is_finite() {
            continue;
        }
        for (i, &v) in valid_pts.iter().enumerate() {
            if v {
                weights[i * k + m] /= s;
            }
        }
        for c in 0..3 {
            materials[m].rho_d[c] *= s;
            materials[m].rho_s[c] *= s;
        }
    }
}

/// Exact NNLS `min γᵀGγ − 2hᵀγ, γ ≥ 0` for K ≤ [`MAX_MATERIALS`] by enumerating the
/// active sets (2^K small solves): the best feasible unconstrained solution on a support is
/// the global optimum of this convex problem.
fn nnls_small(
    g: &[[f64; MAX_MATERIALS]; MAX_MATERIALS],
    h: &[f64; MAX_MATERIALS],
    k: usize,
    penalty: f64,
) -> [f64; MAX_MATERIALS] {
    let mut best = [0.0f64; MAX_MATERIALS];
    let mut best_q = 0.0; // γ = 0
    for mask in 1u32..(1u32 << k) {
        let idx: heapless::Vec<usize, MAX_MATERIALS> =
            (0..k).filter(|&m| mask & (1 << m) != 0).collect();
        let s = idx.len();
        let mut a = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
        let mut b = [0.0f64; MAX_MATERIALS];
        for (r, &i) in idx.iter().enumerate() {
            b[r] = h[i];
            for (q, &j) in idx.iter().enumerate() {
                a[r][q] = g[i][j];
            }
        }
        let Some(x) = solve_spd(&mut a, &mut b, s) else {
            continue;
        };
        if x[..s].iter().any(|&v| v < 0.0 || !v.is_finite()) {
            continue;
        }
        // q = γᵀGγ − 2hᵀγ = −hᵀγ at the support's optimum.
        let mut q = 0.0;
        for r in 0..s {
            q -= b[r] * x[r];
        }
        let q = q + penalty * s as f64;
        if q < best_q {
            best_q = q;
            best = [0.0; MAX_MATERIALS];
            for (r, &i) in idx.iter().enumerate() {
                best[i] = x[r];
            }
        }
    }
    best
}

/// Cholesky solve of an s×s symmetric positive definite system; `None` if not (numerically)
/// positive definite.
fn solve_spd(
    a: &mut [[f64; MAX_MATERIALS]; MAX_MATERIALS],
    b: &mut [f64; MAX_MATERIALS],
    s: usize,
) -> Option<[f64; MAX_MATERIALS]> {
    let rhs = *b;
    let scale = (0..s).map(|i| a[i][i]).fold(0.0f64, f64::max);
    if scale <= 0.0 {
        return None;
    }
    for j in 0..s {
        let mut d = a[j][j];
        for q in 0..j {
            d -= a[j][q] * a[j][q];
        }
        if d <= 1e-13 * scale {
            return None;
        }
        let d = libm::sqrt(d);
        a[j][j] = d;
        for i in j + 1..s {
            let mut v = a[i][j];
            for q in 0..j {
                v -= a[i][q] * a[j][q];
            }
            a[i][j] = v / d;
        }
    }
    let mut y = [0.0f64; MAX_MATERIALS];
    for i in 0..s {
        let mut v = rhs[i];
        for q in 0..i {
            v -= a[i][q] * y[q];
        }
        y[i] = v / a[i][i];
    }
    let mut x = [0.0f64; MAX_MATERIALS];
    for i in (0..s).rev() {
        let mut v = y[i];
        for q in i + 1..s {
            v -= a[q][i] * x[q];
        }
        x[i] = v / a[i][i];
    }
    *b = rhs;
    Some(x)
}

/// Step (a) as an LM problem: residuals `Σ_m γ_{p,m} L_c(α_m) − I` over usable samples,
/// parameters the `free` entries of the 7K vector `base`.
struct BrdfProblem<'a> {
    fitter: &'a Fitter,
    weights: &'a [f64],
    base: &'a [f64],
    free: &'a [usize],
}

impl BrdfProblem<'_> {
    fn full(&self, x: &[f64]) -> Vec<Ward> {
        let mut f = self.base.to_vec();
        for (j, &i) in self.free.iter().enumerate() {
            f[i] = x[j];
        }
        unpack(&f)
    }
}

impl Residuals for BrdfProblem<'_> {
    fn params(&self) -> usize {
        self.free.len()
    }

    fn for_each(&self, x: &[f64], row: &mut dyn FnMut(f64, &[f64])) {
        let mats = self.full(x);
        let k = mats.len();
        let nfull = 7 * k;
        // Map full index → free slot.
        let mut slot = vec![usize::MAX; nfull];
        for (j, &i) in self.free.iter().enumerate() {
            slot[i] = j;
        }
        let mut grad = vec![0.0f64; self.free.len()];
        let lambert = self.fitter.config.model == Model::Lambert;
        self.fitter.for_usable(&mut |i, g, irr, o| {
            let w = &self.weights[i * k..(i + 1) * k];
            let mut rg = [None; MAX_MATERIALS];
            for (m, mat) in mats.iter().enumerate() {
                if w[m] != 0.0 {
                    rg[m] = Some(if lambert {
                        let r = mat.radiance(g, irr);
                        crate::ward::RadianceGrad {
                            value: r,
                            d_rho_d: core::array::from_fn(|c| {
                                irr[c] * g.cos_i * core::f64::consts::FRAC_1_PI
                            }),
                            d_rho_s: [0.0; 3],
                            d_beta: [0.0; 3],
                        }
                    } else {
                        mat.radiance_grad(g, irr)
                    });
                }
            }
            for c in 0..3 {
                let mut pred = 0.0;
                grad.iter_mut().for_each(|v| *v = 0.0);
                for m in 0..k {
                    let Some(r) = rg[m] else { continue };
                    pred += w[m] * r.value[c];
                    let base = m * 7;
                    let s = slot[base + c];
                    if s != usize::MAX {
                        grad[s] = w[m] * r.d_rho_d[c];
                    }
                    let s = slot[base + 3 + c];
                    if s != usize::MAX {
                        grad[s] = w[m] * r.d_rho_s[c];
                    }
                    let s = slot[base + 6];
                    if s != usize::MAX {
                        grad[s] = w[m] * r.d_beta[c];
                    }
                }
                row(pred - o[c] as f64, &grad);
            }
        });
    }

    fn project(&self, x: &mut [f64]) {
        let (lo, hi) = (self.fitter.config.beta_min, self.fitter.config.beta_max);
        for (j, &i) in self.free.iter().enumerate() {
            x[j] = if i % 7 == 6 {
                x[j].clamp(lo, hi)
            } else {
                x[j].max(0.0)
            };
        }
    }

    fn cost(&self, x: &[f64]) -> f64 {
        self.fitter.objective(&self.full(x), self.weights)
    }
}

/// Step (a) by variable projection (Golub–Pereyra with Kaufman's Jacobian): for each trial
/// α every pixel's weights are re-solved (penalised NNLS, support fixed per evaluation), the
/// residual is `A_p(α)γ_p(α) − I_p`, and its Jacobian row is the fixed-γ row projected off
/// the span of the pixel's active material columns: `J_p = (I − A_S G_S⁻¹ A_Sᵀ) B_p`. Rows
/// are produced pixel by pixel from a per-pixel buffer; no global Jacobian is stored.
struct ProjectedProblem<'a> {
    inner: BrdfProblem<'a>,
    /// Relative support penalty ([`Fitter::penalty_value`], per point [`point_penalty`]).
    penalty: f64,
}

impl ProjectedProblem<'_> {
    /// Visits each point with its usable samples: `f(point, samples)`.
    fn per_point(&self, mats: &[Ward], f: &mut PointVisitor<'_>) {
        let ft = self.inner.fitter;
        let n = ft.points.len();
        let mut buf = Vec::with_capacity(ft.lights.len());
        let _ = mats;
        for (i, p) in ft.points.iter().enumerate() {
            buf.clear();
            for (l, light) in ft.lights.iter().enumerate() {
                if !ft.valid[l * n + i] {
                    continue;
                }
                if let Some((g, irr)) = light.at(p) {
                    buf.push((g, irr, ft.obs[l * n + i]));
                }
            }
            if !buf.is_empty() {
                f(i, &buf);
            }
        }
    }
}

impl Residuals for ProjectedProblem<'_> {
    fn params(&self) -> usize {
        self.inner.free.len()
    }

    fn for_each(&self, x: &[f64], row: &mut dyn FnMut(f64, &[f64])) {
        let mats = self.inner.full(x);
        let k = mats.len();
        let nf = self.inner.free.len();
        let mut slot = vec![usize::MAX; 7 * k];
        for (j, &i) in self.inner.free.iter().enumerate() {
            slot[i] = j;
        }
        let lambert = self.inner.fitter.config.model == Model::Lambert;
        let mut rgs: Vec<[crate::ward::RadianceGrad; MAX_MATERIALS]> = Vec::new();
        let mut brow = vec![0.0f64; nf];
        let mut jrow = vec![0.0f64; nf];
        self.per_point(&mats, &mut |_i, samples| {
            rgs.clear();
            let mut gm = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
            let mut h = [0.0f64; MAX_MATERIALS];
            for (g, irr, o) in samples {
                let mut r = [crate::ward::RadianceGrad {
                    value: [0.0; 3],
                    d_rho_d: [0.0; 3],
                    d_rho_s: [0.0; 3],
                    d_beta: [0.0; 3],
                }; MAX_MATERIALS];
                for (m, mat) in mats.iter().enumerate() {
                    r[m] = mat.radiance_grad(g, *irr);
                    if lambert {
                        r[m].d_rho_s = [0.0; 3];
                        r[m].d_beta = [0.0; 3];
                    }
                }
                for c in 0..3 {
                    for m in 0..k {
                        h[m] += r[m].value[c] * o[c] as f64;
                        for q in 0..k {
                            gm[m][q] += r[m].value[c] * r[q].value[c];
                        }
                    }
                }
                rgs.push(r);
            }
            let oo: f64 = samples
                .iter()
                .map(|(_, _, o)| o.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>())
                .sum();
            let pen = point_penalty(self.penalty, oo, (3 * samples.len()) as f64);
            let gamma = nnls_small(&gm, &h, k, pen);
            let act: heapless::Vec<usize, MAX_MATERIALS> =
                (0..k).filter(|&m| gamma[m] > 0.0).collect();
            let s = act.len();
            // D = G_S⁻¹ C, C = A_Sᵀ B (s × nf), accumulated over this pixel's rows.
            let mut cmat = vec![0.0f64; s * nf];
            for (si, (_, _, _)) in samples.iter().enumerate() {
                let r = &rgs[si];
                for c in 0..3 {
                    fill_row(&mut brow, r, &gamma, k, c, &slot);
                    for (a, &m) in act.iter().enumerate() {
                        let av = r[m].value[c];
                        for j in 0..nf {
                            cmat[a * nf + j] += av * brow[j];
                        }
                    }
                }
            }
            let mut dmat = vec![0.0f64; s * nf];
            if s > 0 {
                let mut gs = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
                for (a, &m) in act.iter().enumerate() {
                    for (b, &q) in act.iter().enumerate() {
                        gs[a][b] = gm[m][q];
                    }
                }
                for j in 0..nf {
                    let mut rhs = [0.0f64; MAX_MATERIALS];
                    for a in 0..s {
                        rhs[a] = cmat[a * nf + j];
                    }
                    let mut gcopy = gs;
                    if let Some(sol) = solve_spd(&mut gcopy, &mut rhs, s) {
                        for a in 0..s {
                            dmat[a * nf + j] = sol[a];
                        }
                    }
                }
            }
            for (si, (_, _, o)) in samples.iter().enumerate() {
                let r = &rgs[si];
                for c in 0..3 {
                    fill_row(&mut brow, r, &gamma, k, c, &slot);
                    let mut pred = 0.0;
                    for m in 0..k {
                        pred += gamma[m] * r[m].value[c];
                    }
                    for j in 0..nf {
                        let mut v = brow[j];
                        for (a, &m) in act.iter().enumerate() {
                            v -= r[m].value[c] * dmat[a * nf + j];
                        }
                        jrow[j] = v;
                    }
                    row(pred - o[c] as f64, &jrow);
                }
            }
        });
    }

    fn project(&self, x: &mut [f64]) {
        self.inner.project(x)
    }

    fn cost(&self, x: &[f64]) -> f64 {
        let mats = self.inner.full(x);
        let k = mats.len();
        let mut total = 0.0;
        self.per_point(&mats, &mut |_i, samples| {
            let mut gm = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
            let mut h = [0.0f64; MAX_MATERIALS];
            let mut oo = 0.0;
            for (g, irr, o) in samples {
                let mut a = [[0.0f64; 3]; MAX_MATERIALS];
                for (m, mat) in mats.iter().enumerate() {
                    a[m] = mat.radiance(g, *irr);
                }
                for c in 0..3 {
                    oo += (o[c] as f64) * (o[c] as f64);
                    for m in 0..k {
                        h[m] += a[m][c] * o[c] as f64;
                        for q in 0..k {
                            gm[m][q] += a[m][c] * a[q][c];
                        }
                    }
                }
            }
            let pen = point_penalty(self.penalty, oo, (3 * samples.len()) as f64);
            let gamma = nnls_small(&gm, &h, k, pen);
            // ‖Aγ − I‖² = γᵀGγ − 2hᵀγ + IᵀI.
            let mut q = oo;
            for m in 0..k {
                q -= 2.0 * h[m] * gamma[m];
                for p in 0..k {
                    q += gamma[m] * gm[m][p] * gamma[p];
                }
            }
            total += q.max(0.0);
        });
        total
    }
}

/// The fixed-γ Jacobian row of channel `c` of one sample into `out` (free-parameter slots).
fn fill_row(
    out: &mut [f64],
    r: &[crate::ward::RadianceGrad; MAX_MATERIALS],
    gamma: &[f64; MAX_MATERIALS],
    k: usize,
    c: usize,
    slot: &[usize],
) {
    out.iter_mut().for_each(|v| *v = 0.0);
    for m in 0..k {
        let w = gamma[m];
        let base = m * 7;
        let s = slot[base + c];
        if s != usize::MAX {
            out[s] = w * r[m].d_rho_d[c];
        }
        let s = slot[base + 3 + c];
        if s != usize::MAX {
            out[s] = w * r[m].d_rho_s[c];
        }
        let s = slot[base + 6];
        if s != usize::MAX {
            out[s] += w * r[m].d_beta[c];
        }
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
    fn nnls_small_matches_known_solutions() {
        let mut g = [[0.0; MAX_MATERIALS]; MAX_MATERIALS];
        g[0][0] = 2.0;
        g[1][1] = 1.0;
        g[0][1] = 0.5;
        g[1][0] = 0.5;
        // Unconstrained optimum (1, −1) is infeasible: best is γ1 = 0, γ0 = h0/g00.
        let mut h = [0.0; MAX_MATERIALS];
        h[0] = 2.0 - 0.5; // G (1, −1)
        h[1] = 0.5 - 1.0;
        let x = nnls_small(&g, &h, 2, 0.0);
        assert!((x[0] - h[0] / 2.0).abs() < 1e-12 && x[1] == 0.0, "{x:?}");
        // Feasible optimum is returned as is.
        h[0] = 2.0 * 0.3 + 0.5 * 0.7;
        h[1] = 0.5 * 0.3 + 0.7;
        let x = nnls_small(&g, &h, 2, 0.0);
        assert!(
            (x[0] - 0.3).abs() < 1e-12 && (x[1] - 0.7).abs() < 1e-12,
            "{x:?}"
        );
    }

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
