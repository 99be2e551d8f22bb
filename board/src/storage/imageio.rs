//! Image files: frames as 8/16-bit PNG, HDR images and weight maps as EXR.
//!
//! Every error names the file. Writers go through a temporary file in the same directory,
//! fsync and rename, so a crash never leaves a half-written image under the final name and
//! never replaces a good one with a torn one.

use std::borrow::Cow;
use std::fmt;
use std::fs::File;
use std::io::{BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use spherefit::HdrImage;

use super::error::{ErrorKind, Source};

/// An LDR image as read from or written to PNG: interleaved samples, 1 or 3 channels
/// (alpha is dropped, palettes expanded), 8 or 16 bits per sample.
#[derive(Debug, Clone, PartialEq)]
pub struct LdrImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// 1 (grey) or 3 (RGB).
    pub channels: u8,
    /// 8 or 16.
    pub bit_depth: u8,
    /// Samples, row-major, interleaved.
    pub data: Vec<u16>,
}

impl LdrImage {
    /// A borrowed, checked view for the core.
    pub fn view(&self) -> Result<spherefit::FrameView<'_>, spherefit::image::ImageError> {
        spherefit::FrameView::new_checked(
            &self.data,
            self.width,
            self.height,
            self.channels,
            self.bit_depth,
        )
    }
}

/// An image file could not be read or written. It names the file; the cause (the OS's, the
/// decoder's error) is its [`source`](std::error::Error::source).
#[derive(Debug)]
pub struct ImageIoError {
    kind: ErrorKind,
    path: PathBuf,
    what: Cow<'static, str>,
    source: Option<Source>,
}

impl ImageIoError {
    /// What the caller can do about it.
    pub fn kind(&self) -> ErrorKind {
        self.kind
    }
    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// What failed, without the cause (`cannot open`, `EXR has no R, G and B channels`).
    pub fn what(&self) -> &str {
        &self.what
    }
    /// An OS error while doing `what` to `path`.
    pub(crate) fn io(path: &Path, what: &'static str, e: std::io::Error) -> Self {
        Self::new(ErrorKind::Io, path, what, Some(Box::new(e)))
    }
    /// `path` holds something that is not a valid image (or, writing, `what` cannot be
    /// encoded), caused by `source` if given.
    pub(crate) fn invalid(
        path: &Path,
        what: impl Into<Cow<'static, str>>,
        source: Option<Source>,
    ) -> Self {
        Self::new(ErrorKind::Invalid, path, what, source)
    }
    /// A valid image of a kind this code does not handle.
    pub(crate) fn unsupported(path: &Path, what: impl Into<Cow<'static, str>>) -> Self {
        Self::new(ErrorKind::Unsupported, path, what, None)
    }
    fn new(
        kind: ErrorKind,
        path: &Path,
        what: impl Into<Cow<'static, str>>,
        source: Option<Source>,
    ) -> Self {
        ImageIoError {
            kind,
            path: path.to_path_buf(),
            what: what.into(),
            source,
        }
    }
}

impl fmt::Display for ImageIoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.what)
    }
}

impl std::error::Error for ImageIoError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.source
            .as_deref()
            .map(|e| e as &(dyn std::error::Error + 'static))
    }
}

/// A PNG decoder error: the OS's when it is one, else the file is not a valid PNG.
fn png_read_err(path: &Path, what: &'static str, e: png::DecodingError) -> ImageIoError {
    match e {
        png::DecodingError::IoError(e) => ImageIoError::io(path, what, e),
        e => ImageIoError::invalid(path, what, Some(Box::new(e))),
    }
}

/// Why a writer given to [`write_atomically`] failed: an OS error, or an encoder's.
#[derive(Debug)]
pub enum WriteError {
    /// The write itself failed.
    Io(std::io::Error),
    /// The encoder refused the data.
    Encode(Source),
}

impl From<std::io::Error> for WriteError {
    fn from(e: std::io::Error) -> Self {
        WriteError::Io(e)
    }
}

