//! Image circles: the sub-pixel fit to edge points and its RMS.

use crate::linalg::solve;

/// A circle in the image, in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    /// Centre column (pixels).
    pub cx: f64,
    /// Centre row (pixels).
    pub cy: f64,
    /// Radius (pixels).
    pub r: f64,
}

/// Fits a circle to edge points: Kåsa's algebraic fit, then Gauss–Newton on the geometric
/// distances. `None` with fewer than 3 points or collinear points.
pub fn fit_circle(edge_points: &[[f64; 2]]) -> Option<Circle> {
    if edge_points.len() < 3 {
        return None;
    }
    // Centre the data for conditioning.
    let n = edge_points.len() as f64;
    let (mx, my) = edge_points
        .iter()
        .fold((0.0, 0.0), |(a, b), p| (a + p[0] / n, b + p[1] / n));
    // Kåsa: x² + y² + D x + E y + F = 0, linear least squares.
    let mut ata = [[0.0f64; 3]; 3];
    let mut atb = [0.0f64; 3];
    for p in edge_points {
        let (x, y) = (p[0] - mx, p[1] - my);
        let row = [x, y, 1.0];
        let rhs = -(x * x + y * y);
        for i in 0..3 {
            for j in 0..3 {
                ata[i][j] += row[i] * row[j];
            }
            atb[i] += row[i] * rhs;
        }
    }
    let [d, e, f] = solve(ata, atb)?;
    let (mut cx, mut cy) = (-d / 2.0, -e / 2.0);
    let r2 = cx * cx + cy * cy - f;
    if !(r2 > 0.0) {
        return None;
    }
    let mut r = libm::sqrt(r2);
    // Geometric refinement: residual ρ_i − r, Jacobian (−(x−cx)/ρ, −(y−cy)/ρ, −1).
    for _ in 0..20 {
        let mut jtj = [[0.0f64; 3]; 3];
        let mut jtr = [0.0f64; 3];
        for p in edge_points {
            let (dx, dy) = (p[0] - mx - cx, p[1] - my - cy);
            let rho = libm::sqrt(dx * dx + dy * dy);
            if rho < 1e-12 {
                continue;
            }
            let res = rho - r;
            let jrow = [-dx / rho, -dy / rho, -1.0];
            for i in 0..3 {
                for j in 0..3 {
                    jtj[i][j] += jrow[i] * jrow[j];
                }
                jtr[i] += jrow[i] * res;
            }
        }
        let Some(step) = solve(jtj, jtr) else { break };
        cx -= step[0];
        cy -= step[1];
        r -= step[2];
        if step.iter().map(|s| s.abs()).sum::<f64>() < 1e-10 {
            break;
        }
    }
    (r > 0.0 && r.is_finite()).then_some(Circle {
        cx: cx + mx,
        cy: cy + my,
        r,
    })
}

/// RMS geometric distance (pixels) of `points` from `circle`.
pub fn circle_rms(circle: &Circle, points: &[[f64; 2]]) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let s: f64 = points
        .iter()
        .map(|p| {
            let d = libm::hypot(p[0] - circle.cx, p[1] - circle.cy) - circle.r;
            d * d
        })
        .sum();
    libm::sqrt(s / points.len() as f64)
}
#[cfg(test)]
mod tests {
    use super::*;

    /// Circle fit on exact points: numerical noise only.
    const TOL_FIT_EXACT: f64 = 1e-9;

    #[test]
    fn fit_circle_exact_and_degenerate() {
        let pts: Vec<[f64; 2]> = (0..40)
            .map(|i| {
                let t = i as f64 * 0.1;
                [100.25 + 37.5 * libm::cos(t), 80.75 + 37.5 * libm::sin(t)]
            })
            .collect();
        let c = fit_circle(&pts).unwrap();
        assert!((c.cx - 100.25).abs() < TOL_FIT_EXACT);
        assert!((c.cy - 80.75).abs() < TOL_FIT_EXACT);
        assert!((c.r - 37.5).abs() < TOL_FIT_EXACT);
        assert!(fit_circle(&[[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]).is_none());
        assert!(fit_circle(&[[0.0, 0.0], [1.0, 1.0]]).is_none());
    }
}
