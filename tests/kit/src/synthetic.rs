//! Synthetic spheres with known truth, for the tests and the benches: the one generator
//! they share (`spherefit synth` in host-tools is the independent renderer of whole
//! recordings and stays apart from this).
//!
//! Two views of the same kind of scene, a sphere in front of a camera lit by point lights:
//!
//! - [`SphereScene`]: surface points of a unit sphere sampled on a grid, two Ward
//!   materials mixed by a [`Pattern`], point lights on a cone around the view axis, and the
//!   noisy radiance the fit observes per (light, point) through the core's imaging model
//!   ([`LightSource::at`], [`Ward::radiance`]). Used by `tests/fit.rs` and
//!   `benches/fit_vs_scipy.rs`.
//! - [`RigScene`]: an image of a rig (target sphere, three shiny balls, a gray card, one
//!   near point light) ray-cast through a distorted pinhole with 4×4 supersampling, shaded
//!   here with its own Ward lobe (not the core's), with the exact image outline of each
//!   sphere ([`true_circle`]); and [`lambert_sphere_codes`], an orthographic Lambertian
//!   sphere as 16-bit codes. Used by `tests/lights.rs`.
//!
//! Everything is deterministic: noise comes from the core's [`XorShift64`] with the seed
//! given, so the same arguments give the same bits on every platform.
//!
//! Units: [`SphereScene`] is in scene units (unit sphere 10 in front of the camera);
//! [`RigScene`] in millimetres, camera frame (x right, y up, z toward the viewer), pixel
//! (i, j) centred at (i + 0.5, j + 0.5).

use spherefit::fit::{LightSource, SurfacePoint};
use spherefit::geometry::{fit_circle, Camera, Circle, Intrinsics, Sphere};
use spherefit::rng::XorShift64;
use spherefit::ward::Ward;
use spherefit::HdrImage;

/// A Ward material from its parameters.
pub const fn ward(rho_d: [f64; 3], rho_s: [f64; 3], beta: f64) -> Ward {
    Ward { rho_d, rho_s, beta }
}

/// The two materials of the striped test scene: similar brightness, different colour and
/// gloss.
pub const STRIPE_MATERIALS: [Ward; 2] = [
    ward([0.55, 0.25, 0.12], [0.25, 0.22, 0.20], 0.12),
    ward([0.12, 0.25, 0.50], [0.10, 0.12, 0.15], 0.25),
];

/// The weight pattern of a [`SphereScene`] over the image-plane coordinates (u, v) ∈
/// [−1, 1]² of a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pattern {
    /// Two materials of similar brightness in stripes with linear blends between them.
    Stripes,
    /// Marble: a dark material pure on ~6 % of the points (thin veins) with smooth ~20 %
    /// fringes of mixture into a bright base, as the synthetic `marble` preset.
    Veins,
}

impl Pattern {
    /// The true weights `[γ0, γ1]` at (u, v): the pattern's mixture `t` of material 0, times
    /// a shading factor 0.7 on the band v > 0.45 (which lowers γ0 + γ1 below 1).
    pub fn weights(self, u: f64, v: f64) -> [f64; 2] {
        let t = match self {
            // Stripes: t = 1 (material 0), 0 (material 1), linear blends in between.
            Pattern::Stripes => {
                let s = (5.0 * u + 1.5 * v).sin();
                ((s + 0.4) / 0.8).clamp(0.0, 1.0)
            }
            // Veins where |sin| < 0.1, pure base above 0.4, a smoothstep between.
            Pattern::Veins => {
                let s = (std::f64::consts::PI * (1.6 * u + 0.9 * v + 0.3))
                    .sin()
                    .abs();
                let x = ((s - 0.1) / 0.3).clamp(0.0, 1.0);
                x * x * (3.0 - 2.0 * x)
            }
        };
        let shade = if v > 0.45 { 0.7 } else { 1.0 };
        [shade * t, shade * (1.0 - t)]
    }
}

/// Centre of the [`SphereScene`] sphere (radius 1), camera at the origin looking down −z.
pub const SPHERE_CENTRE: [f64; 3] = [0.0, 0.0, -10.0];
/// Distance of the [`SphereScene`] lights from the sphere's centre.
pub const LIGHT_DISTANCE: f64 = 6.0;
/// Intensity of every [`SphereScene`] light.
pub const LIGHT_INTENSITY: [f64; 3] = [30.0, 28.0, 26.0];
/// Relative Gaussian noise of a [`SphereScene`] observation (σ, fraction of the radiance).
pub const NOISE_REL: f64 = 0.005;
/// Absolute Gaussian noise of a [`SphereScene`] observation (σ, radiance units).
pub const NOISE_ABS: f64 = 1e-4;

