//! Uncertainty of the current estimate ([`Fitter::covariance`]): the covariance of the 7K
//! BRDF parameters and, from it, a standard deviation for every weight
//! ([`Fitter::weight_sigma`]), from the linearisation of the variable-projection problem
//! at the solution.
//!
//! What is computed, at the estimate (α, γ) under the scale convention:
//! - **BRDF information.** `H = Σ J_iᵀ J_i` over the BRDF points (the subset when capped),
//!   with `J_i` the Kaufman-projected rows of step (a) (`brdf.rs`), each point's support
//!   (active set) taken from the estimate's weights. `H` is singular along each material's
//!   scale direction `n_m = (ρd_m, ρs_m, 0)` (objective (1) cannot tell `γ·α` from
//!   `(sγ)·(α/s)`); the parameter covariance is formed with the generalised inverse
//!   `H⁺ = (P H P)⁺`, `P` the projector off the `n_m`.
//! - **Noise.** [`NoiseModel::Uniform`]: one variance for every sample channel,
//!   `σ̂² = Σ r² / (n − p)`, `n` the sample channels of the BRDF points, `p = 7K + Σ_p |S_p| −
//!   K` (the BRDF parameters, each point's active weights, less the K scale
//!   redundancies); covariance `σ̂² H⁺`. [`NoiseModel::PerSample`]: each sample channel's
//!   own variance estimated by `r_i² / (1 − h_i)` (`h_i` its leverage in its point's
//!   weight solve, HC2), covariance `H⁺ (Σ J_iᵀ J_i r_i² / (1 − h_i)) H⁺` (the sandwich);
//!   right when the noise is not the same everywhere (relative noise: the highlights
//!   that set ρs and β are the noisiest samples).
//! - **Gauge.** The delivered ρ's are `α_m · s_m`, `s_m` the 99.5th percentile of material
//!   m's weights over the valid points. To first order `δ log s_m = u_m · δα + e_m`: `u_m`
//!   the mean, over the points that may hold the percentile (|γ_{p,m} − s| ≤ 3 σ of their
//!   own weight noise), of `∂ log γ_{p,m} / ∂α = −(G_S⁻¹ A_Sᵀ B_p)_m / γ_{p,m}`; `e_m` the
//!   percentile's own sampling noise, its variance the exact bootstrap variance of that
//!   order statistic of the valid points' weights (Maritz–Jarrett: no resampling, no
//!   bandwidth; where the top weights differ in truth, not only by noise, it
//!   over-states). The delivered parameters' covariance
//!   is `T C Tᵀ + Σ_m var(e_m) n_m n_mᵀ` with `T = I + Σ_m n_m u_mᵀ`; `T n_m = 0`, so the
//!   result does not depend on which generalised inverse C was formed with.
//! - **Weights.** Per point and active material, `var γ_{p,m} = (G_S⁻¹ A_Sᵀ Σ A_S G_S⁻¹)_mm`
//!   (the point's own noise, Σ as the noise model) `+ g C gᵀ` with `g = −(G_S⁻¹ A_Sᵀ B_p)_m −
//!   γ_{p,m} u_m` (the BRDF uncertainty, in the gauge) `+ γ²_{p,m} var(e_m)`. The point's
//!   own noise and the BRDF estimate are uncorrelated under uniform noise (the projected
//!   rows are orthogonal to the point's material columns); with per-sample noise their
//!   covariance is one point's share of the BRDF information, O(1 / points), and is
//!   dropped.
//!   Weights outside the support (0) get σ 0: the linearisation says nothing about them.
//!
//! Limits: a linearisation at the estimate (the support of every point held, bounds not
//! active: a β at [`super::FitConfig::beta_min`] or `beta_max`, or a ρ at 0, makes its σ
//! meaningless); Kaufman's rows drop a term proportional to the residual, so `H` is the
//! Gauss–Newton information. The calibration against the spread over noise seeds is in
//! `tests/fit.rs` (`sigma_matches_the_spread_over_seeds`) and `docs/fit.md`.

// Index loops over parallel small arrays (channels, materials, parameters) read clearer
// than zipped iterators in this numeric code.
#![allow(clippy::needless_range_loop)]

use super::weights::solve_spd;
use super::{Estimate, Fitter, Model, MAX_MATERIALS};
use crate::par;
use crate::ward::{Geometry, RadianceGrad, Ward};
use alloc::vec;
use alloc::vec::Vec;
use nalgebra::DMatrix;

