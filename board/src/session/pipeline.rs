//! The one pipeline: what the rig does while it captures and what replay does with a
//! recording, stage by stage, per light position.
//!
//! ```text
//! once:                 arm.home (State::Homing)
//! for each position k:  arm.move_to → camera.begin_position(k)
//!                       → for each exposure: camera.set_exposure, capture
//!                        └─ each frame: journal.write_frame + HDR accumulators (streaming)
//!                       journal.commit_position (the position is safe from here on)
//!                       HDR_k → OUT/hdr/light-NN.exr → lights stage → fit.update → Event::Fit
//! at the end:           outputs (OUT/material.json, weights, references, residuals)
//! ```
//!
//! The devices ([`Camera`], [`Arm`]) and the [`Journal`] are plugged in by the caller: V4L2 +
//! GRBL/GPIO + a [`RecordingWriter`] on the rig; a recording's replay devices + [`NoJournal`]
//! in `spherefit replay`. The pipeline never asks which it has.
//!
//! Streaming, with one documented exception: when the response must be recovered
//! ([`ResponsePlan::Recover`]), the first position's bracket is held in memory until the
//! response is solved from it, then merged and dropped. Every later frame folds straight
//! into the accumulators and is not kept.
//!
//! Per light, the merged HDR is kept whole only until the layout is known; from then on
//! only the regions the layout reads ([`LightFrame`]: target, balls, gray card, grown by
//! [`crate::session::CROP_MARGIN_PX`]), which is what rebuilds (recalibration, refit) and
//! the masks read. The whole frames are on disk (`OUT/hdr/`), never in memory.

use std::path::{Path, PathBuf};

use super::select::selection_json;
use spherefit::fit::{Estimate, FitConfig, Fitter, Selection};
use spherefit::hdr::BracketMerger;
use spherefit::lights::Light;
use spherefit::response::Response;
use spherefit::HdrImage;

use crate::device::{is_interrupted, Arm, Camera, DeviceError, Frame, FrameData};
use crate::session::{
    detect_layout, Control, Event, FrameProblem, Layout, LightFrame, Observer, SessionError, State,
};
use crate::storage::imageio;
use crate::storage::{
    light_dir, write_fit_history, write_response_csv, AdaptivePlan, Choice, FitUpdate,
    FitUpdateKind, Header, RecordingWriter,
};

mod adaptive;
pub use adaptive::{Decision, Scored};

/// How the camera response is obtained.
#[derive(Debug, Clone, PartialEq)]
pub enum ResponsePlan {
    /// Linear (raw sensors, linear 16-bit): no recovery.
    Linear,
    /// Debevec–Malik recovery from the first position's bracket.
    Recover {
        /// Smoothness weight λ.
        lambda: f64,
        /// Samples per channel.
        samples: usize,
    },
    /// A response known beforehand (e.g. from `spherefit hdr` on a calibration bracket).
    Given(Response),
}

impl ResponsePlan {
    /// The default for a camera: recovery for 8-bit (and other ≤ 10-bit) codes, linear
    /// above, where codes are raw sensor values.
    pub fn default_for(bit_depth: u8) -> Self {
        if bit_depth <= spherefit::response::MAX_TABLE_BITS {
            ResponsePlan::Recover {
                lambda: DEFAULT_LAMBDA,
                samples: DEFAULT_SAMPLES,
            }
        } else {
            ResponsePlan::Linear
        }
    }
}

/// Attached-shadow threshold of the masks written to `OUT/masks/` (n·l ≤ this is shadow);
/// the fit uses the same 0.05 (`spherefit::fit`).
pub const MASK_SHADOW_COS: f64 = 0.05;

/// The rebuild after a fixed plan's last position (the layout moved at all) starts the fit
/// from the last estimate's BRDFs ([`Fitter::warm_start`]), as an incremental update would,
/// when the layout moved by less than this many pixels (every circle's centre and radius);
/// every other rebuild starts from the initialisation. Warm-starting every rebuild was
/// measured to lock in a poor early estimate: on the 640×480 marble, noise seed 2, a rebuild
/// at the fourth light started from the estimate of two lights and the material came out
/// wrong (ρd error 4.5 against 0.006 from the initialisation).
pub const WARM_REBUILD_PX: f64 = 1.0;

/// Default Debevec–Malik smoothness (see [`spherefit::response::DEFAULT_LAMBDA`]).
pub const DEFAULT_LAMBDA: f64 = spherefit::response::DEFAULT_LAMBDA;
/// Default samples per channel for response recovery. Measured on the synthetic `stripes`
/// scene at 1280×960 (λ = 10, bracket 1/500, 1/160, 1/40, 1/8 s), worst |Δg| (R, G, B) over
/// codes 20..236 after the best offset: 0.63, 0.89, 0.74% with 150 samples; 0.55, 0.37,
/// 0.45% with 300; 0.20, 0.22, 0.44% with 1000. The sampler then keeps 32k candidate
/// pixels: 192 KiB of codes per 8-bit RGB frame.
pub const DEFAULT_SAMPLES: usize = 1000;

