//! Image views and owned HDR images.
//!
//! [`FrameView`] is the raw, borrowed view of one camera frame (an LDR exposure): interleaved
//! samples as `u16` whatever the bit depth, so 8-bit and 16-bit cameras share one path.
//! [`FrameView::new_checked`] validates dimensions, channel count and buffer length once;
//! after that no accessor panics.
//!
//! [`HdrImage`] is the owned result of a merge: linear radiance in f32 RGB plus a validity
//! flag per pixel. An invalid pixel carries no radiance: it is never filled with a guess.
//!
//! Also here, for the stages that read brackets of frames (the merge and the response
//! sampler): the checks they share ([`FrameMismatch`]) and the invalid-colour test.

use alloc::vec;
use alloc::vec::Vec;
use core::fmt;

/// Why a frame or image could not be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ImageError {
    /// Width or height is zero.
    Empty,
    /// Channel count other than 1 (grey) or 3 (RGB).
    Channels(u8),
    /// Bit depth other than 1..=16.
    BitDepth(u8),
    /// The buffer holds `got` samples, the dimensions need `need`.
    Length {
        /// Samples needed (width × height × channels).
        need: usize,
        /// Samples given.
        got: usize,
    },
    /// Two images that must match in size do not.
    SizeMismatch,
}

impl fmt::Display for ImageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImageError::Empty => write!(f, "image has zero width or height"),
            ImageError::Channels(c) => write!(f, "{c} channels: only 1 (grey) or 3 (RGB)"),
            ImageError::BitDepth(b) => write!(f, "bit depth {b}: only 1..=16"),
            ImageError::Length { need, got } => {
                write!(f, "buffer holds {got} samples, dimensions need {need}")
            }
            ImageError::SizeMismatch => write!(f, "image sizes do not match"),
        }
    }
}

impl core::error::Error for ImageError {}

/// How a frame does not fit the bracket it is added to: the checks the HDR merge and the
/// response sampler share ([`crate::hdr::HdrError::Frame`],
/// [`crate::response::ResponseError::Frame`]).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum FrameMismatch {
    /// Exposure time not finite or not > 0 (seconds).
    Exposure(f64),
    /// The frame's size differs from the bracket's.
    Size {
        /// (width, height) expected.
        expected: (u32, u32),
        /// (width, height) of the frame.
        got: (u32, u32),
    },
    /// The frame's channel count differs from earlier frames of the bracket.
    Channels {
        /// Channels of the first frame.
        expected: u8,
        /// Channels of this frame.
        got: u8,
    },
    /// The frame's bit depth differs from the response's or from earlier frames.
    BitDepth {
        /// Bit depth expected.
        expected: u8,
        /// Bit depth of the frame.
        got: u8,
    },
}

impl fmt::Display for FrameMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameMismatch::Exposure(t) => write!(f, "exposure time {t} s: must be finite and > 0"),
            FrameMismatch::Size { expected, got } => write!(
                f,
                "frame is {}x{}, expected {}x{}",
                got.0, got.1, expected.0, expected.1
            ),
            FrameMismatch::Channels { expected, got } => {
                write!(f, "frame has {got} channels, earlier frames {expected}")
            }
            FrameMismatch::BitDepth { expected, got } => {
                write!(f, "frame is {got}-bit, expected {expected}-bit")
            }
        }
    }
}

impl core::error::Error for FrameMismatch {}

/// The format the frames of one bracket share: channels and bit depth fixed by the first
/// frame accepted since the last reset.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct BracketFormat {
    first: Option<(u8, u8)>,
}

