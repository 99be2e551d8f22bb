//! The rig's TOML configuration (`spherefit-rig --config FILE`).
//!
//! Sections: `[camera]` (`device = "/dev/video0"`, `replay = "DIR"` or `synth =
//! "stripes"|"marble"|"FILE.toml"`), `[arm]` (`grbl = "/dev/ttyUSB0"` with
//! baud/axis/units/feed/home, an `[arm.gpio]` table of step/dir/enable/home lines, or an
//! `[arm.virtual]` table: the simulated arm), `[console]`, `[session]` (positions,
//! exposures, settle time, output directory), optional `[geometry]` ([`GeometryHints`]) and
//! `[intrinsics]`.
//!
//! Guarantees: unknown keys are errors (`deny_unknown_fields` everywhere), syntax and type
//! errors carry the file, line and column, and [`Config::validate`] (run by
//! [`Config::from_toml`]) rejects choices that exclude each other or values that cannot
//! work, naming the field. After a successful parse every accessor is infallible.
//!
//! Units: arm positions in `arm.units` (`deg` or `mm`); exposures in seconds; settle time in
//! milliseconds; GPIO speeds in units/s and accelerations in units/s².

use core::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::device::{GpioLines, LineRef, StepperConfig, VirtualArmConfig};
use crate::protocol::gcode::Axis;
use crate::storage::{GeometryHints, Intrinsics};

/// The whole configuration file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Where frames come from.
    pub camera: CameraConfig,
    /// What moves the light.
    pub arm: ArmConfig,
    /// The operator console; absent means status lines on stdout and no commands.
    #[serde(default)]
    pub console: Option<ConsoleSection>,
    /// The capture plan.
    pub session: SessionConfig,
    /// Geometry known in advance.
    #[serde(default)]
    pub geometry: GeometryHints,
    /// Pinhole intrinsics; absent means an orthographic view.
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
}

/// `[camera]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// V4L2 device path (`/dev/video0`, `/dev/spherefit-camera`).
    #[serde(default)]
    pub device: Option<PathBuf>,
    /// A recording directory to replay instead of a device.
    #[serde(default)]
    pub replay: Option<PathBuf>,
    /// The virtual rig's synthetic camera instead of a device: `stripes`, `marble` or a
    /// scene file (docs/synth.md); needs the virtual arm (`[arm.virtual]`).
    #[serde(default)]
    pub synth: Option<String>,
    /// V4L2 fourcc to request (`YUYV`, `GREY`, `RGB3`, `Y16 `, `BA81`, `RG16`, ...).
    #[serde(default)]
    pub pixel_format: Option<String>,
    /// Requested width, pixels.
    #[serde(default)]
    pub width: Option<u32>,
    /// Requested height, pixels.
    #[serde(default)]
    pub height: Option<u32>,
    /// mmap buffers to queue.
    #[serde(default = "default_buffers")]
    pub buffers: u32,
    /// Frames to drop after an exposure change even if they look right (UVC lag).
    #[serde(default = "default_lag")]
    pub lag_frames: u32,
}

fn default_buffers() -> u32 {
    4
}
fn default_lag() -> u32 {
    2
}

/// Where the camera's frames come from, once validated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraSource<'a> {
    /// A V4L2 device.
    Device(&'a Path),
    /// A recording.
    Replay(&'a Path),
    /// The synthetic scene of the virtual rig (a preset name or a scene file).
    Synth(&'a str),
}

impl CameraConfig {
    /// The one source given (checked by [`Config::validate`]).
    pub fn source(&self) -> CameraSource<'_> {
        match (&self.device, &self.replay, &self.synth) {
            (Some(d), _, _) => CameraSource::Device(d),
            (None, Some(r), _) => CameraSource::Replay(r),
            (None, None, Some(s)) => CameraSource::Synth(s),
            // validate() guarantees one is set.
            (None, None, None) => CameraSource::Device(Path::new("/dev/video0")),
        }
    }
}

/// Units of arm positions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Units {
    /// Degrees (a rotary arm; GRBL's steps/mm holds steps/degree).
    Deg,
    /// Millimetres.
    Mm,
}

impl Units {
    /// The name recorded in the recording header (`deg`/`mm`).
    pub fn name(self) -> &'static str {
        match self {
            Units::Deg => "deg",
            Units::Mm => "mm",
        }
    }
}

fn default_units() -> Units {
    Units::Deg
}
fn default_baud() -> u32 {
    115_200
}
fn default_axis() -> Axis {
    Axis::X
}

/// `[arm]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// Serial port of a GRBL 1.1 controller.
    #[serde(default)]
    pub grbl: Option<String>,
    /// Baud rate for `grbl`.
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Axis the arm is on (GRBL).
    #[serde(default = "default_axis")]
    pub axis: Axis,
    /// Position units.
    #[serde(default = "default_units")]
    pub units: Units,
    /// Feed for G1 moves, units/min (GRBL); absent = G0 rapids.
    #[serde(default)]
    pub feed: Option<f64>,
    /// Run a homing cycle (`$H`, needs `$22=1`; or the GPIO switch seek) at start.
    #[serde(default)]
    pub home: bool,
    /// GRBL: the machine coordinate (MPos) of session position 0, set as the G54 work
    /// origin after homing (`G10 L2 P1 X…`). GRBL 1.1's machine travel after `$H` is
    /// `−$130 … 0`, so a plan of −60 … 60 needs an origin such as −100; the rig refuses a
    /// plan that would leave the travel before the first move.
    #[serde(default)]
    pub work_origin: Option<f64>,
    /// A step/dir driver on GPIO lines instead of GRBL.
    #[serde(default)]
    pub gpio: Option<GpioArmConfig>,
    /// The virtual rig's simulated arm instead of hardware (`[arm.virtual]`).
    #[serde(default, rename = "virtual")]
    pub virtual_arm: Option<VirtualArmSection>,
}

