//! Where the next light should go ([`Fitter::design`]): for each candidate light, the
//! uncertainty the BRDF parameters would have if that light's samples were added, predicted
//! from the current estimate (issue 14's adaptive capture; `docs/fit.md`, "Adaptive capture").
//!
//! The prediction is the covariance of `covariance.rs` with one more light's rows. A point's
//! share of the Gauss–Newton information is `BᵀB − Cᵀ G⁻¹ C` (`G = A_SᵀA_S`, `C = A_SᵀB`:
//! its support's columns and the fixed-γ BRDF rows, the Kaufman projection of step (a)); a
//! candidate light adds rows `a` (3 × s) and `b` (3 × nf) to `A_S` and `B`, so the point's
//! share becomes `BᵀB + bᵀb − (C + aᵀb)ᵀ (G + aᵀa)⁻¹ (C + aᵀb)`. The rows are what the model
//! predicts at the candidate: the estimate's BRDFs and weights, the light's geometry and
//! irradiance at the point, so the highlight falls where the estimate puts it; a sample
//! whose predicted radiance lies outside the range the bracket measures
//! ([`SampleRange`]: clipped in the shortest exposure, or dark in the longest) adds no row,
//! nor does one in attached shadow (`n·l ≤ LIT_COS_MIN`). The new information is added to
//! the current one over the same BRDF points, and the delivered parameters' covariance is
//! formed as for the estimate itself, the sandwich of per-sample noise
//! ([`super::NoiseModel::PerSample`]): the current samples' meat as the estimate has it, plus
//! the new rows (projected with the point's updated weight solve) at the variance the
//! noise curve predicts for their radiance, `a + b p²`, fitted to the current samples'
//! `r² / (1 − h)` (relative noise makes the highlights that set ρs and β the noisiest
//! samples: under one uniform variance their σ's came out up to 5× low); the scale
//! convention's gauge terms are held at the estimate's.
//!
//! Limits: a linearisation at the current estimate (an estimate from few lights may put a
//! highlight in the wrong place; the next update corrects it); the existing samples' meat
//! is held (their projected rows change a little when a light joins their point); the
//! noise curve is one for all channels; the support of every point is held.

#![allow(clippy::needless_range_loop)]

use super::covariance::{
    fixed_row, gauge_covariance, scale_directions, Buffers, Spread, NF_MAX, ZERO_GRAD,
};
use super::weights::solve_spd;
use super::{Covariance, Fitter, Model, MAX_MATERIALS};
use crate::geometry::LightSource;
use crate::par;
use crate::ward::RadianceGrad;
use alloc::vec;
use alloc::vec::Vec;
use nalgebra::DMatrix;

/// The radiance range a merged sample is measured in, per channel: a pixel with a channel
/// above its `high` (clipped at the shortest exposure) or below its `low` (too dark at the
/// longest) is not a sample (a merged pixel is valid only where every channel is measured).
/// Radiance in the units of the fit's observations.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleRange {
    /// Below this a channel is dark.
    pub low: [f64; 3],
    /// Above this a channel is clipped.
    pub high: [f64; 3],
}

impl SampleRange {
    /// Every radiance is measured.
    pub const ALL: SampleRange = SampleRange {
        low: [0.0; 3],
        high: [f64::INFINITY; 3],
    };

    /// Whether a pixel of radiance `rgb` is measured.
    pub fn holds(&self, rgb: [f64; 3]) -> bool {
        (0..3).all(|c| rgb[c] >= self.low[c] && rgb[c] <= self.high[c])
    }
}

/// The predicted effect of one candidate light ([`Fitter::design`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LightDesign {
    /// Predicted relative standard deviation `σ / |value|` of each of the 7K BRDF
    /// parameters after adding the light (order of [`Covariance::brdf`]; `NaN` for
    /// parameters the model does not fit).
    pub rel_sigma: Vec<f64>,
    /// Points of the BRDF subset the light would give a sample (lit, in range).
    pub samples: usize,
    /// Points it would light whose predicted radiance falls outside the [`SampleRange`].
    pub out_of_range: usize,
}

impl LightDesign {
    /// The largest predicted relative σ and the parameter (0..7K) it belongs to.
    pub fn worst(&self) -> (f64, usize) {
        worst(&self.rel_sigma)
    }
}

