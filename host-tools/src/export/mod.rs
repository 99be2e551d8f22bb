//! Exports of a recovered material to real renderers (issue 10): glTF 2.0, Mitsuba 3 and
//! MaterialX, with the conversion's error measured.
//!
//! - [`model`]: the targets' BRDFs, evaluated exactly as each target defines them.
//! - [`convert`]: per material, the targets' parameters *fitted* to the Ward lobe over a
//!   fixed direction set, and glTF's baked mixtures ([`convert::GltfTable`]).
//! - [`gltf`], [`mitsuba`], [`materialx`]: writers, pure functions from an
//!   [`ExportScene`] (mesh, weight texture, materials, camera, lights) and the fitted
//!   parameters to files in a directory.
//! - [`shader`]: the converted Mitsuba material as a `render::trace::Shader`, with
//!   Mitsuba's bilinear texture lookup, so spherefit's own tracer renders exactly what the
//!   Mitsuba scene describes (tests compare it with Mitsuba's render: the renderer
//!   difference, apart from the conversion error).
//!
//! Frames and units are the renderer's (`render` module docs): the scene frame in mm,
//! point lights of radiant intensity `I` (irradiance `I/r²` facing them). The weight
//! texture's UV origin is bottom-left (OBJ's convention) with row 0 of the stored image at
//! v = 1; each writer says how it maps that to its format.

// Comparisons are written `!(x > y)` on purpose (as in the core and `render`): a NaN must
// fail them. Index loops over RGB channels and parameters read clearer than zipped
// iterators in this numeric code.
#![allow(clippy::neg_cmp_op_on_partial_ord, clippy::needless_range_loop)]

use std::path::{Path, PathBuf};

use spherefit::geometry::Intrinsics;
use spherefit::ward::Ward;

use crate::render::camera::{View, ViewError};
use crate::render::mesh::Mesh;
use crate::render::trace::PointLight;

pub mod convert;
pub mod gltf;
pub mod materialx;
pub mod mitsuba;
pub mod model;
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
        /// What went wrong.
        message: String,
    },
}

impl std::fmt::Display for ExportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExportError::Invalid(m) => write!(f, "cannot export: {m}"),
            ExportError::Unsupported(m) => write!(f, "not supported by the format: {m}"),
            ExportError::Io { path, message } => write!(f, "{}: {message}", path.display()),
        }
    }
}

impl std::error::Error for ExportError {}

pub(crate) fn io_err(path: &Path, e: impl std::fmt::Display) -> ExportError {
    ExportError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// A square weight texture: per texel K non-negative weights and a valid flag (module
/// docs for its orientation). Validated when made: after [`WeightTexture::new`] every
/// accessor is in range and every weight is finite and ≥ 0.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightTexture {
    size: u32,
    materials: usize,
    /// `weights[(row * size + col) * materials + m]`.
    weights: Vec<f32>,
    valid: Vec<bool>,
}

impl WeightTexture {
    /// From planes `m0..m{K-1}` (each `size²` values, row 0 at v = 1) and a `valid` plane
    /// (> 0.5 = observed). Invalid texels' weights are set to 0.
    pub fn new(size: u32, planes: &[&[f32]], valid: &[f32]) -> Result<WeightTexture, ExportError> {
        let n = size as usize * size as usize;
        if size == 0 {
            return Err(ExportError::Invalid("the texture has size 0".into()));
        }
        if planes.is_empty() || planes.len() > 4 {
            return Err(ExportError::Invalid(format!(
                "the texture has {} material channels; 1 to 4 are supported",
                planes.len()
            )));
        }
        if valid.len() != n {
            return Err(ExportError::Invalid(format!(
                "texture channel valid holds {} values, {size}x{size} needs {n}",
                valid.len()
            )));
        }
        let k = planes.len();
        let mut weights = vec![0.0f32; n * k];
        let valid: Vec<bool> = valid.iter().map(|v| *v > 0.5).collect();
        for (m, plane) in planes.iter().enumerate() {
            if plane.len() != n {
                return Err(ExportError::Invalid(format!(
                    "texture channel m{m} holds {} values, {size}x{size} needs {n}",
                    plane.len()
                )));
            }
            for (i, &g) in plane.iter().enumerate() {
                if !valid[i] {
                    continue;
                }
                if !(g.is_finite() && g >= 0.0) {
                    let (row, col) = (i / size as usize, i % size as usize);
                    return Err(ExportError::Invalid(format!(
                        "texture channel m{m} at row {row}, column {col} is {g}: weights \
                         must be finite and non-negative"
                    )));
                }
                weights[i * k + m] = g;
            }
        }
        Ok(WeightTexture {
            size,
            materials: k,
            weights,
            valid,
        })
    }