/// Which arm driver, once validated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmSource<'a> {
    /// GRBL over a serial port.
    Grbl(&'a str),
    /// Step/dir over GPIO.
    Gpio(&'a GpioArmConfig),
    /// The simulated arm.
    Virtual(&'a VirtualArmSection),
}

impl ArmConfig {
    /// The one driver given (checked by [`Config::validate`]).
    pub fn source(&self) -> ArmSource<'_> {
        match (&self.grbl, &self.gpio, &self.virtual_arm) {
            (Some(p), _, _) => ArmSource::Grbl(p),
            (None, Some(g), _) => ArmSource::Gpio(g),
            (None, None, Some(v)) => ArmSource::Virtual(v),
            (None, None, None) => ArmSource::Grbl("/dev/ttyUSB0"),
        }
    }
}

/// `[arm.virtual]`: the simulated arm ([`crate::device::VirtualArm`]); every key has a
/// default ([`VirtualArmConfig::default`]), `[arm] home` decides whether it homes.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VirtualArmSection {
    /// Cruise speed, units/s.
    #[serde(default = "VirtualArmSection::default_speed")]
    pub speed: f64,
    /// Acceleration, units/s².
    #[serde(default = "VirtualArmSection::default_accel")]
    pub accel: f64,
    /// Homing seek speed, units/s.
    #[serde(default = "VirtualArmSection::default_home_speed")]
    pub home_speed: f64,
    /// Travel `[low, high]`, units; the home switch is at the low end.
    #[serde(default = "VirtualArmSection::default_travel")]
    pub travel: [f64; 2],
    /// Pull-off from the switch after homing, units.
    #[serde(default = "VirtualArmSection::default_pulloff")]
    pub pulloff: f64,
    /// Where the arm stands when switched on, units.
    #[serde(default = "VirtualArmSection::default_power_up")]
    pub power_up: f64,
    /// How long the light swings after a move, milliseconds (`[session] settle_ms` at
    /// least this long captures it at rest).
    #[serde(default = "VirtualArmSection::default_settle_ms")]
    pub settle_ms: u64,
    /// Swing amplitude at the end of a move, units.
    #[serde(default = "VirtualArmSection::default_vibration")]
    pub vibration: f64,
    /// Swing frequency, Hz.
    #[serde(default = "VirtualArmSection::default_vibration_hz")]
    pub vibration_hz: f64,
}

impl Default for VirtualArmSection {
    fn default() -> Self {
        let d = VirtualArmConfig::default();
        VirtualArmSection {
            speed: d.speed,
            accel: d.accel,
            home_speed: d.home_speed,
            travel: [d.travel.0, d.travel.1],
            pulloff: d.pulloff,
            power_up: d.power_up,
            settle_ms: d.settle.as_millis() as u64,
            vibration: d.vibration,
            vibration_hz: d.vibration_hz,
        }
    }
}

impl VirtualArmSection {
    fn default_speed() -> f64 {
        Self::default().speed
    }
    fn default_accel() -> f64 {
        Self::default().accel
    }
    fn default_home_speed() -> f64 {
        Self::default().home_speed
    }
    fn default_travel() -> [f64; 2] {
        Self::default().travel
    }
    fn default_pulloff() -> f64 {
        Self::default().pulloff
    }
    fn default_power_up() -> f64 {
        Self::default().power_up
    }
    fn default_settle_ms() -> u64 {
        Self::default().settle_ms
    }
    fn default_vibration() -> f64 {
        Self::default().vibration
    }
    fn default_vibration_hz() -> f64 {
        Self::default().vibration_hz
    }

    /// The simulated arm's parameters; `home` is `[arm] home`.
    pub fn arm_config(&self, home: bool) -> VirtualArmConfig {
        VirtualArmConfig {
            speed: self.speed,
            accel: self.accel,
            home_speed: self.home_speed,
            travel: (self.travel[0], self.travel[1]),
            pulloff: self.pulloff,
            power_up: self.power_up,
            home,
            settle: std::time::Duration::from_millis(self.settle_ms),
            vibration: self.vibration,
            vibration_hz: self.vibration_hz,
        }
    }
}