impl BracketFormat {
    /// Checks one frame exposed for `exposure_s` seconds, in this order: the exposure (finite
    /// and > 0), the size against `size`, the bit depth against `bit_depth` (a response's,
    /// if there is one), then channels and bit depth against the first frame. The first
    /// frame that passes fixes the format.
    pub(crate) fn check(
        &mut self,
        frame: &FrameView,
        exposure_s: f64,
        size: (u32, u32),
        bit_depth: Option<u8>,
    ) -> Result<(), FrameMismatch> {
        if !(exposure_s.is_finite() && exposure_s > 0.0) {
            return Err(FrameMismatch::Exposure(exposure_s));
        }
        let got = (frame.width(), frame.height());
        if got != size {
            return Err(FrameMismatch::Size {
                expected: size,
                got,
            });
        }
        let (channels, depth) = (frame.channels(), frame.bit_depth());
        if let Some(expected) = bit_depth.filter(|&b| b != depth) {
            return Err(FrameMismatch::BitDepth {
                expected,
                got: depth,
            });
        }
        if let Some((c, b)) = self.first {
            if c != channels {
                return Err(FrameMismatch::Channels {
                    expected: c,
                    got: channels,
                });
            }
            if b != depth {
                return Err(FrameMismatch::BitDepth {
                    expected: b,
                    got: depth,
                });
            }
        }
        self.first = Some((channels, depth));
        Ok(())
    }

    /// (channels, bit depth) of the first frame since the last reset.
    pub(crate) fn first(&self) -> Option<(u8, u8)> {
        self.first
    }

    /// Forgets the first frame's format (a new bracket).
    pub(crate) fn reset(&mut self) {
        self.first = None;
    }
}

/// True if pixel `px` (its interleaved samples) equals the invalid colour (a grey pixel
/// matches when all three components equal its sample).
#[inline]
pub(crate) fn is_invalid_colour(px: &[u16], colour: [u16; 3]) -> bool {
    match px {
        [r, g, b] => [*r, *g, *b] == colour,
        [v] => *v == colour[0] && *v == colour[1] && *v == colour[2],
        _ => false,
    }
}

/// A borrowed, validated camera frame: `width × height × channels` interleaved samples,
/// row-major, each in `0..=max_code()`.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    data: &'a [u16],
    width: u32,
    height: u32,
    channels: u8,
    bit_depth: u8,
}

impl<'a> FrameView<'a> {
    /// Checks the dimensions against the buffer once. Samples above `max_code()` are not
    /// rejected here (a camera may pad); consumers treat them as clipped.
    pub fn new_checked(
        data: &'a [u16],
        width: u32,
        height: u32,
        channels: u8,
        bit_depth: u8,
    ) -> Result<Self, ImageError> {
        if width == 0 || height == 0 {
            return Err(ImageError::Empty);
        }
        if channels != 1 && channels != 3 {
            return Err(ImageError::Channels(channels));
        }
        if bit_depth == 0 || bit_depth > 16 {
            return Err(ImageError::BitDepth(bit_depth));
        }
        let need = width as usize * height as usize * channels as usize;
        if data.len() != need {
            return Err(ImageError::Length {
                need,
                got: data.len(),
            });
        }
        Ok(FrameView {
            data,
            width,
            height,
            channels,
            bit_depth,
        })
    }
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// 1 (grey) or 3 (RGB).
    pub fn channels(&self) -> u8 {
        self.channels
    }
    /// Bits per sample (8 for 8-bit cameras, 10/12/16 for raw and Y16).
    pub fn bit_depth(&self) -> u8 {
        self.bit_depth
    }
    /// Largest code a sample can take: `2^bit_depth − 1`.
    pub fn max_code(&self) -> u16 {
        ((1u32 << self.bit_depth) - 1) as u16
    }
    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }
    /// All samples, interleaved.
    pub fn samples(&self) -> &'a [u16] {
        self.data
    }
    /// The RGB codes of pixel `index` (grey frames repeat their one channel), or `None`
    /// past the end.
    pub fn rgb(&self, index: usize) -> Option<[u16; 3]> {
        if self.channels == 3 {
            let s = self.data.get(index * 3..index * 3 + 3)?;
            Some([s[0], s[1], s[2]])
        } else {
            let v = *self.data.get(index)?;
            Some([v, v, v])
        }
    }
}