/// Largest number of BRDF parameters.
pub(super) const NF_MAX: usize = 7 * MAX_MATERIALS;

/// The upper tail of the scale convention's percentile (99.5th).
const SCALE_TAIL: f64 = 0.005;

/// How the noise variance of the samples is estimated (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum NoiseModel {
    /// One variance for every sample channel, `Σ r² / (n − p)`.
    Uniform,
    /// Each sample channel's own variance from its squared residual (HC2 sandwich).
    PerSample,
}

/// The uncertainty of an estimate (module doc of `covariance.rs`; [`Fitter::covariance`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Covariance {
    /// Number of materials K.
    pub materials: usize,
    /// Covariance of the 7K BRDF parameters under the scale convention, row-major 7K × 7K,
    /// parameter `7m + j` with j = 0..3 ρd (r, g, b), 3..6 ρs, 6 β. Rows and columns of
    /// parameters the model does not fit ([`Model::Lambert`]'s ρs and β) are 0.
    pub brdf: Vec<f64>,
    /// The Gauss–Newton information `Σ J_iᵀ J_i` of the projected rows over the BRDF points,
    /// row-major 7K × 7K as [`Covariance::brdf`], unscaled by any noise (singular along each
    /// material's scale direction): what a new light's rows would add to.
    pub information: Vec<f64>,
    /// The uniform noise variance estimate `Σ r² / (n − p)` (reported with either model).
    pub noise_variance: f64,
    /// Its degrees of freedom `n − p`.
    pub dof: f64,
    /// Per material, the variance of the relative scale `log s_m` from the percentile's own
    /// sampling noise (`var(e_m)`, included in [`Covariance::brdf`]).
    pub scale_variance: Vec<f64>,
    /// The noise model used.
    pub noise: NoiseModel,
    /// The gauge's first-order term `u` (K × nf, free parameters), for predictions
    /// ([`Fitter::design`]).
    pub(super) gauge: Vec<f64>,
    /// The sandwich's meat over the BRDF points (nf × nf, free parameters).
    pub(super) meat: Vec<f64>,
    /// The covariance of the free parameters before the gauge (nf × nf, row-major), which
    /// every weight's σ needs ([`Fitter::weight_sigma`]).
    pub(super) ctheta: Vec<f64>,
    /// The samples' noise variance as a function of the predicted radiance `p`,
    /// `a + b p²` (least squares on each sample's `r² / (1 − h)`; both ≥ 0), for
    /// predictions.
    pub(super) noise_curve: [f64; 2],
}

/// Standard deviations of one material's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaterialSigma {
    /// σ of ρd per channel.
    pub rho_d: [f64; 3],
    /// σ of ρs per channel.
    pub rho_s: [f64; 3],
    /// σ of β.
    pub beta: f64,
}

impl Covariance {
    /// The standard deviations of material `m`'s parameters (square roots of the
    /// diagonal), `None` if there is no such material.
    pub fn sigma(&self, m: usize) -> Option<MaterialSigma> {
        if m >= self.materials {
            return None;
        }
        let n = 7 * self.materials;
        let s = |j: usize| libm::sqrt(self.brdf[(7 * m + j) * n + 7 * m + j].max(0.0));
        Some(MaterialSigma {
            rho_d: [s(0), s(1), s(2)],
            rho_s: [s(3), s(4), s(5)],
            beta: s(6),
        })
    }
}

/// One point's linearisation at the estimate.
pub(super) struct PixelLin {
    pub(super) act: heapless::Vec<usize, MAX_MATERIALS>,
    /// G_S⁻¹ (s × s).
    pub(super) ginv: [[f64; MAX_MATERIALS]; MAX_MATERIALS],
    /// D = G_S⁻¹ A_Sᵀ B (s × nf) = −∂γ_S/∂α.
    pub(super) d: [[f64; NF_MAX]; MAX_MATERIALS],
    /// A_Sᵀ diag(r² / (1 − h)) A_S (s × s).
    meat: [[f64; MAX_MATERIALS]; MAX_MATERIALS],
    /// G_S = A_Sᵀ A_S (s × s): what a new light's rows add to (`design.rs`).
    pub(super) g: [[f64; MAX_MATERIALS]; MAX_MATERIALS],
    /// C = A_Sᵀ B (s × nf).
    pub(super) c: [[f64; NF_MAX]; MAX_MATERIALS],
}

