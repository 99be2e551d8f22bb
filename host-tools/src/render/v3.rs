//! Small 3-vector helpers for the renderer (f64, arrays, all inlined).

pub(crate) type V3 = [f64; 3];

#[inline]
pub(crate) fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline]
pub(crate) fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
pub(crate) fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[inline]
pub(crate) fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
pub(crate) fn cross(a: V3, b: V3) -> V3 {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

#[inline]
pub(crate) fn norm(a: V3) -> f64 {
    dot(a, a).sqrt()
}

#[inline]
pub(crate) fn neg(a: V3) -> V3 {
    [-a[0], -a[1], -a[2]]
}

/// `a / |a|`, or `None` when `a` is zero, tiny or not finite.
#[inline]
pub(crate) fn normalized(a: V3) -> Option<V3> {
    let n = norm(a);
    if n.is_finite() && n > 1e-300 {
        Some(scale(a, 1.0 / n))
    } else {
        None
    }
}

#[inline]
pub(crate) fn is_finite(a: V3) -> bool {
    a.iter().all(|c| c.is_finite())
}

/// `a·w0 + b·w1 + c·w2`.
#[inline]
pub(crate) fn lerp3(a: V3, b: V3, c: V3, w: [f64; 3]) -> V3 {
    [
        a[0] * w[0] + b[0] * w[1] + c[0] * w[2],
        a[1] * w[0] + b[1] * w[1] + c[1] * w[2],
        a[2] * w[0] + b[2] * w[1] + c[2] * w[2],
    ]
}
