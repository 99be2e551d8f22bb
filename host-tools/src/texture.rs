//! The material weight map as a conventional texture (issue 9; `docs/texture.md`).
//!
//! A result's `weights.exr` lives in the capture camera's image: one pixel per visible point
//! of the captured sphere, strongly foreshortened toward the limb. [`Texture::unwrap`]
//! resamples it into a square UV texture over a patch of the sphere around the *view pole*
//! `p` (the unit vector from the sphere's centre toward the camera), so that the texture can
//! be mapped onto other objects.
//!
//! **Parameterisation** ([`CubeFace`]): an equi-angular cube face about `p`. With the frame
//! `e1` (the camera's x axis made orthogonal to `p`), `e2 = p × e1` (up), texture coordinates
//! `(u, v) ∈ [0, 1]²` (u right, v up, OBJ convention: v = 0 at the bottom) map to the angles
//! `a = (2u − 1)·A`, `b = (2v − 1)·A` and the surface direction
//! `d = normalize(tan a · e1 + tan b · e2 + p)`, with `A` = [`HALF_ANGLE_DEG`] = 45°: exactly
//! one face of a cube inscribed in the sphere, sampled at equal angles (as the equi-angular
//! cube map), so a texel's area on the sphere varies by at most a factor 1.41 (`√2`) across
//! the face, and the corners are 54.7° from the pole, where the camera saw the surface at
//! `cos θ = 0.58`.
//!
//! **Storage**: texel `(i, j)` (column, row) has its centre at `u = (i + ½)/N`,
//! `v = 1 − (j + ½)/N`: row 0 is the top (v = 1). The EXR holds f32 channels `m0..m{K−1}`
//! (the weights, in the result's own scale convention) and `valid` (1 where the texel was
//! observed), and the header attributes `spherefit:parameterisation`, `spherefit:half_angle_deg`
//! and `spherefit:tile`.
//!
//! **Never invented**: a texel is valid only if its surface point was seen by the capture
//! camera and all four image pixels its bilinear interpolation reads are valid in
//! `weights.exr`; an invalid texel stores weights 0 and `valid` 0, and [`Texture::sample`]
//! reports any lookup that touches one.
//!
//! **Tiling** ([`Texture::tiled`]): the texture is made periodic by cross-fading it with
//! copies of itself shifted by half a period: `O = Σ w_s w_t T(s ⊕ ½^σ, t ⊕ ½^τ)` over the four
//! shift combinations, where the unshifted copy's weight `w(s)` is 1 except within
//! [`TILE_BLEND`] of the border, where it falls smoothly to 0. Every copy's seam lies where
//! its weight is 0, so the result tiles without a seam; inside the blend bands the pattern is
//! an average of two places on the sphere (lower contrast), and the central
//! `(1 − 2·TILE_BLEND)²` of the texture is the unwrapped texture itself. A tiled texel is
//! valid only if every copy it blends is.
//!
//! All angles in radians unless named `_deg`; the capture geometry is in the result's
//! units (mm for a pinhole rig, pixels for an orthographic set).

// Index loops over materials and channels read clearer than zipped iterators here, and
// comparisons are written `!(x > y)` on purpose so that a NaN fails them.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use std::fmt;
use std::path::{Path, PathBuf};

use spherefit::geometry::{Camera, Sphere};

/// Half-width of the texture patch, in degrees of arc from the view pole along each axis.
pub const HALF_ANGLE_DEG: f64 = 45.0;
/// Default texture side, texels: at the captured sphere's centre a texel covers
/// `π r / (2N)` of arc, about 0.6 of a 1280×960 preset's image pixel at N = 512.
pub const DEFAULT_SIZE: u32 = 512;
/// Width of the cross-fade band of [`Texture::tiled`], as a fraction of the side.
pub const TILE_BLEND: f64 = 0.125;
/// Largest texture side accepted.
pub const MAX_SIZE: u32 = 8192;
/// The parameterisation's name in the EXR header.
pub const PARAMETERISATION: &str = "equi-angular cube face about the view pole";

/// Why a texture could not be made, read or written.
#[derive(Debug)]
#[non_exhaustive]
pub enum TextureError {
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        /// What happened.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A file's content is not what it must be (names the file and what is wrong).
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, e.g. "no channel m0".
        what: String,
    },
    /// A parameter is out of range.
    Parameter(String),
}

impl fmt::Display for TextureError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            TextureError::Io { path, source } => write!(f, "{}: {source}", path.display()),
            TextureError::Invalid { path, what } => write!(f, "{}: {what}", path.display()),
            TextureError::Parameter(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for TextureError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            TextureError::Io { source, .. } => Some(source.as_ref()),
            _ => None,
        }
    }
}

fn invalid(path: &Path, what: impl Into<String>) -> TextureError {
    TextureError::Invalid {
        path: path.to_path_buf(),
        what: what.into(),
    }
}

/// The capture camera and the captured sphere (a result's `scene.json`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CaptureGeometry {
    /// The capture camera.
    pub camera: Camera,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// The captured sphere (camera frame).
    pub sphere: Sphere,
}

impl CaptureGeometry {
    /// The unit vector from the sphere's centre toward the camera.
    pub fn pole(&self) -> [f64; 3] {
        match self.camera {
            Camera::Orthographic => [0.0, 0.0, 1.0],
            Camera::Pinhole(_) => unit(scale(self.sphere.center, -1.0)),
        }
    }
}

/// The texture's parameterisation (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CubeFace {
    pole: [f64; 3],
    e1: [f64; 3],
    e2: [f64; 3],
    half_angle: f64,
}

impl CubeFace {
    /// The face about `pole` (unit), its `e1` the x axis made orthogonal to the pole.
    pub fn about(pole: [f64; 3]) -> CubeFace {
        let p = unit(pole);
        let x = [1.0, 0.0, 0.0];
        let e1 = unit(sub(x, scale(p, dot(x, p))));
        let e2 = cross(p, e1);
        CubeFace {
            pole: p,
            e1,
            e2,
            half_angle: HALF_ANGLE_DEG.to_radians(),
        }
    }

