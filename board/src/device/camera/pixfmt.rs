//! Camera pixel formats converted to the `u16` grey/RGB samples of a
//! [`spherefit::FrameView`], and the frame's mean level (the brightness that
//! [`crate::device::gate`] compares). Pure functions on byte buffers: no device, no clock.
//!
//! Formats (V4L2 fourccs): `YUYV` (4:2:2, BT.601 limited range → 8-bit RGB), `GREY` (8-bit
//! grey), `RGB3` (8-bit RGB), `Y16 ` (16-bit little-endian grey), 8-bit Bayer `BA81` `GBRG`
//! `GRBG` `RGGB` and 16-bit little-endian Bayer `BYR2` `GB16` `GR16` `RG16`. Bayer is
//! demosaiced per 2×2 cell: every pixel of a cell gets the cell's R, mean G and B (full-size
//! output, chroma and luma at half resolution; no interpolation across cells, so no
//! invented edges). Rows may be padded (`stride` ≥ the packed row length).
//!
//! Guarantees: a conversion either fills `width × height × channels` samples or returns a
//! [`ConvertError`]; it never reads outside `src` and never panics on short or odd input.

use core::fmt;

/// Bayer colour filter layout, named by the 2×2 cell read row by row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cfa {
    /// B G / G R.
    Bggr,
    /// G B / R G.
    Gbrg,
    /// G R / B G.
    Grbg,
    /// R G / G B.
    Rggb,
}

impl Cfa {
    /// Offsets (x, y) of R and B inside the 2×2 cell; the other two are G.
    fn r_b(self) -> ((usize, usize), (usize, usize)) {
        match self {
            Cfa::Bggr => ((1, 1), (0, 0)),
            Cfa::Gbrg => ((0, 1), (1, 0)),
            Cfa::Grbg => ((1, 0), (0, 1)),
            Cfa::Rggb => ((0, 0), (1, 1)),
        }
    }
}

/// A supported camera pixel format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PixelFormat {
    /// YUYV 4:2:2.
    Yuyv,
    /// 8-bit grey.
    Grey,
    /// 8-bit packed RGB.
    Rgb24,
    /// 16-bit little-endian grey.
    Y16,
    /// 8-bit Bayer.
    Bayer8(Cfa),
    /// 16-bit little-endian Bayer.
    Bayer16(Cfa),
}

impl PixelFormat {
    /// All supported formats.
    pub const ALL: [PixelFormat; 12] = [
        PixelFormat::Yuyv,
        PixelFormat::Grey,
        PixelFormat::Rgb24,
        PixelFormat::Y16,
        PixelFormat::Bayer8(Cfa::Bggr),
        PixelFormat::Bayer8(Cfa::Gbrg),
        PixelFormat::Bayer8(Cfa::Grbg),
        PixelFormat::Bayer8(Cfa::Rggb),
        PixelFormat::Bayer16(Cfa::Bggr),
        PixelFormat::Bayer16(Cfa::Gbrg),
        PixelFormat::Bayer16(Cfa::Grbg),
        PixelFormat::Bayer16(Cfa::Rggb),
    ];

    /// The V4L2 fourcc.
    pub fn fourcc(self) -> [u8; 4] {
        *match self {
            PixelFormat::Yuyv => b"YUYV",
            PixelFormat::Grey => b"GREY",
            PixelFormat::Rgb24 => b"RGB3",
            PixelFormat::Y16 => b"Y16 ",
            PixelFormat::Bayer8(Cfa::Bggr) => b"BA81",
            PixelFormat::Bayer8(Cfa::Gbrg) => b"GBRG",
            PixelFormat::Bayer8(Cfa::Grbg) => b"GRBG",
            PixelFormat::Bayer8(Cfa::Rggb) => b"RGGB",
            PixelFormat::Bayer16(Cfa::Bggr) => b"BYR2",
            PixelFormat::Bayer16(Cfa::Gbrg) => b"GB16",
            PixelFormat::Bayer16(Cfa::Grbg) => b"GR16",
            PixelFormat::Bayer16(Cfa::Rggb) => b"RG16",
        }
    }

