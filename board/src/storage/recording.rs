//! The recording: the directory the rig writes while it captures and replay reads.
//!
//! Layout (see `docs/recording.md`):
//!
//! ```text
//! DIR/manifest.json            versioned manifest, rewritten atomically at each commit
//! DIR/frames/light-NN/exp-MM.png   one LDR exposure (8- or 16-bit PNG)
//! DIR/hdr/light-NN.exr         or: a merged HDR image per light (R, G, B, valid)
//! ```
//!
//! Guarantees: append-only. A light position counts only once all its frames are on disk
//! (each fsynced under a temporary name and renamed into place), every directory whose
//! entries the commit relies on is fsynced (`frames/light-NN/`, `frames/`, `hdr/` and the
//! recording directory itself, and at creation the directory holding it), and only then is
//! the manifest that lists it fsynced under a temporary name and renamed over
//! `manifest.json` (then the directory is fsynced again). So a committed manifest never
//! names a frame whose directory entry may still be lost in a power cut, on any file
//! system. A crash therefore loses at most the position in flight; its stray frame files are ignored by readers and removed by
//! [`RecordingWriter::resume`]. [`RecordingWriter::create`] refuses a directory that
//! already holds a manifest: recorded data is never overwritten.

use std::borrow::Cow;
use std::fmt;
use std::fs::{self, File};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::{ErrorKind, Source};
use super::imageio::{self, ImageIoError, LdrImage};
use crate::device::{CameraInfo, Frame, FrameData};

/// Format name in every manifest.
pub const FORMAT: &str = "spherefit-recording";
/// The manifest version this code writes and reads.
pub const VERSION: u32 = 1;
/// File name of the manifest inside a recording directory.
pub const MANIFEST: &str = "manifest.json";

/// Pinhole intrinsics and distortion (OpenCV conventions: k1 k2 p1 p2 k3), pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel centres at i + 0.5).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Distortion k1 k2 p1 p2 k3.
    #[serde(default)]
    pub dist: [f64; 5],
}

/// A circle in the image, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CircleHint {
    /// Centre x.
    pub cx: f64,
    /// Centre y.
    pub cy: f64,
    /// Radius.
    pub r: f64,
}

/// The gray card's pose, camera frame, millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CardHint {
    /// Centre of the card.
    pub center: [f64; 3],
    /// Unit normal (toward the camera side).
    pub normal: [f64; 3],
    /// Side length of the square card.
    pub size: f64,
    /// Diffuse albedo (0.18 for an 18% gray card).
    #[serde(default = "default_albedo")]
    pub albedo: f64,
}

fn default_albedo() -> f64 {
    0.18
}

/// What the rig knows about its geometry. Everything is optional: what is missing is found
/// from the images; what is given overrides detection.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometryHints {
    /// Physical radius of the target sphere, mm (places it in depth for a pinhole camera).
    #[serde(default)]
    pub target_radius_mm: Option<f64>,
    /// Physical radius of each calibration ball, mm.
    #[serde(default)]
    pub ball_radius_mm: Option<f64>,
    /// The gray card's pose.
    #[serde(default)]
    pub card: Option<CardHint>,
    /// Override: the target sphere's image circle.
    #[serde(default)]
    pub target_circle: Option<CircleHint>,
    /// Override: the calibration balls' image circles.
    #[serde(default)]
    pub ball_circles: Vec<CircleHint>,
}

/// The part of the manifest fixed when the recording is created.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Header {
    /// Camera format and size.
    pub camera: CameraInfo,
    /// Pinhole intrinsics; `None` means an orthographic (telecentric) view.
    #[serde(default)]
    pub intrinsics: Option<Intrinsics>,
    /// Rig geometry.
    #[serde(default)]
    pub geometry: GeometryHints,
    /// The bracket planned at each position, seconds.
    pub exposures_s: Vec<f64>,
    /// Units of arm positions (`deg` or `mm`).
    #[serde(default = "default_units")]
    pub arm_units: String,
    /// How the positions are chosen when they are not a fixed list (`[session] plan =
    /// "adaptive"`); absent for a fixed plan.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<AdaptivePlan>,
}

/// `header.plan`: an adaptive plan, which chooses each position after the opening ones from
/// the fit's own uncertainty (`docs/recording.md`, `session::Pipeline`). Replay runs the same
/// plan over the recording and so makes the same choices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptivePlan {
    /// The positions captured first, in order, before anything is chosen (at least
    /// [`MIN_OPENING`]: the light's path along the arm is fitted from them).
    pub opening: Vec<f64>,
    /// The positions chosen among, arm units (a fine grid over the arm's travel).
    pub candidates: Vec<f64>,
    /// Stop once every ρ and β has relative σ at most this (0.01 = 1%).
    pub target_rel_sigma: f64,
    /// Stop after this many positions whatever the σ's.
    pub max_positions: usize,
}

/// Fewest opening positions of an [`AdaptivePlan`]: a circle through the light positions
/// needs three.
pub const MIN_OPENING: usize = 3;
/// Most positions an [`AdaptivePlan`] may allow.
pub const MAX_PLAN_POSITIONS: usize = 1000;

