//! Spheres in the camera frame: placed from an image circle or outline, and hit by rays.

use alloc::vec::Vec;

use super::{Camera, Circle};
use crate::linalg::{add, dot, norm, normalize, scale, solve, sub};

/// A sphere in the camera frame (pixel units for an orthographic camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sphere {
    /// Centre.
    pub center: [f64; 3],
    /// Radius.
    pub radius: f64,
}

/// Where a pixel's ray meets a sphere.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceHit {
    /// The surface point (camera frame).
    pub point: [f64; 3],
    /// Outward unit normal.
    pub normal: [f64; 3],
    /// Unit vector from the point toward the camera.
    pub view: [f64; 3],
}

/// Places a sphere from its image circle. Orthographic: the circle itself, in pixel units
/// (`radius` is ignored). Pinhole: the outline rays form a cone whose axis points at the
/// centre and whose half-angle α gives the distance `radius / sin α`; `radius` is the
/// physical radius (a rig geometry hint) and sets the unit of the result.
pub fn sphere_from_circle(camera: &Camera, circle: &Circle, radius: f64) -> Sphere {
    match camera {
        Camera::Orthographic => Sphere {
            center: [circle.cx, -circle.cy, 0.0],
            radius: circle.r,
        },
        Camera::Pinhole(_) => {
            const N: usize = 72;
            let pts: Vec<[f64; 2]> = (0..N)
                .map(|k| {
                    let t = 2.0 * core::f64::consts::PI * k as f64 / N as f64;
                    [
                        circle.cx + circle.r * libm::cos(t),
                        circle.cy + circle.r * libm::sin(t),
                    ]
                })
                .collect();
            sphere_from_outline(camera, &pts, radius).unwrap_or_else(|| {
                let (_, d) = camera.ray(circle.cx, circle.cy);
                Sphere { center: d, radius }
            })
        }
    }
}

/// Places a sphere of physical `radius` seen by a pinhole camera from points on its image
/// outline: their rays `d_i` are tangent to the sphere, a cone `a·d_i = cos α` around the
/// direction `a` to the centre, at distance `radius / sin α`. Least squares for
/// `a' = a / cos α` with `a'·d_i = 1`. The outline of a sphere off the optical axis is an
/// ellipse, not a circle; the points themselves carry that shape, where a circle fitted to
/// a part of the outline (limbs next to a terminator dropped) does not. `None` for an
/// orthographic camera, fewer than 3 points, or a degenerate set.
pub fn sphere_from_outline(camera: &Camera, points: &[[f64; 2]], radius: f64) -> Option<Sphere> {
    if matches!(camera, Camera::Orthographic) || points.len() < 3 {
        return None;
    }
    let mut ata = [[0.0f64; 3]; 3];
    let mut atb = [0.0f64; 3];
    for p in points {
        let (_, d) = camera.ray(p[0], p[1]);
        for i in 0..3 {
            for j in 0..3 {
                ata[i][j] += d[i] * d[j];
            }
            atb[i] += d[i];
        }
    }
    let ap = solve(ata, atb)?;
    let n = norm(ap);
    let cos_a = (1.0 / n).min(1.0);
    let sin_a = libm::sqrt((1.0 - cos_a * cos_a).max(1e-30));
    let dist = radius / sin_a;
    let a = scale(ap, 1.0 / n);
    let center = scale(a, dist);
    center
        .iter()
        .all(|v| v.is_finite())
        .then_some(Sphere { center, radius })
}

/// The first intersection of the ray through (`px`, `py`) with `sphere`, or `None` if it
/// misses (or, for a pinhole camera, if the sphere is behind it).
pub fn surface(camera: &Camera, sphere: &Sphere, px: f64, py: f64) -> Option<SurfaceHit> {
    let (o, d) = camera.ray(px, py);
    let oc = sub(o, sphere.center);
    let b = dot(oc, d);
    let c = dot(oc, oc) - sphere.radius * sphere.radius;
    let disc = b * b - c;
    if disc < 0.0 || !disc.is_finite() {
        return None;
    }
    let s = libm::sqrt(disc);
    let t = match camera {
        Camera::Orthographic => -b - s,
        Camera::Pinhole(_) => {
            let t0 = -b - s;
            if t0 > 0.0 {
                t0
            } else {
                return None;
            }
        }
    };
    let point = add(o, scale(d, t));
    let normal = scale(sub(point, sphere.center), 1.0 / sphere.radius);
    Some(SurfaceHit {
        point,
        normal: normalize(normal),
        view: scale(d, -1.0),
    })
}
#[cfg(test)]
mod tests {
    use super::super::camera::test_intrinsics as k;
    use super::*;
    use crate::geometry::{fit_circle, Intrinsics};
    use crate::linalg::cross;