    /// The face of a capture (about its view pole).
    pub fn of(geometry: &CaptureGeometry) -> CubeFace {
        CubeFace::about(geometry.pole())
    }

    /// The six faces of the cube this face belongs to, this one first, each with its own
    /// (right, up) axes such that right × up points outward.
    pub fn cube(&self) -> [CubeFace; 6] {
        let (p, e1, e2) = (self.pole, self.e1, self.e2);
        let m = |v: [f64; 3]| scale(v, -1.0);
        let f = |pole, e1, e2| CubeFace {
            pole,
            e1,
            e2,
            half_angle: self.half_angle,
        };
        [
            *self,
            f(m(p), m(e1), e2),
            f(e1, m(p), e2),
            f(m(e1), p, e2),
            f(e2, e1, m(p)),
            f(m(e2), e1, p),
        ]
    }

    /// The pole and the in-face axes `(p, e1, e2)`.
    pub fn frame(&self) -> [[f64; 3]; 3] {
        [self.pole, self.e1, self.e2]
    }

    /// The unit surface direction (from the sphere's centre) of texture point `(u, v)`.
    /// Defined for any `(u, v)` with `|2u − 1|, |2v − 1| < 1 / (A / 90°)`; the face is [0, 1]².
    pub fn direction(&self, u: f64, v: f64) -> [f64; 3] {
        let ta = ((2.0 * u - 1.0) * self.half_angle).tan();
        let tb = ((2.0 * v - 1.0) * self.half_angle).tan();
        unit(add(add(scale(self.e1, ta), scale(self.e2, tb)), self.pole))
    }

    /// The texture point of unit direction `d`, or `None` if `d` is not in front of the
    /// pole's plane. The result lies in [0, 1]² exactly when `d` is on the face.
    pub fn uv(&self, d: [f64; 3]) -> Option<[f64; 2]> {
        let z = dot(d, self.pole);
        if !(z > 0.0) {
            return None;
        }
        let a = dot(d, self.e1).atan2(z);
        let b = dot(d, self.e2).atan2(z);
        Some([
            0.5 + a / (2.0 * self.half_angle),
            0.5 + b / (2.0 * self.half_angle),
        ])
    }
}

/// A result's `weights.exr`: K weights per image pixel and whether the pixel was fitted.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightMap {
    width: u32,
    height: u32,
    materials: usize,
    /// `materials` values per pixel, row-major.
    weights: Vec<f32>,
    valid: Vec<bool>,
}

impl WeightMap {
    /// A map from its parts (weights pixel-major, `materials` per pixel).
    pub fn new(
        width: u32,
        height: u32,
        materials: usize,
        weights: Vec<f32>,
        valid: Vec<bool>,
    ) -> Result<WeightMap, TextureError> {
        let n = width as usize * height as usize;
        if n == 0 || materials == 0 || weights.len() != n * materials || valid.len() != n {
            return Err(TextureError::Parameter(format!(
                "a {width}x{height} weight map with {materials} materials needs {} weights and {n} flags (got {} and {})",
                n * materials,
                weights.len(),
                valid.len()
            )));
        }
        Ok(WeightMap {
            width,
            height,
            materials,
            weights,
            valid,
        })
    }

    /// Reads `weights.exr` (channels `m0..m{K−1}` and `valid`).
    pub fn read(path: &Path) -> Result<WeightMap, TextureError> {
        let (w, h, channels) = read_channels(path)?;
        let (materials, planes, valid) = split_weight_channels(path, channels)?;
        let n = w as usize * h as usize;
        let mut weights = vec![0.0f32; n * materials];
        for (m, plane) in planes.iter().enumerate() {
            for (i, &x) in plane.iter().enumerate() {
                weights[i * materials + m] = x;
            }
        }
        WeightMap::new(w, h, materials, weights, valid)
    }

    /// Number of materials.
    pub fn materials(&self) -> usize {
        self.materials
    }

    /// Image size.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The weights of pixel `(x, y)` if it is valid.
    pub fn at(&self, x: u32, y: u32) -> Option<&[f32]> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let i = y as usize * self.width as usize + x as usize;
        let k = self.materials;
        self.valid[i].then(|| &self.weights[i * k..(i + 1) * k])
    }

    /// Bilinear interpolation at image point `(px, py)` (pixel centres at `i + ½`) into
    /// `out`; `false` (and `out` untouched) unless all four pixels read are valid.
    pub fn bilinear(&self, px: f64, py: f64, out: &mut [f64]) -> bool {
        let (x, y) = (px - 0.5, py - 0.5);
        if !(x >= 0.0 && y >= 0.0) {
            return false;
        }
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (x0, y0) = (x0 as u32, y0 as u32);
        let (Some(a), Some(b), Some(c), Some(d)) = (
            self.at(x0, y0),
            self.at(x0 + 1, y0),
            self.at(x0, y0 + 1),
            self.at(x0 + 1, y0 + 1),
        ) else {
            return false;
        };
        for m in 0..self.materials {
            let top = a[m] as f64 * (1.0 - fx) + b[m] as f64 * fx;
            let bottom = c[m] as f64 * (1.0 - fx) + d[m] as f64 * fx;
            out[m] = top * (1.0 - fy) + bottom * fy;
        }
        true
    }
}

/// How much of the capture a texture keeps (printed by `spherefit texture`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coverage {
    /// Texels with an observation.
    pub valid_texels: usize,
    /// All texels.
    pub texels: usize,
    /// Valid pixels of the weight map.
    pub valid_pixels: usize,
    /// Of those, the ones whose surface point lies on the face.
    pub pixels_on_face: usize,
    /// Fraction of the valid pixels' surface area (on the sphere) that lies on the face.
    pub area_fraction: f64,
}

/// A square weight texture (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct Texture {
    size: u32,
    materials: usize,
    /// `materials` values per texel, row-major, row 0 at v = 1.
    weights: Vec<f32>,
    valid: Vec<bool>,
    tile: bool,
}

