//! The frame gate: which frames a streaming camera may deliver for the current light
//! position and exposure. Pure: the camera hands in each frame's times and mean level; no
//! device, no clock.
//!
//! # What the rules rest on (measured)
//!
//! On the VM test's camera (Debian 6.1 `vivid`, `tests/vm`; `spherefit-vm-probe camera`
//! prints every dequeued frame), frames are stamped on `CLOCK_MONOTONIC`, end-of-frame, at
//! the moment the driver *generated* the frame plus 0.9 frame periods: 35–180 ms *after* the
//! buffer was dequeued at 5 frames/s (`dq_minus_ts_us` −35 000 … −180 000, idle and under two
//! CPU hogs). A stamp is what the driver says, not a measurement: it can be later than the
//! truth (vivid), and a driver whose generator runs behind can stamp earlier than the truth.
//! What the kernel guarantees whatever the driver stamps: `VIDIOC_STREAMOFF` returns every
//! buffer, filled or not, and a driver fills only buffers queued to it, so a buffer queued
//! after a moment holds a frame delivered after it. The same run showed why the old
//! brightness rule (accept when the level is closer to `old × ratio` than to `old`) failed
//! every frame after a ×2 exposure step: vivid's level rose ×1.41 (a third of its samples
//! clipped), an 8-bit camera with gamma 2.2 rises ×1.37; a linear prediction of the level
//! is wrong for exactly the cameras whose response the session recovers.
//!
//! # The rules
//!
//! 1. **Exposure start.** From a `CLOCK_MONOTONIC` stamp: the stamp itself for
//!    start-of-exposure stamps (`V4L2_BUF_FLAG_TSTAMP_SRC_SOE`), the stamp less the exposure
//!    for end-of-frame stamps; but never later than the dequeue time less the exposure (a
//!    frame cannot end after it is delivered: this corrects stamps that run ahead). A stamp
//!    later than its dequeue time also marks the camera's stamps as *ahead* for good.
//! 2. **After rest** (a new position). The camera stops the stream at
//!    [`FrameGate::begin_position`] and restarts it at the next capture, so every frame was
//!    exposed after the restart, which is after the arm came to rest. On top of that a frame
//!    whose estimated start is before the rest time is dropped ([`Stale::BeforeRest`]): a
//!    frame a driver or sensor kept across the restart. The estimate can only be too late
//!    for stamps that run ahead and is then still clamped by rule 1, so this never passes a
//!    frame its stamp shows was taken before; a driver stamping early costs frames until
//!    its stamps pass the rest time (bounded while its stamps advance with time).
//! 3. **After an exposure change.** A frame counts for the new exposure only once it is
//!    known to come after the change ([`Stale::BeforeChange`] until then): its buffer was
//!    queued after the change (the first `buffers − 1` frames dequeued after a change made
//!    while streaming may have been filled before it; after a restart every buffer is
//!    queued anew), or, for a camera whose stamps were never ahead, its estimated exposure
//!    start is at or after the change. Then `lag_frames` more are dropped ([`Stale::Lag`]:
//!    sensors apply a control one or two frames late). So the drops per change are bounded
//!    by `buffers − 1 + lag_frames` whatever the driver stamps.
//! 4. **Level.** After a change by a ratio of at least [`MIN_CHECKED_RATIO`], a frame whose
//!    mean level moved less than [`MIN_LEVEL_RESPONSE`] of the way (in log terms) from the
//!    last frame accepted *at this position* towards the new exposure is still at the old
//!    one ([`Stale::OldBrightness`]): the response only has to be increasing, not linear.
//!    Skipped when either level is outside [`RELIABLE_LEVEL`] or at a new position's first
//!    frame (the light moved: no reference).

/// Below this fraction of full scale a mean is noise-dominated; above the upper one it is
/// clipped: the level check is skipped outside this range.
pub const RELIABLE_LEVEL: (f64, f64) = (0.02, 0.90);

/// Exposure ratios closer to 1 than this are not checked by level (noise would decide).
pub const MIN_CHECKED_RATIO: f64 = 1.25;

/// The fraction of an exposure change's log ratio a frame's level must follow to count as
/// taken at the new exposure. A linear camera follows 1, gamma 2.2 about 0.45, the VM's
/// clipping vivid 0.50 (×2 exposure, ×1.41 level); a frame at the old exposure ≈ 0 (noise:
/// well under 1 % of the level, against 5.6 % at the smallest checked ratio, 1.25).
pub const MIN_LEVEL_RESPONSE: f64 = 0.25;