impl AdaptivePlan {
    /// Whether the plan can run: `Err((field, why))`, the field relative to the plan.
    pub fn check(&self) -> Result<(), (String, String)> {
        if self.opening.len() < MIN_OPENING {
            return Err((
                "opening".into(),
                format!(
                    "{} position(s): an adaptive plan opens with at least {MIN_OPENING} (the light's path is fitted from them)",
                    self.opening.len()
                ),
            ));
        }
        for (field, list) in [("opening", &self.opening), ("candidates", &self.candidates)] {
            if let Some((i, v)) = list.iter().enumerate().find(|(_, v)| !v.is_finite()) {
                return Err((
                    format!("{field}[{i}]"),
                    format!("{v} is not a finite number"),
                ));
            }
        }
        if let Some(k) =
            (1..self.opening.len()).find(|&k| self.opening[..k].contains(&self.opening[k]))
        {
            return Err((
                format!("opening[{k}]"),
                format!("{} appears twice", self.opening[k]),
            ));
        }
        if self.candidates.is_empty() {
            return Err(("candidates".into(), "no candidate position".into()));
        }
        if !(self.target_rel_sigma > 0.0 && self.target_rel_sigma < 1.0) {
            return Err((
                "target_rel_sigma".into(),
                format!("{} (a relative σ: 0 < target < 1)", self.target_rel_sigma),
            ));
        }
        if self.max_positions < self.opening.len() || self.max_positions > MAX_PLAN_POSITIONS {
            return Err((
                "max_positions".into(),
                format!(
                    "{} (from the {} opening positions to {MAX_PLAN_POSITIONS})",
                    self.max_positions,
                    self.opening.len()
                ),
            ));
        }
        Ok(())
    }
}

/// `positions[k].chosen`: why an adaptive plan went to position `k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Choice {
    /// `opening` (one of the plan's first positions), `predicted` (the candidate predicted
    /// to lower the largest relative σ most) or `farthest` (no prediction was possible:
    /// the candidate farthest from every position so far).
    pub reason: String,
    /// Before the move: the largest relative σ over every ρ and β (per-sample noise, as
    /// `material.json` reports it), if known.
    #[serde(default)]
    pub worst_rel_sigma: Option<f64>,
    /// Which parameter that was (`material 1 rho_s g`).
    #[serde(default)]
    pub worst_parameter: Option<String>,
    /// The largest relative σ predicted after this position (uniform noise).
    #[serde(default)]
    pub predicted_rel_sigma: Option<f64>,
}

fn default_units() -> String {
    "deg".into()
}

/// One exposure as recorded.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameRecord {
    /// Frame file, relative to the recording directory.
    pub file: String,
    /// Exposure the session asked for, seconds.
    pub exposure_requested_s: f64,
    /// Exposure the driver reported for this frame, seconds.
    pub exposure_reported_s: f64,
    /// Driver sequence number.
    pub sequence: u64,
    /// Capture timestamp, microseconds, camera clock.
    pub timestamp_us: u64,
}

/// One committed light position.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionRecord {
    /// Arm position the session commanded.
    pub commanded: f64,
    /// Arm position the controller reported after the move.
    pub reported: f64,
    /// The bracket, in capture order (empty when `hdr` is set).
    #[serde(default)]
    pub frames: Vec<FrameRecord>,
    /// A merged HDR image instead of a bracket, relative path.
    #[serde(default)]
    pub hdr: Option<String>,
    /// Why an adaptive plan came here (absent for a fixed plan).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub chosen: Option<Choice>,
}

/// The whole manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`] for what this code writes.
    pub version: u32,
    /// Fixed part.
    pub header: Header,
    /// Committed positions, in capture order.
    pub positions: Vec<PositionRecord>,
}

/// A recording could not be read or written. It names the file or directory, and the
/// manifest field or JSON line/column where there is one; the cause (the OS's error, the JSON
/// parser's, an image file's) is its [`source`](std::error::Error::source).
#[derive(Debug)]
pub struct RecordingError(Box<Repr>);

#[derive(Debug)]
enum Repr {
    /// A frame or HDR image file: that error names the file and says everything.
    Image(ImageIoError),
    Own {
        kind: ErrorKind,
        path: PathBuf,
        field: Option<String>,
        at: Option<(usize, usize)>,
        what: Cow<'static, str>,
        source: Option<Source>,
    },
}

impl RecordingError {
    /// What the caller can do about it.
    pub fn kind(&self) -> ErrorKind {
        match &*self.0 {
            Repr::Image(e) => e.kind(),
            Repr::Own { kind, .. } => *kind,
        }
    }
    /// The file or directory concerned.
    pub fn path(&self) -> &Path {
        match &*self.0 {
            Repr::Image(e) => e.path(),
            Repr::Own { path, .. } => path,
        }
    }
    /// The manifest field at fault (`positions[3].frames[1].file`), when one is.
    pub fn field(&self) -> Option<&str> {
        match &*self.0 {
            Repr::Own { field, .. } => field.as_deref(),
            Repr::Image(_) => None,
        }
    }
    /// 1-based line and column in the manifest, for JSON that does not parse.
    pub fn line_column(&self) -> Option<(usize, usize)> {
        match &*self.0 {
            Repr::Own { at, .. } => *at,
            Repr::Image(_) => None,
        }
    }
    /// The image file error, when an image file is what failed.
    pub fn image(&self) -> Option<&ImageIoError> {
        match &*self.0 {
            Repr::Image(e) => Some(e),
            Repr::Own { .. } => None,
        }
    }
    fn new(kind: ErrorKind, path: &Path, what: impl Into<Cow<'static, str>>) -> Self {
        RecordingError(Box::new(Repr::Own {
            kind,
            path: path.to_path_buf(),
            field: None,
            at: None,
            what: what.into(),
            source: None,
        }))
    }
    fn io(path: &Path, what: &'static str, e: std::io::Error) -> Self {
        Self::new(ErrorKind::Io, path, what).caused_by(Box::new(e))
    }
    fn caused_by(mut self, e: Source) -> Self {
        if let Repr::Own { source, .. } = &mut *self.0 {
            *source = Some(e);
        }
        self
    }
}