impl PixelLin {
    /// The point's own noise covariance of its active weights, `G⁻¹ (σ² G or meat) G⁻¹`.
    fn noise_cov(&self, noise: NoiseModel, sigma2: f64) -> [[f64; MAX_MATERIALS]; MAX_MATERIALS] {
        let s = self.act.len();
        let mut out = [[0.0; MAX_MATERIALS]; MAX_MATERIALS];
        match noise {
            NoiseModel::Uniform => {
                for a in 0..s {
                    for b in 0..s {
                        out[a][b] = sigma2 * self.ginv[a][b];
                    }
                }
            }
            NoiseModel::PerSample => {
                for a in 0..s {
                    for b in 0..s {
                        let mut v = 0.0;
                        for x in 0..s {
                            for y in 0..s {
                                v += self.ginv[a][x] * self.meat[x][y] * self.ginv[y][b];
                            }
                        }
                        out[a][b] = v;
                    }
                }
            }
        }
        out
    }
}

/// What [`Fitter::linearise`] calls per usable sample channel: `(J_i, r_i, h_i, p_i)`.
pub(super) type SampleRow<'a> = dyn FnMut(&[f64], f64, f64, f64) + 'a;

/// Sums of the pass over the BRDF points.
struct Information {
    h: Vec<f64>,
    meat: Vec<f64>,
    sq_res: f64,
    rows: f64,
    weights: f64,
    /// Sums for the noise model `r²/(1 − h) ≈ a + b p²`: n, Σx, Σx², Σy, Σxy (x = p²).
    noise: [f64; 5],
}

impl Fitter {
    /// The uncertainty of the current estimate (module doc of `covariance.rs`), `None`
    /// before the first estimate or when the information matrix cannot be inverted off
    /// the scale directions (too few samples for the parameters). Costs about two
    /// normal-equation passes of step (a) plus three weight passes; computed on demand,
    /// never during the fit.
    pub fn covariance(&self, noise: NoiseModel) -> Option<Covariance> {
        let e = self.estimate.as_ref()?;
        self.covariance_of(e, noise)
    }

