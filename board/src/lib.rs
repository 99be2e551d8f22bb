//! The capture session shared by the rig (`spherefit-rig`) and replay (`spherefit replay`).
//!
//! One pipeline, two sets of devices: a [`session`] (see `pipeline`) drives a camera and a light arm through
//! traits; the rig plugs in V4L2 and GRBL/GPIO, replay plugs in a recording on disk. Nothing
//! here asks which one it has.
#![forbid(unsafe_code)]

pub mod clock;
pub mod config;
pub mod console;
pub mod devices;
pub mod gcode;
pub mod grbl;
#[cfg(feature = "serial")]
pub mod grbl_sim;
pub mod imageio;
#[cfg(feature = "gpio")]
pub mod linux_gpio;
pub mod notify;
pub mod outputs;
pub mod pipeline;
pub mod pixfmt;
pub mod recording;
pub mod replay;
pub mod rig;
#[cfg(all(test, feature = "serial"))]
mod rig_tests;
pub mod scene;
pub mod session;
pub mod stepper;
#[cfg(feature = "v4l")]
pub mod v4l_camera;