impl fmt::Display for RecordingError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &*self.0 {
            Repr::Image(e) => e.fmt(f),
            Repr::Own {
                path,
                field,
                at,
                what,
                ..
            } => {
                write!(f, "{}", path.display())?;
                if let Some((line, column)) = at {
                    write!(f, ":{line}:{column}")?;
                }
                if let Some(field) = field {
                    write!(f, ": field `{field}`")?;
                }
                write!(f, ": {what}")
            }
        }
    }
}

impl std::error::Error for RecordingError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &*self.0 {
            Repr::Image(e) => e.source(),
            Repr::Own { source, .. } => source
                .as_deref()
                .map(|e| e as &(dyn std::error::Error + 'static)),
        }
    }
}

impl From<ImageIoError> for RecordingError {
    fn from(e: ImageIoError) -> Self {
        RecordingError(Box::new(Repr::Image(e)))
    }
}

/// What is wrong with a manifest: the field and why.
struct Problem {
    kind: ErrorKind,
    field: String,
    what: String,
}

impl Problem {
    fn invalid(field: impl Into<String>, what: impl Into<String>) -> Self {
        Problem {
            kind: ErrorKind::Invalid,
            field: field.into(),
            what: what.into(),
        }
    }
    fn at(self, path: &Path) -> RecordingError {
        RecordingError(Box::new(Repr::Own {
            kind: self.kind,
            path: path.to_path_buf(),
            field: Some(self.field),
            at: None,
            what: self.what.into(),
            source: None,
        }))
    }
}

/// Reads and validates `DIR/manifest.json`: format, version, camera and every position's
/// fields. Errors name the file, and the line/column or the field.
pub fn read_manifest(dir: &Path) -> Result<Manifest, RecordingError> {
    let path = dir.join(MANIFEST);
    let text = super::input::read_text(&path).map_err(|e| match e {
        super::input::InputError::Io(e) => RecordingError::io(&path, "cannot read", e),
        e => RecordingError::new(ErrorKind::Invalid, &path, e.to_string()),
    })?;
    parse_manifest(&text, &path)
}

/// Parses and validates a manifest's text (`path` names it in errors): what
/// [`read_manifest`] does after reading the file.
pub fn parse_manifest(text: &str, path: &Path) -> Result<Manifest, RecordingError> {
    let m: Manifest = serde_json::from_str(text).map_err(|e| {
        let kind = if e.is_io() {
            ErrorKind::Io
        } else {
            ErrorKind::Invalid
        };
        let at = (e.line() > 0).then(|| (e.line(), e.column()));
        RecordingError(Box::new(Repr::Own {
            kind,
            path: path.to_path_buf(),
            field: None,
            at,
            what: "not a valid manifest".into(),
            source: Some(Box::new(e)),
        }))
    })?;
    validate(&m).map_err(|p| p.at(path))?;
    Ok(m)
}

/// Shortest exposure time a manifest may hold, seconds (100 ns: faster than any shutter).
pub const MIN_EXPOSURE_S: f64 = 1e-7;
/// Longest exposure time a manifest may hold, seconds.
pub const MAX_EXPOSURE_S: f64 = 3600.0;

/// `t` as an exposure time: finite, within [`MIN_EXPOSURE_S`]..=[`MAX_EXPOSURE_S`].
fn check_exposure(field: impl FnOnce() -> String, t: f64) -> Result<(), Problem> {
    if t.is_finite() && (MIN_EXPOSURE_S..=MAX_EXPOSURE_S).contains(&t) {
        return Ok(());
    }
    Err(Problem::invalid(
        field(),
        format!("{t} is not an exposure time (seconds, {MIN_EXPOSURE_S} to {MAX_EXPOSURE_S})"),
    ))
}

/// A finite number (`positive`: also > 0, and not subnormal).
fn check_number(field: &str, v: f64, positive: bool) -> Result<(), Problem> {
    if !v.is_finite() {
        return Err(Problem::invalid(
            field,
            format!("{v} is not a finite number"),
        ));
    }
    if positive && !(v > 0.0 && v.is_normal()) {
        return Err(Problem::invalid(field, format!("{v} must be > 0")));
    }
    Ok(())
}

fn check_circle(field: &str, c: &CircleHint) -> Result<(), Problem> {
    check_number(&format!("{field}.cx"), c.cx, false)?;
    check_number(&format!("{field}.cy"), c.cy, false)?;
    check_number(&format!("{field}.r"), c.r, true)
}

impl GeometryHints {
    /// Whether every hint is physically possible: radii, card size and circle radii > 0,
    /// the card's normal a direction (not zero), its albedo in (0, 1], everything finite.
    /// `Err((field, why))`, the field relative to the hints (`card.normal`).
    pub fn check(&self) -> Result<(), (String, String)> {
        let to = |p: Problem| (p.field, p.what);
        if let Some(r) = self.target_radius_mm {
            check_number("target_radius_mm", r, true).map_err(to)?;
        }
        if let Some(r) = self.ball_radius_mm {
            check_number("ball_radius_mm", r, true).map_err(to)?;
        }
        if let Some(card) = &self.card {
            for (i, v) in card.center.iter().enumerate() {
                check_number(&format!("card.center[{i}]"), *v, false).map_err(to)?;
            }
            for (i, v) in card.normal.iter().enumerate() {
                check_number(&format!("card.normal[{i}]"), *v, false).map_err(to)?;
            }
            let norm = card.normal.iter().map(|v| v * v).sum::<f64>().sqrt();
            if norm.is_nan() || norm <= 1e-6 {
                return Err((
                    "card.normal".into(),
                    format!("{:?} has length {norm}: not a direction", card.normal),
                ));
            }
            check_number("card.size", card.size, true).map_err(to)?;
            if !(card.albedo > 0.0 && card.albedo <= 1.0) {
                return Err((
                    "card.albedo".into(),
                    format!("{} is not an albedo (0 < albedo <= 1)", card.albedo),
                ));
            }
        }
        if let Some(t) = &self.target_circle {
            check_circle("target_circle", t).map_err(to)?;
        }
        for (i, b) in self.ball_circles.iter().enumerate() {
            check_circle(&format!("ball_circles[{i}]"), b).map_err(to)?;
        }
        Ok(())
    }
}

