//! The page's pictures: a result's images cropped to the captured sphere, tone-mapped, and
//! signed or positive maps through a colour map (the colour bars beside them are charts:
//! [`super::plots::colour_bar`]).
//!
//! Tone mapping is the one of the result's `restored/` PNGs: `(x / exposure)^(1/2.2)`, with
//! one exposure for every picture of a set (sources and restored spheres share it), so their
//! brightnesses compare.

use std::path::Path;

use anyhow::{bail, Context};
use plotters::prelude::{ColorMap, DerivedColorMap, RGBColor};
use spherefit::geometry::surface;
use spherefit_board::storage::imageio::{self, LdrImage};

use crate::texture::{CaptureGeometry, WeightMap};

/// An 8-bit RGB picture.
#[derive(Debug, Clone, PartialEq)]
pub struct Rgb8 {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Interleaved RGB, row-major from the top-left.
    pub data: Vec<u8>,
}

impl Rgb8 {
    /// A picture filled with `colour`.
    pub fn filled(width: u32, height: u32, colour: [u8; 3]) -> Rgb8 {
        let n = width as usize * height as usize;
        Rgb8 {
            width,
            height,
            data: colour.iter().copied().cycle().take(3 * n).collect(),
        }
    }

    fn set(&mut self, i: usize, c: [u8; 3]) {
        self.data[3 * i..3 * i + 3].copy_from_slice(&c);
    }

    /// Writes it as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> anyhow::Result<()> {
        imageio::write_png(
            path,
            &LdrImage {
                width: self.width,
                height: self.height,
                channels: 3,
                bit_depth: 8,
                data: self.data.iter().map(|&b| b as u16).collect(),
            },
        )?;
        Ok(())
    }
}

/// A rectangle of an image, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Crop {
    /// Left column.
    pub x0: u32,
    /// Top row.
    pub y0: u32,
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
}

impl Crop {
    /// The square about the captured sphere's image (every pixel whose centre ray meets it)
    /// with `margin` (a fraction of its side) on each side, clipped to the image; the whole
    /// image if the sphere is not in it.
    pub fn about_sphere(g: &CaptureGeometry, margin: f64) -> Crop {
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for y in 0..g.height {
            for x in 0..g.width {
                if surface(&g.camera, &g.sphere, x as f64 + 0.5, y as f64 + 0.5).is_some() {
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x + 1);
                    y1 = y1.max(y + 1);
                }
            }
        }
        if x0 >= x1 {
            return Crop {
                x0: 0,
                y0: 0,
                width: g.width,
                height: g.height,
            };
        }
        let side = (x1 - x0).max(y1 - y0) as f64 * (1.0 + 2.0 * margin);
        let (cx, cy) = ((x0 + x1) as f64 / 2.0, (y0 + y1) as f64 / 2.0);
        let clip = |c: f64, n: u32| -> (u32, u32) {
            let a = (c - side / 2.0).floor().max(0.0) as u32;
            let b = ((c + side / 2.0).ceil() as u32).min(n);
            (a, b - a)
        };
        let ((x0, width), (y0, height)) = (clip(cx, g.width), clip(cy, g.height));
        Crop {
            x0,
            y0,
            width,
            height,
        }
    }

    /// Row-major indices into a `width`-wide image, in the crop's raster order.
    fn indices(&self, width: u32) -> impl Iterator<Item = usize> + '_ {
        (self.y0..self.y0 + self.height).flat_map(move |y| {
            (self.x0..self.x0 + self.width).map(move |x| y as usize * width as usize + x as usize)
        })
    }
}

/// A cropped linear RGB image with a validity flag per pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// Linear RGB.
    pub rgb: Vec<[f32; 3]>,
    /// Usable (the HDR's `valid`, the restored image's fitted points).
    pub valid: Vec<bool>,
}

impl Plane {
    /// Reads an EXR with R, G, B (and `valid`) of the result's image size and crops it.
    pub fn read(path: &Path, size: (u32, u32), crop: Crop) -> anyhow::Result<Plane> {
        let img = imageio::read_hdr_exr(path).with_context(|| path.display().to_string())?;
        if (img.width, img.height) != size {
            bail!(
                "{}: {}x{}, but the result's camera is {}x{}",
                path.display(),
                img.width,
                img.height,
                size.0,
                size.1
            );
        }
        let idx: Vec<usize> = crop.indices(img.width).collect();
        Ok(Plane {
            width: crop.width,
            height: crop.height,
            rgb: idx.iter().map(|&i| img.rgb[i]).collect(),
            valid: idx.iter().map(|&i| img.valid[i]).collect(),
        })
    }
}