impl From<png::EncodingError> for WriteError {
    fn from(e: png::EncodingError) -> Self {
        match e {
            png::EncodingError::IoError(e) => WriteError::Io(e),
            e => WriteError::Encode(Box::new(e)),
        }
    }
}

impl From<exr::error::Error> for WriteError {
    fn from(e: exr::error::Error) -> Self {
        match e {
            exr::error::Error::Io(e) => WriteError::Io(e),
            e => WriteError::Encode(Box::new(e)),
        }
    }
}

/// An input file that could not be opened as one (`storage::input`): the OS's refusal is
/// an I/O error, a FIFO or an oversized file an invalid input.
fn input_err(path: &Path, e: super::input::InputError) -> ImageIoError {
    match e {
        super::input::InputError::Io(e) => ImageIoError::io(path, "cannot open", e),
        e => ImageIoError::invalid(path, e.to_string(), None),
    }
}

/// Reads an 8- or 16-bit PNG (grey, grey+alpha, RGB, RGBA or palette). Only a regular
/// file of at most [`super::input::MAX_IMAGE_FILE_BYTES`] is read, and the size in its
/// header is checked against the image limits ([`super::input::check_image_size`]) before
/// any pixel memory is reserved: a "decompression bomb" is an error naming the file.
pub fn read_png(path: &Path) -> Result<LdrImage, ImageIoError> {
    use super::input;
    let file =
        input::open_regular(path, input::MAX_IMAGE_FILE_BYTES).map_err(|e| input_err(path, e))?;
    decode_png(BufReader::new(file.bounded()), path)
}

/// [`read_png`] on any reader (`path` only names the source in errors): the same checks,
/// for a PNG already in memory (the fuzz targets).
pub fn decode_png(r: impl std::io::Read, path: &Path) -> Result<LdrImage, ImageIoError> {
    use super::input;
    let mut decoder = png::Decoder::new_with_limits(
        r,
        png::Limits {
            bytes: input::IMAGE_MEMORY_BUDGET as usize,
        },
    );
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder
        .read_info()
        .map_err(|e| png_read_err(path, "PNG header", e))?;
    {
        let h = reader.info();
        let (ct, depth) = reader.output_color_type();
        let kept_channels = if ct.samples() >= 3 { 3 } else { 1 };
        let bytes = if depth == png::BitDepth::Sixteen {
            2
        } else {
            1
        };
        // The decoder's output buffer, computed without overflow (output_buffer_size
        // multiplies in usize).
        let line = (h.width as u64)
            .checked_mul(ct.samples() as u64 * bytes)
            .and_then(|l| l.checked_add(1));
        let decode = line.and_then(|l| l.checked_mul(h.height as u64));
        input::check_image_size(
            h.width as u64,
            h.height as u64,
            kept_channels,
            2,
            decode.unwrap_or(u64::MAX),
        )
        .map_err(|what| ImageIoError::invalid(path, format!("PNG header: {what}"), None))?;
    }
    let mut buf = vec![0u8; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| png_read_err(path, "PNG image data", e))?;
    let (width, height) = (info.width, info.height);
    let (src_ch, channels) = match info.color_type {
        png::ColorType::Grayscale => (1usize, 1u8),
        png::ColorType::GrayscaleAlpha => (2, 1),
        png::ColorType::Rgb => (3, 3),
        png::ColorType::Rgba => (4, 3),
        png::ColorType::Indexed => {
            return Err(ImageIoError::unsupported(
                path,
                "palette PNG was not expanded",
            ))
        }
    };
    let bit_depth = match info.bit_depth {
        png::BitDepth::Sixteen => 16u8,
        png::BitDepth::Eight => 8,
        other => {
            return Err(ImageIoError::unsupported(
                path,
                format!("PNG bit depth {other:?}: only 8 or 16"),
            ))
        }
    };
    let n = width as usize * height as usize;
    let bytes = if bit_depth == 16 { 2 } else { 1 };
    let line = info.line_size;
    let mut data = Vec::with_capacity(n * channels as usize);
    for y in 0..height as usize {
        let row = &buf[y * line..y * line + width as usize * src_ch * bytes];
        for x in 0..width as usize {
            for c in 0..channels as usize {
                let o = (x * src_ch + c) * bytes;
                let v = if bytes == 2 {
                    u16::from_be_bytes([row[o], row[o + 1]])
                } else {
                    row[o] as u16
                };
                data.push(v);
            }
        }
    }
    Ok(LdrImage {
        width,
        height,
        channels,
        bit_depth,
        data,
    })
}

