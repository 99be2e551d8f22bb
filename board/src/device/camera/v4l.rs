//! A V4L2 camera (feature `v4l`): open by path, a fixed pixel format and size, manual
//! exposure, mmap streaming, and rejection of frames taken before a new exposure took
//! effect.
//!
//! * Formats: those of [`crate::device::pixfmt`], converted to `u16` grey/RGB samples in a buffer the
//!   camera owns and lends to [`Camera::capture`]'s closure as a [`FrameView`].
//! * Exposure: `V4L2_CID_EXPOSURE_AUTO` = `V4L2_EXPOSURE_MANUAL`, then
//!   `V4L2_CID_EXPOSURE_ABSOLUTE` in 100 µs units; the value read back is what
//!   [`Camera::set_exposure`] returns (the driver rounds and clamps).
//! * Positions: [`Camera::begin_position`] stops streaming (`VIDIOC_STREAMOFF`, which
//!   removes every buffer from the driver's incoming and outgoing queues, filled or not);
//!   the next capture queues the buffers again and restarts it (`VIDIOC_STREAMON`). A frame
//!   is only exposed while the stream is on, so every frame delivered after the call was
//!   exposed after it: none taken while the arm was moving survives in a queued buffer.
//!   This costs one stream restart per light position (the mmap buffers are kept).
//! * Which frames count: every dequeued frame goes through a [`FrameGate`] (the rules, and
//!   the measurements they rest on, are in [`crate::device::gate`]): its exposure must have
//!   begun after the arm came to rest (by its `CLOCK_MONOTONIC` stamp, never trusted to be
//!   later than the dequeue), it must come from a buffer queued after the last exposure
//!   change (or be proven later by stamps that never ran ahead), then `lag_frames` more are
//!   dropped, and its level must have followed the exposure change. After `max_stale` drops
//!   in a row `capture` fails, saying how many each rule dropped.
//! * Format: the driver may answer `VIDIOC_S_FMT` with another format or size than asked;
//!   [`V4lCamera::open`] then refuses ([`V4lError::FormatRefused`]) rather than record
//!   something the config did not ask for.
//!
//! Not tested here: there is no camera on the build machine. The conversions and the gate
//! are pure and unit-tested in [`crate::device::pixfmt`]; this file is the thin ioctl layer.

use core::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use spherefit::FrameView;
use v4l::buffer::{Flags, Type};
use v4l::control::{Control, Value};
use v4l::io::mmap::Stream;
use v4l::io::traits::{CaptureStream, Stream as _};
use v4l::video::Capture;
use v4l::{Device, FourCC};

use crate::clock::monotonic_now;
use crate::device::gate::{FrameGate, FrameTime, Stale, Verdict};
use crate::device::pixfmt::{convert, mean_level, ConvertError, PixelFormat};
use crate::device::{Camera, CameraInfo, DeviceError, Frame, FrameData};

/// `V4L2_CID_EXPOSURE_AUTO` (`V4L2_CID_CAMERA_CLASS_BASE + 1`).
const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
/// `V4L2_CID_EXPOSURE_ABSOLUTE` (`V4L2_CID_CAMERA_CLASS_BASE + 2`), 100 µs units.
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
/// `V4L2_EXPOSURE_MANUAL`.
const EXPOSURE_MANUAL: i64 = 1;
/// Seconds per unit of `V4L2_CID_EXPOSURE_ABSOLUTE`.
const EXPOSURE_UNIT_S: f64 = 100e-6;
/// Every how many samples the brightness check reads.
const MEAN_STEP: usize = 7;

/// How to open the camera.
#[derive(Debug, Clone, PartialEq)]
pub struct V4lConfig {
    /// Device path.
    pub path: PathBuf,
    /// Fourcc to request; `None` keeps the driver's current format (must be supported).
    pub fourcc: Option<[u8; 4]>,
    /// Width to request, pixels (`None`: current).
    pub width: Option<u32>,
    /// Height to request, pixels (`None`: current).
    pub height: Option<u32>,
    /// mmap buffers.
    pub buffers: u32,
    /// Frames always dropped after an exposure change.
    pub lag_frames: u32,
    /// Consecutive rejected frames after which `capture` gives up.
    pub max_stale: u32,
    /// Per-frame dequeue timeout.
    pub timeout: Duration,
}

