//! The renderer: ray-cast the scene once per pixel centre (4×4 sub-samples on object
//! outlines, averaged: anti-aliased edges), shade it per light position
//! (noiseless radiance, the HDR truth), then expose each radiance image through the
//! bracket with the response curve, shot noise, read noise, 8-bit quantisation and clipping.
//!
//! Guarantees: deterministic (same scene, same seed ⇒ the same bits; each (light, exposure)
//! frame draws from its own generator, so rendering a subset gives the same frames); the
//! truth weights follow the 99.5th-percentile convention (see [`Truth::weight_scale`]).
//!
//! Shading is the renderer's own Ward ([`super::ward`]), never the core's: the truth the
//! later stages are scored against does not share their BRDF code.
//!
//! Units: mm, camera frame, radiance in the light's units (intensity / mm²  × BRDF × cos),
//! exposure `X = radiance × seconds`. Pixel (i, j) has its centre at (i + 0.5, j + 0.5);
//! its ray is `((u − cx)/fx, −(v − cy)/fy, −1)` (image rows grow downward, y grows up).

use crate::storage::imageio::LdrImage;
use spherefit::rng::XorShift64;
use spherefit::ward::Ward;
use spherefit::HdrImage;

use super::scene::{cross, dot, ResponseSpec, Scene};
use super::texture::{normalize, weights};
use super::ward::WardBrdf;

/// Per-pixel label in [`Truth::labels`] (and `truth/labels.png`).
pub mod label {
    /// Nothing (black curtain).
    pub const BACKGROUND: u8 = 0;
    /// The target sphere.
    pub const TARGET: u8 = 1;
    /// The gray card.
    pub const CARD: u8 = 2;
    /// Calibration ball `k` is `BALL0 + k`.
    pub const BALL0: u8 = 3;
}

/// The pinhole camera of a scene.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel centres at i + 0.5).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Distortion k1 k2 p1 p2 k3 (OpenCV).
    pub dist: [f64; 5],
}

impl Pinhole {
    /// The camera of `scene`: principal point at the image centre.
    pub fn of(scene: &Scene) -> Pinhole {
        let f = scene.focal_px();
        Pinhole {
            fx: f,
            fy: f,
            cx: scene.camera.width as f64 / 2.0,
            cy: scene.camera.height as f64 / 2.0,
            dist: scene.camera.dist,
        }
    }
    fn core(&self) -> spherefit::geometry::Intrinsics {
        spherefit::geometry::Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            dist: self.dist,
        }
    }
    /// Unit ray direction through image point (u, v), distortion removed (the core's
    /// `Camera::ray`, so the renderer and the geometry stage share one model).
    pub fn ray(&self, u: f64, v: f64) -> [f64; 3] {
        let [x, y] = if self.dist == [0.0; 5] {
            [(u - self.cx) / self.fx, (v - self.cy) / self.fy]
        } else {
            self.core()
                .undistort((u - self.cx) / self.fx, (v - self.cy) / self.fy)
        };
        normalize([x, -y, -1.0])
    }
    /// Image point of camera-frame point `x` (z < 0), distortion applied.
    pub fn project(&self, x: [f64; 3]) -> [f64; 2] {
        let (a, b) = (x[0] / -x[2], -x[1] / -x[2]);
        let [xd, yd] = if self.dist == [0.0; 5] {
            [a, b]
        } else {
            self.core().distort(a, b)
        };
        [self.cx + self.fx * xd, self.cy + self.fy * yd]
    }
}

/// A sphere's truth: where it is and where its image is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SphereTruth {
    /// Centre, mm.
    pub centre_mm: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
    /// The image outline (an ellipse under a pinhole; nearly a circle with a long lens).
    pub outline: Outline,
    /// Projection of the 3D centre, px (not the outline's centre off-axis).
    pub centre_projection_px: [f64; 2],
}

/// The image of a sphere's silhouette: an ellipse whose major axis points away from the
/// principal point (with lens distortion, the distorted silhouette's extent along those
/// two axes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outline {
    /// Centre x, px.
    pub cx: f64,
    /// Centre y, px.
    pub cy: f64,
    /// Circle radius a circle fit would give: the mean of the semi-axes, px.
    pub r: f64,
    /// Semi-axes (radial, tangential), px.
    pub semi_axes: [f64; 2],
}

