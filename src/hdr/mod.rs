//! Streaming HDR merge: each LDR frame of a bracket folds into per-pixel accumulators as it
//! arrives, so no stack of frames is ever kept.
//!
//! The merge is Debevec–Malik's weighted mean in the log domain: for every pixel and
//! channel, `ln E = Σ_j w(Z_j)·(g(Z_j) − ln t_j) / Σ_j w(Z_j)`, with `g` and `w` from a
//! [`Response`]. The accumulators are two f32 sums per channel (24 bytes per pixel).
//!
//! Guarantees:
//! - Clipped and black codes have weight exactly 0 ([`Response::weight_in`]), so they never
//!   pull a pixel (unlike OpenCV's MergeDebevec, which gives them weight 1: opencv#24966).
//! - A pixel is valid in [`HdrAccumulator::finish`] only if every channel got a positive
//!   weight from at least one frame and the pixel never showed the invalid colour (if one is
//!   set). Invalid pixels carry radiance 0: they are never filled with a guess.
//! - [`HdrAccumulator::push`] validates the frame once, then runs a loop with no allocation
//!   and no per-pixel transcendental: a per-code table of `w` and `w·(g − ln t)` for each
//!   channel is built once per frame (the buffer is reused across frames).
//! - The loop runs over fixed blocks of pixels (boundaries from the image size only), on
//!   rayon's pool with the `parallel` feature; each pixel's sums take the frames in push
//!   order either way, so the bits do not depend on the thread count. A
//!   [`BracketMerger`] merges its held frames in one fused pass (each block takes every
//!   held frame while its accumulators are in cache): the same bits as one push each.
//!
//! Units: exposure times in seconds; radiance in the response's relative units per second
//! (for [`Response::Linear`], full-scale code per second).

mod bracket;

pub use bracket::{BracketMerger, Pushed};

use crate::image::{
    is_invalid_colour, BracketFormat, FrameMismatch, FrameView, HdrImage, ImageError,
};
use crate::response::{Response, ResponseError};
use alloc::vec;
use alloc::vec::Vec;
use core::fmt;

/// Why a frame could not be merged, or (in a [`BracketMerger`]) the response recovered.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum HdrError {
    /// The frame itself is malformed.
    Image(ImageError),
    /// The frame does not fit the bracket (exposure, size, channels, bit depth).
    Frame(FrameMismatch),
    /// Sampling a frame for, or recovering, the camera response failed.
    Response(ResponseError),
    /// Frames were sampled for the response but not held ([`Pushed::SampledOnly`]), and
    /// this many of them were not pushed again after [`BracketMerger::solve`].
    NotMerged(usize),
}

impl From<ImageError> for HdrError {
    fn from(e: ImageError) -> Self {
        HdrError::Image(e)
    }
}

impl From<FrameMismatch> for HdrError {
    fn from(e: FrameMismatch) -> Self {
        HdrError::Frame(e)
    }
}

impl From<ResponseError> for HdrError {
    fn from(e: ResponseError) -> Self {
        HdrError::Response(e)
    }
}

impl fmt::Display for HdrError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HdrError::Image(e) => write!(f, "bad frame: {e}"),
            HdrError::Frame(e) => fmt::Display::fmt(e, f),
            // The response's own message: it already says what failed.
            HdrError::Response(e) => fmt::Display::fmt(e, f),
            HdrError::NotMerged(n) => write!(
                f,
                "{n} frame(s) sampled for the response were not pushed again after the solve"
            ),
        }
    }
}

impl core::error::Error for HdrError {}

/// Entries per channel in the lookup table: every `u16` code, so indexing by a code can
/// never go out of bounds (codes above the frame's maximum stay at weight 0).
const LUT_LEN: usize = 1 << 16;

