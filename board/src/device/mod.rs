//! The devices a session drives: a camera and a light arm, the traits they implement, and
//! the drivers for the rig's hardware.
//!
//! ```text
//! device/            Camera, Arm, Frame (this file): what the session sees
//!   camera/pixfmt    V4L2 pixel formats → grey/RGB samples, mean level (pure)
//!   camera/gate      FrameGate: which frames count for a position and exposure (pure)
//!   camera/v4l       V4lCamera: V4L2 mmap streaming, manual exposure (feature `v4l`)
//!   arm/grbl         GrblArm: GRBL 1.1 over any embedded-io transport; open_serial (`serial`)
//!   arm/stepper      StepperArm: step/dir/enable + home switch over embedded-hal pins
//!   arm/linux_gpio   the stepper's pins on Linux GPIO character devices (feature `gpio`)
//!   arm/settle       Settle: any arm, waiting a fixed time after each move (vibration)
//!   arm/virtual_arm  VirtualArm: the virtual rig's simulated arm, and the LightTrack a
//!                    synthetic camera (crate::synth) reads the light's position from
//! ```
//!
//! Drivers import only this room, [`crate::protocol`] and [`crate::clock`]: never the
//! session, the storage or the app (a driver takes its own parameters, not the config).
//! Replay devices (a recording as a camera and an arm) are in [`crate::storage`], the
//! synthetic camera in [`crate::synth`]; the session never asks which it has.
//!
//! Who owns what: the camera owns its frame buffers and *lends* each accepted frame to the
//! closure given to [`Camera::capture`] (like smoltcp's `Device` tokens); the consumer folds
//! it into the HDR accumulators and the recording before it returns, and keeps no reference.

mod arm;
mod camera;

#[cfg(feature = "gpio")]
pub use arm::{
    open_gpio_arm, request_line, GpioError, GpioStepperArm, OptionalPin, PulseDelay, RealtimeArm,
    RealtimeStatus, CONSUMER, MOVE_PRIORITY, RESYNC_NS, SPIN_NS,
};
#[cfg(feature = "serial")]
pub use arm::{open_serial, SerialOpenError, SerialTransport, DEFAULT_BAUD};
pub use arm::{
    trapezoid_intervals_ns, GpioLines, GrblArm, GrblConfig, GrblError, LineRef, MachineSettings,
    NoPin, OutsideTravel, ProtocolError, Settle, StepperArm, StepperConfig, StepperError, Trace,
    MAX_RX_LINE,
};
pub use arm::{LightTrack, VirtualArm, VirtualArmConfig, VirtualArmError};
pub use camera::{gate, pixfmt};
#[cfg(feature = "v4l")]
pub use camera::{V4lCamera, V4lConfig, V4lError};

use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use spherefit::{FrameView, HdrImage};

/// Boxed error type the session carries from any device.
pub type DeviceError = Box<dyn std::error::Error + Send + Sync + 'static>;

/// A device gave up a wait because its interrupt flag was raised ([`Arm::interrupt_on`]:
/// SIGTERM/SIGINT on the rig). Not a failure: the session stops the arm as on `abort`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Interrupted;

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("interrupted by a stop request")
    }
}

impl std::error::Error for Interrupted {}

/// Whether a device error is an [`Interrupted`] (the stop flag), not a failure.
pub fn is_interrupted(e: &DeviceError) -> bool {
    e.is::<Interrupted>()
}

/// What a camera delivers and how.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraInfo {
    /// Pixel format as the driver names it (`YUYV`, `GREY`, `RGB3`, `Y16 `, `BA81`, ... or
    /// `replay`/`synthetic`).
    pub pixel_format: String,
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Channels of the frames handed to the session after conversion: 1 or 3.
    pub channels: u8,
    /// Bits per sample after conversion (8 or 16, or 10/12 for raw sensors).
    pub bit_depth: u8,
}

