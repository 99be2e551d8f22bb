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
use spherefit_board::storage::imageio::{self, LdrImage};
use std::path::{Path, PathBuf};

/// Reads a PNG (8 or 16 bit) through the board's image I/O; errors name the file.
pub fn read_png(path: &Path) -> Result<LdrImage> {
    Ok(imageio::read_png(path)?)
}

/// RGB of pixel `i` (grey repeated).
fn rgb(img: &LdrImage, i: usize) -> [u16; 3] {
    if img.channels == 3 {
        [img.data[3 * i], img.data[3 * i + 1], img.data[3 * i + 2]]
    } else {
        let v = img.data[i];
        [v, v, v]
    }
}

/// An LDR image as an [`HdrImage`] of raw codes; pixels with any channel at the top code
/// (255 or 65535) are marked invalid (clipped).
pub fn to_hdr(img: &LdrImage) -> HdrImage {
    let n = img.width as usize * img.height as usize;
    let top = if img.bit_depth == 16 { 65535 } else { 255 };
    let mut out = HdrImage::new(img.width, img.height);
    for i in 0..n {
        let c = rgb(img, i);
        out.rgb[i] = c.map(|v| v as f32);
        out.valid[i] = c.iter().all(|&v| v < top);
    }
    out
}

/// Pixels with any non-zero channel (a mask image).
pub fn nonzero(img: &LdrImage) -> Vec<bool> {
    let n = img.width as usize * img.height as usize;
    (0..n).map(|i| rgb(img, i).iter().any(|&v| v > 0)).collect()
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
    let text = crate::input::read_text(path)?;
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
    let names = crate::input::read_text(&names_path)?;
    // Every entry names a file inside the set: relative, no `..`, no symlinked directory
    // on the way; each file once.
    let mut files: Vec<PathBuf> = Vec::new();
    for (ln, l) in names.lines().enumerate() {
        let l = l.trim();
        if l.is_empty() {
            continue;
        }
        let p = spherefit_board::storage::input::resolve_inside(dir, l)
            .map_err(|e| anyhow!("{}:{}: {e}", names_path.display(), ln + 1))?;
        if files.contains(&p) {
            bail!("{}:{}: `{l}` is listed twice", names_path.display(), ln + 1);
        }
        files.push(p);
    }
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
        Some(nonzero(&m))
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
        Ok(to_hdr(&png))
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
    let mut planes = [Vec::new(), Vec::new(), Vec::new()];
    for n in &geo.normals {
        let n = n.unwrap_or([0.0; 3]);
        for (plane, v) in planes.iter_mut().zip(n) {
            plane.push(v as f32);
        }
    }
    let epath = out_dir.join("normals.exr");
    imageio::write_exr_channels(
        &epath,
        geo.width,
        geo.height,
        &[("X", &planes[0]), ("Y", &planes[1]), ("Z", &planes[2])],
    )?;
    Ok(())
}
