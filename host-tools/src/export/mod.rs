//! Exports of a recovered material to real renderers (issue 10; `docs/export.md`): glTF 2.0,
//! Mitsuba 3 and MaterialX, with the conversion's error measured.
//!
//! - [`model`]: the targets' BRDFs, evaluated exactly as each target defines them.
//! - [`convert`]: per material, the targets' parameters *fitted* to the Ward lobe over a
//!   fixed direction set, and glTF's baked mixtures ([`convert::GltfTable`]).
//! - [`gltf`], [`mitsuba`], [`materialx`]: writers, from an [`ExportScene`] (mesh, weight
//!   texture, materials, camera, lights) and the fitted parameters to files in a directory.
//!   The Mitsuba export also writes the Ward material itself as a Python plugin
//!   ([`mitsuba::WARD_PLUGIN`]), which needs no conversion.
//! - [`shader`]: each export's material as a [`crate::render::trace::Shader`], with the
//!   texture looked up as the target does, so spherefit's own tracer renders what the
//!   exported file describes (the conversion error of a whole scene), and the target
//!   renderer's image can be compared with it (the renderer difference alone).
//! - [`report`]: `export-report.json`, and the image comparison it and the tests use.
//!
//! Frames and units are the renderer's (`crate::render` module docs): the scene frame in mm,
//! point lights of radiant intensity `I` (irradiance `I/r²` facing them). The weight texture
//! is a [`Texture`] (UV origin bottom-left, OBJ's convention, row 0 of the stored image at
//! v = 1); each writer says how it maps that to its format, and every format reads it with
//! the same bilinear lookup as [`Texture::sample`] (wrapping when the texture is tiled,
//! clamped to the edge otherwise: [`crate::texture::bilinear_taps`]).

// Index loops over RGB channels and parameters read clearer than zipped iterators in this
// numeric code.
#![allow(clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use spherefit::geometry::Camera;
use spherefit::ward::Ward;

use crate::render::camera::{View, ViewSpec};
use crate::render::mesh::Mesh;
use crate::render::trace::PointLight;
use crate::texture::Texture;

pub mod convert;
pub mod gltf;
pub mod materialx;
pub mod mitsuba;
pub mod model;
pub mod report;
pub mod shader;

/// Why an export failed.
#[derive(Debug)]
#[non_exhaustive]
pub enum ExportError {
    /// The input cannot be exported (names the field and why).
    Invalid(String),
    /// The input is valid but the format cannot express it (names what).
    Unsupported(String),
    /// A file could not be written.
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
}

impl std::fmt::Display for ExportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExportError::Invalid(m) => write!(f, "cannot export: {m}"),
            ExportError::Unsupported(m) => write!(f, "not supported by the format: {m}"),
            ExportError::Io { path, source } => write!(f, "{}: {source}", path.display()),
        }
    }
}

impl std::error::Error for ExportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ExportError::Io { source, .. } => Some(source.as_ref()),
            _ => None,
        }
    }
}

pub(crate) fn io_err(
    path: &Path,
    e: impl Into<Box<dyn std::error::Error + Send + Sync>>,
) -> ExportError {
    ExportError::Io {
        path: path.to_path_buf(),
        source: e.into(),
    }
}

/// A camera reduced to what the formats store: position, unit forward, unit up (orthogonal
/// to forward), the vertical field of view in degrees, and the principal point's offset from
/// the image centre as a fraction of the image size (Mitsuba's `principal_point_offset_x/y`
/// = (½ − cx/W, ½ − cy/H); 0 for a look-at camera).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraFrame {
    /// Eye position (scene frame).
    pub position: [f64; 3],
    /// Unit viewing direction.
    pub forward: [f64; 3],
    /// Unit image-up direction, orthogonal to `forward`.
    pub up: [f64; 3],
    /// Vertical field of view, degrees.
    pub fov_y_deg: f64,
    /// Principal point offset (x right, y down), fractions of the image size.
    pub principal_offset: [f64; 2],
    /// The capture camera's lens distortion was dropped (no target has it).
    pub distortion_dropped: bool,
}