    /// [`Fitter::covariance`] of a given estimate of this fitter's data.
    pub fn covariance_of(&self, e: &Estimate, noise: NoiseModel) -> Option<Covariance> {
        let k = self.config.materials;
        let n = self.points.len();
        if e.materials.len() != k || e.weights.len() != n * k {
            return None;
        }
        let (nf, free, slot) = self.free_parameters();
        let mats = &e.materials;
        let w = &e.weights;

        // 1. The information over the BRDF points.
        let pts = self.brdf_subset();
        let info = self.information(mats, w, &pts, &slot, nf);
        let dof = info.rows - (nf as f64 + info.weights - k as f64);
        if dof.is_nan() || dof <= 0.0 {
            return None;
        }
        let sigma2 = info.sq_res / dof;

        // 2. Each point's own weight noise, and the percentile of each material.
        let valid = self.valid_points();
        let mut own_sd = vec![0.0f64; n * k];
        par::fill(&mut own_sd, k, n, |range, out| {
            let start = range.start;
            let mut buf = Buffers::default();
            for i in range {
                if let Some(px) =
                    self.linearise(i, mats, w, &slot, nf, &mut buf, &mut |_, _, _, _| {})
                {
                    let cov = px.noise_cov(noise, sigma2);
                    for (a, &m) in px.act.iter().enumerate() {
                        out[(i - start) * k + m] = libm::sqrt(cov[a][a].max(0.0));
                    }
                }
            }
        });
        let mut scale = vec![0.0f64; k];
        let mut scale_variance = vec![0.0f64; k];
        for m in 0..k {
            let mut col: Vec<f64> = (0..n).filter(|&i| valid[i]).map(|i| w[i * k + m]).collect();
            if col.is_empty() {
                continue;
            }
            col.sort_by(|a, b| a.total_cmp(b));
            let rank = libm::ceil((1.0 - SCALE_TAIL) * col.len() as f64) as usize;
            let mut r = rank.clamp(1, col.len());
            let mut s = col[r - 1];
            if s <= 0.0 {
                r = col.len();
                s = col[r - 1];
            }
            scale[m] = s;
            // The percentile's own sampling variance: the exact bootstrap variance of that
            // order statistic (no resampling, no bandwidth).
            if s > 0.0 {
                scale_variance[m] = order_statistic_bootstrap_variance(&col, r) / (s * s);
            }
        }
        let near = |i: usize, m: usize| {
            let sd = own_sd[i * k + m];
            valid[i]
                && sd > 0.0
                && w[i * k + m] > 0.0
                && (w[i * k + m] - scale[m]).abs() <= 3.0 * sd
        };

        // 3. u_m: the mean ∂ log γ_{p,m}/∂α over the points that may hold the percentile.
        let parts = par::map(par::blocks(n), |b| {
            let mut sum = vec![0.0f64; k * nf + k];
            let mut buf = Buffers::default();
            for i in par::block_range(b, n) {
                if !(0..k).any(|m| near(i, m)) {
                    continue;
                }
                if let Some(px) =
                    self.linearise(i, mats, w, &slot, nf, &mut buf, &mut |_, _, _, _| {})
                {
                    for (a, &m) in px.act.iter().enumerate() {
                        if near(i, m) {
                            let g = w[i * k + m];
                            for j in 0..nf {
                                sum[m * nf + j] -= px.d[a][j] / g;
                            }
                            sum[k * nf + m] += 1.0;
                        }
                    }
                }
            }
            sum
        });
        let mut u = vec![0.0f64; k * nf];
        let mut cnt = vec![0.0f64; k];
        for p in parts {
            for (o, v) in u.iter_mut().zip(&p[..k * nf]) {
                *o += v;
            }
            for m in 0..k {
                cnt[m] += p[k * nf + m];
            }
        }
        for m in 0..k {
            if cnt[m] > 0.0 {
                for j in 0..nf {
                    u[m * nf + j] /= cnt[m];
                }
            }
        }

        // 4. The parameter covariance: a generalised inverse off the scale directions, the
        // noise model, then the gauge.
        let nraw = scale_directions(mats, &slot, nf);
        let h = DMatrix::from_row_slice(nf, nf, &info.h);
        let spread = match noise {
            NoiseModel::Uniform => Spread::Uniform(sigma2),
            NoiseModel::PerSample => Spread::Sandwich(DMatrix::from_row_slice(nf, nf, &info.meat)),
        };
        let (ctheta, cstar) = gauge_covariance(&h, &nraw, &u, &scale_variance, &spread)?;
        let full = 7 * k;
        let mut brdf = vec![0.0f64; full * full];
        let mut information = vec![0.0f64; full * full];
        for a in 0..nf {
            for b in 0..nf {
                brdf[free[a] * full + free[b]] = cstar[(a, b)];
                information[free[a] * full + free[b]] = info.h[a * nf + b];
            }
        }

        Some(Covariance {
            materials: k,
            brdf,
            information,
            noise_variance: sigma2,
            dof,
            scale_variance,
            noise,
            gauge: u,
            meat: info.meat,
            ctheta: (0..nf)
                .flat_map(|x| (0..nf).map(move |y| (x, y)))
                .map(|(x, y)| ctheta[(x, y)])
                .collect(),
            noise_curve: noise_curve(&info.noise, sigma2),
        })
    }

    /// The standard deviation of every weight of the current estimate, `points × K` as
    /// [`Estimate::weights`]; 0 where the weight is 0 (outside the point's support) or the
    /// point has no usable sample. `cov` is this estimate's [`Fitter::covariance`]. A pass
    /// over every point of its own, apart from the covariance, so a caller that needs the
    /// BRDFs' σ's first (`material.json`) has them without waiting for this. `None` without
    /// an estimate, or when `cov` is another model's.
    pub fn weight_sigma(&self, cov: &Covariance) -> Option<Vec<f64>> {
        self.weight_sigma_of(self.estimate.as_ref()?, cov)
    }