/// Per-pixel accumulators for one bracket; see the module doc.
#[derive(Debug, Clone)]
pub struct HdrAccumulator {
    width: u32,
    height: u32,
    /// Per pixel: Σw for R, G, B, then Σw·(g − ln t) for R, G, B.
    acc: Vec<[f32; 6]>,
    /// Pixels that showed the invalid colour in some frame.
    masked: Vec<bool>,
    invalid_colour: Option<[u16; 3]>,
    frames: usize,
    /// Channels and bit depth of the first frame since the last reset.
    format: BracketFormat,
    /// Per channel `LUT_LEN` entries of [w, w·(g − ln t)]; allocated on the first push.
    lut: Vec<[f32; 2]>,
}

impl HdrAccumulator {
    /// Accumulators for a `width × height` bracket, all zero.
    pub fn new(width: u32, height: u32) -> Self {
        let n = width as usize * height as usize;
        HdrAccumulator {
            width,
            height,
            acc: vec![[0.0; 6]; n],
            masked: vec![false; n],
            invalid_colour: None,
            frames: 0,
            format: BracketFormat::default(),
            lut: Vec::new(),
        }
    }

    /// Pixels whose samples equal `colour` exactly (grey frames: all three components
    /// equal to the sample) are invalid input: a pixel that shows it in any frame gets
    /// weight 0 in every frame and is invalid in [`finish`](Self::finish). `None` (the
    /// default) turns this off.
    pub fn set_invalid_colour(&mut self, colour: Option<[u16; 3]>) {
        self.invalid_colour = colour;
    }

    /// Folds one frame, exposed for `exposure_s` seconds, into the accumulators. The
    /// frame is not kept. All frames of a bracket must share size, channels and bit
    /// depth, and the bit depth must be the response's.
    pub fn push(
        &mut self,
        frame: &FrameView,
        exposure_s: f64,
        response: &Response,
    ) -> Result<(), HdrError> {
        self.push_frames(&[(*frame, exposure_s)], response)
    }

    /// Folds several frames, in order, into the accumulators: the same bits as pushing them
    /// one after another, but in one pass over the accumulators (each block of pixels takes
    /// every frame while it is in cache). Every frame is checked before any is folded in;
    /// on an error nothing is folded in, but the bracket's format may have been recorded
    /// from the frames before the bad one (callers reset, as [`BracketMerger::solve`]
    /// does).
    pub(crate) fn push_frames(
        &mut self,
        frames: &[(FrameView, f64)],
        response: &Response,
    ) -> Result<(), HdrError> {
        for (frame, exposure_s) in frames {
            self.format.check(
                frame,
                *exposure_s,
                (self.width, self.height),
                Some(response.bit_depth()),
            )?;
        }
        // One table per frame (the buffer is reused when there is one frame).
        let need = frames.len() * 3 * LUT_LEN;
        if self.lut.len() != need {
            self.lut = vec![[0.0; 2]; need];
        }
        for ((frame, t), lut) in frames.iter().zip(self.lut.chunks_exact_mut(3 * LUT_LEN)) {
            build_lut(lut, frame.max_code(), *t, response);
        }
        let (lut, colour) = (&self.lut[..], self.invalid_colour);
        for_blocks(&mut self.acc, &mut self.masked, |start, acc, masked| {
            for ((frame, _), lut) in frames.iter().zip(lut.chunks_exact(3 * LUT_LEN)) {
                let c = frame.channels() as usize;
                let samples = &frame.samples()[start * c..(start + acc.len()) * c];
                fold(acc, masked, samples, frame.channels(), colour, lut);
            }
        });
        self.frames += frames.len();
        Ok(())
    }

    /// Frames folded in since creation or the last [`reset`](Self::reset).
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The merged radiance map so far. A pixel is valid only if every channel got a
    /// positive weight and it never showed the invalid colour; invalid pixels are radiance 0.
    pub fn finish(&self) -> HdrImage {
        let mut out = HdrImage::new(self.width, self.height);
        let (acc, masked) = (&self.acc[..], &self.masked[..]);
        for_blocks(&mut out.rgb, &mut out.valid, |start, rgb, valid| {
            let end = start + rgb.len();
            for ((a, m), (rgb, valid)) in acc[start..end]
                .iter()
                .zip(&masked[start..end])
                .zip(rgb.iter_mut().zip(valid.iter_mut()))
            {
                if *m || !(a[0] > 0.0 && a[1] > 0.0 && a[2] > 0.0) {
                    continue;
                }
                *rgb = [
                    libm::expf(a[3] / a[0]),
                    libm::expf(a[4] / a[1]),
                    libm::expf(a[5] / a[2]),
                ];
                *valid = true;
            }
        });
        out
    }