/// Largest relative difference of fx and fy the writers accept as square pixels.
pub const SQUARE_PIXEL_TOLERANCE: f64 = 1e-6;

/// The frame of `spec` over a `width × height` image (module docs of [`CameraFrame`]). An
/// orthographic capture camera and non-square pixels (`|fx/fy − 1|` above
/// [`SQUARE_PIXEL_TOLERANCE`]) are not expressible in the targets; lens distortion is
/// dropped and said so.
pub fn camera_frame(spec: &ViewSpec, width: u32, height: u32) -> Result<CameraFrame, ExportError> {
    // The render view validates the same inputs the same way.
    spec.view(width, height)
        .map_err(|e| ExportError::Invalid(format!("camera: {e}")))?;
    match *spec {
        ViewSpec::LookAt {
            eye,
            look_at,
            up,
            fov_deg,
        } => {
            // Valid views have a non-zero forward and an up not parallel to it.
            let fwd = unit(sub(look_at, eye));
            let right = unit(cross(fwd, up));
            Ok(CameraFrame {
                position: eye,
                forward: fwd,
                up: cross(right, fwd),
                fov_y_deg: fov_deg,
                principal_offset: [0.0, 0.0],
                distortion_dropped: false,
            })
        }
        ViewSpec::Capture {
            camera,
            translation,
        } => {
            let Camera::Pinhole(k) = camera else {
                return Err(ExportError::Unsupported(
                    "an orthographic capture camera (give a look-at camera with --mesh and --eye)"
                        .into(),
                ));
            };
            if (k.fx / k.fy - 1.0).abs() > SQUARE_PIXEL_TOLERANCE {
                return Err(ExportError::Unsupported(format!(
                    "the capture camera has non-square pixels (fx {}, fy {})",
                    k.fx, k.fy
                )));
            }
            let fov_y_deg = 2.0 * (0.5 * f64::from(height) / k.fy).atan().to_degrees();
            Ok(CameraFrame {
                position: translation,
                forward: [0.0, 0.0, -1.0],
                up: [0.0, 1.0, 0.0],
                fov_y_deg,
                principal_offset: [
                    0.5 - k.cx / f64::from(width),
                    0.5 - k.cy / f64::from(height),
                ],
                distortion_dropped: k.dist.iter().any(|d| *d != 0.0),
            })
        }
    }
}

/// Everything an export writes: the mesh (in the scene frame, with UVs), the weight texture,
/// one Ward material per texture channel, the camera with its image size, and the point
/// lights.
#[derive(Debug, Clone, Copy)]
pub struct ExportScene<'a> {
    /// The mesh (scene frame, mm).
    pub mesh: &'a Mesh,
    /// The weight texture.
    pub texture: &'a Texture,
    /// The materials, one per texture channel.
    pub materials: &'a [Ward],
    /// The camera.
    pub camera: ViewSpec,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The point lights (scene frame).
    pub lights: &'a [PointLight],
}

