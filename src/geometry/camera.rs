//! Cameras: how pixels map to rays (orthographic, or pinhole with OpenCV's distortion).

use crate::linalg::normalize;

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
/// A distorted pinhole camera for the geometry tests.
#[cfg(test)]
pub(super) fn test_intrinsics() -> Intrinsics {
    Intrinsics {
        fx: 1500.0,
        fy: 1510.0,
        cx: 640.3,
        cy: 480.7,
        dist: [-0.12, 0.05, 0.001, -0.0007, 0.01],
    }
}

#[cfg(test)]
mod tests {
    use super::test_intrinsics as k;
    use super::*;
    use crate::linalg::{add, scale};

    /// Round-trip of project/ray and of distortion: numerical noise only.
    const TOL_ROUNDTRIP_PX: f64 = 1e-8;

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
}