/// The largest finite entry of `rel` and its index (`(NaN, 0)` when none is finite).
pub fn worst(rel: &[f64]) -> (f64, usize) {
    let mut best = (f64::NAN, 0);
    for (j, &v) in rel.iter().enumerate() {
        if v.is_finite() && (best.0.is_nan() || v > best.0) {
            best = (v, j);
        }
    }
    best
}

/// What [`Fitter::design`] returns: the relative σ's as they stand (the same prediction
/// with no light added) and one [`LightDesign`] per candidate.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    /// Relative σ of every BRDF parameter now (per-sample noise, as the estimate's
    /// [`super::NoiseModel::PerSample`] covariance).
    pub now: Vec<f64>,
    /// Per candidate, in the order given.
    pub candidates: Vec<LightDesign>,
}

impl Fitter {
    /// The predicted uncertainty of the BRDF parameters if each of `candidates` were added
    /// (module doc of `design.rs`). `cov` is this fitter's [`Fitter::covariance`] of its
    /// current estimate (either noise model: the prediction uses its meat, noise curve and
    /// gauge terms, so [`Design::now`] is the per-sample covariance's relative σ). `None` before the first estimate, or when the information cannot
    /// be inverted off the scale directions.
    pub fn design(
        &self,
        cov: &Covariance,
        candidates: &[LightSource],
        range: SampleRange,
    ) -> Option<Design> {
        let e = self.estimate.as_ref()?;
        let k = self.config.materials;
        let n = self.points.len();
        if cov.materials != k || e.materials.len() != k || e.weights.len() != n * k {
            return None;
        }
        let (nf, free, slot) = self.free_parameters();
        let full = 7 * k;
        let mats = &e.materials;
        let w = &e.weights;
        let lambert = self.config.model == Model::Lambert;

        // The same BRDF points as the covariance's information.
        let pts = self.brdf_subset();
        let nc = candidates.len();
        // Per candidate: ΔH (nf²), ΔM (nf²), samples, out of range.
        let stride = 2 * nf * nf + 2;
        let nn = nf * nf;
        let [noise_a, noise_b] = cov.noise_curve;
        let parts = par::map(par::blocks(pts.len()), |blk| {
            let mut acc = vec![0.0f64; nc * stride];
            let mut buf = Buffers::default();
            for &i in &pts[par::block_range(blk, pts.len())] {
                let Some(px) =
                    self.linearise(i, mats, w, &slot, nf, &mut buf, &mut |_, _, _, _| {})
                else {
                    continue;
                };
                let gamma = &w[i * k..(i + 1) * k];
                let s = px.act.len();
                // Cᵀ G⁻¹ C = Cᵀ D, the point's projection term now.
                let mut ctd = [[0.0f64; NF_MAX]; NF_MAX];
                for x in 0..nf {
                    for y in 0..nf {
                        let mut v = 0.0;
                        for a in 0..s {
                            v += px.c[a][x] * px.d[a][y];
                        }
                        ctd[x][y] = v;
                    }
                }
                let p = &self.points[i];
                for (ci, light) in candidates.iter().enumerate() {
                    let Some((g, irr)) = light.at(p) else {
                        continue;
                    };
                    let mut r: [RadianceGrad; MAX_MATERIALS] = [ZERO_GRAD; MAX_MATERIALS];
                    for (m, mat) in mats.iter().enumerate() {
                        r[m] = mat.radiance_grad(&g, irr);
                        if lambert {
                            r[m].d_rho_s = [0.0; 3];
                            r[m].d_beta = [0.0; 3];
                        }
                    }
                    let mut pred = [0.0f64; 3];
                    for c in 0..3 {
                        for m in 0..k {
                            pred[c] += gamma[m] * r[m].value[c];
                        }
                    }
                    let out = &mut acc[ci * stride..(ci + 1) * stride];
                    if !range.holds(pred) {
                        out[2 * nn + 1] += 1.0;
                        continue;
                    }
                    out[2 * nn] += 1.0;
                    let mut g2 = px.g;
                    let mut c2 = px.c;
                    let mut rows = [[0.0f64; NF_MAX]; 3];
                    let mut avs = [[0.0f64; MAX_MATERIALS]; 3];
                    for c in 0..3 {
                        let brow = &mut rows[c];
                        fixed_row(&mut brow[..nf], &r, gamma, c, &slot);
                        let av = &mut avs[c];
                        for a in 0..s {
                            av[a] = r[px.act[a]].value[c];
                        }
                        for a in 0..s {
                            for b in 0..s {
                                g2[a][b] += av[a] * av[b];
                            }
                            for j in 0..nf {
                                c2[a][j] += av[a] * brow[j];
                            }
                        }
                        for x in 0..nf {
                            if brow[x] == 0.0 {
                                continue;
                            }
                            for y in 0..nf {
                                out[x * nf + y] += brow[x] * brow[y];
                            }
                        }
                    }
                    // D' = G'⁻¹ C', column by column.
                    let mut d2 = [[0.0f64; NF_MAX]; MAX_MATERIALS];
                    for j in 0..nf {
                        let mut col = [0.0f64; MAX_MATERIALS];
                        for a in 0..s {
                            col[a] = c2[a][j];
                        }
                        let mut gc = g2;
                        let Some(x) = solve_spd(&mut gc, &col, s) else {
                            continue;
                        };
                        for a in 0..s {
                            d2[a][j] = x[a];
                        }
                    }
                    for x in 0..nf {
                        for y in 0..nf {
                            let mut v = ctd[x][y];
                            for a in 0..s {
                                v -= c2[a][x] * d2[a][y];
                            }
                            out[x * nf + y] += v;
                        }
                    }
                    // The new rows, projected with the point's updated weight solve, into
                    // the meat at the noise the curve predicts for their radiance.
                    for c in 0..3 {
                        let mut jrow = [0.0f64; NF_MAX];
                        for j in 0..nf {
                            let mut v = rows[c][j];
                            for a in 0..s {
                                v -= avs[c][a] * d2[a][j];
                            }
                            jrow[j] = v;
                        }
                        let var = noise_a + noise_b * pred[c] * pred[c];
                        for x in 0..nf {
                            if jrow[x] == 0.0 {
                                continue;
                            }
                            for y in 0..nf {
                                out[nn + x * nf + y] += var * jrow[x] * jrow[y];
                            }
                        }
                    }
                }
            }
            acc
        });
        let mut acc = vec![0.0f64; nc * stride];
        for part in parts {
            for (o, v) in acc.iter_mut().zip(&part) {
                *o += v;
            }
        }

        let nraw = scale_directions(mats, &slot, nf);
        let mut h = DMatrix::<f64>::zeros(nf, nf);
        for a in 0..nf {
            for b in 0..nf {
                h[(a, b)] = cov.information[free[a] * full + free[b]];
            }
        }
        let meat = DMatrix::from_row_slice(nf, nf, &cov.meat);
        let values: Vec<f64> = (0..full)
            .map(|j| {
                let mat = &mats[j / 7];
                match j % 7 {
                    c @ 0..=2 => mat.rho_d[c],
                    c @ 3..=5 => mat.rho_s[c - 3],
                    _ => mat.beta,
                }
            })
            .collect();
        let relative = |cstar: &DMatrix<f64>| -> Vec<f64> {
            let mut rel = vec![f64::NAN; full];
            for (a, &j) in free.iter().enumerate() {
                let sd = libm::sqrt(cstar[(a, a)].max(0.0));
                rel[j] = sd / libm::fabs(values[j]).max(1e-12);
            }
            rel
        };
        let (_, now) = gauge_covariance(
            &h,
            &nraw,
            &cov.gauge,
            &cov.scale_variance,
            &Spread::Sandwich(meat.clone()),
        )?;
        let now = relative(&now);
        let mut out = Vec::with_capacity(nc);
        for ci in 0..nc {
            let part = &acc[ci * stride..(ci + 1) * stride];
            let mut h2 = h.clone();
            let mut m2 = meat.clone();
            for a in 0..nf {
                for b in 0..nf {
                    h2[(a, b)] += part[a * nf + b];
                    m2[(a, b)] += part[nn + a * nf + b];
                }
            }
            let rel_sigma = match gauge_covariance(
                &h2,
                &nraw,
                &cov.gauge,
                &cov.scale_variance,
                &Spread::Sandwich(m2),
            ) {
                Some((_, cstar)) => relative(&cstar),
                None => now.clone(),
            };
            out.push(LightDesign {
                rel_sigma,
                samples: part[2 * nn] as usize,
                out_of_range: part[2 * nn + 1] as usize,
            });
        }
        Some(Design {
            now,
            candidates: out,
        })
    }
}