/// The gray card's truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CardTruth {
    /// Centre, mm.
    pub centre_mm: [f64; 3],
    /// Unit normal.
    pub normal: [f64; 3],
    /// Unit "up" edge direction (orthogonal to the normal).
    pub up: [f64; 3],
    /// Side, mm.
    pub size_mm: f64,
    /// Albedo.
    pub albedo: f64,
    /// Corners, mm: top-left, top-right, bottom-right, bottom-left as the camera sees them.
    pub corners_mm: [[f64; 3]; 4],
    /// The corners' image points, px.
    pub quad_px: [[f64; 2]; 4],
}

/// One light position's truth.
#[derive(Debug, Clone, PartialEq)]
pub struct LightTruth {
    /// Arm angle the light stands at (for `spherefit synth`: commanded and reported, the
    /// synthetic arm is exact), degrees.
    pub commanded_deg: f64,
    /// Light position, mm.
    pub position_mm: [f64; 3],
    /// Unit vector from the target's centre to the light.
    pub direction: [f64; 3],
    /// Distance from the target's centre, mm.
    pub distance_mm: f64,
    /// Intensity per channel, radiance units × mm².
    pub intensity: [f64; 3],
    /// Per ball, the image point of its mirror point (where the normal bisects the
    /// directions to the light and to the camera: the specular peak's centre), px.
    pub highlights_px: Vec<[f64; 2]>,
}

/// Everything a later stage may be checked against.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    /// The camera.
    pub camera: Pinhole,
    /// The two target materials, under the weight convention.
    pub materials: [Ward; 2],
    /// Per pixel `[γ0, γ1]`; zero off the target.
    pub weights: Vec<[f32; 2]>,
    /// Per pixel object label ([`label`]) of the pixel centre.
    pub labels: Vec<u8>,
    /// Per pixel: on an outline (its sub-samples hit more than one object); its radiance
    /// is the sub-sample mean. The target's truth pixels (`weights.exr` `valid`) are the
    /// target-labelled pixels that are not mixed.
    pub mixed: Vec<bool>,
    /// Per truth pixel, the number of light positions with n·l > [`LIT_COS`] (0 elsewhere);
    /// weights are recoverable only where this is > 0.
    pub lit: Vec<u8>,
    /// The 99.5th percentile of each material's raw texture weight over the target's
    /// whole (not mixed) pixels: the weights were divided by it and the material's ρd, ρs multiplied by it
    /// (1 by construction for the presets, so nothing changes).
    pub weight_scale: [f64; 2],
    /// The target sphere.
    pub target: SphereTruth,
    /// The calibration balls.
    pub balls: Vec<SphereTruth>,
    /// The gray card.
    pub card: CardTruth,
    /// Light positions, in capture order.
    pub lights: Vec<LightTruth>,
    /// The camera response.
    pub response: Response,
    /// Object pixels × lights in a cast shadow (lit side, light blocked by another object;
    /// rendered black). The imaging model the later stages use has no cast shadows; the
    /// presets have none.
    pub cast_shadowed: usize,
}

/// The camera response: a logistic in ln exposure per channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Response {
    /// ln X at code 127.5.
    pub ln_mid: [f64; 3],
    /// S-curve width in ln X.
    pub width: f64,
}

impl Response {
    /// The response `r` describes.
    pub fn of(r: &ResponseSpec) -> Response {
        Response {
            ln_mid: r.ln_mid,
            width: r.width,
        }
    }
    /// Continuous code (0..255, before noise and quantisation) for exposure `x` in channel
    /// `c`.
    pub fn code(&self, c: usize, x: f64) -> f64 {
        if x <= 0.0 {
            return 0.0;
        }
        255.0 / (1.0 + libm::exp(-(libm::log(x) - self.ln_mid[c]) / self.width))
    }
    /// The inverse: ln X of continuous code `z`, with `z` clamped to [0.5, 254.5] (the
    /// curve reaches 0 and 255 only at ln X = ∓∞).
    pub fn ln_exposure(&self, c: usize, z: f64) -> f64 {
        let z = z.clamp(0.5, 254.5);
        self.ln_mid[c] + self.width * libm::log(z / (255.0 - z))
    }
}

