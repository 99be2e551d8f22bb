//! From HDR images to what the fit needs: where the target sphere, the calibration balls and
//! the gray card are (the layout), where each light was and how bright (the lights), and
//! the target's surface points.
//!
//! The layout is detected from the maximum over the lights merged so far (one light leaves
//! part of every sphere in shadow; the maximum fills it in), and what the recording's
//! geometry hints give overrides detection. Pinhole cameras need the physical radii (hints
//! `target_radius_mm`, `ball_radius_mm`) to place the spheres in depth; detected balls are
//! placed from their limb points (`sphere_from_outline`: a pinhole camera images a ball as an
//! ellipse), and each light's highlights come from `highlight_on_sphere`; the gray card's
//! pose comes from the hints (`card`), and its measured region is the central part of its
//! projection.

use std::fmt;

use spherefit::fit::SurfacePoint;
use spherefit::geometry::{
    find_circles, sphere_from_circle, sphere_from_outline, surface, Camera, Circle, DetectParams,
    Intrinsics, Sphere,
};
use spherefit::image::HdrPixels;
use spherefit::lights::{self, Light, LightError};
use spherefit::HdrImage;

use crate::storage::{CardHint, CircleHint, Header};

/// How many calibration balls the rig has.
pub const BALLS: usize = 3;

/// Circles that moved less than this (pixels, centre and radius) count as the same layout.
pub const LAYOUT_TOLERANCE_PX: f64 = 0.02;

/// Pixels within this many pixels of the target's outline are left out of the fit: their
/// normals are grazing and the outline blends them with the background.
pub const LIMB_MARGIN_PX: f64 = 1.5;

/// The gray card's measured region in the image, and its pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CardRegion {
    /// Pixel rectangle `[x0, y0, x1, y1)` well inside the card's projection.
    pub rect: [u32; 4],
    /// Centre (camera frame).
    pub center: [f64; 3],
    /// Unit normal.
    pub normal: [f64; 3],
    /// Diffuse albedo of the card.
    pub albedo: f64,
}

/// Where everything is.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The camera model.
    pub camera: Camera,
    /// The target sphere's image circle.
    pub target_circle: Circle,
    /// The target sphere.
    pub target: Sphere,
    /// The balls' image circles, left to right.
    pub ball_circles: Vec<Circle>,
    /// The balls, in the same order.
    pub balls: Vec<Sphere>,
    /// The gray card, when the hints give its pose.
    pub card: Option<CardRegion>,
}

/// Why the layout could not be established.
#[derive(Debug, Clone, PartialEq)]
pub enum SceneError {
    /// Fewer round bright discs than the target plus the balls.
    NotFound {
        /// Discs found.
        found: usize,
    },
    /// A pinhole camera without a physical radius for `what`.
    MissingRadius(&'static str),
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SceneError::NotFound { found } => write!(
                f,
                "found {found} round bright discs, need the target and {BALLS} balls \
                 (give geometry.target_circle / ball_circles to override)"
            ),
            SceneError::MissingRadius(what) => write!(
                f,
                "a pinhole camera needs geometry.{what} (mm) to place the spheres in depth"
            ),
        }
    }
}

impl std::error::Error for SceneError {}

/// The camera model a recording header describes.
pub fn camera_of(header: &Header) -> Camera {
    match header.intrinsics {
        None => Camera::Orthographic,
        Some(k) => Camera::Pinhole(Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            dist: k.dist,
        }),
    }
}

fn circle(h: &CircleHint) -> Circle {
    Circle {
        cx: h.cx,
        cy: h.cy,
        r: h.r,
    }
}

/// A ball's image circle and the limb points it was fitted to.
type BallOutline = (Circle, Vec<[f64; 2]>);

/// Establishes the layout from `max_image` (the maximum over the lights so far) and the
/// header's hints.
pub fn detect_layout(max_image: &HdrImage, header: &Header) -> Result<Layout, SceneError> {
    let hints = &header.geometry;
    let camera = camera_of(header);
    // Ball circles with the limb points they were fitted to (none when hinted).
    let (target_circle, mut ball_circles): (Circle, Vec<BallOutline>) =
        match (hints.target_circle.as_ref(), hints.ball_circles.len()) {
            (Some(t), n) if n >= 1 => (
                circle(t),
                hints
                    .ball_circles
                    .iter()
                    .map(|b| (circle(b), Vec::new()))
                    .collect(),
            ),
            _ => {
                let found = find_circles(
                    max_image,
                    &DetectParams {
                        // A maximum over the arc: drop limb edges near a terminator.
                        dim_limb_fraction: spherefit::geometry::DIM_LIMB_FRACTION,
                        ..DetectParams::default()
                    },
                );
                if found.len() < 1 + BALLS {
                    return Err(SceneError::NotFound { found: found.len() });
                }
                // Largest is the target; the next BALLS are the balls.
                let t = hints
                    .target_circle
                    .as_ref()
                    .map(circle)
                    .unwrap_or(found[0].circle);
                let balls = found[1..1 + BALLS]
                    .iter()
                    .map(|d| (d.circle, d.edges.clone()))
                    .collect();
                (t, balls)
            }
        };
    ball_circles.sort_by(|a, b| a.0.cx.total_cmp(&b.0.cx));
    let radius = |what: &'static str, r: Option<f64>| match (&camera, r) {
        (Camera::Orthographic, _) => Ok(0.0),
        (Camera::Pinhole(_), Some(r)) => Ok(r),
        (Camera::Pinhole(_), None) => Err(SceneError::MissingRadius(what)),
    };
    let rt = radius("target_radius_mm", hints.target_radius_mm)?;
    let rb = radius("ball_radius_mm", hints.ball_radius_mm)?;
    let target = sphere_from_circle(&camera, &target_circle, rt);
    // Detected balls are placed from their limb points (exact for a pinhole camera's
    // elliptical outline), hinted ones from their circle.
    let balls = ball_circles
        .iter()
        .map(|(c, edges)| {
            sphere_from_outline(&camera, edges, rb)
                .unwrap_or_else(|| sphere_from_circle(&camera, c, rb))
        })
        .collect();
    let ball_circles: Vec<Circle> = ball_circles.into_iter().map(|(c, _)| c).collect();
    let card = hints
        .card
        .as_ref()
        .and_then(|c| card_region(&camera, c, max_image.width, max_image.height));
    Ok(Layout {
        camera,
        target_circle,
        target,
        ball_circles,
        balls,
        card,
    })
}

