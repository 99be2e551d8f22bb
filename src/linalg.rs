//! Small linear algebra: 3-vectors as `[f64; 3]` and the dense solves the stages need.
//!
//! Vectors stay plain arrays, as in every public type of the core (normals, views, light
//! positions); the helpers below are the only place their arithmetic is written.
//!
//! Solvers, and who uses which:
//! - `solve`: N×N Gaussian elimination with partial pivoting, for small systems of any
//!   sign (circle and cone fits, ray triangulation, the highlight and lobe polynomials).
//! - `cholesky_in_place` + `cholesky_solve_in_place`: symmetric positive definite
//!   systems in a row-major buffer with a stride, so one routine serves the fit's K×K weight
//!   systems (inside a fixed `[[f64; 8]; 8]`) and Debevec–Malik's 256×256 normal equations.
//! - `solve_spd_nalgebra`: nalgebra's Cholesky, for the Levenberg–Marquardt step.
//!
//! Why two Cholesky routines: they are the same factorisation, but nalgebra's back
//! substitution subtracts one dot product per row where ours subtracts term by term, so the
//! last bits differ, and the outputs are pinned to the bits they have. Measured on the demo
//! scene: the LM on ours changes `material.json` (in the 17th digit). The fit's K×K weight
//! systems stay on ours, which works in place in a fixed array (no allocation per pixel),
//! and response recovery shares it, so its solution keeps its bits for any input.
//!
//! Guarantees: no function panics or allocates (except the nalgebra solve, which owns its
//! matrix); a singular system or a non-finite factorisation gives `None`/`false`.
//! Arithmetic order is fixed (same input ⇒ same bits).

// Index loops mirror the textbook eliminations; comparisons are written `!(x > y)` on
// purpose: a NaN must fail them.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use nalgebra::{DMatrix, DVector};

/// `a · b`.
#[inline]
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// `a × b` (right-handed).
#[inline]
pub fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// `a + b`.
#[inline]
pub fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

/// `a − b`.
#[inline]
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

/// `s · a`.
#[inline]
pub fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// `|a|`.
#[inline]
pub fn norm(a: [f64; 3]) -> f64 {
    libm::sqrt(dot(a, a))
}

/// `a / |a|` (as `a · (1/|a|)`), or `a` unchanged if it is zero.
#[inline]
pub fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        a
    }
}

/// Euclidean norm of a vector of any length.
pub(crate) fn norm_n(v: &[f64]) -> f64 {
    libm::sqrt(v.iter().map(|a| a * a).sum::<f64>())
}