/// A rendered recording: noiseless radiance and the bracket per light, and the truth.
#[derive(Debug, Clone)]
pub struct Rendered {
    /// Noiseless radiance per light position (valid everywhere).
    pub radiance: Vec<HdrImage>,
    /// Per light position, the bracket: (exposure seconds, 8-bit RGB frame), shortest first.
    pub frames: Vec<Vec<(f64, LdrImage)>>,
    /// The truth.
    pub truth: Truth,
}

#[derive(Clone, Copy)]
enum Shape {
    Sphere {
        c: [f64; 3],
        r: f64,
    },
    Card {
        c: [f64; 3],
        n: [f64; 3],
        right: [f64; 3],
        up: [f64; 3],
        h: f64,
    },
}

impl Shape {
    /// Nearest ray parameter t > `t_min` along unit `d` from `o`, and the hit normal.
    fn hit(&self, o: [f64; 3], d: [f64; 3], t_min: f64) -> Option<(f64, [f64; 3])> {
        match *self {
            Shape::Sphere { c, r } => {
                let oc = sub(o, c);
                let b = dot(oc, d);
                let disc = b * b - (dot(oc, oc) - r * r);
                if disc < 0.0 {
                    return None;
                }
                let s = libm::sqrt(disc);
                let t = [-b - s, -b + s].into_iter().find(|&t| t > t_min)?;
                let x = add(o, scale(d, t));
                Some((t, scale(sub(x, c), 1.0 / r)))
            }
            Shape::Card { c, n, right, up, h } => {
                let dn = dot(d, n);
                if dn.abs() < 1e-15 {
                    return None;
                }
                let t = dot(sub(c, o), n) / dn;
                if t <= t_min {
                    return None;
                }
                let q = sub(add(o, scale(d, t)), c);
                (dot(q, right).abs() <= h && dot(q, up).abs() <= h).then_some((t, n))
            }
        }
    }
}

struct Surface {
    label: u8,
    x: [f64; 3],
    n: [f64; 3],
    /// Raw texture weights (target only).
    gamma: [f64; 2],
}

/// n·l above which a truth pixel counts as lit in [`Truth::lit`].
pub const LIT_COS: f64 = 0.05;

/// Sub-samples per side on outline pixels.
const SS: usize = 4;

/// The scene cast once: every pixel's surface (centre ray, and the 4×4 sub-samples of
/// outline pixels), the shaders, and the truth that does not depend on the light. A light
/// position is then one [`Stage::radiance`] away: [`render`] shades the scene's own
/// positions; the synthetic camera ([`super::SynthCamera`]) shades wherever the arm is.
pub struct Stage {
    width: u32,
    height: u32,
    /// Objects: index 0 target, 1 card, 2.. balls, each with its label.
    shapes: Vec<(u8, Shape)>,
    /// Per pixel, what its centre ray hits.
    surf: Vec<Option<Surface>>,
    /// Mixed outline pixels and their sub-samples.
    mixed_px: Vec<(usize, Vec<Option<Surface>>)>,
    target_brdf: [WardBrdf; 2],
    ball_brdf: Vec<WardBrdf>,
    card_brdf: WardBrdf,
    /// Stray-light irradiance (`light.ambient`).
    ambient: [f64; 3],
    /// Background radiance (`light.background`).
    background: [f64; 3],
    cam: Pinhole,
    card: CardTruth,
    labels: Vec<u8>,
    mixed: Vec<bool>,
    weight_scale: [f64; 2],
    materials: [Ward; 2],
    weights_px: Vec<[f32; 2]>,
}

impl core::fmt::Debug for Stage {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Stage")
            .field("width", &self.width)
            .field("height", &self.height)
            .field("mixed_pixels", &self.mixed_px.len())
            .finish_non_exhaustive()
    }
}