impl V4lConfig {
    /// Defaults for a device path.
    pub fn new(path: impl Into<PathBuf>) -> Self {
        V4lConfig {
            path: path.into(),
            fourcc: None,
            width: None,
            height: None,
            buffers: 4,
            lag_frames: 2,
            max_stale: 30,
            timeout: Duration::from_secs(5),
        }
    }
}

/// Why the camera failed.
#[derive(Debug)]
#[non_exhaustive]
pub enum V4lError {
    /// An ioctl or open failed.
    Io {
        /// Device path.
        path: PathBuf,
        /// What was being done (`open`, `set format`, `set exposure`, `dequeue`, ...).
        during: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The device's format is not one we convert.
    Unsupported {
        /// Device path.
        path: PathBuf,
        /// Its fourcc.
        fourcc: [u8; 4],
    },
    /// A frame could not be converted.
    Convert(ConvertError),
    /// The converted samples did not form a valid frame (a bug: conversion sizes them).
    Frame(spherefit::image::ImageError),
    /// The exposure never seemed to take effect, or no frame exposed after the move came.
    Stale {
        /// Frames dropped in a row.
        dropped: u32,
        /// Of those, by rule: before rest, before the change, lag, old level.
        by_rule: [u32; 4],
    },
    /// The driver gave another pixel format or size than the one asked for.
    FormatRefused {
        /// Device path.
        path: PathBuf,
        /// Asked: fourcc, width, height (`None`: keep the driver's).
        asked: (Option<[u8; 4]>, Option<u32>, Option<u32>),
        /// What the driver set instead.
        got: ([u8; 4], u32, u32),
    },
}

impl fmt::Display for V4lError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            V4lError::Io {
                path,
                during,
                source,
            } => write!(f, "{}: {during}: {source}", path.display()),
            V4lError::Unsupported { path, fourcc } => write!(
                f,
                "{}: pixel format {:?} not supported (YUYV GREY RGB3 Y16 Bayer 8/16)",
                path.display(),
                String::from_utf8_lossy(fourcc)
            ),
            V4lError::Convert(e) => write!(f, "frame conversion: {e}"),
            V4lError::Frame(e) => write!(f, "converted frame: {e}"),
            V4lError::Stale { dropped, by_rule } => write!(
                f,
                "{dropped} frames in a row looked taken before the new exposure or the end of the move ({} exposed before the arm came to rest, {} not known after the exposure change, {} lag, {} at the old level); giving up",
                by_rule[0], by_rule[1], by_rule[2], by_rule[3]
            ),
            V4lError::FormatRefused { path, asked, got } => {
                let four = |c: &[u8; 4]| String::from_utf8_lossy(c).into_owned();
                let (af, aw, ah) = asked;
                write!(
                    f,
                    "{}: the driver cannot give the configured format {} {}x{}; it offers {} {}x{} (set camera.pixel_format/width/height to what the camera supports: v4l2-ctl --list-formats-ext)",
                    path.display(),
                    af.as_ref().map_or("(current)".into(), four),
                    aw.map_or("-".into(), |w| w.to_string()),
                    ah.map_or("-".into(), |h| h.to_string()),
                    four(&got.0),
                    got.1,
                    got.2
                )
            }
        }
    }
}

impl std::error::Error for V4lError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            V4lError::Io { source, .. } => Some(source),
            V4lError::Convert(e) => Some(e),
            V4lError::Frame(e) => Some(e),
            _ => None,
        }
    }
}

/// A V4L2 capture device.
pub struct V4lCamera {
    cfg: V4lConfig,
    dev: Device,
    stream: Option<Stream<'static>>,
    format: PixelFormat,
    width: u32,
    height: u32,
    stride: usize,
    samples: Vec<u16>,
    gate: FrameGate,
    exposure_s: f64,
    /// Frames dropped at the current position, by rule (see [`V4lError::Stale`]).
    dropped: [u32; 4],
}