/// Writes `path`'s temporary sibling with `write`, fsyncs it and renames it over `path`.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<&File>) -> Result<(), WriteError>,
) -> Result<(), ImageIoError> {
    let tmp = tmp_path(path);
    let file = File::create(&tmp).map_err(|e| ImageIoError::io(&tmp, "cannot create", e))?;
    {
        let mut w = BufWriter::new(&file);
        write(&mut w).map_err(|e| match e {
            WriteError::Io(e) => ImageIoError::io(path, "cannot write", e),
            WriteError::Encode(e) => ImageIoError::invalid(path, "cannot encode", Some(e)),
        })?;
        w.flush()
            .map_err(|e| ImageIoError::io(path, "cannot write", e))?;
    }
    file.sync_all()
        .map_err(|e| ImageIoError::io(&tmp, "cannot sync", e))?;
    std::fs::rename(&tmp, path)
        .map_err(|e| ImageIoError::io(path, "cannot rename into place", e))?;
    Ok(())
}

fn tmp_path(path: &Path) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    path.with_file_name(name)
}

/// Writes an 8- or 16-bit grey or RGB PNG (fsynced, atomic rename).
pub fn write_png(path: &Path, img: &LdrImage) -> Result<(), ImageIoError> {
    let n = img.width as usize * img.height as usize * img.channels as usize;
    if img.data.len() != n {
        return Err(ImageIoError::invalid(
            path,
            format!("image holds {} samples, size needs {n}", img.data.len()),
            None,
        ));
    }
    let color = match img.channels {
        1 => png::ColorType::Grayscale,
        3 => png::ColorType::Rgb,
        c => {
            return Err(ImageIoError::unsupported(
                path,
                format!("{c} channels: only 1 or 3"),
            ))
        }
    };
    let (depth, bytes): (png::BitDepth, Vec<u8>) = match img.bit_depth {
        8 => (
            png::BitDepth::Eight,
            img.data.iter().map(|&v| v.min(255) as u8).collect(),
        ),
        16 => (
            png::BitDepth::Sixteen,
            img.data.iter().flat_map(|v| v.to_be_bytes()).collect(),
        ),
        b => {
            return Err(ImageIoError::unsupported(
                path,
                format!("bit depth {b}: only 8 or 16"),
            ))
        }
    };
    write_atomically(path, |w| {
        let mut enc = png::Encoder::new(w, img.width, img.height);
        enc.set_color(color);
        enc.set_depth(depth);
        // Fast compression: frames are written during capture.
        enc.set_compression(png::Compression::Fast);
        let mut wr = enc.write_header()?;
        wr.write_image_data(&bytes)?;
        Ok(wr.finish()?)
    })
}

/// Writes f32 channels of one size to an EXR file (fsynced, atomic rename). Channel
/// names are written as given; EXR readers sort them alphabetically.
pub fn write_exr_channels(
    path: &Path,
    width: u32,
    height: u32,
    channels: &[(&str, &[f32])],
) -> Result<(), ImageIoError> {
    let n = width as usize * height as usize;
    check_exr_channels(
        path,
        n,
        channels.iter().map(|(name, data)| (*name, data.len())),
    )?;
    let owned = channels
        .iter()
        .map(|(name, data)| (*name, data.to_vec()))
        .collect();
    write_exr_planes(path, width, height, owned)
}