/// The header's physical values: what no real rig can have is refused with the field named
/// (a negative focal length, a zero card normal), never fitted into nonsense.
fn validate_header(h: &Header) -> Result<(), Problem> {
    let c = &h.camera;
    if c.width == 0 || c.height == 0 {
        return Err(Problem::invalid(
            if c.width == 0 {
                "camera.width"
            } else {
                "camera.height"
            },
            "must be > 0",
        ));
    }
    if c.channels != 1 && c.channels != 3 {
        return Err(Problem::invalid(
            "camera.channels",
            format!("{} (only 1 or 3)", c.channels),
        ));
    }
    if c.bit_depth == 0 || c.bit_depth > 16 {
        return Err(Problem::invalid(
            "camera.bit_depth",
            format!("{} (only 1..=16)", c.bit_depth),
        ));
    }
    super::input::check_image_size(c.width as u64, c.height as u64, c.channels as u64, 2, 0)
        .map_err(|e| Problem::invalid("camera.width", e))?;
    if h.exposures_s.is_empty() {
        return Err(Problem::invalid("exposures_s", "no exposure planned"));
    }
    for (i, t) in h.exposures_s.iter().enumerate() {
        check_exposure(|| format!("exposures_s[{i}]"), *t)?;
    }
    if let Some(k) = &h.intrinsics {
        check_number("intrinsics.fx", k.fx, true)?;
        check_number("intrinsics.fy", k.fy, true)?;
        check_number("intrinsics.cx", k.cx, false)?;
        check_number("intrinsics.cy", k.cy, false)?;
        for (i, d) in k.dist.iter().enumerate() {
            check_number(&format!("intrinsics.dist[{i}]"), *d, false)?;
        }
    }
    h.geometry
        .check()
        .map_err(|(field, what)| Problem::invalid(format!("geometry.{field}"), what))?;
    if h.arm_units != "deg" && h.arm_units != "mm" {
        return Err(Problem::invalid(
            "arm_units",
            format!("{:?} (only \"deg\" or \"mm\")", h.arm_units),
        ));
    }
    if let Some(plan) = &h.plan {
        plan.check()
            .map_err(|(field, what)| Problem::invalid(format!("plan.{field}"), what))?;
    }
    Ok(())
}

fn validate(m: &Manifest) -> Result<(), Problem> {
    if m.format != FORMAT {
        return Err(Problem::invalid(
            "format",
            format!("{:?}, expected {FORMAT:?}", m.format),
        ));
    }
    if m.version != VERSION {
        return Err(Problem {
            kind: ErrorKind::Unsupported,
            field: "version".into(),
            what: format!(
                "{} not supported (this build reads version {VERSION})",
                m.version
            ),
        });
    }
    validate_header(&m.header)?;
    for (k, p) in m.positions.iter().enumerate() {
        check_number(&format!("positions[{k}].commanded"), p.commanded, false)?;
        check_number(&format!("positions[{k}].reported"), p.reported, false)?;
        // Two lights at one arm position are one light counted twice: a recording that
        // holds them is damaged (or every position identical: the arm never moved).
        if let Some(j) = m.positions[..k]
            .iter()
            .position(|q| q.commanded == p.commanded)
        {
            return Err(Problem::invalid(
                format!("positions[{k}].commanded"),
                format!(
                    "{} repeats positions[{j}]: each light position is recorded once",
                    p.commanded
                ),
            ));
        }
        if p.frames.is_empty() && p.hdr.is_none() {
            return Err(Problem::invalid(
                format!("positions[{k}]"),
                "neither frames nor hdr",
            ));
        }
        if !p.frames.is_empty() && p.hdr.is_some() {
            return Err(Problem::invalid(
                format!("positions[{k}]"),
                "both frames and hdr",
            ));
        }
        // A position's frames live in its own directory: a frame file of another
        // position (or outside frames/) would be another light's data under this one.
        let own = format!("frames/{}/", light_dir(k));
        for (j, f) in p.frames.iter().enumerate() {
            let field = || format!("positions[{k}].frames[{j}]");
            check_exposure(
                || format!("{}.exposure_requested_s", field()),
                f.exposure_requested_s,
            )?;
            check_exposure(
                || format!("{}.exposure_reported_s", field()),
                f.exposure_reported_s,
            )?;
            check_relative(&f.file)
                .map_err(|e| Problem::invalid(format!("{}.file", field()), e))?;
            if !f.file.starts_with(&own) || f.file[own.len()..].contains('/') {
                return Err(Problem::invalid(
                    format!("{}.file", field()),
                    format!("{:?} is not in this position's directory {own}", f.file),
                ));
            }
            if let Some(i) = p.frames[..j].iter().position(|g| g.file == f.file) {
                return Err(Problem::invalid(
                    format!("{}.file", field()),
                    format!("{:?} is also frames[{i}]", f.file),
                ));
            }
        }
        if let Some(h) = &p.hdr {
            check_relative(h).map_err(|e| Problem::invalid(format!("positions[{k}].hdr"), e))?;
            let own = format!("hdr/{}.exr", light_dir(k));
            if *h != own {
                return Err(Problem::invalid(
                    format!("positions[{k}].hdr"),
                    format!("{h:?}: position {k}'s merged HDR is {own}"),
                ));
            }
        }
    }
    Ok(())
}

