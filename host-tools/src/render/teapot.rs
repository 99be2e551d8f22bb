//! The Utah teapot: Martin Newell's 1975 Bézier patch data (public domain).
//!
//! Source: the 32-patch, 306-point set as published by F. C. Crow, "The Origins of the
//! Teapot", IEEE Computer Graphics and Applications 7(1):8–19, 1987 (Newell's 28 patches
//! plus Crow's four bottom patches), the listing redistributed as `teasetorig` in the funet.fi
//! graphics archive and reproduced in many open-source renderers. The numbers were
//! transcribed from that listing; the tests check them against the set's known
//! properties (bounding box x ∈ [−3, 3.525], y ∈ [−2, 2], z ∈ [0, 3.15]; mirror symmetry
//! in y; the four-fold symmetry of body, lid and bottom; the four unused near-pole points).
//! Four control points ((0, ±0.002, 3.15), (±0.002, 0, 3.15)) are in the listing but used by
//! no patch; they are kept so the indices stay the published ones.

/// Newell's 306 control points, in his frame (z up, spout toward +x), in his units.
#[rustfmt::skip]
pub(crate) static POINTS: [[f64; 3]; 306] = [
    [1.4, 0.0, 2.4], [1.4, -0.784, 2.4], [0.784, -1.4, 2.4], // 1
    [0.0, -1.4, 2.4], [1.3375, 0.0, 2.53125], [1.3375, -0.749, 2.53125], // 4
    [0.749, -1.3375, 2.53125], [0.0, -1.3375, 2.53125], [1.4375, 0.0, 2.53125], // 7
    [1.4375, -0.805, 2.53125], [0.805, -1.4375, 2.53125], [0.0, -1.4375, 2.53125], // 10
    [1.5, 0.0, 2.4], [1.5, -0.84, 2.4], [0.84, -1.5, 2.4], // 13
    [0.0, -1.5, 2.4], [-0.784, -1.4, 2.4], [-1.4, -0.784, 2.4], // 16
    [-1.4, 0.0, 2.4], [-0.749, -1.3375, 2.53125], [-1.3375, -0.749, 2.53125], // 19
    [-1.3375, 0.0, 2.53125], [-0.805, -1.4375, 2.53125], [-1.4375, -0.805, 2.53125], // 22
    [-1.4375, 0.0, 2.53125], [-0.84, -1.5, 2.4], [-1.5, -0.84, 2.4], // 25
    [-1.5, 0.0, 2.4], [-1.4, 0.784, 2.4], [-0.784, 1.4, 2.4], // 28
    [0.0, 1.4, 2.4], [-1.3375, 0.749, 2.53125], [-0.749, 1.3375, 2.53125], // 31
    [0.0, 1.3375, 2.53125], [-1.4375, 0.805, 2.53125], [-0.805, 1.4375, 2.53125], // 34
    [0.0, 1.4375, 2.53125], [-1.5, 0.84, 2.4], [-0.84, 1.5, 2.4], // 37
    [0.0, 1.5, 2.4], [0.784, 1.4, 2.4], [1.4, 0.784, 2.4], // 40
    [0.749, 1.3375, 2.53125], [1.3375, 0.749, 2.53125], [0.805, 1.4375, 2.53125], // 43
    [1.4375, 0.805, 2.53125], [0.84, 1.5, 2.4], [1.5, 0.84, 2.4], // 46
    [1.75, 0.0, 1.875], [1.75, -0.98, 1.875], [0.98, -1.75, 1.875], // 49
    [0.0, -1.75, 1.875], [2.0, 0.0, 1.35], [2.0, -1.12, 1.35], // 52
    [1.12, -2.0, 1.35], [0.0, -2.0, 1.35], [2.0, 0.0, 0.9], // 55
    [2.0, -1.12, 0.9], [1.12, -2.0, 0.9], [0.0, -2.0, 0.9], // 58
    [-0.98, -1.75, 1.875], [-1.75, -0.98, 1.875], [-1.75, 0.0, 1.875], // 61
    [-1.12, -2.0, 1.35], [-2.0, -1.12, 1.35], [-2.0, 0.0, 1.35], // 64
    [-1.12, -2.0, 0.9], [-2.0, -1.12, 0.9], [-2.0, 0.0, 0.9], // 67
    [-1.75, 0.98, 1.875], [-0.98, 1.75, 1.875], [0.0, 1.75, 1.875], // 70
    [-2.0, 1.12, 1.35], [-1.12, 2.0, 1.35], [0.0, 2.0, 1.35], // 73
    [-2.0, 1.12, 0.9], [-1.12, 2.0, 0.9], [0.0, 2.0, 0.9], // 76
    [0.98, 1.75, 1.875], [1.75, 0.98, 1.875], [1.12, 2.0, 1.35], // 79
    [2.0, 1.12, 1.35], [1.12, 2.0, 0.9], [2.0, 1.12, 0.9], // 82
    [2.0, 0.0, 0.45], [2.0, -1.12, 0.45], [1.12, -2.0, 0.45], // 85
    [0.0, -2.0, 0.45], [1.5, 0.0, 0.225], [1.5, -0.84, 0.225], // 88
    [0.84, -1.5, 0.225], [0.0, -1.5, 0.225], [1.5, 0.0, 0.15], // 91
    [1.5, -0.84, 0.15], [0.84, -1.5, 0.15], [0.0, -1.5, 0.15], // 94
    [-1.12, -2.0, 0.45], [-2.0, -1.12, 0.45], [-2.0, 0.0, 0.45], // 97
    [-0.84, -1.5, 0.225], [-1.5, -0.84, 0.225], [-1.5, 0.0, 0.225], // 100
    [-0.84, -1.5, 0.15], [-1.5, -0.84, 0.15], [-1.5, 0.0, 0.15], // 103
    [-2.0, 1.12, 0.45], [-1.12, 2.0, 0.45], [0.0, 2.0, 0.45], // 106
    [-1.5, 0.84, 0.225], [-0.84, 1.5, 0.225], [0.0, 1.5, 0.225], // 109
    [-1.5, 0.84, 0.15], [-0.84, 1.5, 0.15], [0.0, 1.5, 0.15], // 112
    [1.12, 2.0, 0.45], [2.0, 1.12, 0.45], [0.84, 1.5, 0.225], // 115
    [1.5, 0.84, 0.225], [0.84, 1.5, 0.15], [1.5, 0.84, 0.15], // 118
    [-1.6, 0.0, 2.025], [-1.6, -0.3, 2.025], [-1.5, -0.3, 2.25], // 121
    [-1.5, 0.0, 2.25], [-2.3, 0.0, 2.025], [-2.3, -0.3, 2.025], // 124
    [-2.5, -0.3, 2.25], [-2.5, 0.0, 2.25], [-2.7, 0.0, 2.025], // 127
    [-2.7, -0.3, 2.025], [-3.0, -0.3, 2.25], [-3.0, 0.0, 2.25], // 130
    [-2.7, 0.0, 1.8], [-2.7, -0.3, 1.8], [-3.0, -0.3, 1.8], // 133
    [-3.0, 0.0, 1.8], [-1.5, 0.3, 2.25], [-1.6, 0.3, 2.025], // 136
    [-2.5, 0.3, 2.25], [-2.3, 0.3, 2.025], [-3.0, 0.3, 2.25], // 139
    [-2.7, 0.3, 2.025], [-3.0, 0.3, 1.8], [-2.7, 0.3, 1.8], // 142
    [-2.7, 0.0, 1.575], [-2.7, -0.3, 1.575], [-3.0, -0.3, 1.35], // 145
    [-3.0, 0.0, 1.35], [-2.5, 0.0, 1.125], [-2.5, -0.3, 1.125], // 148
    [-2.65, -0.3, 0.9375], [-2.65, 0.0, 0.9375], [-2.0, -0.3, 0.9], // 151
    [-1.9, -0.3, 0.6], [-1.9, 0.0, 0.6], [-3.0, 0.3, 1.35], // 154
    [-2.7, 0.3, 1.575], [-2.65, 0.3, 0.9375], [-2.5, 0.3, 1.125], // 157
    [-1.9, 0.3, 0.6], [-2.0, 0.3, 0.9], [1.7, 0.0, 1.425], // 160
    [1.7, -0.66, 1.425], [1.7, -0.66, 0.6], [1.7, 0.0, 0.6], // 163
    [2.6, 0.0, 1.425], [2.6, -0.66, 1.425], [3.1, -0.66, 0.825], // 166
    [3.1, 0.0, 0.825], [2.3, 0.0, 2.1], [2.3, -0.25, 2.1], // 169
    [2.4, -0.25, 2.025], [2.4, 0.0, 2.025], [2.7, 0.0, 2.4], // 172
    [2.7, -0.25, 2.4], [3.3, -0.25, 2.4], [3.3, 0.0, 2.4], // 175
    [1.7, 0.66, 0.6], [1.7, 0.66, 1.425], [3.1, 0.66, 0.825], // 178
    [2.6, 0.66, 1.425], [2.4, 0.25, 2.025], [2.3, 0.25, 2.1], // 181
    [3.3, 0.25, 2.4], [2.7, 0.25, 2.4], [2.8, 0.0, 2.475], // 184
    [2.8, -0.25, 2.475], [3.525, -0.25, 2.49375], [3.525, 0.0, 2.49375], // 187
    [2.9, 0.0, 2.475], [2.9, -0.15, 2.475], [3.45, -0.15, 2.5125], // 190
    [3.45, 0.0, 2.5125], [2.8, 0.0, 2.4], [2.8, -0.15, 2.4], // 193
    [3.2, -0.15, 2.4], [3.2, 0.0, 2.4], [3.525, 0.25, 2.49375], // 196
    [2.8, 0.25, 2.475], [3.45, 0.15, 2.5125], [2.9, 0.15, 2.475], // 199
    [3.2, 0.15, 2.4], [2.8, 0.15, 2.4], [0.0, 0.0, 3.15], // 202
    [0.0, -0.002, 3.15], [0.002, 0.0, 3.15], [0.8, 0.0, 3.15], // 205
    [0.8, -0.45, 3.15], [0.45, -0.8, 3.15], [0.0, -0.8, 3.15], // 208
    [0.0, 0.0, 2.85], [0.2, 0.0, 2.7], [0.2, -0.112, 2.7], // 211
    [0.112, -0.2, 2.7], [0.0, -0.2, 2.7], [-0.002, 0.0, 3.15], // 214
    [-0.45, -0.8, 3.15], [-0.8, -0.45, 3.15], [-0.8, 0.0, 3.15], // 217
    [-0.112, -0.2, 2.7], [-0.2, -0.112, 2.7], [-0.2, 0.0, 2.7], // 220
    [0.0, 0.002, 3.15], [-0.8, 0.45, 3.15], [-0.45, 0.8, 3.15], // 223
    [0.0, 0.8, 3.15], [-0.2, 0.112, 2.7], [-0.112, 0.2, 2.7], // 226
    [0.0, 0.2, 2.7], [0.45, 0.8, 3.15], [0.8, 0.45, 3.15], // 229
    [0.112, 0.2, 2.7], [0.2, 0.112, 2.7], [0.4, 0.0, 2.55], // 232
    [0.4, -0.224, 2.55], [0.224, -0.4, 2.55], [0.0, -0.4, 2.55], // 235
    [1.3, 0.0, 2.55], [1.3, -0.728, 2.55], [0.728, -1.3, 2.55], // 238
    [0.0, -1.3, 2.55], [1.3, 0.0, 2.4], [1.3, -0.728, 2.4], // 241
    [0.728, -1.3, 2.4], [0.0, -1.3, 2.4], [-0.224, -0.4, 2.55], // 244
    [-0.4, -0.224, 2.55], [-0.4, 0.0, 2.55], [-0.728, -1.3, 2.55], // 247
    [-1.3, -0.728, 2.55], [-1.3, 0.0, 2.55], [-0.728, -1.3, 2.4], // 250
    [-1.3, -0.728, 2.4], [-1.3, 0.0, 2.4], [-0.4, 0.224, 2.55], // 253
    [-0.224, 0.4, 2.55], [0.0, 0.4, 2.55], [-1.3, 0.728, 2.55], // 256
    [-0.728, 1.3, 2.55], [0.0, 1.3, 2.55], [-1.3, 0.728, 2.4], // 259
    [-0.728, 1.3, 2.4], [0.0, 1.3, 2.4], [0.224, 0.4, 2.55], // 262
    [0.4, 0.224, 2.55], [0.728, 1.3, 2.55], [1.3, 0.728, 2.55], // 265
    [0.728, 1.3, 2.4], [1.3, 0.728, 2.4], [0.0, 0.0, 0.0], // 268
    [1.5, 0.0, 0.15], [1.5, 0.84, 0.15], [0.84, 1.5, 0.15], // 271
    [0.0, 1.5, 0.15], [1.5, 0.0, 0.075], [1.5, 0.84, 0.075], // 274
    [0.84, 1.5, 0.075], [0.0, 1.5, 0.075], [1.425, 0.0, 0.0], // 277
    [1.425, 0.798, 0.0], [0.798, 1.425, 0.0], [0.0, 1.425, 0.0], // 280
    [-0.84, 1.5, 0.15], [-1.5, 0.84, 0.15], [-1.5, 0.0, 0.15], // 283
    [-0.84, 1.5, 0.075], [-1.5, 0.84, 0.075], [-1.5, 0.0, 0.075], // 286
    [-0.798, 1.425, 0.0], [-1.425, 0.798, 0.0], [-1.425, 0.0, 0.0], // 289
    [-1.5, -0.84, 0.15], [-0.84, -1.5, 0.15], [0.0, -1.5, 0.15], // 292
    [-1.5, -0.84, 0.075], [-0.84, -1.5, 0.075], [0.0, -1.5, 0.075], // 295
    [-1.425, -0.798, 0.0], [-0.798, -1.425, 0.0], [0.0, -1.425, 0.0], // 298
    [0.84, -1.5, 0.15], [1.5, -0.84, 0.15], [0.84, -1.5, 0.075], // 301
    [1.5, -0.84, 0.075], [0.798, -1.425, 0.0], [1.425, -0.798, 0.0], // 304
];

