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
    let (width, height, interlaced) = {
        let h = reader.info();
        (h.width, h.height, h.interlaced)
    };
    let (ct, depth) = reader.output_color_type();
    let (src_ch, channels) = match ct {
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
    let bit_depth = match depth {
        png::BitDepth::Sixteen => 16u8,
        png::BitDepth::Eight => 8,
        other => {
            return Err(ImageIoError::unsupported(
                path,
                format!("PNG bit depth {other:?}: only 8 or 16"),
            ))
        }
    };
    let n = width as usize * height as usize * channels as usize;
    let bytes = if bit_depth == 16 { 2 } else { 1 };
    let row_bytes = width as usize * src_ch * bytes;
    let mut data = Vec::with_capacity(n);
    // Row by row into the samples (no whole-image byte buffer), the common layouts (every
    // channel kept, 8 or 16 bits) as plain widening copies the compiler vectorises; alpha
    // is dropped sample by sample. An interlaced image is decoded whole first (its rows
    // come pass by pass).
    let mut widen = |row: &[u8]| {
        let Some(row) = row.get(..row_bytes) else {
            return;
        };
        match (bytes, src_ch == channels as usize) {
            (1, true) => data.extend(row.iter().map(|&v| u16::from(v))),
            (2, true) => data.extend(
                row.chunks_exact(2)
                    .map(|b| u16::from_be_bytes([b[0], b[1]])),
            ),
            (1, false) => data.extend(
                row.chunks_exact(src_ch)
                    .flat_map(|px| px[..channels as usize].iter().map(|&v| u16::from(v))),
            ),
            _ => data.extend(row.chunks_exact(src_ch * 2).flat_map(|px| {
                px[..channels as usize * 2]
                    .chunks_exact(2)
                    .map(|b| u16::from_be_bytes([b[0], b[1]]))
            })),
        }
    };
    if interlaced {
        let mut buf = vec![0u8; reader.output_buffer_size()];
        let info = reader
            .next_frame(&mut buf)
            .map_err(|e| png_read_err(path, "PNG image data", e))?;
        for row in buf.chunks(info.line_size.max(1)).take(height as usize) {
            widen(row);
        }
    } else {
        // Until the decoder says the frame is done: after the last row it reads past the
        // rest of the image data, as `next_frame` does.
        while let Some(row) = reader
            .next_row()
            .map_err(|e| png_read_err(path, "PNG image data", e))?
        {
            widen(row.data());
        }
    }
    if data.len() != n {
        return Err(ImageIoError::invalid(
            path,
            format!(
                "PNG image data: {} samples decoded, the header needs {n}",
                data.len()
            ),
            None,
        ));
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
    if n == 0 {
        return Err(ImageIoError::invalid(
            path,
            "image has zero width or height",
            None,
        ));
    }
    for (name, data) in channels {
        if data.len() != n {
            return Err(ImageIoError::invalid(
                path,
                format!("channel {name} holds {} values, size needs {n}", data.len()),
                None,
            ));
        }
    }
    let names: Vec<&str> = channels.iter().map(|(name, _)| *name).collect();
    let w = width as usize;
    write_exr_with(path, width, height, &names, |c, x, y, out| {
        let start = y * w + x;
        out.copy_from_slice(&channels[c].1[start..start + out.len()]);
    })
}

/// Pixels per side of the EXR tiles ([`exr::prelude::Encoding::FAST_LOSSLESS`]: RLE).
const EXR_TILE: usize = 64;

/// Tiles compressed at a time: enough to keep every core busy, few enough that the
/// compressed window stays small (64 tiles of at most 64 KiB).
const EXR_TILES_PER_WINDOW: usize = 64;

/// Writes an EXR of f32 `names` (the file lists them sorted, as EXR requires) with the
/// encoding of [`exr::prelude::Encoding::FAST_LOSSLESS`], taking the samples straight
/// from the caller: `line(channel, x, y, out)` fills `out` with channel `channel`'s
/// (an index into `names`) samples `x..x + out.len()` of row `y`. No plane is copied: each
/// tile is built from `line` and compressed on rayon's pool, a window of tiles at a time,
/// and written in the file's tile order, so the bytes are the same with 1 or N threads
/// and the same as the `exr` crate's own sequential writer.
fn write_exr_with(
    path: &Path,
    width: u32,
    height: u32,
    names: &[&str],
    line: impl Fn(usize, usize, usize, &mut [f32]) + Sync,
) -> Result<(), ImageIoError> {
    use exr::block::chunk::Chunk;
    use exr::block::writer::ChunksWriter;
    use exr::block::UncompressedBlock;
    use exr::prelude::*;
    use rayon::prelude::*;
    if width == 0 || height == 0 {
        return Err(ImageIoError::invalid(
            path,
            "image has zero width or height",
            None,
        ));
    }
    debug_assert_eq!(
        Encoding::FAST_LOSSLESS.blocks,
        Blocks::Tiles(Vec2(EXR_TILE, EXR_TILE))
    );
    // The header the crate's image writer infers for these channels, from a layer whose
    // sample vectors are empty: it only describes the channels.
    let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = names
        .iter()
        .map(|name| AnyChannel::new(*name, FlatSamples::F32(Vec::new())))
        .collect();
    let headers = Image::from_layer(Layer::new(
        (width as usize, height as usize),
        LayerAttributes::default(),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(list),
    ))
    .write()
    .infer_meta_data();
    // The header lists the channels sorted; `order[k]` is the caller's index of the k-th.
    let order: Vec<usize> = headers[0]
        .channels
        .list
        .iter()
        .map(|d| {
            names
                .iter()
                .position(|n| d.name.eq(n))
                .expect("every header channel comes from `names`")
        })
        .collect();
    let line = &line;
    let order = &order;
    write_atomically(path, |w| {
        exr::block::write(w, headers, true, |meta, chunks| {
            let blocks: Vec<_> = meta.enumerate_ordered_header_block_indices().collect();
            let headers = &meta.headers;
            for window in blocks.chunks(EXR_TILES_PER_WINDOW) {
                let compressed: Vec<exr::error::Result<(usize, Chunk)>> = window
                    .par_iter()
                    .map(|&(index, block)| {
                        let data = UncompressedBlock::collect_block_data_from_lines(
                            &headers[0].channels,
                            block,
                            |l| {
                                let mut row = [0f32; EXR_TILE];
                                let row = &mut row[..l.location.sample_count];
                                let (x, y) = (l.location.position.x(), l.location.position.y());
                                line(order[l.location.channel], x, y, row);
                                for (b, v) in l.value.chunks_exact_mut(4).zip(row.iter()) {
                                    b.copy_from_slice(&v.to_ne_bytes());
                                }
                            },
                        );
                        let chunk =
                            UncompressedBlock { index: block, data }.compress_to_chunk(headers)?;
                        Ok((index, chunk))
                    })
                    .collect();
                for c in compressed {
                    let (index, chunk) = c?;
                    chunks.write_chunk(index, chunk)?;
                }
            }
            Ok(())
        })?;
        Ok(())
    })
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
    // Every tile must be of the one resolution level read below. The exr crate trusts a
    // tile's level index (found by fuzz/run.sh, target exr_hdr: a tile of level (0, 16)
    // fails the crate's debug assertion, and without debug assertions its samples are
    // read as level 0's). Nothing spherefit or a camera writes is mip- or rip-mapped.
    // The chunks checked are the ones the offset tables point at, as the decoder below
    // reads them (it keeps a subset of the same entries), not the chunks in file order:
    // a table entry may point at bytes that the in-order scan does not read as a chunk
    // (found by fuzz/run.sh after 3.6 M runs: a tile of level (0, 4) reached that way).
    file.seek(SeekFrom::Start(0))
        .map_err(|e| ImageIoError::io(path, "cannot read", e))?;
    {
        let chunks = exr::block::read(&mut file, false)
            .and_then(|r| r.filter_chunks(false, |_, _, _| true))
            .map_err(exr_err)?;
        for chunk in chunks {
            if let exr::block::chunk::CompressedBlock::Tile(t) =
                chunk.map_err(exr_err)?.compressed_block
            {
                let level = t.coordinates.level_index;
                if level != exr::math::Vec2(0, 0) {
                    return Err(ImageIoError::new(
                        ErrorKind::Unsupported,
                        path,
                        format!(
                            "EXR tile of resolution level ({}, {}): one level only",
                            level.0, level.1
                        ),
                        None,
                    ));
                }
            }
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
    if img.rgb.len() != n || img.valid.len() != n {
        return Err(ImageIoError::invalid(
            path,
            format!(
                "HDR image holds {} pixels and {} validity flags, size needs {n}",
                img.rgb.len(),
                img.valid.len()
            ),
            None,
        ));
    }
    // Straight from the interleaved pixels: no per-channel planes.
    let w = img.width as usize;
    write_exr_with(
        path,
        img.width,
        img.height,
        &["R", "G", "B", "valid"],
        |c, x, y, out| {
            let start = y * w + x;
            let end = start + out.len();
            if c < 3 {
                for (o, p) in out.iter_mut().zip(&img.rgb[start..end]) {
                    *o = p[c];
                }
            } else {
                for (o, &v) in out.iter_mut().zip(&img.valid[start..end]) {
                    *o = v as u8 as f32;
                }
            }
        },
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

    /// Found by `fuzz/run.sh` (target exr_hdr): a tiled EXR with a tile of another
    /// resolution level than the image has. Kept in the fuzz corpus; refused, no panic.
    #[test]
    fn an_exr_tile_of_another_resolution_level_is_refused() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../fuzz/corpus/exr_hdr/tile-level-0-16.exr");
        let bytes = std::fs::read(&path).unwrap();
        let e = decode_hdr_exr(std::io::Cursor::new(bytes), &path).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Unsupported, "{e}");
        assert!(e.to_string().contains("resolution level (0, 16)"), "{e}");
    }

    /// Found by `fuzz/run.sh` (target exr_hdr) after the test above was fixed: the tile of
    /// another level is where an offset table entry points, not where the chunks lie in
    /// file order. Kept in the fuzz corpus; refused, no panic.
    #[test]
    fn an_exr_tile_of_another_level_behind_the_offset_table_is_refused() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../fuzz/corpus/exr_hdr/offset-table-tile-level-0-4.exr");
        let bytes = std::fs::read(&path).unwrap();
        let e = decode_hdr_exr(std::io::Cursor::new(bytes), &path).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Unsupported, "{e}");
        assert!(e.to_string().contains("resolution level (0, 4)"), "{e}");
    }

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

    /// Issue 12 item 6: the EXR writer builds tiles straight from the caller's buffers and
    /// compresses them on rayon's pool; the file must be the bytes the `exr` crate's own
    /// sequential writer makes of the same planes (what this module wrote before), with 1
    /// thread and with 4. 130 × 70 px: partial tiles at the right and bottom edges.
    #[test]
    fn exr_bytes_match_the_crate_writer_with_any_thread_count() {
        use exr::prelude::*;
        let (w, h) = (130usize, 70usize);
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            // Runs of repeats too, so RLE has runs to find.
            if state % 5 == 0 {
                1.0
            } else {
                (state >> 40) as f32 / 1024.0
            }
        };
        let planes: Vec<Vec<f32>> = (0..4)
            .map(|_| (0..w * h).map(|_| next()).collect())
            .collect();
        let names = ["R", "G", "B", "valid"];
        let list: SmallVec<[AnyChannel<FlatSamples>; 4]> = names
            .iter()
            .zip(&planes)
            .map(|(n, p)| AnyChannel::new(*n, FlatSamples::F32(p.clone())))
            .collect();
        let reference = Image::from_layer(Layer::new(
            (w, h),
            LayerAttributes::default(),
            Encoding::FAST_LOSSLESS,
            AnyChannels::sort(list),
        ));
        let mut want = std::io::Cursor::new(Vec::new());
        reference
            .write()
            .non_parallel()
            .to_buffered(&mut want)
            .unwrap();
        let want = want.into_inner();

        let dir = tempfile::tempdir().unwrap();
        let chans: Vec<(&str, &[f32])> = names
            .iter()
            .zip(&planes)
            .map(|(n, p)| (*n, &p[..]))
            .collect();
        for threads in [1, 4] {
            let p = dir.path().join(format!("t{threads}.exr"));
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap()
                .install(|| write_exr_channels(&p, w as u32, h as u32, &chans))
                .unwrap();
            assert!(std::fs::read(&p).unwrap() == want, "{threads} thread(s)");
        }
        // And the HDR writer's interleaved source gives the same file as its planes.
        let img = HdrImage::from_parts(
            w as u32,
            h as u32,
            (0..w * h)
                .map(|i| [planes[0][i], planes[1][i], planes[2][i]])
                .collect(),
            (0..w * h).map(|i| i % 3 != 0).collect(),
        )
        .unwrap();
        let valid: Vec<f32> = img.valid.iter().map(|&v| v as u8 as f32).collect();
        let (a, b) = (dir.path().join("hdr.exr"), dir.path().join("planes.exr"));
        write_hdr_exr(&a, &img).unwrap();
        write_exr_channels(
            &b,
            w as u32,
            h as u32,
            &[
                ("R", &planes[0]),
                ("G", &planes[1]),
                ("B", &planes[2]),
                ("valid", &valid),
            ],
        )
        .unwrap();
        assert!(std::fs::read(&a).unwrap() == std::fs::read(&b).unwrap());
    }

    /// PNG layouts the row decoder widens differently: alpha dropped (8 and 16 bit, grey
    /// and RGB), read back against the samples written.
    #[test]
    fn png_alpha_is_dropped_row_by_row() {
        let dir = tempfile::tempdir().unwrap();
        let (w, h) = (7u32, 5u32);
        for (ct, src, kept, depth) in [
            (png::ColorType::Rgba, 4usize, 3u8, png::BitDepth::Eight),
            (png::ColorType::Rgba, 4, 3, png::BitDepth::Sixteen),
            (png::ColorType::GrayscaleAlpha, 2, 1, png::BitDepth::Eight),
            (png::ColorType::GrayscaleAlpha, 2, 1, png::BitDepth::Sixteen),
        ] {
            let wide = depth == png::BitDepth::Sixteen;
            let samples: Vec<u16> = (0..w * h * src as u32)
                .map(|i| (i * 4099 % if wide { 65536 } else { 256 }) as u16)
                .collect();
            let bytes: Vec<u8> = if wide {
                samples.iter().flat_map(|v| v.to_be_bytes()).collect()
            } else {
                samples.iter().map(|&v| v as u8).collect()
            };
            let p = dir.path().join(format!("a{src}{wide}.png"));
            {
                let f = File::create(&p).unwrap();
                let mut enc = png::Encoder::new(BufWriter::new(f), w, h);
                enc.set_color(ct);
                enc.set_depth(depth);
                let mut wr = enc.write_header().unwrap();
                wr.write_image_data(&bytes).unwrap();
            }
            let want: Vec<u16> = samples
                .chunks_exact(src)
                .flat_map(|px| px[..kept as usize].to_vec())
                .collect();
            let got = read_png(&p).unwrap();
            assert_eq!(
                (got.channels, got.bit_depth),
                (kept, if wide { 16 } else { 8 })
            );
            assert_eq!(got.data, want, "{ct:?} {depth:?}");
        }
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
