//! The capture session shared by the rig (`spherefit-rig`) and replay (`spherefit replay`).
//!
//! One pipeline, two sets of devices: the [`session`]'s [`session::Pipeline`] drives a camera
//! and a light arm through the [`device`] traits; the rig plugs in V4L2 and GRBL/GPIO (or
//! the virtual rig: [`synth::SynthCamera`] and [`device::VirtualArm`]), replay plugs in a
//! recording on disk ([`storage::replay`]). Nothing
//! here asks which one it has.
//!
//! Rooms, and who may import whom (an arrow is "imports"):
//!
//! ```text
//! app ──► session ──► storage ──► device ──► protocol
//!  │         │                      │
//!  └─────────┴──────────────────────┴──────► clock
//!
//! app ──► synth ──► storage, device, clock
//! ```
//!
//! * [`protocol`]: wire formats, pure (G-code); imports nothing of this crate.
//! * [`device`]: the `Camera`/`Arm` traits and the hardware drivers.
//! * [`storage`]: the recording, replay devices, image files, the fit's outputs.
//! * [`session`]: the pipeline, its events and observers, the scene analysis.
//! * [`synth`]: the virtual rig's synthetic scene, its renderer and the camera that shows
//!   it (with [`device::VirtualArm`], a rig without hardware; `spherefit synth` renders
//!   with it too). The session never imports it.
//! * [`app`]: `spherefit-rig`'s run, config, console, systemd notification.
//! * [`clock`]: injected time for everything that waits.
#![forbid(unsafe_code)]

pub mod app;
pub mod clock;
pub mod device;
pub mod protocol;
pub mod session;
pub mod storage;
pub mod synth;