/// The `q`-quantile (nearest rank) of `values`, `None` if empty.
pub fn quantile(mut values: Vec<f64>, q: f64) -> Option<f64> {
    values.retain(|x| x.is_finite());
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let i = ((values.len() as f64 * q).ceil() as usize).clamp(1, values.len()) - 1;
    Some(values[i])
}

/// The exposure of a set of planes: the 99.5th percentile of the valid pixels' channel
/// values (positive ones), or 1.
pub fn exposure<'a>(planes: impl IntoIterator<Item = &'a Plane>) -> f64 {
    let v: Vec<f64> = planes
        .into_iter()
        .flat_map(|p| {
            p.rgb
                .iter()
                .zip(&p.valid)
                .filter(|(_, &ok)| ok)
                .flat_map(|(c, _)| c.iter().map(|&x| x as f64))
        })
        .filter(|&x| x > 0.0)
        .collect();
    quantile(v, 0.995).filter(|&e| e > 0.0).unwrap_or(1.0)
}

/// Colour of the pixels a picture has no value for.
pub const NO_DATA: [u8; 3] = [0x55, 0x55, 0x55];

/// `plane` at `exposure`, `(x / exposure)^(1/2.2)`. Pixels that are not valid are
/// [`NO_DATA`] where `marked` says so (a source's pixels on the sphere), else tone-mapped
/// as they are (an HDR stores 0 there: the dark background of a source; a restored
/// sphere's unfitted pixels).
pub fn tone_map(plane: &Plane, exposure: f64, marked: Option<&[bool]>) -> Rgb8 {
    let mut out = Rgb8::filled(plane.width, plane.height, [0; 3]);
    for (i, (p, &ok)) in plane.rgb.iter().zip(&plane.valid).enumerate() {
        let c = if !ok && marked.is_some_and(|m| m.get(i).copied().unwrap_or(false)) {
            NO_DATA
        } else {
            p.map(|x| to_u8((x as f64 / exposure).max(0.0).powf(1.0 / 2.2)))
        };
        out.set(i, c);
    }
    out
}

/// Which pixels of `crop` see the captured sphere (their centre ray meets it).
pub fn sphere_mask(g: &CaptureGeometry, crop: Crop) -> Vec<bool> {
    (crop.y0..crop.y0 + crop.height)
        .flat_map(|y| {
            (crop.x0..crop.x0 + crop.width).map(move |x| {
                surface(&g.camera, &g.sphere, x as f64 + 0.5, y as f64 + 0.5).is_some()
            })
        })
        .collect()
}

fn to_u8(x: f64) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// The residual map's colours: ColorBrewer's RdBu, blue where the fit predicts less than
/// was observed, white at 0, red where it predicts more.
pub fn diverging() -> DerivedColorMap<RGBColor> {
    DerivedColorMap::new(&[
        RGBColor(5, 48, 97),
        RGBColor(33, 102, 172),
        RGBColor(67, 147, 195),
        RGBColor(146, 197, 222),
        RGBColor(209, 229, 240),
        RGBColor(247, 247, 247),
        RGBColor(253, 219, 199),
        RGBColor(244, 165, 130),
        RGBColor(214, 96, 77),
        RGBColor(178, 24, 43),
        RGBColor(103, 0, 31),
    ])
}

/// The per-pixel residual `pred − obs` (the mean over R, G, B) where both are valid.
pub fn residual(source: &Plane, restored: &Plane) -> Vec<Option<f64>> {
    source
        .rgb
        .iter()
        .zip(&source.valid)
        .zip(restored.rgb.iter().zip(&restored.valid))
        .map(|((o, &ok_o), (p, &ok_p))| {
            (ok_o && ok_p).then(|| (0..3).map(|c| p[c] as f64 - o[c] as f64).sum::<f64>() / 3.0)
        })
        .collect()
}