impl fmt::Debug for V4lCamera {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("V4lCamera")
            .field("path", &self.cfg.path)
            .field("format", &self.format)
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

fn io<'a>(path: &'a Path, during: &'static str) -> impl FnOnce(std::io::Error) -> V4lError + 'a {
    move |source| V4lError::Io {
        path: path.to_path_buf(),
        during,
        source,
    }
}

impl V4lCamera {
    /// Opens the device and sets the requested format. Streaming starts at the first
    /// capture, so the first exposure can be set before any frame exists.
    pub fn open(cfg: V4lConfig) -> Result<Self, V4lError> {
        let dev = Device::with_path(&cfg.path).map_err(io(&cfg.path, "open"))?;
        let mut fmt = dev.format().map_err(io(&cfg.path, "get format"))?;
        if let Some(f) = cfg.fourcc {
            fmt.fourcc = FourCC::new(&f);
        }
        if let Some(w) = cfg.width {
            fmt.width = w;
        }
        if let Some(h) = cfg.height {
            fmt.height = h;
        }
        let fmt = dev.set_format(&fmt).map_err(io(&cfg.path, "set format"))?;
        let refused = cfg.fourcc.is_some_and(|f| f != fmt.fourcc.repr)
            || cfg.width.is_some_and(|w| w != fmt.width)
            || cfg.height.is_some_and(|h| h != fmt.height);
        if refused {
            return Err(V4lError::FormatRefused {
                path: cfg.path.clone(),
                asked: (cfg.fourcc, cfg.width, cfg.height),
                got: (fmt.fourcc.repr, fmt.width, fmt.height),
            });
        }
        let format =
            PixelFormat::from_fourcc(fmt.fourcc.repr).ok_or_else(|| V4lError::Unsupported {
                path: cfg.path.clone(),
                fourcc: fmt.fourcc.repr,
            })?;
        let gate = FrameGate::new(cfg.buffers, cfg.lag_frames);
        Ok(V4lCamera {
            stride: (fmt.stride as usize).max(format.row_bytes(fmt.width as usize)),
            width: fmt.width,
            height: fmt.height,
            format,
            dev,
            stream: None,
            samples: Vec::new(),
            gate,
            exposure_s: 0.0,
            dropped: [0; 4],
            cfg,
        })
    }

    fn ensure_stream(&mut self) -> Result<&mut Stream<'static>, V4lError> {
        if self.stream.is_none() {
            let mut s = Stream::with_buffers(&self.dev, Type::VideoCapture, self.cfg.buffers)
                .map_err(io(&self.cfg.path, "mmap buffers"))?;
            s.set_timeout(self.cfg.timeout);
            self.stream = Some(s);
        }
        Ok(self.stream.as_mut().expect("stream just created"))
    }

    fn set_exposure_impl(&mut self, seconds: f64) -> Result<f64, V4lError> {
        let path = self.cfg.path.clone();
        self.dev
            .set_control(Control {
                id: CID_EXPOSURE_AUTO,
                value: Value::Integer(EXPOSURE_MANUAL),
            })
            .map_err(io(&path, "set manual exposure"))?;
        let units = (seconds / EXPOSURE_UNIT_S).round().max(1.0) as i64;
        self.dev
            .set_control(Control {
                id: CID_EXPOSURE_ABSOLUTE,
                value: Value::Integer(units),
            })
            .map_err(io(&path, "set exposure"))?;
        let actual = match self
            .dev
            .control(CID_EXPOSURE_ABSOLUTE)
            .map_err(io(&path, "read exposure"))?
            .value
        {
            Value::Integer(v) => v as f64 * EXPOSURE_UNIT_S,
            _ => units as f64 * EXPOSURE_UNIT_S,
        };
        if (actual - self.exposure_s).abs() > 0.5 * EXPOSURE_UNIT_S {
            self.gate
                .exposure_changed(actual, monotonic_now().as_micros() as u64);
        }
        self.exposure_s = actual;
        Ok(actual)
    }

    /// Frames dropped at the current position so far, by rule: exposed before the arm came
    /// to rest, not known after the exposure change, lag, old level.
    pub fn dropped_at_position(&self) -> [u32; 4] {
        self.dropped
    }

    fn begin_position_impl(&mut self, settled_at: Option<Duration>) -> Result<(), V4lError> {
        self.gate
            .begin_position(settled_at.map(|t| t.as_micros() as u64));
        self.dropped = [0; 4];
        if let Some(stream) = self.stream.as_mut() {
            // STREAMOFF drops every queued and filled buffer; the next `next()` requeues
            // them all and turns the stream back on (the v4l crate tracks that).
            stream
                .stop()
                .map_err(io(&self.cfg.path, "stop streaming at a new position"))?;
        }
        Ok(())
    }

