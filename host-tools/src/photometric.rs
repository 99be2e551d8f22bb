//! Photometric-stereo sets in the DiLiGenT layout, and the sphere geometry found in them.
//!
//! A set is a directory with `filenames.txt` (one image per line), `light_directions.txt`
//! and `light_intensities.txt` (one row of three numbers per image, same order), an
//! optional `mask.png`, and the images (8- or 16-bit PNG, linear). [`load`] checks the text
//! files and the image sizes; images are decoded on demand ([`PhotometricSet::image`]) so a
//! 96-image set does not sit in memory.
//!
//! [`geometry`] finds the sphere from the images alone (the mask is not used): the maximum
//! over all images, then [`spherefit::geometry::find_circles`]. Normals are orthographic
//! (x right, y up, z toward the camera), one per pixel centre, `None` off the sphere.
//! [`write_geometry`] writes `geometry.json` (centre and radius in pixels, centre of pixel
//! (i, j) at (i + 0.5, j + 0.5)) and `normals.exr` (channels X, Y, Z; zero off the sphere).
use anyhow::{anyhow, bail, Context, Result};
use spherefit::geometry::{find_circles, surface, Camera, Circle, DetectParams, Sphere};
use spherefit::HdrImage;
use std::path::{Path, PathBuf};

/// A decoded PNG: samples as u16 whatever the bit depth, interleaved, row-major.
#[derive(Debug, Clone)]
pub struct Png {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// 1 (grey) or 3 (RGB); alpha is dropped.
    pub channels: u8,
    /// 8 or 16.
    pub bit_depth: u8,
    /// `width × height × channels` samples.
    pub data: Vec<u16>,
}

/// Reads an 8- or 16-bit grey/RGB(A) PNG (palette and low-depth grey are expanded).
pub fn read_png(path: &Path) -> Result<Png> {
    let file =
        std::fs::File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec
        .read_info()
        .with_context(|| format!("{}: not a PNG", path.display()))?;
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .with_context(|| format!("{}: corrupt PNG data", path.display()))?;
    let (in_ch, channels) = match info.color_type {
        png::ColorType::Grayscale => (1, 1),
        png::ColorType::GrayscaleAlpha => (2, 1),
        png::ColorType::Rgb => (3, 3),
        png::ColorType::Rgba => (4, 3),
        png::ColorType::Indexed => bail!("{}: palette PNG not expanded", path.display()),
    };
    let bit_depth = match info.bit_depth {
        png::BitDepth::Sixteen => 16u8,
        _ => 8u8,
    };
    let bytes = &buf[..info.buffer_size()];
    let samples: Vec<u16> = if bit_depth == 16 {
        bytes
            .chunks_exact(2)
            .map(|b| u16::from_be_bytes([b[0], b[1]]))
            .collect()
    } else {
        bytes.iter().map(|&b| b as u16).collect()
    };
    let data = if in_ch == channels {
        samples
    } else {
        samples
            .chunks_exact(in_ch)
            .flat_map(|p| p[..channels].to_vec())
            .collect()
    };
    Ok(Png {
        width: info.width,
        height: info.height,
        channels: channels as u8,
        bit_depth,
        data,
    })
}

impl Png {
    /// RGB of pixel `i` (grey repeated).
    pub fn rgb(&self, i: usize) -> [u16; 3] {
        if self.channels == 3 {
            [self.data[3 * i], self.data[3 * i + 1], self.data[3 * i + 2]]
        } else {
            let v = self.data[i];
            [v, v, v]
        }
    }
    /// As an [`HdrImage`] of raw codes; pixels with any channel at the top code are
    /// marked invalid (clipped).
    pub fn to_hdr(&self) -> HdrImage {
        let n = self.width as usize * self.height as usize;
        let top = if self.bit_depth == 16 { 65535 } else { 255 };
        let mut img = HdrImage::new(self.width, self.height);
        for i in 0..n {
            let c = self.rgb(i);
            img.rgb[i] = c.map(|v| v as f32);
            img.valid[i] = c.iter().all(|&v| v < top);
        }
        img
    }
    /// Non-zero pixels (a mask image).
    pub fn nonzero(&self) -> Vec<bool> {
        let n = self.width as usize * self.height as usize;
        (0..n).map(|i| self.rgb(i).iter().any(|&v| v > 0)).collect()
    }
}