/// `[arm.gpio]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpioArmConfig {
    /// GPIO character device (`/dev/gpiochip0`).
    pub chip: PathBuf,
    /// Step output.
    pub step: LineRef,
    /// Direction output.
    pub dir: LineRef,
    /// Driver enable output (optional; absent = always enabled).
    #[serde(default)]
    pub enable: Option<LineRef>,
    /// Home limit switch input.
    pub home: LineRef,
    /// Microsteps per unit (steps/degree or steps/mm).
    pub steps_per_unit: f64,
    /// Cruise speed, units/s.
    pub max_speed: f64,
    /// Acceleration, units/s².
    pub accel: f64,
    /// Homing seek speed, units/s (default max_speed / 4).
    #[serde(default)]
    pub home_speed: Option<f64>,
    /// Largest travel searched for the switch, units.
    #[serde(default = "default_home_travel")]
    pub home_travel: f64,
    /// Pull-off from the switch after homing, units.
    #[serde(default = "default_pulloff")]
    pub pulloff: f64,
    /// The position the arm is at after homing and pull-off, units (the switch is on the
    /// negative side, so every session position must be above this).
    #[serde(default)]
    pub home_position: f64,
    /// The switch reads low when pressed (normally-open to ground with a pull-up).
    #[serde(default = "default_true")]
    pub home_active_low: bool,
    /// The enable input of the driver is active low (A4988/DRV8825/TMC).
    #[serde(default = "default_true")]
    pub enable_active_low: bool,
    /// Swap the direction sense.
    #[serde(default)]
    pub invert_dir: bool,
}

impl GpioArmConfig {
    /// The lines the driver requests.
    pub fn lines(&self) -> GpioLines {
        GpioLines {
            chip: self.chip.clone(),
            step: self.step.clone(),
            dir: self.dir.clone(),
            enable: self.enable.clone(),
            home: self.home.clone(),
        }
    }

    /// The stepper driver's parameters (switch toward negative positions; the pulled-off
    /// point is position 0).
    pub fn stepper_config(&self) -> StepperConfig {
        let mut c = StepperConfig::new(self.steps_per_unit, self.max_speed, self.accel);
        if let Some(h) = self.home_speed {
            c.home_speed = h;
            c.home_slow_speed = h / 5.0;
        }
        c.home_travel = self.home_travel;
        c.pulloff = self.pulloff;
        c.home_position = self.home_position;
        c.home_active_low = self.home_active_low;
        c.enable_active_low = self.enable_active_low;
        c.invert_dir = self.invert_dir;
        c
    }
}

fn default_home_travel() -> f64 {
    400.0
}
fn default_pulloff() -> f64 {
    1.0
}
fn default_true() -> bool {
    true
}

/// `[console]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConsoleSection {
    /// Serial tty for the console (`/dev/ttyGS0`, `/dev/ttyAMA0`).
    pub tty: String,
    /// Baud rate.
    #[serde(default = "default_baud")]
    pub baud: u32,
    /// Start without waiting for `start`.
    #[serde(default)]
    pub autostart: bool,
}

/// `[session]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionConfig {
    /// Light (arm) positions, in arm units, visited in order.
    pub positions: Vec<f64>,
    /// Exposure bracket taken at every position, seconds.
    pub exposures_s: Vec<f64>,
    /// Wait after each move before the bracket (arm vibration), milliseconds.
    #[serde(default)]
    pub settle_ms: u64,
    /// Number of materials K: `"auto"` (the default: K in 1..=4 chosen from the data after
    /// the last position, as `spherefit replay --materials auto`) or a number in
    /// 1..=[`spherefit::fit::MAX_MATERIALS`]. `spherefit replay --materials N` reproduces a
    /// session run with `materials = N`.
    #[serde(default)]
    pub materials: Materials,
    /// `"fixed"` (the default: `positions` is the plan) or `"adaptive"`: `positions` are
    /// the opening ones (at least 3), then each next position is the candidate the fit
    /// predicts to lower the largest relative σ of the ρ's and β's most, until every one
    /// is at most `target_rel_sigma` or `max_positions` were taken.
    #[serde(default)]
    pub plan: PlanKind,
    /// Adaptive plan: the candidates' span `[from, to]`, arm units (default: the span of
    /// `positions`).
    #[serde(default)]
    pub candidates: Option<[f64; 2]>,
    /// Adaptive plan: the candidates' spacing in arm units (default 2.5).
    #[serde(default = "default_candidate_step")]
    pub candidate_step: f64,
    /// Adaptive plan: stop once every ρ and β has relative σ at most this (default 0.01).
    #[serde(default = "default_target_rel_sigma")]
    pub target_rel_sigma: f64,
    /// Adaptive plan: most positions, the opening ones included (default 12).
    #[serde(default = "default_max_positions")]
    pub max_positions: usize,
    /// Recording and output directory.
    pub out: PathBuf,
}

fn default_candidate_step() -> f64 {
    2.5
}
fn default_target_rel_sigma() -> f64 {
    0.01
}
fn default_max_positions() -> usize {
    12
}

/// `[session] plan`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlanKind {
    /// `positions` is the plan.
    #[default]
    Fixed,
    /// Opening `positions`, then chosen by the predicted uncertainty.
    Adaptive,
}

impl SessionConfig {
    /// The adaptive plan this section describes, `None` for a fixed plan: the candidates
    /// every `candidate_step` from `candidates[0]` to `candidates[1]` (both ends included
    /// when the step divides the span).
    pub fn adaptive(&self) -> Option<crate::storage::AdaptivePlan> {
        if self.plan != PlanKind::Adaptive {
            return None;
        }
        let lo = self.positions.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = self
            .positions
            .iter()
            .copied()
            .fold(f64::NEG_INFINITY, f64::max);
        let [from, to] = self.candidates.unwrap_or([lo, hi]);
        let (from, to) = (from.min(to), from.max(to));
        let count = ((to - from) / self.candidate_step + 1e-9).floor() as usize + 1;
        let candidates = (0..count)
            .map(|i| from + i as f64 * self.candidate_step)
            .collect();
        Some(crate::storage::AdaptivePlan {
            opening: self.positions.clone(),
            candidates,
            target_rel_sigma: self.target_rel_sigma,
            max_positions: self.max_positions,
        })
    }

