//! Views: the primary ray through any point of the image.
//!
//! Pixel coordinates follow the core (`spherefit::geometry`): (column, row), origin at the
//! top-left corner of the top-left pixel, so pixel (i, j) has its centre at
//! (i + 0.5, j + 0.5). Rays are in the scene frame (x right, y up, z toward the default
//! viewer, the capture camera's axes), with unit directions.
//!
//! - [`View::look_at`]: a pinhole at `eye` looking at `look_at`, `up` giving the image's
//!   up direction, a vertical field of view in degrees and square pixels.
//! - [`View::capture`]: the capture camera itself (`spherefit::geometry::Camera`,
//!   orthographic or pinhole with OpenCV distortion, whose `ray` works in the camera frame
//!   with the camera at the origin looking down −z), its frame translated into the scene:
//!   `scene point = camera-frame point + translation`. The scene's origin is the captured
//!   sphere's centre, so the capture camera's translation is −(sphere centre in the camera
//!   frame). An orthographic camera's ray is a whole line (`t_min = −∞`, as the camera is at
//!   z = +∞) in the core's pixel units.
//!
//! Guarantees: a [`View`] is validated when made; [`View::ray`] then returns a ray with a
//! finite origin and a finite unit direction for any finite image point (points outside the
//! image extrapolate; a distorted pinhole clamps nothing, the core's undistortion decides).

use spherefit::geometry::Camera;

use super::bvh::Ray;
use super::v3::{self, V3};

/// Why a view could not be made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ViewError {
    /// Width or height is zero.
    ZeroSize,
    /// A position, direction or angle is NaN or infinite.
    NonFinite,
    /// The field of view is not strictly between 0° and 180°.
    FieldOfView,
    /// `eye` equals `look_at`, or `up` is parallel to the viewing direction.
    Degenerate,
}

impl std::fmt::Display for ViewError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ViewError::ZeroSize => "the image size must be at least 1×1",
            ViewError::NonFinite => "the view has a NaN or infinite position, direction or angle",
            ViewError::FieldOfView => "the field of view must be between 0 and 180 degrees",
            ViewError::Degenerate => {
                "the eye is at the look-at point, or the up direction is parallel to the view"
            }
        })
    }
}

impl std::error::Error for ViewError {}

/// What a [`View`] is made from, for code that must also write the camera out (the
/// exports, which describe the same camera to another renderer).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum ViewSpec {
    /// [`View::look_at`]'s arguments (`fov_deg`: the full vertical field of view).
    LookAt {
        /// Eye position.
        eye: [f64; 3],
        /// The point looked at.
        look_at: [f64; 3],
        /// The image's up direction (need not be orthogonal to the view).
        up: [f64; 3],
        /// Vertical field of view, degrees.
        fov_deg: f64,
    },
    /// [`View::capture`]'s arguments.
    Capture {
        /// The capture camera (intrinsics in pixels of this view's image).
        camera: Camera,
        /// The camera frame's translation into the scene.
        translation: [f64; 3],
    },
}