/// A DiLiGenT-layout directory, validated.
#[derive(Debug, Clone)]
pub struct PhotometricSet {
    /// The directory.
    pub dir: PathBuf,
    /// Image paths in light order.
    pub files: Vec<PathBuf>,
    /// Unit light directions (x right, y up, z toward the camera), one per image.
    pub directions: Vec<[f64; 3]>,
    /// RGB light intensities (divide each image by its row), one per image.
    pub intensities: Vec<[f64; 3]>,
    /// `mask.png` if present (true on the object), row-major.
    pub mask: Option<Vec<bool>>,
    /// Image width (all images checked on read).
    pub width: u32,
    /// Image height.
    pub height: u32,
}

fn read_rows(path: &Path) -> Result<Vec<[f64; 3]>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let mut rows = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let vals: Vec<&str> = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|s| !s.is_empty())
            .collect();
        if vals.len() != 3 {
            bail!(
                "{}:{}: expected 3 numbers, found {}",
                path.display(),
                ln + 1,
                vals.len()
            );
        }
        let mut row = [0.0; 3];
        for (k, v) in vals.iter().enumerate() {
            row[k] = v
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| {
                    anyhow!(
                        "{}:{}: field {}: `{v}` is not a number",
                        path.display(),
                        ln + 1,
                        k + 1
                    )
                })?;
        }
        rows.push(row);
    }
    Ok(rows)
}

/// Reads and checks a DiLiGenT-layout directory (see the module doc). Errors name the
/// file and line.
pub fn load(dir: &Path) -> Result<PhotometricSet> {
    let names_path = dir.join("filenames.txt");
    let names = std::fs::read_to_string(&names_path)
        .with_context(|| format!("{}: cannot read", names_path.display()))?;
    let files: Vec<PathBuf> = names
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(|l| dir.join(l))
        .collect();
    if files.is_empty() {
        bail!("{}: lists no images", names_path.display());
    }
    let dpath = dir.join("light_directions.txt");
    let directions = read_rows(&dpath)?;
    let ipath = dir.join("light_intensities.txt");
    let intensities = read_rows(&ipath)?;
    for (p, n) in [(&dpath, directions.len()), (&ipath, intensities.len())] {
        if n != files.len() {
            bail!(
                "{}: {n} rows for {} images in filenames.txt",
                p.display(),
                files.len()
            );
        }
    }
    for (ln, d) in directions.iter().enumerate() {
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if !(0.9..=1.1).contains(&n) {
            bail!(
                "{}:{}: direction has length {n:.3}, not a unit vector",
                dpath.display(),
                ln + 1
            );
        }
    }
    for (ln, i) in intensities.iter().enumerate() {
        if i.iter().any(|&v| v <= 0.0) {
            bail!(
                "{}:{}: intensities must be positive",
                ipath.display(),
                ln + 1
            );
        }
    }
    let first = read_png(&files[0])?;
    let (width, height) = (first.width, first.height);
    let mpath = dir.join("mask.png");
    let mask = if mpath.exists() {
        let m = read_png(&mpath)?;
        if (m.width, m.height) != (width, height) {
            bail!(
                "{}: {}x{} but the images are {width}x{height}",
                mpath.display(),
                m.width,
                m.height
            );
        }
        Some(m.nonzero())
    } else {
        None
    };
    Ok(PhotometricSet {
        dir: dir.to_path_buf(),
        files,
        directions,
        intensities,
        mask,
        width,
        height,
    })
}

