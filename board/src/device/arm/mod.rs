//! Light arms: GRBL over a byte transport, and a step/dir stepper over embedded-hal pins
//! (with its Linux GPIO pins behind feature `gpio`), and the simulated arm of the virtual
//! rig.

mod grbl;
mod lines;
#[cfg(feature = "gpio")]
mod linux_gpio;
mod settle;
mod stepper;
mod virtual_arm;

#[cfg(feature = "serial")]
pub use grbl::{open_serial, SerialOpenError, SerialTransport, DEFAULT_BAUD};
pub use grbl::{
    GrblArm, GrblConfig, GrblError, MachineSettings, OutsideTravel, ProtocolError, Trace,
    MAX_RX_LINE,
};
pub use lines::{GpioLines, LineRef};
#[cfg(feature = "gpio")]
pub use linux_gpio::{
    open_gpio_arm, request_line, GpioError, GpioStepperArm, OptionalPin, PulseDelay, RealtimeArm,
    RealtimeStatus, CONSUMER, MOVE_PRIORITY, RESYNC_NS, SPIN_NS,
};
pub use settle::Settle;
pub use stepper::{trapezoid_intervals_ns, NoPin, StepperArm, StepperConfig, StepperError};
pub use virtual_arm::{LightTrack, VirtualArm, VirtualArmConfig, VirtualArmError};
