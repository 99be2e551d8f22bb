//! Step (b) and the scale convention: each point's non-negative weights with the BRDFs
//! held (a K×K problem, exact by enumerating active sets, with the support penalty), and
//! the per-material rescaling that makes a pure material's weight 1.

// Index loops over parallel small arrays (materials) read clearer than zipped iterators.
#![allow(clippy::needless_range_loop)]

use super::{Fitter, MAX_MATERIALS};
use crate::linalg::{cholesky_in_place, cholesky_solve_in_place, dot};
use crate::par;
use crate::ward::Ward;
use alloc::vec;
use alloc::vec::Vec;

impl Fitter {
    /// Step (b): exact per-point NNLS for the weights.
    pub(super) fn solve_weights(&self, materials: &[Ward], weights: &mut [f64]) {
        let penalty = self.penalty_value(materials, weights);
        self.solve_weights_with(materials, weights, penalty);
    }

    /// Step (b) with a given relative support penalty (as [`Self::penalty_value`]; each
    /// point is charged it times its mean squared observation, [`point_penalty`]).
    pub(super) fn solve_weights_with(&self, materials: &[Ward], weights: &mut [f64], penalty: f64) {
        let k = materials.len();
        let n = self.points.len();
        // Per point: the upper triangle of G (K(K+1)/2), h (K), Σ obs², sample count.
        let tri = k * (k + 1) / 2;
        let stride = tri + k + 2;
        par::fill(&mut weights[..n * k], k, n, |range, out| {
            let start = range.start;
            let mut acc = vec![0.0f64; range.len() * stride];
            self.for_usable_in(range.clone(), &mut |i, g, irr, o| {
                let mut a = [[0.0f64; 3]; MAX_MATERIALS];
                for (m, w) in materials.iter().enumerate() {
                    a[m] = w.radiance(g, irr);
                }
                let row = &mut acc[(i - start) * stride..(i - start + 1) * stride];
                let mut t = 0;
                for m in 0..k {
                    for q in m..k {
                        row[t] += dot(a[m], a[q]);
                        t += 1;
                    }
                    row[tri + m] +=
                        a[m][0] * o[0] as f64 + a[m][1] * o[1] as f64 + a[m][2] * o[2] as f64;
                }
                row[tri + k] += o.iter().map(|&x| (x as f64) * (x as f64)).sum::<f64>();
                row[tri + k + 1] += 3.0;
            });
            for i in 0..range.len() {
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
                out[i * k..(i + 1) * k].copy_from_slice(&w[..k]);
            }
        });
    }
}

/// A point's support penalty: the relative one times the point's mean squared
/// observation (`oo` summed over `count` sample channels).
pub(super) fn point_penalty(rel: f64, oo: f64, count: f64) -> f64 {
    if count > 0.0 {
        rel * oo / count
    } else {
        0.0
    }
}

/// Scale convention (the `fit` module doc).
pub(super) fn normalise_scale(
    materials: &mut [Ward],
    weights: &mut [f64],
    valid_pts: &[bool],
    k: usize,
) {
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
pub(super) fn nnls_small(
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
        let Some(x) = solve_spd(&mut a, &b, s) else {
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

/// Smallest accepted Cholesky pivot of a weight system, relative to its largest diagonal
/// entry: below it the materials of that support are numerically dependent.
const PIVOT_REL: f64 = 1e-13;

/// Solves the s×s symmetric positive definite system `a x = b` (`a` is overwritten by its
/// Cholesky factor); `None` if not (numerically) positive definite. Entries of `x` from
/// `s` on are 0.
pub(super) fn solve_spd(
    a: &mut [[f64; MAX_MATERIALS]; MAX_MATERIALS],
    b: &[f64; MAX_MATERIALS],
    s: usize,
) -> Option<[f64; MAX_MATERIALS]> {
    if !cholesky_in_place(a.as_flattened_mut(), MAX_MATERIALS, s, PIVOT_REL) {
        return None;
    }
    let mut x = [0.0f64; MAX_MATERIALS];
    x[..s].copy_from_slice(&b[..s]);
    cholesky_solve_in_place(a.as_flattened(), MAX_MATERIALS, s, &mut x);
    Some(x)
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
}
