//! A bounding volume hierarchy over a [`Mesh`]'s triangles: closest hit (with barycentrics)
//! and any hit (shadow rays).
//!
//! - Build: binned SAH ([`SAH_BINS`] bins over the centroids' extent per node, split on the
//!   cheapest of the three axes; leaves of at most [`MAX_LEAF`] triangles, except where all
//!   centroids coincide, and no deeper than [`MAX_DEPTH`]). Triangles are copied into leaf
//!   order, so a leaf's corners are contiguous in memory.
//! - Ray–triangle: the *watertight* test of Woop, Benthin & Wald (JCGT 2(1), 2013): the
//!   triangle is moved to the ray's origin and sheared so the ray runs along +z, then the
//!   three 2D edge functions decide. Two triangles that share an edge compute that edge's
//!   function from the same numbers with opposite sign, so a ray through a shared edge or
//!   vertex hits at least one of them: no cracks between triangles, whatever the mesh. A
//!   ray exactly in a triangle's plane, or a zero-area triangle, misses. (Woop et al. redo
//!   zero edge functions in double; everything here is already f64.)
//! - Boxes are padded at build time by [`BOX_PAD`] × the mesh's coordinate scale, so the
//!   rounding of the slab test and of the triangle's t can never cull a box whose triangle
//!   the brute-force loop would hit first (the tests compare with brute force bit for bit).
//!   A slab test that meets 0·∞ (a ray in a box face) keeps the box.
//!
//! Guarantees: [`Bvh::closest`] returns exactly what a loop over every triangle with the
//! same test would (the same t, bit for bit; the same triangle unless two share that t), and
//! [`Bvh::any_hit`] is true exactly when that loop finds a hit. Neither allocates nor
//! panics, for any ray (a NaN or zero direction hits nothing). `t` is in units of the ray's
//! direction length; hits need `t_min < t < t_max` (strict).

use super::mesh::Mesh;
use super::v3::{self, V3};

/// Bins per axis in the SAH sweep.
pub const SAH_BINS: usize = 16;
/// Leaves hold at most this many triangles (unless their centroids coincide).
pub const MAX_LEAF: usize = 8;
/// The tree's depth limit; the traversal stack is sized from it, so it cannot overflow.
pub const MAX_DEPTH: usize = 62;
/// Box padding, relative to the mesh's largest |coordinate|: 1e-9 is ~10⁷ ulps, far above
/// the slab test's and the triangle test's rounding for any ray that starts within 10⁶
/// scene sizes, and far below anything visible (0.1 µm on a 100 mm scene).
pub const BOX_PAD: f64 = 1e-9;

/// The SAH's cost of one traversal step relative to one triangle test.
const TRAVERSAL_COST: f64 = 1.0;

/// A ray: points `origin + t·dir` with `t_min < t < t_max`. `dir` need not be unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// Origin.
    pub origin: [f64; 3],
    /// Direction (any non-zero length; t is in units of it).
    pub dir: [f64; 3],
    /// Lower end of the t range (exclusive); `-∞` makes the ray a whole line.
    pub t_min: f64,
    /// Upper end of the t range (exclusive).
    pub t_max: f64,
}

/// A ray–triangle hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// The triangle's index in the mesh.
    pub triangle: u32,
    /// The ray parameter.
    pub t: f64,
    /// Barycentric weights of the triangle's corners 0, 1, 2 (non-negative, sum 1 to
    /// rounding).
    pub barycentric: [f64; 3],
}

/// The per-ray constants of the watertight test.
#[derive(Debug, Clone, Copy)]
pub struct RayTest {
    origin: V3,
    k: [usize; 3],
    shear: [f64; 3],
    inv_dir: V3,
    t_min: f64,
}