/// The 32 patches: 16 one-based indices into [`POINTS`] each, row-major (4 rows along the
/// patch's u, 4 columns along v), as in the published listing.
#[rustfmt::skip]
pub(crate) static PATCHES: [[u16; 16]; 32] = [
    [  1,   2,   3,   4,   5,   6,   7,   8,   9,  10,  11,  12,  13,  14,  15,  16],  // 1 rim
    [  4,  17,  18,  19,   8,  20,  21,  22,  12,  23,  24,  25,  16,  26,  27,  28],  // 2
    [ 19,  29,  30,  31,  22,  32,  33,  34,  25,  35,  36,  37,  28,  38,  39,  40],  // 3
    [ 31,  41,  42,   1,  34,  43,  44,   5,  37,  45,  46,   9,  40,  47,  48,  13],  // 4
    [ 13,  14,  15,  16,  49,  50,  51,  52,  53,  54,  55,  56,  57,  58,  59,  60],  // 5 upper body
    [ 16,  26,  27,  28,  52,  61,  62,  63,  56,  64,  65,  66,  60,  67,  68,  69],  // 6
    [ 28,  38,  39,  40,  63,  70,  71,  72,  66,  73,  74,  75,  69,  76,  77,  78],  // 7
    [ 40,  47,  48,  13,  72,  79,  80,  49,  75,  81,  82,  53,  78,  83,  84,  57],  // 8
    [ 57,  58,  59,  60,  85,  86,  87,  88,  89,  90,  91,  92,  93,  94,  95,  96],  // 9 lower body
    [ 60,  67,  68,  69,  88,  97,  98,  99,  92, 100, 101, 102,  96, 103, 104, 105],  // 10
    [ 69,  76,  77,  78,  99, 106, 107, 108, 102, 109, 110, 111, 105, 112, 113, 114],  // 11
    [ 78,  83,  84,  57, 108, 115, 116,  85, 111, 117, 118,  89, 114, 119, 120,  93],  // 12
    [121, 122, 123, 124, 125, 126, 127, 128, 129, 130, 131, 132, 133, 134, 135, 136],  // 13 handle
    [124, 137, 138, 121, 128, 139, 140, 125, 132, 141, 142, 129, 136, 143, 144, 133],  // 14
    [133, 134, 135, 136, 145, 146, 147, 148, 149, 150, 151, 152,  69, 153, 154, 155],  // 15
    [136, 143, 144, 133, 148, 156, 157, 145, 152, 158, 159, 149, 155, 160, 161,  69],  // 16
    [162, 163, 164, 165, 166, 167, 168, 169, 170, 171, 172, 173, 174, 175, 176, 177],  // 17 spout
    [165, 178, 179, 162, 169, 180, 181, 166, 173, 182, 183, 170, 177, 184, 185, 174],  // 18
    [174, 175, 176, 177, 186, 187, 188, 189, 190, 191, 192, 193, 194, 195, 196, 197],  // 19
    [177, 184, 185, 174, 189, 198, 199, 186, 193, 200, 201, 190, 197, 202, 203, 194],  // 20
    [204, 204, 204, 204, 207, 208, 209, 210, 211, 211, 211, 211, 212, 213, 214, 215],  // 21 lid knob
    [204, 204, 204, 204, 210, 217, 218, 219, 211, 211, 211, 211, 215, 220, 221, 222],  // 22
    [204, 204, 204, 204, 219, 224, 225, 226, 211, 211, 211, 211, 222, 227, 228, 229],  // 23
    [204, 204, 204, 204, 226, 230, 231, 207, 211, 211, 211, 211, 229, 232, 233, 212],  // 24
    [212, 213, 214, 215, 234, 235, 236, 237, 238, 239, 240, 241, 242, 243, 244, 245],  // 25 lid
    [215, 220, 221, 222, 237, 246, 247, 248, 241, 249, 250, 251, 245, 252, 253, 254],  // 26
    [222, 227, 228, 229, 248, 255, 256, 257, 251, 258, 259, 260, 254, 261, 262, 263],  // 27
    [229, 232, 233, 212, 257, 264, 265, 234, 260, 266, 267, 238, 263, 268, 269, 242],  // 28
    [270, 270, 270, 270, 279, 280, 281, 282, 275, 276, 277, 278, 271, 272, 273, 274],  // 29 bottom (Crow)
    [270, 270, 270, 270, 282, 289, 290, 291, 278, 286, 287, 288, 274, 283, 284, 285],  // 30
    [270, 270, 270, 270, 291, 298, 299, 300, 288, 295, 296, 297, 285, 292, 293, 294],  // 31
    [270, 270, 270, 270, 300, 305, 306, 279, 297, 303, 304, 275, 294, 301, 302, 271],  // 32
];