    /// From an EXR's named channels (`m0..m{K-1}`, `valid`), as `spherefit texture` writes
    /// them: the channel names say K; a missing `valid` channel is an error (it is never
    /// guessed).
    pub fn from_channels(
        width: u32,
        height: u32,
        channels: &[(String, Vec<f32>)],
    ) -> Result<WeightTexture, ExportError> {
        if width != height {
            return Err(ExportError::Invalid(format!(
                "the texture is {width}x{height}; a square texture is expected"
            )));
        }
        let find = |name: &str| channels.iter().find(|(n, _)| n == name).map(|(_, v)| v);
        let mut planes = Vec::new();
        while let Some(p) = find(&format!("m{}", planes.len())) {
            planes.push(p.as_slice());
        }
        let valid = find("valid")
            .ok_or_else(|| ExportError::Invalid("the texture has no 'valid' channel".into()))?;
        WeightTexture::new(width, &planes, valid)
    }

    /// Side in texels.
    pub fn size(&self) -> u32 {
        self.size
    }
    /// Number of materials K.
    pub fn materials(&self) -> usize {
        self.materials
    }
    /// The weights of texel (row, col) (row 0 at v = 1); all 0 where invalid.
    pub fn weights(&self, row: u32, col: u32) -> &[f32] {
        let i = (row as usize * self.size as usize + col as usize) * self.materials;
        &self.weights[i..i + self.materials]
    }
    /// Whether texel (row, col) has an observation.
    pub fn valid(&self, row: u32, col: u32) -> bool {
        self.valid[row as usize * self.size as usize + col as usize]
    }
    /// The largest Σγ over valid texels (0 for none).
    pub fn max_sum(&self) -> f64 {
        (0..self.size)
            .flat_map(|r| (0..self.size).map(move |c| (r, c)))
            .filter(|&(r, c)| self.valid(r, c))
            .map(|(r, c)| {
                self.weights(r, c)
                    .iter()
                    .map(|&g| f64::from(g))
                    .sum::<f64>()
            })
            .fold(0.0, f64::max)
    }
}

/// The camera of an exported scene, in the scene frame.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum ExportCamera {
    /// A look-at pinhole (`render::camera::View::look_at`): full vertical field of view in
    /// degrees.
    LookAt {
        /// Eye position.
        eye: [f64; 3],
        /// Point looked at.
        look_at: [f64; 3],
        /// Up direction.
        up: [f64; 3],
        /// Vertical field of view (degrees).
        fov_y_deg: f64,
    },
    /// The capture camera (`render::camera::View::capture` with a pinhole): at
    /// `translation` in the scene, looking down −z with +y up. Lens distortion is not
    /// exported (no target has it); non-square pixels are not expressible in any target
    /// and the writers reject `|fx/fy − 1| > 10⁻⁶`.
    Capture {
        /// Pinhole intrinsics (pixels); `dist` is ignored by the exports.
        intrinsics: Intrinsics,
        /// The camera's position in the scene frame.
        translation: [f64; 3],
    },
}

/// Largest relative difference of fx and fy the writers accept as square pixels.
pub const SQUARE_PIXEL_TOLERANCE: f64 = 1e-6;

impl ExportCamera {
    /// The same camera as a `render` view (distortion dropped, as in the exports).
    pub fn view(&self, width: u32, height: u32) -> Result<View, ViewError> {
        match *self {
            ExportCamera::LookAt {
                eye,
                look_at,
                up,
                fov_y_deg,
            } => View::look_at(eye, look_at, up, fov_y_deg, width, height),
            ExportCamera::Capture {
                intrinsics,
                translation,
            } => {
                let k = Intrinsics {
                    dist: [0.0; 5],
                    ..intrinsics
                };
                View::capture(
                    spherefit::geometry::Camera::Pinhole(k),
                    translation,
                    width,
                    height,
                )
            }
        }
    }

    /// Position, unit forward, unit up (orthogonal to forward), and the vertical field of
    /// view in degrees; for the capture camera also the principal point's offset from
    /// the image centre as a fraction of the image size (x right, y down).
    pub(crate) fn frame(&self, width: u32, height: u32) -> Result<CameraFrame, ExportError> {
        let norm = |a: [f64; 3]| {
            let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            if n.is_finite() && n > 0.0 {
                Some(a.map(|x| x / n))
            } else {
                None
            }
        };
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - a[2] * b[1],
                a[2] * b[0] - a[0] * b[2],
                a[0] * b[1] - a[1] * b[0],
            ]
        };
        match *self {
            ExportCamera::LookAt {
                eye,
                look_at,
                up,
                fov_y_deg,
            } => {
                // The render view validates the same inputs the same way.
                View::look_at(eye, look_at, up, fov_y_deg, width, height)
                    .map_err(|e| ExportError::Invalid(format!("camera: {e}")))?;
                let fwd = norm([
                    look_at[0] - eye[0],
                    look_at[1] - eye[1],
                    look_at[2] - eye[2],
                ])
                .ok_or_else(|| ExportError::Invalid("camera: eye equals look-at".into()))?;
                let right = norm(cross(fwd, up))
                    .ok_or_else(|| ExportError::Invalid("camera: up parallel to view".into()))?;
                Ok(CameraFrame {
                    position: eye,
                    forward: fwd,
                    up: cross(right, fwd),
                    fov_y_deg,
                    principal_offset: [0.0, 0.0],
                })
            }
            ExportCamera::Capture {
                intrinsics: k,
                translation,
            } => {
                if width == 0 || height == 0 {
                    return Err(ExportError::Invalid("camera: image size is zero".into()));
                }
                let finite = [k.fx, k.fy, k.cx, k.cy].iter().all(|x| x.is_finite())
                    && translation.iter().all(|x| x.is_finite());
                if !(finite && k.fx > 0.0 && k.fy > 0.0) {
                    return Err(ExportError::Invalid(
                        "camera: intrinsics must be finite with fx, fy > 0".into(),
                    ));
                }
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
                })
            }
        }
    }
}

