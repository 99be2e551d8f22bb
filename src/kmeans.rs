//! Deterministic k-means on small fixed-dimension points, and the RGB → HSV conversion the
//! fit's initialisation clusters on (paper section 3: k-means on (cos 2πH, sin 2πH, S)).
//!
//! Seeding is k-means++ driven by [`XorShift64`] from a caller-given seed; Lloyd
//! iterations then run until no assignment changes (or `max_iterations`). Ties go to the
//! lowest cluster index. Guarantees: same points + same seed ⇒ same bits on every target;
//! every returned label is `< k`; no cluster is left empty while a point could fill it (an
//! emptied cluster is re-seeded on the point farthest from its centre).

use crate::rng::XorShift64;
use alloc::vec;
use alloc::vec::Vec;

/// The result of [`kmeans`].
#[derive(Debug, Clone, PartialEq)]
pub struct Clusters<const D: usize> {
    /// Cluster centres (`k` of them, fewer if there were fewer distinct points).
    pub centers: Vec<[f64; D]>,
    /// The cluster of each input point.
    pub labels: Vec<usize>,
    /// Lloyd iterations run.
    pub iterations: u32,
}

fn d2<const D: usize>(a: &[f64; D], b: &[f64; D]) -> f64 {
    let mut s = 0.0;
    for i in 0..D {
        let t = a[i] - b[i];
        s += t * t;
    }
    s
}

/// Clusters `points` into at most `k` groups. Returns no centres for empty input or `k = 0`.
pub fn kmeans<const D: usize>(
    points: &[[f64; D]],
    k: usize,
    seed: u64,
    max_iterations: u32,
) -> Clusters<D> {
    let n = points.len();
    if n == 0 || k == 0 {
        return Clusters {
            centers: Vec::new(),
            labels: vec![0; n],
            iterations: 0,
        };
    }
    let mut rng = XorShift64::new(seed);
    // k-means++ seeding.
    let mut centers: Vec<[f64; D]> = Vec::with_capacity(k);
    centers.push(points[rng.below(n as u64) as usize]);
    let mut best: Vec<f64> = points.iter().map(|p| d2(p, &centers[0])).collect();
    while centers.len() < k {
        let total: f64 = best.iter().sum();
        if total <= 0.0 {
            break; // fewer distinct points than k
        }
        let target = rng.next_f64() * total;
        let mut acc = 0.0;
        let mut pick = n - 1;
        for (i, &b) in best.iter().enumerate() {
            acc += b;
            if acc > target {
                pick = i;
                break;
            }
        }
        let c = points[pick];
        centers.push(c);
        for (b, p) in best.iter_mut().zip(points) {
            *b = b.min(d2(p, &c));
        }
    }
    let kk = centers.len();
    let mut labels = vec![usize::MAX; n];
    let mut iterations = 0;
    loop {
        let mut changed = false;
        for (i, p) in points.iter().enumerate() {
            let mut bi = 0;
            let mut bd = f64::INFINITY;
            for (j, c) in centers.iter().enumerate() {
                let d = d2(p, c);
                if d < bd {
                    bd = d;
                    bi = j;
                }
            }
            if labels[i] != bi {
                labels[i] = bi;
                changed = true;
            }
        }
        if !changed || iterations >= max_iterations {
            break;
        }
        iterations += 1;
        let mut sums = vec![[0.0f64; D]; kk];
        let mut counts = vec![0usize; kk];
        for (p, &l) in points.iter().zip(&labels) {
            counts[l] += 1;
            for d in 0..D {
                sums[l][d] += p[d];
            }
        }
        for j in 0..kk {
            if counts[j] > 0 {
                for d in 0..D {
                    centers[j][d] = sums[j][d] / counts[j] as f64;
                }
            } else {
                // Re-seed an empty cluster on the point farthest from its own centre.
                let far = (0..n)
                    .max_by(|&a, &b| {
                        let da = d2(&points[a], &centers[labels[a]]);
                        let db = d2(&points[b], &centers[labels[b]]);
                        da.total_cmp(&db).then(b.cmp(&a))
                    })
                    .unwrap_or(0);
                centers[j] = points[far];
            }
        }
    }
    Clusters {
        centers,
        labels,
        iterations,
    }
}

/// RGB (any non-negative scale) → (H in [0, 1), S in [0, 1], V = max channel).
/// Black gives (0, 0, 0); a grey gives H = 0, S = 0.
pub fn rgb_to_hsv(rgb: [f64; 3]) -> [f64; 3] {
    let [r, g, b] = rgb.map(|c| c.max(0.0));
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    if max <= 0.0 {
        return [0.0, 0.0, 0.0];
    }
    let s = delta / max;
    if delta <= 0.0 {
        return [0.0, 0.0, max];
    }
    let h6 = if max == r {
        let h = (g - b) / delta;
        if h < 0.0 {
            h + 6.0
        } else {
            h
        }
    } else if max == g {
        (b - r) / delta + 2.0
    } else {
        (r - g) / delta + 4.0
    };
    let h = h6 / 6.0;
    [if h >= 1.0 { h - 1.0 } else { h }, s, max]
}

/// The paper's clustering feature of a colour: (cos 2πH, sin 2πH, S), V dropped.
pub fn chroma_feature(rgb: [f64; 3]) -> [f64; 3] {
    let [h, s, _] = rgb_to_hsv(rgb);
    let a = 2.0 * core::f64::consts::PI * h;
    [libm::cos(a), libm::sin(a), s]
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOL_HSV: f64 = 1e-12;

    #[test]
    fn hsv_primaries() {
        let red = rgb_to_hsv([1.0, 0.0, 0.0]);
        assert!(red[0].abs() < TOL_HSV && (red[1] - 1.0).abs() < TOL_HSV);
        let green = rgb_to_hsv([0.0, 0.5, 0.0]);
        assert!((green[0] - 1.0 / 3.0).abs() < TOL_HSV && (green[2] - 0.5).abs() < TOL_HSV);
        let blue = rgb_to_hsv([0.0, 0.0, 2.0]);
        assert!((blue[0] - 2.0 / 3.0).abs() < TOL_HSV);
        let magenta = rgb_to_hsv([1.0, 0.0, 1.0]);
        assert!((magenta[0] - 5.0 / 6.0).abs() < TOL_HSV);
        assert_eq!(rgb_to_hsv([0.3, 0.3, 0.3])[1], 0.0);
    }

    #[test]
    fn two_blobs_are_separated_deterministically() {
        let mut rng = XorShift64::new(3);
        let mut pts = Vec::new();
        for i in 0..200 {
            let c = if i % 2 == 0 { 0.0 } else { 5.0 };
            pts.push([c + 0.1 * rng.normal(), c + 0.1 * rng.normal()]);
        }
        let a = kmeans(&pts, 2, 42, 100);
        let b = kmeans(&pts, 2, 42, 100);
        assert_eq!(a, b);
        for i in 0..200 {
            assert_eq!(a.labels[i] == a.labels[0], i % 2 == 0);
        }
    }

    #[test]
    fn fewer_distinct_points_than_k() {
        let pts = [[1.0, 1.0]; 5];
        let c = kmeans(&pts, 3, 1, 10);
        assert_eq!(c.centers.len(), 1);
        assert!(c.labels.iter().all(|&l| l == 0));
    }
}
