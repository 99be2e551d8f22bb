//! The initialisation (paper section 3): per-pixel diffuse colours, k-means on their
//! chromaticity, one group per material, then the specular parameters by a β grid and LM.

// Index loops over parallel small arrays (channels, materials) read clearer than zipped
// iterators.
#![allow(clippy::needless_range_loop)]

use super::weights::nnls_small;
use super::{Fitter, Model, MAX_MATERIALS};
use crate::kmeans::{chroma_feature, kmeans};
use crate::linalg::dot;
use crate::ward::Ward;
use alloc::vec;
use alloc::vec::Vec;

impl Fitter {
    /// Initialisation (the `fit` module doc); returns (materials, weights, LM steps).
    pub(super) fn initialise(&self, valid_pts: &[bool]) -> (Vec<Ward>, Vec<f64>, u32) {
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
            let (m, it, _) = self.fit_brdf(&materials, &weights, &free, None);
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