    /// The format for a fourcc, if supported.
    pub fn from_fourcc(f: [u8; 4]) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.fourcc() == f)
    }

    /// Channels after conversion.
    pub fn channels(self) -> u8 {
        match self {
            PixelFormat::Grey | PixelFormat::Y16 => 1,
            _ => 3,
        }
    }

    /// Bits per sample after conversion.
    pub fn bit_depth(self) -> u8 {
        match self {
            PixelFormat::Y16 | PixelFormat::Bayer16(_) => 16,
            _ => 8,
        }
    }

    /// Bytes of one packed row of `width` pixels.
    pub fn row_bytes(self, width: usize) -> usize {
        width
            * match self {
                PixelFormat::Grey | PixelFormat::Bayer8(_) => 1,
                PixelFormat::Yuyv | PixelFormat::Y16 | PixelFormat::Bayer16(_) => 2,
                PixelFormat::Rgb24 => 3,
            }
    }
}

/// Why a buffer could not be converted.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ConvertError {
    /// The buffer is shorter than `height` rows of `stride` bytes (the last row may be
    /// unpadded).
    Short {
        /// Bytes needed.
        need: usize,
        /// Bytes given.
        got: usize,
    },
    /// `stride` is shorter than a packed row.
    Stride,
    /// YUYV needs an even width, Bayer even width and height.
    OddSize,
    /// Zero width or height.
    Empty,
}

impl fmt::Display for ConvertError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConvertError::Short { need, got } => {
                write!(f, "frame buffer holds {got} bytes, format needs {need}")
            }
            ConvertError::Stride => f.write_str("bytes per line shorter than a row of pixels"),
            ConvertError::OddSize => f.write_str("format needs even frame dimensions"),
            ConvertError::Empty => f.write_str("frame has zero width or height"),
        }
    }
}

impl std::error::Error for ConvertError {}

fn clamp8(v: f32) -> u16 {
    v.round().clamp(0.0, 255.0) as u16
}

/// BT.601 limited-range YCbCr (Y 16..235, C 16..240) to 8-bit RGB.
pub fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u16; 3] {
    let c = 1.164_383_6 * (y as f32 - 16.0);
    let d = u as f32 - 128.0;
    let e = v as f32 - 128.0;
    [
        clamp8(c + 1.596_026_8 * e),
        clamp8(c - 0.391_762_3 * d - 0.812_968 * e),
        clamp8(c + 2.017_232_2 * d),
    ]
}

/// Converts one frame. `dst` is cleared and filled with `width × height × channels` samples,
/// row-major interleaved; returns `(channels, bit_depth)`.
pub fn convert(
    format: PixelFormat,
    src: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    dst: &mut Vec<u16>,
) -> Result<(u8, u8), ConvertError> {
    if width == 0 || height == 0 {
        return Err(ConvertError::Empty);
    }
    let row = format.row_bytes(width);
    if stride < row {
        return Err(ConvertError::Stride);
    }
    let need = stride * (height - 1) + row;
    if src.len() < need {
        return Err(ConvertError::Short {
            need,
            got: src.len(),
        });
    }
    let odd_w = width % 2 != 0;
    let odd_h = height % 2 != 0;
    match format {
        PixelFormat::Yuyv if odd_w => return Err(ConvertError::OddSize),
        PixelFormat::Bayer8(_) | PixelFormat::Bayer16(_) if odd_w || odd_h => {
            return Err(ConvertError::OddSize)
        }
        _ => {}
    }
    let ch = format.channels() as usize;
    dst.clear();
    dst.resize(width * height * ch, 0);
    let rows = |y: usize| &src[y * stride..y * stride + row];
    match format {
        PixelFormat::Grey => {
            for y in 0..height {
                for (d, &s) in dst[y * width..(y + 1) * width].iter_mut().zip(rows(y)) {
                    *d = s as u16;
                }
            }
        }
        PixelFormat::Rgb24 => {
            for y in 0..height {
                for (d, &s) in dst[y * width * 3..(y + 1) * width * 3]
                    .iter_mut()
                    .zip(rows(y))
                {
                    *d = s as u16;
                }
            }
        }
        PixelFormat::Y16 => {
            for y in 0..height {
                let out = &mut dst[y * width..(y + 1) * width];
                for (d, s) in out.iter_mut().zip(rows(y).chunks_exact(2)) {
                    *d = u16::from_le_bytes([s[0], s[1]]);
                }
            }
        }
        PixelFormat::Yuyv => {
            for y in 0..height {
                let out = &mut dst[y * width * 3..(y + 1) * width * 3];
                for (d, s) in out.chunks_exact_mut(6).zip(rows(y).chunks_exact(4)) {
                    let (y0, u, y1, v) = (s[0], s[1], s[2], s[3]);
                    d[..3].copy_from_slice(&yuv_to_rgb(y0, u, v));
                    d[3..].copy_from_slice(&yuv_to_rgb(y1, u, v));
                }
            }
        }
        PixelFormat::Bayer8(cfa) => {
            demosaic(cfa, width, height, dst, |x, y| src[y * stride + x] as u16)
        }
        PixelFormat::Bayer16(cfa) => demosaic(cfa, width, height, dst, |x, y| {
            let i = y * stride + 2 * x;
            u16::from_le_bytes([src[i], src[i + 1]])
        }),
    }
    Ok((format.channels(), format.bit_depth()))
}

