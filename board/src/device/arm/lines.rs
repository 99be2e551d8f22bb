//! Which GPIO lines drive the stepper: the spec [`crate::device::open_gpio_arm`] requests
//! (feature `gpio`). It has no feature of its own so that a config naming GPIO lines parses
//! on any build.

use core::fmt;
use std::path::PathBuf;

use serde::Deserialize;

/// A GPIO line: an offset on the chip, or the line's name (`"GPIO17"`).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(untagged)]
pub enum LineRef {
    /// Line offset.
    Offset(u32),
    /// Line name as the kernel reports it.
    Name(String),
}

impl fmt::Display for LineRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LineRef::Offset(o) => write!(f, "line {o}"),
            LineRef::Name(n) => write!(f, "line \"{n}\""),
        }
    }
}

/// The stepper's lines on one GPIO character device.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GpioLines {
    /// GPIO character device (`/dev/gpiochip0`).
    pub chip: PathBuf,
    /// Step output.
    pub step: LineRef,
    /// Direction output.
    pub dir: LineRef,
    /// Driver enable output; `None` when enable is hard-wired on the driver board.
    pub enable: Option<LineRef>,
    /// Home limit switch input.
    pub home: LineRef,
}