/// When a frame was taken, as its driver stamps it and as the camera dequeued it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameTime {
    /// The buffer's timestamp in µs, when the driver stamps on `CLOCK_MONOTONIC`.
    pub stamp_us: Option<u64>,
    /// The stamp is the start of exposure (`TSTAMP_SRC_SOE`), else the end of the frame.
    pub soe: bool,
    /// `CLOCK_MONOTONIC` (µs) right after the buffer was dequeued.
    pub dequeued_us: u64,
}

impl FrameTime {
    /// The stamp is later than the dequeue: the driver stamps ahead of the truth.
    pub fn ahead(&self) -> bool {
        self.stamp_us.is_some_and(|s| s > self.dequeued_us)
    }

    /// The exposure's estimated start (rule 1 of the module doc); `None` without a
    /// monotonic stamp.
    pub fn exposure_start_us(&self, exposure_s: f64) -> Option<u64> {
        let x = (exposure_s.max(0.0) * 1e6).ceil() as u64;
        let latest = self.dequeued_us.saturating_sub(x);
        self.stamp_us.map(|s| {
            let start = if self.soe { s } else { s.saturating_sub(x) };
            start.min(latest)
        })
    }
}

/// Why a frame was not delivered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Stale {
    /// Its exposure began before the arm came to rest (rule 2).
    BeforeRest,
    /// Not known to be taken after the exposure change (rule 3).
    BeforeChange,
    /// One of the `lag_frames` after it (rule 3).
    Lag,
    /// Its level has not followed the exposure change (rule 4).
    OldBrightness,
}

/// The gate's decision about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Taken at this position, with the current exposure.
    Accept,
    /// Not, for this reason.
    Drop(Stale),
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    new_exposure: f64,
    at_us: u64,
    /// Frames still to be dequeued that may have been filled before the change.
    queued_before: u32,
    lag_left: u32,
}

/// The rules of the module doc, for one camera.
#[derive(Debug, Clone)]
pub struct FrameGate {
    buffers: u32,
    lag_frames: u32,
    settled_us: Option<u64>,
    pending: Option<Pending>,
    /// (exposure, mean level) of the last frame accepted at this position.
    reference: Option<(f64, f64)>,
    /// A frame of the current stream has been dequeued (so its other buffers may be full).
    streaming: bool,
    stamps_ahead: bool,
}

impl FrameGate {
    /// A gate for a stream of `buffers` mmap buffers that drops `lag_frames` after each
    /// exposure change.
    pub fn new(buffers: u32, lag_frames: u32) -> Self {
        FrameGate {
            buffers: buffers.max(1),
            lag_frames,
            settled_us: None,
            pending: None,
            reference: None,
            streaming: false,
            stamps_ahead: false,
        }
    }

    /// A new position: the camera has stopped its stream (the next capture restarts it),
    /// and the arm came to rest at `settled_us` (`CLOCK_MONOTONIC` µs; `None`: unknown).
    pub fn begin_position(&mut self, settled_us: Option<u64>) {
        self.settled_us = settled_us;
        self.reference = None;
        self.streaming = false;
        if let Some(p) = &mut self.pending {
            // Every buffer is queued anew after the restart.
            p.queued_before = 0;
        }
    }

    /// The exposure was changed to `new` seconds at `at_us` (`CLOCK_MONOTONIC` µs).
    pub fn exposure_changed(&mut self, new: f64, at_us: u64) {
        self.pending = Some(Pending {
            new_exposure: new,
            at_us,
            queued_before: if self.streaming { self.buffers - 1 } else { 0 },
            lag_left: self.lag_frames,
        });
    }

    /// The driver's stamps ran ahead of the dequeue at least once (rule 1).
    pub fn stamps_ahead(&self) -> bool {
        self.stamps_ahead
    }

    /// Rules 1–3 for a frame just dequeued with exposure `exposure_s`: `Err` drops it
    /// before it is even converted.
    pub fn timing(&mut self, t: &FrameTime, exposure_s: f64) -> Result<(), Stale> {
        self.streaming = true;
        self.stamps_ahead |= t.ahead();
        let start = t.exposure_start_us(exposure_s);
        let queued_before = self.pending.as_ref().map_or(0, |p| p.queued_before);
        if let Some(p) = &mut self.pending {
            // Counted whatever becomes of the frame: it was one of the buffers in flight.
            p.queued_before = p.queued_before.saturating_sub(1);
        }
        if let (Some(rest), Some(start)) = (self.settled_us, start) {
            if start < rest {
                return Err(Stale::BeforeRest);
            }
        }
        let trusted = !self.stamps_ahead;
        if let Some(p) = &mut self.pending {
            let by_time = trusted && start.is_some_and(|s| s >= p.at_us);
            if queued_before > 0 && !by_time {
                return Err(Stale::BeforeChange);
            }
            // Known after the change: later frames are too.
            p.queued_before = 0;
            if p.lag_left > 0 {
                p.lag_left -= 1;
                return Err(Stale::Lag);
            }
        }
        Ok(())
    }