use super::v3::{self, V3};

/// Newell's frame (z up) to the scene's (y up), a proper rotation: (x, y, z) → (x, z, −y).
fn to_scene(p: V3) -> V3 {
    [p[0], p[2], -p[1]]
}

/// Cubic Bernstein basis and its derivative at `t`.
fn bernstein(t: f64) -> ([f64; 4], [f64; 4]) {
    let s = 1.0 - t;
    (
        [s * s * s, 3.0 * t * s * s, 3.0 * t * t * s, t * t * t],
        [
            -3.0 * s * s,
            3.0 * s * s - 6.0 * t * s,
            6.0 * t * s - 3.0 * t * t,
            3.0 * t * t,
        ],
    )
}

/// The patch's point and its derivatives along s (rows) and t (columns).
fn eval(cp: &[[V3; 4]; 4], s: f64, t: f64) -> (V3, V3, V3) {
    let (bs, dbs) = bernstein(s);
    let (bt, dbt) = bernstein(t);
    let (mut p, mut ps, mut pt) = ([0.0; 3], [0.0; 3], [0.0; 3]);
    for r in 0..4 {
        for c in 0..4 {
            p = v3::add(p, v3::scale(cp[r][c], bs[r] * bt[c]));
            ps = v3::add(ps, v3::scale(cp[r][c], dbs[r] * bt[c]));
            pt = v3::add(pt, v3::scale(cp[r][c], bs[r] * dbt[c]));
        }
    }
    (p, ps, pt)
}