impl Texture {
    /// Resamples a result's weight map into the face's texture, `size`×`size` texels.
    pub fn unwrap(
        map: &WeightMap,
        geometry: &CaptureGeometry,
        size: u32,
    ) -> Result<(Texture, Coverage), TextureError> {
        if !(2..=MAX_SIZE).contains(&size) || size % 2 != 0 {
            return Err(TextureError::Parameter(format!(
                "--size {size}: the texture side must be even and between 2 and {MAX_SIZE}"
            )));
        }
        if map.size() != (geometry.width, geometry.height) {
            return Err(TextureError::Parameter(format!(
                "the weight map is {}x{} but the capture is {}x{}",
                map.width, map.height, geometry.width, geometry.height
            )));
        }
        let face = CubeFace::of(geometry);
        let k = map.materials;
        let n = size as usize;
        let mut weights = vec![0.0f32; n * n * k];
        let mut valid = vec![false; n * n];
        let mut w = vec![0.0f64; k];
        let s = &geometry.sphere;
        for j in 0..n {
            for i in 0..n {
                let (u, v) = texel_uv(i, j, n);
                let d = face.direction(u, v);
                let x = add(s.center, scale(d, s.radius));
                if !(dot(d, geometry.camera.view(x)) > 0.0) {
                    continue;
                }
                let Some([px, py]) = geometry.camera.project(x) else {
                    continue;
                };
                if map.bilinear(px, py, &mut w) {
                    let t = j * n + i;
                    valid[t] = true;
                    for m in 0..k {
                        weights[t * k + m] = w[m] as f32;
                    }
                }
            }
        }
        let valid_texels = valid.iter().filter(|&&b| b).count();
        let tex = Texture {
            size,
            materials: k,
            weights,
            valid,
            tile: false,
        };
        let coverage = coverage_of(map, geometry, &face, valid_texels, n * n);
        Ok((tex, coverage))
    }

    /// The seamlessly tiling version of this texture (module docs).
    pub fn tiled(&self) -> Texture {
        let n = self.size as usize;
        let k = self.materials;
        let half = n / 2;
        let wt: Vec<f64> = (0..n)
            .map(|i| tile_weight((i as f64 + 0.5) / n as f64))
            .collect();
        let mut weights = vec![0.0f32; n * n * k];
        let mut valid = vec![false; n * n];
        for j in 0..n {
            for i in 0..n {
                let mut ok = true;
                let mut acc = vec![0.0f64; k];
                for (dj, fj) in [(0, wt[j]), (half, 1.0 - wt[j])] {
                    for (di, fi) in [(0, wt[i]), (half, 1.0 - wt[i])] {
                        let f = fi * fj;
                        if f == 0.0 {
                            continue;
                        }
                        let t = ((j + dj) % n) * n + (i + di) % n;
                        ok &= self.valid[t];
                        for m in 0..k {
                            acc[m] += f * self.weights[t * k + m] as f64;
                        }
                    }
                }
                let t = j * n + i;
                if ok {
                    valid[t] = true;
                    for m in 0..k {
                        weights[t * k + m] = acc[m] as f32;
                    }
                }
            }
        }
        Texture {
            size: self.size,
            materials: k,
            weights,
            valid,
            tile: true,
        }
    }

    /// Texture side, texels.
    pub fn size(&self) -> u32 {
        self.size
    }

    /// Number of materials (channels `m0..`).
    pub fn materials(&self) -> usize {
        self.materials
    }

    /// Whether the texture tiles (lookups wrap) or not (lookups clamp to the edge).
    pub fn is_tiled(&self) -> bool {
        self.tile
    }

    /// The weights of texel `(i, j)` (row 0 at the top) if it is valid.
    pub fn texel(&self, i: u32, j: u32) -> Option<&[f32]> {
        let n = self.size as usize;
        let t = j as usize * n + i as usize;
        let k = self.materials;
        (i < self.size && j < self.size && self.valid[t]).then(|| &self.weights[t * k..(t + 1) * k])
    }

    /// Fraction of valid texels.
    pub fn valid_fraction(&self) -> f64 {
        self.valid.iter().filter(|&&b| b).count() as f64 / self.valid.len() as f64
    }

    /// Bilinear lookup at `uv` into `out` (wrapping if tiled, else clamped to the edge;
    /// [`bilinear_taps`]); `false` if any of the four texels with a non-zero share is
    /// unobserved or `uv` is not finite.
    pub fn sample(&self, uv: [f64; 2], out: &mut [f64]) -> bool {
        let Some(taps) = bilinear_taps(uv, self.size, self.tile) else {
            return false;
        };
        let k = self.materials;
        out[..k].iter_mut().for_each(|o| *o = 0.0);
        for (t, f) in taps {
            if f == 0.0 {
                continue;
            }
            if !self.valid[t] {
                return false;
            }
            for m in 0..k {
                out[m] += f * self.weights[t * k + m] as f64;
            }
        }
        true
    }

    /// A texture from its parts: `materials` weights per texel (row-major, row 0 at v = 1)
    /// and the texels' validity; the weights of invalid texels are set to 0. The side must be
    /// even (as [`Texture::tiled`] needs) and every valid weight finite.
    pub fn from_texels(
        size: u32,
        materials: usize,
        mut weights: Vec<f32>,
        valid: Vec<bool>,
        tile: bool,
    ) -> Result<Texture, TextureError> {
        let n = size as usize * size as usize;
        if !(2..=MAX_SIZE).contains(&size) || size % 2 != 0 {
            return Err(TextureError::Parameter(format!(
                "a texture side must be even and between 2 and {MAX_SIZE}, not {size}"
            )));
        }
        if !(1..=spherefit::fit::MAX_MATERIALS).contains(&materials)
            || weights.len() != n * materials
            || valid.len() != n
        {
            return Err(TextureError::Parameter(format!(
                "a {size}x{size} texture with {materials} materials needs {} weights and {n} flags (got {} and {})",
                n * materials,
                weights.len(),
                valid.len()
            )));
        }
        for (t, ok) in valid.iter().enumerate() {
            let w = &mut weights[t * materials..(t + 1) * materials];
            if !ok {
                w.iter_mut().for_each(|x| *x = 0.0);
            } else if let Some(m) = w.iter().position(|x| !x.is_finite()) {
                return Err(TextureError::Parameter(format!(
                    "texel {t}: weight m{m} is NaN or infinite"
                )));
            }
        }
        Ok(Texture {
            size,
            materials,
            weights,
            valid,
            tile,
        })
    }