    /// Every position the session may visit: the fixed list, or an adaptive plan's opening
    /// positions and candidates (what the arm's travel must hold).
    pub fn reachable(&self) -> Vec<f64> {
        match self.adaptive() {
            None => self.positions.clone(),
            Some(a) => a.opening.iter().chain(&a.candidates).copied().collect(),
        }
    }
}

/// `[session] materials`: `"auto"` or a fixed K.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Materials {
    /// `"auto"`: K chosen from the data ([`spherefit::fit::FitConfig::select`]).
    #[default]
    Auto,
    /// This K.
    Fixed(usize),
}

impl<'de> Deserialize<'de> for Materials {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl serde::de::Visitor<'_> for V {
            type Value = Materials;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("\"auto\" or a number of materials")
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<Materials, E> {
                if s == "auto" {
                    Ok(Materials::Auto)
                } else {
                    Err(E::invalid_value(serde::de::Unexpected::Str(s), &self))
                }
            }
            fn visit_i64<E: serde::de::Error>(self, k: i64) -> Result<Materials, E> {
                usize::try_from(k)
                    .map(Materials::Fixed)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Signed(k), &self))
            }
            fn visit_u64<E: serde::de::Error>(self, k: u64) -> Result<Materials, E> {
                usize::try_from(k)
                    .map(Materials::Fixed)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Unsigned(k), &self))
            }
        }
        d.deserialize_any(V)
    }
}

impl Materials {
    /// The fit settings this choice stands for.
    pub fn fit_config(self) -> spherefit::fit::FitConfig {
        match self {
            Materials::Auto => spherefit::fit::FitConfig::default(),
            Materials::Fixed(k) => spherefit::fit::FitConfig {
                materials: k,
                select: None,
                ..spherefit::fit::FitConfig::default()
            },
        }
    }
}

/// Device overrides from the command line (see [`Config::apply_overrides`]).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Overrides {
    /// `--camera /dev/video0`, `--camera replay:DIR` or `--camera synth:SCENE`.
    pub camera: Option<String>,
    /// `--arm grbl:TTY` or `--arm virtual`.
    pub arm: Option<String>,
    /// `--console TTY`.
    pub console: Option<String>,
    /// `--out DIR`.
    pub out: Option<PathBuf>,
    /// `--plan fixed|adaptive`.
    pub plan: Option<PlanKind>,
}

/// Why a configuration could not be used. Edge error: it carries the file and the position
/// or field so the technician can fix it.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    Io {
        /// File.
        path: PathBuf,
        /// What went wrong.
        kind: std::io::ErrorKind,
    },
    /// Not a regular text file of a sane size (a FIFO, a directory, too large, not UTF-8).
    Unreadable {
        /// File.
        path: PathBuf,
        /// What it is instead.
        reason: String,
    },
    /// A geometry hint no rig can have (a zero card normal, a negative radius).
    Hint {
        /// File.
        path: PathBuf,
        /// Dotted field name (`geometry.card.normal`).
        field: String,
        /// Why.
        reason: String,
    },
    /// TOML syntax, unknown key, or wrong type.
    Syntax {
        /// File.
        path: PathBuf,
        /// 1-based line, if known.
        line: usize,
        /// 1-based column, if known.
        column: usize,
        /// The parser's message.
        message: String,
    },
    /// Well-formed but unusable.
    Invalid {
        /// File.
        path: PathBuf,
        /// Dotted field name (`arm.gpio.steps_per_unit`).
        field: &'static str,
        /// Why.
        reason: &'static str,
    },
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ConfigError::Io { path, kind } => {
                write!(f, "{}: cannot read config: {kind}", path.display())
            }
            ConfigError::Unreadable { path, reason } => {
                write!(f, "{}: config {reason}", path.display())
            }
            ConfigError::Hint {
                path,
                field,
                reason,
            } => write!(f, "{}: {field}: {reason}", path.display()),
            ConfigError::Syntax {
                path,
                line,
                column,
                message,
            } => write!(f, "{}:{line}:{column}: {message}", path.display()),
            ConfigError::Invalid {
                path,
                field,
                reason,
            } => write!(f, "{}: {field}: {reason}", path.display()),
        }
    }
}

impl std::error::Error for ConfigError {}

/// The dotted name of a `[arm.virtual]` field [`VirtualArmConfig::check`] names.
fn virtual_field(field: &str) -> &'static str {
    match field {
        "speed" => "arm.virtual.speed",
        "accel" => "arm.virtual.accel",
        "home_speed" => "arm.virtual.home_speed",
        "travel" => "arm.virtual.travel",
        "pulloff" => "arm.virtual.pulloff",
        "power_up" => "arm.virtual.power_up",
        "vibration" => "arm.virtual.vibration",
        "vibration_hz" => "arm.virtual.vibration_hz",
        _ => "arm.virtual",
    }
}

/// 1-based line and column of byte `offset` in `text`.
fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let before = &text[..offset.min(text.len())];
    let line = before.matches('\n').count() + 1;
    let column = before
        .rfind('\n')
        .map_or(before.len(), |i| before.len() - i - 1)
        + 1;
    (line, column)
}