impl Stage {
    /// Casts `scene`'s primary rays. The scene must have passed [`Scene::validate`] (scene
    /// files and presets do).
    pub fn new(scene: &Scene) -> Stage {
        let cam = Pinhole::of(scene);
        let (w, h) = (scene.camera.width, scene.camera.height);
        let npx = w as usize * h as usize;

        // Objects: index 0 target, 1 card, 2.. balls (label = index + 1 for target and card).
        let card = card_truth(scene, &cam);
        let mut shapes = vec![
            (
                label::TARGET,
                Shape::Sphere {
                    c: scene.target.centre_mm,
                    r: scene.target.radius_mm,
                },
            ),
            (
                label::CARD,
                Shape::Card {
                    c: card.centre_mm,
                    n: card.normal,
                    right: normalize(cross(card.up, card.normal)),
                    up: card.up,
                    h: card.size_mm / 2.0,
                },
            ),
        ];
        for (k, b) in scene.balls.iter().enumerate() {
            shapes.push((
                label::BALL0 + k as u8,
                Shape::Sphere {
                    c: b.centre_mm,
                    r: b.radius_mm,
                },
            ));
        }

        let c_t = scene.target.centre_mm;
        let r_t = scene.target.radius_mm;
        let cast = |u: f64, v: f64| -> Option<Surface> {
            let d = cam.ray(u, v);
            let mut best: Option<(f64, u8, [f64; 3])> = None;
            for (lab, s) in &shapes {
                if let Some((t, n)) = s.hit([0.0; 3], d, 0.0) {
                    if best.is_none_or(|b| t < b.0) {
                        best = Some((t, *lab, n));
                    }
                }
            }
            best.map(|(t, label, n)| {
                let x = scale(d, t);
                let gamma = if label == label::TARGET {
                    weights(&scene.target.texture, scale(sub(x, c_t), 1.0 / r_t))
                } else {
                    [0.0; 2]
                };
                Surface { label, x, n, gamma }
            })
        };
        let label_of = |s: &Option<Surface>| s.as_ref().map_or(label::BACKGROUND, |s| s.label);

        // Primary rays through the pixel centres, once.
        let mut surf: Vec<Option<Surface>> = Vec::with_capacity(npx);
        for j in 0..h {
            for i in 0..w {
                surf.push(cast(i as f64 + 0.5, j as f64 + 0.5));
            }
        }
        let labels: Vec<u8> = surf.iter().map(label_of).collect();

        // Outline pixels: a pixel beside one of another label is cast again with SS×SS
        // sub-samples; if they do not all hit the pixel centre's object it is *mixed*, and its
        // radiance is their mean (a sensor integrates over the pixel), so outlines are
        // anti-aliased. Every other pixel is its centre sample, the model later stages assume.
        let mut mixed_px: Vec<(usize, Vec<Option<Surface>>)> = Vec::new();
        let mut mixed = vec![false; npx];
        for j in 0..h as i64 {
            for i in 0..w as i64 {
                let idx = j as usize * w as usize + i as usize;
                let lab = labels[idx];
                let edge = (-1..=1).any(|dj: i64| {
                    (-1..=1).any(|di: i64| {
                        let (x, y) = (i + di, j + dj);
                        x >= 0
                            && y >= 0
                            && x < w as i64
                            && y < h as i64
                            && labels[y as usize * w as usize + x as usize] != lab
                    })
                });
                if !edge {
                    continue;
                }
                let subs: Vec<Option<Surface>> = (0..SS * SS)
                    .map(|q| {
                        cast(
                            i as f64 + ((q % SS) as f64 + 0.5) / SS as f64,
                            j as f64 + ((q / SS) as f64 + 0.5) / SS as f64,
                        )
                    })
                    .collect();
                if subs.iter().any(|s| label_of(s) != lab) {
                    mixed[idx] = true;
                    mixed_px.push((idx, subs));
                }
            }
        }

        // Weights under the convention: divide by each material's 99.5th percentile over the
        // target's whole (not mixed) pixels.
        let raw: Vec<[f64; 2]> = surf
            .iter()
            .map(|s| s.as_ref().map_or([0.0; 2], |s| s.gamma))
            .collect();
        let mut weight_scale = [1.0; 2];
        for (m, ws) in weight_scale.iter_mut().enumerate() {
            let mut v: Vec<f64> = (0..npx)
                .filter(|&i| labels[i] == label::TARGET && !mixed[i])
                .map(|i| raw[i][m])
                .collect();
            if let Some(p) = percentile(&mut v, 0.995) {
                if p > 0.0 {
                    *ws = p;
                }
            }
        }
        let raw_materials: [Ward; 2] = scene.target.materials.map(Ward::from);
        let materials: [Ward; 2] = core::array::from_fn(|m| {
            let s = weight_scale[m];
            let w = raw_materials[m];
            Ward {
                rho_d: w.rho_d.map(|x| x * s),
                rho_s: w.rho_s.map(|x| x * s),
                beta: w.beta,
            }
        });
        let weights_px: Vec<[f32; 2]> = raw
            .iter()
            .map(|g| {
                [
                    (g[0] / weight_scale[0]) as f32,
                    (g[1] / weight_scale[1]) as f32,
                ]
            })
            .collect();

        // The renderer's own BRDF evaluation (`super::ward`), from the same parameters.
        let shader = |w: &Ward| WardBrdf {
            rho_d: w.rho_d,
            rho_s: w.rho_s,
            alpha: w.beta,
        };
        let target_brdf: [WardBrdf; 2] = raw_materials.map(|w| shader(&w));
        let ball_brdf: Vec<WardBrdf> = scene
            .balls
            .iter()
            .map(|b| shader(&Ward::from(b.material)))
            .collect();
        let card_brdf = WardBrdf {
            rho_d: [card.albedo; 3],
            rho_s: [0.0; 3],
            alpha: 1.0,
        };
        Stage {
            width: w,
            height: h,
            shapes,
            surf,
            mixed_px,
            target_brdf,
            ball_brdf,
            card_brdf,
            ambient: scene.light.ambient,
            background: scene.light.background,
            cam,
            card,
            labels,
            mixed,
            weight_scale,
            materials,
            weights_px,
        }
    }

