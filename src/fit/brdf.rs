//! Step (a): the BRDF parameters as a Levenberg–Marquardt problem, with the weights held
//! (`BrdfProblem`) or re-solved at every trial point (`ProjectedProblem`, variable
//! projection with Kaufman's Jacobian).

// Index loops over parallel small arrays (channels, materials, parameters) read clearer
// than zipped iterators in this numeric code.
#![allow(clippy::needless_range_loop)]

use super::weights::{nnls_small, point_penalty, solve_spd};
use super::{Fitter, Model, MAX_MATERIALS};
use crate::lm::{minimize, NormalEquations, Residuals};
use crate::par;
use crate::ward::{Geometry, RadianceGrad, Ward};
use alloc::vec;
use alloc::vec::Vec;

/// `f(point, samples)` with all usable (geometry, irradiance, obs) samples of one point.
type PointVisitor<'a> = dyn FnMut(usize, &[(Geometry, [f64; 3], [f32; 3])]) + 'a;

impl Fitter {
    pub(super) fn params_per_material(&self) -> usize {
        match self.config.model {
            Model::Ward => 7,
            Model::Lambert => 3,
        }
    }

    /// Index into the 7K full parameter vector of the i-th model parameter.
    pub(super) fn full_index(&self, i: usize) -> usize {
        match self.config.model {
            Model::Ward => i,
            Model::Lambert => (i / 3) * 7 + i % 3,
        }
    }

