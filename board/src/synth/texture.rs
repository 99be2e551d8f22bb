//! The target's material-weight texture, a function of the point on the unit sphere.
//!
//! `weights(p) = shade(p) · (t(p), 1 − t(p))` with `t ∈ [0, 1]` the pattern (stripes or
//! marble) and `shade ∈ [1 − shading, 1]` the shading factor; so γ0 + γ1 = shade ≤ 1, as the
//! paper's Fig. 2c (B = 1 − γ1 − γ2). Both patterns are flat at 0 and 1 over most of each
//! period (`transition` is the fraction that is mixed) and the shade is exactly 1 over about
//! `unshaded` of the surface, so each material is pure and unshaded (γ = 1 exactly) on far
//! more than 0.5% of the sphere: its 99.5th percentile is 1 by construction.
//!
//! Deterministic: value noise from an integer hash of the lattice point and the seed.

use super::scene::{dot, TextureKind, TextureSpec};

/// Evaluates the texture at unit-sphere point `p` (camera-frame axes): `[γ0, γ1]`.
pub fn weights(spec: &TextureSpec, p: [f64; 3]) -> [f64; 2] {
    let a = normalize(spec.axis);
    let t = match spec.kind {
        TextureKind::Stripes => {
            // Rings about an axis through a point off the sphere, so the visible cap shows
            // curved stripes; the noise bends them like grain.
            let o = [0.35, -0.6, 0.1];
            let q = sub(p, o);
            let along = dot(q, a);
            let radial = dot(q, q) - along * along;
            let u = spec.frequency * libm::sqrt(radial.max(0.0))
                + spec.warp * (fbm(spec.seed, scale(p, 2.5), 3) - 0.5) * 2.0;
            band(u, spec.transition)
        }
        TextureKind::Marble => {
            // Veins: where |sin(π u)| is small, u displaced by turbulence.
            let u = spec.frequency * dot(p, a) + spec.warp * turbulence(spec.seed, scale(p, 1.5));
            let s = libm::fabs(libm::sin(core::f64::consts::PI * u));
            // Pure vein for s below a quarter of the transition band, pure base above.
            let lo = 0.2;
            let hi = (lo + spec.transition).min(0.9);
            // t is material 0 (the base): 1 outside the veins.
            smoothstep(lo, hi, s)
        }
    };
    let n = fbm(spec.seed ^ 0x5A5A_5A5A, scale(p, 3.0), 3);
    // Shade = 1 below roughly the `unshaded` quantile of the noise (fbm clusters around ½
    // with a spread of about 0.12), darkening smoothly above it.
    let c = 0.5 + (spec.unshaded - 0.5) * 0.4;
    let shade = 1.0 - spec.shading * smoothstep(c, c + 0.25, n);
    [shade * t, shade * (1.0 - t)]
}

/// A periodic band in `u` (period 1): exactly 1 over (1 − transition)/2 of the period,
/// exactly 0 over the same, smooth ramps between.
fn band(u: f64, transition: f64) -> f64 {
    let f = u - libm::floor(u);
    // Distance from the band centre at f = 0.25, in [0, 0.5].
    let d = libm::fabs(f - 0.25).min(libm::fabs(f - 1.25));
    let half = 0.25;
    let w = transition * 0.5;
    // d < half − w/2: pure 1; d > half + w/2: pure 0.
    1.0 - smoothstep(half - w * 0.5, half + w * 0.5, d)
}

fn smoothstep(e0: f64, e1: f64, x: f64) -> f64 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

fn hash(seed: u64, x: i64, y: i64, z: i64) -> f64 {
    // splitmix64 over the combined lattice coordinates.
    let mut h = seed
        ^ (x as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (y as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (z as u64).wrapping_mul(0x1656_67B1_9E37_79F9);
    h = (h ^ (h >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    h ^= h >> 31;
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Trilinear value noise in [0, 1) with a smooth fade.
fn value_noise(seed: u64, p: [f64; 3]) -> f64 {
    let i = [libm::floor(p[0]), libm::floor(p[1]), libm::floor(p[2])];
    let f = [p[0] - i[0], p[1] - i[1], p[2] - i[2]];
    let s = f.map(|t| t * t * (3.0 - 2.0 * t));
    let (x, y, z) = (i[0] as i64, i[1] as i64, i[2] as i64);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { s[0] } else { 1.0 - s[0] })
                    * (if dy == 1 { s[1] } else { 1.0 - s[1] })
                    * (if dz == 1 { s[2] } else { 1.0 - s[2] });
                acc += w * hash(seed, x + dx, y + dy, z + dz);
            }
        }
    }
    acc
}

/// Fractal sum of `octaves` octaves, normalised to [0, 1).
fn fbm(seed: u64, p: [f64; 3], octaves: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut q) = (0.0, 1.0, 0.0, p);
    for o in 0..octaves {
        sum += amp * value_noise(seed.wrapping_add(o as u64), q);
        norm += amp;
        amp *= 0.5;
        q = scale(q, 2.0);
    }
    sum / norm
}

/// Turbulence (sum of |noise − ½|), roughly in [0, 0.5].
fn turbulence(seed: u64, p: [f64; 3]) -> f64 {
    let (mut sum, mut amp, mut q) = (0.0, 1.0, p);
    for o in 0..3 {
        sum += amp * libm::fabs(value_noise(seed.wrapping_add(17 + o), q) - 0.5);
        amp *= 0.5;
        q = scale(q, 2.0);
    }
    sum
}

fn scale(p: [f64; 3], s: f64) -> [f64; 3] {
    [p[0] * s, p[1] * s, p[2] * s]
}
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(crate) fn normalize(a: [f64; 3]) -> [f64; 3] {
    let n = libm::sqrt(dot(a, a));
    [a[0] / n, a[1] / n, a[2] / n]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::scene::{Preset, Scene};

    #[test]
    fn band_is_pure_over_most_of_the_period() {
        let n = 10_000;
        let (mut ones, mut zeros) = (0, 0);
        for k in 0..n {
            let t = band(k as f64 / n as f64, 0.2);
            assert!((0.0..=1.0).contains(&t));
            ones += (t == 1.0) as usize;
            zeros += (t == 0.0) as usize;
        }
        // (1 − 0.2)/2 of the period each, up to the sampling grid.
        assert!((ones as f64 / n as f64 - 0.4).abs() < 0.01, "{ones}");
        assert!((zeros as f64 / n as f64 - 0.4).abs() < 0.01, "{zeros}");
    }

    #[test]
    fn weights_sum_to_at_most_one_and_reach_it() {
        for p in [Preset::Stripes, Preset::Marble] {
            let spec = Scene::preset(p).target.texture;
            let mut pure = [0usize; 2];
            let n = 4000;
            let mut rng = spherefit::rng::XorShift64::new(3);
            for _ in 0..n {
                let q = normalize([rng.normal(), rng.normal(), rng.normal()]);
                let w = weights(&spec, q);
                assert!(w[0] >= 0.0 && w[1] >= 0.0 && w[0] + w[1] <= 1.0 + 1e-12);
                for m in 0..2 {
                    pure[m] += (w[m] == 1.0) as usize;
                }
            }
            // Far more than the 0.5% the 99.5th-percentile convention needs.
            assert!(pure.iter().all(|&c| c > n / 50), "{p:?}: {pure:?}");
        }
    }
}