/// Radiance looked up by pixel, in the coordinates of a whole frame: a whole
/// [`HdrImage`], or the parts of one that a caller kept (the board keeps, per light, only the
/// regions its calibration and fit read). The light and mask stages read pixels through
/// this, so they give the same results on a part as on the whole frame wherever the part
/// holds every pixel they read, and say so where it does not.
pub trait HdrPixels {
    /// The whole frame's width and height: the coordinates [`HdrPixels::get`] takes.
    fn frame_size(&self) -> (u32, u32);
    /// Radiance and validity of pixel (column `x`, row `y`); `None` outside the frame or
    /// where the pixel is not held.
    fn get(&self, x: u32, y: u32) -> Option<([f32; 3], bool)>;
    /// The channel mean `(r + g + b) / 3` (f32, in that order) and validity; `None` as for
    /// [`HdrPixels::get`]. A holder may keep only this for some regions.
    fn mean(&self, x: u32, y: u32) -> Option<(f32, bool)> {
        self.get(x, y).map(|(c, v)| (channel_mean(c), v))
    }
}

/// `(r + g + b) / 3` in f32, the luminance the light and mask stages use.
pub fn channel_mean(c: [f32; 3]) -> f32 {
    (c[0] + c[1] + c[2]) / 3.0
}

impl HdrPixels for HdrImage {
    fn frame_size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
    fn get(&self, x: u32, y: u32) -> Option<([f32; 3], bool)> {
        let i = self.index(x, y)?;
        Some((*self.rgb.get(i)?, *self.valid.get(i)?))
    }
}

/// Linear radiance, f32 RGB, with a validity flag per pixel. Row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct HdrImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Radiance per pixel (relative units unless a stage says otherwise); zero where invalid.
    pub rgb: Vec<[f32; 3]>,
    /// False where no exposure gave a usable sample (clipped or black in all of them).
    pub valid: Vec<bool>,
}

impl HdrImage {
    /// An all-invalid image of the given size.
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        HdrImage {
            width,
            height,
            rgb: vec![[0.0; 3]; n],
            valid: vec![false; n],
        }
    }
    /// Builds an image from parts, checking that their lengths agree with the size.
    pub fn from_parts(
        width: u32,
        height: u32,
        rgb: Vec<[f32; 3]>,
        valid: Vec<bool>,
    ) -> Result<Self, ImageError> {
        let n = width as usize * height as usize;
        if n == 0 {
            return Err(ImageError::Empty);
        }
        if rgb.len() != n {
            return Err(ImageError::Length {
                need: n,
                got: rgb.len(),
            });
        }
        if valid.len() != n {
            return Err(ImageError::Length {
                need: n,
                got: valid.len(),
            });
        }
        Ok(HdrImage {
            width,
            height,
            rgb,
            valid,
        })
    }
    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.rgb.len()
    }
    /// Row-major index of pixel (column `x`, row `y`), or `None` outside the image.
    pub fn index(&self, x: u32, y: u32) -> Option<usize> {
        (x < self.width && y < self.height).then(|| y as usize * self.width as usize + x as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_view_checks_length_once() {
        let buf = [0u16; 12];
        assert!(FrameView::new_checked(&buf, 2, 2, 3, 8).is_ok());
        assert_eq!(
            FrameView::new_checked(&buf, 3, 2, 3, 8).unwrap_err(),
            ImageError::Length { need: 18, got: 12 }
        );
        assert_eq!(
            FrameView::new_checked(&buf, 2, 2, 2, 8).unwrap_err(),
            ImageError::Channels(2)
        );
        let f = FrameView::new_checked(&buf[..4], 2, 2, 1, 16).unwrap();
        assert_eq!(f.max_code(), 65535);
        assert_eq!(f.rgb(3), Some([0, 0, 0]));
        assert_eq!(f.rgb(4), None);
    }
}
