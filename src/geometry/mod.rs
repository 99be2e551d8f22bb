//! Sphere geometry: cameras, image circles, spheres, per-pixel normals and view vectors,
//! sphere detection, pixel masks, and the light model the fit and the masks share.
//!
//! - [`Camera`], [`Intrinsics`] (`camera.rs`): pixels to rays and back.
//! - [`Circle`], [`fit_circle`] (`circle.rs`): sub-pixel circles from edge points.
//! - [`Sphere`], [`surface`], [`sphere_from_circle`], [`sphere_from_outline`] (`sphere.rs`).
//! - [`find_circles`] (`detect.rs`): bright discs in an HDR image.
//! - [`PixelMask`], [`masks`], [`components`], [`mask_edge_points`] (`mask.rs`).
//! - [`LightSource`], [`SurfacePoint`] (`light.rs`): a light and a fitted point.
//! - [`LightPath`] (`path.rs`): where the light goes as the arm moves, fitted from the
//!   calibrated positions.
//!
//! Frames and units:
//! - Pixel coordinates are (column, row), origin at the top-left corner of the top-left
//!   pixel: the centre of pixel (i, j) is (i + 0.5, j + 0.5). [`Circle`]s are in pixels.
//! - The camera frame has x right, y up, z toward the viewer. A [`Camera::Pinhole`] sits at
//!   the origin looking down −z; lengths are in whatever unit the caller gives the sphere
//!   radius in (mm, m). A [`Camera::Orthographic`] view is along −z and its frame is in
//!   pixel units: x = column, y = −row, z = 0 through the sphere centre.
//! - [`Intrinsics`] follow OpenCV (fx, fy, cx, cy in pixels; k1 k2 p1 p2 k3) except that the
//!   principal point is in *this* pixel convention (OpenCV's cx + 0.5); the calibration
//!   reader in host-tools does that shift.
//!
//! Guarantees: every function is total on finite input; a ray that misses, a degenerate
//! edge set or a point behind the camera gives `None`, never a panic or a NaN result.

// Comparisons are written `!(x > y)` on purpose throughout: a NaN must fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

mod camera;
mod circle;
mod detect;
mod light;
mod mask;
mod path;
mod sphere;

pub use camera::{Camera, Intrinsics};
pub use circle::{circle_rms, fit_circle, Circle};
pub use detect::{find_circles, luminance, DetectParams, DetectedCircle, DIM_LIMB_FRACTION};
pub use light::{LightSource, SurfacePoint, LIT_COS_MIN};
pub(crate) use mask::neighbours4;
pub use mask::{components, mask_edge_points, masks, PixelMask};
pub use path::{LightPath, PATH_MIN_POINTS};
pub use sphere::{sphere_from_circle, sphere_from_outline, surface, Sphere, SurfaceHit};