/// Solves the N×N system `a x = b` by Gaussian elimination with partial pivoting; `None`
/// if singular (a pivot below 1e-13 of the largest entry) or not finite.
pub(crate) fn solve<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    let scale_ref = a.iter().flatten().fold(0.0f64, |m, v| m.max(v.abs()));
    if !(scale_ref > 0.0 && scale_ref.is_finite()) {
        return None;
    }
    for col in 0..N {
        let piv = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-13 * scale_ref {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..N {
            let f = a[row][col] / a[col][col];
            for k in col..N {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; N];
    for row in (0..N).rev() {
        let mut s = b[row];
        for k in row + 1..N {
            s -= a[row][k] * x[k];
        }
        x[row] = s / a[row][row];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Cholesky factorisation `A = L Lᵀ` of the symmetric `n × n` matrix stored row-major in `a`
/// with row stride `stride` (entry (i, j) at `a[i * stride + j]`; only the lower triangle is
/// read). On success the lower triangle holds `L` and the result is `true`; `false` if a
/// pivot is not finite or not above `min_pivot_rel` times the largest diagonal entry (0:
/// any positive pivot), if no diagonal entry is positive (so also for `n = 0`), or if `a`
/// is too short. The upper triangle is left as it was.
pub(crate) fn cholesky_in_place(
    a: &mut [f64],
    stride: usize,
    n: usize,
    min_pivot_rel: f64,
) -> bool {
    if stride < n || (n > 0 && a.len() < (n - 1) * stride + n) {
        return false;
    }
    let largest = (0..n).map(|i| a[i * stride + i]).fold(0.0f64, f64::max);
    if !(largest > 0.0) {
        return false;
    }
    let min_pivot = min_pivot_rel * largest;
    for j in 0..n {
        let rj = j * stride;
        let mut d = a[rj + j];
        for k in 0..j {
            d -= a[rj + k] * a[rj + k];
        }
        if !(d > min_pivot) || !d.is_finite() {
            return false;
        }
        let d = libm::sqrt(d);
        a[rj + j] = d;
        for i in j + 1..n {
            let ri = i * stride;
            let mut v = a[ri + j];
            for k in 0..j {
                v -= a[ri + k] * a[rj + k];
            }
            a[ri + j] = v / d;
        }
    }
    true
}

/// Solves `L Lᵀ x = b` in place (`x` holds `b` on entry, the solution on return; its first
/// `n` entries are used) with `l` from `cholesky_in_place` (same layout). Forward then
/// back substitution, each subtracting term by term in index order.
pub(crate) fn cholesky_solve_in_place(l: &[f64], stride: usize, n: usize, x: &mut [f64]) {
    if n == 0 || stride < n || l.len() < (n - 1) * stride + n || x.len() < n {
        return;
    }
    for i in 0..n {
        let mut v = x[i];
        for k in 0..i {
            v -= l[i * stride + k] * x[k];
        }
        x[i] = v / l[i * stride + i];
    }
    for i in (0..n).rev() {
        let mut v = x[i];
        for k in i + 1..n {
            v -= l[k * stride + i] * x[k];
        }
        x[i] = v / l[i * stride + i];
    }
}

/// Solves the symmetric positive definite system `m x = b` with nalgebra's Cholesky; `None`
/// if the factorisation fails (a pivot not positive).
pub(crate) fn solve_spd_nalgebra(m: DMatrix<f64>, b: &DVector<f64>) -> Option<DVector<f64>> {
    m.cholesky().map(|ch| ch.solve(b))
}

/// Smallest eigenvalue of a symmetric 3×3 matrix (closed form, Smith 1961).
pub(crate) fn smallest_eigen_sym3(a: [[f64; 3]; 3]) -> f64 {
    let p1 = a[0][1] * a[0][1] + a[0][2] * a[0][2] + a[1][2] * a[1][2];
    let q = (a[0][0] + a[1][1] + a[2][2]) / 3.0;
    if p1 <= 1e-300 {
        return a[0][0].min(a[1][1]).min(a[2][2]);
    }
    let sq = |v: f64| v * v;
    let p2 = sq(a[0][0] - q) + sq(a[1][1] - q) + sq(a[2][2] - q) + 2.0 * p1;
    let p = libm::sqrt(p2 / 6.0);
    let mut bm = a;
    for (i, row) in bm.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (*v - if i == j { q } else { 0.0 }) / p;
        }
    }
    let det = bm[0][0] * (bm[1][1] * bm[2][2] - bm[1][2] * bm[2][1])
        - bm[0][1] * (bm[1][0] * bm[2][2] - bm[1][2] * bm[2][0])
        + bm[0][2] * (bm[1][0] * bm[2][1] - bm[1][1] * bm[2][0]);
    let r = (det / 2.0).clamp(-1.0, 1.0);
    let phi = libm::acos(r) / 3.0;
    q + 2.0 * p * libm::cos(phi + 2.0 * core::f64::consts::PI / 3.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Well-conditioned small systems solved exactly: rounding only.
    const TOL_SOLVE: f64 = 1e-12;

    #[test]
    fn vector_helpers() {
        let (a, b) = ([1.0, 2.0, 3.0], [-2.0, 0.5, 4.0]);
        assert_eq!(dot(a, b), 11.0);
        let c = cross(a, b);
        assert_eq!(c, [6.5, -10.0, 4.5]);
        assert_eq!(dot(c, a), 0.0);
        assert_eq!(add(a, b), [-1.0, 2.5, 7.0]);
        assert_eq!(sub(a, b), [3.0, 1.5, -1.0]);
        assert_eq!(scale(a, 2.0), [2.0, 4.0, 6.0]);
        assert_eq!(norm([3.0, 4.0, 12.0]), 13.0);
        assert!((norm(normalize(b)) - 1.0).abs() < TOL_SOLVE);
        assert_eq!(normalize([0.0; 3]), [0.0; 3]);
        assert_eq!(norm_n(&[3.0, 4.0]), 5.0);
    }

    #[test]
    fn gaussian_elimination_pivots_and_refuses_singular() {
        // Needs a row swap (zero leading entry).
        let a = [[0.0, 2.0, 1.0], [1.0, 1.0, 0.0], [3.0, 0.0, 1.0]];
        let x = [1.0, -2.0, 0.5];
        let b: [f64; 3] = core::array::from_fn(|i| (0..3).map(|j| a[i][j] * x[j]).sum());
        let got = solve(a, b).unwrap();
        for i in 0..3 {
            assert!((got[i] - x[i]).abs() < TOL_SOLVE, "{got:?}");
        }
        assert!(solve([[1.0, 2.0], [2.0, 4.0]], [1.0, 2.0]).is_none());
        assert!(solve([[f64::NAN, 0.0], [0.0, 1.0]], [1.0, 2.0]).is_none());
    }

    #[test]
    fn cholesky_with_stride_matches_known_solution() {
        // A 3×3 SPD system inside a 4-wide buffer: the padding is never read.
        let m = [[4.0, 2.0, 0.4], [2.0, 5.0, 1.0], [0.4, 1.0, 3.0]];
        let x = [0.25, -1.0, 2.0];
        let mut a = [f64::NAN; 12];
        for i in 0..3 {
            for j in 0..3 {
                a[i * 4 + j] = m[i][j];
            }
        }
        let mut v: [f64; 3] = core::array::from_fn(|i| (0..3).map(|j| m[i][j] * x[j]).sum());
        assert!(cholesky_in_place(&mut a, 4, 3, 0.0));
        cholesky_solve_in_place(&a, 4, 3, &mut v);
        for i in 0..3 {
            assert!((v[i] - x[i]).abs() < TOL_SOLVE, "{v:?}");
        }
        // Not positive definite, and a relative pivot floor.
        let mut b = [1.0, 2.0, 2.0, 1.0];
        assert!(!cholesky_in_place(&mut b, 2, 2, 0.0));
        let mut c = [1.0, 0.0, 0.0, 1e-14];
        assert!(cholesky_in_place(&mut c, 2, 2, 0.0));
        let mut c = [1.0, 0.0, 0.0, 1e-14];
        assert!(!cholesky_in_place(&mut c, 2, 2, 1e-13));
        // Too short a buffer is refused, not a panic.
        assert!(!cholesky_in_place(&mut [1.0; 3], 2, 2, 0.0));
    }

    #[test]
    fn nalgebra_solve_and_eigenvalue() {
        let m = DMatrix::from_row_slice(2, 2, &[2.0, 1.0, 1.0, 3.0]);
        let b = DVector::from_row_slice(&[3.0, 5.0]);
        let x = solve_spd_nalgebra(m, &b).unwrap();
        assert!((x[0] - 0.8).abs() < TOL_SOLVE && (x[1] - 1.4).abs() < TOL_SOLVE);
        let e = smallest_eigen_sym3([[1.0, 0.0, 0.0], [0.0, 3.0, 1.0], [0.0, 1.0, 3.0]]);
        assert!((e - 1.0).abs() < TOL_SOLVE, "{e}");
    }
}
