//! The recovered material as a renderer sees it: the K Ward BRDFs mixed by weights, through
//! the core's [`spherefit::fit::relight`] (the fit's own imaging model), on the captured
//! sphere ([`captured_sphere`]) or on a mesh hit ([`TextureShader`]); and the images it makes
//! ([`Rendered`], [`write_images`]).
//!
//! Units: radiance in the result's units (gray-card-calibrated: a white Lambertian facing a
//! light of irradiance 1 has radiance 1/π). Images are linear f32; the PNGs beside the EXRs
//! are tone-mapped with one exposure for a whole set (the 99.5th percentile of the set's
//! covered pixel values maps to 1, then `x^(1/2.2)`, as a result's `restored/` PNGs), and
//! pixels with no observed texture are magenta.

use std::path::{Path, PathBuf};

use anyhow::Context;
use spherefit::fit::{relight, LightSource, SurfacePoint, MAX_MATERIALS};
use spherefit::ward::Ward;

use crate::render::trace::{self, Incident, PointLight, Shader, ShadingPoint};
use crate::result::CaptureResult;
use crate::texture::Texture;

/// The materials of a result, ready to shade.
#[derive(Debug, Clone)]
pub struct MaterialMix {
    materials: Vec<Ward>,
}

impl MaterialMix {
    /// The materials in weight-channel order.
    pub fn new(materials: &[Ward]) -> MaterialMix {
        MaterialMix {
            materials: materials.to_vec(),
        }
    }

    /// Radiance toward `point.view` with `weights` under `light` (camera or scene frame,
    /// as long as point and light share it).
    pub fn radiance(&self, weights: &[f64], point: &SurfacePoint, light: &LightSource) -> [f64; 3] {
        relight(&self.materials, weights, point, light)
    }
}

/// A rendered image: linear RGB, the coverage of each pixel by the object, and the share of
/// each pixel whose surface had no observed weights (rendered black, shown magenta).
#[derive(Debug, Clone, PartialEq)]
pub struct Rendered {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Radiance, row-major from the top-left.
    pub rgb: Vec<[f32; 3]>,
    /// Fraction of the pixel covered by the object.
    pub coverage: Vec<f32>,
    /// Fraction of the pixel whose surface has no observation.
    pub unobserved: Vec<f32>,
}

impl Rendered {
    /// From the tracer's image.
    pub fn from_trace(img: trace::Image) -> Rendered {
        Rendered {
            width: img.width,
            height: img.height,
            rgb: img.rgb,
            coverage: img.coverage,
            unobserved: img.unobserved,
        }
    }
}

/// The captured sphere from the capture camera under `lights` (summed), with the result's
/// per-pixel weights: every pixel whose centre ray meets the sphere is covered; pixels
/// without fitted weights are unobserved. The same points, weights (as stored, f32) and
/// lights as the result's `restored/` images, so under the result's own lights this
/// reproduces them.
pub fn captured_sphere(result: &CaptureResult, lights: &[LightSource]) -> Rendered {
    let g = &result.geometry;
    let (w, h) = (g.width, g.height);
    let n = w as usize * h as usize;
    let mix = MaterialMix::new(&result.materials);
    let k = result.materials.len();
    let mut out = Rendered {
        width: w,
        height: h,
        rgb: vec![[0.0; 3]; n],
        coverage: vec![0.0; n],
        unobserved: vec![0.0; n],
    };
    let mut weights = [0.0f64; MAX_MATERIALS];
    for y in 0..h {
        for x in 0..w {
            let Some(hit) =
                spherefit::geometry::surface(&g.camera, &g.sphere, x as f64 + 0.5, y as f64 + 0.5)
            else {
                continue;
            };
            let i = y as usize * w as usize + x as usize;
            out.coverage[i] = 1.0;
            let Some(wt) = result.weights.at(x, y) else {
                out.unobserved[i] = 1.0;
                continue;
            };
            for (o, &v) in weights.iter_mut().zip(wt) {
                *o = v as f64;
            }
            let point = SurfacePoint::from(hit);
            let mut sum = [0.0f64; 3];
            for l in lights {
                let r = mix.radiance(&weights[..k], &point, l);
                for c in 0..3 {
                    sum[c] += r[c];
                }
            }
            out.rgb[i] = sum.map(|v| v as f32);
        }
    }
    out
}