    /// [`Fitter::weight_sigma`] of a given estimate, `cov` its [`Fitter::covariance_of`].
    pub fn weight_sigma_of(&self, e: &Estimate, cov: &Covariance) -> Option<Vec<f64>> {
        let k = self.config.materials;
        let n = self.points.len();
        let (nf, _, slot) = self.free_parameters();
        if e.materials.len() != k
            || e.weights.len() != n * k
            || cov.materials != k
            || cov.ctheta.len() != nf * nf
            || cov.gauge.len() != k * nf
            || cov.scale_variance.len() != k
        {
            return None;
        }
        let (mats, w) = (&e.materials, &e.weights);
        let (noise, sigma2) = (cov.noise, cov.noise_variance);
        let (u, ctheta, scale_variance) = (&cov.gauge, &cov.ctheta, &cov.scale_variance);
        // Every weight's σ: its own noise, the BRDFs' (in the gauge), the percentile's.
        let mut weight_sigma = vec![0.0f64; n * k];
        par::fill(&mut weight_sigma, k, n, |range, out| {
            let start = range.start;
            let mut buf = Buffers::default();
            let mut g = [0.0f64; NF_MAX];
            for i in range {
                let Some(px) =
                    self.linearise(i, mats, w, &slot, nf, &mut buf, &mut |_, _, _, _| {})
                else {
                    continue;
                };
                let cov = px.noise_cov(noise, sigma2);
                for (a, &m) in px.act.iter().enumerate() {
                    let gm = w[i * k + m];
                    for j in 0..nf {
                        g[j] = -px.d[a][j] - gm * u[m * nf + j];
                    }
                    let mut v = cov[a][a] + gm * gm * scale_variance[m];
                    for x in 0..nf {
                        let mut row = 0.0;
                        for y in 0..nf {
                            row += ctheta[x * nf + y] * g[y];
                        }
                        v += g[x] * row;
                    }
                    out[(i - start) * k + m] = libm::sqrt(v.max(0.0));
                }
            }
        });
        Some(weight_sigma)
    }

    /// The number of free BRDF parameters nf, each one's index in the 7K, and each of the
    /// 7K's slot among the free ones (`usize::MAX`: not fitted).
    pub(super) fn free_parameters(&self) -> (usize, Vec<usize>, [usize; NF_MAX]) {
        let nf = self.config.materials * self.params_per_material();
        let free: Vec<usize> = (0..nf).map(|i| self.full_index(i)).collect();
        let mut slot = [usize::MAX; NF_MAX];
        for (j, &i) in free.iter().enumerate() {
            slot[i] = j;
        }
        (nf, free, slot)
    }

    /// The BRDF points the information is summed over: every ⌈n / cap⌉-th point when there
    /// are more than [`super::FitConfig::brdf_points`], as the fit's subset.
    pub(super) fn brdf_subset(&self) -> Vec<usize> {
        let (n, cap) = (self.points.len(), self.config.brdf_points);
        if cap == 0 || n <= cap {
            (0..n).collect()
        } else {
            (0..n).step_by(n.div_ceil(cap)).collect()
        }
    }

    /// `H = Σ JᵀJ`, the HC2 meat, Σ r², the row count and Σ |S_p| over `pts`.
    fn information(
        &self,
        mats: &[Ward],
        w: &[f64],
        pts: &[usize],
        slot: &[usize; NF_MAX],
        nf: usize,
    ) -> Information {
        let parts = par::map(par::blocks(pts.len()), |b| {
            let mut out = Information {
                h: vec![0.0; nf * nf],
                meat: vec![0.0; nf * nf],
                sq_res: 0.0,
                rows: 0.0,
                weights: 0.0,
                noise: [0.0; 5],
            };
            let mut buf = Buffers::default();
            for &i in &pts[par::block_range(b, pts.len())] {
                let (h, meat, sq, rows) =
                    (&mut out.h, &mut out.meat, &mut out.sq_res, &mut out.rows);
                let noise = &mut out.noise;
                let px = self.linearise(i, mats, w, slot, nf, &mut buf, &mut |j, r, lev, p| {
                    *sq += r * r;
                    *rows += 1.0;
                    let wr = r * r / (1.0 - lev).max(1e-3);
                    let x = p * p;
                    for (s, v) in noise.iter_mut().zip([1.0, x, x * x, wr, wr * x]) {
                        *s += v;
                    }
                    for a in 0..nf {
                        if j[a] == 0.0 {
                            continue;
                        }
                        for b in 0..nf {
                            h[a * nf + b] += j[a] * j[b];
                            meat[a * nf + b] += j[a] * j[b] * wr;
                        }
                    }
                });
                if let Some(px) = px {
                    out.weights += px.act.len() as f64;
                }
            }
            out
        });
        let mut out = Information {
            h: vec![0.0; nf * nf],
            meat: vec![0.0; nf * nf],
            sq_res: 0.0,
            rows: 0.0,
            weights: 0.0,
            noise: [0.0; 5],
        };
        for p in parts {
            for (o, v) in out.h.iter_mut().zip(&p.h) {
                *o += v;
            }
            for (o, v) in out.meat.iter_mut().zip(&p.meat) {
                *o += v;
            }
            out.sq_res += p.sq_res;
            out.rows += p.rows;
            out.weights += p.weights;
            for (o, v) in out.noise.iter_mut().zip(&p.noise) {
                *o += v;
            }
        }
        out
    }