/// Points of a unit sphere seen by a pinhole camera, with two materials and lights, and
/// what the fit observes there.
#[derive(Debug, Clone)]
pub struct SphereScene {
    /// The surface points (normal, unit vector to the camera, position).
    pub points: Vec<SurfacePoint>,
    /// True weights per point, `[γ0, γ1]`.
    pub truth_w: Vec<[f64; 2]>,
    /// True materials.
    pub truth_m: [Ward; 2],
    /// The lights, in observation order.
    pub lights: Vec<LightSource>,
    /// Per light, per point: the noisy radiance (0 plus noise where the light does not
    /// reach the point).
    pub obs: Vec<Vec<[f32; 3]>>,
}

impl SphereScene {
    /// A unit sphere at [`SPHERE_CENTRE`] sampled on a `grid`×`grid` lattice of its image
    /// square (points with u² + v² > 0.95 dropped), the `materials` mixed by `pattern`,
    /// `n_lights` point lights ([`cone_lights`]), observations with [`NOISE_REL`] relative
    /// plus [`NOISE_ABS`] absolute Gaussian noise from `XorShift64::new(seed)`.
    pub fn new(
        materials: [Ward; 2],
        pattern: Pattern,
        n_lights: usize,
        grid: usize,
        seed: u64,
    ) -> SphereScene {
        let (points, truth_w) = sphere_points(SPHERE_CENTRE, grid, pattern);
        let lights = cone_lights(SPHERE_CENTRE, n_lights);
        let mut rng = XorShift64::new(seed);
        let obs = observe(&points, &truth_w, &materials, &lights, &mut rng);
        SphereScene {
            points,
            truth_w,
            truth_m: materials,
            lights,
            obs,
        }
    }
}

/// Surface points of the unit sphere at `centre` on a `grid`×`grid` lattice of (u, v) ∈
/// [−1, 1]² (cell centres; u² + v² > 0.95 dropped, so no point is grazing), normal
/// (u, v, √(1 − u² − v²)), viewed from the origin; and each point's weights under `pattern`.
pub fn sphere_points(
    centre: [f64; 3],
    grid: usize,
    pattern: Pattern,
) -> (Vec<SurfacePoint>, Vec<[f64; 2]>) {
    let mut points = Vec::new();
    let mut weights = Vec::new();
    for j in 0..grid {
        for i in 0..grid {
            let u = (i as f64 + 0.5) / grid as f64 * 2.0 - 1.0;
            let v = (j as f64 + 0.5) / grid as f64 * 2.0 - 1.0;
            let r2 = u * u + v * v;
            if r2 > 0.95 {
                continue;
            }
            let n = [u, v, (1.0 - r2).sqrt()];
            let pos = [centre[0] + n[0], centre[1] + n[1], centre[2] + n[2]];
            points.push(SurfacePoint {
                normal: n,
                view: unit(pos.map(|x| -x)),
                position: pos,
            });
            weights.push(pattern.weights(u, v));
        }
    }
    (points, weights)
}

/// `n` point lights of [`LIGHT_INTENSITY`] at [`LIGHT_DISTANCE`] from `centre`, their
/// directions spread over a cone around the view axis (up to ~55° off).
pub fn cone_lights(centre: [f64; 3], n: usize) -> Vec<LightSource> {
    (0..n)
        .map(|l| {
            let phi = 2.0 * std::f64::consts::PI * l as f64 / n as f64 + 0.3;
            let theta = (0.25 + 0.7 * ((l * 7 % n) as f64 / n as f64)).min(0.95);
            let d = [
                theta.sin() * phi.cos(),
                theta.sin() * phi.sin(),
                theta.cos(),
            ];
            LightSource::Point {
                position: [
                    centre[0] + LIGHT_DISTANCE * d[0],
                    centre[1] + LIGHT_DISTANCE * d[1],
                    centre[2] + LIGHT_DISTANCE * d[2],
                ],
                intensity: LIGHT_INTENSITY,
            }
        })
        .collect()
}

