//! Sphere geometry: cameras, image circles, spheres, per-pixel normals and view vectors,
//! sphere detection and pixel masks.
//!
//! Frames and units:
//! - Pixel coordinates are (column, row), origin at the top-left corner of the top-left
//!   pixel: the centre of pixel (i, j) is (i + 0.5, j + 0.5). [`Circle`]s are in pixels.
//! - The camera frame has x right, y up, z toward the viewer. A [`Camera::Pinhole`] sits at
//!   the origin looking down −z; lengths are in whatever unit the caller gives the sphere
//!   radius in (mm, m). A [`Camera::Orthographic`] view is along −z and its frame is in
//!   pixel units: x = column, y = −row, z = 0 through the sphere centre.
//! - [`Intrinsics`] follow OpenCV (fx, fy, cx, cy in pixels; k1 k2 p1 p2 k3) except that the
//!   principal point is in *this* pixel convention (OpenCV's cx + 0.5); the calibration
//!   reader in host-tools does that shift.
//!
//! Guarantees: every function is total on finite input; a ray that misses, a degenerate
//! edge set or a point behind the camera gives `None`, never a panic or a NaN result.

// Comparisons are written `!(x > y)` on purpose throughout: a NaN must fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use alloc::vec;
use alloc::vec::Vec;

use crate::image::HdrImage;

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

/// Pinhole intrinsics with OpenCV's five-term distortion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along columns (pixels).
    pub fx: f64,
    /// Focal length along rows (pixels).
    pub fy: f64,
    /// Principal point column, centre of pixel i at i + 0.5.
    pub cx: f64,
    /// Principal point row, centre of pixel j at j + 0.5.
    pub cy: f64,
    /// k1 k2 p1 p2 k3, OpenCV order.
    pub dist: [f64; 5],
}

impl Intrinsics {
    /// Applies the distortion model to normalised (OpenCV-frame) coordinates.
    pub fn distort(&self, x: f64, y: f64) -> [f64; 2] {
        let [k1, k2, p1, p2, k3] = self.dist;
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
        [
            x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
            y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
        ]
    }
    /// Inverts [`Intrinsics::distort`] by fixed-point iteration (OpenCV's scheme), refined
    /// by Newton steps on the forward model so the round trip is exact to ~1e-12.
    pub fn undistort(&self, xd: f64, yd: f64) -> [f64; 2] {
        let (mut x, mut y) = (xd, yd);
        for _ in 0..20 {
            let [k1, k2, p1, p2, k3] = self.dist;
            let r2 = x * x + y * y;
            let radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3));
            if radial.abs() < 1e-9 {
                break;
            }
            let dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x);
            let dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y;
            let (nx, ny) = ((xd - dx) / radial, (yd - dy) / radial);
            let moved = (nx - x).abs() + (ny - y).abs();
            x = nx;
            y = ny;
            if moved < 1e-15 {
                break;
            }
        }
        if self.dist == [0.0; 5] {
            return [x, y];
        }
        // Newton on the forward model with a numerical Jacobian.
        for _ in 0..3 {
            let f = self.distort(x, y);
            let (ex, ey) = (f[0] - xd, f[1] - yd);
            if ex.abs() + ey.abs() < 1e-15 {
                break;
            }
            let h = 1e-7;
            let fx = self.distort(x + h, y);
            let fy = self.distort(x, y + h);
            let (a, c) = ((fx[0] - f[0]) / h, (fx[1] - f[1]) / h);
            let (b, d) = ((fy[0] - f[0]) / h, (fy[1] - f[1]) / h);
            let det = a * d - b * c;
            if det.abs() < 1e-12 {
                break;
            }
            x -= (d * ex - b * ey) / det;
            y -= (-c * ex + a * ey) / det;
        }
        [x, y]
    }
}

/// How pixels map to rays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Camera {
    /// Parallel projection along −z; frame in pixel units (x = column, y = −row).
    Orthographic,
    /// Perspective camera at the origin looking down −z.
    Pinhole(Intrinsics),
}