    /// Point `i`'s linearisation at (mats, w), its support from `w`; calls
    /// `row(J_i, r_i, h_i, p_i)` for each of its usable sample channels (projected row,
    /// residual, leverage in the weight solve, predicted radiance). `None` for a point without usable samples, without
    /// support, or whose support's Gram matrix is singular (its rows are still visited,
    /// unprojected: with an empty support they are 0).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn linearise(
        &self,
        i: usize,
        mats: &[Ward],
        w: &[f64],
        slot: &[usize; NF_MAX],
        nf: usize,
        buf: &mut Buffers,
        row: &mut SampleRow<'_>,
    ) -> Option<PixelLin> {
        let k = mats.len();
        let n = self.points.len();
        let lambert = self.config.model == Model::Lambert;
        let gamma = &w[i * k..(i + 1) * k];
        buf.samples.clear();
        buf.rgs.clear();
        let p = &self.points[i];
        for (l, light) in self.lights.iter().enumerate() {
            if !self.valid[l * n + i] {
                continue;
            }
            if let Some((g, irr)) = light.at(p) {
                buf.samples.push((g, irr, self.obs[l * n + i]));
                let mut r = [ZERO_GRAD; MAX_MATERIALS];
                for (m, mat) in mats.iter().enumerate() {
                    r[m] = mat.radiance_grad(&g, irr);
                    if lambert {
                        r[m].d_rho_s = [0.0; 3];
                        r[m].d_beta = [0.0; 3];
                    }
                }
                buf.rgs.push(r);
            }
        }
        if buf.samples.is_empty() {
            return None;
        }
        let act: heapless::Vec<usize, MAX_MATERIALS> = (0..k).filter(|&m| gamma[m] > 0.0).collect();
        let s = act.len();
        // G_S and its inverse.
        let mut gs = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
        for r in &buf.rgs {
            for c in 0..3 {
                for (a, &m) in act.iter().enumerate() {
                    for (b, &q) in act.iter().enumerate() {
                        gs[a][b] += r[m].value[c] * r[q].value[c];
                    }
                }
            }
        }
        let mut ginv = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
        let mut ok = s > 0;
        for a in 0..s {
            let mut e = [0.0f64; MAX_MATERIALS];
            e[a] = 1.0;
            let mut gc = gs;
            match solve_spd(&mut gc, &e, s) {
                Some(x) => {
                    for b in 0..s {
                        ginv[b][a] = x[b];
                    }
                }
                None => ok = false,
            }
        }
        let s = if ok { s } else { 0 };
        // C = A_Sᵀ B, D = G_S⁻¹ C.
        let mut cm = [[0.0f64; NF_MAX]; MAX_MATERIALS];
        let mut brow = [0.0f64; NF_MAX];
        for r in &buf.rgs {
            for c in 0..3 {
                fixed_row(&mut brow[..nf], r, gamma, c, slot);
                for a in 0..s {
                    let av = r[act[a]].value[c];
                    for j in 0..nf {
                        cm[a][j] += av * brow[j];
                    }
                }
            }
        }
        let mut d = [[0.0f64; NF_MAX]; MAX_MATERIALS];
        for a in 0..s {
            for b in 0..s {
                for j in 0..nf {
                    d[a][j] += ginv[a][b] * cm[b][j];
                }
            }
        }
        let mut meat = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
        let mut jrow = [0.0f64; NF_MAX];
        for (r, (_, _, o)) in buf.rgs.iter().zip(&buf.samples) {
            for c in 0..3 {
                fixed_row(&mut brow[..nf], r, gamma, c, slot);
                let mut pred = 0.0;
                for m in 0..k {
                    pred += gamma[m] * r[m].value[c];
                }
                let mut av = [0.0f64; MAX_MATERIALS];
                for a in 0..s {
                    av[a] = r[act[a]].value[c];
                }
                for j in 0..nf {
                    let mut v = brow[j];
                    for a in 0..s {
                        v -= av[a] * d[a][j];
                    }
                    jrow[j] = v;
                }
                let mut lev = 0.0;
                for a in 0..s {
                    for b in 0..s {
                        lev += av[a] * ginv[a][b] * av[b];
                    }
                }
                let res = pred - o[c] as f64;
                let wr = res * res / (1.0 - lev).max(1e-3);
                for a in 0..s {
                    for b in 0..s {
                        meat[a][b] += av[a] * av[b] * wr;
                    }
                }
                row(&jrow[..nf], res, lev, pred);
            }
        }
        if s == 0 {
            return None;
        }
        Some(PixelLin {
            act,
            ginv,
            d,
            meat,
            g: gs,
            c: cm,
        })
    }
}

