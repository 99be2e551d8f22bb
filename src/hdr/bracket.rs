//! "Sample, hold, solve, merge": one bracket after another into HDR images, recovering the
//! camera response from the first bracket when it is not known beforehand.
//!
//! With a known response every frame folds straight into an [`HdrAccumulator`]. Without
//! one, the first bracket's frames go to a [`ResponseSampler`] and are held (copied, or
//! moved in by [`BracketMerger::push_owned`]) until
//! [`BracketMerger::solve`] recovers the response from them (Debevec–Malik with the
//! caller's sample count and λ); the held frames are then merged in the order they came
//! and dropped, and every later frame folds straight in. This hold is the one place frames
//! are kept: a caller that can read its frames again may cap it
//! ([`BracketMerger::set_hold_limit`]); frames over the cap are sampled only
//! ([`Pushed::SampledOnly`]) and must be pushed again, in order, after the solve.
//!
//! Guarantees: the merge equals pushing the same frames in the same order into an
//! [`HdrAccumulator`] with the solved response (the same bits); [`BracketMerger::finish`]
//! refuses a bracket whose sampled-only frames were not pushed again. Memory: the
//! accumulator, the sampler's per-frame codes, and the held frames (2 bytes per sample).

use super::{HdrAccumulator, HdrError};
use crate::image::{FrameView, HdrImage};
use crate::response::{Response, ResponseSampler};
use alloc::vec::Vec;

/// What [`BracketMerger::push`] did with a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum Pushed {
    /// Folded into the merge (the response is known).
    Merged,
    /// Sampled for the response and held until [`BracketMerger::solve`] merges it.
    Held,
    /// Sampled for the response but not held (over the hold limit): push it again after
    /// [`BracketMerger::solve`].
    SampledOnly,
}

/// A frame held while the response is recovered.
#[derive(Debug, Clone)]
struct HeldFrame {
    width: u32,
    height: u32,
    channels: u8,
    bit_depth: u8,
    data: Vec<u16>,
    exposure_s: f64,
}

/// The response recovery in progress: the sampler, its λ, and the held frames.
#[derive(Debug, Clone)]
struct Recovery {
    sampler: ResponseSampler,
    lambda: f64,
    held: Vec<HeldFrame>,
    held_bytes: usize,
    /// Frames sampled but not held.
    sampled_only: usize,
}

/// Where the response comes from.
#[derive(Debug, Clone)]
enum State {
    Known(Response),
    Recovering(Recovery),
}

/// Merges brackets into HDR images; see the module doc.
#[derive(Debug, Clone)]
pub struct BracketMerger {
    acc: HdrAccumulator,
    state: State,
    /// Sampled-only frames of the solved bracket still to be pushed again.
    owed: usize,
    hold_limit_bytes: usize,
}

impl BracketMerger {
    /// A merger for `width × height` brackets with a known response.
    pub fn new(width: u32, height: u32, response: Response) -> Self {
        BracketMerger {
            acc: HdrAccumulator::new(width, height),
            state: State::Known(response),
            owed: 0,
            hold_limit_bytes: usize::MAX,
        }
    }

    /// A merger that recovers the response from the first bracket: `samples` pixels per
    /// channel and smoothness `lambda` (see [`ResponseSampler::new`],
    /// [`ResponseSampler::solve`]; λ is checked by the solve).
    pub fn recovering(width: u32, height: u32, samples: usize, lambda: f64) -> Self {
        BracketMerger {
            acc: HdrAccumulator::new(width, height),
            state: State::Recovering(Recovery {
                sampler: ResponseSampler::new(width, height, samples),
                lambda,
                held: Vec::new(),
                held_bytes: 0,
                sampled_only: 0,
            }),
            owed: 0,
            hold_limit_bytes: usize::MAX,
        }
    }

    /// Pixels of exactly this colour in any frame are invalid input, for the merge and
    /// the response samples alike (see [`HdrAccumulator::set_invalid_colour`]).
    pub fn set_invalid_colour(&mut self, colour: Option<[u16; 3]>) {
        self.acc.set_invalid_colour(colour);
        if let State::Recovering(r) = &mut self.state {
            r.sampler.set_invalid_colour(colour);
        }
    }

    /// Holds at most `bytes` of frame samples (2 bytes each) while the response is
    /// recovered; later frames are [`Pushed::SampledOnly`]. Default: no limit.
    pub fn set_hold_limit(&mut self, bytes: usize) {
        self.hold_limit_bytes = bytes;
    }

    /// The response in use, once known (given, or solved).
    pub fn response(&self) -> Option<&Response> {
        match &self.state {
            State::Known(r) => Some(r),
            State::Recovering(_) => None,
        }
    }