impl Camera {
    /// The ray through image point (`px`, `py`): origin and unit direction (into the scene).
    /// Distortion is removed here. For [`Camera::Orthographic`] the origin lies on the plane
    /// z = 0 and the ray is a whole line (the camera is at z = +∞).
    pub fn ray(&self, px: f64, py: f64) -> ([f64; 3], [f64; 3]) {
        match self {
            Camera::Orthographic => ([px, -py, 0.0], [0.0, 0.0, -1.0]),
            Camera::Pinhole(k) => {
                let xd = (px - k.cx) / k.fx;
                let yd = (py - k.cy) / k.fy;
                let [x, y] = k.undistort(xd, yd);
                // OpenCV frame (x right, y down, z forward) to ours (x right, y up, z back).
                ([0.0; 3], normalize([x, -y, -1.0]))
            }
        }
    }
    /// The image point of camera-frame point `p`, or `None` behind a pinhole camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        match self {
            Camera::Orthographic => Some([p[0], -p[1]]),
            Camera::Pinhole(k) => {
                if p[2] >= -1e-12 {
                    return None;
                }
                let x = p[0] / -p[2];
                let y = -p[1] / -p[2];
                let [xd, yd] = k.distort(x, y);
                Some([k.fx * xd + k.cx, k.fy * yd + k.cy])
            }
        }
    }
    /// Unit vector from a scene point toward the camera.
    pub fn view(&self, p: [f64; 3]) -> [f64; 3] {
        match self {
            Camera::Orthographic => [0.0, 0.0, 1.0],
            Camera::Pinhole(_) => normalize([-p[0], -p[1], -p[2]]),
        }
    }
}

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
    let ap = solve3(ata, atb)?;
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
    let [d, e, f] = solve3(ata, atb)?;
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
        let Some(step) = solve3(jtj, jtr) else { break };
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

/// Sub-pixel boundary points of a binary mask (row-major, `width × height`): the midpoint
/// between the centres of every 4-neighbour pair with one pixel in and one out.
pub fn mask_edge_points(mask: &[bool], width: u32, height: u32) -> Vec<[f64; 2]> {
    let (w, h) = (width as usize, height as usize);
    let mut pts = Vec::new();
    if mask.len() != w * h {
        return pts;
    }
    for y in 0..h {
        for x in 0..w {
            let m = mask[y * w + x];
            if x + 1 < w && mask[y * w + x + 1] != m {
                pts.push([x as f64 + 1.0, y as f64 + 0.5]);
            }
            if y + 1 < h && mask[(y + 1) * w + x] != m {
                pts.push([x as f64 + 0.5, y as f64 + 1.0]);
            }
        }
    }
    pts
}

/// Tuning of [`find_circles`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectParams {
    /// Smallest accepted radius (pixels).
    pub min_radius: f64,
    /// Largest RMS distance of the sub-pixel edge points from the fitted circle, as a
    /// fraction of the radius; blobs above it (cards, highlights, clutter) are not circles.
    pub max_rms_fraction: f64,
    /// Number of radial profiles sampled for the sub-pixel edge.
    pub rays: usize,
    /// Edges whose inside level (1.2 px in) is below this fraction of the median edge's
    /// are dropped before the circle fit; 0 keeps them all (the default). For a maximum
    /// over a light arc, where some limb stays near a terminator under every light (the
    /// shading still falls steeply into the limb there and biases the edge inward), the
    /// rig's layout detection uses [`DIM_LIMB_FRACTION`].
    pub dim_limb_fraction: f64,
}

impl Default for DetectParams {
    fn default() -> Self {
        DetectParams {
            min_radius: 8.0,
            max_rms_fraction: 0.02,
            rays: 360,
            dim_limb_fraction: 0.0,
        }
    }
}