impl RayTest {
    /// Precomputes the shear for `ray` (its `t_max` is not stored: the caller passes the
    /// current upper bound to [`RayTest::triangle`]).
    pub fn new(ray: &Ray) -> RayTest {
        let d = ray.dir;
        // kz: the dominant axis; swapping kx, ky when d[kz] < 0 keeps the winding.
        let kz = if d[0].abs() >= d[1].abs() && d[0].abs() >= d[2].abs() {
            0
        } else if d[1].abs() >= d[2].abs() {
            1
        } else {
            2
        };
        let (mut kx, mut ky) = ((kz + 1) % 3, (kz + 2) % 3);
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        RayTest {
            origin: ray.origin,
            k: [kx, ky, kz],
            shear: [d[kx] / d[kz], d[ky] / d[kz], 1.0 / d[kz]],
            inv_dir: [1.0 / d[0], 1.0 / d[1], 1.0 / d[2]],
            t_min: ray.t_min,
        }
    }

    /// The watertight test against triangle `abc` with `t_min < t < t_max`: t and the
    /// barycentric weights of a, b, c.
    #[inline]
    pub fn triangle(&self, tri: &[V3; 3], t_max: f64) -> Option<(f64, [f64; 3])> {
        let [kx, ky, kz] = self.k;
        let [sx, sy, sz] = self.shear;
        let a = v3::sub(tri[0], self.origin);
        let b = v3::sub(tri[1], self.origin);
        let c = v3::sub(tri[2], self.origin);
        let (ax, ay) = (a[kx] - sx * a[kz], a[ky] - sy * a[kz]);
        let (bx, by) = (b[kx] - sx * b[kz], b[ky] - sy * b[kz]);
        let (cx, cy) = (c[kx] - sx * c[kz], c[ky] - sy * c[kz]);
        let u = cx * by - cy * bx;
        let v = ax * cy - ay * cx;
        let w = bx * ay - by * ax;
        if (u < 0.0 || v < 0.0 || w < 0.0) && (u > 0.0 || v > 0.0 || w > 0.0) {
            return None;
        }
        let det = u + v + w;
        if det == 0.0 || !det.is_finite() {
            return None;
        }
        let t_scaled = u * (sz * a[kz]) + v * (sz * b[kz]) + w * (sz * c[kz]);
        let t = t_scaled / det;
        if !(t > self.t_min && t < t_max) {
            return None;
        }
        let inv = 1.0 / det;
        Some((t, [u * inv, v * inv, w * inv]))
    }

    /// The slab test: does the ray meet box `lo..hi` for some t in `(t_min, t_max)`?
    /// `f64::max`/`min` drop a NaN operand (0·∞ when the ray lies in a face): such a slab
    /// does not bound t, which only ever keeps a box.
    #[inline]
    fn hits_box(&self, lo: &V3, hi: &V3, t_max: f64) -> bool {
        let mut near = self.t_min;
        let mut far = t_max;
        for k in 0..3 {
            let t0 = (lo[k] - self.origin[k]) * self.inv_dir[k];
            let t1 = (hi[k] - self.origin[k]) * self.inv_dir[k];
            let (a, b) = if t0 <= t1 { (t0, t1) } else { (t1, t0) };
            near = near.max(a);
            far = far.min(b);
        }
        near <= far
    }
}

#[derive(Debug, Clone, Copy)]
struct Node {
    lo: V3,
    hi: V3,
    /// Leaf: first triangle (leaf order). Interior: the second child (the first is the
    /// next node).
    index: u32,
    /// Leaf: triangle count (> 0). Interior: 0.
    count: u32,
    /// Interior: the split axis.
    axis: u8,
}

/// The hierarchy, owning a copy of the triangles' corners in leaf order.
#[derive(Debug, Clone)]
pub struct Bvh {
    nodes: Vec<Node>,
    corners: Vec<[V3; 3]>,
    ids: Vec<u32>,
}

/// A triangle during the build.
#[derive(Clone, Copy)]
struct Item {
    lo: V3,
    hi: V3,
    centroid: V3,
    id: u32,
}