/// What to capture and how.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Arm positions, in capture order; with [`Plan::adaptive`], the opening positions
    /// (the same list as its `opening`).
    pub positions: Vec<f64>,
    /// Each position after the opening ones chosen by the fit's predicted uncertainty
    /// (`[session] plan = "adaptive"`), up to `max_positions`; `None`: `positions` is the
    /// whole plan.
    pub adaptive: Option<AdaptivePlan>,
    /// The bracket at every position, seconds.
    pub exposures_s: Vec<f64>,
    /// Camera response.
    pub response: ResponsePlan,
    /// The fit (materials, model, iterations).
    pub fit: FitConfig,
}

impl Plan {
    /// Checks the plan against the camera before any device moves: positions and
    /// exposures present, and a bracket that can give the response (recovery needs at least
    /// two distinct exposures).
    pub fn check(&self, bit_depth: u8) -> Result<(), SessionError> {
        if self.positions.is_empty() {
            return Err(SessionError::EmptyPlan("light positions"));
        }
        if self.exposures_s.is_empty() {
            return Err(SessionError::EmptyPlan("exposures"));
        }
        if let Some(a) = &self.adaptive {
            a.check()
                .map_err(|(field, why)| SessionError::BadPlan { field, why })?;
            if a.opening != self.positions {
                return Err(SessionError::BadPlan {
                    field: "opening".into(),
                    why: format!(
                        "{:?} differs from the plan's positions {:?}",
                        a.opening, self.positions
                    ),
                });
            }
        }
        check_bracket(&self.response, &self.exposures_s, bit_depth)
    }

    /// The most positions the plan visits: all of a fixed plan's, an adaptive plan's
    /// `max_positions`.
    pub fn planned(&self) -> usize {
        self.adaptive
            .as_ref()
            .map_or(self.positions.len(), |a| a.max_positions)
    }
}

/// Whether `exposures_s` can give the response `plan` asks for (see [`Plan::check`]); the
/// rig runs it right after opening the camera, before homing.
pub fn check_bracket(
    plan: &ResponsePlan,
    exposures_s: &[f64],
    bit_depth: u8,
) -> Result<(), SessionError> {
    if let ResponsePlan::Recover { .. } = plan {
        let mut distinct: Vec<f64> = exposures_s.to_vec();
        distinct.sort_by(f64::total_cmp);
        distinct.dedup();
        if distinct.len() < 2 {
            return Err(SessionError::BracketTooShort {
                exposures: distinct.len(),
                bit_depth,
            });
        }
    }
    Ok(())
}

