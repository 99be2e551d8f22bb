//! The path the light takes as the arm moves: from the calibrated light positions at the arm
//! coordinates visited so far, where the light will be at any other coordinate (what adaptive
//! capture needs to predict a light it has not captured).
//!
//! A rotary arm carries the light on a circle, at an angle linear in the arm coordinate; a
//! linear rail carries it on a line, linearly. [`LightPath::fit`] fits the circle (its plane
//! by the points' scatter, the circle in that plane by least squares, the angle as a linear
//! function of the coordinate) and falls back to the line where the points are collinear.
//! No rig geometry is configured: the path is measured, like everything else, from the
//! balls' highlights.

use crate::linalg::{add, dot, norm, scale, sub};
use nalgebra::{Matrix3, Vector3};

/// Smallest number of calibrated positions a path is fitted from.
pub const PATH_MIN_POINTS: usize = 3;

/// Below this ratio of the scatter's middle to largest eigenvalue, the points lie on a
/// line.
const COLLINEAR_RATIO: f64 = 1e-6;

/// Where the light is as a function of the arm coordinate ([`LightPath::fit`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightPath {
    /// On a circle: `centre + radius (cos φ u + sin φ v)`, `φ = rate · t + phase`.
    Circle {
        /// Centre (camera frame).
        centre: [f64; 3],
        /// Unit vectors spanning the circle's plane.
        u: [f64; 3],
        /// See `u`.
        v: [f64; 3],
        /// Radius.
        radius: f64,
        /// Radians per unit of the arm coordinate.
        rate: f64,
        /// Angle at coordinate 0.
        phase: f64,
    },
    /// On a line: `origin + t · step`.
    Line {
        /// Position at coordinate 0.
        origin: [f64; 3],
        /// Displacement per unit of the arm coordinate.
        step: [f64; 3],
    },
}

impl LightPath {
    /// Fits the path through `samples` (arm coordinate, light position). `None` with fewer
    /// than [`PATH_MIN_POINTS`] samples, fewer than two distinct coordinates, or non-finite
    /// values.
    pub fn fit(samples: &[(f64, [f64; 3])]) -> Option<LightPath> {
        let n = samples.len();
        if n < PATH_MIN_POINTS
            || samples
                .iter()
                .any(|(t, p)| !t.is_finite() || p.iter().any(|x| !x.is_finite()))
        {
            return None;
        }
        let nf = n as f64;
        let mean_t = samples.iter().map(|s| s.0).sum::<f64>() / nf;
        let var_t = samples
            .iter()
            .map(|s| (s.0 - mean_t) * (s.0 - mean_t))
            .sum::<f64>();
        if !(var_t > 0.0) {
            return None;
        }
        let mut centroid = [0.0; 3];
        for (_, p) in samples {
            centroid = add(centroid, scale(*p, 1.0 / nf));
        }
        let mut scatter = Matrix3::<f64>::zeros();
        for (_, p) in samples {
            let d = Vector3::from(sub(*p, centroid));
            scatter += d * d.transpose();
        }
        let eig = scatter.symmetric_eigen();
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let axis = |i: usize| -> [f64; 3] {
            let c = eig.eigenvectors.column(order[i]);
            [c[0], c[1], c[2]]
        };
        let (l0, l1) = (eig.eigenvalues[order[0]], eig.eigenvalues[order[1]]);
        if l0 > 0.0 && l1 > COLLINEAR_RATIO * l0 {
            if let Some(path) = Self::fit_circle(samples, centroid, axis(0), axis(1)) {
                return Some(path);
            }
        }
        Self::fit_line(samples, mean_t, var_t)
    }

    fn fit_line(samples: &[(f64, [f64; 3])], mean_t: f64, var_t: f64) -> Option<LightPath> {
        let nf = samples.len() as f64;
        let mut mean_p = [0.0; 3];
        for (_, p) in samples {
            mean_p = add(mean_p, scale(*p, 1.0 / nf));
        }
        let mut step = [0.0; 3];
        for (t, p) in samples {
            step = add(step, scale(sub(*p, mean_p), (t - mean_t) / var_t));
        }
        Some(LightPath::Line {
            origin: sub(mean_p, scale(step, mean_t)),
            step,
        })
    }