/// Per light, per point: `Σ_m γ_m · radiance_m` through the core's imaging model, with
/// [`NOISE_REL`] relative and [`NOISE_ABS`] absolute Gaussian noise drawn from `rng` (two
/// draws per sample and channel, lights outer, points inner).
pub fn observe(
    points: &[SurfacePoint],
    weights: &[[f64; 2]],
    materials: &[Ward; 2],
    lights: &[LightSource],
    rng: &mut XorShift64,
) -> Vec<Vec<[f32; 3]>> {
    lights
        .iter()
        .map(|light| {
            points
                .iter()
                .zip(weights)
                .map(|(p, w)| {
                    let mut val = [0.0f64; 3];
                    if let Some((g, irr)) = light.at(p) {
                        for m in 0..2 {
                            let r = materials[m].radiance(&g, irr);
                            for c in 0..3 {
                                val[c] += w[m] * r[c];
                            }
                        }
                    }
                    val.map(|x| {
                        (x * (1.0 + NOISE_REL * rng.normal()) + NOISE_ABS * rng.normal()) as f32
                    })
                })
                .collect()
        })
        .collect()
}

// ------------------------------------------------------------------------------ rig image

/// A rig seen by a pinhole camera: the target sphere, three shiny balls, a square gray
/// card, one near point light with 1/r² fall-off.
#[derive(Debug, Clone, Copy)]
pub struct RigScene {
    /// The camera.
    pub cam: Camera,
    /// Image width, px.
    pub width: u32,
    /// Image height, px.
    pub height: u32,
    /// The target sphere (Lambertian, ρd 0.5 0.4 0.3).
    pub target: Sphere,
    /// The calibration balls (ρd 0.05 0.3 0.05, ρs 0.3, β 0.02).
    pub balls: [Sphere; 3],
    /// Card centre, mm.
    pub card_center: [f64; 3],
    /// Card unit normal.
    pub card_normal: [f64; 3],
    /// Card half side, mm (axis-aligned in x and y).
    pub card_half: f64,
    /// Light position, mm.
    pub light: [f64; 3],
    /// Light intensity per channel (radiance × mm²).
    pub intensity: [f64; 3],
}

/// Stray light: radiance `AMBIENT · ρd` on every surface, so each object shows its outline.
pub const AMBIENT: f64 = 0.01;
/// Albedo of the [`RigScene`] gray card.
pub const CARD_ALBEDO: f64 = 0.18;

impl RigScene {
    /// 1600×1200 behind a ~200 mm lens on a 36 mm sensor with mild barrel distortion (as
    /// a calibrated long lens has), the target (r 40 mm) and balls (r 20 mm) about 2 m away,
    /// a 50 mm card, the light 1.3 m from the balls.
    pub fn lab() -> RigScene {
        let (width, height) = (1600u32, 1200u32);
        let fx = 200.0 / 36.0 * width as f64; // 200 mm lens on a 36 mm wide sensor
        RigScene {
            cam: Camera::Pinhole(Intrinsics {
                fx,
                fy: fx,
                cx: 801.3,
                cy: 598.7,
                dist: [-0.08, 0.3, 2e-4, -1e-4, 0.0],
            }),
            width,
            height,
            target: Sphere {
                center: [3.0, 2.0, -2000.0],
                radius: 40.0,
            },
            balls: [
                Sphere {
                    center: [-130.0, 85.0, -2010.0],
                    radius: 20.0,
                },
                Sphere {
                    center: [131.0, 83.0, -1990.0],
                    radius: 20.0,
                },
                Sphere {
                    center: [2.0, -100.0, -1960.0],
                    radius: 20.0,
                },
            ],
            card_center: [-120.0, -90.0, -2000.0],
            card_normal: [0.0, 0.0, 1.0],
            card_half: 25.0,
            light: [400.0, 500.0, -800.0],
            intensity: [3.0e6, 2.5e6, 2.0e6],
        }
    }

    /// Renders the scene noise-free, 4×4 supersampled per pixel (anti-aliased edges, as a
    /// real lens gives); every pixel valid.
    pub fn render(&self) -> HdrImage {
        const SS: usize = 4;
        let mut img = HdrImage::new(self.width, self.height);
        for y in 0..self.height {
            for x in 0..self.width {
                let mut acc = [0.0f64; 3];
                for sy in 0..SS {
                    for sx in 0..SS {
                        let px = x as f64 + (sx as f64 + 0.5) / SS as f64;
                        let py = y as f64 + (sy as f64 + 0.5) / SS as f64;
                        let (o, d) = self.cam.ray(px, py);
                        let c = self.shade(o, d);
                        for k in 0..3 {
                            acc[k] += c[k] / (SS * SS) as f64;
                        }
                    }
                }
                let i = (y * self.width + x) as usize;
                img.rgb[i] = acc.map(|v| v as f32);
                img.valid[i] = true;
            }
        }
        img
    }