    /// Clears the accumulators for the next bracket (same size); keeps the invalid colour
    /// and the table buffer.
    pub fn reset(&mut self) {
        self.acc.iter_mut().for_each(|a| *a = [0.0; 6]);
        self.masked.iter_mut().for_each(|m| *m = false);
        self.frames = 0;
        self.format.reset();
    }
}

/// Pixels per block of the merge and of [`HdrAccumulator::finish`]: the accumulators of a
/// block (384 KiB) stay in cache while every frame of a fused push folds in.
const MERGE_BLOCK: usize = 1 << 14;

/// `f(start, a, b)` for every [`MERGE_BLOCK`]-pixel block of two per-pixel slices (`start`:
/// the block's first pixel), on rayon's pool with the `parallel` feature, else in order.
/// Each pixel is computed by one call in the same order of operations either way, so the
/// bits do not depend on the threads (as in [`crate::par`]).
#[cfg(feature = "parallel")]
fn for_blocks<A: Send, B: Send>(
    a: &mut [A],
    b: &mut [B],
    f: impl Fn(usize, &mut [A], &mut [B]) + Sync + Send,
) {
    use rayon::prelude::*;
    a.par_chunks_mut(MERGE_BLOCK)
        .zip(b.par_chunks_mut(MERGE_BLOCK))
        .enumerate()
        .for_each(|(k, (a, b))| f(k * MERGE_BLOCK, a, b));
}

/// `f(start, a, b)` for every [`MERGE_BLOCK`]-pixel block of two per-pixel slices, in order.
#[cfg(not(feature = "parallel"))]
fn for_blocks<A: Send, B: Send>(
    a: &mut [A],
    b: &mut [B],
    f: impl Fn(usize, &mut [A], &mut [B]) + Sync + Send,
) {
    a.chunks_mut(MERGE_BLOCK)
        .zip(b.chunks_mut(MERGE_BLOCK))
        .enumerate()
        .for_each(|(k, (a, b))| f(k * MERGE_BLOCK, a, b));
}

/// Fills one frame's per-code table (`3 × LUT_LEN` entries): channel c's entry z is
/// [w(z), w(z)·(g_c(z) − ln t)], computed in f64 and stored as f32; codes above `max` keep
/// weight 0.
fn build_lut(lut: &mut [[f32; 2]], max: u16, t: f64, response: &Response) {
    let ln_t = libm::log(t);
    for c in 0..3 {
        let table = &mut lut[c * LUT_LEN..c * LUT_LEN + max as usize + 1];
        for (z, e) in table.iter_mut().enumerate() {
            let w = response.weight_in(c, z as u16);
            let g = response.log_exposure(c, z as u16) as f64;
            *e = if w > 0.0 {
                [w, (w as f64 * (g - ln_t)) as f32]
            } else {
                [0.0, 0.0]
            };
        }
    }
}