impl ExportScene<'_> {
    /// Checks what every writer relies on: one material per channel, finite materials,
    /// at least one light, a camera the formats can store.
    pub fn check(&self) -> Result<(), ExportError> {
        if self.materials.len() != self.texture.materials() {
            return Err(ExportError::Invalid(format!(
                "{} materials for a texture with {} weight channels",
                self.materials.len(),
                self.texture.materials()
            )));
        }
        if self.materials.len() > 4 {
            return Err(ExportError::Unsupported(format!(
                "{} materials: the exports take 1 to 4",
                self.materials.len()
            )));
        }
        for (m, w) in self.materials.iter().enumerate() {
            let ok = w
                .rho_d
                .iter()
                .chain(&w.rho_s)
                .all(|x| x.is_finite() && *x >= 0.0)
                && w.beta.is_finite()
                && w.beta > 0.0;
            if !ok {
                return Err(ExportError::Invalid(format!(
                    "material {m} has a negative or non-finite albedo or β"
                )));
            }
        }
        if self.lights.is_empty() {
            return Err(ExportError::Invalid("the scene has no light".into()));
        }
        camera_frame(&self.camera, self.width, self.height)?;
        Ok(())
    }

    /// The camera as the exports describe it (lens distortion dropped), as a render view.
    pub fn view(&self) -> Result<View, ExportError> {
        let spec = match self.camera {
            ViewSpec::Capture {
                camera: Camera::Pinhole(k),
                translation,
            } => ViewSpec::Capture {
                camera: Camera::Pinhole(spherefit::geometry::Intrinsics {
                    dist: [0.0; 5],
                    ..k
                }),
                translation,
            },
            other => other,
        };
        spec.view(self.width, self.height)
            .map_err(|e| ExportError::Invalid(format!("camera: {e}")))
    }
}

/// The weights of texel `(col, row)` of `tex` as f64 (zeros where unobserved) and whether
/// it is observed.
pub(crate) fn texel_weights(tex: &Texture, col: u32, row: u32) -> ([f64; 4], bool) {
    let mut g = [0.0; 4];
    match tex.texel(col, row) {
        Some(w) => {
            for (o, x) in g.iter_mut().zip(w) {
                *o = f64::from(*x);
            }
            (g, true)
        }
        None => (g, false),
    }
}

/// The largest Σγ over observed texels (0 for none).
pub fn max_weight_sum(tex: &Texture) -> f64 {
    let n = tex.size();
    let mut max = 0.0f64;
    for row in 0..n {
        for col in 0..n {
            let (g, _) = texel_weights(tex, col, row);
            max = max.max(g.iter().sum());
        }
    }
    max
}

/// The weight texture as nested blend weights, for formats that mix materials per texel
/// with a weight in [0, 1] (Mitsuba's `blendbsdf`, MaterialX's `mix`): `u_m = Σ_{j>m} γ_j /
/// Σ_{j≥m} γ_j` for m < K − 1 (so `B_m = (1 − u_m)·mat_m + u_m·B_{m+1}` gives
/// `B_0 = Σ γ_m mat_m / Σγ`) and the coverage `c = Σγ / gain` (against black); unobserved
/// texels have `c = 0`. A texel whose Σγ exceeds `gain` is clipped to `c = 1` (counted in
/// `clipped`): a format whose reflectances are bounded can need a gain below the largest
/// Σγ. Planes are row-major, row 0 at v = 1, as the texture.
#[derive(Debug, Clone, PartialEq)]
pub struct BlendPlanes {
    /// The factor the materials carry instead of the weights.
    pub gain: f64,
    /// Texture side.
    pub size: u32,
    /// Whether lookups wrap (the texture tiles) or clamp.
    pub tile: bool,
    /// `c` per texel.
    pub coverage: Vec<f32>,
    /// `u_m` per texel, K − 1 planes.
    pub blends: Vec<Vec<f32>>,
    /// Observed texels whose Σγ exceeded the gain (their `c` clipped to 1).
    pub clipped: usize,
    /// The largest Σγ / gain before clipping (≤ 1 when nothing was clipped).
    pub max_ratio: f64,
}

impl BlendPlanes {
    /// The planes of `tex` with the given gain (> 0).
    pub fn new(tex: &Texture, gain: f64) -> BlendPlanes {
        let k = tex.materials();
        let size = tex.size();
        let n = size as usize * size as usize;
        let mut coverage = vec![0.0f32; n];
        let mut blends = vec![vec![0.0f32; n]; k - 1];
        let (mut clipped, mut max_ratio) = (0, 0.0f64);
        for row in 0..size {
            for col in 0..size {
                let (g, valid) = texel_weights(tex, col, row);
                if !valid {
                    continue;
                }
                let i = row as usize * size as usize + col as usize;
                let ratio = g[..k].iter().sum::<f64>() / gain;
                max_ratio = max_ratio.max(ratio);
                if ratio > 1.0 {
                    clipped += 1;
                }
                coverage[i] = ratio.min(1.0) as f32;
                for m in 0..k - 1 {
                    let tail: f64 = g[m..k].iter().sum();
                    let rest: f64 = g[m + 1..k].iter().sum();
                    blends[m][i] = if tail > 0.0 {
                        (rest / tail) as f32
                    } else {
                        0.0
                    };
                }
            }
        }
        BlendPlanes {
            gain,
            size,
            tile: tex.is_tiled(),
            coverage,
            blends,
            clipped,
            max_ratio,
        }
    }

