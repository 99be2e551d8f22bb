//! Levenberg–Marquardt least squares that never forms the Jacobian.
//!
//! The problem hands out one residual at a time together with its gradient
//! ([`Residuals::for_each`]); the solver accumulates the normal equations `JᵀJ` (n × n) and
//! `Jᵀr` (n) row by row, so memory is O(n²) in the number of parameters and independent of
//! the number of residuals: a whole sphere under many lights fits in a board's RAM.
//!
//! The method follows MINPACK's `lmder` in its scaling and tests and Nielsen (1999) in its
//! damping update:
//! - scaling: `D_j = max over iterations of sqrt((JᵀJ)_jj)` (MINPACK `mode = 1`); the step
//!   solves `(D⁻¹JᵀJD⁻¹ + λI) (Dδ) = −D⁻¹Jᵀr` by Cholesky (nalgebra's, through
//!   `linalg::solve_spd_nalgebra`). A failed
//!   factorisation raises λ instead of giving up;
//! - damping: after a step with gain ratio ρ > 0, `λ ← λ·max(1/3, 1 − (2ρ − 1)³)`, `ν ← 2`;
//!   after a rejected step `λ ← λ·ν`, `ν ← 2ν`;
//! - bounds: after each trial step [`Residuals::project`] maps `x + δ` onto the feasible
//!   set, and the gain ratio is computed for the projected step.
//!
//! Termination (see [`Termination`]): `ftol` on the actual and predicted relative reduction
//! of the cost, `xtol` on the scaled step relative to the scaled `x`, `gtol` on the largest
//! cosine between the residual vector and a Jacobian column, or `max_iterations`.
//!
//! The cost is `Σ r²` (no ½). Guarantees: deterministic (same input ⇒ same bits: the only
//! order of summation is the problem's own `for_each` order); the returned `x` is the best
//! feasible point seen, so `cost ≤ cost(project(x0))`.

// Index loops over parallel small arrays (channels, materials, parameters) read clearer
// than zipped iterators in this numeric code.
#![allow(clippy::needless_range_loop)]

use crate::linalg::{norm_n, solve_spd_nalgebra};
use alloc::vec;
use alloc::vec::Vec;
use core::fmt;
use nalgebra::{DMatrix, DVector};

/// A least-squares problem seen one residual at a time.
pub trait Residuals {
    /// Number of parameters.
    fn params(&self) -> usize;
    /// Calls `row(r_i, grad_i)` for every residual at `x` (`grad_i = ∂r_i/∂x`, length
    /// [`params`](Residuals::params)). The order must be the same on every call.
    fn for_each(&self, x: &[f64], row: &mut dyn FnMut(f64, &[f64]));
    /// Projects `x` onto the feasible set (bounds). Default: identity.
    fn project(&self, _x: &mut [f64]) {}
    /// `Σ r²` at `x`. The default goes through [`for_each`](Residuals::for_each); problems
    /// whose gradients are costly may override it with a cheaper residual-only pass.
    fn cost(&self, x: &[f64]) -> f64 {
        let mut s = 0.0;
        self.for_each(x, &mut |r, _| s += r * r);
        s
    }
    /// The normal equations at `x` computed by the problem itself (e.g. from per-block
    /// partial sums, or in closed form per group of residuals), or `None` (the default) to
    /// have the solver accumulate them from [`for_each`](Residuals::for_each). Must equal
    /// what `for_each` implies up to rounding.
    fn normal_equations(&self, _x: &[f64]) -> Option<NormalEquations> {
        None
    }
}

/// `JᵀJ` (n × n, row-major, both triangles), `Jᵀr` (n) and the cost `Σ r²` at one point,
/// as a problem may hand them to the solver ([`Residuals::normal_equations`]).
#[derive(Debug, Clone, PartialEq)]
pub struct NormalEquations {
    /// `JᵀJ`, row-major.
    pub jtj: Vec<f64>,
    /// `Jᵀr`.
    pub jtr: Vec<f64>,
    /// `Σ r²`.
    pub cost: f64,
}