/// Where frames go as they are accepted: the rig's recording, or nowhere when the source
/// already is a recording.
pub trait Journal {
    /// A new position begins.
    fn begin_position(&mut self, commanded: f64) -> Result<(), SessionError>;
    /// Why an adaptive plan chose the position in flight (kept with it).
    fn note_choice(&mut self, choice: &Choice) -> Result<(), SessionError> {
        let _ = choice;
        Ok(())
    }
    /// A frame of the position in flight.
    fn write_frame(&mut self, frame: &Frame<'_>, requested_s: f64) -> Result<(), SessionError>;
    /// The position is complete: make it durable.
    fn commit_position(&mut self, reported: f64) -> Result<(), SessionError>;
    /// The position in flight is abandoned.
    fn discard_position(&mut self) -> Result<(), SessionError>;
}

impl Journal for RecordingWriter {
    fn begin_position(&mut self, commanded: f64) -> Result<(), SessionError> {
        RecordingWriter::begin_position(self, commanded)?;
        Ok(())
    }
    fn note_choice(&mut self, choice: &Choice) -> Result<(), SessionError> {
        Ok(RecordingWriter::note_choice(self, choice.clone())?)
    }
    fn write_frame(&mut self, frame: &Frame<'_>, requested_s: f64) -> Result<(), SessionError> {
        Ok(RecordingWriter::write_frame(self, frame, requested_s)?)
    }
    fn commit_position(&mut self, reported: f64) -> Result<(), SessionError> {
        RecordingWriter::commit_position(self, reported)?;
        Ok(())
    }
    fn discard_position(&mut self) -> Result<(), SessionError> {
        Ok(RecordingWriter::discard_position(self)?)
    }
}

/// A journal that keeps nothing: for sources that are recordings already.
#[derive(Debug, Default)]
pub struct NoJournal;

impl Journal for NoJournal {
    fn begin_position(&mut self, _: f64) -> Result<(), SessionError> {
        Ok(())
    }
    fn write_frame(&mut self, _: &Frame<'_>, _: f64) -> Result<(), SessionError> {
        Ok(())
    }
    fn commit_position(&mut self, _: f64) -> Result<(), SessionError> {
        Ok(())
    }
    fn discard_position(&mut self) -> Result<(), SessionError> {
        Ok(())
    }
}

/// Refuses a frame the recording must not keep (see [`SessionError::BadFrame`]), before it
/// is written or merged.
fn check_frame(header: &Header, k: usize, frame: &Frame<'_>) -> Result<(), SessionError> {
    let bad = |problem| Err(SessionError::BadFrame { k, problem });
    if !(frame.exposure_s.is_finite() && frame.exposure_s > 0.0) {
        return bad(FrameProblem::Exposure(frame.exposure_s));
    }
    if let FrameData::Ldr(v) = frame.data {
        let c = &header.camera;
        let got = (v.width(), v.height(), v.channels(), v.bit_depth());
        let want = (c.width, c.height, c.channels, c.bit_depth);
        if (got.0, got.1, got.2) != (want.0, want.1, want.2) || got.3 > want.3.max(8) {
            return bad(FrameProblem::Size { got, want });
        }
        if v.samples().iter().all(|&s| s == 0) {
            return bad(FrameProblem::AllZero);
        }
    }
    Ok(())
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Every planned position was processed.
    Completed,
    /// Stopped at a checkpoint; positions before `next` are committed.
    Aborted {
        /// First position not committed.
        next: usize,
    },
    /// Every planned position was processed, but the layout (sphere, balls) was never
    /// found, so no material was fitted (`State::NoMaterial`); the recording is complete.
    NoMaterial,
}

/// The pipeline state that persists across positions.
#[derive(Debug)]
pub struct Pipeline {
    header: Header,
    plan: Plan,
    out: PathBuf,
    /// The HDR merge; it holds the calibration bracket while the response is recovered.
    merger: BracketMerger,
    /// A merged HDR delivered as such by the source, for the position in flight.
    pending_hdr: Option<HdrImage>,
    /// Merged HDR per processed position: whole until the layout is known, then only the
    /// regions the layout reads ([`LightFrame`]).
    frames: Vec<LightFrame>,
    /// Per-pixel maximum over the merged lights (valid pixels only), for the layout.
    max_image: Option<HdrImage>,
    /// The layout, once found; the fit below was built on it.
    layout: Option<Layout>,
    /// Calibrated light per processed position (with the current layout).
    lights: Vec<Light>,
    /// The fit and the row-major pixel index of each of its points.
    fitter: Option<(Fitter, Vec<u32>)>,
    /// What each processed position did to the fit (`fit-history.json`).
    history: Vec<FitUpdate>,
    /// `--materials auto`'s choice after the last position (`materials-selection.json`).
    selection: Option<Selection>,
    /// The arm position commanded for each processed position.
    commanded: Vec<f64>,
    /// An adaptive plan's choices, one per processed position (`plan.json`).
    decisions: Vec<Decision>,
    /// Why an adaptive plan stopped, once it has.
    stopped: Option<String>,
    /// The source delivers merged HDR images (no bracket, no clipping known).
    merged_source: bool,
    /// The largest relative σ per parameter group at the last decision, for its message.
    sigmas: Option<String>,
    /// The outputs are written: the session is over.
    finished: bool,
}

impl Pipeline {
    /// A pipeline for frames described by `header`, writing results under `out`. A
    /// directory holding a recording (`manifest.json`) is refused as `out` (the outputs
    /// would land on the recording's own files); what an earlier run left in `out` under
    /// the output names is removed ([`crate::storage::remove_stale_outputs`]), so every
    /// output present after this run is this run's.
    pub fn new(header: Header, plan: Plan, out: &Path) -> Result<Self, SessionError> {
        plan.check(header.camera.bit_depth)?;
        if out.join(crate::storage::MANIFEST).exists() {
            return Err(SessionError::Output(imageio::ImageIoError::invalid(
                out,
                "holds a recording (manifest.json): outputs are never written into a recording; choose another output directory",
                None,
            )));
        }
        crate::storage::remove_stale_outputs(out, &[])?;
        let hdr_dir = out.join("hdr");
        std::fs::create_dir_all(&hdr_dir).map_err(|source| SessionError::CreateDir {
            path: hdr_dir.clone(),
            source,
        })?;
        let (w, h) = (header.camera.width, header.camera.height);
        let merger = match &plan.response {
            ResponsePlan::Linear => {
                BracketMerger::new(w, h, Response::linear(header.camera.bit_depth))
            }
            ResponsePlan::Given(r) => BracketMerger::new(w, h, r.clone()),
            ResponsePlan::Recover { lambda, samples } => {
                BracketMerger::recovering(w, h, *samples, *lambda)
            }
        };
        Ok(Pipeline {
            merger,
            header,
            plan,
            out: out.to_path_buf(),
            pending_hdr: None,
            frames: Vec::new(),
            max_image: None,
            layout: None,
            lights: Vec::new(),
            fitter: None,
            history: Vec::new(),
            selection: None,
            commanded: Vec::new(),
            decisions: Vec::new(),
            stopped: None,
            merged_source: false,
            sigmas: None,
            finished: false,
        })
    }