/// The card's central region: the bounding box of the projection of a square of half the
/// card's size, rotated any way, stays inside the card.
fn card_region(camera: &Camera, card: &CardHint, width: u32, height: u32) -> Option<CardRegion> {
    let n = spherefit::linalg::normalize(card.normal);
    let up = if n[1].abs() < 0.9 {
        [0.0, 1.0, 0.0]
    } else {
        [1.0, 0.0, 0.0]
    };
    let u = spherefit::linalg::normalize(cross(up, n));
    let v = cross(n, u);
    let s = card.size / 4.0;
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for (a, b) in [(-s, -s), (s, -s), (s, s), (-s, s)] {
        let p: [f64; 3] = core::array::from_fn(|i| card.center[i] + a * u[i] + b * v[i]);
        let [px, py] = camera.project(p)?;
        x0 = x0.min(px);
        y0 = y0.min(py);
        x1 = x1.max(px);
        y1 = y1.max(py);
    }
    let clamp = |v: f64, hi: u32| v.clamp(0.0, hi as f64) as u32;
    let rect = [
        clamp(x0.ceil(), width),
        clamp(y0.ceil(), height),
        clamp(x1.floor(), width),
        clamp(y1.floor(), height),
    ];
    (rect[2] > rect[0] && rect[3] > rect[1]).then_some(CardRegion {
        rect,
        center: card.center,
        normal: n,
        albedo: card.albedo,
    })
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

impl Layout {
    /// Whether `other` has the same card and every circle within `tol` pixels (centre and
    /// radius): [`LAYOUT_TOLERANCE_PX`] counts as the same layout; `tol = 0` asks for
    /// identical circles.
    pub fn within(&self, other: &Layout, tol: f64) -> bool {
        let close = |a: &Circle, b: &Circle| {
            (a.cx - b.cx).abs() <= tol && (a.cy - b.cy).abs() <= tol && (a.r - b.r).abs() <= tol
        };
        close(&self.target_circle, &other.target_circle)
            && self.ball_circles.len() == other.ball_circles.len()
            && self
                .ball_circles
                .iter()
                .zip(&other.ball_circles)
                .all(|(a, b)| close(a, b))
            && self.card == other.card
    }

    /// The light seen in `hdr`: position (or direction) from the balls' highlights,
    /// intensity from the gray card when there is one.
    /// `hdr` may be the parts of a frame that hold the balls' and the card's regions
    /// ([`crate::session::LightFrame`]).
    pub fn light<P: HdrPixels + ?Sized>(&self, hdr: &P) -> Result<Light, LightError> {
        let highlights = self
            .ball_circles
            .iter()
            .enumerate()
            .map(|(i, b)| lights::highlight_on_sphere(hdr, &self.camera, b, &self.balls[i], i))
            .collect::<Result<Vec<_>, _>>()?;
        let mut light = lights::light_from_balls(&self.camera, &self.balls, &highlights)?;
        if let Some(card) = &self.card {
            let radiance = lights::card_radiance(hdr, card.rect)?;
            // The core assumes an 18% card; a card of another albedo reflects in proportion.
            let radiance = radiance.map(|l| l * lights::GRAY_CARD_ALBEDO / card.albedo);
            light.intensity = Some(lights::light_intensity(
                &light,
                radiance,
                card.center,
                card.normal,
            )?);
        }
        Ok(light)
    }

    /// The target's visible surface points (pixel centres whose ray hits it, away from the
    /// outline) and their row-major pixel indices, in raster order.
    pub fn surface_points(&self, width: u32, height: u32) -> (Vec<u32>, Vec<SurfacePoint>) {
        let c = &self.target_circle;
        let (mut pixels, mut points) = (Vec::new(), Vec::new());
        let y0 = (c.cy - c.r).floor().max(0.0) as u32;
        let y1 = ((c.cy + c.r).ceil().max(0.0) as u32).min(height);
        let x0 = (c.cx - c.r).floor().max(0.0) as u32;
        let x1 = ((c.cx + c.r).ceil().max(0.0) as u32).min(width);
        for y in y0..y1 {
            for x in x0..x1 {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let d = ((px - c.cx).powi(2) + (py - c.cy).powi(2)).sqrt();
                if d > c.r - LIMB_MARGIN_PX {
                    continue;
                }
                if let Some(hit) = surface(&self.camera, &self.target, px, py) {
                    pixels.push(y * width + x);
                    points.push(SurfacePoint {
                        normal: hit.normal,
                        view: hit.view,
                        position: hit.point,
                    });
                }
            }
        }
        (pixels, points)
    }
}