/// Weights from a texture at the hit's UV, the mix shaded under each point light.
pub struct TextureShader<'a> {
    mix: &'a MaterialMix,
    texture: &'a Texture,
    lights: Vec<LightSource>,
}

impl<'a> TextureShader<'a> {
    /// A shader for `texture` (K channels = the mix's K) under `lights` (the slice given to
    /// the tracer, same frame as the mesh).
    pub fn new(mix: &'a MaterialMix, texture: &'a Texture, lights: &[PointLight]) -> Self {
        TextureShader {
            mix,
            texture,
            lights: lights
                .iter()
                .map(|l| LightSource::Point {
                    position: l.position(),
                    intensity: l.intensity(),
                })
                .collect(),
        }
    }
}

impl Shader for TextureShader<'_> {
    type Surface = [f64; MAX_MATERIALS];

    fn surface(&self, p: &ShadingPoint) -> Option<Self::Surface> {
        let mut w = [0.0; MAX_MATERIALS];
        self.texture.sample(p.uv, &mut w).then_some(w)
    }

    fn shade(&self, p: &ShadingPoint, w: &Self::Surface, light: &Incident) -> [f64; 3] {
        let point = SurfacePoint {
            normal: p.normal,
            view: p.view,
            position: p.position,
        };
        self.mix.radiance(
            &w[..self.texture.materials()],
            &point,
            &self.lights[light.light],
        )
    }
}

/// The exposure of a set of images: the 99.5th percentile (nearest rank) of every covered
/// pixel's channel values, or 1 if there are none.
pub fn exposure(images: &[Rendered]) -> f64 {
    let mut v: Vec<f32> = images
        .iter()
        .flat_map(|im| {
            im.rgb
                .iter()
                .zip(&im.coverage)
                .filter(|(_, &c)| c > 0.0)
                .flat_map(|(p, _)| p.iter().copied())
        })
        .filter(|x| x.is_finite() && *x > 0.0)
        .collect();
    if v.is_empty() {
        return 1.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let i = ((v.len() as f64 * 0.995).ceil() as usize).saturating_sub(1);
    v[i] as f64
}

/// 8-bit sRGB-ish pixels of `img` at `exposure` (`(x / exposure)^(1/2.2)`); pixels more than
/// half unobserved are magenta.
pub fn tone_map(img: &Rendered, exposure: f64) -> Vec<u16> {
    let mut data = Vec::with_capacity(img.rgb.len() * 3);
    for (p, &u) in img.rgb.iter().zip(&img.unobserved) {
        if u > 0.5 {
            data.extend_from_slice(&[255, 0, 255]);
            continue;
        }
        for &x in p {
            let t = (x as f64 / exposure).clamp(0.0, 1.0).powf(1.0 / 2.2);
            data.push((t * 255.0).round() as u16);
        }
    }
    data
}

/// Writes one image as `out` (+ `.png`), or several as `out-NN.exr` (+ `.png`), NN from 00,
/// with one exposure for the set; returns the EXR paths.
pub fn write_images(out: &Path, images: &[Rendered]) -> anyhow::Result<Vec<PathBuf>> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
    }
    let exp = exposure(images);
    let mut paths = Vec::new();
    for (i, img) in images.iter().enumerate() {
        let exr = if images.len() == 1 {
            out.to_path_buf()
        } else {
            let stem = out.file_stem().unwrap_or_default().to_string_lossy();
            out.with_file_name(format!("{stem}-{i:02}.exr"))
        };
        write_exr(&exr, img)?;
        write_png(&exr.with_extension("png"), img, exp)?;
        paths.push(exr);
    }
    Ok(paths)
}

