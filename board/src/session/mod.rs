//! The capture session: the one pipeline the rig and replay share, what it reports, and the
//! scene analysis between the HDR merge and the fit.
//!
//! ```text
//! session/  pipeline   Pipeline: home, then per position move → bracket → journal → HDR
//!                      → lights → fit; outputs at the end
//!           observer   State, Event, Observer, Control: what the session says, how it is
//!                      steered (console, progress bar, signals)
//!           scene      Layout: target, balls and gray card from the running maximum
//!           frames     LightFrame: what is kept of each light's HDR (whole until the
//!                      layout is known, then the regions it reads)
//!           select     how `--materials auto` reports its choice (materials-selection.json)
//!           error      SessionError: why a session stopped
//! ```
//!
//! Imports [`crate::device`] (the traits only, never a driver) and [`crate::storage`] (the
//! journal and the output files); never [`crate::app`].

mod error;
mod frames;
mod observer;
mod pipeline;
mod scene;
mod select;

pub use error::{FrameProblem, SessionError};
pub use frames::{LightFrame, CROP_MARGIN_PX};
pub use observer::{Control, Event, Observer, Quiet, State};
pub use pipeline::{
    check_bracket, Decision, Journal, NoJournal, Outcome, Pipeline, Plan, ResponsePlan, Scored,
    DEFAULT_LAMBDA, DEFAULT_SAMPLES, MASK_SHADOW_COS,
};
pub use scene::{
    camera_of, detect_layout, CardRegion, Layout, SceneError, BALLS, LAYOUT_TOLERANCE_PX,
    LIMB_MARGIN_PX,
};
pub use select::{describe_selection, selection_json};