    fn fit_circle(
        samples: &[(f64, [f64; 3])],
        centroid: [f64; 3],
        u: [f64; 3],
        v: [f64; 3],
    ) -> Option<LightPath> {
        // Kåsa: x² + y² + D x + E y + F = 0 by linear least squares in the plane.
        let xy: alloc::vec::Vec<(f64, f64, f64)> = samples
            .iter()
            .map(|(t, p)| {
                let d = sub(*p, centroid);
                (*t, dot(d, u), dot(d, v))
            })
            .collect();
        let mut a = Matrix3::<f64>::zeros();
        let mut b = Vector3::<f64>::zeros();
        for &(_, x, y) in &xy {
            let row = Vector3::new(x, y, 1.0);
            a += row * row.transpose();
            b -= row * (x * x + y * y);
        }
        let sol = a.lu().solve(&b)?;
        let (cx, cy) = (-sol[0] / 2.0, -sol[1] / 2.0);
        let r2 = cx * cx + cy * cy - sol[2];
        if !(r2 > 0.0) {
            return None;
        }
        let radius = libm::sqrt(r2);
        // Angles about the centre, unwrapped in coordinate order, then φ = rate·t + phase.
        let mut ang: alloc::vec::Vec<(f64, f64)> = xy
            .iter()
            .map(|&(t, x, y)| (t, libm::atan2(y - cy, x - cx)))
            .collect();
        ang.sort_by(|a, b| a.0.total_cmp(&b.0));
        for i in 1..ang.len() {
            let mut d = ang[i].1 - ang[i - 1].1;
            while d > core::f64::consts::PI {
                d -= 2.0 * core::f64::consts::PI;
            }
            while d < -core::f64::consts::PI {
                d += 2.0 * core::f64::consts::PI;
            }
            ang[i].1 = ang[i - 1].1 + d;
        }
        let nf = ang.len() as f64;
        let mt = ang.iter().map(|a| a.0).sum::<f64>() / nf;
        let mp = ang.iter().map(|a| a.1).sum::<f64>() / nf;
        let (mut stt, mut stp) = (0.0, 0.0);
        for &(t, p) in &ang {
            stt += (t - mt) * (t - mt);
            stp += (t - mt) * (p - mp);
        }
        let rate = stp / stt;
        let centre = add(centroid, add(scale(u, cx), scale(v, cy)));
        let path = LightPath::Circle {
            centre,
            u,
            v,
            radius,
            rate,
            phase: mp - rate * mt,
        };
        path.at(0.0).iter().all(|x| x.is_finite()).then_some(path)
    }

    /// The light's position at arm coordinate `t`.
    pub fn at(&self, t: f64) -> [f64; 3] {
        match *self {
            LightPath::Circle {
                centre,
                u,
                v,
                radius,
                rate,
                phase,
            } => {
                let phi = rate * t + phase;
                add(
                    centre,
                    add(
                        scale(u, radius * libm::cos(phi)),
                        scale(v, radius * libm::sin(phi)),
                    ),
                )
            }
            LightPath::Line { origin, step } => add(origin, scale(step, t)),
        }
    }

    /// The RMS distance of `samples` from the path at their coordinates.
    pub fn rms(&self, samples: &[(f64, [f64; 3])]) -> f64 {
        if samples.is_empty() {
            return 0.0;
        }
        let s: f64 = samples
            .iter()
            .map(|(t, p)| {
                let d = norm(sub(self.at(*t), *p));
                d * d
            })
            .sum();
        libm::sqrt(s / samples.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The arc of `docs/synth.md`'s light: pivot + R (sin θ cos e, sin e, cos θ cos e).
    fn arc(theta_deg: f64) -> [f64; 3] {
        let (th, e) = (theta_deg.to_radians(), 20f64.to_radians());
        add(
            [0.0, 0.0, -1500.0],
            scale([th.sin() * e.cos(), e.sin(), th.cos() * e.cos()], 800.0),
        )
    }

    /// Exact points on an arc: the fit recovers it to rounding (1e-6 mm over an 800 mm
    /// radius), including far outside the fitted coordinates.
    const TOL_EXACT_MM: f64 = 1e-6;

    #[test]
    fn three_points_on_an_arc_give_the_arc() {
        let s: alloc::vec::Vec<_> = [-60.0, 0.0, 60.0].iter().map(|&t| (t, arc(t))).collect();
        let path = LightPath::fit(&s).unwrap();
        assert!(matches!(path, LightPath::Circle { .. }));
        for t in [-90.0, -35.0, 12.5, 85.0] {
            let d = norm(sub(path.at(t), arc(t)));
            assert!(d < TOL_EXACT_MM, "θ = {t}: {d} mm off");
        }
    }

    #[test]
    fn collinear_points_give_a_line_and_too_few_none() {
        let p = |t: f64| [10.0 + 2.0 * t, -5.0, -900.0 + 0.5 * t];
        let s: alloc::vec::Vec<_> = [0.0, 10.0, 30.0].iter().map(|&t| (t, p(t))).collect();
        let path = LightPath::fit(&s).unwrap();
        assert!(matches!(path, LightPath::Line { .. }), "{path:?}");
        assert!(norm(sub(path.at(55.0), p(55.0))) < TOL_EXACT_MM);
        assert_eq!(LightPath::fit(&s[..2]), None);
        let same: alloc::vec::Vec<_> = (0..3).map(|i| (5.0, p(i as f64))).collect();
        assert_eq!(LightPath::fit(&same), None, "one coordinate only");
    }

    /// Positions measured with noise (0.5 mm, as the balls triangulate at 1280 × 960): the
    /// predicted position 25° beyond the fitted span stays within 5 mm.
    const TOL_NOISY_MM: f64 = 5.0;

    #[test]
    fn noisy_points_predict_nearby() {
        let mut rng = crate::rng::XorShift64::new(11);
        let s: alloc::vec::Vec<_> = [-60.0, -20.0, 0.0, 40.0]
            .iter()
            .map(|&t| {
                let mut p = arc(t);
                for x in &mut p {
                    *x += 0.5 * (2.0 * rng.next_f64() - 1.0);
                }
                (t, p)
            })
            .collect();
        let path = LightPath::fit(&s).unwrap();
        assert!(path.rms(&s) < 1.0);
        let d = norm(sub(path.at(65.0), arc(65.0)));
        assert!(d < TOL_NOISY_MM, "{d} mm");
    }
}