/// A circle found by [`find_circles`].
#[derive(Debug, Clone, PartialEq)]
pub struct DetectedCircle {
    /// The sub-pixel circle.
    pub circle: Circle,
    /// RMS distance of its edge points from it (pixels).
    pub rms: f64,
    /// Pixels in the thresholded blob.
    pub area: usize,
    /// The sub-pixel limb points the circle was fitted to (the inliers): under a pinhole
    /// camera a sphere's outline is an ellipse, and [`sphere_from_outline`] places the
    /// sphere from these points without the circle's approximation.
    pub edges: Vec<[f64; 2]>,
}

/// Luminance (mean of RGB) of each pixel. An HDR merge marks a pixel invalid when it was
/// clipped *or* black in every exposure, so an invalid region (4-connected) takes the
/// smallest valid luminance on its border: a clipped highlight is ringed by bright pixels
/// and stays bright, an under-exposed background borders dark pixels and stays dark.
pub fn luminance(image: &HdrImage) -> Vec<f32> {
    let (w, h) = (image.width as usize, image.height as usize);
    let mut lum: Vec<f32> = image
        .rgb
        .iter()
        .map(|c| (c[0] + c[1] + c[2]) / 3.0)
        .collect();
    let bad: Vec<bool> = lum
        .iter()
        .zip(&image.valid)
        .map(|(l, v)| !*v || !l.is_finite())
        .collect();
    if !bad.iter().any(|b| *b) {
        return lum;
    }
    let (label, sizes) = components(&bad, image.width, image.height);
    let mut border_min = vec![f32::INFINITY; sizes.len()];
    for (i, &id) in label.iter().enumerate() {
        if id == 0 {
            continue;
        }
        let (x, y) = (i % w, i / w);
        let mut look = |j: usize| {
            if !bad[j] {
                border_min[id as usize] = border_min[id as usize].min(lum[j]);
            }
        };
        if x > 0 {
            look(i - 1);
        }
        if x + 1 < w {
            look(i + 1);
        }
        if y > 0 {
            look(i - w);
        }
        if y + 1 < h {
            look(i + w);
        }
    }
    for (l, &id) in lum.iter_mut().zip(&label) {
        if id != 0 {
            let b = border_min[id as usize];
            *l = if b.is_finite() { b } else { 0.0 };
        }
    }
    lum
}

/// Otsu's threshold on values in `0..=hi` (256 bins).
fn otsu(values: &[f32], hi: f32) -> f32 {
    const BINS: usize = 256;
    let mut hist = [0usize; BINS];
    for &v in values {
        let b = ((v / hi) * (BINS - 1) as f32).clamp(0.0, (BINS - 1) as f32) as usize;
        hist[b] += 1;
    }
    let total = values.len() as f64;
    let sum_all: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &c)| i as f64 * c as f64)
        .sum();
    let (mut w0, mut sum0, mut best, mut best_t) = (0.0f64, 0.0f64, -1.0f64, 0usize);
    for (t, &c) in hist.iter().enumerate() {
        w0 += c as f64;
        sum0 += t as f64 * c as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let m0 = sum0 / w0;
        let m1 = (sum_all - sum0) / w1;
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = t;
        }
    }
    (best_t as f32 + 0.5) / (BINS - 1) as f32 * hi
}