/// Refuses an empty size and channels whose lengths do not match it.
fn check_exr_channels<'a>(
    path: &Path,
    n: usize,
    mut lengths: impl Iterator<Item = (&'a str, usize)>,
) -> Result<(), ImageIoError> {
    if n == 0 {
        return Err(ImageIoError::invalid(
            path,
            "image has zero width or height",
            None,
        ));
    }
    match lengths.find(|(_, len)| *len != n) {
        Some((name, len)) => Err(ImageIoError::invalid(
            path,
            format!("channel {name} holds {len} values, size needs {n}"),
            None,
        )),
        None => Ok(()),
    }
}

/// [`write_exr_channels`] with planes it may keep: the encoder takes them as they are,
/// with no copy (an HDR frame's planes are 20 MB at 1280×960; issue 12 item 1).
fn write_exr_planes(
    path: &Path,
    width: u32,
    height: u32,
    channels: Vec<(&str, Vec<f32>)>,
) -> Result<(), ImageIoError> {
    use exr::prelude::*;
    let n = width as usize * height as usize;
    check_exr_channels(
        path,
        n,
        channels.iter().map(|(name, data)| (*name, data.len())),
    )?;
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = channels
        .into_iter()
        .map(|(name, data)| AnyChannel::new(name, FlatSamples::F32(data)))
        .collect();
    let layer = Layer::new(
        (width as usize, height as usize),
        LayerAttributes::default(),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(list),
    );
    let image = Image::from_layer(layer);
    write_atomically(path, |w| Ok(image.write().non_parallel().to_buffered(w)?))
}

/// Width, height and named f32 planes of an EXR layer.
pub type ExrChannels = (u32, u32, Vec<(String, Vec<f32>)>);

/// Reads every f32 (or f16, widened) channel of the first layer of an EXR file. Only a
/// regular file of at most [`super::input::MAX_IMAGE_FILE_BYTES`] is read, and the size of
/// every layer in the header is checked against the image limits before any pixel is
/// decoded.
pub fn read_exr_channels(path: &Path) -> Result<ExrChannels, ImageIoError> {
    use super::input;
    let input =
        input::open_regular(path, input::MAX_IMAGE_FILE_BYTES).map_err(|e| input_err(path, e))?;
    decode_exr_channels(BufReader::new(input.file), path)
}

/// [`read_exr_channels`] on any seekable reader (`path` only names the source in errors).
pub fn decode_exr_channels(
    mut file: impl std::io::Read + std::io::Seek,
    path: &Path,
) -> Result<ExrChannels, ImageIoError> {
    use super::input;
    use exr::prelude::*;
    use std::io::SeekFrom;
    let exr_err = |e: exr::error::Error| match e {
        exr::error::Error::Io(e) => ImageIoError::io(path, "cannot read", e),
        exr::error::Error::NotSupported(_) => {
            ImageIoError::new(ErrorKind::Unsupported, path, "EXR", Some(Box::new(e)))
        }
        e => ImageIoError::invalid(path, "EXR", Some(Box::new(e))),
    };
    {
        let meta = exr::meta::MetaData::read_from_buffered(&mut file, false).map_err(exr_err)?;
        for header in &meta.headers {
            let size = header.layer_size;
            let channels = header.channels.list.len() as u64;
            input::check_image_size(size.0 as u64, size.1 as u64, channels.max(1), 4, 0)
                .map_err(|what| ImageIoError::invalid(path, format!("EXR header: {what}"), None))?;
        }
    }
    file.seek(SeekFrom::Start(0))
        .map_err(|e| ImageIoError::io(path, "cannot read", e))?;
    let image = read()
        .no_deep_data()
        .largest_resolution_level()
        .all_channels()
        .first_valid_layer()
        .all_attributes()
        .non_parallel()
        .from_buffered(file)
        .map_err(exr_err)?;
    let size = image.layer_data.size;
    let channels = image
        .layer_data
        .channel_data
        .list
        .iter()
        .map(|c| {
            let values: Vec<f32> = match &c.sample_data {
                FlatSamples::F32(v) => v.clone(),
                FlatSamples::F16(v) => v.iter().map(|h| h.to_f32()).collect(),
                FlatSamples::U32(v) => v.iter().map(|&u| u as f32).collect(),
            };
            (c.name.to_string(), values)
        })
        .collect();
    Ok((size.0 as u32, size.1 as u32, channels))
}