    /// The same texture at `size`² texels: each new texel is [`Texture::sample`] at its
    /// centre (so at the same size it is the texture itself), unobserved where the lookup
    /// touches an unobserved texel; tiling is kept.
    pub fn resampled(&self, size: u32) -> Result<Texture, TextureError> {
        let n = size as usize;
        let k = self.materials;
        let mut weights = vec![0.0f32; n * n * k];
        let mut valid = vec![false; n * n];
        let mut w = [0.0f64; spherefit::fit::MAX_MATERIALS];
        for j in 0..n {
            for i in 0..n {
                let (u, v) = texel_uv(i, j, n);
                let t = j * n + i;
                if self.sample([u, v], &mut w) {
                    valid[t] = true;
                    for m in 0..k {
                        weights[t * k + m] = w[m] as f32;
                    }
                }
            }
        }
        Texture::from_texels(size, k, weights, valid, self.tile)
    }

    /// Writes the texture as EXR (module docs) atomically.
    pub fn write_exr(&self, path: &Path) -> Result<(), TextureError> {
        use exr::prelude::*;
        let n = self.size as usize;
        let k = self.materials;
        let mut list: SmallVec<[AnyChannel<FlatSamples>; 4]> = SmallVec::new();
        for m in 0..k {
            let plane: Vec<f32> = (0..n * n).map(|t| self.weights[t * k + m]).collect();
            list.push(AnyChannel::new(
                format!("m{m}").as_str(),
                FlatSamples::F32(plane),
            ));
        }
        let valid: Vec<f32> = self
            .valid
            .iter()
            .map(|&b| if b { 1.0 } else { 0.0 })
            .collect();
        list.push(AnyChannel::new("valid", FlatSamples::F32(valid)));
        let mut attrs = LayerAttributes::default();
        attrs.other.insert(
            Text::from("spherefit:parameterisation"),
            AttributeValue::Text(Text::from(PARAMETERISATION)),
        );
        attrs.other.insert(
            Text::from("spherefit:half_angle_deg"),
            AttributeValue::F32(HALF_ANGLE_DEG as f32),
        );
        attrs.other.insert(
            Text::from("spherefit:tile"),
            AttributeValue::I32(self.tile as i32),
        );
        let layer = Layer::new(
            (n, n),
            attrs,
            Encoding::FAST_LOSSLESS,
            AnyChannels::sort(list),
        );
        let image = Image::from_layer(layer);
        spherefit_board::storage::imageio::write_atomically(path, |w| {
            Ok(image.write().non_parallel().to_buffered(w)?)
        })
        .map_err(|e| TextureError::Io {
            path: path.to_path_buf(),
            source: e.to_string().into(),
        })
    }

    /// Reads a texture written by [`Texture::write_exr`]. A file without the
    /// `spherefit:tile` attribute is read as not tiled.
    pub fn read_exr(path: &Path) -> Result<Texture, TextureError> {
        use exr::prelude::*;
        let meta = MetaData::read_from_file(path, false).map_err(|e| TextureError::Io {
            path: path.to_path_buf(),
            source: e.to_string().into(),
        })?;
        let header = meta
            .headers
            .first()
            .ok_or_else(|| invalid(path, "no image layer"))?;
        if let Some(AttributeValue::Text(t)) = header
            .own_attributes
            .other
            .get(&Text::from("spherefit:parameterisation"))
        {
            if t != &Text::from(PARAMETERISATION) {
                return Err(invalid(
                    path,
                    format!(
                        "texture parameterisation '{t}', this spherefit reads '{PARAMETERISATION}'"
                    ),
                ));
            }
        }
        let tile = matches!(
            header
                .own_attributes
                .other
                .get(&Text::from("spherefit:tile")),
            Some(AttributeValue::I32(1))
        );
        let (w, h, channels) = read_channels(path)?;
        if w != h || w % 2 != 0 {
            return Err(invalid(
                path,
                format!("a texture must be square with an even side; this one is {w}x{h}"),
            ));
        }
        let (k, planes, valid) = split_weight_channels(path, channels)?;
        let n = w as usize;
        let mut weights = vec![0.0f32; n * n * k];
        for (m, plane) in planes.iter().enumerate() {
            for (t, &x) in plane.iter().enumerate() {
                if !x.is_finite() {
                    return Err(invalid(
                        path,
                        format!("channel m{m} has a NaN or infinite value at texel {t}"),
                    ));
                }
                weights[t * k + m] = x;
            }
        }
        Ok(Texture {
            size: w,
            materials: k,
            weights,
            valid,
            tile,
        })
    }

    /// Writes an 8-bit RGB preview coloured like a result's `weights.png` (R = γ0, G = γ1,
    /// B = 1 − γ0 − γ1, each clamped), unobserved texels magenta (a colour no weight gives).
    pub fn write_preview_png(&self, path: &Path) -> Result<(), TextureError> {
        let n = self.size as usize;
        let k = self.materials;
        let mut data = Vec::with_capacity(n * n * 3);
        for t in 0..n * n {
            if !self.valid[t] {
                data.extend_from_slice(&[255, 0, 255]);
                continue;
            }
            let w = &self.weights[t * k..(t + 1) * k];
            let g0 = (w[0] as f64).clamp(0.0, 1.0);
            let g1 = if k > 1 {
                (w[1] as f64).clamp(0.0, 1.0)
            } else {
                0.0
            };
            for x in [g0, g1, (1.0 - g0 - g1).max(0.0)] {
                data.push((x * 255.0).round() as u16);
            }
        }
        let img = spherefit_board::storage::imageio::LdrImage {
            width: self.size,
            height: self.size,
            channels: 3,
            bit_depth: 8,
            data,
        };
        spherefit_board::storage::imageio::write_png(path, &img).map_err(|e| TextureError::Io {
            path: path.to_path_buf(),
            source: e.to_string().into(),
        })
    }
}

