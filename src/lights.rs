//! Lights from calibration objects: directions and positions from highlights on shiny
//! balls, intensities from an 18 % Lambertian gray card (paper section 3).
//!
//! - [`highlight_peak`]: the sub-pixel highlight on one ball. The blob is the pixels
//!   connected to the peak that are above the ball's median by at least 20 % of the peak's
//!   excess; its peak is the vertex of a quadratic fitted to log(value − median) over the
//!   blob's valid pixels (exact for a lobe Gaussian in the half-angle), or the blob's
//!   weighted centroid if that fit is not a maximum inside it. Clipped pixels (invalid in
//!   the HDR image) seed the blob and are left out of the fit, so the unclipped ring around
//!   them fixes the vertex; with no ring, the peak is the centroid of the clipped blob.
//! - [`highlight_on_sphere`]: the same blob fitted in the ball's normals with a lobe of
//!   free profile in tan²δ (δ the half-angle), whose light direction gives the mirror point;
//!   unbiased where the image-space vertex is not (a lobe skewed in pixels, a clipped core,
//!   an HDR merge that distorts the flank's levels). This is what the rig uses.
//! - [`light_from_balls`]: each highlight's mirror ray `r = 2(n·v)n − v` from the ball
//!   surface. One ball, or an orthographic camera: a direction. Two or more balls under a
//!   pinhole camera: the least-squares point closest to all rays, with their RMS
//!   closest-approach distance as the residual (same unit as the spheres).
//! - [`card_irradiance`], [`light_intensity`]: the card's radiance `L = 0.18/π · E · cos θ`
//!   gives the irradiance `E` per channel; a point light's intensity is `I = E · r²`
//!   (radiance units × length²), a distant light's is `E`.
//!
//! - [`Light::source`]: the calibrated light as the fit's and the masks' [`LightSource`].
//!
//! Errors are [`LightError`] values, one per decision; the caller names the light.

// Comparisons are written `!(x > y)` on purpose throughout: a NaN must fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

use core::fmt;

use crate::geometry::{components, neighbours4, surface, Camera, Circle, LightSource, Sphere};
use crate::image::HdrPixels;
use crate::linalg::{add, cross, dot, normalize, scale, smallest_eigen_sym3, solve, sub};
use alloc::vec;
use alloc::vec::Vec;

/// Albedo of the standard photographic gray card.
pub const GRAY_CARD_ALBEDO: f64 = 0.18;

/// One light as calibrated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Unit direction toward the light: from the scene (the balls' centroid) for a point
    /// light, the common direction for a distant one.
    pub direction: [f64; 3],
    /// Position of a near point light (camera frame), if triangulated.
    pub position: Option<[f64; 3]>,
    /// Intensity per channel, if a gray card measured it.
    pub intensity: Option<[f64; 3]>,
    /// RMS closest-approach distance of the mirror rays to `position`.
    pub residual: Option<f64>,
}

impl Light {
    /// The light model the fit and the masks use: a point light where the balls
    /// triangulated a position, a distant one (toward [`direction`](Self::direction))
    /// otherwise; intensity 1 per channel without a gray card (the ρ's are then relative).
    pub fn source(&self) -> LightSource {
        let intensity = self.intensity.unwrap_or([1.0; 3]);
        match self.position {
            Some(position) => LightSource::Point {
                position,
                intensity,
            },
            None => LightSource::Directional {
                direction: self.direction,
                irradiance: intensity,
            },
        }
    }
}

/// Why a light could not be calibrated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum LightError {
    /// No highlight on ball `ball` (nothing brighter than the ball's surroundings).
    HighlightMissing {
        /// Index of the ball.
        ball: usize,
    },
    /// The highlight of ball `ball` is off the sphere's image.
    HighlightOffBall {
        /// Index of the ball.
        ball: usize,
    },
    /// No balls given, or the ball and highlight counts differ.
    BallCount,
    /// The mirror rays are nearly parallel: the position is not determined.
    RaysParallel,
    /// The least-squares point lies behind the balls (rays diverge).
    LightBehind,
    /// The card is lit at grazing incidence (or from behind): cos θ too small.
    CardGrazing,
    /// The card region holds no valid pixel.
    CardEmpty,
    /// The image (a part of a frame, [`HdrPixels`]) does not hold a pixel of a ball's
    /// disc or of the card's region.
    NotHeld,
}

impl fmt::Display for LightError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LightError::HighlightMissing { ball } => write!(f, "no highlight found on ball {ball}"),
            LightError::HighlightOffBall { ball } => {
                write!(f, "highlight on ball {ball} is off the sphere")
            }
            LightError::BallCount => write!(f, "need one highlight per ball and at least one ball"),
            LightError::RaysParallel => {
                write!(
                    f,
                    "reflected rays are nearly parallel: light position undetermined"
                )
            }
            LightError::LightBehind => write!(f, "reflected rays meet behind the balls"),
            LightError::CardGrazing => write!(f, "gray card lit at grazing incidence"),
            LightError::CardEmpty => write!(f, "gray card region has no valid pixel"),
            LightError::NotHeld => write!(
                f,
                "the image does not hold every pixel of a ball's or the card's region \
                 (a cropped frame whose crop the layout has moved out of)"
            ),
        }
    }
}