/// Solver settings. The tolerances have MINPACK's meaning.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmOptions {
    /// Upper bound on accepted-or-rejected steps (each costs one normal-equation pass or
    /// one cost pass).
    pub max_iterations: u32,
    /// Stop when both the actual and the predicted relative reduction of the cost are
    /// at most `ftol`.
    pub ftol: f64,
    /// Stop when `‖Dδ‖ ≤ xtol · ‖Dx‖`.
    pub xtol: f64,
    /// Stop when the largest |cosine| between the residual vector and a column of J is at
    /// most `gtol`.
    pub gtol: f64,
    /// Initial damping, relative to the (unit) scaled diagonal.
    pub initial_lambda: f64,
}

impl Default for LmOptions {
    fn default() -> Self {
        LmOptions {
            max_iterations: 200,
            ftol: 1e-10,
            xtol: 1e-10,
            gtol: 1e-12,
            initial_lambda: 1e-3,
        }
    }
}

/// Why [`minimize`] stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Termination {
    /// The cost reached exactly zero.
    ZeroResidual,
    /// The relative reduction of the cost fell below `ftol`.
    Ftol,
    /// The relative step fell below `xtol`.
    Xtol,
    /// The gradient is orthogonal to the residuals to within `gtol`.
    Gtol,
    /// `max_iterations` was reached.
    MaxIterations,
    /// No step reduces the cost any more even with huge damping (numerically converged or
    /// stuck at a bound).
    Stalled,
    /// The residuals or gradients are not finite at the start point.
    NonFinite,
}

impl fmt::Display for Termination {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            Termination::ZeroResidual => "zero residual",
            Termination::Ftol => "relative cost reduction below ftol",
            Termination::Xtol => "relative step below xtol",
            Termination::Gtol => "gradient orthogonal to residuals (gtol)",
            Termination::MaxIterations => "maximum iterations reached",
            Termination::Stalled => "no further reduction possible",
            Termination::NonFinite => "non-finite residual or gradient at the start",
        };
        f.write_str(s)
    }
}

impl Termination {
    /// True for the convergence tests (as opposed to running out of iterations or
    /// non-finite input).
    pub fn converged(&self) -> bool {
        matches!(
            self,
            Termination::ZeroResidual
                | Termination::Ftol
                | Termination::Xtol
                | Termination::Gtol
                | Termination::Stalled
        )
    }
}

/// The result of [`minimize`].
#[derive(Debug, Clone, PartialEq)]
pub struct LmReport {
    /// The best point found.
    pub x: Vec<f64>,
    /// `Σ r²` at `x`.
    pub cost: f64,
    /// Steps tried (accepted or rejected).
    pub iterations: u32,
    /// Why the solver stopped.
    pub termination: Termination,
}

/// Normal equations at one point: `JᵀJ` (upper triangle filled, then mirrored), `Jᵀr`,
/// and the cost. Only nonzero gradient entries take part in the outer product, so a sparse
/// row (most Ward residuals touch 3 of 7K parameters) costs O(nnz²).
struct Normal {
    jtj: DMatrix<f64>,
    jtr: DVector<f64>,
    cost: f64,
    finite: bool,
}

fn accumulate(problem: &dyn Residuals, x: &[f64]) -> Normal {
    let n = problem.params();
    if let Some(ne) = problem.normal_equations(x) {
        let jtj = DMatrix::<f64>::from_row_slice(n, n, &ne.jtj);
        let jtr = DVector::<f64>::from_vec(ne.jtr);
        let finite = ne.cost.is_finite() && jtj.iter().all(|v| v.is_finite());
        return Normal {
            jtj,
            jtr,
            cost: ne.cost,
            finite,
        };
    }
    let mut jtj = DMatrix::<f64>::zeros(n, n);
    let mut jtr = DVector::<f64>::zeros(n);
    let mut cost = 0.0;
    let mut nz: Vec<usize> = Vec::with_capacity(n);
    problem.for_each(x, &mut |r, g| {
        cost += r * r;
        nz.clear();
        for (j, &gj) in g.iter().enumerate().take(n) {
            if gj != 0.0 {
                nz.push(j);
            }
        }
        for (a, &j) in nz.iter().enumerate() {
            let gj = g[j];
            jtr[j] += gj * r;
            for &k in &nz[a..] {
                jtj[(j, k)] += gj * g[k];
            }
        }
    });
    for j in 0..n {
        for k in 0..j {
            jtj[(j, k)] = jtj[(k, j)];
        }
    }
    let finite = cost.is_finite() && jtj.iter().all(|v| v.is_finite());
    Normal {
        jtj,
        jtr,
        cost,
        finite,
    }
}