fn surface_area(lo: &V3, hi: &V3) -> f64 {
    let d = v3::sub(*hi, *lo);
    if d.iter().any(|c| !(*c >= 0.0)) {
        return 0.0;
    }
    2.0 * (d[0] * d[1] + d[1] * d[2] + d[2] * d[0])
}

fn grow(lo: &mut V3, hi: &mut V3, plo: &V3, phi: &V3) {
    for k in 0..3 {
        lo[k] = lo[k].min(plo[k]);
        hi[k] = hi[k].max(phi[k]);
    }
}

const EMPTY_LO: V3 = [f64::INFINITY; 3];
const EMPTY_HI: V3 = [f64::NEG_INFINITY; 3];

fn leaf(lo: V3, hi: V3, start: usize, n: usize) -> Node {
    Node {
        lo,
        hi,
        index: start as u32,
        count: n as u32,
        axis: 0,
    }
}

/// Builds the subtree over `items` (reordered in place), which start at index `first` in
/// leaf order; the subtree's root is the first node it pushes.
fn build_node(items: &mut [Item], first: usize, depth: usize, nodes: &mut Vec<Node>) {
    let me = nodes.len();
    let (mut lo, mut hi) = (EMPTY_LO, EMPTY_HI);
    let (mut clo, mut chi) = (EMPTY_LO, EMPTY_HI);
    for it in items.iter() {
        grow(&mut lo, &mut hi, &it.lo, &it.hi);
        grow(&mut clo, &mut chi, &it.centroid, &it.centroid);
    }
    let n = items.len();
    nodes.push(leaf(lo, hi, first, n));
    if n <= 1 || depth >= MAX_DEPTH {
        return;
    }
    let bin_of = |axis: usize, c: &V3| -> usize {
        let extent = chi[axis] - clo[axis];
        let x = (c[axis] - clo[axis]) / extent * SAH_BINS as f64;
        // `as` saturates; the last bin takes the top edge.
        (x as usize).min(SAH_BINS - 1)
    };
    // (cost, axis, first bin of the right side)
    let mut best: Option<(f64, usize, usize)> = None;
    let parent_area = surface_area(&lo, &hi).max(f64::MIN_POSITIVE);
    for axis in 0..3 {
        if !(chi[axis] - clo[axis] > 0.0) {
            continue;
        }
        let mut count = [0usize; SAH_BINS];
        let mut blo = [EMPTY_LO; SAH_BINS];
        let mut bhi = [EMPTY_HI; SAH_BINS];
        for it in items.iter() {
            let b = bin_of(axis, &it.centroid);
            count[b] += 1;
            grow(&mut blo[b], &mut bhi[b], &it.lo, &it.hi);
        }
        // Right-to-left sweep: area and count of bins b.. ; then left-to-right.
        let mut right_area = [0.0; SAH_BINS];
        let mut right_count = [0usize; SAH_BINS];
        let (mut rlo, mut rhi, mut rn) = (EMPTY_LO, EMPTY_HI, 0);
        for b in (1..SAH_BINS).rev() {
            grow(&mut rlo, &mut rhi, &blo[b], &bhi[b]);
            rn += count[b];
            right_area[b] = surface_area(&rlo, &rhi);
            right_count[b] = rn;
        }
        let (mut llo, mut lhi, mut ln) = (EMPTY_LO, EMPTY_HI, 0);
        for split in 1..SAH_BINS {
            grow(&mut llo, &mut lhi, &blo[split - 1], &bhi[split - 1]);
            ln += count[split - 1];
            if ln == 0 || right_count[split] == 0 {
                continue;
            }
            let cost = TRAVERSAL_COST
                + (surface_area(&llo, &lhi) * ln as f64
                    + right_area[split] * right_count[split] as f64)
                    / parent_area;
            if best.is_none_or(|(c, _, _)| cost < c) {
                best = Some((cost, axis, split));
            }
        }
    }
    let Some((cost, axis, split)) = best else {
        // Every centroid at one point: no split separates them.
        return;
    };
    if n <= MAX_LEAF && cost >= n as f64 {
        return;
    }
    // Partition: bins < split to the front.
    let mut mid = 0;
    for i in 0..n {
        if bin_of(axis, &items[i].centroid) < split {
            items.swap(i, mid);
            mid += 1;
        }
    }
    debug_assert!(mid > 0 && mid < n, "a valid split has both sides non-empty");
    let (left, right) = items.split_at_mut(mid);
    build_node(left, first, depth + 1, nodes);
    let second = nodes.len() as u32;
    build_node(right, first + mid, depth + 1, nodes);
    nodes[me] = Node {
        lo,
        hi,
        index: second,
        count: 0,
        axis: axis as u8,
    };
}

