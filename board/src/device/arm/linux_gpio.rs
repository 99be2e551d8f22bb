//! Linux GPIO pins for the stepper arm (feature `gpio`): thin constructors over
//! `linux-embedded-hal`'s `CdevPin` (GPIO character device, `/dev/gpiochipN`).
//!
//! Lines are found by offset or by the name the kernel reports (`gpioinfo`), requested with
//! consumer label `spherefit`; outputs start low. Nothing here is tested on hardware in CI:
//! the stepper logic above these pins is tested with embedded-hal-mock in
//! [`crate::device::StepperArm`].

use core::fmt;
use std::path::{Path, PathBuf};

use embedded_hal::digital::{ErrorType, OutputPin};
use linux_embedded_hal::gpio_cdev::{self, Chip, LineRequestFlags};
use linux_embedded_hal::{CdevPin, CdevPinError, Delay};

use super::lines::{GpioLines, LineRef};
use super::stepper::{StepperArm, StepperConfig};

/// Consumer label the lines are requested with (shown by `gpioinfo`).
pub const CONSUMER: &str = "spherefit";

/// A driver-enable output that may be absent (enable hard-wired on the driver board).
pub struct OptionalPin(pub Option<CdevPin>);

impl fmt::Debug for OptionalPin {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(if self.0.is_some() {
            "OptionalPin(Some)"
        } else {
            "OptionalPin(None)"
        })
    }
}

impl ErrorType for OptionalPin {
    type Error = CdevPinError;
}

impl OutputPin for OptionalPin {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        self.0.as_mut().map_or(Ok(()), |p| p.set_low())
    }
    fn set_high(&mut self) -> Result<(), Self::Error> {
        self.0.as_mut().map_or(Ok(()), |p| p.set_high())
    }
}

/// The stepper arm on Linux GPIO.
pub type GpioStepperArm = StepperArm<CdevPin, CdevPin, OptionalPin, CdevPin, Delay>;

/// The chip could not be opened, or a line not found or requested.
#[derive(Debug)]
#[non_exhaustive]
pub enum GpioError {
    /// The character device could not be opened.
    Chip {
        /// The chip.
        chip: PathBuf,
        /// The kernel's answer.
        source: gpio_cdev::Error,
    },
    /// No line of that name on the chip (see `gpioinfo`).
    NoSuchLine {
        /// The chip.
        chip: PathBuf,
        /// The line asked for.
        line: LineRef,
    },
    /// The line exists but could not be requested (busy, out of range, permissions).
    Request {
        /// The chip.
        chip: PathBuf,
        /// The line.
        line: LineRef,
        /// Why.
        source: Box<dyn std::error::Error + Send + Sync + 'static>,
    },
}

impl fmt::Display for GpioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            GpioError::Chip { chip, .. } => write!(f, "{}: cannot open the chip", chip.display()),
            GpioError::NoSuchLine { chip, line } => {
                write!(
                    f,
                    "{} {line}: no line with this name on the chip",
                    chip.display()
                )
            }
            GpioError::Request { chip, line, .. } => {
                write!(f, "{} {line}: cannot request it", chip.display())
            }
        }
    }
}

impl std::error::Error for GpioError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            GpioError::Chip { source, .. } => Some(source),
            GpioError::Request { source, .. } => Some(source.as_ref()),
            GpioError::NoSuchLine { .. } => None,
        }
    }
}

/// Requests `line` on `chip` as an output (initially low) or an input.
pub fn request_line(
    chip: &mut Chip,
    path: &Path,
    line: &LineRef,
    output: bool,
) -> Result<CdevPin, GpioError> {
    let err = |source: Box<dyn std::error::Error + Send + Sync + 'static>| GpioError::Request {
        chip: path.to_path_buf(),
        line: line.clone(),
        source,
    };
    let l = match line {
        LineRef::Offset(o) => chip.get_line(*o).map_err(|e| err(Box::new(e)))?,
        LineRef::Name(n) => chip
            .lines()
            .find(|l| {
                l.info()
                    .ok()
                    .and_then(|i| i.name().map(|s| s == n))
                    .unwrap_or(false)
            })
            .ok_or_else(|| GpioError::NoSuchLine {
                chip: path.to_path_buf(),
                line: line.clone(),
            })?,
    };
    let flags = if output {
        LineRequestFlags::OUTPUT
    } else {
        LineRequestFlags::INPUT
    };
    let handle = l
        .request(flags, 0, CONSUMER)
        .map_err(|e| err(Box::new(e)))?;
    CdevPin::new(handle).map_err(|e| err(Box::new(e)))
}

/// Opens the chip, requests the step, dir, enable and home `lines`, and drives them with
/// the stepper's parameters `cfg`.
pub fn open_gpio_arm(lines: &GpioLines, cfg: StepperConfig) -> Result<GpioStepperArm, GpioError> {
    let mut chip = Chip::new(&lines.chip).map_err(|source| GpioError::Chip {
        chip: lines.chip.clone(),
        source,
    })?;
    let step = request_line(&mut chip, &lines.chip, &lines.step, true)?;
    let dir = request_line(&mut chip, &lines.chip, &lines.dir, true)?;
    let enable = match &lines.enable {
        Some(l) => OptionalPin(Some(request_line(&mut chip, &lines.chip, l, true)?)),
        None => OptionalPin(None),
    };
    let home = request_line(&mut chip, &lines.chip, &lines.home, false)?;
    Ok(StepperArm::new(step, dir, enable, home, Delay, cfg))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_chip_names_the_path() {
        let lines = GpioLines {
            chip: "/dev/gpiochip-nonexistent".into(),
            step: LineRef::Offset(17),
            dir: LineRef::Offset(27),
            enable: None,
            home: LineRef::Name("GPIO23".into()),
        };
        let Err(e) = open_gpio_arm(&lines, StepperConfig::new(10.0, 10.0, 10.0)) else {
            panic!("opened a nonexistent chip");
        };
        assert!(matches!(e, GpioError::Chip { .. }), "{e:?}");
        assert_eq!(
            e.to_string(),
            "/dev/gpiochip-nonexistent: cannot open the chip"
        );
        assert!(
            std::error::Error::source(&e).is_some(),
            "the kernel's answer"
        );
    }
}