impl ViewSpec {
    /// The view over a `width × height` image.
    pub fn view(&self, width: u32, height: u32) -> Result<View, ViewError> {
        match *self {
            ViewSpec::LookAt {
                eye,
                look_at,
                up,
                fov_deg,
            } => View::look_at(eye, look_at, up, fov_deg, width, height),
            ViewSpec::Capture {
                camera,
                translation,
            } => View::capture(camera, translation, width, height),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    /// `right` and `up` are scaled to the image plane at distance 1 (half-extents).
    LookAt {
        eye: V3,
        forward: V3,
        right: V3,
        up: V3,
    },
    Capture {
        camera: Camera,
        translation: V3,
    },
}

/// A camera over a `width × height` image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    kind: Kind,
    width: u32,
    height: u32,
}

impl View {
    /// A look-at pinhole; `fov_deg` is the full vertical field of view.
    pub fn look_at(
        eye: [f64; 3],
        look_at: [f64; 3],
        up: [f64; 3],
        fov_deg: f64,
        width: u32,
        height: u32,
    ) -> Result<View, ViewError> {
        if width == 0 || height == 0 {
            return Err(ViewError::ZeroSize);
        }
        let finite = v3::is_finite(eye) && v3::is_finite(look_at) && v3::is_finite(up);
        if !finite || !fov_deg.is_finite() {
            return Err(ViewError::NonFinite);
        }
        if !(fov_deg > 0.0 && fov_deg < 180.0) {
            return Err(ViewError::FieldOfView);
        }
        let forward = v3::normalized(v3::sub(look_at, eye)).ok_or(ViewError::Degenerate)?;
        let right = v3::cross(forward, up);
        // Parallel to within ~1e-9 rad: no usable image orientation.
        if !(v3::norm(right) > 1e-9 * v3::norm(up)) {
            return Err(ViewError::Degenerate);
        }
        let right = v3::normalized(right).ok_or(ViewError::Degenerate)?;
        let true_up = v3::cross(right, forward);
        let half_h = (fov_deg.to_radians() * 0.5).tan();
        let half_w = half_h * f64::from(width) / f64::from(height);
        Ok(View {
            kind: Kind::LookAt {
                eye,
                forward,
                right: v3::scale(right, half_w),
                up: v3::scale(true_up, half_h),
            },
            width,
            height,
        })
    }