/// Labels 4-connected components of `mask`; returns one label per pixel (0 = outside)
/// and the pixel count per label (index 0 unused).
pub fn components(mask: &[bool], width: u32, height: u32) -> (Vec<u32>, Vec<usize>) {
    let (w, h) = (width as usize, height as usize);
    let mut label = vec![0u32; w * h];
    let mut sizes = vec![0usize];
    let mut stack = Vec::new();
    for start in 0..(w * h).min(mask.len()) {
        if !mask[start] || label[start] != 0 {
            continue;
        }
        let id = sizes.len() as u32;
        sizes.push(0);
        label[start] = id;
        stack.push(start);
        while let Some(i) = stack.pop() {
            sizes[id as usize] += 1;
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if mask[j] && label[j] == 0 {
                    label[j] = id;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
    }
    (label, sizes)
}

/// Bilinear sample of `lum` at image point (px, py) (pixel centres at +0.5), clamped.
fn bilinear(lum: &[f32], w: usize, h: usize, px: f64, py: f64) -> f64 {
    let x = (px - 0.5).clamp(0.0, (w - 1) as f64);
    let y = (py - 0.5).clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x as usize, y as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = (x - x0 as f64, y - y0 as f64);
    let g = |xx: usize, yy: usize| lum[yy * w + xx] as f64;
    (g(x0, y0) * (1.0 - fx) + g(x1, y0) * fx) * (1.0 - fy)
        + (g(x0, y1) * (1.0 - fx) + g(x1, y1) * fx) * fy
}

/// Edge radius along the ray from `c0`'s centre in direction (`ux`, `uy`): see
/// [`find_circles`]. `None` if the profile does not drop.
fn radial_edge(
    lum: &[f32],
    logs: &[f32],
    w: usize,
    h: usize,
    c0: &Circle,
    ux: f64,
    uy: f64,
) -> Option<(f64, f64)> {
    const REACH: f64 = 6.0;
    const STEP: f64 = 0.1;
    const SIDE: f64 = 1.2;
    const OUT: f64 = 2.5;
    let at = |rr: f64| bilinear(lum, w, h, c0.cx + rr * ux, c0.cy + rr * uy);
    let at_log = |rr: f64| bilinear(logs, w, h, c0.cx + rr * ux, c0.cy + rr * uy);
    let steps = (2.0 * REACH / STEP) as usize;
    let drops: Vec<(f64, f64)> = (0..=steps)
        .map(|s| {
            let rr = (c0.r - REACH + s as f64 * STEP).max(0.5);
            (rr, at_log(rr - 0.5) - at_log(rr + 0.5))
        })
        .collect();
    let top = drops.iter().fold(0.0f64, |m, d| m.max(d.1));
    // A limb is a step: the luminance falls by a factor 1.5 or more within a pixel. A
    // terminator (where no light reaches) fades over many pixels and is no edge.
    if !(top >= MIN_LIMB_LOG_DROP) {
        return None;
    }
    // The limb is the outermost strong drop (to the background): shading inside the disc
    // (a terminator, a highlight) can drop as steeply, but never outside the limb.
    let best_r = (1..drops.len().saturating_sub(1))
        .rev()
        .find(|&i| {
            drops[i].1 >= 0.5 * top && drops[i].1 >= drops[i - 1].1 && drops[i].1 >= drops[i + 1].1
        })
        .map(|i| drops[i].0);
    let re = best_r?;
    // Inside reference close to the limb (shading that falls toward it would bias a far
    // one inward); outside reference farther out, where the background is flat.
    let inside = at(re - SIDE);
    let outside = at(re + OUT);
    if !(inside > outside) {
        return None;
    }
    let level = 0.5 * (inside + outside);
    let fine = STEP / 4.0;
    let n = ((SIDE + OUT) / fine) as usize;
    let mut prev = inside;
    let mut found = None;
    for s in 1..=n {
        let rr = re - SIDE + s as f64 * fine;
        let v = at(rr);
        if prev >= level && v < level {
            found = Some(rr - fine + (prev - level) / (prev - v) * fine);
        }
        prev = v;
    }
    found.map(|r| (r, inside))
}

/// [`DetectParams::dim_limb_fraction`] for a maximum over a light arc. Measured on the
/// synthetic rig at 1280×960 (20°-elevation arc): ball circles biased up to 0.29 px without
/// it, within 0.05 px with it.
pub const DIM_LIMB_FRACTION: f64 = 0.3;

/// Smallest drop of log luminance across one pixel that counts as a limb (ln 1.5).
const MIN_LIMB_LOG_DROP: f64 = 0.405;

/// Edge points of at least this residual (pixels) are always kept as inliers.
const INLIER_MIN_PX: f64 = 0.5;

/// From a first circle to the sub-pixel one: edges along `params.rays` radial profiles
/// ([`radial_edge`]), a circle fit, then the edges within 3 robust sigmas (at least
/// [`INLIER_MIN_PX`]) refitted; three passes, each searching around the last circle. Edges
/// that are not on the limb (a terminator where every light leaves the sphere dark, a
/// neighbour) fall out. Accepted when the inliers cover a contiguous third of the outline
/// and their RMS is within `max_rms_fraction` of the radius.
fn refine_circle(
    lum: &[f32],
    logs: &[f32],
    w: usize,
    h: usize,
    c0: Circle,
    params: &DetectParams,
) -> Option<(Circle, f64, Vec<[f64; 2]>)> {
    let rays = params.rays.max(12);
    let mut c = c0;
    let mut inlier = vec![false; rays];
    let mut pts: Vec<(usize, [f64; 2])> = Vec::with_capacity(rays);
    let mut levels: Vec<f64> = Vec::with_capacity(rays);
    for _ in 0..3 {
        pts.clear();
        for k in 0..rays {
            let a = 2.0 * core::f64::consts::PI * k as f64 / rays as f64;
            let (ux, uy) = (libm::cos(a), libm::sin(a));
            if let Some((rr, inside)) = radial_edge(lum, logs, w, h, &c, ux, uy) {
                let (ex, ey) = (c.cx + rr * ux, c.cy + rr * uy);
                if ex > 0.0 && ey > 0.0 && ex < w as f64 && ey < h as f64 {
                    pts.push((k, [ex, ey]));
                    levels.push(inside);
                }
            }
        }
        // Dim limbs (next to a terminator) are biased inward: the shading still falls
        // steeply into the limb there. Keep the edges whose inside level is at least
        // `params.dim_limb_fraction` of the median edge's.
        let mut sorted_levels = levels.clone();
        sorted_levels.sort_unstable_by(|a, b| a.total_cmp(b));
        if let Some(&med) = sorted_levels.get(sorted_levels.len() / 2) {
            let mut j = 0;
            pts.retain(|_| {
                let keep = levels[j] >= params.dim_limb_fraction * med;
                j += 1;
                keep
            });
        }
        levels.clear();
        let all: Vec<[f64; 2]> = pts.iter().map(|p| p.1).collect();
        let fit = fit_circle(&all)?;
        let mut res: Vec<f64> = all
            .iter()
            .map(|p| libm::fabs(libm::hypot(p[0] - fit.cx, p[1] - fit.cy) - fit.r))
            .collect();
        let mut sorted = res.clone();
        sorted.sort_unstable_by(|a, b| a.total_cmp(b));
        let tol = (3.0 * 1.4826 * sorted[sorted.len() / 2]).max(INLIER_MIN_PX);
        inlier.iter_mut().for_each(|f| *f = false);
        let mut keep = Vec::with_capacity(all.len());
        for ((k, p), r) in pts.iter().zip(res.iter_mut()) {
            if *r <= tol {
                inlier[*k] = true;
                keep.push(*p);
            }
        }
        c = fit_circle(&keep)?;
    }
    // Longest circular run of inlier rays, gaps of up to 2 rays bridged.
    let (mut best, mut run, mut gap) = (0usize, 0usize, 0usize);
    for k in 0..2 * rays {
        if inlier[k % rays] {
            run += gap + 1;
            gap = 0;
        } else {
            gap += 1;
            if gap > 2 {
                run = 0;
                gap = 0;
            }
        }
        best = best.max(run.min(rays));
    }
    if best < rays / 3 {
        return None;
    }
    let keep: Vec<[f64; 2]> = pts
        .iter()
        .filter(|(k, _)| inlier[*k])
        .map(|p| p.1)
        .collect();
    let rms = circle_rms(&c, &keep);
    (rms <= params.max_rms_fraction * c.r).then_some((c, rms, keep))
}

/// Finds bright discs (spheres, balls) in `image`, typically the maximum over all lights.
///
/// Otsu threshold on log luminance, 4-connected blobs, a first circle from each blob's
/// pixel boundary, then a sub-pixel edge along `rays` radial profiles: the outermost drop
/// in log luminance at least half as steep as the steepest within 6 px of the first circle,
/// refined to where the profile crosses half-way between its values 1.2 px inside and
/// 2.5 px outside (a local half-maximum, so shading that falls toward the limb does not
/// bias it); off-limb edges are trimmed as outliers (see `refine_circle`). Blobs whose
/// inlier edges are not round to `max_rms_fraction`, or cover less than a third of the
/// outline, are dropped. Sorted by radius, largest first.
pub fn find_circles(image: &HdrImage, params: &DetectParams) -> Vec<DetectedCircle> {
    let (w, h) = (image.width as usize, image.height as usize);
    let lum = luminance(image);
    if lum.is_empty() {
        return Vec::new();
    }
    // Threshold against a robust top (99.5th percentile) so a few specular pixels don't
    // squeeze the histogram.
    let mut sorted: Vec<f32> = lum.iter().copied().filter(|v| v.is_finite()).collect();
    sorted.sort_unstable_by(|a, b| a.total_cmp(b));
    let hi = sorted[(sorted.len() - 1) * 995 / 1000].max(f32::MIN_POSITIVE);
    // Otsu in the log domain: a shaded sphere spans decades, its background sits at the
    // floor, and the log keeps the dim limb on the sphere's side of the threshold.
    let to_logs = |floor: f32| -> Vec<f32> {
        lum.iter()
            .map(|&v| libm::logf(v.clamp(floor, hi) / floor))
            .collect()
    };
    let floor0 = hi * 1e-4;
    let logs0 = to_logs(floor0);
    let t0 = otsu(&logs0, libm::logf(hi / floor0));
    // Second pass: the floor goes to twice the 99th percentile of the background found
    // by the first, so sensor noise there (even sparse speckle on black) is flat in the
    // log and fakes no steep drops.
    let mut bg: Vec<f32> = lum
        .iter()
        .zip(&logs0)
        .filter(|(_, l)| **l <= t0)
        .map(|(v, _)| *v)
        .collect();
    bg.sort_unstable_by(|a, b| a.total_cmp(b));
    let bg99 = bg
        .get(bg.len().saturating_sub(1) * 99 / 100)
        .copied()
        .unwrap_or(0.0);
    let floor = (2.0 * bg99).clamp(floor0, hi * 0.5);
    let logs = to_logs(floor);
    let top = libm::logf(hi / floor);
    // Otsu splits two classes; with a dim class (small balls) beside a bright one (the
    // target) it can put the dim one in the background, so anything twice the floor (four
    // times the background's 99th percentile) is foreground too.
    let t = otsu(&logs, top).min(core::f32::consts::LN_2);
    let mask: Vec<bool> = logs.iter().map(|&v| v > t).collect();
    let (label, sizes) = components(&mask, image.width, image.height);
    let min_area = (core::f64::consts::PI * params.min_radius * params.min_radius * 0.5) as usize;
    let mut out = Vec::new();
    for (id, &size) in sizes.iter().enumerate().skip(1) {
        if size < min_area.max(3) {
            continue;
        }
        let blob: Vec<bool> = label.iter().map(|&l| l == id as u32).collect();
        let pts = mask_edge_points(&blob, image.width, image.height);
        let Some(c0) = fit_circle(&pts) else { continue };
        if c0.r < params.min_radius {
            continue;
        }
        let Some((c, rms, edges)) = refine_circle(&lum, &logs, w, h, c0, params) else {
            continue;
        };
        out.push(DetectedCircle {
            circle: c,
            rms,
            area: size,
            edges,
        });
    }
    out.sort_by(|a, b| b.circle.r.total_cmp(&a.circle.r));
    out
}

/// Per-pixel reasons a pixel is left out of the fit, as bit flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixelMask(pub u8);

impl PixelMask {
    /// Not on the sphere.
    pub const BACKGROUND: u8 = 1;
    /// Attached shadow: n·l ≤ ε.
    pub const SHADOW: u8 = 2;
    /// Clipped (invalid after the HDR merge, or at the sensor's top code).
    pub const CLIPPED: u8 = 4;
    /// Below the usable signal level.
    pub const DARK: u8 = 8;
    /// True if no flag is set (the pixel is usable).
    pub fn usable(self) -> bool {
        self.0 == 0
    }
    /// True if `flag` is set.
    pub fn has(self, flag: u8) -> bool {
        self.0 & flag != 0
    }
}

/// Light as seen from a surface point: a distant direction or a point position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightAt {
    /// Unit direction toward a distant light.
    Direction([f64; 3]),
    /// Position of a point light (camera frame, same unit as the sphere).
    Point([f64; 3]),
}

impl LightAt {
    /// Unit vector from `p` toward the light.
    pub fn toward(&self, p: [f64; 3]) -> [f64; 3] {
        match self {
            LightAt::Direction(d) => normalize(*d),
            LightAt::Point(q) => normalize(sub(*q, p)),
        }
    }
}

/// Masks one HDR image of `sphere` lit by `light`: background (ray misses the sphere),
/// attached shadow (n·l ≤ `shadow_eps`), clipped (invalid pixel), dark (luminance below
/// `dark`). Row-major, one [`PixelMask`] per pixel.
pub fn masks(
    image: &HdrImage,
    camera: &Camera,
    sphere: &Sphere,
    light: &LightAt,
    shadow_eps: f64,
    dark: f32,
) -> Vec<PixelMask> {
    let w = image.width as usize;
    let mut out = vec![PixelMask::default(); image.pixels()];
    for (i, m) in out.iter_mut().enumerate() {
        let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
        let Some(hit) = surface(camera, sphere, x, y) else {
            m.0 |= PixelMask::BACKGROUND;
            continue;
        };
        if dot(hit.normal, light.toward(hit.point)) <= shadow_eps {
            m.0 |= PixelMask::SHADOW;
        }
        if !image.valid[i] {
            m.0 |= PixelMask::CLIPPED;
        } else {
            let c = image.rgb[i];
            if (c[0] + c[1] + c[2]) / 3.0 < dark {
                m.0 |= PixelMask::DARK;
            }
        }
    }
    out
}

/// Solves a 3×3 system (see [`solve_n`]).
pub(crate) fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    solve_n(a, b)
}