/// A unit sphere whose six cube faces are each a `(n + 1)²`-vertex grid with the
/// parameterisation's UVs: on the first face (`face` itself) a point's UV is exactly its
/// texture coordinate, so a render of this mesh placed on the captured sphere shows the
/// texture where it came from; the other five faces repeat the texture. Vertices at face
/// edges are duplicated (each face has its own UVs); normals are the exact sphere normals.
pub fn cube_sphere_mesh(face: &CubeFace, n: u32) -> crate::render::mesh::Mesh {
    let n = n.max(1) as usize;
    let (mut positions, mut uvs, mut triangles) = (Vec::new(), Vec::new(), Vec::new());
    for f in face.cube() {
        let base = positions.len() as u32;
        for j in 0..=n {
            for i in 0..=n {
                let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                positions.push(f.direction(u, v));
                uvs.push([u, v]);
            }
        }
        let row = n as u32 + 1;
        for j in 0..n as u32 {
            for i in 0..n as u32 {
                let a = base + j * row + i;
                let (b, c, d) = (a + 1, a + row, a + row + 1);
                // Counter-clockwise seen from outside (right × up is outward).
                triangles.push([a, b, d]);
                triangles.push([a, d, c]);
            }
        }
    }
    let normals = positions.clone();
    crate::render::mesh::Mesh::new(positions, Some(normals), uvs, triangles)
        .expect("the cube sphere is finite and indexed in range")
}

/// The four texels (index `row · size + column`) and shares of a bilinear lookup at `uv` on
/// a `size`² texture stored as [`Texture`] is (row 0 at v = 1): texel space `x = u·N − ½`,
/// `y = (1 − v)·N − ½`, the four texels around `(x, y)` with the shares
/// `(1 − fx)(1 − fy), fx(1 − fy), (1 − fx)fy, fx·fy`, indices wrapped (`tile`) or clamped
/// to the edge. This is also how Mitsuba's `bitmap` (wrap modes `repeat`, `clamp`) and a
/// glTF or MaterialX linear sampler read a texture, which the exports rely on. `None` for
/// a non-finite `uv`.
pub fn bilinear_taps(uv: [f64; 2], size: u32, tile: bool) -> Option<[(usize, f64); 4]> {
    if !(uv[0].is_finite() && uv[1].is_finite()) {
        return None;
    }
    let n = size as i64;
    let x = uv[0] * n as f64 - 0.5;
    let y = (1.0 - uv[1]) * n as f64 - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let index = |c: i64| -> usize {
        if tile {
            c.rem_euclid(n) as usize
        } else {
            c.clamp(0, n - 1) as usize
        }
    };
    let at = |dx: i64, dy: i64| index(y0 + dy) * n as usize + index(x0 + dx);
    Some([
        (at(0, 0), (1.0 - fx) * (1.0 - fy)),
        (at(1, 0), fx * (1.0 - fy)),
        (at(0, 1), (1.0 - fx) * fy),
        (at(1, 1), fx * fy),
    ])
}

/// The unshifted copy's weight at `s ∈ [0, 1]` (module docs, tiling).
fn tile_weight(s: f64) -> f64 {
    let d = s.min(1.0 - s);
    if d >= TILE_BLEND {
        1.0
    } else {
        let x = (d / TILE_BLEND).clamp(0.0, 1.0);
        x * x * (3.0 - 2.0 * x)
    }
}

/// `(u, v)` of texel `(i, j)`'s centre.
pub fn texel_uv(i: usize, j: usize, n: usize) -> (f64, f64) {
    (
        (i as f64 + 0.5) / n as f64,
        1.0 - (j as f64 + 0.5) / n as f64,
    )
}

fn coverage_of(
    map: &WeightMap,
    g: &CaptureGeometry,
    face: &CubeFace,
    valid_texels: usize,
    texels: usize,
) -> Coverage {
    let s = &g.sphere;
    let (mut valid_pixels, mut on_face) = (0usize, 0usize);
    let (mut area_all, mut area_face) = (0.0f64, 0.0f64);
    for y in 0..map.height {
        for x in 0..map.width {
            if map.at(x, y).is_none() {
                continue;
            }
            let Some(hit) =
                spherefit::geometry::surface(&g.camera, s, x as f64 + 0.5, y as f64 + 0.5)
            else {
                continue;
            };
            valid_pixels += 1;
            // The pixel's footprint on the sphere: its solid angle seen from the camera
            // (∝ cos³ of the angle to the optical axis / f², times distance²) over the
            // cosine between the normal and the view; orthographic pixels are unit squares.
            let cos_v = dot(hit.normal, hit.view).max(1e-6);
            let area = match g.camera {
                Camera::Orthographic => 1.0 / cos_v,
                Camera::Pinhole(k) => {
                    let r2 = dot(hit.point, hit.point);
                    let cos_axis = (-hit.point[2] / r2.sqrt()).max(1e-6);
                    r2 * cos_axis.powi(3) / (k.fx * k.fy * cos_v)
                }
            };
            area_all += area;
            if let Some([u, v]) = face.uv(hit.normal) {
                if (0.0..=1.0).contains(&u) && (0.0..=1.0).contains(&v) {
                    on_face += 1;
                    area_face += area;
                }
            }
        }
    }
    Coverage {
        valid_texels,
        texels,
        valid_pixels,
        pixels_on_face: on_face,
        area_fraction: if area_all > 0.0 {
            area_face / area_all
        } else {
            0.0
        },
    }
}

type Planes = (u32, u32, Vec<(String, Vec<f32>)>);

