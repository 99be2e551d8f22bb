//! Why a session stopped early: one variant per decision the caller can make, each naming
//! the step or position, with the cause as its [`source`](std::error::Error::source) (the
//! device's, the recording's, the core's typed `HdrError`/`LightError`/`FitError`).

use std::fmt;
use std::path::PathBuf;

use spherefit::fit::FitError;
use spherefit::hdr::HdrError;
use spherefit::lights::LightError;

use crate::device::DeviceError;
use crate::storage::imageio::ImageIoError;
use crate::storage::RecordingError;

/// Why a session stopped early.
#[derive(Debug)]
#[non_exhaustive]
pub enum SessionError {
    /// The plan cannot run: it lists no light positions, or no exposures (the field says
    /// which).
    EmptyPlan(&'static str),
    /// An adaptive plan that cannot run (the field of `[session]` / `header.plan` named).
    BadPlan {
        /// The plan's field.
        field: String,
        /// What is wrong with it.
        why: String,
    },
    /// The bracket cannot give a response: recovery (≤ 10-bit codes) needs at least two
    /// different exposures.
    BracketTooShort {
        /// Distinct exposures in the bracket.
        exposures: usize,
        /// The camera's bits per sample.
        bit_depth: u8,
    },
    /// A camera or arm failed; `during` says at which step.
    Device {
        /// Step, e.g. "position 3: move to 40".
        during: String,
        /// The device's error.
        source: DeviceError,
    },
    /// The recording could not be written or read.
    Recording(RecordingError),
    /// An output file could not be written.
    Output(ImageIoError),
    /// An output directory could not be created.
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// The OS's error.
        source: std::io::Error,
    },
    /// HDR merge or response recovery failed at position `k`.
    Hdr {
        /// Position index.
        k: usize,
        /// What failed.
        source: HdrError,
    },
    /// Position `k`'s bracket delivered no frame to merge.
    NoFrames {
        /// Position index.
        k: usize,
    },
    /// Light `k` could not be calibrated from its HDR image (highlights, gray card).
    Light {
        /// Position index.
        k: usize,
        /// What the light stage found.
        source: LightError,
    },
    /// What was kept of light `k`'s frame ([`crate::session::LightFrame`]) does not hold
    /// pixels the current layout reads: the layout moved more than
    /// [`crate::session::CROP_MARGIN_PX`] from the one the frame was cropped on.
    NotKept {
        /// Position index.
        k: usize,
        /// What needed the pixels ("the fit's samples", "the masks").
        what: &'static str,
    },
    /// The fit could not be set up or updated with light `k`.
    Fit {
        /// Position index.
        k: usize,
        /// What the fit refused.
        source: FitError,
    },
    /// The camera delivered a frame the recording must not keep (another size, channel
    /// count or bit depth than the header's, an exposure that is not a positive time, no
    /// image data): refused before it is written, so a committed manifest stays readable.
    BadFrame {
        /// Position index.
        k: usize,
        /// What is wrong with it.
        problem: FrameProblem,
    },
    /// An internal invariant broke: a bug, not bad input.
    Internal(&'static str),
}

/// What is wrong with a frame from the camera ([`SessionError::BadFrame`]).
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum FrameProblem {
    /// Width, height, channels and bit depth of the frame, which differ from the header's.
    Size {
        /// What the frame is: width, height, channels, bits.
        got: (u32, u32, u8, u8),
        /// What the header says.
        want: (u32, u32, u8, u8),
    },
    /// The reported exposure, seconds: not finite, or not > 0.
    Exposure(f64),
    /// Every sample is 0 (an empty buffer: the camera delivered no image data).
    AllZero,
}

impl fmt::Display for FrameProblem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FrameProblem::Size { got, want } => write!(
                f,
                "frame is {}x{}x{} at {} bits, the camera's header says {}x{}x{} at {} bits",
                got.0, got.1, got.2, got.3, want.0, want.1, want.2, want.3
            ),
            FrameProblem::Exposure(t) => {
                write!(f, "reported exposure {t} s is not a positive time")
            }
            FrameProblem::AllZero => f.write_str("every sample is 0 (no image data)"),
        }
    }
}

impl SessionError {
    /// A device wait ended by the stop flag ([`crate::device::Interrupted`]): a stop
    /// request, not a failure.
    pub fn is_interrupted(&self) -> bool {
        matches!(self, SessionError::Device { source, .. } if crate::device::is_interrupted(source))
    }
}

impl fmt::Display for SessionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SessionError::EmptyPlan(what) => write!(f, "the plan has no {what}"),
            SessionError::BadPlan { field, why } => write!(f, "adaptive plan: {field}: {why}"),
            SessionError::BracketTooShort {
                exposures,
                bit_depth,
            } => write!(
                f,
                "session.exposures_s: {exposures} distinct exposure(s) cannot recover the response of a {bit_depth}-bit camera; give at least 2 (a one-exposure bracket needs a linear camera, > 10 bits)"
            ),
            SessionError::Device { during, .. } => f.write_str(during),
            SessionError::Recording(_) => f.write_str("recording"),
            SessionError::Output(_) => f.write_str("output"),
            SessionError::CreateDir { path, .. } => {
                write!(f, "{}: cannot create", path.display())
            }
            SessionError::Hdr { k, .. } => write!(f, "position {k}: HDR"),
            SessionError::NoFrames { k } => write!(f, "position {k}: no frames were accepted"),
            SessionError::Light { k, .. } => write!(f, "position {k}: light calibration"),
            SessionError::NotKept { k, what } => write!(
                f,
                "position {k}: {what} need pixels that were not kept: the layout moved more \
                 than {} px from the one the frame was cropped on",
                crate::session::CROP_MARGIN_PX
            ),
            SessionError::Fit { k, .. } => write!(f, "position {k}: fit"),
            SessionError::BadFrame { k, problem } => {
                write!(f, "position {k}: the camera delivered a bad frame: {problem}")
            }
            SessionError::Internal(what) => write!(f, "internal error: {what}"),
        }
    }
}

impl std::error::Error for SessionError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            SessionError::Device { source, .. } => Some(source.as_ref()),
            SessionError::Recording(e) => Some(e),
            SessionError::Output(e) => Some(e),
            SessionError::CreateDir { source, .. } => Some(source),
            SessionError::Hdr { source, .. } => Some(source),
            SessionError::Light { source, .. } => Some(source),
            SessionError::Fit { source, .. } => Some(source),
            SessionError::EmptyPlan(_)
            | SessionError::BadPlan { .. }
            | SessionError::BracketTooShort { .. }
            | SessionError::NoFrames { .. }
            | SessionError::BadFrame { .. }
            | SessionError::NotKept { .. }
            | SessionError::Internal(_) => None,
        }
    }
}

impl From<RecordingError> for SessionError {
    fn from(e: RecordingError) -> Self {
        SessionError::Recording(e)
    }
}

impl From<ImageIoError> for SessionError {
    fn from(e: ImageIoError) -> Self {
        SessionError::Output(e)
    }
}