    /// The smallest gain that clips nothing: the largest Σγ (1 for a texture of zeros).
    pub fn unclipped_gain(tex: &Texture) -> f64 {
        let g = max_weight_sum(tex);
        if g > 0.0 {
            g
        } else {
            1.0
        }
    }

    /// Writes `coverage.exr` and `blend-M.exr` (one f32 channel `Y`) into `dir`; returns
    /// their names.
    pub(crate) fn write(&self, dir: &Path) -> Result<Vec<String>, ExportError> {
        let mut names = Vec::new();
        let mut planes = vec![("coverage.exr".to_string(), &self.coverage)];
        for (m, p) in self.blends.iter().enumerate() {
            planes.push((format!("blend-{m}.exr"), p));
        }
        for (name, plane) in planes {
            write_plane(dir, &name, self.size, plane)?;
            names.push(name);
        }
        Ok(names)
    }
}

/// Writes one f32 plane as a single-channel (`Y`) EXR `dir/name`.
pub(crate) fn write_plane(
    dir: &Path,
    name: &str,
    size: u32,
    plane: &[f32],
) -> Result<(), ExportError> {
    let path = dir.join(name);
    spherefit_board::storage::imageio::write_exr_channels(&path, size, size, &[("Y", plane)])
        .map_err(|e| io_err(&path, e))
}

/// Writes an export into `dir` without leaving anything half-written under that name:
/// `write` fills a fresh sibling directory `DIR.partial`, which is renamed to `dir` only
/// when it succeeded (and removed when it failed). `dir` must not exist or be an empty
/// directory.
pub fn write_staged<T>(
    dir: &Path,
    write: impl FnOnce(&Path) -> Result<T, ExportError>,
) -> Result<T, ExportError> {
    check_out_dir(dir)?;
    let mut name = dir.file_name().unwrap_or_default().to_os_string();
    name.push(".partial");
    let stage = dir.with_file_name(name);
    if stage.exists() {
        std::fs::remove_dir_all(&stage).map_err(|e| io_err(&stage, e))?;
    }
    std::fs::create_dir_all(&stage).map_err(|e| io_err(&stage, e))?;
    match write(&stage) {
        Ok(v) => {
            if dir.exists() {
                std::fs::remove_dir(dir).map_err(|e| io_err(dir, e))?;
            }
            std::fs::rename(&stage, dir).map_err(|e| io_err(dir, e))?;
            Ok(v)
        }
        Err(e) => {
            let _ = std::fs::remove_dir_all(&stage);
            Err(e)
        }
    }
}

/// `dir` may be written by [`write_staged`]: it does not exist, or is an empty directory.
pub fn check_out_dir(dir: &Path) -> Result<(), ExportError> {
    if dir.as_os_str().is_empty() || dir.file_name().is_none() {
        return Err(ExportError::Invalid(format!(
            "--out {}: name a directory to create",
            dir.display()
        )));
    }
    if dir.exists() {
        if !dir.is_dir() {
            return Err(ExportError::Invalid(format!(
                "{} exists and is not a directory",
                dir.display()
            )));
        }
        let empty = std::fs::read_dir(dir)
            .map_err(|e| io_err(dir, e))?
            .next()
            .is_none();
        if !empty {
            return Err(ExportError::Invalid(format!(
                "{} exists and is not empty",
                dir.display()
            )));
        }
    }
    Ok(())
}