    /// Frames of the bracket in flight: pushed since the last [`finish`](Self::finish) or
    /// [`discard`](Self::discard), counting a sampled-only frame and its second push once.
    pub fn frames(&self) -> usize {
        let recovering = match &self.state {
            State::Known(_) => 0,
            State::Recovering(r) => r.held.len() + r.sampled_only,
        };
        self.acc.frames() + self.owed + recovering
    }

    /// Adds one frame exposed for `exposure_s` seconds: merged when the response is known,
    /// else sampled and (within the hold limit) held. The frame is not kept otherwise.
    pub fn push(&mut self, frame: &FrameView, exposure_s: f64) -> Result<Pushed, HdrError> {
        let pushed = self.take(frame, exposure_s)?;
        if pushed == Pushed::Held {
            let (w, h, c, b) = (
                frame.width(),
                frame.height(),
                frame.channels(),
                frame.bit_depth(),
            );
            self.hold(w, h, c, b, frame.samples().to_vec(), exposure_s);
        }
        Ok(pushed)
    }

    /// [`push`](Self::push) for a frame the caller gives away (`data`, `width`, `height`,
    /// `channels`, `bit_depth` as for [`FrameView::new_checked`]): a frame that is held
    /// keeps `data` as it is, without the copy `push` makes. The same merge.
    pub fn push_owned(
        &mut self,
        data: Vec<u16>,
        width: u32,
        height: u32,
        channels: u8,
        bit_depth: u8,
        exposure_s: f64,
    ) -> Result<Pushed, HdrError> {
        let view = FrameView::new_checked(&data, width, height, channels, bit_depth)?;
        let pushed = self.take(&view, exposure_s)?;
        if pushed == Pushed::Held {
            self.hold(width, height, channels, bit_depth, data, exposure_s);
        }
        Ok(pushed)
    }

    /// Merges `frame`, or samples it and decides whether it is held (then its bytes are
    /// counted, and the caller stores it with `hold`).
    fn take(&mut self, frame: &FrameView, exposure_s: f64) -> Result<Pushed, HdrError> {
        let r = match &mut self.state {
            State::Known(response) => {
                self.acc.push(frame, exposure_s, response)?;
                self.owed = self.owed.saturating_sub(1);
                return Ok(Pushed::Merged);
            }
            State::Recovering(r) => r,
        };
        r.sampler.add(frame, exposure_s)?;
        let bytes = core::mem::size_of_val(frame.samples());
        if r.held_bytes.saturating_add(bytes) <= self.hold_limit_bytes {
            r.held_bytes += bytes;
            Ok(Pushed::Held)
        } else {
            r.sampled_only += 1;
            Ok(Pushed::SampledOnly)
        }
    }

    /// Stores a frame `take` decided to hold, with its samples `data`.
    fn hold(
        &mut self,
        width: u32,
        height: u32,
        channels: u8,
        bit_depth: u8,
        data: Vec<u16>,
        exposure_s: f64,
    ) {
        if let State::Recovering(r) = &mut self.state {
            r.held.push(HeldFrame {
                width,
                height,
                channels,
                bit_depth,
                data,
                exposure_s,
            });
        }
    }