/// Values through `map` over `[min, max]` (clamped); `None` is [`NO_DATA`].
pub fn colour_mapped(
    width: u32,
    height: u32,
    values: &[Option<f64>],
    map: &dyn ColorMap<RGBColor, f64>,
    min: f64,
    max: f64,
) -> Rgb8 {
    let mut out = Rgb8::filled(width, height, NO_DATA);
    for (i, v) in values.iter().enumerate() {
        if let Some(v) = v {
            let c = map.get_color_normalized(v.clamp(min, max), min, max);
            out.set(i, [c.0, c.1, c.2]);
        }
    }
    out
}

/// The paper's Fig. 2c colouring of a weight map, cropped: R = the weight of the material
/// in slot 0, G = of slot 1, B = 1 − R − G (clamped, as `weights.png`); black where the
/// map has no fitted pixel. `slots[m]` is the colour slot of the map's material `m`.
pub fn weight_colours(map: &WeightMap, crop: Crop, slots: &[usize]) -> Rgb8 {
    let mut out = Rgb8::filled(crop.width, crop.height, [0; 3]);
    for y in 0..crop.height {
        for x in 0..crop.width {
            let Some(w) = map.at(crop.x0 + x, crop.y0 + y) else {
                continue;
            };
            let mut g = [0.0f64; 2];
            for (m, &v) in w.iter().enumerate() {
                if let Some(s) = slots.get(m).filter(|&&s| s < 2) {
                    g[*s] = (v as f64).clamp(0.0, 1.0);
                }
            }
            let i = (y * crop.width + x) as usize;
            out.set(i, [to_u8(g[0]), to_u8(g[1]), to_u8(1.0 - g[0] - g[1])]);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use spherefit::geometry::{Camera, Sphere};

    #[test]
    fn the_crop_holds_the_sphere_with_its_margin() {
        let g = CaptureGeometry {
            camera: Camera::Orthographic,
            width: 100,
            height: 80,
            // Orthographic: centre in pixels, y up (row 30 is y = −30).
            sphere: Sphere {
                center: [40.0, -30.0, 0.0],
                radius: 10.0,
            },
        };
        let c = Crop::about_sphere(&g, 0.25);
        // The disc covers columns 30..50 and rows 20..40; with a quarter of 20 on each side.
        assert_eq!(
            c,
            Crop {
                x0: 25,
                y0: 15,
                width: 30,
                height: 30
            }
        );
        let corner = Crop::about_sphere(
            &CaptureGeometry {
                sphere: Sphere {
                    center: [5.0, -5.0, 0.0],
                    radius: 10.0,
                },
                ..g
            },
            0.25,
        );
        assert_eq!((corner.x0, corner.y0), (0, 0), "clipped to the image");
    }

    #[test]
    fn quantile_is_nearest_rank() {
        let v: Vec<f64> = (1..=200).map(f64::from).collect();
        assert_eq!(quantile(v.clone(), 0.995), Some(199.0));
        assert_eq!(quantile(v, 1.0), Some(200.0));
        assert_eq!(quantile(vec![f64::NAN], 0.5), None);
    }

    #[test]
    fn the_diverging_map_is_white_at_zero_and_signed() {
        let m = diverging();
        let c = |v: f64| m.get_color_normalized(v, -1.0, 1.0);
        assert_eq!(c(0.0), RGBColor(247, 247, 247));
        assert!(c(-1.0).2 > c(-1.0).0, "negative is blue");
        assert!(c(1.0).0 > c(1.0).2, "positive is red");
    }

    #[test]
    fn residual_and_tone_map_respect_validity() {
        let plane = |v: f32, valid: bool| Plane {
            width: 2,
            height: 1,
            rgb: vec![[v; 3], [v; 3]],
            valid: vec![valid, true],
        };
        let r = residual(&plane(1.0, false), &plane(1.5, true));
        assert_eq!(r, vec![None, Some(0.5)]);
        let t = tone_map(&plane(0.5, false), 0.5, Some(&[true, true]));
        assert_eq!(t.data, [0x55, 0x55, 0x55, 255, 255, 255]);
        let t = tone_map(&plane(0.5, false), 0.5, Some(&[false, true]));
        assert_eq!(t.data, [255; 6], "not marked: tone-mapped as it is");
    }
}
