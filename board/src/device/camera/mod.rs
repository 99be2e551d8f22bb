//! Cameras: the pure pixel-format layer, the pure frame gate, and the V4L2 driver over them.

pub mod gate;
pub mod pixfmt;
#[cfg(feature = "v4l")]
mod v4l;

#[cfg(feature = "v4l")]
pub use v4l::{V4lCamera, V4lConfig, V4lError};