    /// Stray light: (ρd + ρs)/π · ambient, whatever the light.
    fn ambient(&self, s: &Surface) -> [f64; 3] {
        let a = self.ambient;
        if a == [0.0; 3] {
            return [0.0; 3];
        }
        let refl =
            |w: &WardBrdf, c: usize| (w.rho_d[c] + w.rho_s[c]) * core::f64::consts::FRAC_1_PI;
        core::array::from_fn(|c| {
            let k = match s.label {
                label::TARGET => {
                    s.gamma[0] * refl(&self.target_brdf[0], c)
                        + s.gamma[1] * refl(&self.target_brdf[1], c)
                }
                label::CARD => refl(&self.card_brdf, c),
                k => refl(&self.ball_brdf[(k - label::BALL0) as usize], c),
            };
            k * a[c]
        })
    }

    /// Radiance of one surface sample, and whether another object shadows it.
    fn shade(&self, s: &Surface, light: &LightTruth) -> ([f64; 3], bool) {
        let to_l = sub(light.position_mm, s.x);
        let r2 = dot(to_l, to_l);
        let dist = libm::sqrt(r2);
        let l = scale(to_l, 1.0 / dist);
        let v = normalize(scale(s.x, -1.0));
        let amb = self.ambient(s);
        // Not lit or not seen: the ambient term only.
        if !(dot(s.n, l) > 0.0 && dot(s.n, v) > 0.0) {
            return (amb, false);
        }
        let blocked = self.shapes.iter().any(|(lab, sh)| {
            *lab != s.label && sh.hit(s.x, l, 1e-6).is_some_and(|(t, _)| t < dist)
        });
        if blocked {
            return (amb, true);
        }
        let e = light.intensity.map(|i| i / r2);
        let px = match s.label {
            label::TARGET => {
                let a = self.target_brdf[0].radiance(s.n, l, v, e);
                let b = self.target_brdf[1].radiance(s.n, l, v, e);
                core::array::from_fn(|c| s.gamma[0] * a[c] + s.gamma[1] * b[c])
            }
            label::CARD => self.card_brdf.radiance(s.n, l, v, e),
            k => self.ball_brdf[(k - label::BALL0) as usize].radiance(s.n, l, v, e),
        };
        (core::array::from_fn(|c| px[c] + amb[c]), false)
    }