    /// Recovers the response from the frames sampled so far (if it is not known yet) and
    /// merges the held frames, in order; [`response`](Self::response) is then known.
    /// Frames that were [`Pushed::SampledOnly`] must now be pushed again. On error the
    /// recovery is left as it was.
    pub fn solve(&mut self) -> Result<(), HdrError> {
        let State::Recovering(r) = &self.state else {
            return Ok(());
        };
        let response = r.sampler.solve(r.lambda)?;
        // All held frames in one pass over the accumulators (the same bits as one by one).
        let merged = r
            .held
            .iter()
            .map(|f| {
                FrameView::new_checked(&f.data, f.width, f.height, f.channels, f.bit_depth)
                    .map(|view| (view, f.exposure_s))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(HdrError::from)
            .and_then(|views| self.acc.push_frames(&views, &response));
        if let Err(e) = merged {
            self.acc.reset();
            return Err(e);
        }
        self.owed = r.sampled_only;
        self.state = State::Known(response);
        Ok(())
    }

    /// The merged bracket (solving the response first if needed), then ready for the next
    /// one. Errors if frames sampled for the response were not pushed again.
    pub fn finish(&mut self) -> Result<HdrImage, HdrError> {
        self.solve()?;
        if self.owed > 0 {
            return Err(HdrError::NotMerged(self.owed));
        }
        let image = self.acc.finish();
        self.acc.reset();
        Ok(image)
    }

    /// Abandons the bracket in flight (an abort): its frames are forgotten, and if the
    /// response was still being recovered, so are its samples.
    pub fn discard(&mut self) {
        self.acc.reset();
        self.owed = 0;
        if let State::Recovering(r) = &mut self.state {
            r.sampler.reset();
            r.held.clear();
            r.held_bytes = 0;
            r.sampled_only = 0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::FrameMismatch;
    use crate::response::ResponseError;

    /// A 16×8 ramp through Z = 255·(E·t)^(1/2.2), one frame per exposure.
    fn bracket() -> (u32, u32, Vec<(Vec<u16>, f64)>) {
        let (w, h) = (16u32, 8u32);
        let n = (w * h) as usize;
        let frames = [1.0 / 64.0, 1.0 / 16.0, 1.0 / 4.0, 1.0]
            .iter()
            .map(|&t| {
                let data = (0..n)
                    .flat_map(|i| {
                        let e = libm::exp(-6.0 + 8.0 * i as f64 / n as f64);
                        let z = (255.0 * libm::pow((e * t).min(1.0), 1.0 / 2.2)) as u16;
                        [z, z.saturating_sub(3), z / 2]
                    })
                    .collect();
                (data, t)
            })
            .collect();
        (w, h, frames)
    }

    fn view(d: &[u16], w: u32, h: u32) -> FrameView<'_> {
        FrameView::new_checked(d, w, h, 3, 8).unwrap()
    }

    /// The merger against the flow it replaces: sampler, solve, then an accumulator.
    #[test]
    fn recovering_equals_sample_solve_then_accumulate() {
        let (w, h, frames) = bracket();
        let mut sampler = ResponseSampler::new(w, h, 20);
        for (d, t) in &frames {
            sampler.add(&view(d, w, h), *t).unwrap();
        }
        let response = sampler.solve(10.0).unwrap();
        let mut acc = HdrAccumulator::new(w, h);
        for (d, t) in &frames {
            acc.push(&view(d, w, h), *t, &response).unwrap();
        }
        let want = acc.finish();

        let mut m = BracketMerger::recovering(w, h, 20, 10.0);
        for (d, t) in &frames {
            assert_eq!(m.push(&view(d, w, h), *t).unwrap(), Pushed::Held);
        }
        assert_eq!(m.frames(), frames.len());
        m.solve().unwrap();
        assert_eq!(m.response(), Some(&response));
        assert_eq!(m.finish().unwrap(), want);
        // The next bracket merges straight in with the solved response.
        for (d, t) in &frames {
            assert_eq!(m.push(&view(d, w, h), *t).unwrap(), Pushed::Merged);
        }
        assert_eq!(m.finish().unwrap(), want);

        // A hold limit of two frames: the others are sampled only, pushed again after the
        // solve, and the result is the same bits.
        let mut m = BracketMerger::recovering(w, h, 20, 10.0);
        m.set_hold_limit(2 * frames[0].0.len() * 2);
        let mut again = Vec::new();
        for (i, (d, t)) in frames.iter().enumerate() {
            if m.push(&view(d, w, h), *t).unwrap() == Pushed::SampledOnly {
                again.push(i);
            }
        }
        assert_eq!(again, [2, 3]);
        m.solve().unwrap();
        assert_eq!(m.finish(), Err(HdrError::NotMerged(2)));
        for &i in &again {
            let (d, t) = &frames[i];
            assert_eq!(m.push(&view(d, w, h), *t).unwrap(), Pushed::Merged);
        }
        assert_eq!(m.finish().unwrap(), want);
    }

    #[test]
    fn known_response_merges_and_discard_forgets() {
        let (w, h, frames) = bracket();
        let resp = Response::linear(8);
        let mut acc = HdrAccumulator::new(w, h);
        let mut m = BracketMerger::new(w, h, resp.clone());
        for (d, t) in &frames {
            acc.push(&view(d, w, h), *t, &resp).unwrap();
            assert_eq!(m.push(&view(d, w, h), *t).unwrap(), Pushed::Merged);
        }
        assert_eq!(m.finish().unwrap(), acc.finish());

        // An abandoned first bracket leaves nothing behind: the samples go too.
        let mut m = BracketMerger::recovering(w, h, 20, 10.0);
        m.push(&view(&frames[0].0, w, h), frames[0].1).unwrap();
        m.discard();
        assert_eq!(m.frames(), 0);
        assert_eq!(
            m.solve().err(),
            Some(HdrError::Response(ResponseError::TooFewFrames(0)))
        );
        assert!(m.response().is_none());
        // Bad frames are refused with the response's reason while recovering.
        assert_eq!(
            m.push(&view(&frames[0].0, w, h), 0.0),
            Err(HdrError::Response(ResponseError::Frame(
                FrameMismatch::Exposure(0.0)
            )))
        );
    }
}
