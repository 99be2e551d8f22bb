//! What is kept on disk: the recording (append-only, atomic commits), a recording played
//! back as devices, the image files, and the fit's outputs.
//!
//! ```text
//! storage/  recording  RecordingWriter, Manifest, read_manifest (docs/recording.md)
//!           replay     ReplayCamera, ReplayArm: a recording as a Camera and an Arm, each
//!                      standing alone
//!           imageio    PNG (8/16-bit) and EXR files, atomic writes
//!           input      every input file: regular files only, bounded reads, image size
//!                      limits, paths kept inside their directory
//!           outputs    material.json, weights, reference spheres, restored, residuals
//! ```
//!
//! Imports [`crate::device`] (the traits the replay devices implement, the frame types the
//! recording stores); never the session or the app.

mod error;
pub mod imageio;
pub mod input;
mod outputs;
mod recording;
pub mod replay;

pub use error::ErrorKind;
pub use outputs::{
    remove_stale_outputs, write_fit_history, write_json, write_outputs, write_response_csv,
    FitUpdate, FitUpdateKind, OutputLayout, OUTPUT_FILES, REFERENCE_LIGHT, REFERENCE_SIZE,
};
pub use recording::{
    is_empty_recording, light_dir, parse_manifest, read_frame, read_hdr, read_manifest,
    AdaptivePlan, CardHint, Choice, CircleHint, FrameRecord, GeometryHints, Header, Intrinsics,
    Manifest, PositionRecord, RecordingError, RecordingWriter, FORMAT, MANIFEST, MAX_EXPOSURE_S,
    MAX_PLAN_POSITIONS, MIN_EXPOSURE_S, MIN_OPENING, VERSION,
};