/// Folds one frame's `samples` of a run of pixels into their accumulators `acc` and
/// invalid-colour flags `masked` (the same pixels), through its table `lut`.
fn fold(
    acc: &mut [[f32; 6]],
    masked: &mut [bool],
    samples: &[u16],
    channels: u8,
    colour: Option<[u16; 3]>,
    lut: &[[f32; 2]],
) {
    // Views of exactly LUT_LEN entries (the table holds 3 × LUT_LEN): indexing them with a
    // u16 code needs no bounds check.
    let (l0, rest) = lut.split_at(LUT_LEN);
    let (l1, l2) = rest.split_at(LUT_LEN);
    let l2 = &l2[..LUT_LEN];
    match (channels, colour) {
        (3, None) => {
            for (px, a) in samples.chunks_exact(3).zip(acc.iter_mut()) {
                let r = l0[px[0] as usize];
                let g = l1[px[1] as usize];
                let b = l2[px[2] as usize];
                a[0] += r[0];
                a[1] += g[0];
                a[2] += b[0];
                a[3] += r[1];
                a[4] += g[1];
                a[5] += b[1];
            }
        }
        (1, None) => {
            for (&v, a) in samples.iter().zip(acc.iter_mut()) {
                let e = l0[v as usize];
                a[0] += e[0];
                a[1] += e[0];
                a[2] += e[0];
                a[3] += e[1];
                a[4] += e[1];
                a[5] += e[1];
            }
        }
        (c, colour) => {
            // Slower path: the invalid-colour test per pixel (or a future channel count).
            let c = c as usize;
            for ((px, a), m) in samples
                .chunks_exact(c)
                .zip(acc.iter_mut())
                .zip(masked.iter_mut())
            {
                if let Some(colour) = colour {
                    if is_invalid_colour(px, colour) {
                        *m = true;
                    }
                }
                if *m {
                    continue;
                }
                let (r, g, b) = if c == 3 {
                    (l0[px[0] as usize], l1[px[1] as usize], l2[px[2] as usize])
                } else {
                    let e = l0[px[0] as usize];
                    (e, e, e)
                };
                a[0] += r[0];
                a[1] += g[0];
                a[2] += b[0];
                a[3] += r[1];
                a[4] += g[1];
                a[5] += b[1];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::XorShift64;

    /// f32 accumulation of a handful of frames against an f64 reference: a few ulps.
    const TOL_REL_FAST_VS_NAIVE: f64 = 1e-5;

    /// The scalar reference: Debevec's formula per pixel, in f64, straight from the response.
    fn naive(frames: &[(Vec<u16>, f64)], n: usize, resp: &Response) -> Vec<Option<[f64; 3]>> {
        (0..n)
            .map(|i| {
                let mut out = [0.0; 3];
                for (c, o) in out.iter_mut().enumerate() {
                    let (mut sw, mut swg) = (0.0, 0.0);
                    for (data, t) in frames {
                        let z = data[i * 3 + c];
                        let w = resp.weight_in(c, z) as f64;
                        sw += w;
                        swg += w * (resp.log_exposure(c, z) as f64 - libm::log(*t));
                    }
                    if sw <= 0.0 {
                        return None;
                    }
                    *o = libm::exp(swg / sw);
                }
                Some(out)
            })
            .collect()
    }

    #[test]
    fn fast_path_matches_naive_reference() {
        let (w, h) = (17u32, 5u32);
        let n = (w * h) as usize;
        let mut rng = XorShift64::new(7);
        let resp = Response::linear(12);
        let frames: Vec<(Vec<u16>, f64)> = [0.01, 0.04, 0.16]
            .iter()
            .map(|&t| ((0..n * 3).map(|_| rng.below(4096) as u16).collect(), t))
            .collect();
        let mut acc = HdrAccumulator::new(w, h);
        for (d, t) in &frames {
            let f = FrameView::new_checked(d, w, h, 3, 12).unwrap();
            acc.push(&f, *t, &resp).unwrap();
        }
        assert_eq!(acc.frames(), 3);
        let img = acc.finish();
        for (i, r) in naive(&frames, n, &resp).iter().enumerate() {
            match r {
                None => assert!(!img.valid[i] && img.rgb[i] == [0.0; 3]),
                Some(r) => {
                    assert!(img.valid[i]);
                    for (c, &want) in r.iter().enumerate() {
                        let rel = (img.rgb[i][c] as f64 - want).abs() / want;
                        assert!(rel < TOL_REL_FAST_VS_NAIVE, "pixel {i} c {c}: {rel}");
                    }
                }
            }
        }
    }

    /// The fused multi-frame push is the same bits as one push per frame, over several
    /// merge blocks, on the fast (RGB, grey) and the invalid-colour paths.
    #[test]
    fn fused_push_equals_frame_by_frame() {
        let (w, h) = (181u32, 100u32); // 18100 px: two merge blocks, the last one partial
        let n = (w * h) as usize;
        let mut rng = XorShift64::new(11);
        let resp = Response::linear(8);
        for (channels, colour) in [(3u8, None), (1, None), (3, Some([0, 0, 255]))] {
            let frames: Vec<(Vec<u16>, f64)> = [0.01, 0.05, 0.2, 1.0]
                .iter()
                .map(|&t| {
                    let d = (0..n * channels as usize)
                        .map(|i| match colour {
                            Some(c) if (i / 3) % 31 == 0 => c[i % 3],
                            _ => rng.below(256) as u16,
                        })
                        .collect();
                    (d, t)
                })
                .collect();
            let views: Vec<(FrameView, f64)> = frames
                .iter()
                .map(|(d, t)| (FrameView::new_checked(d, w, h, channels, 8).unwrap(), *t))
                .collect();
            let mut one = HdrAccumulator::new(w, h);
            let mut all = HdrAccumulator::new(w, h);
            one.set_invalid_colour(colour);
            all.set_invalid_colour(colour);
            for (v, t) in &views {
                one.push(v, *t, &resp).unwrap();
            }
            all.push_frames(&views, &resp).unwrap();
            assert_eq!(all.frames(), views.len());
            let (a, b) = (one.finish(), all.finish());
            assert!(a.valid.iter().any(|v| *v));
            assert_eq!(colour.is_some(), a.valid.iter().any(|v| !*v));
            assert_eq!(a, b, "channels {channels}, colour {colour:?}");
        }
    }

    #[test]
    fn clipped_everywhere_is_invalid_and_zero() {
        let resp = Response::linear(8);
        let data = [255u16, 255, 255, 100, 255, 100, 0, 0, 0];
        let f = FrameView::new_checked(&data, 3, 1, 3, 8).unwrap();
        let mut acc = HdrAccumulator::new(3, 1);
        acc.push(&f, 1.0, &resp).unwrap();
        acc.push(&f, 2.0, &resp).unwrap();
        let img = acc.finish();
        assert_eq!(img.valid, [false, false, false]);
        assert_eq!(img.rgb, [[0.0; 3]; 3]);
    }

    #[test]
    fn invalid_colour_masks_pixel_in_all_frames() {
        let resp = Response::linear(8);
        let a = [0u16, 0, 255, 100, 100, 100];
        let b = [100u16, 100, 100, 50, 50, 50];
        let mut acc = HdrAccumulator::new(2, 1);
        acc.set_invalid_colour(Some([0, 0, 255]));
        acc.push(&FrameView::new_checked(&b, 2, 1, 3, 8).unwrap(), 1.0, &resp)
            .unwrap();
        acc.push(&FrameView::new_checked(&a, 2, 1, 3, 8).unwrap(), 2.0, &resp)
            .unwrap();
        let img = acc.finish();
        assert_eq!(img.valid, [false, true]);
        acc.reset();
        assert_eq!(acc.frames(), 0);
        assert_eq!(acc.finish().valid, [false, false]);
    }

    #[test]
    fn rejects_mismatched_frames() {
        let resp = Response::linear(8);
        let d = [10u16; 6];
        let mut acc = HdrAccumulator::new(2, 1);
        let f = FrameView::new_checked(&d, 1, 2, 3, 8).unwrap();
        assert!(matches!(
            acc.push(&f, 1.0, &resp),
            Err(HdrError::Frame(FrameMismatch::Size { .. }))
        ));
        let f = FrameView::new_checked(&d, 2, 1, 3, 8).unwrap();
        assert_eq!(
            acc.push(&f, 0.0, &resp),
            Err(HdrError::Frame(FrameMismatch::Exposure(0.0)))
        );
        assert!(matches!(
            acc.push(&f, 1.0, &Response::linear(16)),
            Err(HdrError::Frame(FrameMismatch::BitDepth { .. }))
        ));
        let g = FrameView::new_checked(&d[..2], 2, 1, 1, 8).unwrap();
        acc.push(&f, 1.0, &resp).unwrap();
        assert!(matches!(
            acc.push(&g, 1.0, &resp),
            Err(HdrError::Frame(FrameMismatch::Channels { .. }))
        ));
    }
}
