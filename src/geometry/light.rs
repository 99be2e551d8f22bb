//! The light model the fit and the masks share: a point or a distant source, and what it
//! delivers at a point of the sphere.
//!
//! The calibration result ([`crate::lights::Light`], which also carries the mirror rays'
//! residual and whether a gray card measured the intensity) converts to it with
//! [`crate::lights::Light::source`].

use super::SurfaceHit;
use crate::linalg::{dot, normalize, sub};
use crate::ward::Geometry;

/// Samples with `n·l` at or below this are attached shadow or grazing: excluded from the
/// fit ([`LightSource::at`]).
pub const LIT_COS_MIN: f64 = 0.05;

/// One visible point of the sphere, as the fit samples it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfacePoint {
    /// Unit outward normal (camera frame).
    pub normal: [f64; 3],
    /// Unit vector toward the camera.
    pub view: [f64; 3],
    /// Position in the camera frame, in the units of the light positions (ignored for
    /// directional lights).
    pub position: [f64; 3],
}

impl From<SurfaceHit> for SurfacePoint {
    fn from(hit: SurfaceHit) -> Self {
        SurfacePoint {
            normal: hit.normal,
            view: hit.view,
            position: hit.point,
        }
    }
}

/// One light position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightSource {
    /// An isotropic point light: radiance falls off as `intensity / r²`.
    Point {
        /// Position in the camera frame.
        position: [f64; 3],
        /// Radiant intensity per channel (relative units).
        intensity: [f64; 3],
    },
    /// A distant light.
    Directional {
        /// Unit vector toward the light.
        direction: [f64; 3],
        /// Irradiance per channel on a surface facing the light.
        irradiance: [f64; 3],
    },
}

impl LightSource {
    /// Unit vector from the camera-frame point `p` toward the light (a distant light's
    /// direction, normalised). What the masks test `n·l` with.
    pub fn toward(&self, p: [f64; 3]) -> [f64; 3] {
        match self {
            LightSource::Directional { direction, .. } => normalize(*direction),
            LightSource::Point { position, .. } => normalize(sub(*position, p)),
        }
    }

    /// The angle terms and the irradiance (`I/r²` or `E`) at `p`, or `None` when the
    /// sample is not usable: `n·l ≤ LIT_COS_MIN`, `n·v ≤ 0`, or the light is at the point.
    /// (The direction is `d / r` here, not [`toward`](Self::toward)'s `d · (1/r)`: the
    /// fit's outputs are pinned to these bits.)
    pub fn at(&self, p: &SurfacePoint) -> Option<(Geometry, [f64; 3])> {
        self.at_above(p, LIT_COS_MIN)
    }

    /// [`at`](Self::at) with another threshold: `None` when `n·l ≤ cos_min`. A renderer
    /// lights every point with `n·l > 0` (`cos_min = 0`); the fit excludes grazing light.
    pub fn at_above(&self, p: &SurfacePoint, cos_min: f64) -> Option<(Geometry, [f64; 3])> {
        let (l, e) = match *self {
            LightSource::Directional {
                direction,
                irradiance,
            } => (direction, irradiance),
            LightSource::Point {
                position,
                intensity,
            } => {
                let d = sub(position, p.position);
                let r2 = dot(d, d);
                if r2 <= 0.0 || !r2.is_finite() {
                    return None;
                }
                let r = libm::sqrt(r2);
                (d.map(|x| x / r), intensity.map(|i| i / r2))
            }
        };
        if dot(p.normal, l) <= cos_min {
            return None;
        }
        Geometry::new(p.normal, l, p.view).map(|g| (g, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Exact configurations: rounding only.
    const TOL_EXACT: f64 = 1e-12;

    #[test]
    fn point_light_falls_off_and_directional_does_not() {
        let p = SurfacePoint {
            normal: [0.0, 0.0, 1.0],
            view: [0.0, 0.0, 1.0],
            position: [0.0, 0.0, 0.0],
        };
        let point = LightSource::Point {
            position: [0.0, 0.0, 2.0],
            intensity: [4.0, 8.0, 12.0],
        };
        let (g, e) = point.at(&p).unwrap();
        assert!((g.cos_i - 1.0).abs() < TOL_EXACT);
        assert_eq!(e, [1.0, 2.0, 3.0]);
        assert_eq!(point.toward(p.position), [0.0, 0.0, 1.0]);
        let dir = LightSource::Directional {
            direction: [0.0, 0.6, 0.8],
            irradiance: [1.0; 3],
        };
        let (g, e) = dir.at(&p).unwrap();
        assert!((g.cos_i - 0.8).abs() < TOL_EXACT);
        assert_eq!(e, [1.0; 3]);
        // Grazing, behind, and at the point: not usable.
        let grazing = LightSource::Directional {
            direction: [1.0, 0.0, 0.04],
            irradiance: [1.0; 3],
        };
        assert!(grazing.at(&p).is_none());
        let at_point = LightSource::Point {
            position: p.position,
            intensity: [1.0; 3],
        };
        assert!(at_point.at(&p).is_none());
    }
}