    /// Positions processed so far.
    pub fn processed(&self) -> usize {
        self.frames.len()
    }

    /// The response in use (once known).
    pub fn response(&self) -> Option<&Response> {
        self.merger.response()
    }

    /// What is kept of the merged HDR images so far, one per processed position: whole
    /// frames until the layout is established, then only the regions it reads, grown by
    /// [`crate::session::CROP_MARGIN_PX`] ([`LightFrame`]). The whole frames are on disk
    /// (`OUT/hdr/light-NN.exr`).
    pub fn frames(&self) -> &[LightFrame] {
        &self.frames
    }

    /// Heap bytes held for the processed positions' pixels: the kept frames
    /// ([`LightFrame::bytes`]) and the fit's observations (12 + 1 bytes per sample).
    pub fn kept_bytes(&self) -> (usize, usize) {
        let frames = self.frames.iter().map(LightFrame::bytes).sum();
        let obs = self
            .fitter
            .as_ref()
            .map_or(0, |(f, _)| f.points().len() * f.lights().len() * 13);
        (frames, obs)
    }

    /// The session's first step: brings `arm` to its reference (`State(Homing)`). Every arm
    /// handed to [`Pipeline::run`] / [`Pipeline::run_to`] goes through this once first (a
    /// replay arm's homing does nothing); the rig homes before it waits for `start`.
    pub fn home(
        &mut self,
        arm: &mut dyn Arm,
        observer: &mut dyn Observer,
    ) -> Result<(), SessionError> {
        observer.event(&Event::State(State::Homing));
        arm.home().map_err(|e| dev("homing the arm", e))
    }

    /// Runs positions `self.processed()..` to the end of the plan on the given devices (the
    /// arm homed by [`Pipeline::home`]): every position of a fixed plan; an adaptive one's
    /// until it stops.
    pub fn run(
        &mut self,
        camera: &mut dyn Camera,
        arm: &mut dyn Arm,
        journal: &mut dyn Journal,
        observer: &mut dyn Observer,
    ) -> Result<Outcome, SessionError> {
        let n = self.plan.planned();
        self.run_to(n, camera, arm, journal, observer)
    }

    /// Runs positions `self.processed()..end`. Per position `k`: `arm.move_to`, then
    /// `camera.begin_position(k, commanded, arm.settled_at())`, then the bracket. Resuming an interrupted
    /// recording is the same steps twice: the committed prefix from the recording's replay
    /// devices (with [`NoJournal`]), then the rest from the live devices (with the reopened
    /// writer); the camera is told which position it is at, so the live one needs no
    /// replaying of the prefix.
    pub fn run_to(
        &mut self,
        end: usize,
        camera: &mut dyn Camera,
        arm: &mut dyn Arm,
        journal: &mut dyn Journal,
        observer: &mut dyn Observer,
    ) -> Result<Outcome, SessionError> {
        let n = self.plan.planned();
        let end = end.min(n);
        if self.processed() >= end || self.stopped.is_some() {
            return Ok(Outcome::Completed);
        }
        while self.processed() < end {
            let k = self.processed();
            if let Some(outcome) = self.checkpoint(k, arm, journal, observer)? {
                return Ok(outcome);
            }
            let Some((commanded, choice)) = self.next_position(k, observer)? else {
                break;
            };
            observer.event(&Event::State(State::Moving));
            observer.event(&Event::Position { k, n, commanded });
            let reported = match arm.move_to(commanded) {
                Ok(r) => r,
                // The stop flag ended the move's wait: stop as at a checkpoint.
                Err(e) if is_interrupted(&e) => {
                    let _ = observer.checkpoint();
                    return self.abort(k, arm, journal, observer);
                }
                Err(e) => return Err(dev(&format!("position {k}: move to {commanded}"), e)),
            };
            camera
                .begin_position(k, commanded, arm.settled_at())
                .map_err(|e| dev(&format!("position {k}: camera at {commanded}"), e))?;
            journal.begin_position(commanded)?;
            if let Some(c) = &choice {
                journal.note_choice(c)?;
            }
            observer.event(&Event::State(State::Capturing));
            let count = self.plan.exposures_s.len();
            for index in 0..count {
                if let Some(outcome) = self.checkpoint(k, arm, journal, observer)? {
                    return Ok(outcome);
                }
                let t = self.plan.exposures_s[index];
                camera
                    .set_exposure(t)
                    .map_err(|e| dev(&format!("position {k}: set exposure {t} s"), e))?;
                let mut result: Result<f64, SessionError> = Ok(0.0);
                camera
                    .capture(&mut |frame| {
                        result = check_frame(&self.header, k, frame)
                            .and_then(|()| journal.write_frame(frame, t))
                            .and_then(|()| self.fold(k, frame))
                            .map(|()| frame.exposure_s);
                    })
                    .map_err(|e| dev(&format!("position {k}: capture at {t} s"), e))?;
                let exposure_s = result?;
                observer.event(&Event::Exposure {
                    k,
                    index,
                    count,
                    exposure_s,
                });
            }
            observer.event(&Event::State(State::Committing));
            journal.commit_position(reported)?;
            observer.event(&Event::Committed { k, n, reported });
            observer.event(&Event::State(State::Fitting));
            let hdr = self.finish_position(k)?;
            let path = self.out.join("hdr").join(format!("{}.exr", light_dir(k)));
            imageio::write_hdr_exr(&path, &hdr)?;
            self.frames.push(LightFrame::whole(hdr));
            self.commanded.push(commanded);
            self.update_fit(k, observer)?;
        }
        if self.processed() == n || self.stopped.is_some() {
            return self.finish(observer);
        }
        Ok(Outcome::Completed)
    }