/// `a + b p²` fitted by least squares to the sums `[n, Σx, Σx², Σy, Σxy]` (x = p²), both
/// clamped at 0; the uniform `sigma2` when the fit is degenerate.
fn noise_curve(s: &[f64; 5], sigma2: f64) -> [f64; 2] {
    let [n, sx, sxx, sy, sxy] = *s;
    let det = n * sxx - sx * sx;
    if !(n > 2.0 && det > 0.0 && det.is_finite()) {
        return [sigma2, 0.0];
    }
    let b = ((n * sxy - sx * sy) / det).max(0.0);
    let a = ((sy - b * sx) / n).max(0.0);
    if a == 0.0 && b == 0.0 {
        return [sigma2, 0.0];
    }
    [a, b]
}

/// How the samples' noise enters the parameter covariance.
pub(super) enum Spread {
    /// One variance for every sample channel.
    Uniform(f64),
    /// The sandwich's meat `Σ J_iᵀ J_i r_i² / (1 − h_i)` (nf × nf).
    Sandwich(DMatrix<f64>),
}

/// Each material's scale direction `n_m = (ρd_m, ρs_m, 0)` in the free parameters (nf × K).
pub(super) fn scale_directions(mats: &[Ward], slot: &[usize; NF_MAX], nf: usize) -> DMatrix<f64> {
    let k = mats.len();
    let mut nraw = DMatrix::<f64>::zeros(nf, k);
    for m in 0..k {
        for c in 0..3 {
            let jd = slot[7 * m + c];
            if jd != usize::MAX {
                nraw[(jd, m)] = mats[m].rho_d[c];
            }
            let js = slot[7 * m + 3 + c];
            if js != usize::MAX {
                nraw[(js, m)] = mats[m].rho_s[c];
            }
        }
    }
    nraw
}

/// From the information `h` (nf × nf, singular along the scale directions `nraw`): the
/// covariance `C` of the free parameters (a generalised inverse off the scale directions,
/// the noise as `spread`) and the delivered parameters' `T C Tᵀ + Σ_m var(e_m) n_m n_mᵀ`
/// (module doc); `None` when `h` cannot be inverted off the scale directions.
pub(super) fn gauge_covariance(
    h: &DMatrix<f64>,
    nraw: &DMatrix<f64>,
    u: &[f64],
    scale_variance: &[f64],
    spread: &Spread,
) -> Option<(DMatrix<f64>, DMatrix<f64>)> {
    let (nf, k) = (nraw.nrows(), nraw.ncols());
    let mut nh = nraw.clone();
    for m in 0..k {
        let norm = nh.column(m).norm();
        if norm > 0.0 {
            nh.column_mut(m).scale_mut(1.0 / norm);
        }
    }
    let proj = DMatrix::<f64>::identity(nf, nf) - &nh * nh.transpose();
    let php = &proj * h * &proj;
    let c0 = (0..nf).map(|j| h[(j, j)]).sum::<f64>() / nf as f64;
    if !(c0 > 0.0 && c0.is_finite()) {
        return None;
    }
    let reg = &php + &nh * nh.transpose() * c0;
    let hinv = reg.cholesky()?.inverse();
    let hg = &proj * hinv * &proj;
    let ctheta = match spread {
        Spread::Uniform(sigma2) => &hg * *sigma2,
        Spread::Sandwich(m) => &hg * (&proj * m * &proj) * &hg,
    };
    let umat = DMatrix::from_row_slice(k, nf, u);
    let t = DMatrix::<f64>::identity(nf, nf) + nraw * &umat;
    let mut cstar = &t * &ctheta * t.transpose();
    for m in 0..k {
        let col = nraw.column(m);
        cstar += col * col.transpose() * scale_variance[m];
    }
    Some((ctheta, cstar))
}

pub(super) const ZERO_GRAD: RadianceGrad = RadianceGrad {
    value: [0.0; 3],
    d_rho_d: [0.0; 3],
    d_rho_s: [0.0; 3],
    d_beta: [0.0; 3],
};

/// Per-point scratch, reused across the points of a block.
#[derive(Default)]
pub(super) struct Buffers {
    samples: Vec<(Geometry, [f64; 3], [f32; 3])>,
    rgs: Vec<[RadianceGrad; MAX_MATERIALS]>,
}