impl Bvh {
    /// Builds the SAH hierarchy.
    pub fn build(mesh: &Mesh) -> Bvh {
        Self::build_with(mesh, false)
    }

    /// One leaf holding every triangle: the traversal degenerates to a loop over all of
    /// them. The brute-force reference for tests and the benchmark's baseline.
    pub fn single_leaf(mesh: &Mesh) -> Bvh {
        Self::build_with(mesh, true)
    }

    fn build_with(mesh: &Mesh, single: bool) -> Bvh {
        let pad = BOX_PAD * mesh.coordinate_scale();
        let mut items: Vec<Item> = (0..mesh.triangles().len())
            .map(|t| {
                let c = mesh.corners(t);
                let (mut lo, mut hi) = (EMPTY_LO, EMPTY_HI);
                for p in &c {
                    grow(&mut lo, &mut hi, p, p);
                }
                Item {
                    lo,
                    hi,
                    centroid: v3::scale(v3::add(lo, hi), 0.5),
                    id: t as u32,
                }
            })
            .collect();
        let mut nodes = Vec::with_capacity(2 * items.len() / 2 + 1);
        if single {
            let (mut lo, mut hi) = (EMPTY_LO, EMPTY_HI);
            for it in &items {
                grow(&mut lo, &mut hi, &it.lo, &it.hi);
            }
            nodes.push(leaf(lo, hi, 0, items.len()));
        } else {
            build_node(&mut items, 0, 0, &mut nodes);
        }
        for node in &mut nodes {
            for k in 0..3 {
                node.lo[k] -= pad;
                node.hi[k] += pad;
            }
        }
        let corners = items
            .iter()
            .map(|it| mesh.corners(it.id as usize))
            .collect();
        let ids = items.iter().map(|it| it.id).collect();
        Bvh {
            nodes,
            corners,
            ids,
        }
    }

    /// Number of nodes (interior and leaves).
    pub fn node_count(&self) -> usize {
        self.nodes.len()
    }

    /// The closest hit in `(ray.t_min, ray.t_max)`.
    pub fn closest(&self, ray: &Ray) -> Option<Hit> {
        let test = RayTest::new(ray);
        let mut best: Option<(usize, f64, [f64; 3])> = None;
        let mut t_max = ray.t_max;
        let mut stack = [0u32; MAX_DEPTH + 2];
        let mut top = 1usize; // stack[0] = the root
        while top > 0 {
            top -= 1;
            let at = stack[top];
            let node = &self.nodes[at as usize];
            if !test.hits_box(&node.lo, &node.hi, t_max) {
                continue;
            }
            if node.count > 0 {
                let start = node.index as usize;
                for i in start..start + node.count as usize {
                    if let Some((t, b)) = test.triangle(&self.corners[i], t_max) {
                        t_max = t;
                        best = Some((i, t, b));
                    }
                }
            } else {
                // Near child on top: the first child holds the lower side of the split.
                let (first, second) = (at + 1, node.index);
                let (near, far) = if ray.dir[usize::from(node.axis)] < 0.0 {
                    (second, first)
                } else {
                    (first, second)
                };
                stack[top] = far;
                stack[top + 1] = near;
                top += 2;
            }
        }
        best.map(|(i, t, barycentric)| Hit {
            triangle: self.ids[i],
            t,
            barycentric,
        })
    }