/// The control points of patch `k`, in the scene frame.
pub(crate) fn control_points(k: usize) -> [[V3; 4]; 4] {
    let mut cp = [[[0.0; 3]; 4]; 4];
    for (i, &index) in PATCHES[k].iter().enumerate() {
        cp[i / 4][i % 4] = to_scene(POINTS[usize::from(index) - 1]);
    }
    cp
}

/// How far inside a patch its normal is taken where an edge collapses to a point (in patch
/// parameters): small enough to be the limit normal to ~1e-6 rad, large enough that the
/// tangent that vanishes on the edge is ~1e10 times its rounding error.
const COLLAPSED_EDGE_NUDGE: f64 = 1e-6;

/// Tessellates every patch into n × n quads; see [`super::mesh::teapot`].
#[allow(clippy::type_complexity)]
pub(crate) fn tessellate(n: u32) -> (Vec<V3>, Vec<V3>, Vec<[f64; 2]>, Vec<[u32; 3]>) {
    let side = n as usize + 1;
    let (mut positions, mut normals, mut uvs, mut triangles) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for k in 0..PATCHES.len() {
        let cp = control_points(k);
        // Which edges collapse to a point: s = 0 / 1 (rows), t = 0 / 1 (columns).
        let row_point = |r: usize| (0..4).all(|c| cp[r][c] == cp[r][0]).then_some(cp[r][0]);
        let col_point = |c: usize| (0..4).all(|r| cp[r][c] == cp[0][c]).then_some(cp[0][c]);
        let (s0, s1, t0, t1) = (row_point(0), row_point(3), col_point(0), col_point(3));
        for i in 0..side {
            let s = i as f64 / f64::from(n);
            for j in 0..side {
                let t = j as f64 / f64::from(n);
                let (mut p, ps, pt) = eval(&cp, s, t);
                // On a collapsed edge, the point itself (the basis sums to 1 only to
                // rounding), so the edge's triangles are exactly degenerate and dropped.
                let collapsed = match (i, j) {
                    (0, _) if s0.is_some() => s0,
                    (_, _) if i == side - 1 && s1.is_some() => s1,
                    (_, 0) if t0.is_some() => t0,
                    (_, _) if j == side - 1 && t1.is_some() => t1,
                    _ => None,
                };
                let mut normal = v3::normalized(v3::cross(pt, ps));
                if let Some(q) = collapsed {
                    p = q;
                    normal = None;
                }
                let normal = normal.or_else(|| {
                    // The limit from inside the patch.
                    let inward = |x: f64| x + (0.5 - x) * COLLAPSED_EDGE_NUDGE;
                    let (_, ps, pt) = eval(&cp, inward(s), inward(t));
                    v3::normalized(v3::cross(pt, ps))
                });
                positions.push(p);
                normals.push(normal.unwrap_or([0.0; 3]));
                uvs.push([t, 1.0 - s]);
            }
        }
    }
    weld_shared_edges(&mut positions, side);
    let per_patch = side * side;
    for k in 0..PATCHES.len() {
        let at = |i: usize, j: usize| (k * per_patch + i * side + j) as u32;
        for i in 0..side - 1 {
            for j in 0..side - 1 {
                let quad = [at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1)];
                for tri in [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]] {
                    let [a, b, c] = tri.map(|v| positions[v as usize]);
                    if a != b && b != c && c != a {
                        triangles.push(tri);
                    }
                }
            }
        }
    }
    (positions, normals, uvs, triangles)
}