/// The fixed-γ Jacobian row of channel `c` of one sample (free-parameter slots).
pub(super) fn fixed_row(
    out: &mut [f64],
    r: &[RadianceGrad; MAX_MATERIALS],
    gamma: &[f64],
    c: usize,
    slot: &[usize; NF_MAX],
) {
    out.iter_mut().for_each(|v| *v = 0.0);
    for (m, &w) in gamma.iter().enumerate() {
        if w == 0.0 {
            continue;
        }
        let base = m * 7;
        for (pi, d) in [
            (base + c, r[m].d_rho_d[c]),
            (base + 3 + c, r[m].d_rho_s[c]),
            (base + 6, r[m].d_beta[c]),
        ] {
            let j = slot[pi];
            if j != usize::MAX {
                out[j] += w * d;
            }
        }
    }
}

/// The bootstrap variance of the `r`-th smallest (1-based) of the `sorted` values, exactly:
/// a resample's r-th smallest is `sorted[j − 1]` with probability `P(X ≤ j) − P(X ≤ j − 1)`,
/// `P(X ≤ j) = P(Binomial(N, j / N) ≥ r)` (Maritz and Jarrett 1978; Hutson 1999). Only the
/// top values carry probability for an upper percentile; the sum stops once the remaining
/// mass is below 1e-12.
fn order_statistic_bootstrap_variance(sorted: &[f64], r: usize) -> f64 {
    let n = sorted.len();
    if n < 2 || r == 0 || r > n {
        return 0.0;
    }
    let nf = n as f64;
    let above = n - r; // values above the r-th smallest
    let ln_fact = |x: usize| libm::lgamma(x as f64 + 1.0);
    let ln_fact_n = ln_fact(n);
    // P(resample's r-th smallest ≤ sorted[j − 1]) = P(Bin(N, (N − j)/N) ≤ above).
    let cdf = |j: usize| -> f64 {
        if j >= n {
            return 1.0;
        }
        if j == 0 {
            return 0.0;
        }
        let a = (n - j) as f64 / nf;
        let (la, lb) = (libm::log(a), libm::log(1.0 - a));
        let mut sum = 0.0;
        for i in 0..=above {
            let lt = ln_fact_n - ln_fact(i) - ln_fact(n - i) + i as f64 * la + (n - i) as f64 * lb;
            sum += libm::exp(lt);
        }
        sum.min(1.0)
    };
    // var = E[(x − x_r)²] − (E[x − x_r])², about x_r for accuracy.
    let xr = sorted[r - 1];
    let (mut d1, mut d2) = (0.0, 0.0);
    let mut upper = 1.0;
    let mut j = n;
    while j >= 1 {
        let lower = cdf(j - 1);
        let pj = upper - lower;
        let d = sorted[j - 1] - xr;
        d1 += pj * d;
        d2 += pj * d * d;
        if lower < 1e-12 {
            break;
        }
        upper = lower;
        j -= 1;
    }
    (d2 - d1 * d1).max(0.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::XorShift64;

    /// The exact bootstrap variance against resampling: 200 000 resamples of 40 values,
    /// whose variance estimate has a relative sampling error near 1 % (measured 0.3 %
    /// apart); 3 % bound.
    const TOL_BOOTSTRAP_VAR_REL: f64 = 0.03;

    #[test]
    fn order_statistic_bootstrap_variance_matches_resampling() {
        let n = 40;
        let sorted: Vec<f64> = (0..n)
            .map(|i| 1.0 + 0.01 * (i * i) as f64 / n as f64)
            .collect();
        for r in [n - 1, n - 3, n / 2] {
            let exact = order_statistic_bootstrap_variance(&sorted, r);
            let mut rng = XorShift64::new(7 + r as u64);
            let (mut s1, mut s2) = (0.0, 0.0);
            let trials = 200_000;
            let mut buf = vec![0.0; n];
            for _ in 0..trials {
                for b in buf.iter_mut() {
                    *b = sorted[rng.below(n as u64) as usize];
                }
                buf.sort_by(|a, b| a.total_cmp(b));
                let x = buf[r - 1] - sorted[r - 1];
                s1 += x;
                s2 += x * x;
            }
            let mc = s2 / trials as f64 - (s1 / trials as f64).powi(2);
            assert!(
                (exact / mc - 1.0).abs() <= TOL_BOOTSTRAP_VAR_REL,
                "r = {r}: exact {exact:e}, resampled {mc:e}"
            );
        }
    }
}