    /// Radiance along one ray (relative units), with the [`AMBIENT`] term.
    fn shade(&self, o: [f64; 3], d: [f64; 3]) -> [f64; 3] {
        let mut best: Option<(f64, usize)> = None;
        let objs = [&self.target, &self.balls[0], &self.balls[1], &self.balls[2]];
        for (k, s) in objs.iter().enumerate() {
            if let Some(t) = hit_sphere(o, d, s) {
                if best.is_none_or(|b| t < b.0) {
                    best = Some((t, k));
                }
            }
        }
        // Card plane.
        let denom = dot(d, self.card_normal);
        if denom.abs() > 1e-12 {
            let t = dot(sub(self.card_center, o), self.card_normal) / denom;
            let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
            let q = sub(p, self.card_center);
            if t > 0.0
                && q[0].abs() <= self.card_half
                && q[1].abs() <= self.card_half
                && best.is_none_or(|b| t < b.0)
            {
                best = Some((t, usize::MAX));
            }
        }
        let Some((t, k)) = best else { return [0.0; 3] };
        let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
        let to_l = sub(self.light, p);
        let r2 = dot(to_l, to_l);
        let l = unit(to_l);
        let v = [-d[0], -d[1], -d[2]];
        let (n, rho_d, rho_s): ([f64; 3], [f64; 3], f64) = if k == usize::MAX {
            (self.card_normal, [CARD_ALBEDO; 3], 0.0)
        } else if k == 0 {
            (unit(sub(p, objs[0].center)), [0.5, 0.4, 0.3], 0.0)
        } else {
            (unit(sub(p, objs[k].center)), [0.05, 0.3, 0.05], 0.3)
        };
        let cos_i = dot(n, l).max(0.0);
        let cos_r = dot(n, v).max(1e-6);
        let mut spec = 0.0;
        if rho_s > 0.0 && cos_i > 0.0 {
            const BETA: f64 = 0.02;
            let h = unit([l[0] + v[0], l[1] + v[1], l[2] + v[2]]);
            let cd = dot(n, h).min(1.0);
            let tan2 = (1.0 - cd * cd) / (cd * cd);
            spec = rho_s * (-tan2 / (BETA * BETA)).exp()
                / (4.0 * std::f64::consts::PI * BETA * BETA * (cos_i * cos_r).sqrt());
        }
        let mut out = [0.0; 3];
        for c in 0..3 {
            let f = rho_d[c] / std::f64::consts::PI + spec;
            out[c] = self.intensity[c] / r2 * f * cos_i + AMBIENT * rho_d[c];
        }
        out
    }
}

/// Ray/sphere: nearest positive t along unit `d` from `o`.
fn hit_sphere(o: [f64; 3], d: [f64; 3], s: &Sphere) -> Option<f64> {
    let oc = sub(o, s.center);
    let b = dot(oc, d);
    let c = dot(oc, oc) - s.radius * s.radius;
    let disc = b * b - c;
    (disc >= 0.0).then(|| -b - disc.sqrt()).filter(|t| *t > 0.0)
}

/// The circle best fitting the exact image outline of sphere `s` (its tangent cone, 360
/// rays, projected): what a perfect detector would report.
pub fn true_circle(cam: &Camera, s: &Sphere) -> Circle {
    let c = unit(s.center);
    let sin_a = s.radius / len(s.center);
    let cos_a = (1.0 - sin_a * sin_a).sqrt();
    // Any unit vector across the axis; (c_y, −c_x, 0) unless the sphere is on the axis.
    let across = [c[1], -c[0], 0.0];
    let u = if dot(across, across) > 1e-24 {
        unit(across)
    } else {
        [1.0, 0.0, 0.0]
    };
    let v = [
        c[1] * u[2] - c[2] * u[1],
        c[2] * u[0] - c[0] * u[2],
        c[0] * u[1] - c[1] * u[0],
    ];
    let pts: Vec<[f64; 2]> = (0..360)
        .map(|i| {
            let t = (i as f64).to_radians();
            let d: Vec<f64> = (0..3)
                .map(|k| c[k] * cos_a + sin_a * (u[k] * t.cos() + v[k] * t.sin()))
                .collect();
            cam.project([d[0] * 1000.0, d[1] * 1000.0, d[2] * 1000.0])
                .expect("the sphere is in front of the camera")
        })
        .collect();
    fit_circle(&pts).expect("a tangent cone projects to a closed outline")
}