impl Config {
    /// Reads and validates a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = crate::storage::input::read_text(path).map_err(|e| match e {
            crate::storage::input::InputError::Io(e) => ConfigError::Io {
                path: path.to_path_buf(),
                kind: e.kind(),
            },
            e => ConfigError::Unreadable {
                path: path.to_path_buf(),
                reason: e.to_string(),
            },
        })?;
        Self::from_toml(&text, path)
    }

    /// Parses and validates `text`; `path` only names the file in errors.
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| {
            let (line, column) = e.span().map_or((0, 0), |s| line_col(text, s.start));
            ConfigError::Syntax {
                path: path.to_path_buf(),
                line,
                column,
                message: e.message().to_string(),
            }
        })?;
        cfg.validate()
            .map_err(|(field, reason)| ConfigError::Invalid {
                path: path.to_path_buf(),
                field,
                reason,
            })?;
        cfg.geometry
            .check()
            .map_err(|(field, reason)| ConfigError::Hint {
                path: path.to_path_buf(),
                field: format!("geometry.{field}"),
                reason,
            })?;
        Ok(cfg)
    }

    /// Applies the command-line device overrides (`--camera
    /// /dev/video0|replay:DIR|synth:SCENE`, `--arm grbl:TTY|virtual`, `--console TTY`, `--out
    /// DIR`), then re-validates. An override replaces the whole choice (a `--camera
    /// replay:DIR` drops `device`, `--arm grbl:TTY` drops `[arm.gpio]`); `--arm virtual`
    /// keeps the file's `[arm.virtual]` table if it has one.
    pub fn apply_overrides(&mut self, o: &Overrides) -> Result<(), ConfigError> {
        let invalid = |field, reason| ConfigError::Invalid {
            path: PathBuf::from("<command line>"),
            field,
            reason,
        };
        if let Some(c) = &o.camera {
            let cam = &mut self.camera;
            if let Some(dir) = c.strip_prefix("replay:") {
                if dir.is_empty() {
                    return Err(invalid("--camera", "replay: needs a directory"));
                }
                (cam.device, cam.replay, cam.synth) = (None, Some(dir.into()), None);
            } else if let Some(scene) = c.strip_prefix("synth:") {
                if scene.is_empty() {
                    return Err(invalid(
                        "--camera",
                        "synth: needs a scene (stripes, marble or FILE.toml)",
                    ));
                }
                (cam.device, cam.replay, cam.synth) = (None, None, Some(scene.into()));
            } else if c.is_empty() {
                return Err(invalid(
                    "--camera",
                    "give a device path, replay:DIR or synth:SCENE",
                ));
            } else {
                (cam.device, cam.replay, cam.synth) = (Some(c.into()), None, None);
            }
        }
        if let Some(a) = &o.arm {
            if a == "virtual" {
                let keep = self.arm.virtual_arm.take().unwrap_or_default();
                (self.arm.grbl, self.arm.gpio) = (None, None);
                self.arm.virtual_arm = Some(keep);
            } else {
                let Some(tty) = a.strip_prefix("grbl:").filter(|t| !t.is_empty()) else {
                    return Err(invalid(
                        "--arm",
                        "expected grbl:TTY (e.g. grbl:/dev/ttyUSB0) or virtual",
                    ));
                };
                self.arm.grbl = Some(tty.to_string());
                (self.arm.gpio, self.arm.virtual_arm) = (None, None);
            }
        }
        if let Some(t) = &o.console {
            let keep = self.console.take();
            self.console = Some(ConsoleSection {
                tty: t.clone(),
                baud: keep.as_ref().map_or(default_baud(), |c| c.baud),
                autostart: keep.is_some_and(|c| c.autostart),
            });
        }
        if let Some(out) = &o.out {
            self.session.out = out.clone();
        }
        if let Some(p) = o.plan {
            self.session.plan = p;
        }
        self.validate()
            .map_err(|(field, reason)| invalid(field, reason))
    }

    /// Checks the choices the types cannot express; returns the offending field.
    pub fn validate(&self) -> Result<(), (&'static str, &'static str)> {
        let c = &self.camera;
        let sources = [c.device.is_some(), c.replay.is_some(), c.synth.is_some()];
        if sources.iter().filter(|&&s| s).count() != 1 {
            return Err((
                "camera",
                "give exactly one of `device`, `replay` or `synth`",
            ));
        }
        if c.buffers < 2 {
            return Err(("camera.buffers", "at least 2 buffers are needed to stream"));
        }
        if matches!(c.width, Some(0)) || matches!(c.height, Some(0)) {
            return Err(("camera.width", "width and height must be positive"));
        }
        if let Some(f) = &c.pixel_format {
            if f.len() != 4 {
                return Err(("camera.pixel_format", "a fourcc has exactly 4 characters"));
            }
        }
        let a = &self.arm;
        let drivers = [a.grbl.is_some(), a.gpio.is_some(), a.virtual_arm.is_some()];
        if drivers.iter().filter(|&&d| d).count() != 1 {
            return Err((
                "arm",
                "give exactly one of `grbl`, an [arm.gpio] or an [arm.virtual] table",
            ));
        }
        if let Some(v) = &a.virtual_arm {
            v.arm_config(a.home)
                .check()
                .map_err(|(field, reason)| (virtual_field(field), reason))?;
        }
        if c.synth.is_some() {
            // The synthetic scene's light is the virtual arm's, on an arc in degrees.
            if a.virtual_arm.is_none() {
                return Err((
                    "camera.synth",
                    "the synthetic camera needs the virtual arm ([arm.virtual] or --arm virtual)",
                ));
            }
            if a.units != Units::Deg {
                return Err((
                    "arm.units",
                    "the synthetic scene's arm is rotary: units must be \"deg\"",
                ));
            }
        }
        if a.baud == 0 {
            return Err(("arm.baud", "must be positive"));
        }
        if let Some(f) = a.feed {
            if !(f.is_finite() && f > 0.0) {
                return Err(("arm.feed", "must be a positive number of units/min"));
            }
        }
        if let Some(g) = &a.gpio {
            let pos = |v: f64| v.is_finite() && v > 0.0;
            if !pos(g.steps_per_unit) {
                return Err(("arm.gpio.steps_per_unit", "must be positive"));
            }
            if !pos(g.max_speed) {
                return Err(("arm.gpio.max_speed", "must be positive"));
            }
            if !pos(g.accel) {
                return Err(("arm.gpio.accel", "must be positive"));
            }
            if g.home_speed.is_some_and(|v| !pos(v)) {
                return Err(("arm.gpio.home_speed", "must be positive"));
            }
            if !pos(g.home_travel) {
                return Err(("arm.gpio.home_travel", "must be positive"));
            }
            if !(g.pulloff.is_finite() && g.pulloff >= 0.0) {
                return Err(("arm.gpio.pulloff", "must be zero or positive"));
            }
        }
        let s = &self.session;
        if s.positions.is_empty() {
            return Err(("session.positions", "at least one position"));
        }
        if s.positions.iter().any(|p| !p.is_finite()) {
            return Err(("session.positions", "positions must be finite"));
        }
        if s.exposures_s.is_empty() {
            return Err(("session.exposures_s", "at least one exposure"));
        }
        if let Materials::Fixed(k) = self.session.materials {
            if !(1..=spherefit::fit::MAX_MATERIALS).contains(&k) {
                return Err((
                    "session.materials",
                    "`auto` or a number of materials from 1 to 8",
                ));
            }
        }
        if s.exposures_s.iter().any(|e| {
            !(e.is_finite()
                && (crate::storage::MIN_EXPOSURE_S..=crate::storage::MAX_EXPOSURE_S).contains(e))
        }) {
            return Err((
                "session.exposures_s",
                "exposures must be seconds from 1e-7 to 3600",
            ));
        }
        if s.positions
            .iter()
            .enumerate()
            .any(|(k, p)| s.positions[..k].contains(p))
        {
            return Err((
                "session.positions",
                "a position is listed twice (each light position is recorded once)",
            ));
        }
        if s.plan == PlanKind::Adaptive {
            if s.positions.len() < crate::storage::MIN_OPENING {
                return Err((
                    "session.positions",
                    "an adaptive plan opens with at least 3 positions (the light's path along the arm is fitted from them)",
                ));
            }
            if !(s.candidate_step.is_finite() && s.candidate_step > 0.0) {
                return Err((
                    "session.candidate_step",
                    "must be a positive number of arm units",
                ));
            }
            if let Some(c) = s.candidates {
                if c.iter().any(|v| !v.is_finite()) {
                    return Err(("session.candidates", "[from, to]: both finite"));
                }
                if (c[1] - c[0]).abs() / s.candidate_step > 100_000.0 {
                    return Err((
                        "session.candidates",
                        "more than 100000 candidates: widen candidate_step",
                    ));
                }
            }
            if !(s.target_rel_sigma > 0.0 && s.target_rel_sigma < 1.0) {
                return Err((
                    "session.target_rel_sigma",
                    "a relative standard deviation: 0 < target < 1 (0.01 = 1%)",
                ));
            }
            if s.max_positions < s.positions.len()
                || s.max_positions > crate::storage::MAX_PLAN_POSITIONS
            {
                return Err((
                    "session.max_positions",
                    "from the number of opening positions to 1000",
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::from_toml(text, Path::new("test.toml"))
    }

    #[test]
    fn example_configs_in_board_parse() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let pi = Config::load(&dir.join("rig-pi.toml")).unwrap();
        assert_eq!(
            pi.camera.source(),
            CameraSource::Device(Path::new("/dev/spherefit-camera"))
        );
        assert_eq!(pi.arm.source(), ArmSource::Grbl("/dev/spherefit-arm"));
        assert_eq!(pi.session.positions.len(), 7);
        assert_eq!(pi.session.exposures_s.len(), 4);
        let gpio = Config::load(&dir.join("rig-gpio.toml")).unwrap();
        let ArmSource::Gpio(g) = gpio.arm.source() else {
            panic!("rig-gpio.toml has no [arm.gpio]");
        };
        assert_eq!(g.step, LineRef::Offset(17));
        assert_eq!(g.home, LineRef::Name("GPIO23".into()));
    }

    static MINIMAL: &str = r#"
[camera]
replay = "rec"
[arm]
grbl = "/dev/ttyUSB0"
[session]
positions = [0.0, 30.0]
exposures_s = [0.01]
out = "out"
"#;

    #[test]
    fn minimal_config_gets_defaults() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.camera.source(), CameraSource::Replay(Path::new("rec")));
        assert_eq!(c.arm.baud, 115_200);
        assert_eq!(c.arm.axis, Axis::X);
        assert_eq!(c.arm.units, Units::Deg);
        assert_eq!(c.camera.buffers, 4);
        assert_eq!(c.geometry, GeometryHints::default());
        assert!(c.console.is_none());
    }

    #[test]
    fn unknown_key_reports_line_and_column() {
        let text = MINIMAL.replace("grbl = ", "grbll = ");
        let e = parse(&text).unwrap_err();
        let ConfigError::Syntax {
            line,
            column,
            message,
            ..
        } = &e
        else {
            panic!("{e:?}");
        };
        assert_eq!((*line, *column), (5, 1), "{e}");
        assert!(message.contains("grbll"), "{message}");
        assert!(e.to_string().starts_with("test.toml:5:1: "), "{e}");
    }

    #[test]
    fn materials_is_auto_by_default_or_a_number_of_materials() {
        assert_eq!(parse(MINIMAL).unwrap().session.materials, Materials::Auto);
        let with = |v: &str| {
            MINIMAL.replace(
                "exposures_s = [0.01]",
                &format!("exposures_s = [0.01]\nmaterials = {v}"),
            )
        };
        assert_eq!(
            parse(&with("\"auto\"")).unwrap().session.materials,
            Materials::Auto
        );
        let two = parse(&with("2")).unwrap().session.materials;
        assert_eq!(two, Materials::Fixed(2));
        assert_eq!(two.fit_config().materials, 2);
        assert!(two.fit_config().select.is_none());
        assert!(Materials::Auto.fit_config().select.is_some());
        for bad in ["0", "9"] {
            let e = parse(&with(bad)).unwrap_err();
            assert_eq!(
                e.to_string(),
                "test.toml: session.materials: `auto` or a number of materials from 1 to 8",
                "{bad}"
            );
        }
        for bad in ["\"three\"", "-1", "2.5"] {
            let e = parse(&with(bad)).unwrap_err();
            assert!(
                matches!(e, ConfigError::Syntax { line: 9, .. }),
                "{bad}: {e}"
            );
            assert!(
                e.to_string().contains("\"auto\" or a number of materials"),
                "{bad}: {e}"
            );
        }
    }

    #[test]
    fn wrong_type_reports_position() {
        let text = MINIMAL.replace("exposures_s = [0.01]", "exposures_s = \"fast\"");
        let e = parse(&text).unwrap_err();
        assert!(
            matches!(
                e,
                ConfigError::Syntax {
                    line: 8,
                    column: 15,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn exclusive_choices_and_bad_values_name_the_field() {
        let both = MINIMAL.replace(
            "replay = \"rec\"",
            "replay = \"rec\"\ndevice = \"/dev/video0\"",
        );
        assert!(matches!(
            parse(&both),
            Err(ConfigError::Invalid {
                field: "camera",
                ..
            })
        ));
        let no_arm = MINIMAL.replace("grbl = \"/dev/ttyUSB0\"", "");
        assert!(matches!(
            parse(&no_arm),
            Err(ConfigError::Invalid { field: "arm", .. })
        ));
        let neg = MINIMAL.replace("[0.01]", "[0.01, -1.0]");
        let e = parse(&neg).unwrap_err();
        assert_eq!(
            e.to_string(),
            "test.toml: session.exposures_s: exposures must be seconds from 1e-7 to 3600"
        );
        // Issue 15: an exposure no shutter makes, a light position listed twice, a card
        // normal that is no direction.
        let tiny = MINIMAL.replace("[0.01]", "[5e-324]");
        assert!(matches!(
            parse(&tiny),
            Err(ConfigError::Invalid {
                field: "session.exposures_s",
                ..
            })
        ));
        let twice = MINIMAL.replace("[0.0, 30.0]", "[0.0, 30.0, 0.0]");
        assert!(matches!(
            parse(&twice),
            Err(ConfigError::Invalid {
                field: "session.positions",
                ..
            })
        ));
        let card = format!(
            "{MINIMAL}[geometry]\ncard = {{ center = [0.0, 0.0, -1.0], normal = [0.0, 0.0, 0.0], size = 1.0 }}\n"
        );
        let e = parse(&card).unwrap_err();
        assert!(
            matches!(&e, ConfigError::Hint { field, .. } if field == "geometry.card.normal"),
            "{e}"
        );
        let e = Config::load(Path::new("/nonexistent/rig.toml")).unwrap_err();
        assert!(matches!(e, ConfigError::Io { .. }));
    }

    #[test]
    fn command_line_overrides_replace_device_choices() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut c = Config::load(&dir.join("rig-gpio.toml")).unwrap();
        c.apply_overrides(&Overrides {
            camera: Some("replay:/tmp/rec".into()),
            arm: Some("grbl:/dev/pts/7".into()),
            console: Some("/dev/ttyGS0".into()),
            out: Some("/tmp/out".into()),
            plan: Some(PlanKind::Adaptive),
        })
        .unwrap();
        assert_eq!(
            c.camera.source(),
            CameraSource::Replay(Path::new("/tmp/rec"))
        );
        assert_eq!(c.arm.source(), ArmSource::Grbl("/dev/pts/7"));
        let con = c.console.as_ref().unwrap();
        assert_eq!((con.tty.as_str(), con.autostart), ("/dev/ttyGS0", true));
        assert_eq!(c.session.out, Path::new("/tmp/out"));
        assert_eq!(c.session.plan, PlanKind::Adaptive);
        c.apply_overrides(&Overrides {
            camera: Some("/dev/video2".into()),
            ..Overrides::default()
        })
        .unwrap();
        assert_eq!(
            c.camera.source(),
            CameraSource::Device(Path::new("/dev/video2"))
        );
        let e = c
            .apply_overrides(&Overrides {
                arm: Some("/dev/ttyUSB0".into()),
                ..Overrides::default()
            })
            .unwrap_err();
        assert_eq!(
            e.to_string(),
            "<command line>: --arm: expected grbl:TTY (e.g. grbl:/dev/ttyUSB0) or virtual"
        );
    }

    #[test]
    fn the_adaptive_example_gives_its_plan_and_bad_plans_name_the_field() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let a = Config::load(&dir.join("rig-virtual-adaptive.toml")).unwrap();
        let plan = a.session.adaptive().expect("an adaptive plan");
        assert_eq!(plan.opening, vec![-60.0, 0.0, 60.0]);
        assert_eq!(plan.candidates.len(), 69, "-85 to 85 every 2.5");
        assert_eq!((plan.candidates[0], plan.candidates[68]), (-85.0, 85.0));
        assert_eq!((plan.target_rel_sigma, plan.max_positions), (0.01, 12));
        assert!(plan.check().is_ok());
        assert_eq!(a.session.reachable().len(), 3 + 69);
        // The fixed example has no plan; --plan adaptive makes its positions the opening.
        let mut v = Config::load(&dir.join("rig-virtual.toml")).unwrap();
        assert_eq!(v.session.adaptive(), None);
        v.apply_overrides(&Overrides {
            plan: Some(PlanKind::Adaptive),
            ..Overrides::default()
        })
        .unwrap();
        let p = v.session.adaptive().unwrap();
        assert_eq!(p.opening.len(), 7);
        assert_eq!(p.candidates.first(), Some(&-60.0));
        assert_eq!(p.candidates.last(), Some(&60.0));
        let bad = |edit: &str, field: &str| {
            let text = std::fs::read_to_string(dir.join("rig-virtual-adaptive.toml")).unwrap();
            let (key, _) = edit.split_once(" = ").unwrap();
            let line = text
                .lines()
                .find(|l| l.starts_with(&format!("{key} =")))
                .unwrap_or_else(|| panic!("no {key} in the example"));
            let e = parse(&text.replace(line, edit)).unwrap_err().to_string();
            assert!(e.contains(field), "{edit}: {e}");
        };
        bad("positions = [-60.0, 60.0]", "session.positions");
        bad("target_rel_sigma = 0.0", "session.target_rel_sigma");
        bad("target_rel_sigma = 1.5", "session.target_rel_sigma");
        bad("max_positions = 2", "session.max_positions");
        bad("candidate_step = -1.0", "session.candidate_step");
        bad("plan = \"sometimes\"", "expected `fixed` or `adaptive`");
    }

    #[test]
    fn the_virtual_rig_config_and_overrides() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let v = Config::load(&dir.join("rig-virtual.toml")).unwrap();
        assert_eq!(v.camera.source(), CameraSource::Synth("stripes"));
        let ArmSource::Virtual(a) = v.arm.source() else {
            panic!("rig-virtual.toml has no [arm.virtual]");
        };
        assert_eq!(a.arm_config(v.arm.home), VirtualArmConfig::default());
        // --camera synth:... --arm virtual on the GRBL example.
        let mut c = Config::load(&dir.join("rig-pi.toml")).unwrap();
        c.apply_overrides(&Overrides {
            camera: Some("synth:marble".into()),
            arm: Some("virtual".into()),
            ..Overrides::default()
        })
        .unwrap();
        assert_eq!(c.camera.source(), CameraSource::Synth("marble"));
        assert_eq!(
            c.arm.source(),
            ArmSource::Virtual(&VirtualArmSection::default())
        );
        // The synthetic camera without the virtual arm, an empty scene, a bad table value.
        let mut g = Config::load(&dir.join("rig-pi.toml")).unwrap();
        let e = g
            .apply_overrides(&Overrides {
                camera: Some("synth:stripes".into()),
                ..Overrides::default()
            })
            .unwrap_err();
        assert!(e.to_string().contains("camera.synth"), "{e}");
        let e = g
            .apply_overrides(&Overrides {
                camera: Some("synth:".into()),
                ..Overrides::default()
            })
            .unwrap_err();
        assert!(e.to_string().contains("synth: needs a scene"), "{e}");
        let text = MINIMAL.replace(
            "grbl = \"/dev/ttyUSB0\"",
            "[arm.virtual]\ntravel = [10.0, -10.0]",
        );
        let e = parse(&text).unwrap_err();
        assert_eq!(
            e.to_string(),
            "test.toml: arm.virtual.travel: must be [low, high] with low < high"
        );
        let text = MINIMAL.replace("grbl = \"/dev/ttyUSB0\"", "[arm.virtual]\nspeeed = 1.0");
        assert!(matches!(parse(&text), Err(ConfigError::Syntax { .. })));
    }

    #[test]
    fn line_col_counts_from_one() {
        assert_eq!(line_col("ab\ncd", 0), (1, 1));
        assert_eq!(line_col("ab\ncd", 4), (2, 2));
    }
}