    /// Whether anything is hit in `(ray.t_min, ray.t_max)` (stops at the first hit).
    pub fn any_hit(&self, ray: &Ray) -> bool {
        let test = RayTest::new(ray);
        let mut stack = [0u32; MAX_DEPTH + 2];
        let mut top = 1usize;
        while top > 0 {
            top -= 1;
            let at = stack[top];
            let node = &self.nodes[at as usize];
            if !test.hits_box(&node.lo, &node.hi, ray.t_max) {
                continue;
            }
            if node.count > 0 {
                let start = node.index as usize;
                let tris = &self.corners[start..start + node.count as usize];
                if tris.iter().any(|c| test.triangle(c, ray.t_max).is_some()) {
                    return true;
                }
            } else {
                stack[top] = node.index;
                stack[top + 1] = at + 1;
                top += 2;
            }
        }
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::mesh;
    use spherefit::rng::XorShift64;

    /// Exact for the hand-made cases: the corners and rays are small binary fractions.
    const EXACT: f64 = 0.0;

    fn ray(origin: V3, dir: V3) -> Ray {
        Ray {
            origin,
            dir,
            t_min: 0.0,
            t_max: f64::INFINITY,
        }
    }

    fn hit(r: &Ray, tri: &[V3; 3]) -> Option<(f64, [f64; 3])> {
        RayTest::new(r).triangle(tri, r.t_max)
    }

    const TRI: [V3; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

    #[test]
    fn triangle_interior_hit_has_exact_t_and_barycentrics() {
        let (t, b) = hit(&ray([0.25, 0.5, 2.0], [0.0, 0.0, -1.0]), &TRI).unwrap();
        assert_eq!(t, 2.0);
        assert_eq!(b, [0.25, 0.25, 0.5]);
        // Back face: no culling; a direction of any length scales t.
        let (t, _) = hit(&ray([0.25, 0.5, -2.0], [0.0, 0.0, 4.0]), &TRI).unwrap();
        assert!((t - 0.5).abs() <= EXACT);
    }

    #[test]
    fn triangle_misses() {
        // Outside an edge, behind the origin, in the plane, degenerate, NaN, zero dir.
        assert!(hit(&ray([0.75, 0.75, 1.0], [0.0, 0.0, -1.0]), &TRI).is_none());
        assert!(hit(&ray([0.25, 0.25, 1.0], [0.0, 0.0, 1.0]), &TRI).is_none());
        assert!(hit(&ray([-1.0, 0.25, 0.0], [1.0, 0.0, 0.0]), &TRI).is_none());
        let flat = [[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [2.0, 2.0, 0.0]];
        assert!(hit(&ray([1.0, 1.0, 1.0], [0.0, 0.0, -1.0]), &flat).is_none());
        assert!(hit(&ray([0.25, 0.25, 1.0], [0.0, f64::NAN, -1.0]), &TRI).is_none());
        assert!(hit(&ray([0.25, 0.25, 1.0], [0.0, 0.0, 0.0]), &TRI).is_none());
    }

    #[test]
    fn triangle_t_range_is_strict() {
        let mut r = ray([0.25, 0.25, 2.0], [0.0, 0.0, -1.0]);
        r.t_max = 2.0;
        assert!(hit(&r, &TRI).is_none());
        r.t_max = f64::from_bits(2.0f64.to_bits() + 1); // the next f64 above 2
        assert!(hit(&r, &TRI).is_some());
        r.t_min = 2.0;
        assert!(hit(&r, &TRI).is_none());
        // A whole line: t_min = −∞ finds the triangle behind the origin.
        let line = Ray {
            t_min: f64::NEG_INFINITY,
            ..ray([0.25, 0.25, -3.0], [0.0, 0.0, -1.0])
        };
        assert_eq!(hit(&line, &TRI).unwrap().0, -3.0);
    }

    #[test]
    fn triangle_edges_and_vertices_are_watertight() {
        // A fan of triangles around a centre, tilted off every axis: rays aimed exactly at
        // points of the shared edges and at the shared centre hit at least one triangle.
        let mut rng = XorShift64::new(7);
        let centre = [0.3, -0.2, 0.1];
        let rim: Vec<V3> = (0..7)
            .map(|k| {
                let a = k as f64 / 7.0 * std::f64::consts::TAU;
                [
                    0.3 + a.cos(),
                    -0.2 + 0.6 * a.sin(),
                    0.1 + 0.4 * a.cos() + 0.3 * a.sin(),
                ]
            })
            .collect();
        let fan: Vec<[V3; 3]> = (0..7).map(|k| [centre, rim[k], rim[(k + 1) % 7]]).collect();
        let mut aimed = 0;
        for (k, corner) in rim.iter().enumerate() {
            for _ in 0..2000 {
                let s = rng.next_f64();
                let target = v3::add(centre, v3::scale(v3::sub(*corner, centre), s));
                let origin = [
                    rng.next_f64() * 4.0 - 2.0,
                    rng.next_f64() * 4.0 - 2.0,
                    2.0 + rng.next_f64(),
                ];
                let r = ray(origin, v3::sub(target, origin));
                assert!(
                    fan.iter().any(|tri| hit(&r, tri).is_some()),
                    "edge {k} s {s}"
                );
                aimed += 1;
            }
        }
        for _ in 0..2000 {
            let origin = [rng.next_f64() * 4.0 - 2.0, rng.next_f64() * 4.0 - 2.0, 2.5];
            let r = ray(origin, v3::sub(centre, origin));
            assert!(fan.iter().any(|tri| hit(&r, tri).is_some()), "centre");
        }
        assert_eq!(aimed, 14000);
    }

    /// The reference: every triangle, in mesh order, strict improvement.
    fn brute_closest(mesh: &Mesh, r: &Ray) -> Option<(u32, f64)> {
        let test = RayTest::new(r);
        let mut best = None;
        let mut t_max = r.t_max;
        for t in 0..mesh.triangles().len() {
            if let Some((tt, _)) = test.triangle(&mesh.corners(t), t_max) {
                t_max = tt;
                best = Some((t as u32, tt));
            }
        }
        best
    }

    fn random_rays(mesh: &Mesh, count: usize, seed: u64) -> Vec<Ray> {
        let mut rng = XorShift64::new(seed);
        let (lo, hi) = mesh.bounds();
        let mut rays = Vec::with_capacity(count);
        for k in 0..count {
            let origin: V3 = std::array::from_fn(|a| {
                let pad = 0.5 * (hi[a] - lo[a]);
                lo[a] - pad + rng.next_f64() * (hi[a] - lo[a] + 2.0 * pad)
            });
            let dir = if k % 2 == 0 {
                // Uniform directions.
                [rng.normal(), rng.normal(), rng.normal()]
            } else {
                // Aimed at a triangle: a random point, a vertex or an edge midpoint.
                let c = mesh.corners(rng.below(mesh.triangles().len() as u64) as usize);
                let w = match k % 6 {
                    1 => [1.0, 0.0, 0.0],
                    3 => [0.5, 0.5, 0.0],
                    _ => {
                        let (a, b) = (rng.next_f64(), rng.next_f64());
                        let (a, b) = if a + b > 1.0 {
                            (1.0 - a, 1.0 - b)
                        } else {
                            (a, b)
                        };
                        [1.0 - a - b, a, b]
                    }
                };
                v3::sub(v3::lerp3(c[0], c[1], c[2], w), origin)
            };
            let t_max = if k % 3 == 0 {
                f64::INFINITY
            } else {
                rng.next_f64() * 2.0
            };
            rays.push(Ray {
                origin,
                dir,
                t_min: 0.0,
                t_max,
            });
        }
        rays
    }

    fn check_against_brute_force(mesh: &Mesh, rays: &[Ray]) -> usize {
        let bvh = Bvh::build(mesh);
        let flat = Bvh::single_leaf(mesh);
        let mut hits = 0;
        for (k, r) in rays.iter().enumerate() {
            let got = bvh.closest(r);
            let want = brute_closest(mesh, r);
            match (got, want) {
                (None, None) => {}
                (Some(g), Some((tri, t))) => {
                    hits += 1;
                    // Same t bit for bit: the same test on the same numbers. The triangle
                    // may differ only when two triangles meet the ray at exactly that t
                    // (a shared edge or vertex).
                    assert_eq!(g.t.to_bits(), t.to_bits(), "ray {k}");
                    if g.triangle != tri {
                        let other = RayTest::new(r)
                            .triangle(&mesh.corners(g.triangle as usize), f64::INFINITY);
                        assert_eq!(other.map(|o| o.0.to_bits()), Some(t.to_bits()), "ray {k}");
                    }
                    let b = g.barycentric;
                    assert!(b.iter().all(|w| *w >= 0.0), "ray {k}: {b:?}");
                }
                _ => panic!("ray {k}: bvh {got:?} vs brute force {want:?}"),
            }
            assert_eq!(bvh.any_hit(r), want.is_some(), "any-hit, ray {k}");
            assert_eq!(
                flat.closest(r).map(|h| h.t.to_bits()),
                want.map(|w| w.1.to_bits())
            );
        }
        hits
    }

    #[test]
    fn bvh_matches_brute_force_on_a_triangle_soup() {
        let mut rng = XorShift64::new(11);
        let n = 3000;
        let mut positions = Vec::new();
        for _ in 0..n {
            let c: V3 = std::array::from_fn(|_| rng.next_f64() * 10.0 - 5.0);
            for _ in 0..3 {
                positions.push(std::array::from_fn(|a| c[a] + rng.normal() * 0.4));
            }
        }
        let triangles = (0..n as u32)
            .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
            .collect();
        let mesh = Mesh::new(positions, None, vec![[0.0; 2]; 3 * n], triangles).unwrap();
        let hits = check_against_brute_force(&mesh, &random_rays(&mesh, 12_000, 3));
        // The check means something only if many rays hit.
        assert!(hits > 4000, "{hits}");
    }

    #[test]
    fn bvh_matches_brute_force_on_the_teapot() {
        let mut pot = mesh::teapot(10);
        pot.normalize(mesh::SCENE_RADIUS_MM).unwrap();
        let hits = check_against_brute_force(&pot, &random_rays(&pot, 12_000, 5));
        assert!(hits > 4000, "{hits}");
        // And it is a real tree: far fewer box tests than triangles would be pointless
        // to measure here, but depth and node count are bounded.
        let bvh = Bvh::build(&pot);
        assert!(bvh.node_count() > pot.triangles().len() / MAX_LEAF);
    }

    #[test]
    fn rays_on_a_box_face_and_axis_aligned_rays() {
        // An axis-aligned quad at z = 0 and rays in its plane's slab boundary (0·∞ in the
        // slab test) or along the axes: BVH and brute force agree.
        let positions = vec![
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 1.0],
        ];
        let mesh = Mesh::new(
            positions,
            None,
            vec![[0.0; 2]; 6],
            vec![[0, 1, 2], [0, 2, 3], [0, 1, 5], [0, 5, 4]],
        )
        .unwrap();
        let rays = [
            ray([0.5, 0.5, 1.0], [0.0, 0.0, -1.0]),
            ray([0.0, 0.5, 1.0], [0.0, 0.0, -1.0]), // on the box's x face
            ray([0.5, 0.0, 2.0], [0.0, 0.0, -1.0]), // in the y = 0 quad's plane
            ray([0.5, -1.0, 0.5], [0.0, 1.0, 0.0]),
            ray([1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]),
        ];
        check_against_brute_force(&mesh, &rays);
        assert_eq!(Bvh::build(&mesh).closest(&rays[0]).unwrap().t, 1.0);
    }
}