/// Frame paths must stay inside the recording.
fn check_relative(file: &str) -> Result<(), String> {
    let p = Path::new(file);
    if p.is_absolute()
        || p.components()
            .any(|c| !matches!(c, std::path::Component::Normal(_)))
    {
        return Err(format!(
            "{file:?} must be a relative path inside the recording"
        ));
    }
    Ok(())
}

/// `dir/file` for a file the manifest names, refusing a symlinked directory on the way
/// (the manifest was validated, so `file` is relative and plain).
fn recorded_path(dir: &Path, file: &str) -> Result<PathBuf, RecordingError> {
    super::input::resolve_inside(dir, file)
        .map_err(|e| RecordingError::new(ErrorKind::Invalid, &dir.join(MANIFEST), e))
}

/// Reads one recorded frame file and checks it against the manifest's camera.
pub fn read_frame(
    dir: &Path,
    header: &Header,
    rec: &FrameRecord,
) -> Result<LdrImage, RecordingError> {
    let path = recorded_path(dir, &rec.file)?;
    let mut img = imageio::read_png(&path)?;
    let c = &header.camera;
    if img.width != c.width || img.height != c.height || img.channels != c.channels {
        return Err(RecordingError::new(
            ErrorKind::Invalid,
            &path,
            format!(
                "frame is {}x{}x{}, manifest camera is {}x{}x{}",
                img.width, img.height, img.channels, c.width, c.height, c.channels
            ),
        ));
    }
    // Up to 8 bits per sample are stored in 8-bit PNGs, 9 to 16 (10/12-bit sensors) in
    // 16-bit ones; the manifest says how many bits count. Any other container is a frame
    // of another recording, and a sample above the manifest's range is not this camera's.
    let container = if c.bit_depth <= 8 { 8 } else { 16 };
    if img.bit_depth != container {
        return Err(RecordingError::new(
            ErrorKind::Invalid,
            &path,
            format!(
                "{}-bit PNG, but the manifest camera's {}-bit samples are stored in {container}-bit PNGs",
                img.bit_depth, c.bit_depth
            ),
        ));
    }
    img.bit_depth = c.bit_depth;
    let top = (1u32 << c.bit_depth) - 1;
    if let Some(i) = img.data.iter().position(|&v| v as u32 > top) {
        let px = i / c.channels as usize;
        return Err(RecordingError::new(
            ErrorKind::Invalid,
            &path,
            format!(
                "sample {} at pixel ({}, {}) exceeds the manifest's bit_depth {} (max {top})",
                img.data[i],
                px % c.width as usize,
                px / c.width as usize,
                c.bit_depth
            ),
        ));
    }
    Ok(img)
}

/// Reads one recorded merged-HDR image and checks its size against the manifest's camera
/// (and, through [`imageio::read_hdr_exr`], that every valid sample is a radiance).
pub fn read_hdr(
    dir: &Path,
    header: &Header,
    file: &str,
) -> Result<spherefit::HdrImage, RecordingError> {
    let path = recorded_path(dir, file)?;
    let img = imageio::read_hdr_exr(&path)?;
    let c = &header.camera;
    if img.width != c.width || img.height != c.height {
        return Err(RecordingError::new(
            ErrorKind::Invalid,
            &path,
            format!(
                "merged HDR is {}x{}, manifest camera is {}x{}",
                img.width, img.height, c.width, c.height
            ),
        ));
    }
    Ok(img)
}

/// Whether `dir` holds a readable recording with no committed position (what a run that
/// failed before its first commit leaves); such a recording counts as absent.
pub fn is_empty_recording(dir: &Path) -> bool {
    read_manifest(dir).is_ok_and(|m| m.positions.is_empty())
}

/// Writes a recording, one committed position at a time.
#[derive(Debug)]
pub struct RecordingWriter {
    dir: PathBuf,
    manifest: Manifest,
    pending: Option<PositionRecord>,
}

impl RecordingWriter {
    /// Starts a new recording in `dir` (created if missing). Refuses a directory that
    /// already holds a recording with a committed position; an empty one (a run that failed
    /// or was stopped before its first commit: homing, the first bracket) holds nothing and
    /// counts as absent ([`is_empty_recording`]): its stray frames are removed and it is
    /// started over.
    pub fn create(dir: &Path, header: Header) -> Result<Self, RecordingError> {
        fs::create_dir_all(dir).map_err(|e| RecordingError::io(dir, "cannot create", e))?;
        // The recording's own entry in its parent must survive a power cut.
        if let Some(parent) = dir.parent().filter(|p| !p.as_os_str().is_empty()) {
            sync_dir(parent)?;
        }
        let path = dir.join(MANIFEST);
        if path.exists() && is_empty_recording(dir) {
            let stray = dir.join("frames");
            if stray.exists() {
                fs::remove_dir_all(&stray).map_err(|e| {
                    RecordingError::io(&stray, "cannot remove the uncommitted frames", e)
                })?;
            }
        } else if path.exists() {
            return Err(RecordingError::new(
                ErrorKind::Exists,
                &path,
                "a recording already exists here; use --resume to continue it or choose another directory",
            ));
        }
        let manifest = Manifest {
            format: FORMAT.into(),
            version: VERSION,
            header,
            positions: Vec::new(),
        };
        validate(&manifest).map_err(|p| p.at(&path))?;
        let w = RecordingWriter {
            dir: dir.to_path_buf(),
            manifest,
            pending: None,
        };
        w.write_manifest()?;
        Ok(w)
    }