/// Solves an N×N system by Gaussian elimination with partial pivoting; `None` if singular
/// (pivot below 1e-13 of the largest entry) or not finite.
#[allow(clippy::needless_range_loop)] // index form mirrors the textbook elimination
pub(crate) fn solve_n<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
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

pub(crate) fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
pub(crate) fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    libm::sqrt(dot(a, a))
}
/// `a / |a|`, or `a` unchanged if it is zero.
pub fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = norm(a);
    if n > 0.0 {
        scale(a, 1.0 / n)
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Round-trip of project/ray and of distortion: numerical noise only.
    const TOL_ROUNDTRIP_PX: f64 = 1e-8;
    /// Circle fit on exact points: numerical noise only.
    const TOL_FIT_EXACT: f64 = 1e-9;

    fn k() -> Intrinsics {
        Intrinsics {
            fx: 1500.0,
            fy: 1510.0,
            cx: 640.3,
            cy: 480.7,
            dist: [-0.12, 0.05, 0.001, -0.0007, 0.01],
        }
    }

    #[test]
    fn pinhole_ray_inverts_project() {
        let cam = Camera::Pinhole(k());
        for &(px, py) in &[
            (10.0, 20.0),
            (640.0, 480.0),
            (1200.0, 900.0),
            (300.5, 700.25),
        ] {
            let (o, d) = cam.ray(px, py);
            let p = add(o, scale(d, 1234.0));
            let q = cam.project(p).unwrap();
            assert!((q[0] - px).abs() < TOL_ROUNDTRIP_PX, "{q:?} vs {px},{py}");
            assert!((q[1] - py).abs() < TOL_ROUNDTRIP_PX, "{q:?} vs {px},{py}");
        }
        assert!(cam.project([0.0, 0.0, 5.0]).is_none());
    }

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
        let v = [
            cdir[1] * u[2] - cdir[2] * u[1],
            cdir[2] * u[0] - cdir[0] * u[2],
            cdir[0] * u[1] - cdir[1] * u[0],
        ];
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
    /// points places the sphere exactly, a circle fitted to them does not.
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
        let e2 = [
            a[1] * e1[2] - a[2] * e1[1],
            a[2] * e1[0] - a[0] * e1[2],
            a[0] * e1[1] - a[1] * e1[0],
        ];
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

    #[test]
    fn masks_flag_each_reason() {
        let cam = Camera::Orthographic;
        let circle = Circle {
            cx: 10.0,
            cy: 10.0,
            r: 6.0,
        };
        let s = sphere_from_circle(&cam, &circle, 1.0);
        let mut img = HdrImage::new(20, 20);
        for i in 0..400 {
            img.rgb[i] = [1.0; 3];
            img.valid[i] = true;
        }
        let at = |x: usize, y: usize| y * 20 + x;
        img.valid[at(10, 10)] = false; // clipped centre
        img.rgb[at(11, 10)] = [0.001; 3]; // dark
                                          // Light from +x: the −x half of the sphere is in attached shadow.
        let m = masks(
            &img,
            &cam,
            &s,
            &LightAt::Direction([1.0, 0.0, 0.0]),
            0.05,
            0.01,
        );
        assert!(m[at(0, 0)].has(PixelMask::BACKGROUND));
        assert!(m[at(10, 10)].has(PixelMask::CLIPPED));
        assert!(m[at(11, 10)].has(PixelMask::DARK) && !m[at(11, 10)].has(PixelMask::SHADOW));
        assert!(m[at(6, 10)].has(PixelMask::SHADOW));
        assert!(m[at(13, 9)].usable());
    }

    #[test]
    fn find_circles_on_rendered_disc() {
        // A 4×4 supersampled bright disc with radial shading on a dark background.
        let (w, h) = (120u32, 100u32);
        let truth = Circle {
            cx: 57.3,
            cy: 48.9,
            r: 31.7,
        };
        let mut img = HdrImage::new(w, h);
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let px = x as f64 + (sx as f64 + 0.5) / 4.0;
                        let py = y as f64 + (sy as f64 + 0.5) / 4.0;
                        let d = libm::hypot(px - truth.cx, py - truth.cy) / truth.r;
                        if d <= 1.0 {
                            acc += 0.2 + libm::sqrt(1.0 - d * d);
                        }
                    }
                }
                let i = (y * w + x) as usize;
                img.rgb[i] = [(acc / 16.0) as f32 + 0.01; 3];
                img.valid[i] = true;
            }
        }
        let found = find_circles(&img, &DetectParams::default());
        assert_eq!(found.len(), 1, "{found:?}");
        let c = found[0].circle;
        // The bounds (centre 0.1 px, radius 0.2 px). This profile, √(1 − d²) down
        // to a pedestal, is the worst case for the half-level rule: the radius comes out
        // ~0.11 px small (measured), the centre within ~0.01 px.
        const TOL_DISC_CENTRE_PX: f64 = 0.1;
        const TOL_DISC_RADIUS_PX: f64 = 0.2;
        assert!(
            libm::hypot(c.cx - truth.cx, c.cy - truth.cy) < TOL_DISC_CENTRE_PX,
            "{c:?}"
        );
        assert!((c.r - truth.r).abs() < TOL_DISC_RADIUS_PX, "{c:?}");
    }
}
