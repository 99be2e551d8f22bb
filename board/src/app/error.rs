//! Why the rig stopped with an error ([`RigError`]: one variant per decision the operator or
//! a caller can make), and [`OneLine`], the error with its causes as the binary prints it.

use std::fmt;
use std::path::PathBuf;

use super::config::ConfigError;
use crate::session::SessionError;
use crate::storage::RecordingError;

/// The cause of a [`RigError::Device`]: any driver's error.
pub type Cause = Box<dyn std::error::Error + Send + Sync + 'static>;

/// Why the rig stopped with an error. Each names the device, file or field in one line
/// ([`OneLine`]); the cause is the [`source`](std::error::Error::source).
#[derive(Debug)]
#[non_exhaustive]
pub enum RigError {
    /// The config file or a command-line override is unusable (names file:line:column or
    /// the field): fix the config.
    Config(ConfigError),
    /// A device could not be opened or brought up: `device` names it (`camera /dev/video0`,
    /// `replay camera`, `arm: GRBL on /dev/ttyUSB0`, `console /dev/ttyGS0`): check the
    /// device, its cable or its path.
    Device {
        /// The device and its path.
        device: String,
        /// The driver's error.
        source: Cause,
    },
    /// A replay camera's recording holds no committed position.
    EmptyRecording {
        /// The recording directory.
        dir: PathBuf,
    },
    /// This build lacks the feature the config needs (`v4l`, `serial`, `gpio`).
    Unsupported {
        /// The device the config names.
        device: String,
        /// The cargo feature that would open it.
        feature: &'static str,
    },
    /// A new run over an existing recording: continue it with `--resume` or choose another
    /// `--out`.
    RecordingExists {
        /// The recording directory.
        dir: PathBuf,
    },
    /// `--resume` of a recording this config did not make.
    NotResumable {
        /// The recording directory.
        dir: PathBuf,
        /// What does not match.
        why: Mismatch,
    },
    /// The recording could not be created or reopened (`resume` is whether it was
    /// `--resume`).
    Recording {
        /// Reopening for `--resume` (else creating).
        resume: bool,
        /// The recording's error.
        source: RecordingError,
    },
    /// `--resume`: replaying the committed positions failed.
    Replay {
        /// The recording directory.
        dir: PathBuf,
        /// Why.
        source: SessionError,
    },
    /// The session stopped with an error (the position in flight is discarded; the
    /// recording stays resumable).
    Session(SessionError),
    /// The SIGTERM/SIGINT handler could not be installed.
    Signal {
        /// The signal number.
        signal: i32,
        /// The OS's error.
        source: std::io::Error,
    },
}

/// How a recording differs from what this config would record.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Mismatch {
    /// Another camera (format, size) or bracket.
    CameraOrBracket,
    /// Another plan (fixed against adaptive, or other adaptive settings).
    Plan,
    /// More positions than the plan has.
    TooManyPositions {
        /// In the recording.
        recorded: usize,
        /// In the plan.
        planned: usize,
    },
    /// Position `k` is elsewhere in the plan.
    Position {
        /// Index.
        k: usize,
        /// Where it was recorded.
        recorded: f64,
        /// Where the plan has it.
        planned: f64,
    },
}

impl fmt::Display for RigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            RigError::Config(e) => e.fmt(f),
            RigError::Device { device, .. } => f.write_str(device),
            RigError::EmptyRecording { dir } => write!(
                f,
                "replay camera: {}: the recording has no committed positions",
                dir.display()
            ),
            RigError::Unsupported { device, feature } => write!(
                f,
                "{device}: this build has no support for it (feature `{feature}`)"
            ),
            RigError::RecordingExists { dir } => write!(
                f,
                "{}: a recording already exists here; use --resume to continue it or choose another --out",
                dir.display()
            ),
            RigError::NotResumable { dir, why } => {
                write!(f, "--resume: {}: ", dir.display())?;
                match why {
                    Mismatch::CameraOrBracket => {
                        f.write_str("recorded with another camera or bracket than this config's")
                    }
                    Mismatch::Plan => f.write_str(
                        "recorded with another plan than this config's ([session] plan, positions, candidates, target_rel_sigma, max_positions)",
                    ),
                    Mismatch::TooManyPositions { recorded, planned } => {
                        write!(f, "holds {recorded} positions, the plan only {planned}")
                    }
                    Mismatch::Position {
                        k,
                        recorded,
                        planned,
                    } => write!(
                        f,
                        "position {k} was recorded at {recorded} but the plan has {planned}"
                    ),
                }
            }
            RigError::Recording { resume: true, .. } => f.write_str("--resume"),
            RigError::Recording { resume: false, .. } => f.write_str("recording"),
            RigError::Replay { dir, .. } => write!(f, "--resume: replaying {}", dir.display()),
            RigError::Session(e) => e.fmt(f),
            RigError::Signal { signal, .. } => {
                write!(f, "cannot install the handler for signal {signal}")
            }
        }
    }
}

impl std::error::Error for RigError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            // Transparent: these print as the error they wrap.
            RigError::Config(e) => e.source(),
            RigError::Session(e) => e.source(),
            RigError::Device { source, .. } => Some(source.as_ref()),
            RigError::Recording { source, .. } => Some(source),
            RigError::Replay { source, .. } => Some(source),
            RigError::Signal { source, .. } => Some(source),
            RigError::EmptyRecording { .. }
            | RigError::Unsupported { .. }
            | RigError::RecordingExists { .. }
            | RigError::NotResumable { .. } => None,
        }
    }
}

impl From<ConfigError> for RigError {
    fn from(e: ConfigError) -> Self {
        RigError::Config(e)
    }
}

impl From<SessionError> for RigError {
    fn from(e: SessionError) -> Self {
        RigError::Session(e)
    }
}

/// An error and every cause below it, joined by `: ` on one line (`arm: cannot open serial
/// port /dev/ttyUSB0: No such file or directory`), as `spherefit-rig` prints it.
#[derive(Clone, Copy)]
pub struct OneLine<'a>(pub &'a (dyn std::error::Error + 'static));

impl fmt::Display for OneLine<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)?;
        let mut cause = self.0.source();
        while let Some(e) = cause {
            write!(f, ": {e}")?;
            cause = e.source();
        }
        Ok(())
    }
}

impl fmt::Debug for OneLine<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_line_joins_every_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such tty");
        let e = RigError::Device {
            device: "console /dev/ttyGS0".into(),
            source: Box::new(io),
        };
        assert_eq!(e.to_string(), "console /dev/ttyGS0");
        assert_eq!(OneLine(&e).to_string(), "console /dev/ttyGS0: no such tty");
        let e = RigError::RecordingExists {
            dir: "/tmp/s/recording".into(),
        };
        assert!(OneLine(&e)
            .to_string()
            .starts_with("/tmp/s/recording: a recording already exists here"));
    }
}