    /// Reopens an interrupted recording: keeps every committed position and removes the
    /// frame files of the position that was in flight (never committed).
    pub fn resume(dir: &Path) -> Result<Self, RecordingError> {
        let manifest = read_manifest(dir)?;
        let k = manifest.positions.len();
        let stray = dir.join("frames").join(light_dir(k));
        if stray.exists() {
            fs::remove_dir_all(&stray).map_err(|e| {
                RecordingError::io(&stray, "cannot remove the uncommitted frames", e)
            })?;
        }
        Ok(RecordingWriter {
            dir: dir.to_path_buf(),
            manifest,
            pending: None,
        })
    }

    /// The manifest as committed so far.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// The recording directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Starts the next position (index = number committed so far). A position begun and
    /// not committed is discarded.
    pub fn begin_position(&mut self, commanded: f64) -> Result<usize, RecordingError> {
        self.discard_position()?;
        let k = self.manifest.positions.len();
        let d = self.dir.join("frames").join(light_dir(k));
        fs::create_dir_all(&d).map_err(|e| RecordingError::io(&d, "cannot create", e))?;
        self.pending = Some(PositionRecord {
            commanded,
            reported: f64::NAN,
            frames: Vec::new(),
            hdr: None,
            chosen: None,
        });
        Ok(k)
    }

    /// Notes why the position in flight was chosen (an adaptive plan); written with it at
    /// the commit.
    pub fn note_choice(&mut self, choice: Choice) -> Result<(), RecordingError> {
        let pending = self.pending.as_mut().ok_or_else(|| {
            RecordingError::new(
                ErrorKind::Invalid,
                &self.dir,
                "note_choice before begin_position",
            )
        })?;
        pending.chosen = Some(choice);
        Ok(())
    }

    /// Writes one frame of the position in flight (fsynced before this returns).
    pub fn write_frame(
        &mut self,
        frame: &Frame<'_>,
        requested_s: f64,
    ) -> Result<(), RecordingError> {
        let k = self.manifest.positions.len();
        let pending = self.pending.as_mut().ok_or_else(|| {
            RecordingError::new(
                ErrorKind::Invalid,
                &self.dir,
                "write_frame before begin_position",
            )
        })?;
        let rel = format!("frames/{}/exp-{:02}", light_dir(k), pending.frames.len());
        let path = self.dir.join(&rel);
        match frame.data {
            FrameData::Ldr(view) => {
                let img = LdrImage {
                    width: view.width(),
                    height: view.height(),
                    channels: view.channels(),
                    bit_depth: if view.bit_depth() <= 8 { 8 } else { 16 },
                    data: view.samples().to_vec(),
                };
                let file = format!("{rel}.png");
                imageio::write_png(&path.with_extension("png"), &img)?;
                pending.frames.push(FrameRecord {
                    file,
                    exposure_requested_s: requested_s,
                    exposure_reported_s: frame.exposure_s,
                    sequence: frame.sequence,
                    timestamp_us: frame.timestamp_us,
                });
            }
            FrameData::Hdr(img) => {
                let file = format!("hdr/{}.exr", light_dir(k));
                let p = self.dir.join(&file);
                fs::create_dir_all(p.parent().unwrap_or(&self.dir))
                    .map_err(|e| RecordingError::io(&p, "cannot create its directory", e))?;
                imageio::write_hdr_exr(&p, img)?;
                pending.hdr = Some(file);
            }
        }
        Ok(())
    }

    /// Commits the position in flight: the manifest listing it is fsynced and renamed into
    /// place. After this returns the position survives a crash.
    pub fn commit_position(&mut self, reported: f64) -> Result<usize, RecordingError> {
        let mut p = self.pending.take().ok_or_else(|| {
            RecordingError::new(
                ErrorKind::Invalid,
                &self.dir,
                "commit_position before begin_position",
            )
        })?;
        p.reported = reported;
        // Every directory entry the manifest will name, durable before the manifest is.
        let k = self.manifest.positions.len();
        if !p.frames.is_empty() {
            sync_dir(&self.dir.join("frames").join(light_dir(k)))?;
            sync_dir(&self.dir.join("frames"))?;
        }
        if p.hdr.is_some() {
            sync_dir(&self.dir.join("hdr"))?;
        }
        sync_dir(&self.dir)?;
        self.manifest.positions.push(p);
        if let Err(e) = self.write_manifest() {
            // Not committed: keep the in-memory manifest equal to the one on disk.
            self.manifest.positions.pop();
            return Err(e);
        }
        Ok(self.manifest.positions.len())
    }

    /// Drops the position in flight and its frame files.
    pub fn discard_position(&mut self) -> Result<(), RecordingError> {
        if self.pending.take().is_some() {
            let k = self.manifest.positions.len();
            let d = self.dir.join("frames").join(light_dir(k));
            if d.exists() {
                fs::remove_dir_all(&d)
                    .map_err(|e| RecordingError::io(&d, "cannot remove the discarded frames", e))?;
            }
        }
        Ok(())
    }

    fn write_manifest(&self) -> Result<(), RecordingError> {
        let path = self.dir.join(MANIFEST);
        let text = serde_json::to_string_pretty(&self.manifest).map_err(|e| {
            RecordingError::new(ErrorKind::Invalid, &path, "cannot serialise the manifest")
                .caused_by(Box::new(e))
        })?;
        imageio::write_atomically(&path, |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())?;
            Ok(w.write_all(b"\n")?)
        })?;
        // The rename is durable only once the directory entry is.
        sync_dir(&self.dir)
    }
}

/// fsyncs a directory, so the entries made in it (renames, new files and directories)
/// survive a power cut.
fn sync_dir(dir: &Path) -> Result<(), RecordingError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| RecordingError::io(dir, "cannot sync the directory", e))
}