/// Writes `bytes` to `dir/name` (fsynced, atomic rename).
pub(crate) fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), ExportError> {
    use std::io::Write;
    let path = dir.join(name);
    spherefit_board::storage::imageio::write_atomically(&path, |w| Ok(w.write_all(bytes)?))
        .map_err(|e| io_err(&path, e))
}

/// Encodes an 8-bit PNG (1 to 4 channels) in memory.
pub(crate) fn png_bytes(width: u32, height: u32, channels: u8, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(match channels {
            1 => png::ColorType::Grayscale,
            2 => png::ColorType::GrayscaleAlpha,
            3 => png::ColorType::Rgb,
            _ => png::ColorType::Rgba,
        });
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().expect("in-memory PNG header");
        w.write_image_data(data).expect("in-memory PNG data");
    }
    out
}

/// Linear [0, 1] to 8-bit sRGB.
pub(crate) fn srgb8(x: f64) -> u8 {
    let x = x.clamp(0.0, 1.0);
    let s = if x <= 0.0031308 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0).round() as u8
}

/// 8-bit sRGB to linear.
pub(crate) fn srgb_to_linear(v: u8) -> f64 {
    let s = f64::from(v) / 255.0;
    if s <= 0.04045 {
        s / 12.92
    } else {
        ((s + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear [0, 1] to 8 bits.
pub(crate) fn unorm8(x: f64) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0).round() as u8
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

pub(crate) fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn unit(a: [f64; 3]) -> [f64; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    a.map(|x| x / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texture(size: u32, f: impl Fn(u32, u32) -> Option<[f32; 2]>) -> Texture {
        let n = size as usize;
        let mut w = vec![0.0f32; n * n * 2];
        let mut valid = vec![false; n * n];
        for row in 0..size {
            for col in 0..size {
                if let Some(g) = f(col, row) {
                    let t = row as usize * n + col as usize;
                    w[2 * t..2 * t + 2].copy_from_slice(&g);
                    valid[t] = true;
                }
            }
        }
        Texture::from_texels(size, 2, w, valid, false).unwrap()
    }

    #[test]
    fn blend_planes_reproduce_the_weights_at_texel_centres() {
        let tex = texture(4, |c, r| {
            (c != 3).then_some([0.2 * c as f32, 0.3 + 0.1 * r as f32])
        });
        let gain = 1.0f64.max(max_weight_sum(&tex));
        let p = BlendPlanes::new(&tex, gain);
        for row in 0..4u32 {
            for col in 0..4u32 {
                let i = (row * 4 + col) as usize;
                let (g, valid) = texel_weights(&tex, col, row);
                let (c, u) = (p.coverage[i] as f64, p.blends[0][i] as f64);
                // (1 − u)·mat0 + u·mat1, times c·gain: the weights themselves.
                let got = [c * gain * (1.0 - u), c * gain * u];
                for m in 0..2 {
                    assert!((got[m] - g[m]).abs() < 1e-6, "{col},{row}: {got:?} {g:?}");
                }
                assert_eq!(valid, col != 3);
            }
        }
        assert!(p.coverage.iter().all(|c| (0.0..=1.0).contains(c)));
    }

    #[test]
    fn staged_writes_leave_nothing_behind_on_failure() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("x");
        let e = write_staged(&out, |d| {
            write_file(d, "a.txt", b"half")?;
            Err::<(), _>(ExportError::Invalid("stop".into()))
        });
        assert!(e.is_err());
        assert!(!out.exists() && !tmp.path().join("x.partial").exists());
        write_staged(&out, |d| write_file(d, "a.txt", b"whole")).unwrap();
        assert_eq!(std::fs::read(out.join("a.txt")).unwrap(), b"whole");
        let e = write_staged(&out, |_| Ok(())).unwrap_err().to_string();
        assert!(e.contains("exists and is not empty"), "{e}");
    }
}
