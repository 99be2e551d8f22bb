//! Cameras: the pure pixel-format layer and the V4L2 driver over it.

pub mod pixfmt;
#[cfg(feature = "v4l")]
mod v4l;

#[cfg(feature = "v4l")]
pub use v4l::{V4lCamera, V4lConfig, V4lError};