    /// The end of the session: an adaptive plan that stopped early gets for its last
    /// position what a fixed plan's last gets; the outputs.
    fn finish(&mut self, observer: &mut dyn Observer) -> Result<Outcome, SessionError> {
        if self.stopped.is_some() && self.processed() < self.plan.planned() {
            self.finish_early(observer)?;
        }
        self.write_outputs(observer)?;
        self.finished = true;
        if self.fitter.is_none() {
            observer.event(&Event::State(State::NoMaterial));
            return Ok(Outcome::NoMaterial);
        }
        observer.event(&Event::State(State::Done));
        Ok(Outcome::Completed)
    }

    /// Whether the session is over (its outputs written).
    pub fn finished(&self) -> bool {
        self.finished
    }

    /// An adaptive plan's choices so far (`plan.json`); empty for a fixed plan.
    pub fn decisions(&self) -> &[Decision] {
        &self.decisions
    }

    /// At a checkpoint: on abort, stop the arm and drop the position in flight.
    fn checkpoint(
        &mut self,
        k: usize,
        arm: &mut dyn Arm,
        journal: &mut dyn Journal,
        observer: &mut dyn Observer,
    ) -> Result<Option<Outcome>, SessionError> {
        if observer.checkpoint() == Control::Continue {
            return Ok(None);
        }
        self.abort(k, arm, journal, observer).map(Some)
    }

    /// Stops the arm, drops the position in flight: the session ends before position `k`.
    fn abort(
        &mut self,
        k: usize,
        arm: &mut dyn Arm,
        journal: &mut dyn Journal,
        observer: &mut dyn Observer,
    ) -> Result<Outcome, SessionError> {
        let stopped = arm.stop();
        journal.discard_position()?;
        self.merger.discard();
        self.pending_hdr = None;
        observer.event(&Event::State(State::Aborted));
        stopped.map_err(|e| dev("stopping the arm on abort", e))?;
        Ok(Outcome::Aborted { next: k })
    }

    /// Folds one accepted frame into the position's accumulators.
    fn fold(&mut self, k: usize, frame: &Frame<'_>) -> Result<(), SessionError> {
        match frame.data {
            FrameData::Hdr(img) => {
                // A recording that carries merged HDR: nothing to merge.
                self.merged_source = true;
                self.pending_hdr = Some(img.clone());
                Ok(())
            }
            FrameData::Ldr(view) => self.fold_ldr(k, view, frame.exposure_s),
        }
    }