/// Writes an HDR image as EXR with channels R, G, B (f32 radiance, 0 where invalid) and
/// `valid` (1.0 or 0.0).
pub fn write_hdr_exr(path: &Path, img: &HdrImage) -> Result<(), ImageIoError> {
    let n = img.pixels();
    let mut planes: [Vec<f32>; 3] = std::array::from_fn(|_| Vec::with_capacity(n));
    for p in &img.rgb {
        for c in 0..3 {
            planes[c].push(p[c]);
        }
    }
    let valid: Vec<f32> = img.valid.iter().map(|&v| v as u8 as f32).collect();
    let [r, g, b] = planes;
    write_exr_planes(
        path,
        img.width,
        img.height,
        vec![("R", r), ("G", g), ("B", b), ("valid", valid)],
    )
}

/// Reads an EXR written by [`write_hdr_exr`]. A file without a `valid` channel counts as
/// valid wherever all three channels are finite. A pixel marked valid must hold a radiance:
/// finite, not negative and not subnormal in R, G and B; anything else is an error naming
/// the pixel and the channel, never a sample the fit would take as measured.
pub fn read_hdr_exr(path: &Path) -> Result<HdrImage, ImageIoError> {
    hdr_from_channels(path, read_exr_channels(path)?)
}

/// [`read_hdr_exr`] on any seekable reader (`path` only names the source in errors).
pub fn decode_hdr_exr(
    r: impl std::io::Read + std::io::Seek,
    path: &Path,
) -> Result<HdrImage, ImageIoError> {
    hdr_from_channels(path, decode_exr_channels(r, path)?)
}

