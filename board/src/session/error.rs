//! Why a session stopped early.

use std::fmt;

use crate::device::DeviceError;
use crate::storage::imageio::ImageIoError;
use crate::storage::RecordingError;
use spherefit::hdr::HdrError;

/// Why a session stopped early.
#[derive(Debug)]
#[non_exhaustive]
pub enum SessionError {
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
    /// HDR merge or response recovery failed at position `k`.
    Hdr {
        /// Position index.
        k: usize,
        /// What failed.
        source: HdrError,
    },
    /// A stage could not use what it got (names the position and the reason).
    Stage(String),
}

impl fmt::Display for SessionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            SessionError::Device { during, source } => write!(f, "{during}: {source}"),
            SessionError::Recording(e) => write!(f, "recording: {e}"),
            SessionError::Output(e) => write!(f, "output: {e}"),
            SessionError::Hdr { k, source } => write!(f, "position {k}: HDR: {source}"),
            SessionError::Stage(s) => f.write_str(s),
        }
    }
}

impl std::error::Error for SessionError {}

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