    fn fold_ldr(
        &mut self,
        k: usize,
        view: spherefit::FrameView<'_>,
        exposure_s: f64,
    ) -> Result<(), SessionError> {
        // Merged, or (calibration bracket) sampled and held until `finish_position`.
        self.merger
            .push(&view, exposure_s)
            .map(|_| ())
            .map_err(|source| SessionError::Hdr { k, source })
    }
}

impl Pipeline {
    /// Merges the position's bracket: solves the response first if this is the
    /// calibration bracket, then folds the held frames.
    fn finish_position(&mut self, k: usize) -> Result<HdrImage, SessionError> {
        if let Some(img) = self.pending_hdr.take() {
            return Ok(img);
        }
        let hdr_err = |source| SessionError::Hdr { k, source };
        if self.merger.response().is_none() {
            // The calibration bracket: recover the response, then merge the held frames.
            self.merger.solve().map_err(hdr_err)?;
            if let Some(response) = self.merger.response() {
                write_response_csv(&self.out.join("response.csv"), response)?;
            }
        }
        if self.merger.frames() == 0 {
            return Err(SessionError::NoFrames { k });
        }
        self.merger.finish().map_err(hdr_err)
    }

    /// Lights and fit after position `k` was merged: re-establishes the layout from the
    /// running maximum; if it moved by more than [`crate::session::LAYOUT_TOLERANCE_PX`] (after
    /// the last position: at all), recalibrates every light and rebuilds the fit from the
    /// merged images, otherwise adds light `k` to the fit incrementally. Then, once there is
    /// a layout, every frame still kept whole is cropped to the regions it reads.
    fn update_fit(&mut self, k: usize, observer: &mut dyn Observer) -> Result<(), SessionError> {
        let result = self.fit_light(k, observer);
        if let Some(layout) = &self.layout {
            for f in &mut self.frames {
                f.crop(layout);
            }
        }
        result
    }

    fn fit_light(&mut self, k: usize, observer: &mut dyn Observer) -> Result<(), SessionError> {
        let held_out = self.held_out(k);
        let hdr = self.frames[k]
            .as_whole()
            .ok_or(SessionError::Internal("the newest frame is kept whole"))?;
        let m = self
            .max_image
            .get_or_insert_with(|| HdrImage::new(hdr.width, hdr.height));
        // Detection image: the brightest valid radiance over the lights; invalid where no
        // light gave a valid one (the core tells clipped from black by the surroundings).
        for i in 0..m.pixels() {
            if hdr.valid[i]
                && (!m.valid[i] || hdr.rgb[i].iter().sum::<f32>() > m.rgb[i].iter().sum::<f32>())
            {
                m.rgb[i] = hdr.rgb[i];
                m.valid[i] = true;
            }
        }
        let layout = match detect_layout(m, &self.header) {
            Ok(l) => l,
            Err(e) => {
                let msg = format!("position {k}: layout not established yet ({e}); fit deferred");
                observer.event(&Event::Warning(&msg));
                self.history.push(FitUpdate {
                    light: k,
                    kind: FitUpdateKind::Deferred,
                    lights: 0,
                    held_out_relative_rmse: held_out,
                    objective: None,
                    iterations: 0,
                    convergence: Vec::new(),
                });
                return Ok(());
            }
        };
        let n = self.plan.planned();
        // After the last position, any change at all rebuilds: the final estimate then has
        // every light calibrated on the final layout (the incremental updates used the
        // layout of their time, which may differ by up to the tolerance each time). An
        // adaptive plan may stop after any position, so it rebuilds on any change always.
        let tol = if k + 1 == n || self.plan.adaptive.is_some() {
            0.0
        } else {
            crate::session::LAYOUT_TOLERANCE_PX
        };
        let rebuild = !matches!(&self.layout, Some(old) if old.within(&layout, tol));
        if rebuild {
            let (w, h) = (self.header.camera.width, self.header.camera.height);
            let (pixels, points) = layout.surface_points(w, h);
            let mut fitter = Fitter::new(self.plan.fit, points)
                .map_err(|source| SessionError::Fit { k, source })?;
            // After the last position a layout that moved by a fraction of a pixel leaves the
            // estimate of every light but the last close to the answer: the final rebuild
            // starts from its BRDFs (a few alternations), as the incremental update it
            // replaces would. Earlier rebuilds start afresh (WARM_REBUILD_PX).
            let last = k + 1 == n && self.plan.adaptive.is_none();
            let near = matches!(&self.layout, Some(old) if old.within(&layout, WARM_REBUILD_PX));
            if let (true, true, Some(e)) = (last, near, self.estimate()) {
                fitter
                    .warm_start(&e.materials)
                    .map_err(|source| SessionError::Fit { k, source })?;
            }
            self.lights.clear();
            self.fitter = Some((fitter, pixels));
            self.layout = Some(layout);
            // Every light so far, recalibrated on the new layout, then one batch fit.
            for j in 0..=k {
                self.add_light(j, false, observer)?;
            }
            if let Some((f, _)) = &mut self.fitter {
                f.refit()
                    .map_err(|source| SessionError::Fit { k, source })?;
            }
        } else {
            self.layout = Some(layout);
            self.add_light(k, true, observer)?;
        }
        let selected = k + 1 == n && self.select_materials(k)?;
        if let Some(e) = self.estimate() {
            observer.event(&Event::Fit {
                k,
                n,
                objective: e.objective,
                iterations: e.iterations,
            });
            let update = FitUpdate {
                light: k,
                kind: if rebuild || selected {
                    FitUpdateKind::Batch
                } else {
                    FitUpdateKind::Incremental
                },
                lights: e.lights,
                held_out_relative_rmse: held_out,
                objective: Some(e.objective),
                iterations: e.iterations,
                convergence: e.convergence.clone(),
            };
            self.history.push(update);
        }
        Ok(())
    }