impl PhotometricSet {
    /// Decodes image `i` as raw codes (not divided by the intensity), clipped pixels invalid.
    pub fn image(&self, i: usize) -> Result<HdrImage> {
        let path = self.files.get(i).ok_or_else(|| anyhow!("no image {i}"))?;
        let png = read_png(path)?;
        if (png.width, png.height) != (self.width, self.height) {
            bail!(
                "{}: {}x{} but the set is {}x{}",
                path.display(),
                png.width,
                png.height,
                self.width,
                self.height
            );
        }
        Ok(png.to_hdr())
    }
}

/// The sphere and its per-pixel normals.
#[derive(Debug, Clone)]
pub struct PhotometricGeometry {
    /// The sphere's image circle (pixels).
    pub circle: Circle,
    /// Unit normal per pixel, row-major; `None` off the sphere.
    pub normals: Vec<Option<[f64; 3]>>,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// The maximum over all images of each channel (clipped pixels stay at the top code and
/// are kept valid: for detection, clipped means bright).
pub fn max_image(set: &PhotometricSet) -> Result<HdrImage> {
    let mut acc = HdrImage::new(set.width, set.height);
    acc.valid.iter_mut().for_each(|v| *v = true);
    for i in 0..set.files.len() {
        let img = set.image(i)?;
        for (a, c) in acc.rgb.iter_mut().zip(&img.rgb) {
            for k in 0..3 {
                a[k] = a[k].max(c[k]);
            }
        }
    }
    Ok(acc)
}

/// Finds the sphere from the images alone and computes orthographic normals.
pub fn geometry(set: &PhotometricSet) -> Result<PhotometricGeometry> {
    let max = max_image(set)?;
    let found = find_circles(&max, &DetectParams::default());
    let best = found.first().ok_or_else(|| {
        anyhow!(
            "{}: no sphere found in the maximum over the images",
            set.dir.display()
        )
    })?;
    Ok(normals_for(best.circle, set.width, set.height))
}

/// Orthographic normals of the sphere imaged as `circle`.
pub fn normals_for(circle: Circle, width: u32, height: u32) -> PhotometricGeometry {
    let cam = Camera::Orthographic;
    let sphere: Sphere = spherefit::geometry::sphere_from_circle(&cam, &circle, 1.0);
    let w = width as usize;
    let normals = (0..w * height as usize)
        .map(|i| {
            let (x, y) = ((i % w) as f64 + 0.5, (i / w) as f64 + 0.5);
            surface(&cam, &sphere, x, y).map(|h| h.normal)
        })
        .collect();
    PhotometricGeometry {
        circle,
        normals,
        width,
        height,
    }
}

/// Writes `geometry.json` and `normals.exr` into `out_dir` (created if missing).
pub fn write_geometry(out_dir: &Path, geo: &PhotometricGeometry) -> Result<()> {
    std::fs::create_dir_all(out_dir)
        .with_context(|| format!("{}: cannot create", out_dir.display()))?;
    let json = serde_json::json!({
        "center": [geo.circle.cx, geo.circle.cy],
        "radius": geo.circle.r,
        "width": geo.width,
        "height": geo.height,
        "units": "pixels; centre of pixel (i, j) at (i + 0.5, j + 0.5)",
        "camera": "orthographic",
    });
    let jpath = out_dir.join("geometry.json");
    std::fs::write(&jpath, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("{}: cannot write", jpath.display()))?;
    use exr::prelude::*;
    let w = geo.width as usize;
    let pixels = SpecificChannels::build()
        .with_channel("X")
        .with_channel("Y")
        .with_channel("Z")
        .with_pixel_fn(|pos: Vec2<usize>| {
            let n = geo.normals[pos.y() * w + pos.x()].unwrap_or([0.0; 3]);
            (n[0] as f32, n[1] as f32, n[2] as f32)
        });
    let image = Image::from_channels((w, geo.height as usize), pixels);
    let epath = out_dir.join("normals.exr");
    image
        .write()
        .to_file(&epath)
        .map_err(|e| anyhow!("{}: cannot write EXR: {e}", epath.display()))?;
    Ok(())
}