    /// Runs LM over the `free` entries of the 7K parameter vector; returns (materials,
    /// LM steps, cost). `penalty`: the projected step's support penalty, `None` for the
    /// current [`Fitter::penalty_value`].
    pub(super) fn fit_brdf(
        &self,
        materials: &[Ward],
        weights: &[f64],
        free: &[usize],
        penalty: Option<f64>,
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
                penalty: penalty.unwrap_or_else(|| self.penalty_value(materials, weights)),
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
                        RadianceGrad {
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
    /// Visits each point of `range` with its usable samples: `f(point, samples)`.
    fn per_point(&self, range: core::ops::Range<usize>, f: &mut PointVisitor<'_>) {
        let ft = self.inner.fitter;
        let n = ft.points.len();
        let mut buf = Vec::with_capacity(ft.lights.len());
        for i in range {
            let p = &ft.points[i];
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

    /// The normal equations of the points in `range`: `JᵀJ` (upper triangle, nf × nf),
    /// `Jᵀr` and the cost. Per point, with `B` its fixed-γ rows (3 nonzeros per active
    /// material and row), `A_S` its active columns, `C = A_Sᵀ B`, `D = G_S⁻¹ C`: the
    /// projected rows `J = B − A_S D` give `JᵀJ = BᵀB − CᵀD` and `Jᵀr = Bᵀr − Dᵀ A_Sᵀ r`
    /// (the same sums as row by row, with the dense outer products done once per point).
    fn block_normal(&self, mats: &[Ward], range: core::ops::Range<usize>) -> NormalEquations {
        let k = mats.len();
        let nf = self.inner.free.len();
        let mut slot = [usize::MAX; 7 * MAX_MATERIALS];
        for (j, &i) in self.inner.free.iter().enumerate() {
            slot[i] = j;
        }
        let lambert = self.inner.fitter.config.model == Model::Lambert;
        let mut out = NormalEquations {
            jtj: vec![0.0; nf * nf],
            jtr: vec![0.0; nf],
            cost: 0.0,
        };
        let mut rgs: Vec<[RadianceGrad; MAX_MATERIALS]> = Vec::new();
        let mut btb = vec![0.0f64; nf * nf];
        let mut btr = vec![0.0f64; nf];
        let mut cmat = vec![0.0f64; MAX_MATERIALS * nf];
        let mut dmat = vec![0.0f64; MAX_MATERIALS * nf];
        self.per_point(range, &mut |_i, samples| {
            rgs.clear();
            let mut gm = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
            let mut h = [0.0f64; MAX_MATERIALS];
            let mut oo = 0.0;
            for (g, irr, o) in samples {
                let mut r = [RadianceGrad {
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
                    oo += (o[c] as f64) * (o[c] as f64);
                    for m in 0..k {
                        h[m] += r[m].value[c] * o[c] as f64;
                        for q in 0..k {
                            gm[m][q] += r[m].value[c] * r[q].value[c];
                        }
                    }
                }
                rgs.push(r);
            }
            let pen = point_penalty(self.penalty, oo, (3 * samples.len()) as f64);
            let gamma = nnls_small(&gm, &h, k, pen);
            let act: heapless::Vec<usize, MAX_MATERIALS> =
                (0..k).filter(|&m| gamma[m] > 0.0).collect();
            let s = act.len();
            btb.iter_mut().for_each(|v| *v = 0.0);
            btr.iter_mut().for_each(|v| *v = 0.0);
            cmat[..s * nf].iter_mut().for_each(|v| *v = 0.0);
            let mut ar = [0.0f64; MAX_MATERIALS];
            for (si, (_, _, o)) in samples.iter().enumerate() {
                let r = &rgs[si];
                for c in 0..3 {
                    // The sparse fixed-γ row: (slot, value) of the active materials.
                    let mut nz: heapless::Vec<(usize, f64), { 3 * MAX_MATERIALS }> =
                        heapless::Vec::new();
                    let mut pred = 0.0;
                    for m in 0..k {
                        pred += gamma[m] * r[m].value[c];
                    }
                    for &m in &act {
                        let w = gamma[m];
                        for (pi, d) in [
                            (m * 7 + c, r[m].d_rho_d[c]),
                            (m * 7 + 3 + c, r[m].d_rho_s[c]),
                            (m * 7 + 6, r[m].d_beta[c]),
                        ] {
                            let j = slot[pi];
                            let v = w * d;
                            if j != usize::MAX && v != 0.0 {
                                let _ = nz.push((j, v));
                            }
                        }
                    }
                    let res = pred - o[c] as f64;
                    out.cost += res * res;
                    for (a, &(j, bj)) in nz.iter().enumerate() {
                        btr[j] += bj * res;
                        for &(j2, b2) in &nz[a..] {
                            let (lo, hi) = if j <= j2 { (j, j2) } else { (j2, j) };
                            btb[lo * nf + hi] += bj * b2;
                        }
                    }
                    for (ai, &m) in act.iter().enumerate() {
                        let av = r[m].value[c];
                        ar[ai] += av * res;
                        for &(j, bj) in &nz {
                            cmat[ai * nf + j] += av * bj;
                        }
                    }
                }
            }
            dmat[..s * nf].iter_mut().for_each(|v| *v = 0.0);
            solve_active(&gm, &act, &cmat, nf, &mut dmat);
            for j in 0..nf {
                let mut v = btr[j];
                for a in 0..s {
                    v -= dmat[a * nf + j] * ar[a];
                }
                out.jtr[j] += v;
                for j2 in j..nf {
                    let mut v = btb[j * nf + j2];
                    for a in 0..s {
                        v -= cmat[a * nf + j] * dmat[a * nf + j2];
                    }
                    out.jtj[j * nf + j2] += v;
                }
            }
        });
        out
    }

    /// The projected cost of the points in `range` (as [`Residuals::cost`]).
    fn block_cost(&self, mats: &[Ward], range: core::ops::Range<usize>) -> f64 {
        let k = mats.len();
        let mut total = 0.0;
        self.per_point(range, &mut |_i, samples| {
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
        let mut rgs: Vec<[RadianceGrad; MAX_MATERIALS]> = Vec::new();
        let mut brow = vec![0.0f64; nf];
        let mut jrow = vec![0.0f64; nf];
        self.per_point(0..self.inner.fitter.points.len(), &mut |_i, samples| {
            rgs.clear();
            let mut gm = [[0.0f64; MAX_MATERIALS]; MAX_MATERIALS];
            let mut h = [0.0f64; MAX_MATERIALS];
            for (g, irr, o) in samples {
                let mut r = [RadianceGrad {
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
            solve_active(&gm, &act, &cmat, nf, &mut dmat);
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
        let n = self.inner.fitter.points.len();
        par::map(par::blocks(n), |b| {
            self.block_cost(&mats, par::block_range(b, n))
        })
        .into_iter()
        .sum()
    }

    fn normal_equations(&self, x: &[f64]) -> Option<NormalEquations> {
        let mats = self.inner.full(x);
        let n = self.inner.fitter.points.len();
        let nf = self.inner.free.len();
        let parts = par::map(par::blocks(n), |b| {
            self.block_normal(&mats, par::block_range(b, n))
        });
        let mut out = NormalEquations {
            jtj: vec![0.0; nf * nf],
            jtr: vec![0.0; nf],
            cost: 0.0,
        };
        for p in parts {
            out.cost += p.cost;
            for (o, v) in out.jtr.iter_mut().zip(&p.jtr) {
                *o += v;
            }
            for (o, v) in out.jtj.iter_mut().zip(&p.jtj) {
                *o += v;
            }
        }
        for j in 0..nf {
            for j2 in 0..j {
                out.jtj[j * nf + j2] = out.jtj[j2 * nf + j];
            }
        }
        Some(out)
    }
}

/// D = G_S⁻¹ C for the active materials `act` of one point: `gm` the point's Gram matrix
/// over all materials, `cmat` its s × nf rows C (s = `act.len()`); row a of `dmat` gets
/// G_S⁻¹'s solve of column j, left untouched where G_S is singular. The closed-form normal
/// equations and the row-by-row reference share it.
fn solve_active(
    gm: &[[f64; MAX_MATERIALS]; MAX_MATERIALS],
    act: &[usize],
    cmat: &[f64],
    nf: usize,
    dmat: &mut [f64],
) {
    let s = act.len();
    if s == 0 {
        return;
    }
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
        if let Some(sol) = solve_spd(&mut gcopy, &rhs, s) {
            for a in 0..s {
                dmat[a * nf + j] = sol[a];
            }
        }
    }
}

/// The fixed-γ Jacobian row of channel `c` of one sample into `out` (free-parameter slots).
fn fill_row(
    out: &mut [f64],
    r: &[RadianceGrad; MAX_MATERIALS],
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::{FitConfig, FitError, LightSource, SurfacePoint};
    use crate::geometry::{surface, Camera, Sphere};

    /// Worst |FD − J| over a column, relative to the column's largest entry. Central
    /// differences with a 1e-6 relative step have a truncation error near 1e-12; what is
    /// left is Kaufman's dropped term, proportional to the residual, which the f32-rounded
    /// observations keep near 1e-7 relative: measured worst 7.7e-8 (parameter 10). A row
    /// without the projection, with a flipped β term or an unweighted ρs term misses by
    /// 0.37 to 2 (checked by breaking each on purpose).
    const TOL_FD_JACOBIAN: f64 = 1e-6;

    /// Two Ward materials mixed in every point (so each point's NNLS keeps both, and its
    /// support does not change under a small step), seen under four point lights, with
    /// observations rendered from the same model: the residual is zero up to f32 rounding,
    /// where Kaufman's projected Jacobian is the exact Jacobian of the projected residual.
    fn problem() -> (Fitter, Vec<Ward>) {
        let ward = |rho_d, rho_s, beta| Ward { rho_d, rho_s, beta };
        let truth = vec![
            ward([0.6, 0.4, 0.3], [0.3, 0.25, 0.2], 0.15),
            ward([0.2, 0.5, 0.7], [0.1, 0.2, 0.15], 0.3),
        ];
        // A radius-10 sphere seen orthographically (pixel units), on a 6×6 grid of pixels.
        let (cam, sphere) = (
            Camera::Orthographic,
            Sphere {
                center: [0.0; 3],
                radius: 10.0,
            },
        );
        let grid = (0..36).map(|k| (k % 6, k / 6));
        let points: Vec<SurfacePoint> = grid
            .clone()
            .filter_map(|(i, j)| {
                surface(&cam, &sphere, -6.0 + 2.4 * i as f64, -6.0 + 2.4 * j as f64)
            })
            .map(SurfacePoint::from)
            .collect();
        assert_eq!(points.len(), 36);
        let gammas: Vec<[f64; 2]> = grid
            .map(|(i, j)| {
                let g0 = 0.3 + 0.05 * (i + j) as f64;
                [g0, 1.2 - g0]
            })
            .collect();
        let mut f = Fitter::new(FitConfig::default(), points.clone()).unwrap();
        for &position in &[
            [60.0, 40.0, 80.0],
            [-50.0, 20.0, 90.0],
            [10.0, -70.0, 70.0],
            [0.0, 0.0, 100.0],
        ] {
            let light = LightSource::Point {
                position,
                intensity: [1.0e4, 1.1e4, 0.9e4],
            };
            let obs: Vec<[f32; 3]> = points
                .iter()
                .zip(&gammas)
                .map(|(p, g)| match light.at(p) {
                    Some((geo, irr)) => {
                        let a = truth[0].radiance(&geo, irr);
                        let b = truth[1].radiance(&geo, irr);
                        core::array::from_fn(|c| (g[0] * a[c] + g[1] * b[c]) as f32)
                    }
                    None => [0.0; 3],
                })
                .collect();
            f.push_light(light, &obs, &vec![true; points.len()])
                .unwrap();
        }
        (f, truth)
    }

    /// Every projected residual and its Jacobian row at `x`.
    fn rows(p: &ProjectedProblem<'_>, x: &[f64]) -> Vec<(f64, Vec<f64>)> {
        let mut out = Vec::new();
        p.for_each(x, &mut |r, g| out.push((r, g.to_vec())));
        out
    }

    /// `Fitter::warm_start`: a batch refit started from the truth (noise-free data, in
    /// either order) stays there, up to the scale convention, in the order given; a start
    /// that is not K materials inside the bounds is refused and changes nothing.
    #[test]
    fn warm_start_from_the_truth_stays_there_and_bad_starts_are_refused() {
        /// Relative error of β, and spread of the ρ's ratio to the truth's (one scale per
        /// material under the scale convention).
        const TOL_AT_THE_TRUTH: f64 = 1e-6;
        let (fitter, truth) = problem();
        let mut cold = fitter.with_materials(2).unwrap();
        let cold_e = cold.refit().unwrap().clone();
        for start in [[truth[0], truth[1]], [truth[1], truth[0]]] {
            let mut warm = fitter.with_materials(2).unwrap();
            warm.warm_start(&start).unwrap();
            let e = warm.refit().unwrap();
            for (w, t) in e.materials.iter().zip(&start) {
                assert!(
                    (w.beta - t.beta).abs() <= TOL_AT_THE_TRUTH * t.beta,
                    "{w:?} vs {t:?}"
                );
                let ratios: Vec<f64> = (0..3)
                    .flat_map(|c| [w.rho_d[c] / t.rho_d[c], w.rho_s[c] / t.rho_s[c]])
                    .collect();
                let (lo, hi) = ratios
                    .iter()
                    .fold((f64::INFINITY, 0.0f64), |(a, b), &r| (a.min(r), b.max(r)));
                assert!(
                    hi - lo <= TOL_AT_THE_TRUTH * hi,
                    "{w:?} vs {t:?}: {ratios:?}"
                );
            }
        }
        let mut f = fitter.with_materials(2).unwrap();
        let mut bad_beta = truth.clone();
        bad_beta[1].beta = 2.0;
        let mut negative = truth.clone();
        negative[0].rho_s[2] = -0.1;
        let mut nan = truth.clone();
        nan[0].rho_d[0] = f64::NAN;
        for bad in [&truth[..1], &bad_beta[..], &negative[..], &nan[..]] {
            assert_eq!(f.warm_start(bad), Err(FitError::BadConfig), "{bad:?}");
        }
        // Nothing was set: the refit is the cold one, bit for bit.
        assert_eq!(f.refit().unwrap(), &cold_e);
    }

    /// The closed-form per-point normal equations against the row-by-row sums of
    /// `for_each`, away from the truth (nonzero residuals, both materials active).
    #[test]
    fn block_normal_equations_match_the_rows() {
        let (fitter, truth) = problem();
        let mut base = pack(&truth);
        for (j, v) in base.iter_mut().enumerate() {
            *v *= 1.0 + 0.03 * ((j % 5) as f64 - 2.0);
        }
        let free: Vec<usize> = (0..base.len()).collect();
        let weights = vec![0.0; fitter.points().len() * truth.len()];
        let p = ProjectedProblem {
            inner: BrdfProblem {
                fitter: &fitter,
                weights: &weights,
                base: &base,
                free: &free,
            },
            penalty: 0.0,
        };
        let nf = free.len();
        let (mut jtj, mut jtr, mut cost) = (vec![0.0; nf * nf], vec![0.0; nf], 0.0);
        p.for_each(&base, &mut |r, g| {
            cost += r * r;
            for a in 0..nf {
                jtr[a] += g[a] * r;
                for b in 0..nf {
                    jtj[a * nf + b] += g[a] * g[b];
                }
            }
        });
        let ne = p.normal_equations(&base).unwrap();
        let scale = jtj.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let worst = jtj
            .iter()
            .zip(&ne.jtj)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(worst <= 1e-10 * scale, "JtJ {worst:e} of {scale:e}");
        let gscale = jtr.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let gworst = jtr
            .iter()
            .zip(&ne.jtr)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            gscale > 0.0 && gworst <= 1e-8 * gscale,
            "Jtr {gworst:e} of {gscale:e}"
        );
        assert!(
            (cost - ne.cost).abs() <= 1e-12 * cost,
            "{cost} vs {}",
            ne.cost
        );
        assert!((p.cost(&base) - cost).abs() <= 1e-10 * cost);
    }

    #[test]
    fn projected_jacobian_rows_match_finite_differences() {
        let (fitter, truth) = problem();
        let base = pack(&truth);
        let free: Vec<usize> = (0..base.len()).collect();
        let weights = vec![0.0; fitter.points().len() * truth.len()];
        let p = ProjectedProblem {
            inner: BrdfProblem {
                fitter: &fitter,
                weights: &weights,
                base: &base,
                free: &free,
            },
            penalty: 0.0,
        };
        let at = rows(&p, &base);
        assert!(at.len() > 300, "{} residuals", at.len());
        let r_max = at.iter().fold(0.0f64, |m, (r, _)| m.max(r.abs()));
        let o_max = fitter
            .observations(0)
            .0
            .iter()
            .flatten()
            .fold(0.0f32, |m, &v| m.max(v));
        assert!(r_max < 1e-6 * o_max as f64, "residual {r_max} is not ~0");
        for j in 0..free.len() {
            let h = 1e-6 * base[j].abs().max(1e-3);
            let (mut xp, mut xm) = (base.clone(), base.clone());
            xp[j] += h;
            xm[j] -= h;
            let (rp, rm) = (rows(&p, &xp), rows(&p, &xm));
            assert_eq!((rp.len(), rm.len()), (at.len(), at.len()));
            let (mut err, mut scale) = (0.0f64, 0.0f64);
            for i in 0..at.len() {
                let fd = (rp[i].0 - rm[i].0) / (2.0 * h);
                err = err.max((fd - at[i].1[j]).abs());
                scale = scale.max(at[i].1[j].abs());
            }
            assert!(scale > 0.0, "parameter {j}: zero column");
            assert!(
                err <= TOL_FD_JACOBIAN * scale,
                "parameter {j}: |FD − J| = {err:e}, column max {scale:e}, ratio {:e}",
                err / scale
            );
        }
    }
}