    /// Rule 4 for a frame that passed [`FrameGate::timing`], with mean level `mean` of
    /// `max_code` full scale. An accepted frame ends the change and becomes the reference.
    pub fn level(&mut self, mean: f64, max_code: f64, exposure_s: f64) -> Verdict {
        if let (Some(p), Some((ref_exp, ref_mean))) = (&self.pending, self.reference) {
            if looks_like_old(ref_exp, ref_mean, p.new_exposure, mean, max_code) {
                return Verdict::Drop(Stale::OldBrightness);
            }
        }
        self.pending = None;
        self.reference = Some((exposure_s, mean));
        Verdict::Accept
    }
}

/// Whether a frame of mean level `mean` has not followed the change from `ref_exp` (level
/// `ref_mean`) to `new_exp` (rule 4). False (cannot tell) when a level is unreliable or
/// the ratio too close to 1.
pub fn looks_like_old(ref_exp: f64, ref_mean: f64, new_exp: f64, mean: f64, max_code: f64) -> bool {
    let (lo, hi) = (RELIABLE_LEVEL.0 * max_code, RELIABLE_LEVEL.1 * max_code);
    let ratio = new_exp / ref_exp;
    if !(ratio.is_finite() && ratio > 0.0) {
        return false;
    }
    if ratio < MIN_CHECKED_RATIO && ratio > 1.0 / MIN_CHECKED_RATIO {
        return false;
    }
    let reliable = |m: f64| m > lo && m < hi;
    if !reliable(ref_mean) || !reliable(mean) {
        return false;
    }
    // How far the level followed the exposure, as a fraction of its log ratio (negative:
    // the wrong way).
    let followed = (mean / ref_mean).ln() / ratio.ln();
    followed < MIN_LEVEL_RESPONSE
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(stamp: u64, dequeued: u64) -> FrameTime {
        FrameTime {
            stamp_us: Some(stamp),
            soe: false,
            dequeued_us: dequeued,
        }
    }

    #[test]
    fn exposure_start_from_the_stamp_never_after_the_dequeue() {
        // Honest end-of-frame stamp: 20 ms frame ended at 10.015 s, began at 9.995 s.
        assert_eq!(
            at(10_015_000, 10_016_000).exposure_start_us(0.020),
            Some(9_995_000)
        );
        // Start-of-exposure stamp: the stamp is the start.
        let soe = FrameTime {
            soe: true,
            ..at(10_000_000, 10_030_000)
        };
        assert_eq!(soe.exposure_start_us(0.020), Some(10_000_000));
        // vivid (measured): stamped 180 ms after it was dequeued; the dequeue bounds it.
        let vivid = at(7_358_121, 7_209_201);
        assert!(vivid.ahead() && !at(10_015_000, 10_016_000).ahead());
        assert_eq!(vivid.exposure_start_us(0.010), Some(7_199_201));
        // No monotonic stamp: no estimate.
        let none = FrameTime {
            stamp_us: None,
            ..vivid
        };
        assert_eq!(none.exposure_start_us(0.010), None);
    }

    /// Issue 11 item 1: a frame taken before the arm came to rest is dropped, whatever the
    /// exposure does; the frames after it pass.
    #[test]
    fn frames_exposed_before_the_arm_came_to_rest_are_dropped() {
        let mut g = FrameGate::new(4, 2);
        g.begin_position(Some(10_000_000));
        // The frame: stamped 2.7 s before the last step pulse.
        assert_eq!(
            g.timing(&at(7_300_000, 10_050_000), 0.010),
            Err(Stale::BeforeRest)
        );
        // End of frame 10.015 s, 20 ms exposure: began 5 ms before rest.
        assert_eq!(
            g.timing(&at(10_015_000, 10_016_000), 0.020),
            Err(Stale::BeforeRest)
        );
        assert_eq!(g.timing(&at(10_020_000, 10_021_000), 0.020), Ok(()));
        assert_eq!(g.level(50.0, 255.0, 0.020), Verdict::Accept);
        // Unknown rest time: nothing to gate on.
        g.begin_position(None);
        assert_eq!(g.timing(&at(5, 6), 0.010), Ok(()));
    }

    #[test]
    fn exposure_change_while_streaming_waits_for_a_buffer_queued_after_it() {
        // Stamps ahead of the dequeue (vivid): only the queue proves "after".
        let mut g = FrameGate::new(4, 2);
        g.begin_position(Some(0));
        assert_eq!(g.timing(&at(1_180_000, 1_000_000), 0.01), Ok(()));
        assert_eq!(g.level(60.0, 255.0, 0.01), Verdict::Accept);
        assert!(g.stamps_ahead());
        g.exposure_changed(0.02, 1_010_000);
        // The three other buffers may hold frames filled before the change, even though
        // their stamps (and dequeue times) are after it.
        for i in 1..=3u64 {
            let t = at(1_180_000 + i * 200_000, 1_000_000 + i * 200_000);
            assert_eq!(g.timing(&t, 0.02), Err(Stale::BeforeChange), "frame {i}");
        }
        assert_eq!(g.timing(&at(1_980_000, 1_800_000), 0.02), Err(Stale::Lag));
        assert_eq!(g.timing(&at(2_180_000, 2_000_000), 0.02), Err(Stale::Lag));
        assert_eq!(g.timing(&at(2_380_000, 2_200_000), 0.02), Ok(()));
        // vivid's measured levels: ×2 exposure, ×1.41 level (clipping): the new exposure.
        assert_eq!(g.level(85.6, 255.0, 0.02), Verdict::Accept);
    }

    #[test]
    fn trusted_stamps_prove_a_frame_after_the_change_without_waiting_for_the_queue() {
        let mut g = FrameGate::new(4, 1);
        g.begin_position(Some(0));
        assert_eq!(g.timing(&at(1_000_000, 1_001_000), 0.01), Ok(()));
        assert_eq!(g.level(60.0, 255.0, 0.01), Verdict::Accept);
        g.exposure_changed(0.04, 1_005_000);
        // Ended after the change but began before it: not proven.
        assert_eq!(
            g.timing(&at(1_033_000, 1_034_000), 0.04),
            Err(Stale::BeforeChange)
        );
        // Began after it: proven, then one lag frame.
        assert_eq!(g.timing(&at(1_100_000, 1_101_000), 0.04), Err(Stale::Lag));
        assert_eq!(g.timing(&at(1_140_000, 1_141_000), 0.04), Ok(()));
        // Level unchanged: the sensor has not applied it yet.
        assert_eq!(
            g.level(61.0, 255.0, 0.04),
            Verdict::Drop(Stale::OldBrightness)
        );
        assert_eq!(g.timing(&at(1_180_000, 1_181_000), 0.04), Ok(()));
        // Gamma 2.2: ×4 exposure, ×1.88 level.
        assert_eq!(g.level(113.0, 255.0, 0.04), Verdict::Accept);
    }

    #[test]
    fn after_a_restart_every_buffer_is_new_and_the_level_has_no_reference() {
        let mut g = FrameGate::new(4, 2);
        g.begin_position(Some(0));
        assert_eq!(g.timing(&at(1_180_000, 1_000_000), 0.02), Ok(()));
        assert_eq!(g.level(85.0, 255.0, 0.02), Verdict::Accept);
        // Next position, first exposure differs: no queue to wait for, the lag only, and
        // no level comparison with the other position's light.
        g.begin_position(Some(2_000_000));
        g.exposure_changed(0.01, 2_001_000);
        assert_eq!(g.timing(&at(2_200_000, 2_040_000), 0.01), Err(Stale::Lag));
        assert_eq!(g.timing(&at(2_400_000, 2_240_000), 0.01), Err(Stale::Lag));
        assert_eq!(g.timing(&at(2_600_000, 2_440_000), 0.01), Ok(()));
        assert_eq!(g.level(85.0, 255.0, 0.01), Verdict::Accept);
    }

    #[test]
    fn level_check_follows_any_increasing_response_and_skips_what_it_cannot_tell() {
        // The old rule's failure (measured on vivid): ×2 exposure, level 60.5 → 85.6.
        assert!(!looks_like_old(0.01, 60.5, 0.02, 85.6, 255.0));
        assert!(looks_like_old(0.01, 60.5, 0.02, 60.9, 255.0));
        // Decreasing exposure: the level must fall.
        assert!(!looks_like_old(0.02, 85.6, 0.01, 60.5, 255.0));
        assert!(looks_like_old(0.02, 85.6, 0.01, 84.0, 255.0));
        // Moving the wrong way is not the new exposure either.
        assert!(looks_like_old(0.01, 60.0, 0.02, 55.0, 255.0));
        // Clipped or dark reference, or ratio 1.1: cannot tell.
        assert!(!looks_like_old(0.01, 250.0, 0.04, 250.0, 255.0));
        assert!(!looks_like_old(0.01, 1.0, 0.04, 1.0, 255.0));
        assert!(!looks_like_old(0.01, 100.0, 0.011, 100.0, 255.0));
    }
}