/// A Lambertian sphere filling `circle` in a `width`×`height` orthographic image, lit from
/// unit direction `light`, 4×4 supersampled: per pixel the grey 16-bit code
/// `50000 · mean(0.02 + max(0, n·l))` over the sub-samples on the sphere (0 off it).
pub fn lambert_sphere_codes(width: u32, height: u32, circle: Circle, light: [f64; 3]) -> Vec<u16> {
    let mut img = vec![0u16; (width * height) as usize];
    for y in 0..height {
        for x in 0..width {
            let mut acc = 0.0;
            for sy in 0..4 {
                for sx in 0..4 {
                    let nx = (x as f64 + (sx as f64 + 0.5) / 4.0 - circle.cx) / circle.r;
                    let ny = -(y as f64 + (sy as f64 + 0.5) / 4.0 - circle.cy) / circle.r;
                    let q = 1.0 - nx * nx - ny * ny;
                    if q >= 0.0 {
                        acc += 0.02 + dot([nx, ny, q.sqrt()], light).max(0.0);
                    }
                }
            }
            img[(y * width + x) as usize] = (acc / 16.0 * 50000.0) as u16;
        }
    }
    img
}

/// `a − b`.
pub fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
/// `a · b`.
pub fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
/// `|a|`.
pub fn len(a: [f64; 3]) -> f64 {
    dot(a, a).sqrt()
}
/// `a / |a|`.
pub fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = len(a);
    [a[0] / n, a[1] / n, a[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Same arguments, same bits; another seed, other noise but the same geometry.
    #[test]
    fn sphere_scene_is_deterministic() {
        let a = SphereScene::new(STRIPE_MATERIALS, Pattern::Stripes, 3, 12, 5);
        let b = SphereScene::new(STRIPE_MATERIALS, Pattern::Stripes, 3, 12, 5);
        let c = SphereScene::new(STRIPE_MATERIALS, Pattern::Stripes, 3, 12, 6);
        assert_eq!(a.obs, b.obs);
        assert_eq!(a.points, c.points);
        assert_ne!(a.obs, c.obs);
    }

    /// The points lie on the unit sphere with unit normals and views toward the origin.
    #[test]
    fn sphere_points_are_on_the_sphere() {
        /// Unit vectors and radii to f64 rounding.
        const TOL: f64 = 1e-12;
        let (pts, w) = sphere_points(SPHERE_CENTRE, 20, Pattern::Veins);
        assert_eq!(pts.len(), w.len());
        assert!(!pts.is_empty());
        for p in &pts {
            assert!((len(p.normal) - 1.0).abs() < TOL);
            assert!((len(sub(p.position, SPHERE_CENTRE)) - 1.0).abs() < TOL);
            assert!((dot(p.view, unit(p.position)) + 1.0).abs() < TOL);
            assert!(p.normal[2] > 0.0);
        }
        assert!(w.iter().all(|g| g.iter().all(|x| (0.0..=1.0).contains(x))));
    }

    /// The outline of a sphere on the optical axis of the lab camera without its distortion
    /// is the circle of radius f·tan(half angle) about the principal point.
    #[test]
    fn true_circle_of_an_axial_sphere_is_centred() {
        const TOL_PX: f64 = 1e-6;
        let Camera::Pinhole(k) = RigScene::lab().cam else {
            unreachable!("the lab camera is a pinhole")
        };
        let cam = Camera::Pinhole(Intrinsics {
            dist: [0.0; 5],
            ..k
        });
        let (d, r) = (2000.0f64, 40.0);
        let c = true_circle(
            &cam,
            &Sphere {
                center: [0.0, 0.0, -d],
                radius: r,
            },
        );
        let want_r = k.fx * r / (d * d - r * r).sqrt();
        assert!(
            (c.cx - k.cx).abs() < TOL_PX && (c.cy - k.cy).abs() < TOL_PX,
            "{c:?}"
        );
        assert!((c.r - want_r).abs() < TOL_PX, "{c:?} vs {want_r}");
    }
}