/// The vertex indices (within a patch's `side × side` grid) along each of its four edges,
/// in the order of the edge's control points: row 0, row 3, column 0, column 3.
fn edge_vertices(side: usize) -> [Vec<usize>; 4] {
    [
        (0..side).collect(),
        (0..side).map(|j| (side - 1) * side + j).collect(),
        (0..side).map(|i| i * side).collect(),
        (0..side).map(|i| i * side + side - 1).collect(),
    ]
}

/// The control points along each edge, matching [`edge_vertices`].
fn edge_controls(k: usize) -> [[V3; 4]; 4] {
    let cp = control_points(k);
    [
        cp[0],
        cp[3],
        [cp[0][0], cp[1][0], cp[2][0], cp[3][0]],
        [cp[0][3], cp[1][3], cp[2][3], cp[3][3]],
    ]
}

/// Where two patches share an edge (the same four control points by value, in the same or
/// the opposite order), the second takes the first's vertices along it. Evaluating the
/// same edge from two patches rounds differently (different weights and sums, and some
/// neighbours run the edge backwards, as the body and Crow's bottom do), so without this
/// the surface could have ulp-wide cracks that the watertight ray test cannot close.
fn weld_shared_edges(positions: &mut [V3], side: usize) {
    let per_patch = side * side;
    let edges = edge_vertices(side);
    let key = |c: &[V3; 4]| c.map(|p| p.map(|x| (x + 0.0).to_bits()));
    // Edge (as control points, forward) → (patch, edge) of its first owner.
    let mut owners: std::collections::HashMap<[[u64; 3]; 4], (usize, usize)> =
        std::collections::HashMap::new();
    for k in 0..PATCHES.len() {
        for (e, controls) in edge_controls(k).iter().enumerate() {
            let forward = key(controls);
            let mut backward = forward;
            backward.reverse();
            if forward == backward {
                continue; // a collapsed edge: already the exact point
            }
            let owner = owners.get(&forward).map(|o| (*o, false));
            let owner = owner.or_else(|| owners.get(&backward).map(|o| (*o, true)));
            match owner {
                Some(((m, f), reversed)) => {
                    for (n, &v) in edges[e].iter().enumerate() {
                        let w = if reversed { side - 1 - n } else { n };
                        positions[k * per_patch + v] = positions[m * per_patch + edges[f][w]];
                    }
                }
                None => {
                    owners.insert(forward, (k, e));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_point_bounding_box_is_newells() {
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &POINTS {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        // The published extents: handle to spout tip, body width, bottom to knob.
        assert_eq!(lo, [-3.0, -2.0, 0.0]);
        assert_eq!(hi, [3.525, 2.0, 3.15]);
    }

    #[test]
    fn indices_cover_the_set_except_the_four_near_pole_points() {
        let mut used = [false; 306];
        for patch in &PATCHES {
            for &i in patch {
                assert!((1..=306).contains(&i));
                used[usize::from(i) - 1] = true;
            }
        }
        let unused: Vec<[f64; 3]> = (0..306).filter(|&i| !used[i]).map(|i| POINTS[i]).collect();
        assert_eq!(
            unused,
            [
                [0.0, -0.002, 3.15],
                [0.002, 0.0, 3.15],
                [-0.002, 0.0, 3.15],
                [0.0, 0.002, 3.15]
            ]
        );
    }

    /// The patch (as a sorted point set) that `f` maps patch `k` onto, if any.
    fn image_of(k: usize, f: fn(V3) -> V3) -> Option<usize> {
        let set = |k: usize, f: fn(V3) -> V3| {
            let mut pts: Vec<[u64; 3]> = PATCHES[k]
                .iter()
                .map(|&i| f(POINTS[usize::from(i) - 1]).map(|c| (c + 0.0).to_bits()))
                .collect();
            pts.sort_unstable();
            pts
        };
        let target = set(k, f);
        (0..32).find(|&m| set(m, |p| p) == target)
    }

    #[test]
    fn symmetries_catch_typos() {
        // Typed-in decimals: symmetric points must match exactly (as bits).
        // Every patch mirrors in y onto a patch (the teapot is symmetric about y = 0).
        for k in 0..32 {
            assert!(
                image_of(k, |p| [p[0], -p[1], p[2]]).is_some(),
                "patch {}",
                k + 1
            );
        }
        // Body (1–12), lid (21–28) and bottom (29–32) turn onto themselves by 90° about z.
        for k in (0..12).chain(20..32) {
            let m = image_of(k, |p| [-p[1], p[0], p[2]]);
            assert!(m.is_some(), "patch {}", k + 1);
            assert_eq!(m.unwrap() / 4, k / 4, "patch {} leaves its ring", k + 1);
        }
    }

    #[test]
    fn shared_patch_edges_have_identical_vertices() {
        // Crack-free: wherever two patches share an edge (by control points, either way
        // round), their tessellated vertices along it are bit-identical.
        let n = 9;
        let side = n + 1;
        let (positions, ..) = tessellate(n as u32);
        let edges = edge_vertices(side);
        let key = |c: &[V3; 4]| c.map(|p| p.map(|x| (x + 0.0).to_bits()));
        let mut shared = 0;
        let mut reversed_pairs = 0;
        for k in 0..32 {
            for m in k + 1..32 {
                for (e, ce) in edge_controls(k).iter().enumerate() {
                    for (f, cf) in edge_controls(m).iter().enumerate() {
                        let mut back = *cf;
                        back.reverse();
                        let (same, reversed) = (key(ce) == key(cf), key(ce) == key(&back));
                        if !(same || reversed) || key(cf) == key(&back) {
                            continue;
                        }
                        shared += 1;
                        reversed_pairs += usize::from(reversed && !same);
                        for i in 0..side {
                            let w = if same { i } else { side - 1 - i };
                            assert_eq!(
                                positions[k * side * side + edges[e][i]],
                                positions[m * side * side + edges[f][w]],
                                "patches {} and {}",
                                k + 1,
                                m + 1
                            );
                        }
                    }
                }
            }
        }
        // Rim, upper and lower body and bottom: 4 around each ring + 3 × 4 between rings;
        // handle and spout: 6 each (two halves × three seams); knob and lid: 4 + 4 + 4.
        assert_eq!(shared, 16 + 12 + 6 + 6 + 12);
        // Crow's bottom runs its edge opposite to the body's (and repeats its points).
        assert_eq!(reversed_pairs, 4);
    }

    #[test]
    fn normals_are_finite_unit_and_outward() {
        let (positions, normals, _, triangles) = tessellate(12);
        assert_eq!(triangles.len(), 64 * 144 - 8 * 12);
        for (p, n) in positions.iter().zip(&normals) {
            assert!((v3::norm(*n) - 1.0).abs() < 1e-12, "{p:?} {n:?}");
        }
        let side = 13;
        let normal = |k: usize, i: usize, j: usize| normals[k * side * side + i * side + j];
        // Body: outward = away from the y axis; bottom: down; the knob's top: up.
        for k in 4..12 {
            for i in 1..side - 1 {
                let p = positions[k * side * side + i * side + 6];
                let n = normal(k, i, 6);
                assert!(n[0] * p[0] + n[2] * p[2] > 0.0, "body patch {}", k + 1);
            }
        }
        for k in 28..32 {
            for j in 0..side {
                assert!(
                    (normal(k, 0, j)[1] + 1.0).abs() < 1e-5,
                    "bottom centre {:?}",
                    normal(k, 0, j)
                );
            }
        }
        for k in 20..24 {
            for j in 0..side {
                assert!((normal(k, 0, j)[1] - 1.0).abs() < 1e-5, "knob top");
            }
        }
    }
}