    /// The noiseless radiance under `light` (valid everywhere), and the number of object
    /// pixels in a cast shadow.
    pub fn radiance(&self, light: &LightTruth) -> (HdrImage, usize) {
        let npx = self.width as usize * self.height as usize;
        let mut cast_shadowed = 0;
        let bg = self.background.map(|x| x as f32);
        let mut rgb: Vec<[f32; 3]> = self
            .surf
            .iter()
            .map(|s| {
                s.as_ref().map_or(bg, |s| {
                    let (px, blocked) = self.shade(s, light);
                    cast_shadowed += blocked as usize;
                    px.map(|x| x as f32)
                })
            })
            .collect();
        for (idx, subs) in &self.mixed_px {
            let mut acc = [0.0f64; 3];
            for s in subs {
                let px = match s {
                    Some(s) => self.shade(s, light).0,
                    None => self.background,
                };
                for c in 0..3 {
                    acc[c] += px[c];
                }
            }
            rgb[*idx] = acc.map(|x| (x / subs.len() as f64) as f32);
        }
        let img = HdrImage::from_parts(self.width, self.height, rgb, vec![true; npx])
            .expect("sizes agree by construction");
        (img, cast_shadowed)
    }

    /// How many of `lights` light each truth pixel with n·l > [`LIT_COS`] (0 elsewhere).
    fn lit(&self, lights: &[LightTruth]) -> Vec<u8> {
        self.surf
            .iter()
            .enumerate()
            .map(|(i, s)| match s {
                Some(s) if s.label == label::TARGET && !self.mixed[i] => lights
                    .iter()
                    .filter(|l| dot(s.n, normalize(sub(l.position_mm, s.x))) > LIT_COS)
                    .count()
                    .min(255)
                    as u8,
                _ => 0,
            })
            .collect()
    }
}

/// Renders `scene` with sensor-noise seed `seed`: the scene's own light positions, each
/// exposed through its bracket. The scene must have passed [`Scene::validate`] (scene
/// files and presets do).
pub fn render(scene: &Scene, seed: u64) -> Rendered {
    let stage = Stage::new(scene);
    let lights = light_truth(scene);
    // How many positions light each truth pixel with n·l > LIT_COS (the fit issue's "lit").
    let lit = stage.lit(&lights);

    let mut cast_shadowed = 0;
    let mut radiance = Vec::with_capacity(lights.len());
    for light in &lights {
        let (img, shadowed) = stage.radiance(light);
        cast_shadowed += shadowed;
        radiance.push(img);
    }

    let response = Response::of(&scene.response);
    let times = scene.exposure_times();
    let frames = radiance
        .iter()
        .enumerate()
        .map(|(k, img)| {
            times
                .iter()
                .enumerate()
                .map(|(j, &t)| (t, expose(scene, &response, img, t, frame_seed(seed, k, j))))
                .collect()
        })
        .collect();

    let cam = stage.cam;
    let sphere = |c: [f64; 3], r: f64| SphereTruth {
        centre_mm: c,
        radius_mm: r,
        outline: outline(&cam, c, r),
        centre_projection_px: cam.project(c),
    };
    let Stage {
        card,
        labels,
        mixed,
        weight_scale,
        materials,
        weights_px,
        ..
    } = stage;
    let truth = Truth {
        camera: cam,
        materials,
        weights: weights_px,
        labels,
        mixed,
        lit,
        weight_scale,
        target: sphere(scene.target.centre_mm, scene.target.radius_mm),
        balls: scene
            .balls
            .iter()
            .map(|b| sphere(b.centre_mm, b.radius_mm))
            .collect(),
        card,
        lights,
        response,
        cast_shadowed,
    };
    Rendered {
        radiance,
        frames,
        truth,
    }
}