impl core::error::Error for LightError {}

/// Fraction of the peak that bounds the highlight blob.
const BLOB_FRACTION: f32 = 0.2;
/// A highlight must be this many times brighter than the ball's median.
const MIN_CONTRAST: f32 = 2.0;

/// Sub-pixel highlight peak on the ball imaged as `ball` (see the module doc). `ball` is
/// the index reported in errors.
pub fn highlight_peak_on<P: HdrPixels + ?Sized>(
    hdr: &P,
    ball: &Circle,
    index: usize,
) -> Result<[f64; 2], LightError> {
    highlight_blob(hdr, ball, index).map(|b| b.peak)
}

/// A highlight blob: its image-space peak and the valid pixels above the ball's body level
/// that carry its shape.
struct Blob {
    /// The sub-pixel peak of [`highlight_peak_on`].
    peak: [f64; 2],
    /// Valid blob pixels: centre x, centre y, ln(value − base).
    samples: Vec<[f64; 3]>,
}

fn highlight_blob<P: HdrPixels + ?Sized>(
    hdr: &P,
    ball: &Circle,
    index: usize,
) -> Result<Blob, LightError> {
    let (w, h) = hdr.frame_size();
    let (w, h) = (w as i64, h as i64);
    let x0 = (libm::floor(ball.cx - ball.r) as i64).clamp(0, w);
    let x1 = (libm::ceil(ball.cx + ball.r) as i64).clamp(0, w);
    let y0 = (libm::floor(ball.cy - ball.r) as i64).clamp(0, h);
    let y1 = (libm::ceil(ball.cy + ball.r) as i64).clamp(0, h);
    let (bw, bh) = ((x1 - x0) as usize, (y1 - y0) as usize);
    if bw == 0 || bh == 0 {
        return Err(LightError::HighlightOffBall { ball: index });
    }
    // Values inside the disc (slightly shrunk so the dark limb and background stay out);
    // None outside; invalid pixels are +inf (clipped).
    let r_in = ball.r * 0.98;
    let mut vals: Vec<Option<f32>> = vec![None; bw * bh];
    let mut valid_max = 0.0f32;
    let mut any_clipped = false;
    let mut inside_vals = Vec::new();
    for yy in 0..bh {
        for xx in 0..bw {
            let (px, py) = (x0 + xx as i64, y0 + yy as i64);
            let (cxp, cyp) = (px as f64 + 0.5, py as f64 + 0.5);
            if libm::hypot(cxp - ball.cx, cyp - ball.cy) > r_in {
                continue;
            }
            let Some((l, valid)) = hdr.mean(px as u32, py as u32) else {
                return Err(LightError::NotHeld);
            };
            let v = if valid {
                if !l.is_finite() {
                    continue;
                }
                valid_max = valid_max.max(l);
                inside_vals.push(l);
                l
            } else {
                any_clipped = true;
                f32::INFINITY
            };
            vals[yy * bw + xx] = Some(v);
        }
    }
    if inside_vals.is_empty() && !any_clipped {
        return Err(LightError::HighlightMissing { ball: index });
    }
    inside_vals.sort_unstable_by(|a, b| a.total_cmp(b));
    let median = inside_vals
        .get(inside_vals.len() / 2)
        .copied()
        .unwrap_or(0.0);
    // An HDR merge marks pixels invalid when clipped *or* black in every exposure. An
    // invalid region ringed by pixels no brighter than the ball's median is a dark one
    // (shadow): it takes 0 and is no highlight.
    if any_clipped {
        let bad: Vec<bool> = vals
            .iter()
            .map(|v| v.is_some_and(f32::is_infinite))
            .collect();
        let (label, sizes) = components(&bad, bw as u32, bh as u32);
        let mut ring = vec![f32::INFINITY; sizes.len()];
        for (i, &id) in label.iter().enumerate() {
            if id == 0 {
                continue;
            }
            let mut look = |j: usize| {
                if let Some(v) = vals[j].filter(|v| v.is_finite()) {
                    ring[id as usize] = ring[id as usize].min(v);
                }
            };
            neighbours4(i, bw, bh).for_each(&mut look);
        }
        any_clipped = false;
        for (v, &id) in vals.iter_mut().zip(&label) {
            if id != 0 {
                let r = ring[id as usize];
                if r.is_finite() && r <= MIN_CONTRAST * median.max(0.0) {
                    *v = Some(0.0);
                } else {
                    any_clipped = true;
                }
            }
        }
    }
    // Peak level: the brightest valid value. Clipped pixels (+inf) are above it and seed
    // the blob; the ring of valid pixels around them carries the sub-pixel shape.
    if !any_clipped && (!(valid_max > MIN_CONTRAST * median.max(0.0)) || valid_max <= 0.0) {
        return Err(LightError::HighlightMissing { ball: index });
    }
    // The ball's body level (its median): the lobe is measured above it.
    let base = median.max(0.0);
    let (peak, thr) = if any_clipped {
        // The ring's top: the brightest valid pixel next to a clipped one. If the ring
        // stands well above the ball, grow into it; else use the clipped pixels alone.
        let mut ring_top = 0.0f32;
        for (i, v) in vals.iter().enumerate() {
            let Some(v) = *v else { continue };
            if !v.is_finite() {
                continue;
            }
            if neighbours4(i, bw, bh).any(|j| vals[j].is_some_and(|u| u.is_infinite())) {
                ring_top = ring_top.max(v);
            }
        }
        if ring_top > MIN_CONTRAST * base {
            (ring_top, base + BLOB_FRACTION * (ring_top - base))
        } else {
            (f32::INFINITY, f32::INFINITY)
        }
    } else {
        (valid_max, base + BLOB_FRACTION * (valid_max - base))
    };
    // Blobs: 4-connected pixels at or above the threshold. A blob counts if it holds a
    // pixel at the peak; among clipped pixels, the largest such blob wins.
    let above: Vec<bool> = vals.iter().map(|v| v.is_some_and(|u| u >= thr)).collect();
    let (label, sizes) = components(&above, bw as u32, bh as u32);
    let mut sums = vec![(0.0f64, 0.0f64, 0.0f64, false); sizes.len()]; // (sx, sy, sw, seeded)
    for (i, &l) in label.iter().enumerate() {
        if l == 0 {
            continue;
        }
        let v = vals[i].unwrap_or(0.0);
        let (xx, yy) = (i % bw, i / bw);
        let wgt = if peak.is_infinite() {
            1.0
        } else {
            (v.min(peak) - thr) as f64 + 1e-12
        };
        let s = &mut sums[l as usize];
        s.0 += wgt * (x0 as f64 + xx as f64 + 0.5);
        s.1 += wgt * (y0 as f64 + yy as f64 + 0.5);
        s.2 += wgt;
        s.3 |= v >= peak;
    }
    let mut best: Option<(f64, f64, f64, usize, u32)> = None; // (sx, sy, sw, count, id)
    for (id, (&(sx, sy, sw, seeded), &count)) in sums.iter().zip(&sizes).enumerate().skip(1) {
        if seeded && best.is_none_or(|b| count > b.3) {
            best = Some((sx, sy, sw, count, id as u32));
        }
    }
    let Some((sx, sy, sw, _, best_id)) = best else {
        return Err(LightError::HighlightMissing { ball: index });
    };
    let centroid = [sx / sw, sy / sw];
    // The vertex of a quadratic fitted to log(value) over the blob's valid pixels (a lobe
    // that is Gaussian in the half-angle is quadratic in log near its peak; clipped pixels
    // are left out, their ring fixes the vertex), if it is a maximum within half a pixel of
    // the blob's extent; else the centroid.
    let mut ata = [[0.0f64; 6]; 6];
    let mut atb = [0.0f64; 6];
    let (mut count, mut xmin, mut xmax, mut ymin, mut ymax) =
        (0usize, f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    let mut samples = Vec::new();
    for (i, l) in label.iter().enumerate() {
        if *l != best_id {
            continue;
        }
        let Some(v) = vals[i] else { continue };
        if !(v > 0.0 && v.is_finite()) {
            continue;
        }
        let x = (i % bw) as f64 + 0.5 - (centroid[0] - x0 as f64);
        let y = (i / bw) as f64 + 0.5 - (centroid[1] - y0 as f64);
        xmin = xmin.min(x);
        xmax = xmax.max(x);
        ymin = ymin.min(y);
        ymax = ymax.max(y);
        let row = [1.0, x, y, x * x, x * y, y * y];
        // Weight by the value: the peak pixels carry the vertex.
        let lobe = (v - base) as f64;
        if !(lobe > 0.0) {
            continue;
        }
        // Unweighted: measured better than value weights on noisy 8-bit merges.
        let lv = libm::log(lobe / (peak - base) as f64);
        samples.push([
            x0 as f64 + (i % bw) as f64 + 0.5,
            y0 as f64 + (i / bw) as f64 + 0.5,
            libm::log(lobe),
        ]);
        for a in 0..6 {
            for b in 0..6 {
                ata[a][b] += row[a] * row[b];
            }
            atb[a] += row[a] * lv;
        }
        count += 1;
    }
    if count < 9 {
        return Ok(Blob {
            peak: centroid,
            samples,
        });
    }
    let Some(c) = solve(ata, atb) else {
        return Ok(Blob {
            peak: centroid,
            samples,
        });
    };
    // ∇ = 0: [2c3 c4; c4 2c5] [x y]ᵀ = −[c1 c2]ᵀ; a maximum needs a negative-definite Hessian.
    let (h11, h12, h22) = (2.0 * c[3], c[4], 2.0 * c[5]);
    let det = h11 * h22 - h12 * h12;
    if !(h11 < 0.0 && det > 0.0) {
        return Ok(Blob {
            peak: centroid,
            samples,
        });
    }
    let vx = (-c[1] * h22 + c[2] * h12) / det;
    let vy = (-c[2] * h11 + c[1] * h12) / det;
    if vx < xmin - 0.5 || vx > xmax + 0.5 || vy < ymin - 0.5 || vy > ymax + 0.5 {
        return Ok(Blob {
            peak: centroid,
            samples,
        });
    }
    Ok(Blob {
        peak: [centroid[0] + vx, centroid[1] + vy],
        samples,
    })
}

/// Fewest unclipped blob pixels for a lobe fit.
const MIN_LOBE_SAMPLES: usize = 12;
/// Terms of the lobe's profile in tan²δ (see [`highlight_on_sphere`]).
const LOBE_PROFILE_TERMS: usize = 4;
/// The lobe fit's mirror point may move this far (pixels) from the image-space peak; a
/// fit that moves further has not found the lobe, and the image-space peak stands.
const MAX_LOBE_SHIFT_PX: f64 = 1.5;
/// Gauss–Newton steps of the lobe fit, and its finite-difference step (radians).
const LOBE_ITERATIONS: usize = 30;
/// See [`LOBE_ITERATIONS`].
const LOBE_DIFF_STEP: f64 = 1e-7;

/// The highlight on the ball imaged as `circle` and placed as `sphere`, as the image point
/// of its mirror point: where the ball's normal bisects the view and the light direction
/// that best explains the blob's shape.
///
/// The blob of [`highlight_peak_on`] is fitted, in the ball's normals, with a lobe
/// Gaussian in the tangent of the half-angle δ between the normal and
/// `h = (l + v)/|l + v|`, the reflectance of a glossy (isotropic Ward) ball lit by a
/// light in direction `l`:
/// `ln(L − L_body) = c − k tan²δ + ½ ln(cos θi / cos θo)`, over `l` (2 parameters), `c`
/// and `k = 1/α²`. The image-space vertex of [`highlight_peak_on`] is exact only for a
/// lobe Gaussian in pixels; on a sphere seen off-centre, and around a clipped core where
/// only the lobe's flanks are measured, the lobe's shape in pixels is skewed and that
/// vertex is biased by a few hundredths of a pixel, which a 3-ball triangulation turns into
/// a few tenths of a percent of the light distance. The fit in normals has no such bias.
/// Too few unclipped pixels, a fit that is no lobe (`k ≤ 0`), or one whose mirror point
/// moves more than `MAX_LOBE_SHIFT_PX` (1.5 px): the image-space peak.
pub fn highlight_on_sphere<P: HdrPixels + ?Sized>(
    hdr: &P,
    camera: &Camera,
    circle: &Circle,
    sphere: &Sphere,
    index: usize,
) -> Result<[f64; 2], LightError> {
    let blob = highlight_blob(hdr, circle, index)?;
    Ok(refine_on_sphere(camera, sphere, &blob).unwrap_or(blob.peak))
}

/// Normal and view (unit) and ln L of one blob sample.
type LobeSample = ([f64; 3], [f64; 3], f64);

/// The lobe fit of [`highlight_on_sphere`]; `None` where the image-space peak stands.
fn refine_on_sphere(camera: &Camera, sphere: &Sphere, blob: &Blob) -> Option<[f64; 2]> {
    let samples: Vec<LobeSample> = blob
        .samples
        .iter()
        .filter_map(|&[x, y, lv]| surface(camera, sphere, x, y).map(|h| (h.normal, h.view, lv)))
        .collect();
    if samples.len() < MIN_LOBE_SAMPLES {
        return None;
    }
    let (_, l0) = mirror_ray(camera, sphere, blob.peak, 0).ok()?;
    // Tangent basis at l0: l = (l0 + a e1 + b e2)/|…|.
    let helper = if l0[0].abs() < 0.9 {
        [1.0, 0.0, 0.0]
    } else {
        [0.0, 1.0, 0.0]
    };
    let e1 = normalize(cross(helper, l0));
    let e2 = cross(l0, e1);
    let dir = |a: f64, b: f64| normalize(add(l0, add(scale(e1, a), scale(e2, b))));
    let mut res = vec![0.0f64; samples.len()];
    let (mut a, mut b) = (0.0f64, 0.0f64);
    let (mut cost, mut k) = lobe_residuals(&samples, dir(a, b), &mut res)?;
    let mut r1 = vec![0.0f64; samples.len()];
    let mut r2 = vec![0.0f64; samples.len()];
    let mut trial = vec![0.0f64; samples.len()];
    for _ in 0..LOBE_ITERATIONS {
        lobe_residuals(&samples, dir(a + LOBE_DIFF_STEP, b), &mut r1)?;
        lobe_residuals(&samples, dir(a, b + LOBE_DIFF_STEP), &mut r2)?;
        // Gauss–Newton on the projected residual (c and k solved for each direction).
        let (mut j11, mut j12, mut j22, mut g1, mut g2) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for i in 0..res.len() {
            let da = (r1[i] - res[i]) / LOBE_DIFF_STEP;
            let db = (r2[i] - res[i]) / LOBE_DIFF_STEP;
            j11 += da * da;
            j12 += da * db;
            j22 += db * db;
            g1 += da * res[i];
            g2 += db * res[i];
        }
        let det = j11 * j22 - j12 * j12;
        if !(det > 0.0) {
            return None;
        }
        let mut sa = -(j22 * g1 - j12 * g2) / det;
        let mut sb = -(j11 * g2 - j12 * g1) / det;
        // Halve a step that does not lower the cost.
        let mut accepted = false;
        for _ in 0..20 {
            if let Some((c, kk)) = lobe_residuals(&samples, dir(a + sa, b + sb), &mut trial) {
                if c <= cost {
                    a += sa;
                    b += sb;
                    cost = c;
                    k = kk;
                    core::mem::swap(&mut res, &mut trial);
                    accepted = true;
                    break;
                }
            }
            sa *= 0.5;
            sb *= 0.5;
        }
        if !accepted || libm::hypot(sa, sb) < 1e-12 {
            break;
        }
    }
    if !(k > 0.0) {
        return None;
    }
    let p = mirror_point(camera, sphere, dir(a, b))?;
    let q = camera.project(p)?;
    (libm::hypot(q[0] - blob.peak[0], q[1] - blob.peak[1]) <= MAX_LOBE_SHIFT_PX).then_some(q)
}

/// Residuals of the lobe model for light direction `l` with `c` and `k` at their least
/// squares values; returns the sum of squares and `k`. `None` if the light is behind a
/// sample's tangent plane or the linear solve is singular.
fn lobe_residuals(samples: &[LobeSample], l: [f64; 3], out: &mut [f64]) -> Option<(f64, f64)> {
    // y = ln L − ½ ln(cos θi / cos θo) = p(t), t = tan²δ, p a polynomial of degree
    // LOBE_PROFILE_TERMS − 1 (see there); returns p's mean fall over the samples' t as k.
    const N: usize = LOBE_PROFILE_TERMS;
    let mut ys = vec![0.0f64; samples.len()];
    let (mut tmin, mut tmax) = (f64::MAX, 0.0f64);
    for ((nrm, view, lv), (o, y)) in samples.iter().zip(out.iter_mut().zip(ys.iter_mut())) {
        let ci = dot(*nrm, l);
        let co = dot(*nrm, *view);
        if !(ci > 0.0 && co > 0.0) {
            return None;
        }
        let h = normalize(add(l, *view));
        let cd = dot(*nrm, h);
        *o = (1.0 - cd * cd) / (cd * cd);
        *y = lv - 0.5 * libm::log(ci / co);
        tmax = tmax.max(*o);
        tmin = tmin.min(*o);
    }
    let out_t_min = tmin;
    if !(tmax > 0.0) {
        return None;
    }
    // Powers of t / tmax (conditioning).
    let basis = |t: f64| {
        let u = t / tmax;
        let mut b = [1.0f64; N];
        for m in 1..N {
            b[m] = b[m - 1] * u;
        }
        b
    };
    let mut ata = [[0.0f64; N]; N];
    let mut atb = [0.0f64; N];
    for (t, y) in out.iter().zip(&ys) {
        let b = basis(*t);
        for a in 0..N {
            for c in 0..N {
                ata[a][c] += b[a] * b[c];
            }
            atb[a] += b[a] * y;
        }
    }
    let coef = solve(ata, atb)?;
    let mut ss = 0.0;
    for (o, y) in out.iter_mut().zip(&ys) {
        let b = basis(*o);
        let r = y - (0..N).map(|m| coef[m] * b[m]).sum::<f64>();
        *o = r;
        ss += r * r;
    }
    // The mean slope over the samples (a clipped core leaves none near t = 0): the
    // profile must fall away from the mirror normal.
    let tmin = out_t_min;
    let p = |t: f64| {
        let b = basis(t);
        (0..N).map(|m| coef[m] * b[m]).sum::<f64>()
    };
    let k = (p(tmin) - p(tmax)) / (tmax - tmin).max(f64::MIN_POSITIVE);
    Some((ss, k))
}

/// The point of `sphere` whose normal bisects the unit light direction `l` and the view
/// (fixed-point iteration; converges in a few steps for a ball small against its distance).
fn mirror_point(camera: &Camera, sphere: &Sphere, l: [f64; 3]) -> Option<[f64; 3]> {
    let view_at = |x: [f64; 3]| match camera {
        Camera::Orthographic => [0.0, 0.0, 1.0],
        Camera::Pinhole(_) => normalize(scale(x, -1.0)),
    };
    let mut n = normalize(add(l, view_at(sphere.center)));
    for _ in 0..50 {
        let x = add(sphere.center, scale(n, sphere.radius));
        let m = normalize(add(l, view_at(x)));
        let d = sub(m, n);
        n = m;
        if dot(d, d) < 1e-28 {
            break;
        }
    }
    let x = add(sphere.center, scale(n, sphere.radius));
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// [`highlight_peak_on`] for a single ball (index 0 in errors).
pub fn highlight_peak<P: HdrPixels + ?Sized>(
    hdr: &P,
    ball: &Circle,
) -> Result<[f64; 2], LightError> {
    highlight_peak_on(hdr, ball, 0)
}

/// Mirror ray of a highlight: surface point and unit reflected direction (toward the light).
pub fn mirror_ray(
    camera: &Camera,
    ball: &Sphere,
    highlight: [f64; 2],
    index: usize,
) -> Result<([f64; 3], [f64; 3]), LightError> {
    let hit = surface(camera, ball, highlight[0], highlight[1])
        .ok_or(LightError::HighlightOffBall { ball: index })?;
    let nv = dot(hit.normal, hit.view);
    let r = sub(scale(hit.normal, 2.0 * nv), hit.view);
    Ok((hit.point, normalize(r)))
}

/// Smallest eigenvalue of Σ(I − r rᵀ)/N below which the rays count as parallel: the rays'
/// directions must span at least ~1.5° for a position.
const MIN_RAY_SPREAD: f64 = 1e-3;

/// The light from highlights on `balls` (one highlight per ball, image points): see the
/// module doc. Orthographic cameras and a single ball give a direction only.
pub fn light_from_balls(
    camera: &Camera,
    balls: &[Sphere],
    highlights: &[[f64; 2]],
) -> Result<Light, LightError> {
    if balls.is_empty() || balls.len() != highlights.len() {
        return Err(LightError::BallCount);
    }
    let mut rays = Vec::with_capacity(balls.len());
    for (i, (b, h)) in balls.iter().zip(highlights).enumerate() {
        rays.push(mirror_ray(camera, b, *h, i)?);
    }
    let mean_dir = normalize(rays.iter().fold([0.0; 3], |a, (_, r)| add(a, *r)));
    if matches!(camera, Camera::Orthographic) || rays.len() == 1 {
        return Ok(Light {
            direction: mean_dir,
            position: None,
            intensity: None,
            residual: None,
        });
    }
    // min_x Σ |(I − r rᵀ)(x − p)|²  ⇒  Σ(I − r rᵀ) x = Σ(I − r rᵀ) p.
    let mut a = [[0.0f64; 3]; 3];
    let mut b = [0.0f64; 3];
    for (p, r) in &rays {
        for i in 0..3 {
            for j in 0..3 {
                let m = if i == j { 1.0 } else { 0.0 } - r[i] * r[j];
                a[i][j] += m;
                b[i] += m * p[j];
            }
        }
    }
    let n = rays.len() as f64;
    if smallest_eigen_sym3(a) / n < MIN_RAY_SPREAD {
        return Err(LightError::RaysParallel);
    }
    let x = solve(a, b).ok_or(LightError::RaysParallel)?;
    // Every ray must reach the point going forward.
    let mut ss = 0.0;
    for (p, r) in &rays {
        let t = dot(sub(x, *p), *r);
        if t <= 0.0 {
            return Err(LightError::LightBehind);
        }
        let q = add(*p, scale(*r, t));
        let d = sub(x, q);
        ss += dot(d, d);
    }
    let centroid = scale(
        balls.iter().fold([0.0; 3], |a, s| add(a, s.center)),
        1.0 / n,
    );
    Ok(Light {
        direction: normalize(sub(x, centroid)),
        position: Some(x),
        intensity: None,
        residual: Some(libm::sqrt(ss / n)),
    })
}

/// Mean radiance of the valid pixels in the pixel rectangle `[x0, y0, x1, y1)` (clamped to
/// the image): the gray card's measured radiance. [`LightError::NotHeld`] if `hdr` does not
/// hold every pixel of the rectangle.
pub fn card_radiance<P: HdrPixels + ?Sized>(
    hdr: &P,
    rect: [u32; 4],
) -> Result<[f64; 3], LightError> {
    let [x0, y0, x1, y1] = rect;
    let (width, height) = hdr.frame_size();
    let (mut s, mut n) = ([0.0f64; 3], 0usize);
    for y in y0..y1.min(height) {
        for x in x0..x1.min(width) {
            let (rgb, valid) = hdr.get(x, y).ok_or(LightError::NotHeld)?;
            if valid {
                for (acc, v) in s.iter_mut().zip(rgb) {
                    *acc += v as f64;
                }
                n += 1;
            }
        }
    }
    if n == 0 {
        return Err(LightError::CardEmpty);
    }
    Ok(s.map(|v| v / n as f64))
}

/// Smallest cos θ accepted on the card (θ = 84°): below it the cosine amplifies errors.
const MIN_CARD_COS: f64 = 0.1;

/// Irradiance per channel at the card from its radiance: `E = π L / (0.18 cos θ)`, θ the
/// angle between the card normal and the direction to the light.
pub fn card_irradiance(radiance: [f64; 3], cos_theta: f64) -> Result<[f64; 3], LightError> {
    if !(cos_theta >= MIN_CARD_COS) {
        return Err(LightError::CardGrazing);
    }
    Ok(radiance.map(|l| core::f64::consts::PI * l / (GRAY_CARD_ALBEDO * cos_theta)))
}

/// The light's intensity from a gray card with unit normal `card_normal` whose measured
/// region is centred at `card_point`: a point light (position known) gets `E · r²`, a
/// distant light gets `E`.
pub fn light_intensity(
    light: &Light,
    radiance: [f64; 3],
    card_point: [f64; 3],
    card_normal: [f64; 3],
) -> Result<[f64; 3], LightError> {
    match light.position {
        Some(q) => {
            let d = sub(q, card_point);
            let r2 = dot(d, d);
            let cos = dot(normalize(card_normal), normalize(d));
            Ok(card_irradiance(radiance, cos)?.map(|e| e * r2))
        }
        None => card_irradiance(
            radiance,
            dot(normalize(card_normal), normalize(light.direction)),
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::sphere_from_circle;
    use crate::image::HdrImage;

    /// Exact rays meet exactly: numerical noise only.
    const TOL_EXACT: f64 = 1e-8;

    #[test]
    fn orthographic_direction_from_highlight() {
        // Highlight at normal n = (0.3, 0.4, √0.75): light = 2 n_z n − v.
        let cam = Camera::Orthographic;
        let c = Circle {
            cx: 100.0,
            cy: 100.0,
            r: 50.0,
        };
        let s = sphere_from_circle(&cam, &c, 1.0);
        let l = light_from_balls(&cam, &[s], &[[115.0, 80.0]]).unwrap();
        let nz = libm::sqrt(0.75);
        let want = [2.0 * nz * 0.3, 2.0 * nz * 0.4, 2.0 * nz * nz - 1.0];
        for (got, want) in l.direction.iter().zip(want) {
            assert!((got - want).abs() < TOL_EXACT, "{:?}", l.direction);
        }
        assert!(l.position.is_none());
    }

    #[test]
    fn parallel_rays_are_an_error() {
        let cam = Camera::Orthographic;
        let s = sphere_from_circle(
            &cam,
            &Circle {
                cx: 10.0,
                cy: 10.0,
                r: 5.0,
            },
            1.0,
        );
        // Orthographic never triangulates; a pinhole with identical rays must refuse.
        assert!(light_from_balls(&cam, &[s, s], &[[10.0, 10.0]]).is_err());
        let k = crate::geometry::Intrinsics {
            fx: 1000.0,
            fy: 1000.0,
            cx: 500.0,
            cy: 500.0,
            dist: [0.0; 5],
        };
        let pin = Camera::Pinhole(k);
        let b = Sphere {
            center: [0.0, 0.0, -1000.0],
            radius: 20.0,
        };
        let h = pin.project([0.0, 0.0, -980.0]).unwrap();
        assert_eq!(
            light_from_balls(&pin, &[b, b], &[h, h]),
            Err(LightError::RaysParallel)
        );
    }

    #[test]
    fn card_inverts_lambert() {
        let e = [2.0, 3.0, 4.0];
        let cos = 0.6;
        let rad = e.map(|v| GRAY_CARD_ALBEDO / core::f64::consts::PI * v * cos);
        let got = card_irradiance(rad, cos).unwrap();
        for k in 0..3 {
            assert!((got[k] - e[k]).abs() < TOL_EXACT);
        }
        assert_eq!(card_irradiance(rad, 0.01), Err(LightError::CardGrazing));
    }

    #[test]
    fn flat_ball_has_no_highlight() {
        let mut img = HdrImage::new(40, 40);
        for i in 0..1600 {
            img.rgb[i] = [0.5; 3];
            img.valid[i] = true;
        }
        let c = Circle {
            cx: 20.0,
            cy: 20.0,
            r: 12.0,
        };
        assert_eq!(
            highlight_peak_on(&img, &c, 2),
            Err(LightError::HighlightMissing { ball: 2 })
        );
        // Invalid pixels ringed by pixels no brighter than the ball are under-exposed (a
        // shadow), not a highlight.
        let blob = [(24, 15), (25, 15), (24, 16), (25, 16), (26, 16)];
        for (x, y) in blob {
            img.valid[y * 40 + x] = false;
        }
        assert_eq!(
            highlight_peak(&img, &c),
            Err(LightError::HighlightMissing { ball: 0 })
        );
        // Ringed by bright pixels they are clipped: with a flat ring (no shape to fit) the
        // peak is the centroid of the clipped blob and its ring.
        let mut ring = std::vec::Vec::new();
        for (x, y) in blob {
            for (dx, dy) in [(-1i32, 0i32), (1, 0), (0, -1), (0, 1)] {
                let (nx, ny) = ((x as i32 + dx) as usize, (y as i32 + dy) as usize);
                if !blob.contains(&(nx, ny)) && !ring.contains(&(nx, ny)) {
                    ring.push((nx, ny));
                    img.rgb[ny * 40 + nx] = [1.5; 3];
                }
            }
        }
        let all: std::vec::Vec<_> = blob.iter().chain(ring.iter()).collect();
        let n = all.len() as f64;
        let want_x = all.iter().map(|p| p.0 as f64 + 0.5).sum::<f64>() / n;
        let want_y = all.iter().map(|p| p.1 as f64 + 0.5).sum::<f64>() / n;
        let p = highlight_peak(&img, &c).unwrap();
        assert!(
            (p[0] - want_x).abs() < TOL_EXACT && (p[1] - want_y).abs() < TOL_EXACT,
            "{p:?} vs {want_x} {want_y}"
        );
    }

    /// A Ward ball (α = 0.05) under a near point light seen by a pinhole camera, its
    /// highlight core clipped: the lobe fit finds the image of the mirror point.
    #[test]
    fn lobe_fit_finds_the_mirror_point_of_a_clipped_glossy_ball() {
        use crate::geometry::Intrinsics;
        let cam = Camera::Pinhole(Intrinsics {
            fx: 2000.0,
            fy: 2000.0,
            cx: 200.0,
            cy: 200.0,
            dist: [0.0; 5],
        });
        let ball = Sphere {
            center: [10.0, -5.0, -600.0],
            radius: 20.0,
        };
        let light = [300.0, 400.0, -200.0];
        let (alpha, rho_s, rho_d) = (0.05f64, 0.6f64, 0.05f64);
        let (w, h) = (400u32, 400u32);
        let mut img = HdrImage::new(w, h);
        let mut peak = 0.0f64;
        let mut rad = std::vec![0.0f64; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                let Some(hit) = surface(&cam, &ball, x as f64 + 0.5, y as f64 + 0.5) else {
                    continue;
                };
                let d = sub(light, hit.point);
                let l = normalize(d);
                let (ci, co) = (dot(hit.normal, l), dot(hit.normal, hit.view));
                if !(ci > 0.0 && co > 0.0) {
                    continue;
                }
                let hv = normalize(add(l, hit.view));
                let cd = dot(hit.normal, hv);
                let t2 = (1.0 - cd * cd) / (cd * cd);
                let spec = rho_s * libm::exp(-t2 / (alpha * alpha))
                    / (4.0 * core::f64::consts::PI * alpha * alpha * libm::sqrt(ci * co));
                let e = 1e6 * ci / dot(d, d);
                let v = (rho_d / core::f64::consts::PI + spec) * e;
                rad[(y * w + x) as usize] = v;
                peak = peak.max(v);
            }
        }
        // Clip the core: everything above a quarter of the peak is lost.
        for (i, &v) in rad.iter().enumerate() {
            img.rgb[i] = [v as f32; 3];
            img.valid[i] = v <= 0.25 * peak;
        }
        assert!(
            img.valid.iter().filter(|v| !**v).count() >= 9,
            "core not clipped"
        );
        // The true mirror point: its normal bisects the directions to the light and camera.
        let mut n = normalize(add(
            normalize(sub(light, ball.center)),
            normalize(scale(ball.center, -1.0)),
        ));
        for _ in 0..100 {
            let x = add(ball.center, scale(n, ball.radius));
            n = normalize(add(normalize(sub(light, x)), normalize(scale(x, -1.0))));
        }
        let want = cam
            .project(add(ball.center, scale(n, ball.radius)))
            .unwrap();
        let [cx, cy] = cam.project(ball.center).unwrap();
        let circle = Circle {
            cx,
            cy,
            r: 2000.0 * ball.radius / libm::sqrt(dot(ball.center, ball.center)),
        };
        let got = highlight_on_sphere(&img, &cam, &circle, &ball, 0).unwrap();
        // Model error only (the light's direction varies over the blob, the diffuse term is
        // left in): measured 0.0015 px; the image-space vertex is 0.05 px off here.
        const TOL_MIRROR_POINT_PX: f64 = 0.01;
        let err = libm::hypot(got[0] - want[0], got[1] - want[1]);
        let old = highlight_peak(&img, &circle).unwrap();
        let old_err = libm::hypot(old[0] - want[0], old[1] - want[1]);
        std::eprintln!("lobe fit {err:.4} px, image-space vertex {old_err:.4} px");
        assert!(err < TOL_MIRROR_POINT_PX, "{got:?} vs {want:?}");
    }

    #[test]
    fn gaussian_highlight_vertex_is_subpixel() {
        let mut img = HdrImage::new(40, 40);
        let (hx, hy) = (23.37, 17.81);
        for y in 0..40 {
            for x in 0..40 {
                let (dx, dy) = (x as f64 + 0.5 - hx, y as f64 + 0.5 - hy);
                let v = 0.1 + 50.0 * libm::exp(-(dx * dx + 0.5 * dx * dy + 1.3 * dy * dy) / 6.0);
                img.rgb[y * 40 + x] = [v as f32; 3];
                img.valid[y * 40 + x] = true;
            }
        }
        let p = highlight_peak(
            &img,
            &Circle {
                cx: 20.0,
                cy: 20.0,
                r: 15.0,
            },
        )
        .unwrap();
        // f32 samples of a near-Gaussian lobe on a pedestal: a few thousandths of a pixel.
        const TOL_PEAK_PX: f64 = 0.01;
        assert!(
            (p[0] - hx).abs() < TOL_PEAK_PX && (p[1] - hy).abs() < TOL_PEAK_PX,
            "{p:?}"
        );
    }
}