/// 2×2-cell demosaic: each pixel of a cell gets (R, mean of the two G, B) of the cell.
fn demosaic(
    cfa: Cfa,
    width: usize,
    height: usize,
    dst: &mut [u16],
    at: impl Fn(usize, usize) -> u16,
) {
    let ((rx, ry), (bx, by)) = cfa.r_b();
    // The two G sites are the cell positions that are neither R nor B.
    let g: Vec<(usize, usize)> = [(0, 0), (1, 0), (0, 1), (1, 1)]
        .into_iter()
        .filter(|&p| p != (rx, ry) && p != (bx, by))
        .collect();
    for cy in (0..height).step_by(2) {
        for cx in (0..width).step_by(2) {
            let r = at(cx + rx, cy + ry);
            let b = at(cx + bx, cy + by);
            let g1 = at(cx + g[0].0, cy + g[0].1) as u32;
            let g2 = at(cx + g[1].0, cy + g[1].1) as u32;
            let gm = (g1 + g2).div_ceil(2) as u16;
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                let i = ((cy + dy) * width + cx + dx) * 3;
                dst[i..i + 3].copy_from_slice(&[r, gm, b]);
            }
        }
    }
}

/// Mean sample value over every `step`-th sample (a cheap brightness measure).
pub fn mean_level(samples: &[u16], step: usize) -> f64 {
    let step = step.max(1);
    let (sum, n) = samples
        .iter()
        .step_by(step)
        .fold((0u64, 0u64), |(s, n), &v| (s + v as u64, n + 1));
    if n == 0 {
        0.0
    } else {
        sum as f64 / n as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fourccs_round_trip() {
        for f in PixelFormat::ALL {
            assert_eq!(PixelFormat::from_fourcc(f.fourcc()), Some(f));
        }
        assert_eq!(PixelFormat::from_fourcc(*b"MJPG"), None);
        assert_eq!(PixelFormat::Y16.fourcc(), *b"Y16 ");
    }

    #[test]
    fn grey_with_padded_stride() {
        // 3×2 frame, stride 4 (one pad byte per row, the last row unpadded).
        static SRC: [u8; 7] = [1, 2, 3, 99, 4, 5, 6];
        let mut out = Vec::new();
        assert_eq!(
            convert(PixelFormat::Grey, &SRC, 3, 2, 4, &mut out),
            Ok((1, 8))
        );
        assert_eq!(out, [1, 2, 3, 4, 5, 6]);
        assert_eq!(
            convert(PixelFormat::Grey, &SRC[..6], 3, 2, 4, &mut out),
            Err(ConvertError::Short { need: 7, got: 6 })
        );
        assert_eq!(
            convert(PixelFormat::Grey, &SRC, 3, 2, 2, &mut out),
            Err(ConvertError::Stride)
        );
    }

    #[test]
    fn rgb24_and_y16() {
        static RGB: [u8; 6] = [10, 20, 30, 40, 50, 60];
        let mut out = Vec::new();
        assert_eq!(
            convert(PixelFormat::Rgb24, &RGB, 2, 1, 6, &mut out),
            Ok((3, 8))
        );
        assert_eq!(out, [10, 20, 30, 40, 50, 60]);
        static Y16: [u8; 4] = [0x34, 0x12, 0xff, 0xff];
        assert_eq!(
            convert(PixelFormat::Y16, &Y16, 2, 1, 4, &mut out),
            Ok((1, 16))
        );
        assert_eq!(out, [0x1234, 0xffff]);
    }

    #[test]
    fn yuyv_black_white_and_colour() {
        // Y=16 black, Y=235 white, U=V=128 neutral; then pure-ish red (BT.601 limited:
        // R=255,G=0,B=0 ↔ Y=81 U=90 V=240).
        static SRC: [u8; 8] = [16, 128, 235, 128, 81, 90, 81, 240];
        let mut out = Vec::new();
        assert_eq!(
            convert(PixelFormat::Yuyv, &SRC, 4, 1, 8, &mut out),
            Ok((3, 8))
        );
        assert_eq!(&out[0..3], &[0, 0, 0]);
        assert_eq!(&out[3..6], &[255, 255, 255]);
        for px in out[6..].chunks(3) {
            assert!(px[0] >= 254 && px[1] <= 1 && px[2] <= 1, "{px:?}");
        }
        assert_eq!(
            convert(PixelFormat::Yuyv, &SRC, 3, 1, 8, &mut out),
            Err(ConvertError::OddSize)
        );
    }

    /// A 4×2 mosaic whose two cells have distinct R, G1, G2, B values.
    fn mosaic(cfa: Cfa) -> [[u16; 4]; 2] {
        // Cell values: (R, G1, G2, B) = (100, 50, 52, 10) and (200, 60, 61, 20).
        let cells = [(100, 50, 52, 10), (200, 60, 61, 20)];
        let mut m = [[0u16; 4]; 2];
        let ((rx, ry), (bx, by)) = cfa.r_b();
        for (c, &(r, g1, g2, b)) in cells.iter().enumerate() {
            let mut gs = [g1, g2].into_iter();
            for (dy, row) in m.iter_mut().enumerate() {
                for dx in 0..2 {
                    row[c * 2 + dx] = if (dx, dy) == (rx, ry) {
                        r
                    } else if (dx, dy) == (bx, by) {
                        b
                    } else {
                        gs.next().unwrap()
                    };
                }
            }
        }
        m
    }

    #[test]
    fn bayer8_and_bayer16_demosaic_every_pattern() {
        for cfa in [Cfa::Bggr, Cfa::Gbrg, Cfa::Grbg, Cfa::Rggb] {
            let m = mosaic(cfa);
            let b8: Vec<u8> = m.iter().flatten().map(|&v| v as u8).collect();
            let b16: Vec<u8> = m
                .iter()
                .flatten()
                .flat_map(|&v| (v * 300).to_le_bytes())
                .collect();
            let mut out = Vec::new();
            assert_eq!(
                convert(PixelFormat::Bayer8(cfa), &b8, 4, 2, 4, &mut out),
                Ok((3, 8))
            );
            for y in 0..2 {
                assert_eq!(
                    &out[(y * 4) * 3..(y * 4) * 3 + 3],
                    &[100, 51, 10],
                    "{cfa:?}"
                );
                assert_eq!(
                    &out[(y * 4 + 3) * 3..(y * 4 + 4) * 3],
                    &[200, 61, 20],
                    "{cfa:?}"
                );
            }
            assert_eq!(
                convert(PixelFormat::Bayer16(cfa), &b16, 4, 2, 8, &mut out),
                Ok((3, 16))
            );
            assert_eq!(&out[..3], &[30000, 15300, 3000], "{cfa:?}");
            assert_eq!(&out[9..12], &[60000, 18150, 6000], "{cfa:?}");
        }
        let mut out = Vec::new();
        assert_eq!(
            convert(PixelFormat::Bayer8(Cfa::Rggb), &[0; 6], 3, 2, 3, &mut out),
            Err(ConvertError::OddSize)
        );
    }

    #[test]
    fn mean_level_subsamples() {
        assert_eq!(mean_level(&[1, 100, 3, 100, 5], 2), 3.0);
        assert_eq!(mean_level(&[], 4), 0.0);
    }
}