/// A camera reduced to what the formats store.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CameraFrame {
    pub position: [f64; 3],
    pub forward: [f64; 3],
    pub up: [f64; 3],
    pub fov_y_deg: f64,
    /// Mitsuba's `principal_point_offset_{x,y}`: (½ − cx/W, ½ − cy/H).
    pub principal_offset: [f64; 2],
}

/// Everything an export writes: the mesh (normalised into the scene frame, with UVs), the
/// weight texture, one Ward material per texture channel, the camera with its image size,
/// and the point lights.
#[derive(Debug, Clone, Copy)]
pub struct ExportScene<'a> {
    /// The mesh (scene frame, mm).
    pub mesh: &'a Mesh,
    /// The weight texture.
    pub texture: &'a WeightTexture,
    /// The materials, one per texture channel.
    pub materials: &'a [Ward],
    /// The camera.
    pub camera: ExportCamera,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The point lights (scene frame).
    pub lights: &'a [PointLight],
}

impl ExportScene<'_> {
    /// Checks what every writer relies on: one material per channel, finite materials,
    /// at least one light, a valid camera.
    pub fn check(&self) -> Result<(), ExportError> {
        if self.materials.len() != self.texture.materials() {
            return Err(ExportError::Invalid(format!(
                "{} materials for a texture with {} weight channels",
                self.materials.len(),
                self.texture.materials()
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
        self.camera.frame(self.width, self.height)?;
        Ok(())
    }
}

/// Per-vertex normals for formats that need a unit normal everywhere: the mesh's, or for a
/// vertex without one (`[0, 0, 0]`, render::mesh docs) the area-weighted normal of its
/// triangles, or +y where even that vanishes.
pub(crate) fn unit_normals(mesh: &Mesh) -> Vec<[f64; 3]> {
    let mut out = mesh.normals().to_vec();
    let missing: Vec<bool> = out.iter().map(|n| *n == [0.0; 3]).collect();
    if missing.iter().any(|m| *m) {
        let p = mesh.positions();
        for t in mesh.triangles() {
            let [a, b, c] = t.map(|i| i as usize);
            let e1 = [p[b][0] - p[a][0], p[b][1] - p[a][1], p[b][2] - p[a][2]];
            let e2 = [p[c][0] - p[a][0], p[c][1] - p[a][1], p[c][2] - p[a][2]];
            let n = [
                e1[1] * e2[2] - e1[2] * e2[1],
                e1[2] * e2[0] - e1[0] * e2[2],
                e1[0] * e2[1] - e1[1] * e2[0],
            ];
            for v in [a, b, c] {
                if missing[v] {
                    for k in 0..3 {
                        out[v][k] += n[k];
                    }
                }
            }
        }
        for (v, n) in out.iter_mut().enumerate() {
            if missing[v] {
                let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
                *n = if len > 1e-300 {
                    n.map(|x| x / len)
                } else {
                    [0.0, 1.0, 0.0]
                };
            }
        }
    }
    out
}

/// Writes an export into `dir` without leaving anything half-written under that name:
/// `write` fills a fresh sibling directory `DIR.partial`, which is renamed to `dir` only
/// when it succeeded (and removed when it failed). `dir` must not exist or be an empty
/// directory.
pub fn write_staged<T>(
    dir: &Path,
    write: impl FnOnce(&Path) -> Result<T, ExportError>,
) -> Result<T, ExportError> {
    if dir.exists() {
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

/// Writes `bytes` to `dir/name` (fsynced, atomic rename).
pub(crate) fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), ExportError> {
    use std::io::Write;
    let path = dir.join(name);
    spherefit_board::storage::imageio::write_atomically(&path, |w| {
        Ok(w.write_all(bytes)?)
    })
    .map_err(|e| io_err(&path, e.what()))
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