    /// The capture camera, its frame moved by `translation` into the scene (module docs).
    pub fn capture(
        camera: Camera,
        translation: [f64; 3],
        width: u32,
        height: u32,
    ) -> Result<View, ViewError> {
        if width == 0 || height == 0 {
            return Err(ViewError::ZeroSize);
        }
        let finite_camera = match &camera {
            Camera::Orthographic => true,
            Camera::Pinhole(k) => {
                [k.fx, k.fy, k.cx, k.cy].iter().all(|x| x.is_finite())
                    && k.dist.iter().all(|x| x.is_finite())
                    && k.fx != 0.0
                    && k.fy != 0.0
            }
        };
        if !finite_camera || !v3::is_finite(translation) {
            return Err(ViewError::NonFinite);
        }
        Ok(View {
            kind: Kind::Capture {
                camera,
                translation,
            },
            width,
            height,
        })
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The primary ray through image point (`x`, `y`) (pixel coordinates: pixel (i, j)
    /// spans [i, i + 1) × [j, j + 1)), with a unit direction and `t_max = ∞`.
    pub fn ray(&self, x: f64, y: f64) -> Ray {
        match self.kind {
            Kind::LookAt {
                eye,
                forward,
                right,
                up,
            } => {
                let sx = 2.0 * x / f64::from(self.width) - 1.0;
                let sy = 1.0 - 2.0 * y / f64::from(self.height);
                let d = v3::add(forward, v3::add(v3::scale(right, sx), v3::scale(up, sy)));
                Ray {
                    origin: eye,
                    dir: v3::normalized(d).unwrap_or(forward),
                    t_min: 0.0,
                    t_max: f64::INFINITY,
                }
            }
            Kind::Capture {
                camera,
                translation,
            } => {
                let (origin, dir) = camera.ray(x, y);
                let t_min = match camera {
                    Camera::Orthographic => f64::NEG_INFINITY,
                    Camera::Pinhole(_) => 0.0,
                };
                Ray {
                    origin: v3::add(origin, translation),
                    dir: v3::normalized(dir).unwrap_or([0.0, 0.0, -1.0]),
                    t_min,
                    t_max: f64::INFINITY,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use spherefit::geometry::Intrinsics;

    /// Directions are normalised in f64: a few ulps.
    const DIR_TOLERANCE: f64 = 1e-14;

    fn close(a: V3, b: V3, tol: f64) -> bool {
        (0..3).all(|k| (a[k] - b[k]).abs() <= tol)
    }

    #[test]
    fn look_at_centre_corners_and_fov() {
        let view =
            View::look_at([0.0, 0.0, 10.0], [0.0; 3], [0.0, 1.0, 0.0], 90.0, 200, 100).unwrap();
        // The image centre looks at the target.
        let r = view.ray(100.0, 50.0);
        assert_eq!(r.origin, [0.0, 0.0, 10.0]);
        assert!(close(r.dir, [0.0, 0.0, -1.0], DIR_TOLERANCE));
        // The top edge's middle is 45° up (vertical fov 90°); the right edge's middle is
        // atan(2) to the right (aspect 2).
        let top = view.ray(100.0, 0.0);
        assert!(close(
            top.dir,
            v3::normalized([0.0, 1.0, -1.0]).unwrap(),
            DIR_TOLERANCE
        ));
        let right = view.ray(200.0, 50.0);
        assert!(close(
            right.dir,
            v3::normalized([2.0, 0.0, -1.0]).unwrap(),
            DIR_TOLERANCE
        ));
    }

    #[test]
    fn look_at_rejects_bad_input() {
        let ok = |eye, at, up, fov, w, h| View::look_at(eye, at, up, fov, w, h);
        let up = [0.0, 1.0, 0.0];
        assert_eq!(
            ok([0.0; 3], [0.0; 3], up, 40.0, 8, 8),
            Err(ViewError::Degenerate)
        );
        assert_eq!(
            ok([0.0, 5.0, 0.0], [0.0; 3], up, 40.0, 8, 8),
            Err(ViewError::Degenerate)
        );
        assert_eq!(
            ok([0.0, 0.0, 5.0], [0.0; 3], up, 180.0, 8, 8),
            Err(ViewError::FieldOfView)
        );
        assert_eq!(
            ok([0.0, 0.0, 5.0], [0.0; 3], up, 40.0, 0, 8),
            Err(ViewError::ZeroSize)
        );
        assert_eq!(
            ok([f64::NAN, 0.0, 5.0], [0.0; 3], up, 40.0, 8, 8),
            Err(ViewError::NonFinite)
        );
    }

    #[test]
    fn capture_view_is_the_core_camera_translated() {
        let k = Intrinsics {
            fx: 800.0,
            fy: 810.0,
            cx: 320.5,
            cy: 240.5,
            dist: [-0.1, 0.02, 0.001, -0.002, 0.0],
        };
        let camera = Camera::Pinhole(k);
        let centre = [5.0, -3.0, -400.0];
        let view = View::capture(camera, v3::neg(centre), 640, 480).unwrap();
        for (x, y) in [(0.5, 0.5), (320.5, 240.5), (639.5, 10.25)] {
            let r = view.ray(x, y);
            let (o, d) = camera.ray(x, y);
            assert_eq!(r.origin, v3::sub(o, centre));
            assert!(close(r.dir, d, DIR_TOLERANCE));
            // Projecting a point along the ray (back in the camera frame) lands on (x, y).
            let p = v3::add(v3::add(r.origin, v3::scale(r.dir, 350.0)), centre);
            let [px, py] = camera.project(p).unwrap();
            assert!((px - x).abs() < 1e-6 && (py - y).abs() < 1e-6, "{px} {py}");
        }
        let ortho = View::capture(Camera::Orthographic, [-10.0, 20.0, 0.0], 64, 64).unwrap();
        let r = ortho.ray(10.5, 20.5);
        assert_eq!(r.origin, [0.5, -0.5, 0.0]);
        assert_eq!(r.dir, [0.0, 0.0, -1.0]);
        assert_eq!(r.t_min, f64::NEG_INFINITY);
        let bad = Camera::Pinhole(Intrinsics { fx: f64::NAN, ..k });
        assert_eq!(
            View::capture(bad, [0.0; 3], 4, 4),
            Err(ViewError::NonFinite)
        );
    }
}