/// `light-NN` for position index `k`.
pub fn light_dir(k: usize) -> String {
    format!("light-{k:02}")
}

#[cfg(test)]
mod tests {
    use super::*;
    use spherefit::FrameView;

    fn header() -> Header {
        Header {
            camera: CameraInfo {
                pixel_format: "synthetic".into(),
                width: 4,
                height: 2,
                channels: 3,
                bit_depth: 8,
            },
            intrinsics: None,
            geometry: GeometryHints::default(),
            exposures_s: vec![0.01, 0.04],
            arm_units: "deg".into(),
            plan: None,
        }
    }

    fn frame(data: &[u16], t: f64, seq: u64) -> Frame<'_> {
        Frame {
            data: FrameData::Ldr(FrameView::new_checked(data, 4, 2, 3, 8).unwrap()),
            sequence: seq,
            timestamp_us: seq * 1000,
            exposure_s: t,
        }
    }

    #[test]
    fn an_empty_recording_counts_as_absent_one_with_a_commit_does_not() {
        let dir = tempfile::tempdir().unwrap();
        let data: Vec<u16> = (0..24).map(|i| i * 10).collect();
        // A run that failed before its first commit (homing, or mid-bracket).
        let mut w = RecordingWriter::create(dir.path(), header()).unwrap();
        w.begin_position(10.0).unwrap();
        w.write_frame(&frame(&data, 0.0101, 1), 0.01).unwrap();
        drop(w);
        assert!(is_empty_recording(dir.path()));
        let mut w = RecordingWriter::create(dir.path(), header()).unwrap();
        assert!(
            !dir.path().join("frames").exists(),
            "the stray frames of the failed run are gone"
        );
        w.begin_position(10.0).unwrap();
        w.write_frame(&frame(&data, 0.0101, 1), 0.01).unwrap();
        w.commit_position(10.0).unwrap();
        assert!(!is_empty_recording(dir.path()));
        let e = RecordingWriter::create(dir.path(), header()).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Exists);
    }

    #[test]
    fn write_commit_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let data: Vec<u16> = (0..24).map(|i| i * 10).collect();
        let mut w = RecordingWriter::create(dir.path(), header()).unwrap();
        w.begin_position(10.0).unwrap();
        w.write_frame(&frame(&data, 0.0101, 1), 0.01).unwrap();
        w.write_frame(&frame(&data, 0.0399, 2), 0.04).unwrap();
        w.commit_position(10.02).unwrap();
        let m = read_manifest(dir.path()).unwrap();
        assert_eq!(m.positions.len(), 1);
        assert_eq!(m.positions[0].frames[1].exposure_reported_s, 0.0399);
        assert_eq!(m.positions[0].reported, 10.02);
        let img = read_frame(dir.path(), &m.header, &m.positions[0].frames[0]).unwrap();
        assert_eq!(img.data, data);
    }

    #[test]
    fn crash_loses_only_the_position_in_flight() {
        let dir = tempfile::tempdir().unwrap();
        let data = vec![7u16; 24];
        {
            let mut w = RecordingWriter::create(dir.path(), header()).unwrap();
            w.begin_position(0.0).unwrap();
            w.write_frame(&frame(&data, 0.01, 1), 0.01).unwrap();
            w.commit_position(0.0).unwrap();
            w.begin_position(20.0).unwrap();
            w.write_frame(&frame(&data, 0.01, 2), 0.01).unwrap();
            // dropped here without commit: a crash
        }
        assert!(dir.path().join("frames/light-01/exp-00.png").exists());
        assert_eq!(read_manifest(dir.path()).unwrap().positions.len(), 1);
        // Creating over it is refused; resuming cleans the stray frames.
        let e = RecordingWriter::create(dir.path(), header()).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Exists, "{e}");
        assert_eq!(e.path(), dir.path().join(MANIFEST));
        let mut w = RecordingWriter::resume(dir.path()).unwrap();
        assert!(!dir.path().join("frames/light-01").exists());
        w.begin_position(20.0).unwrap();
        w.write_frame(&frame(&data, 0.01, 3), 0.01).unwrap();
        assert_eq!(w.commit_position(20.0).unwrap(), 2);
        assert!(dir.path().join("frames/light-00/exp-00.png").exists());
    }

    /// Issue 15: values no rig can record and recordings that contradict themselves are
    /// refused with the field named, never replayed into a different material.
    #[test]
    fn impossible_values_and_inconsistent_recordings_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        let data: Vec<u16> = (0..24).map(|i| i * 10).collect();
        let mut w = RecordingWriter::create(dir.path(), header()).unwrap();
        for (k, at) in [0.0, 10.0].into_iter().enumerate() {
            w.begin_position(at).unwrap();
            w.write_frame(&frame(&data, 0.01, k as u64), 0.01).unwrap();
            w.commit_position(at).unwrap();
        }
        let path = dir.path().join(MANIFEST);
        let good: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(&path).unwrap()).unwrap();
        type Edit = fn(&mut serde_json::Value);
        let edits: [(&str, Edit); 11] = [
            ("positions[1].commanded", |v| {
                v["positions"][1]["commanded"] = 0.0.into()
            }),
            ("positions[1].frames[0].file", |v| {
                v["positions"][1]["frames"][0]["file"] = "frames/light-00/exp-00.png".into()
            }),
            ("positions[0].frames[0].exposure_reported_s", |v| {
                v["positions"][0]["frames"][0]["exposure_reported_s"] = 5e-324.into()
            }),
            (
                "intrinsics.fx",
                |v| {
                    v["header"]["intrinsics"] =
                        serde_json::json!({"fx": -1.0, "fy": 1.0, "cx": 0.0, "cy": 0.0})
                },
            ),
            ("geometry.card.normal", |v| {
                v["header"]["geometry"]["card"] =
                    serde_json::json!({"center": [0, 0, -1], "normal": [0, 0, 0], "size": 1})
            }),
            ("camera.width", |v| {
                v["header"]["camera"]["width"] = u32::MAX.into();
                v["header"]["camera"]["height"] = u32::MAX.into();
            }),
            ("positions[0].hdr", |v| {
                v["positions"][0]["frames"] = serde_json::json!([]);
                v["positions"][0]["hdr"] = "hdr/light-01.exr".into();
            }),
            // An adaptive plan that cannot run: too few opening positions, one twice, a
            // target that is no relative σ, a cap below the opening count.
            ("plan.opening", |v| {
                v["header"]["plan"] = serde_json::json!({"opening": [0.0, 1.0],
                    "candidates": [0.0], "target_rel_sigma": 0.01, "max_positions": 4})
            }),
            ("plan.opening[2]", |v| {
                v["header"]["plan"] = serde_json::json!({"opening": [0.0, 1.0, 0.0],
                    "candidates": [0.0], "target_rel_sigma": 0.01, "max_positions": 4})
            }),
            ("plan.target_rel_sigma", |v| {
                v["header"]["plan"] = serde_json::json!({"opening": [0.0, 1.0, 2.0],
                    "candidates": [0.0], "target_rel_sigma": 0.0, "max_positions": 4})
            }),
            ("plan.max_positions", |v| {
                v["header"]["plan"] = serde_json::json!({"opening": [0.0, 1.0, 2.0],
                    "candidates": [0.0], "target_rel_sigma": 0.01, "max_positions": 2})
            }),
        ];
        for (field, edit) in edits {
            let mut v = good.clone();
            edit(&mut v);
            fs::write(&path, v.to_string()).unwrap();
            let e = read_manifest(dir.path()).unwrap_err();
            assert_eq!(e.field(), Some(field), "{e}");
            assert_eq!(e.kind(), ErrorKind::Invalid, "{e}");
        }
        fs::write(&path, good.to_string()).unwrap();
        let m = read_manifest(dir.path()).unwrap();
        // A 16-bit frame in an 8-bit recording, a sample above a 12-bit range.
        let f = dir.path().join(&m.positions[0].frames[0].file);
        let img = LdrImage {
            width: 4,
            height: 2,
            channels: 3,
            bit_depth: 16,
            data: vec![4096; 24],
        };
        imageio::write_png(&f, &img).unwrap();
        let e = read_frame(dir.path(), &m.header, &m.positions[0].frames[0]).unwrap_err();
        assert!(e.to_string().contains("16-bit PNG"), "{e}");
        let mut h12 = m.header.clone();
        h12.camera.bit_depth = 12;
        let e = read_frame(dir.path(), &h12, &m.positions[0].frames[0]).unwrap_err();
        assert!(
            e.to_string()
                .contains("exceeds the manifest's bit_depth 12"),
            "{e}"
        );
        h12.camera.bit_depth = 13;
        assert_eq!(
            read_frame(dir.path(), &h12, &m.positions[0].frames[0])
                .unwrap()
                .bit_depth,
            13
        );
        // A merged HDR of another size than the header.
        let hdr = spherefit::HdrImage::new(2, 2);
        fs::create_dir_all(dir.path().join("hdr")).unwrap();
        imageio::write_hdr_exr(&dir.path().join("hdr/light-00.exr"), &hdr).unwrap();
        let e = read_hdr(dir.path(), &m.header, "hdr/light-00.exr").unwrap_err();
        assert!(e.to_string().contains("merged HDR is 2x2"), "{e}");
    }

    #[test]
    fn invalid_manifests_name_the_field() {
        let dir = tempfile::tempdir().unwrap();
        RecordingWriter::create(dir.path(), header()).unwrap();
        let path = dir.path().join(MANIFEST);
        let good = fs::read_to_string(&path).unwrap();
        for (from, to, kind, field) in [
            (
                "\"version\": 1",
                "\"version\": 9",
                ErrorKind::Unsupported,
                "version",
            ),
            (
                "\"channels\": 3",
                "\"channels\": 2",
                ErrorKind::Invalid,
                "camera.channels",
            ),
            ("0.04", "-0.04", ErrorKind::Invalid, "exposures_s[1]"),
        ] {
            fs::write(&path, good.replace(from, to)).unwrap();
            let e = read_manifest(dir.path()).unwrap_err();
            assert_eq!((e.kind(), e.field()), (kind, Some(field)), "{e}");
            assert_eq!(e.path(), path);
            assert!(e.to_string().contains(&format!("field `{field}`")), "{e}");
        }
        // Unknown fields are refused by the parser: its message, the cause, names it.
        fs::write(&path, good.replace("\"width\": 4", "\"widht\": 4")).unwrap();
        let e = read_manifest(dir.path()).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Invalid);
        let cause = std::error::Error::source(&e).unwrap().to_string();
        assert!(cause.contains("widht"), "{cause}");
        fs::write(&path, "{ not json").unwrap();
        let e = read_manifest(dir.path()).unwrap_err();
        assert_eq!(e.kind(), ErrorKind::Invalid);
        assert_eq!(e.line_column().map(|(l, _)| l), Some(1), "{e}");
        assert!(
            e.to_string().starts_with(&format!("{}:1:", path.display())),
            "{e}"
        );
        fs::remove_file(&path).unwrap();
        assert_eq!(read_manifest(dir.path()).unwrap_err().kind(), ErrorKind::Io);
    }
}
