//! Sphere detection: bright discs in an HDR image, to sub-pixel circles.

use alloc::vec;
use alloc::vec::Vec;

use super::mask::neighbours4;
use super::{circle_rms, components, fit_circle, mask_edge_points, Circle};
use crate::image::HdrImage;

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
    /// camera a sphere's outline is an ellipse, and [`sphere_from_outline`](super::sphere_from_outline) places the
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
        let mut look = |j: usize| {
            if !bad[j] {
                border_min[id as usize] = border_min[id as usize].min(lum[j]);
            }
        };
        neighbours4(i, w, h).for_each(&mut look);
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
#[cfg(test)]
mod tests {
    use super::*;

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