    /// After the last position, with [`FitConfig::select`] set: K chosen by held-out-light
    /// error over every light ([`Fitter::select_materials`]), then one batch fit from
    /// scratch with it (the procedure the folds were scored on). The energy bound applies
    /// only in gray-card units (every light's intensity known). Returns whether a selection
    /// ran.
    fn select_materials(&mut self, k: usize) -> Result<bool, SessionError> {
        let Some((fitter, _)) = &mut self.fitter else {
            return Ok(false);
        };
        let Some(mut opts) = fitter.config().select else {
            return Ok(false);
        };
        if fitter.lights().len() < opts.folds {
            return Ok(false);
        }
        if self.lights.iter().any(|l| l.intensity.is_none()) {
            opts.energy_max = f64::INFINITY;
        }
        let sel = fitter
            .select_materials(&opts)
            .map_err(|source| SessionError::Fit { k, source })?;
        // The delivered fit is the procedure the folds were scored on: one batch fit from
        // scratch with the chosen K (not the incremental estimate, even for the same K).
        let mut f = fitter
            .with_materials(sel.chosen)
            .map_err(|source| SessionError::Fit { k, source })?;
        f.refit()
            .map_err(|source| SessionError::Fit { k, source })?;
        *fitter = f;
        self.selection = Some(sel);
        Ok(true)
    }

    /// The held-out error of light `k` before it is fitted: the current estimate (from
    /// lights 0..k−1) predicting light `k` as calibrated on the current layout, relative
    /// RMSE over its valid, lit samples. `None` before the first estimate, or when the light
    /// does not calibrate (`update_fit` then reports that error itself).
    fn held_out(&self, k: usize) -> Option<f64> {
        let (layout, (fitter, pixels)) = (self.layout.as_ref()?, self.fitter.as_ref()?);
        fitter.estimate()?;
        let frame = &self.frames[k];
        let source = layout.light(frame).ok()?.source();
        // Frame `k` is still whole here (`update_fit` crops after the fit).
        let (obs, valid) = frame.samples(pixels)?;
        fitter.residual_sums(&source, &obs, &valid).relative_rmse()
    }

    /// Calibrates light `j` with the current layout and adds it to the fit: updating the
    /// estimate from the previous one (`update`), or only storing it for a batch refit.
    fn add_light(
        &mut self,
        j: usize,
        update: bool,
        observer: &mut dyn Observer,
    ) -> Result<(), SessionError> {
        let (Some(layout), Some((fitter, pixels))) = (&self.layout, &mut self.fitter) else {
            return Ok(());
        };
        let frame = &self.frames[j];
        let light = layout
            .light(frame)
            .map_err(|source| SessionError::Light { k: j, source })?;
        if light.intensity.is_none() && j == 0 {
            observer.event(&Event::Warning(
                "no gray card in the geometry hints: light intensities unknown, rho values are relative",
            ));
        }
        let source = light.source();
        let (obs, valid) = frame.samples(pixels).ok_or(SessionError::NotKept {
            k: j,
            what: "the fit's samples",
        })?;
        let added = if update {
            fitter.add_light(source, &obs, &valid).map(|_| ())
        } else {
            fitter.push_light(source, &obs, &valid)
        };
        added.map_err(|source| SessionError::Fit { k: j, source })?;
        self.lights.push(light);
        Ok(())
    }

    /// The current estimate, once the fit has started.
    pub fn estimate(&self) -> Option<&Estimate> {
        self.fitter.as_ref().and_then(|(f, _)| f.estimate())
    }

    /// `--materials auto`'s choice, once made after the last position
    /// ([`FitConfig::select`]).
    pub fn selection(&self) -> Option<&Selection> {
        self.selection.as_ref()
    }

    /// The fit and its points' pixel indices, once started.
    pub fn fitter(&self) -> Option<(&Fitter, &[u32])> {
        self.fitter.as_ref().map(|(f, p)| (f, p.as_slice()))
    }

    /// The calibrated lights, one per position the fit has seen.
    pub fn lights(&self) -> &[Light] {
        &self.lights
    }