    fn capture_impl(&mut self, consume: &mut dyn FnMut(&Frame<'_>)) -> Result<(), V4lError> {
        let (format, w, h, stride) = (
            self.format,
            self.width as usize,
            self.height as usize,
            self.stride,
        );
        let path = self.cfg.path.clone();
        let max_stale = self.cfg.max_stale;
        let mut in_a_row = [0u32; 4];
        self.ensure_stream()?;
        loop {
            let Some(stream) = self.stream.as_mut() else {
                unreachable!("ensure_stream created it");
            };
            let (buf, meta) = stream.next().map_err(io(&path, "dequeue frame"))?;
            let dequeued_us = monotonic_now().as_micros() as u64;
            let ts_us = meta.timestamp.sec as u64 * 1_000_000 + meta.timestamp.usec as u64;
            let sequence = meta.sequence as u64;
            let flags = meta.flags;
            let time = FrameTime {
                stamp_us: (flags & Flags::TIMESTAMP_MASK == Flags::TIMESTAMP_MONOTONIC)
                    .then_some(ts_us),
                soe: flags & Flags::TSTAMP_SRC_MASK == Flags::TSTAMP_SRC_SOE,
                dequeued_us,
            };
            let verdict = match self.gate.timing(&time, self.exposure_s) {
                Err(why) => Verdict::Drop(why),
                Ok(()) => {
                    // Some drivers leave bytesused at 0 for fixed-size raw formats.
                    let used = match meta.bytesused as usize {
                        0 => buf.len(),
                        n => n.min(buf.len()),
                    };
                    let (ch, depth) =
                        convert(format, &buf[..used], w, h, stride, &mut self.samples)
                            .map_err(V4lError::Convert)?;
                    let max_code = ((1u32 << depth) - 1) as f64;
                    let mean = mean_level(&self.samples, MEAN_STEP);
                    let v = self.gate.level(mean, max_code, self.exposure_s);
                    if v == Verdict::Accept {
                        let view =
                            FrameView::new_checked(&self.samples, w as u32, h as u32, ch, depth)
                                .map_err(V4lError::Frame)?;
                        consume(&Frame {
                            data: FrameData::Ldr(view),
                            sequence,
                            timestamp_us: ts_us,
                            exposure_s: self.exposure_s,
                        });
                        return Ok(());
                    }
                    v
                }
            };
            if let Verdict::Drop(why) = verdict {
                let i = rule_index(why);
                in_a_row[i] += 1;
                self.dropped[i] += 1;
                let dropped = in_a_row.iter().sum();
                if dropped >= max_stale {
                    return Err(V4lError::Stale {
                        dropped,
                        by_rule: in_a_row,
                    });
                }
            }
        }
    }
}

/// The index of a rule in [`V4lError::Stale::by_rule`].
fn rule_index(why: Stale) -> usize {
    match why {
        Stale::BeforeRest => 0,
        Stale::BeforeChange => 1,
        Stale::Lag => 2,
        Stale::OldBrightness => 3,
    }
}

impl Camera for V4lCamera {
    fn info(&self) -> CameraInfo {
        CameraInfo {
            pixel_format: String::from_utf8_lossy(&self.format.fourcc()).into_owned(),
            width: self.width,
            height: self.height,
            channels: self.format.channels(),
            bit_depth: self.format.bit_depth(),
        }
    }
    fn begin_position(
        &mut self,
        _k: usize,
        _commanded: f64,
        settled_at: Option<Duration>,
    ) -> Result<(), DeviceError> {
        Ok(self.begin_position_impl(settled_at)?)
    }
    fn set_exposure(&mut self, seconds: f64) -> Result<f64, DeviceError> {
        Ok(self.set_exposure_impl(seconds)?)
    }
    fn capture(&mut self, consume: &mut dyn FnMut(&Frame<'_>)) -> Result<(), DeviceError> {
        Ok(self.capture_impl(consume)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opening_a_missing_device_names_the_path() {
        let e = V4lCamera::open(V4lConfig::new("/dev/video-nonexistent")).unwrap_err();
        assert!(
            e.to_string().starts_with("/dev/video-nonexistent: open: "),
            "{e}"
        );
    }

    #[test]
    fn exposure_units_are_100_microseconds() {
        assert_eq!((0.04 / EXPOSURE_UNIT_S).round() as i64, 400);
        // The constants match the kernel headers the v4l crate was generated from.
        assert_eq!(CID_EXPOSURE_AUTO, v4l::v4l_sys::V4L2_CID_EXPOSURE_AUTO);
        assert_eq!(
            CID_EXPOSURE_ABSOLUTE,
            v4l::v4l_sys::V4L2_CID_EXPOSURE_ABSOLUTE
        );
        assert_eq!(
            EXPOSURE_MANUAL,
            v4l::v4l_sys::v4l2_exposure_auto_type_V4L2_EXPOSURE_MANUAL as i64
        );
    }
}