/// Exposes one radiance image for `t` seconds: shot noise on the photo-electrons, the
/// response, read noise in codes, rounding, clipping to 0..=255; an exposure at or above
/// saturation (the exposure of code 254.5) is 255 exactly.
pub fn expose(scene: &Scene, resp: &Response, img: &HdrImage, t: f64, seed: u64) -> LdrImage {
    let mut rng = XorShift64::new(seed);
    let e_mid = scene.noise.electrons_at_mid;
    let read = scene.noise.read_codes;
    let x_mid = resp.ln_mid.map(libm::exp);
    let x_sat: [f64; 3] = core::array::from_fn(|c| libm::exp(resp.ln_exposure(c, 254.5)));
    let mut data = Vec::with_capacity(img.pixels() * 3);
    for px in &img.rgb {
        for c in 0..3 {
            let mut x = px[c] as f64 * t;
            if e_mid > 0.0 && x > 0.0 {
                let n = x / x_mid[c] * e_mid;
                x = ((n + libm::sqrt(n) * rng.normal()) / e_mid * x_mid[c]).max(0.0);
            }
            // Read noise is drawn for every sample so the stream does not depend on the
            // content; saturation (at and above the exposure of code 254.5) is a hard 255,
            // as a full well or an ADC ceiling: noise does not pull it down.
            let noise = if read > 0.0 { read * rng.normal() } else { 0.0 };
            let code = if x >= x_sat[c] {
                255.0
            } else {
                libm::round(resp.code(c, x) + noise).clamp(0.0, 255.0)
            };
            data.push(code as u16);
        }
    }
    LdrImage {
        width: img.width,
        height: img.height,
        channels: 3,
        bit_depth: 8,
        data,
    }
}

/// The generator seed of frame `j` of light `k`: a splitmix64 mix, so frames are
/// independent and each can be rendered alone.
pub fn frame_seed(seed: u64, k: usize, j: usize) -> u64 {
    let mut z =
        seed.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(1 + ((k as u64) << 20 | j as u64)));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The light positions of `scene`: [`light_at`] each of its arm angles, in capture order.
pub fn light_truth(scene: &Scene) -> Vec<LightTruth> {
    scene
        .commanded_deg()
        .into_iter()
        .map(|deg| light_at(scene, deg))
        .collect()
}

/// The light when the arm stands at `deg` degrees: the arm geometry of
/// [`super::LightSpec`], an arc of radius `light.radius_mm` about `light.pivot_mm` (default
/// the target's centre) at elevation `e = light.elevation_deg`, the angle θ = `deg` the
/// azimuth from the camera direction (+z) toward +x:
/// position = pivot + R·(sin θ cos e, sin e, cos θ cos e).
pub fn light_at(scene: &Scene, deg: f64) -> LightTruth {
    let l = &scene.light;
    let pivot = l.pivot_mm.unwrap_or(scene.target.centre_mm);
    let e = l.elevation_deg.to_radians();
    let th = deg.to_radians();
    let p = add(
        pivot,
        scale(
            [
                libm::sin(th) * libm::cos(e),
                libm::sin(e),
                libm::cos(th) * libm::cos(e),
            ],
            l.radius_mm,
        ),
    );
    let d = sub(p, scene.target.centre_mm);
    let dist = libm::sqrt(dot(d, d));
    LightTruth {
        commanded_deg: deg,
        position_mm: p,
        direction: scale(d, 1.0 / dist),
        distance_mm: dist,
        intensity: l.intensity,
        highlights_px: scene
            .balls
            .iter()
            .map(|b| Pinhole::of(scene).project(mirror_point(b.centre_mm, b.radius_mm, p)))
            .collect(),
    }
}

/// The point of the sphere (c, r) whose normal bisects the directions to `light` and to
/// the camera at the origin (fixed-point iteration; converges in a few steps for a light
/// well outside the sphere).
fn mirror_point(c: [f64; 3], r: f64, light: [f64; 3]) -> [f64; 3] {
    let mut n = normalize(add(normalize(sub(light, c)), normalize(scale(c, -1.0))));
    for _ in 0..100 {
        let x = add(c, scale(n, r));
        let m = normalize(add(normalize(sub(light, x)), normalize(scale(x, -1.0))));
        let d = sub(m, n);
        n = m;
        if dot(d, d) < 1e-30 {
            break;
        }
    }
    add(c, scale(n, r))
}

