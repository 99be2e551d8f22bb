//! What a capture session reports and how it is steered: the events it emits, the states it
//! passes through, and the control points where a console or a signal can pause or abort it.
//!
//! The session (see [`crate::session::Pipeline`]) calls [`Observer::event`] for everything that
//! happens and [`Observer::checkpoint`] between steps (before each move and each
//! exposure). A checkpoint may block (while paused) and returns whether to go on. The
//! session owns no clock: ETAs and timestamps are the observer's business.

use core::fmt;

/// Where the session is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum State {
    /// Waiting for `start`.
    Idle,
    /// Bringing the arm to its reference.
    Homing,
    /// Moving the light to the next position.
    Moving,
    /// Taking the bracket.
    Capturing,
    /// Writing the position to the recording.
    Committing,
    /// Updating lights and the fit.
    Fitting,
    /// Paused by the console between steps.
    Paused,
    /// All positions done, outputs written.
    Done,
    /// All positions done and recorded, but no material was made: the layout (sphere,
    /// balls) was never found in the frames, so nothing was fitted.
    NoMaterial,
    /// Stopped by `abort` or a signal; the position in flight was discarded.
    Aborted,
    /// Stopped by an error.
    Failed,
}

impl State {
    /// Lower-case name used on the console (`state=capturing`).
    pub fn name(self) -> &'static str {
        match self {
            State::Idle => "idle",
            State::Homing => "homing",
            State::Moving => "moving",
            State::Capturing => "capturing",
            State::Committing => "committing",
            State::Fitting => "fitting",
            State::Paused => "paused",
            State::Done => "done",
            State::NoMaterial => "no-material",
            State::Aborted => "aborted",
            State::Failed => "failed",
        }
    }
}

impl fmt::Display for State {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Something that happened. Light indices `k` are 0-based; `n` is the planned count.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Event<'a> {
    /// The session entered a state.
    State(State),
    /// Starting light position `k` of `n`.
    Position {
        /// Index.
        k: usize,
        /// Planned positions.
        n: usize,
        /// Commanded arm position.
        commanded: f64,
    },
    /// Exposure `index` of `count` at position `k` was accepted.
    Exposure {
        /// Position index.
        k: usize,
        /// Exposure index in the bracket.
        index: usize,
        /// Exposures in the bracket.
        count: usize,
        /// Reported exposure time, seconds.
        exposure_s: f64,
    },
    /// Position `k` is committed to the recording (survives a crash from here on).
    Committed {
        /// Position index.
        k: usize,
        /// Planned positions.
        n: usize,
        /// Arm position the controller reported.
        reported: f64,
    },
    /// The estimate after position `k`.
    Fit {
        /// Position index.
        k: usize,
        /// Planned positions.
        n: usize,
        /// Objective (1) at the current estimate.
        objective: f64,
        /// Alternation iterations so far.
        iterations: u32,
    },
    /// Why an adaptive plan chose the next position, or why it stopped (one line).
    Plan(&'a str),
    /// Something the user should know that does not stop the session.
    Warning(&'a str),
    /// The session stopped on an error (`State::Failed`); the reason, on one line.
    Failed(&'a str),
}

/// What the session should do at a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    /// Go on.
    Continue,
    /// Stop the arm, discard the position in flight, write what is committed, exit.
    Abort,
}

/// Receives events and steers the session.
pub trait Observer {
    /// Called for every event, in order.
    fn event(&mut self, event: &Event<'_>);
    /// Called between steps. May block while paused (emitting `State(Paused)` itself);
    /// returns [`Control::Abort`] to stop.
    fn checkpoint(&mut self) -> Control {
        Control::Continue
    }
}

/// An observer that ignores everything (batch replay with no terminal).
#[derive(Debug, Default)]
pub struct Quiet;

impl Observer for Quiet {
    fn event(&mut self, _event: &Event<'_>) {}
}