    #[test]
    fn orthographic_surface_normal() {
        let cam = Camera::Orthographic;
        let s = sphere_from_circle(
            &cam,
            &Circle {
                cx: 50.0,
                cy: 40.0,
                r: 20.0,
            },
            1.0,
        );
        let hit = surface(&cam, &s, 60.0, 40.0).unwrap();
        assert!((hit.normal[0] - 0.5).abs() < 1e-12 && hit.normal[1].abs() < 1e-12);
        assert!(hit.normal[2] > 0.0);
        let up = surface(&cam, &s, 50.0, 30.0).unwrap();
        assert!(up.normal[1] > 0.49, "y is up: {:?}", up.normal);
        assert!(surface(&cam, &s, 71.0, 40.0).is_none());
    }

    #[test]
    fn pinhole_sphere_from_circle_recovers_centre() {
        let cam = Camera::Pinhole(Intrinsics {
            dist: [0.0; 5],
            ..k()
        });
        let truth = Sphere {
            center: [150.0, -80.0, -2000.0],
            radius: 20.0,
        };
        // Outline: tangent rays of the true sphere, projected; fit a circle to them.
        let cdir = normalize(truth.center);
        let dist = norm(truth.center);
        let sin_a = truth.radius / dist;
        let cos_a = libm::sqrt(1.0 - sin_a * sin_a);
        let u = normalize([cdir[1], -cdir[0], 0.0]);
        let v = cross(cdir, u);
        let pts: Vec<[f64; 2]> = (0..90)
            .map(|i| {
                let t = i as f64 * core::f64::consts::PI / 45.0;
                let d = add(
                    scale(cdir, cos_a),
                    add(
                        scale(u, sin_a * libm::cos(t)),
                        scale(v, sin_a * libm::sin(t)),
                    ),
                );
                cam.project(scale(d, 1000.0)).unwrap()
            })
            .collect();
        let c = fit_circle(&pts).unwrap();
        let s = sphere_from_circle(&cam, &c, 20.0);
        let err = norm(sub(s.center, truth.center));
        // The outline is a slight ellipse fitted by a circle: allow 0.1% of the distance.
        assert!(err < 1e-3 * dist, "centre error {err}");
    }

    /// An off-axis sphere's outline (an ellipse), half of it seen: the cone fit to the

    #[test]
    fn sphere_from_outline_is_exact_on_a_partial_elliptical_outline() {
        let cam = Camera::Pinhole(Intrinsics {
            dist: [0.0; 5],
            ..k()
        });
        let s = Sphere {
            center: [-100.0, -62.0, -1450.0],
            radius: 20.0,
        };
        let dist = norm(s.center);
        let a = scale(s.center, 1.0 / dist);
        let e1 = normalize([a[2], 0.0, -a[0]]);
        let e2 = cross(a, e1);
        let sin_a = s.radius / dist;
        let cos_a = libm::sqrt(1.0 - sin_a * sin_a);
        let pts: Vec<[f64; 2]> = (0..60)
            .map(|i| {
                let t = core::f64::consts::PI * i as f64 / 59.0;
                let d = add(
                    scale(a, cos_a),
                    add(
                        scale(e1, sin_a * libm::cos(t)),
                        scale(e2, sin_a * libm::sin(t)),
                    ),
                );
                cam.project(scale(d, dist)).unwrap()
            })
            .collect();
        let got = sphere_from_outline(&cam, &pts, s.radius).unwrap();
        // Exact points: numerical noise only (mm at 1.45 m).
        const TOL_OUTLINE_MM: f64 = 1e-6;
        assert!(norm(sub(got.center, s.center)) < TOL_OUTLINE_MM, "{got:?}");
        assert!(sphere_from_outline(&Camera::Orthographic, &pts, 1.0).is_none());
        assert!(sphere_from_outline(&cam, &pts[..2], 1.0).is_none());
    }
}