/// Writes `img` tone-mapped at `exposure` ([`tone_map`]) as an 8-bit RGB PNG.
pub fn write_png(path: &Path, img: &Rendered, exposure: f64) -> anyhow::Result<()> {
    spherefit_board::storage::imageio::write_png(
        path,
        &spherefit_board::storage::imageio::LdrImage {
            width: img.width,
            height: img.height,
            channels: 3,
            bit_depth: 8,
            data: tone_map(img, exposure),
        },
    )?;
    Ok(())
}

/// Writes images of one size side by side, `columns` per row, tone-mapped at `exposure`,
/// each at half size (2×2 box average of the tone-mapped pixels).
pub fn write_montage(
    path: &Path,
    images: &[Rendered],
    columns: usize,
    exposure: f64,
) -> anyhow::Result<()> {
    let Some(first) = images.first() else {
        anyhow::bail!("{}: no images for the montage", path.display());
    };
    let (w, h) = (first.width as usize / 2, first.height as usize / 2);
    if images
        .iter()
        .any(|i| (i.width, i.height) != (first.width, first.height))
    {
        anyhow::bail!("{}: the montage's images differ in size", path.display());
    }
    let rows = images.len().div_ceil(columns);
    let (mw, mh) = (w * columns, h * rows);
    let mut data = vec![0u16; mw * mh * 3];
    for (n, img) in images.iter().enumerate() {
        let t = tone_map(img, exposure);
        let (ox, oy) = ((n % columns) * w, (n / columns) * h);
        let fw = img.width as usize;
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let at =
                        |dx: usize, dy: usize| t[((2 * y + dy) * fw + 2 * x + dx) * 3 + c] as u32;
                    let v = (at(0, 0) + at(1, 0) + at(0, 1) + at(1, 1) + 2) / 4;
                    data[((oy + y) * mw + ox + x) * 3 + c] = v as u16;
                }
            }
        }
    }
    spherefit_board::storage::imageio::write_png(
        path,
        &spherefit_board::storage::imageio::LdrImage {
            width: mw as u32,
            height: mh as u32,
            channels: 3,
            bit_depth: 8,
            data,
        },
    )?;
    Ok(())
}

/// Writes R, G, B, A (coverage) and `unobserved` as f32 EXR channels.
pub fn write_exr(path: &Path, img: &Rendered) -> anyhow::Result<()> {
    let plane = |c: usize| img.rgb.iter().map(|p| p[c]).collect::<Vec<f32>>();
    let (r, g, b) = (plane(0), plane(1), plane(2));
    spherefit_board::storage::imageio::write_exr_channels(
        path,
        img.width,
        img.height,
        &[
            ("R", &r),
            ("G", &g),
            ("B", &b),
            ("A", &img.coverage),
            ("unobserved", &img.unobserved),
        ],
    )?;
    Ok(())
}

/// Reads an image written by [`write_exr`] (or any EXR with R, G, B; A and `unobserved`
/// default to 1 and 0).
pub fn read_exr(path: &Path) -> anyhow::Result<Rendered> {
    let (width, height, channels) = spherefit_board::storage::imageio::read_exr_channels(path)
        .with_context(|| path.display().to_string())?;
    let n = width as usize * height as usize;
    let get = |name: &str| {
        channels
            .iter()
            .find(|(c, _)| c == name)
            .map(|(_, v)| v.clone())
    };
    let (Some(r), Some(g), Some(b)) = (get("R"), get("G"), get("B")) else {
        anyhow::bail!("{}: no R, G, B channels", path.display());
    };
    Ok(Rendered {
        width,
        height,
        rgb: (0..n).map(|i| [r[i], g[i], b[i]]).collect(),
        coverage: get("A").unwrap_or_else(|| vec![1.0; n]),
        unobserved: get("unobserved").unwrap_or_else(|| vec![0.0; n]),
    })
}