/// The image content of one accepted frame.
#[derive(Debug, Clone, Copy)]
pub enum FrameData<'a> {
    /// One LDR exposure of a bracket, already converted to grey or RGB samples.
    Ldr(FrameView<'a>),
    /// A merged HDR image (recordings that carry HDR per light instead of brackets).
    Hdr(&'a HdrImage),
}

/// One accepted frame, lent to the consumer for the duration of a closure.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// The pixels.
    pub data: FrameData<'a>,
    /// Driver frame sequence number.
    pub sequence: u64,
    /// Capture timestamp in microseconds on the camera's clock.
    pub timestamp_us: u64,
    /// Exposure time the driver reports for this frame, seconds.
    pub exposure_s: f64,
}

/// A camera that can bracket exposures.
///
/// The session calls [`Camera::begin_position`] once per light position, after the arm has
/// arrived and before the position's bracket, then [`Camera::set_exposure`] and
/// [`Camera::capture`] once per exposure.
pub trait Camera {
    /// Size and format of what [`Camera::capture`] delivers.
    fn info(&self) -> CameraInfo;
    /// Light position `k` (0-based, in plan order), commanded at `commanded`, begins: the
    /// arm has finished its move, and came to rest at `settled_at` ([`Arm::settled_at`]:
    /// the end of the move plus the settle wait, on `CLOCK_MONOTONIC`; `None` when the arm
    /// cannot tell).
    ///
    /// Contract: every frame delivered after this call was exposed after the call, and,
    /// where the frames carry monotonic timestamps, its exposure began at or after
    /// `settled_at`: no frame taken while the light was moving (or still at the previous
    /// position) reaches the bracket. A camera whose frames are files (replay) serves
    /// position `k`'s frames from here on, and fails if it holds no such position.
    fn begin_position(
        &mut self,
        k: usize,
        commanded: f64,
        settled_at: Option<Duration>,
    ) -> Result<(), DeviceError>;
    /// Requests a manual exposure time; returns the time the driver actually set.
    fn set_exposure(&mut self, seconds: f64) -> Result<f64, DeviceError>;
    /// Waits for the next frame taken with the current exposure (frames started before the
    /// exposure took effect are dropped), and lends it to `consume`.
    fn capture(&mut self, consume: &mut dyn FnMut(&Frame<'_>)) -> Result<(), DeviceError>;
}

/// The motorised arm that carries the light. The session homes it once
/// ([`crate::session::Pipeline::home`]) before the first move.
pub trait Arm {
    /// Brings the arm to a known state and its reference position.
    fn home(&mut self) -> Result<(), DeviceError>;
    /// Moves to `position` (configured units: degrees or mm) and returns once motion has
    /// finished, with the position the controller reports.
    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError>;
    /// Stops motion now (feed hold / disable); used on abort.
    fn stop(&mut self) -> Result<(), DeviceError>;
    /// When the last successful move ended and the arm came to rest (after any settle
    /// wait), on [`crate::clock::StdClock`]'s time base (`CLOCK_MONOTONIC`, the clock of
    /// V4L2 frame timestamps); `None` when the arm cannot tell. [`Settle`] knows it; the
    /// pipeline hands it to [`Camera::begin_position`].
    fn settled_at(&self) -> Option<Duration> {
        None
    }
    /// The session is over (done, failed or aborted): leave the arm safe. The stepper
    /// de-energises its driver; GRBL needs nothing (it idles its own motors, `$1`).
    fn park(&mut self) -> Result<(), DeviceError> {
        Ok(())
    }
    /// From now on, any wait of this arm (a move, homing) ends soon after `flag` is raised,
    /// with [`Interrupted`]; [`Arm::stop`] still runs its own (bounded) waits. Arms whose
    /// calls are short and bounded anyway (the stepper's moves, replay) ignore it.
    fn interrupt_on(&mut self, flag: Arc<AtomicBool>) {
        let _ = flag;
    }
}

impl<A: Arm + ?Sized> Arm for &mut A {
    fn home(&mut self) -> Result<(), DeviceError> {
        (**self).home()
    }
    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        (**self).move_to(position)
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        (**self).stop()
    }
    fn settled_at(&self) -> Option<Duration> {
        (**self).settled_at()
    }
    fn park(&mut self) -> Result<(), DeviceError> {
        (**self).park()
    }
    fn interrupt_on(&mut self, flag: Arc<AtomicBool>) {
        (**self).interrupt_on(flag)
    }
}