fn hdr_from_channels(path: &Path, (w, h, channels): ExrChannels) -> Result<HdrImage, ImageIoError> {
    let find = |name: &str| channels.iter().find(|(n, _)| n == name).map(|(_, v)| v);
    let (r, g, b) = match (find("R"), find("G"), find("B")) {
        (Some(r), Some(g), Some(b)) => (r, g, b),
        _ => {
            return Err(ImageIoError::invalid(
                path,
                "EXR has no R, G and B channels",
                None,
            ))
        }
    };
    let valid_ch = find("valid");
    let n = w as usize * h as usize;
    for (name, v) in [("R", r), ("G", g), ("B", b)]
        .into_iter()
        .chain(valid_ch.map(|v| ("valid", v)))
    {
        if v.len() != n {
            return Err(ImageIoError::invalid(
                path,
                format!("EXR channel {name} holds {} values for {w}x{h}", v.len()),
                None,
            ));
        }
    }
    let mut rgb = Vec::with_capacity(n);
    let mut valid = Vec::with_capacity(n);
    for i in 0..n {
        let px = [r[i], g[i], b[i]];
        let ok = match valid_ch {
            Some(v) => {
                let marked = v[i] > 0.5;
                if marked {
                    if let Some(c) = px
                        .iter()
                        .position(|x| !x.is_finite() || *x < 0.0 || x.is_subnormal())
                    {
                        return Err(ImageIoError::invalid(
                            path,
                            format!(
                                "pixel ({}, {}) is marked valid but its {} sample is {} (not a radiance: NaN, infinite, negative or subnormal)",
                                i % w as usize,
                                i / w as usize,
                                ["R", "G", "B"][c],
                                px[c]
                            ),
                            None,
                        ));
                    }
                }
                marked
            }
            None => px
                .iter()
                .all(|x| x.is_finite() && *x >= 0.0 && !x.is_subnormal()),
        };
        rgb.push(if ok { px } else { [0.0; 3] });
        valid.push(ok);
    }
    HdrImage::from_parts(w, h, rgb, valid)
        .map_err(|e| ImageIoError::invalid(path, "HDR image", Some(Box::new(e))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trips_8_and_16_bit() {
        let dir = tempfile::tempdir().unwrap();
        for (bits, ch) in [(8u8, 3u8), (16, 3), (16, 1), (8, 1)] {
            let max = if bits == 8 { 255u32 } else { 65535 };
            let data: Vec<u16> = (0..5 * 3 * ch as u32)
                .map(|i| (i * 977 % (max + 1)) as u16)
                .collect();
            let img = LdrImage {
                width: 5,
                height: 3,
                channels: ch,
                bit_depth: bits,
                data,
            };
            let p = dir.path().join(format!("f{bits}-{ch}.png"));
            write_png(&p, &img).unwrap();
            assert_eq!(read_png(&p).unwrap(), img);
            assert!(!tmp_path(&p).exists());
        }
    }

    #[test]
    fn hdr_exr_round_trips_with_validity() {
        let dir = tempfile::tempdir().unwrap();
        let img = HdrImage::from_parts(
            2,
            2,
            vec![[1.0, 2.0, 3.0], [0.0; 3], [1e-3, 5e3, 0.5], [7.0, 8.0, 9.0]],
            vec![true, false, true, true],
        )
        .unwrap();
        let p = dir.path().join("x.exr");
        write_hdr_exr(&p, &img).unwrap();
        assert_eq!(read_hdr_exr(&p).unwrap(), img);
    }

    /// Issue 15: a "decompression bomb" is refused from its header, before any pixel memory
    /// is reserved; a pixel marked valid must hold a radiance.
    #[test]
    fn huge_headers_and_nan_marked_valid_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bomb.png");
        for (w, h) in [(40000, 30000), (100000, 100000), (u32::MAX, u32::MAX)] {
            std::fs::write(&p, spherefit_testkit::corpus::png_claiming(w, h, 8, 2)).unwrap();
            let e = read_png(&p).unwrap_err();
            assert_eq!(e.kind(), ErrorKind::Invalid, "{e}");
            assert!(
                e.to_string()
                    .starts_with(&format!("{}: PNG header", p.display())),
                "{e}"
            );
        }
        let x = dir.path().join("nan.exr");
        let mut g = vec![0.5f32; 4];
        g[1] = f32::NAN;
        let ones = vec![1.0f32; 4];
        write_exr_channels(
            &x,
            2,
            2,
            &[("R", &ones), ("G", &g), ("B", &ones), ("valid", &ones)],
        )
        .unwrap();
        let e = read_hdr_exr(&x).unwrap_err();
        assert!(
            e.to_string()
                .contains("pixel (1, 0) is marked valid but its G sample is NaN"),
            "{e}"
        );
        // Marked invalid, the same sample is no error: it is not used.
        let valid = [1.0, 0.0, 1.0, 1.0];
        write_exr_channels(
            &x,
            2,
            2,
            &[("R", &ones), ("G", &g), ("B", &ones), ("valid", &valid)],
        )
        .unwrap();
        assert_eq!(read_hdr_exr(&x).unwrap().valid, [true, false, true, true]);
    }

    #[test]
    fn errors_name_the_file_and_keep_their_kind_and_cause() {
        let e = read_png(Path::new("/nonexistent/frame.png")).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Io);
        assert_eq!(e.path(), Path::new("/nonexistent/frame.png"));
        assert_eq!(e.to_string(), "/nonexistent/frame.png: cannot open");
        let cause = std::error::Error::source(&e).expect("the OS error");
        let io = cause.downcast_ref::<std::io::Error>().unwrap();
        assert_eq!(io.kind(), std::io::ErrorKind::NotFound);

        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("not.png");
        std::fs::write(&p, b"not a png at all").unwrap();
        assert_eq!(read_png(&p).unwrap_err().kind(), ErrorKind::Invalid);
        let two = LdrImage {
            width: 1,
            height: 1,
            channels: 2,
            bit_depth: 8,
            data: vec![0, 0],
        };
        assert_eq!(
            write_png(&p, &two).unwrap_err().kind(),
            ErrorKind::Unsupported
        );
        let short = LdrImage {
            channels: 1,
            data: vec![],
            ..two
        };
        assert_eq!(
            write_png(&p, &short).unwrap_err().kind(),
            ErrorKind::Invalid
        );
    }
}