    /// What each processed position did to the fit, in order (`fit-history.json`).
    pub fn history(&self) -> &[FitUpdate] {
        &self.history
    }

    /// The layout, once established.
    pub fn layout(&self) -> Option<&Layout> {
        self.layout.as_ref()
    }

    /// Writes the final outputs: `lights.json`, the fit's files (`material.json` first,
    /// then `weights.exr`, `weights.png`, `reference-spheres/`, `restored/`,
    /// `residuals.json`; see [`crate::storage::write_outputs`]), `layout-max.exr`,
    /// `masks/light-NN.png` and `fit-history.json` ([`crate::storage::write_fit_history`]). `material.json` comes
    /// before everything that only pictures the result, so the material is there as soon
    /// as it is known.
    pub fn write_outputs(&self, observer: &mut dyn Observer) -> Result<(), SessionError> {
        let lights: Vec<serde_json::Value> = self
            .lights
            .iter()
            .zip(&self.commanded)
            .map(|(l, p)| {
                serde_json::json!({
                    "direction": l.direction,
                    "position": l.position,
                    "intensity": l.intensity,
                    "residual": l.residual,
                    "commanded": p,
                })
            })
            .collect();
        crate::storage::write_json(
            &self.out.join("lights.json"),
            &serde_json::json!({ "lights": lights }),
        )?;
        let (Some(layout), Some((fitter, pixels))) = (&self.layout, &self.fitter) else {
            self.write_layout_max()?;
            observer.event(&Event::Warning(
                "the layout was never established: no fit outputs written",
            ));
            return Ok(());
        };
        let px: Vec<usize> = pixels.iter().map(|&p| p as usize).collect();
        crate::storage::write_outputs(
            &self.out,
            fitter,
            &crate::storage::OutputLayout {
                width: self.header.camera.width as usize,
                height: self.header.camera.height as usize,
                pixels: &px,
                holdout_relative_rmse: None,
                camera: layout.camera,
                target: layout.target,
                balls: &layout.balls,
                card: layout.card.map(|c| (c.center, c.normal)),
            },
        )?;
        self.write_layout_max()?;
        let masks = self.out.join("masks");
        std::fs::create_dir_all(&masks).map_err(|source| SessionError::CreateDir {
            path: masks.clone(),
            source,
        })?;
        for (k, (frame, light)) in self.frames.iter().zip(&self.lights).enumerate() {
            let m = spherefit::geometry::masks(
                frame,
                &layout.camera,
                &layout.target,
                &light.source(),
                MASK_SHADOW_COS,
                0.0,
            )
            .ok_or(SessionError::NotKept {
                k,
                what: "the masks",
            })?;
            let img = crate::storage::imageio::LdrImage {
                width: self.header.camera.width,
                height: self.header.camera.height,
                channels: 1,
                bit_depth: 8,
                data: m.iter().map(|b| (b.0 as u16) << 4).collect(),
            };
            imageio::write_png(&masks.join(format!("{}.png", light_dir(k))), &img)?;
        }
        write_fit_history(&self.out.join("fit-history.json"), &self.history)?;
        if self.plan.adaptive.is_some() {
            crate::storage::write_json(&self.out.join("plan.json"), &self.plan_json())?;
        }
        if let Some(sel) = &self.selection {
            crate::storage::write_json(
                &self.out.join("materials-selection.json"),
                &selection_json(sel),
            )?;
        }
        Ok(())
    }

    /// `layout-max.exr`: what sphere detection saw, the maximum over the lights (clipped =
    /// invalid).
    fn write_layout_max(&self) -> Result<(), SessionError> {
        if let Some(m) = &self.max_image {
            imageio::write_hdr_exr(&self.out.join("layout-max.exr"), m)?;
        }
        Ok(())
    }

    /// The camera description this pipeline was built for.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// Where outputs go.
    pub fn out_dir(&self) -> &Path {
        &self.out
    }
}

fn dev(during: &str, source: DeviceError) -> SessionError {
    SessionError::Device {
        during: during.to_string(),
        source,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 11 item 2: a bracket that cannot give the response is refused up front.
    #[test]
    fn a_one_exposure_bracket_is_refused_for_recovery_not_for_a_linear_camera() {
        let recover = ResponsePlan::default_for(8);
        let e = check_bracket(&recover, &[0.01], 8).unwrap_err();
        assert!(
            e.to_string().starts_with("session.exposures_s: 1 distinct"),
            "{e}"
        );
        // Repeated exposures are not a bracket either.
        assert!(check_bracket(&recover, &[0.01, 0.01], 8).is_err());
        check_bracket(&recover, &[0.01, 0.02, 0.01], 8).unwrap();
        check_bracket(&ResponsePlan::default_for(16), &[0.01], 16).unwrap();
    }
}