/// Minimises `Σ r_i(x)²` from `x0` (projected onto the bounds first).
pub fn minimize(problem: &dyn Residuals, x0: &[f64], opts: &LmOptions) -> LmReport {
    let n = problem.params();
    let mut x: Vec<f64> = x0.to_vec();
    x.resize(n, 0.0);
    problem.project(&mut x);
    let mut ne = accumulate(problem, &x);
    if !ne.finite {
        return LmReport {
            cost: ne.cost,
            x,
            iterations: 0,
            termination: Termination::NonFinite,
        };
    }
    let mut diag = vec![0.0f64; n];
    let mut lambda = opts.initial_lambda;
    let mut nu = 2.0f64;
    let mut iterations = 0u32;
    let mut trial = vec![0.0f64; n];
    let mut step = vec![0.0f64; n];
    let termination = loop {
        if ne.cost == 0.0 {
            break Termination::ZeroResidual;
        }
        // MINPACK mode 1 scaling: running maximum of the column norms.
        for (j, d) in diag.iter_mut().enumerate() {
            let c = libm::sqrt(ne.jtj[(j, j)]);
            if c > *d {
                *d = c;
            }
        }
        let scale: Vec<f64> = diag
            .iter()
            .map(|&d| if d > 0.0 { d } else { 1.0 })
            .collect();
        // gtol: max_j |(Jᵀr)_j| / (‖J_j‖ ‖r‖).
        let rnorm = libm::sqrt(ne.cost);
        let mut gmax = 0.0f64;
        for j in 0..n {
            let c = libm::sqrt(ne.jtj[(j, j)]);
            if c > 0.0 {
                gmax = gmax.max(libm::fabs(ne.jtr[j]) / (c * rnorm));
            }
        }
        if gmax <= opts.gtol {
            break Termination::Gtol;
        }
        if iterations >= opts.max_iterations {
            break Termination::MaxIterations;
        }
        // Scaled system: M = D⁻¹ JᵀJ D⁻¹ (+ λI), b = −D⁻¹ Jᵀr.
        let mut m = DMatrix::<f64>::zeros(n, n);
        for j in 0..n {
            for k in 0..n {
                m[(j, k)] = ne.jtj[(j, k)] / (scale[j] * scale[k]);
            }
        }
        let b = DVector::<f64>::from_iterator(n, (0..n).map(|j| -ne.jtr[j] / scale[j]));
        // Inner loop: raise λ until a step is accepted or a test fires.
        let mut outcome: Option<Termination> = None;
        loop {
            iterations += 1;
            let mut md = m.clone();
            for j in 0..n {
                md[(j, j)] += lambda;
            }
            let Some(z) = solve_spd_nalgebra(md, &b) else {
                lambda *= nu;
                nu *= 2.0;
                if !lambda.is_finite() || lambda > 1e300 {
                    outcome = Some(Termination::Stalled);
                    break;
                }
                if iterations >= opts.max_iterations {
                    outcome = Some(Termination::MaxIterations);
                    break;
                }
                continue;
            };
            for j in 0..n {
                trial[j] = x[j] + z[j] / scale[j];
            }
            problem.project(&mut trial);
            for j in 0..n {
                step[j] = trial[j] - x[j];
            }
            let dx_scaled: Vec<f64> = (0..n).map(|j| step[j] * scale[j]).collect();
            let xs: Vec<f64> = (0..n).map(|j| x[j] * scale[j]).collect();
            let dnorm = norm_n(&dx_scaled);
            let xnorm = norm_n(&xs);
            // Predicted cost with the linear model: ‖r + Jδ‖² = cost + 2δᵀJᵀr + δᵀJᵀJδ.
            let mut quad = 0.0;
            let mut lin = 0.0;
            for j in 0..n {
                lin += step[j] * ne.jtr[j];
                let mut s = 0.0;
                for k in 0..n {
                    s += ne.jtj[(j, k)] * step[k];
                }
                quad += step[j] * s;
            }
            let predicted = -(2.0 * lin + quad);
            let new_cost = problem.cost(&trial);
            let actual = ne.cost - new_cost;
            let rho = if predicted > 0.0 {
                actual / predicted
            } else {
                -1.0
            };
            let accepted = new_cost.is_finite() && actual > 0.0 && rho > 0.0;
            // MINPACK's tests, evaluated on the trial step.
            let fconv = new_cost.is_finite()
                && libm::fabs(actual) <= opts.ftol * ne.cost
                && predicted <= opts.ftol * ne.cost
                && rho <= 2.0;
            let xconv = dnorm <= opts.xtol * xnorm || dnorm == 0.0;
            if accepted {
                lambda *= {
                    let t = 2.0 * rho - 1.0;
                    (1.0 - t * t * t).max(1.0 / 3.0)
                };
                nu = 2.0;
                x.copy_from_slice(&trial);
                ne = accumulate(problem, &x);
                if !ne.finite {
                    // Should not happen after a finite cost pass; keep the point, stop.
                    ne.cost = new_cost;
                    outcome = Some(Termination::NonFinite);
                    break;
                }
                if fconv {
                    outcome = Some(Termination::Ftol);
                } else if xconv {
                    outcome = Some(Termination::Xtol);
                }
                break;
            }
            lambda *= nu;
            nu *= 2.0;
            if fconv {
                outcome = Some(Termination::Ftol);
                break;
            }
            if xconv {
                outcome = Some(Termination::Xtol);
                break;
            }
            if !lambda.is_finite() || lambda > 1e300 {
                outcome = Some(Termination::Stalled);
                break;
            }
            if iterations >= opts.max_iterations {
                outcome = Some(Termination::MaxIterations);
                break;
            }
        }
        if let Some(t) = outcome {
            break t;
        }
    };
    LmReport {
        x,
        cost: ne.cost,
        iterations,
        termination,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rosenbrock as least squares: r1 = 10(x2 − x1²), r2 = 1 − x1.
    struct Rosen;
    impl Residuals for Rosen {
        fn params(&self) -> usize {
            2
        }
        fn for_each(&self, x: &[f64], row: &mut dyn FnMut(f64, &[f64])) {
            row(10.0 * (x[1] - x[0] * x[0]), &[-20.0 * x[0], 10.0]);
            row(1.0 - x[0], &[-1.0, 0.0]);
        }
    }

    /// A bounded linear fit whose unconstrained optimum is outside the bounds.
    struct Bounded;
    impl Residuals for Bounded {
        fn params(&self) -> usize {
            1
        }
        fn for_each(&self, x: &[f64], row: &mut dyn FnMut(f64, &[f64])) {
            row(x[0] + 3.0, &[1.0]);
        }
        fn project(&self, x: &mut [f64]) {
            x[0] = x[0].max(0.0);
        }
    }

    /// Solution accuracy on a problem with an exact, zero-residual optimum.
    const TOL_ROSEN: f64 = 1e-8;

    #[test]
    fn rosenbrock_from_the_classic_start() {
        let r = minimize(&Rosen, &[-1.2, 1.0], &LmOptions::default());
        assert!(r.termination.converged(), "{:?}", r.termination);
        assert!((r.x[0] - 1.0).abs() < TOL_ROSEN, "{:?}", r.x);
        assert!((r.x[1] - 1.0).abs() < TOL_ROSEN, "{:?}", r.x);
        // Same input, same bits.
        let r2 = minimize(&Rosen, &[-1.2, 1.0], &LmOptions::default());
        assert_eq!(r.x[0].to_bits(), r2.x[0].to_bits());
        assert_eq!(r.iterations, r2.iterations);
    }

    #[test]
    fn bounds_are_respected() {
        let r = minimize(&Bounded, &[5.0], &LmOptions::default());
        assert_eq!(r.x[0], 0.0);
        assert!((r.cost - 9.0).abs() < 1e-12);
    }
}