fn card_truth(scene: &Scene, cam: &Pinhole) -> CardTruth {
    let c = &scene.card;
    let n = normalize(c.normal);
    let up = normalize(sub(c.up, scale(n, dot(c.up, n))));
    let right = normalize(cross(up, n));
    let hs = c.size_mm / 2.0;
    let corner =
        |sr: f64, su: f64| add(c.centre_mm, add(scale(right, sr * hs), scale(up, su * hs)));
    let corners_mm = [
        corner(-1.0, 1.0),
        corner(1.0, 1.0),
        corner(1.0, -1.0),
        corner(-1.0, -1.0),
    ];
    CardTruth {
        centre_mm: c.centre_mm,
        normal: n,
        up,
        size_mm: c.size_mm,
        albedo: c.albedo,
        corners_mm,
        quad_px: corners_mm.map(|x| cam.project(x)),
    }
}

/// The image of a sphere's silhouette, from 3600 points on its tangent cone.
fn outline(cam: &Pinhole, c: [f64; 3], r: f64) -> Outline {
    let d = libm::sqrt(dot(c, c));
    let axis = scale(c, 1.0 / d);
    let alpha = libm::asin((r / d).min(1.0));
    let e1 = normalize(cross(
        axis,
        if axis[0].abs() < 0.9 {
            [1.0, 0.0, 0.0]
        } else {
            [0.0, 1.0, 0.0]
        },
    ));
    let e2 = cross(axis, e1);
    let pc = cam.project(c);
    let mut radial = [pc[0] - cam.cx, pc[1] - cam.cy];
    let rn = libm::hypot(radial[0], radial[1]);
    radial = if rn > 1e-9 {
        [radial[0] / rn, radial[1] / rn]
    } else {
        [1.0, 0.0]
    };
    let tang = [-radial[1], radial[0]];
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let n = 3600;
    for k in 0..n {
        let phi = 2.0 * core::f64::consts::PI * k as f64 / n as f64;
        let dir = add(
            scale(axis, libm::cos(alpha)),
            scale(
                add(scale(e1, libm::cos(phi)), scale(e2, libm::sin(phi))),
                libm::sin(alpha),
            ),
        );
        let p = cam.project(dir);
        let q = [
            p[0] * radial[0] + p[1] * radial[1],
            p[0] * tang[0] + p[1] * tang[1],
        ];
        for a in 0..2 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    let mid = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    let semi = [(hi[0] - lo[0]) / 2.0, (hi[1] - lo[1]) / 2.0];
    Outline {
        cx: mid[0] * radial[0] + mid[1] * tang[0],
        cy: mid[0] * radial[1] + mid[1] * tang[1],
        r: (semi[0] + semi[1]) / 2.0,
        semi_axes: semi,
    }
}

/// The `q` quantile (nearest rank) of `v`, sorted in place; `None` if empty.
fn percentile(v: &mut [f64], q: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let k = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1;
    Some(v[k])
}

fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::scene::Preset;

    /// ray() and project() invert each other, with and without distortion, and agree with
    /// the core's `Camera` (the geometry stage's model).
    #[test]
    fn rays_and_projections_round_trip_and_match_the_core() {
        let mut s = Scene::preset(Preset::Stripes);
        for dist in [[0.0; 5], [2.0, -30.0, 0.01, -0.02, 100.0]] {
            s.camera.dist = dist;
            let cam = Pinhole::of(&s);
            let core = spherefit::geometry::Camera::Pinhole(cam.core());
            for (u, v) in [(0.5, 0.5), (320.0, 240.0), (639.5, 10.25), (101.3, 470.9)] {
                let d = cam.ray(u, v);
                let p = cam.project(scale(d, 1500.0));
                assert!((p[0] - u).abs() < 1e-9 && (p[1] - v).abs() < 1e-9, "{p:?}");
                let (_, dc) = core.ray(u, v);
                assert!(dot(d, dc) > 1.0 - 1e-15);
                let pc = core.project(scale(d, 1500.0)).unwrap();
                assert!((pc[0] - p[0]).abs() < 1e-9 && (pc[1] - p[1]).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn mirror_point_bisects_light_and_view() {
        let c = [100.0, 62.0, -1520.0];
        let light = [257.0, 274.0, -793.0];
        let x = mirror_point(c, 20.0, light);
        let n = normalize(sub(x, c));
        let h = normalize(add(normalize(sub(light, x)), normalize(scale(x, -1.0))));
        assert!(dot(n, h) > 1.0 - 1e-14);
        assert!((libm::sqrt(dot(sub(x, c), sub(x, c))) - 20.0).abs() < 1e-9);
    }
}
