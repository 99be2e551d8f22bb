//! The appliance: `spherefit-rig`'s whole run (config → devices → pipeline), its console,
//! and systemd notification.
//!
//! ```text
//! app/  rig      run, run_with: config + overrides → devices, console, SIGTERM, --resume
//!       config   the TOML config and the command-line overrides
//!       console  serial console: key=value status lines, fixed command set
//!       notify   sd_notify READY/WATCHDOG/STATUS, the Watchdog observer
//!       error    RigError (one variant per decision), OneLine (an error and its causes)
//! ```
//!
//! The top room: imports every other one; nothing imports it but the binary.

mod config;
mod console;
mod error;
mod notify;
mod rig;

pub use config::{
    ArmConfig, ArmSource, CameraConfig, CameraSource, Config, ConfigError, ConsoleSection,
    GpioArmConfig, Materials, Overrides, SessionConfig, Units,
};
#[cfg(feature = "serial")]
pub use console::open_tty;
pub use console::{Console, ConsoleConfig, COMMANDS, MAX_COMMAND_LINE, MAX_ECHO, STOP_POLL};
pub use error::{Cause, Mismatch, OneLine, RigError};
pub use notify::{Notifier, Watchdog};
pub use rig::{
    load_config, register_sigterm, run, run_with, CameraWrapper, ConsoleIo, Hooks, Report, RigArgs,
    RECORDING_DIR,
};