fn read_channels(path: &Path) -> Result<Planes, TextureError> {
    let meta = std::fs::metadata(path).map_err(|e| TextureError::Io {
        path: path.to_path_buf(),
        source: Box::new(e),
    })?;
    if !meta.is_file() {
        return Err(invalid(path, "not a regular file"));
    }
    spherefit_board::storage::imageio::read_exr_channels(path).map_err(|e| TextureError::Io {
        path: path.to_path_buf(),
        source: e.to_string().into(),
    })
}

/// The material count, the planes `m0..m{K−1}` and the `valid` flags.
type WeightPlanes = (usize, Vec<Vec<f32>>, Vec<bool>);

/// `m0..m{K−1}` planes in order and the `valid` flags; names the missing channel.
fn split_weight_channels(
    path: &Path,
    channels: Vec<(String, Vec<f32>)>,
) -> Result<WeightPlanes, TextureError> {
    let mut planes: Vec<Option<Vec<f32>>> = Vec::new();
    let mut valid = None;
    for (name, data) in channels {
        if name == "valid" {
            valid = Some(data.iter().map(|&x| x > 0.5).collect::<Vec<bool>>());
        } else if let Some(m) = name.strip_prefix('m').and_then(|s| s.parse::<usize>().ok()) {
            if m >= spherefit::fit::MAX_MATERIALS {
                return Err(invalid(
                    path,
                    format!("channel {name}: more materials than spherefit supports"),
                ));
            }
            if planes.len() <= m {
                planes.resize(m + 1, None);
            }
            planes[m] = Some(data);
        }
    }
    let valid = valid.ok_or_else(|| invalid(path, "no channel `valid`"))?;
    if planes.is_empty() {
        return Err(invalid(path, "no weight channel m0"));
    }
    let planes = planes
        .into_iter()
        .enumerate()
        .map(|(m, p)| {
            p.ok_or_else(|| {
                invalid(
                    path,
                    format!("no channel m{m} (channels m0..m{} must all be there)", m),
                )
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((planes.len(), planes, valid))
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn add(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
fn unit(a: [f64; 3]) -> [f64; 3] {
    scale(a, 1.0 / dot(a, a).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use spherefit::rng::XorShift64;

    /// Round trips of the parameterisation are exact to a few ulps of the trigonometry.
    const TOL_UV: f64 = 1e-12;

    fn ortho_capture(w: u32, h: u32, r: f64) -> CaptureGeometry {
        CaptureGeometry {
            camera: Camera::Orthographic,
            width: w,
            height: h,
            sphere: Sphere {
                center: [w as f64 / 2.0, -(h as f64) / 2.0, 0.0],
                radius: r,
            },
        }
    }

    /// A weight map whose weights are smooth functions of the surface normal, valid on the
    /// sphere (except where `hole` says), with `f` the per-material value at a normal.
    fn map_of(
        g: &CaptureGeometry,
        f: &dyn Fn([f64; 3]) -> [f64; 2],
        hole: &dyn Fn([f64; 3]) -> bool,
    ) -> WeightMap {
        let (w, h) = (g.width, g.height);
        let mut weights = vec![0.0f32; (w * h * 2) as usize];
        let mut valid = vec![false; (w * h) as usize];
        for y in 0..h {
            for x in 0..w {
                if let Some(hit) = spherefit::geometry::surface(
                    &g.camera,
                    &g.sphere,
                    x as f64 + 0.5,
                    y as f64 + 0.5,
                ) {
                    if hole(hit.normal) {
                        continue;
                    }
                    let i = (y * w + x) as usize;
                    let v = f(hit.normal);
                    weights[2 * i] = v[0] as f32;
                    weights[2 * i + 1] = v[1] as f32;
                    valid[i] = true;
                }
            }
        }
        WeightMap::new(w, h, 2, weights, valid).unwrap()
    }

    #[test]
    fn the_face_maps_uv_to_directions_and_back() {
        let face = CubeFace::about([0.1, -0.2, 0.97]);
        let [p, e1, e2] = face.frame();
        assert!(
            (dot(p, e1)).abs() < TOL_UV
                && (dot(p, e2)).abs() < TOL_UV
                && (dot(e1, e2)).abs() < TOL_UV
        );
        assert!(dot(cross(e1, e2), p) > 0.999_999);
        let mut rng = XorShift64::new(7);
        for _ in 0..10_000 {
            let (u, v) = (rng.next_f64(), rng.next_f64());
            let d = face.direction(u, v);
            let [u2, v2] = face.uv(d).unwrap();
            assert!(
                (u - u2).abs() < TOL_UV && (v - v2).abs() < TOL_UV,
                "{u} {v} -> {u2} {v2}"
            );
        }
        // The centre is the pole; the corners are arctan(√2) = 54.7356° from it.
        assert!(dot(face.direction(0.5, 0.5), p) > 1.0 - TOL_UV);
        let corner = dot(face.direction(1.0, 1.0), p).acos().to_degrees();
        assert!(
            (corner - 2f64.sqrt().atan().to_degrees()).abs() < 1e-9,
            "{corner}"
        );
        // Directions behind the pole's plane have no texture point.
        assert!(face.uv(scale(p, -1.0)).is_none());
    }

    #[test]
    fn texel_areas_on_the_sphere_vary_by_at_most_root_two() {
        // The module doc's claim: equal-angle sampling keeps the texel area ratio ≤ √2.
        let face = CubeFace::about([0.0, 0.0, 1.0]);
        let n = 64;
        let (mut lo, mut hi) = (f64::MAX, 0.0f64);
        for j in 0..n {
            for i in 0..n {
                let (u0, v0) = (i as f64 / n as f64, j as f64 / n as f64);
                let h = 1.0 / n as f64;
                let a = face.direction(u0, v0);
                let b = face.direction(u0 + h, v0);
                let c = face.direction(u0, v0 + h);
                let d = face.direction(u0 + h, v0 + h);
                let area =
                    0.5 * (norm(cross(sub(b, a), sub(c, a))) + norm(cross(sub(b, d), sub(c, d))));
                lo = lo.min(area);
                hi = hi.max(area);
            }
        }
        let ratio = hi / lo;
        assert!(
            ratio < 2f64.sqrt() * 1.01 && ratio > 1.3,
            "texel area ratio {ratio}"
        );
    }

    fn norm(a: [f64; 3]) -> f64 {
        dot(a, a).sqrt()
    }

    /// Bilinear resampling of a field linear in the normal, at ~1 texel per pixel: the error
    /// is the curvature of the normal over a pixel, (1/r)² · ½ px² ≈ 1e-5 at r = 150 px,
    /// plus f32 storage.
    const TOL_RESAMPLE: f64 = 1e-4;

    #[test]
    fn unwrap_resamples_the_weights_of_each_surface_point() {
        let g = ortho_capture(400, 360, 150.0);
        let f = |n: [f64; 3]| [0.5 + 0.5 * n[0], 0.25 + 0.5 * n[1]];
        let map = map_of(&g, &f, &|_| false);
        let (tex, cov) = Texture::unwrap(&map, &g, 128).unwrap();
        assert_eq!(cov.texels, 128 * 128);
        assert_eq!(
            cov.valid_texels, cov.texels,
            "the face is inside the fitted disc"
        );
        let face = CubeFace::of(&g);
        let mut worst = 0.0f64;
        for j in 0..128 {
            for i in 0..128 {
                let (u, v) = texel_uv(i, j, 128);
                let want = f(face.direction(u, v));
                let got = tex.texel(i as u32, j as u32).unwrap();
                for m in 0..2 {
                    worst = worst.max((got[m] as f64 - want[m]).abs());
                }
            }
        }
        assert!(worst < TOL_RESAMPLE, "worst weight error {worst}");
        // Orthographically the face's image is {|x| ≤ z, |y| ≤ z} on the unit disc: eight
        // slices of the ellipses 2x² + y² ≤ 1 of angle atan(1/√2), a fraction
        // 4·atan(1/√2)/(√2·π) = 0.5541 of the disc (here to within the pixel grid).
        let want = 4.0 * (0.5f64.sqrt()).atan() / (2f64.sqrt() * std::f64::consts::PI);
        let kept = cov.pixels_on_face as f64 / cov.valid_pixels as f64;
        assert!((kept - want).abs() < 0.005, "{kept} vs {want}");
        // By area on the sphere the face is 1/6 of the sphere, 1/3 of the visible half.
        assert!(
            (cov.area_fraction - 1.0 / 3.0).abs() < 0.01,
            "{}",
            cov.area_fraction
        );
    }

    #[test]
    fn unobserved_pixels_give_unobserved_texels_never_invented_ones() {
        let g = ortho_capture(400, 360, 150.0);
        // The left half of the sphere (n_x < 0) was never fitted.
        let map = map_of(&g, &|n| [n[0].abs(), 0.5], &|n| n[0] < 0.0);
        let (tex, cov) = Texture::unwrap(&map, &g, 64).unwrap();
        let face = CubeFace::of(&g);
        for j in 0..64 {
            for i in 0..64 {
                let (u, v) = texel_uv(i, j, 64);
                let d = face.direction(u, v);
                let t = tex.texel(i as u32, j as u32);
                // One image pixel (1/150 of the radius) around the hole's edge may go either way.
                if d[0] < -0.01 {
                    assert!(t.is_none(), "texel {i},{j} (n_x {}) was invented", d[0]);
                } else if d[0] > 0.01 {
                    assert!(t.is_some(), "texel {i},{j} (n_x {}) lost", d[0]);
                }
            }
        }
        assert!(
            cov.valid_texels < cov.texels / 2 + 64 && cov.valid_texels > cov.texels / 2 - 64 * 3
        );
        let mut out = [0.0; 2];
        assert!(
            !tex.sample([0.1, 0.5], &mut out),
            "a lookup in the hole reports it"
        );
        assert!(tex.sample([0.9, 0.5], &mut out));
    }

    #[test]
    fn tiling_is_seamless_and_keeps_the_centre() {
        let g = ortho_capture(400, 360, 150.0);
        // Stripes: a pattern with sharp structure, the hard case for a seam.
        let f = |n: [f64; 3]| {
            let s = (12.0 * n[0] + 5.0 * n[1]).sin();
            [0.5 + 0.5 * s, 0.5 - 0.5 * s]
        };
        let map = map_of(&g, &f, &|_| false);
        let (tex, _) = Texture::unwrap(&map, &g, 128).unwrap();
        let tiled = tex.tiled();
        assert!(tiled.is_tiled());
        let n = 128u32;
        let px = |t: &Texture, i: u32, j: u32| t.texel(i % n, j % n).unwrap()[0] as f64;
        // Largest step between neighbours anywhere inside, and across the wrap.
        let (mut inside, mut across) = (0.0f64, 0.0f64);
        for j in 0..n {
            for i in 0..n - 1 {
                inside = inside.max((px(&tiled, i + 1, j) - px(&tiled, i, j)).abs());
                inside = inside.max((px(&tiled, j, i + 1) - px(&tiled, j, i)).abs());
            }
            across = across.max((px(&tiled, 0, j) - px(&tiled, n - 1, j)).abs());
            across = across.max((px(&tiled, j, 0) - px(&tiled, j, n - 1)).abs());
        }
        // Untiled, the edges do not match: the wrap is a seam much larger than a step.
        let mut seam = 0.0f64;
        for j in 0..n {
            seam = seam.max((px(&tex, 0, j) - px(&tex, n - 1, j)).abs());
        }
        assert!(
            seam > 4.0 * inside,
            "the test pattern must have a seam to remove ({seam} vs {inside})"
        );
        assert!(
            across <= inside,
            "wrap step {across} vs interior step {inside}"
        );
        // The centre, outside the blend bands, is the unwrapped texture itself.
        let b = (TILE_BLEND * n as f64).ceil() as u32;
        for j in b..n - b {
            for i in b..n - b {
                assert_eq!(tiled.texel(i, j), tex.texel(i, j));
            }
        }
        // Lookups wrap on a tiled texture and clamp on the other.
        let (mut a, mut c) = ([0.0; 2], [0.0; 2]);
        assert!(tiled.sample([1.25, 0.5], &mut a) && tiled.sample([0.25, 0.5], &mut c));
        assert_eq!(a, c);
        assert!(tex.sample([1.25, 0.5], &mut a) && tex.sample([0.999, 0.5], &mut c));
        assert_eq!(a, c);
    }

    #[test]
    fn resampling_at_the_same_size_is_the_texture_and_halving_averages_blocks() {
        let g = ortho_capture(400, 360, 150.0);
        let map = map_of(&g, &|n| [n[0].abs(), 0.5 + 0.3 * n[1]], &|n| n[0] < -0.5);
        let (tex, _) = Texture::unwrap(&map, &g, 64).unwrap();
        for t in [tex.clone(), tex.tiled()] {
            assert_eq!(t.resampled(t.size()).unwrap(), t);
            let half = t.resampled(32).unwrap();
            assert_eq!(half.is_tiled(), t.is_tiled());
            for j in 0..32u32 {
                for i in 0..32u32 {
                    // The coarse texel's centre is the corner shared by four fine texels.
                    let block: Vec<Option<&[f32]>> = [(0, 0), (1, 0), (0, 1), (1, 1)]
                        .iter()
                        .map(|(di, dj)| t.texel(2 * i + di, 2 * j + dj))
                        .collect();
                    match half.texel(i, j) {
                        Some(w) => {
                            for m in 0..2 {
                                let mean: f64 =
                                    block.iter().map(|b| b.unwrap()[m] as f64).sum::<f64>() / 4.0;
                                assert!((w[m] as f64 - mean).abs() < 1e-6);
                            }
                        }
                        None => assert!(block.iter().any(|b| b.is_none()), "{i},{j} lost"),
                    }
                }
            }
        }
    }

    #[test]
    fn from_texels_checks_its_parts_and_zeroes_unobserved_weights() {
        let t = Texture::from_texels(
            2,
            1,
            vec![0.5, 7.0, 0.25, 1.0],
            vec![true, false, true, true],
            false,
        )
        .unwrap();
        assert_eq!(t.texel(1, 0), None);
        assert_eq!(t.texel(0, 1), Some(&[0.25f32][..]));
        assert!(Texture::from_texels(3, 1, vec![0.0; 9], vec![true; 9], false).is_err());
        assert!(Texture::from_texels(2, 1, vec![0.0; 3], vec![true; 4], false).is_err());
        assert!(Texture::from_texels(2, 1, vec![f32::NAN; 4], vec![true; 4], false).is_err());
        // The taps: texel centres get the whole share; the wrap and the clamp at the edge.
        let taps = bilinear_taps([0.25, 0.75], 2, false).unwrap();
        assert_eq!(taps[0], (0, 1.0));
        let wrap = bilinear_taps([0.0, 0.75], 2, true).unwrap();
        assert_eq!((wrap[0].0, wrap[1].0), (1, 0));
        let clamp = bilinear_taps([0.0, 0.75], 2, false).unwrap();
        assert_eq!((clamp[0].0, clamp[1].0), (0, 0));
        assert!(bilinear_taps([f64::NAN, 0.5], 2, true).is_none());
    }

    #[test]
    fn exr_round_trip_keeps_weights_validity_and_tiling() {
        let g = ortho_capture(200, 180, 70.0);
        let map = map_of(&g, &|n| [n[0].abs(), n[1].abs()], &|n| n[1] > 0.6);
        let (tex, _) = Texture::unwrap(&map, &g, 32).unwrap();
        let dir = tempfile::tempdir().unwrap();
        for t in [tex.clone(), tex.tiled()] {
            let p = dir.path().join("t.exr");
            t.write_exr(&p).unwrap();
            assert_eq!(Texture::read_exr(&p).unwrap(), t);
        }
        // A weights.exr is not a square texture: the reader says so, naming the file.
        let p = dir.path().join("weights.exr");
        spherefit_board::storage::imageio::write_exr_channels(
            &p,
            4,
            2,
            &[("m0", &[0.0; 8]), ("valid", &[1.0; 8])],
        )
        .unwrap();
        let e = Texture::read_exr(&p).unwrap_err().to_string();
        assert!(e.contains("weights.exr") && e.contains("square"), "{e}");
        let p = dir.path().join("nov.exr");
        spherefit_board::storage::imageio::write_exr_channels(&p, 2, 2, &[("m0", &[0.0; 4])])
            .unwrap();
        let e = Texture::read_exr(&p).unwrap_err().to_string();
        assert!(e.contains("valid"), "{e}");
    }

    #[test]
    fn unwrap_refuses_bad_sizes() {
        let g = ortho_capture(40, 40, 15.0);
        let map = map_of(&g, &|_| [1.0, 0.0], &|_| false);
        for s in [0, 1, 3, MAX_SIZE + 2] {
            assert!(Texture::unwrap(&map, &g, s).is_err(), "size {s}");
        }
        let g2 = ortho_capture(41, 40, 15.0);
        assert!(Texture::unwrap(&map, &g2, 8).is_err());
    }

    #[test]
    fn the_cube_sphere_carries_the_texture_coordinates_on_its_first_face() {
        let face = CubeFace::about([0.05, 0.02, 1.0]);
        let mesh = cube_sphere_mesh(&face, 8);
        assert_eq!(mesh.triangles().len(), 6 * 8 * 8 * 2);
        for (p, uv) in mesh.positions().iter().zip(mesh.uvs()).take(81) {
            let [u, v] = face.uv(*p).unwrap();
            assert!((u - uv[0]).abs() < TOL_UV && (v - uv[1]).abs() < TOL_UV);
        }
        for p in mesh.positions() {
            assert!((norm(*p) - 1.0).abs() < TOL_UV);
        }
        // Outward winding everywhere.
        for t in mesh.triangles() {
            let [a, b, c] = t.map(|i| mesh.positions()[i as usize]);
            assert!(dot(cross(sub(b, a), sub(c, a)), a) > 0.0);
        }
    }
}
