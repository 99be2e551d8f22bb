//! Replay devices: a recording on disk played back as a camera and an arm.
//!
//! [`ReplayCamera`] serves the frames of the position the session begins
//! ([`Camera::begin_position`]); [`ReplayArm`] reports, move by move, the position the
//! controller reported when the recording was made. Each stands alone, as a real camera and
//! a real arm do: the camera needs no arm to know the position, so a replay camera works
//! with a live arm (`spherefit-rig --camera replay:DIR`), a replay arm with any camera, and
//! the session drives them exactly as it drives V4L2 and GRBL.
//!
//! Replay is strict: the session must ask for the positions and exposures the recording
//! holds, in order (the plan from [`plan_of`] does). Anything else is an error that names
//! the position and exposure, never a silent substitution.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::recording::{self, Manifest, PositionRecord, RecordingError};
use crate::device::{Arm, Camera, CameraInfo, DeviceError, Frame, FrameData};

/// Why a replay device refused a request: the session asked for something the recording
/// does not hold, or asked out of order.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum ReplayError {
    /// The session asked for position `k`; the recording holds `recorded` positions.
    NoPosition {
        /// Position index asked for (for the arm: the move after the last).
        k: usize,
        /// Positions in the recording.
        recorded: usize,
    },
    /// Position `k` was recorded at another arm position than the session asks for.
    WrongPosition {
        /// Position index.
        k: usize,
        /// Commanded position in the recording.
        recorded: f64,
        /// What the session asked for.
        asked: f64,
    },
    /// Position `k` holds no (unused) frame recorded at this exposure.
    NoFrame {
        /// Position index.
        k: usize,
        /// Requested exposure, seconds.
        exposure_s: f64,
    },
    /// A call before the one it needs (`set_exposure` or `capture` before
    /// `begin_position`, `capture` before `set_exposure`).
    OutOfOrder(&'static str),
}

impl std::fmt::Display for ReplayError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ReplayError::NoPosition { k, recorded } => write!(
                f,
                "replay: the recording has {recorded} positions; the session asked for position {k}"
            ),
            ReplayError::WrongPosition { k, recorded, asked } => write!(
                f,
                "replay: position {k} was recorded at {recorded} but the session asked for {asked}"
            ),
            ReplayError::NoFrame { k, exposure_s } => write!(
                f,
                "replay: position {k} has no (unused) frame recorded at exposure {exposure_s} s"
            ),
            ReplayError::OutOfOrder(what) => write!(f, "replay: {what}"),
        }
    }
}

impl std::error::Error for ReplayError {}

/// Plays back a recording's frames.
#[derive(Debug)]
pub struct ReplayCamera {
    dir: PathBuf,
    manifest: Arc<Manifest>,
    /// The position begun last.
    position: Option<usize>,
    /// Frame chosen by the last `set_exposure`.
    frame: Option<usize>,
    /// Frames already delivered at this position.
    used: Vec<bool>,
    /// Sequence numbers of HDR frames (recordings with merged HDR carry none).
    sequence: u64,
}

/// Plays back a recording's arm positions.
#[derive(Debug)]
pub struct ReplayArm {
    manifest: Arc<Manifest>,
    next: usize,
}

/// Opens `dir` for replay: the manifest is read and validated once, and both devices serve
/// it.
pub fn open(dir: &Path) -> Result<(ReplayCamera, ReplayArm, Arc<Manifest>), RecordingError> {
    let manifest = Arc::new(recording::read_manifest(dir)?);
    Ok(from_manifest(dir, manifest))
}

/// Replay devices over an already-read manifest (e.g. the committed prefix of a recording
/// being resumed).
pub fn from_manifest(
    dir: &Path,
    manifest: Arc<Manifest>,
) -> (ReplayCamera, ReplayArm, Arc<Manifest>) {
    (
        ReplayCamera::new(dir, manifest.clone()),
        ReplayArm::new(manifest.clone()),
        manifest,
    )
}

/// The positions and bracket a recording holds, as a session plan would list them.
pub fn plan_of(manifest: &Manifest) -> (Vec<f64>, Vec<f64>) {
    (
        manifest.positions.iter().map(|p| p.commanded).collect(),
        manifest.header.exposures_s.clone(),
    )
}

impl ReplayCamera {
    /// The frames of `manifest`, whose files are under `dir`.
    pub fn new(dir: &Path, manifest: Arc<Manifest>) -> Self {
        ReplayCamera {
            dir: dir.to_path_buf(),
            manifest,
            position: None,
            frame: None,
            used: Vec::new(),
            sequence: 0,
        }
    }

    /// The recording served.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }
}

impl ReplayArm {
    /// The arm positions of `manifest`, from the first.
    pub fn new(manifest: Arc<Manifest>) -> Self {
        ReplayArm { manifest, next: 0 }
    }
}

/// Position `k` of the recording, if it was commanded at `asked` (strict replay).
fn recorded(manifest: &Manifest, k: usize, asked: f64) -> Result<&PositionRecord, ReplayError> {
    let rec = manifest.positions.get(k).ok_or(ReplayError::NoPosition {
        k,
        recorded: manifest.positions.len(),
    })?;
    if rec.commanded != asked {
        return Err(ReplayError::WrongPosition {
            k,
            recorded: rec.commanded,
            asked,
        });
    }
    Ok(rec)
}

impl Arm for ReplayArm {
    fn home(&mut self) -> Result<(), DeviceError> {
        Ok(())
    }

    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        let rec = recorded(&self.manifest, self.next, position)?;
        self.next += 1;
        Ok(rec.reported)
    }

    fn stop(&mut self) -> Result<(), DeviceError> {
        Ok(())
    }
}

impl Camera for ReplayCamera {
    fn info(&self) -> CameraInfo {
        self.manifest.header.camera.clone()
    }

    /// Serves position `k` from here on; fails unless the recording holds a position `k`
    /// commanded at `commanded`. Every frame is a file recorded at that position, so the
    /// contract (no frame from before the call) holds trivially.
    fn begin_position(
        &mut self,
        k: usize,
        commanded: f64,
        _settled_at: Option<std::time::Duration>,
    ) -> Result<(), DeviceError> {
        let rec = recorded(&self.manifest, k, commanded)?;
        self.position = Some(k);
        self.frame = None;
        self.used = vec![false; rec.frames.len().max(1)];
        Ok(())
    }

    fn set_exposure(&mut self, seconds: f64) -> Result<f64, DeviceError> {
        let k = self.position.ok_or(ReplayError::OutOfOrder(
            "set_exposure before begin_position",
        ))?;
        let rec = &self.manifest.positions[k];
        if rec.hdr.is_some() {
            // A merged HDR per light: every exposure request gets that one image.
            self.frame = Some(0);
            return Ok(seconds);
        }
        let used = &self.used;
        let j = rec
            .frames
            .iter()
            .enumerate()
            .position(|(j, f)| f.exposure_requested_s == seconds && !used[j])
            .ok_or(ReplayError::NoFrame {
                k,
                exposure_s: seconds,
            })?;
        self.frame = Some(j);
        Ok(rec.frames[j].exposure_reported_s)
    }

    fn capture(&mut self, consume: &mut dyn FnMut(&Frame<'_>)) -> Result<(), DeviceError> {
        let k = self
            .position
            .ok_or(ReplayError::OutOfOrder("capture before begin_position"))?;
        let j = self
            .frame
            .take()
            .ok_or(ReplayError::OutOfOrder("capture before set_exposure"))?;
        self.used[j] = true;
        self.sequence += 1;
        let rec = &self.manifest.positions[k];
        if let Some(h) = &rec.hdr {
            let img = recording::read_hdr(&self.dir, &self.manifest.header, h)?;
            consume(&Frame {
                data: FrameData::Hdr(&img),
                sequence: self.sequence,
                timestamp_us: 0,
                exposure_s: 1.0,
            });
            return Ok(());
        }
        let f = &rec.frames[j];
        let img = recording::read_frame(&self.dir, &self.manifest.header, f)?;
        let view = img.view()?;
        consume(&Frame {
            data: FrameData::Ldr(view),
            sequence: f.sequence,
            timestamp_us: f.timestamp_us,
            exposure_s: f.exposure_reported_s,
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::storage::{GeometryHints, Header, RecordingWriter};
    use spherefit::FrameView;

    #[test]
    fn replays_what_was_recorded_and_refuses_what_was_not() {
        let dir = tempfile::tempdir().unwrap();
        let header = Header {
            camera: CameraInfo {
                pixel_format: "synthetic".into(),
                width: 2,
                height: 1,
                channels: 1,
                bit_depth: 8,
            },
            intrinsics: None,
            geometry: GeometryHints::default(),
            exposures_s: vec![0.01, 0.02],
            arm_units: "deg".into(),
            plan: None,
        };
        let mut w = RecordingWriter::create(dir.path(), header).unwrap();
        for (p, base) in [(5.0, 10u16), (15.0, 100)] {
            w.begin_position(p).unwrap();
            for (i, t) in [0.01, 0.02].into_iter().enumerate() {
                let data = [base + i as u16, base + 2 * i as u16];
                let frame = Frame {
                    data: FrameData::Ldr(FrameView::new_checked(&data, 2, 1, 1, 8).unwrap()),
                    sequence: i as u64,
                    timestamp_us: 0,
                    exposure_s: t * 1.01,
                };
                w.write_frame(&frame, t).unwrap();
            }
            w.commit_position(p + 0.5).unwrap();
        }
        let (mut cam, mut arm, m) = open(dir.path()).unwrap();
        assert_eq!(plan_of(&m), (vec![5.0, 15.0], vec![0.01, 0.02]));
        let refused = |e: DeviceError| *e.downcast::<ReplayError>().unwrap();
        assert_eq!(
            refused(cam.set_exposure(0.01).unwrap_err()),
            ReplayError::OutOfOrder("set_exposure before begin_position")
        );
        assert_eq!(arm.move_to(5.0).unwrap(), 5.5);
        assert!(
            cam.set_exposure(0.01).is_err(),
            "a move alone begins nothing"
        );
        assert_eq!(
            refused(cam.begin_position(0, 6.0, None).unwrap_err()),
            ReplayError::WrongPosition {
                k: 0,
                recorded: 5.0,
                asked: 6.0
            }
        );
        assert_eq!(
            refused(cam.begin_position(2, 25.0, None).unwrap_err()),
            ReplayError::NoPosition { k: 2, recorded: 2 }
        );
        cam.begin_position(0, 5.0, None).unwrap();
        assert_eq!(cam.set_exposure(0.02).unwrap(), 0.02 * 1.01);
        let mut got = Vec::new();
        cam.capture(&mut |f| {
            if let FrameData::Ldr(v) = f.data {
                got = v.samples().to_vec();
            }
        })
        .unwrap();
        assert_eq!(got, vec![11, 12]);
        assert_eq!(
            refused(cam.set_exposure(0.03).unwrap_err()),
            ReplayError::NoFrame {
                k: 0,
                exposure_s: 0.03
            }
        );
        // Each recorded frame is served once per position.
        assert_eq!(
            refused(cam.set_exposure(0.02).unwrap_err()),
            ReplayError::NoFrame {
                k: 0,
                exposure_s: 0.02
            }
        );
        let e = arm.move_to(16.0).unwrap_err();
        assert!(
            e.to_string().contains("position 1 was recorded at 15"),
            "{e}"
        );
        assert_eq!(
            refused(e),
            ReplayError::WrongPosition {
                k: 1,
                recorded: 15.0,
                asked: 16.0
            }
        );
        assert_eq!(arm.move_to(15.0).unwrap(), 15.5);
        assert_eq!(
            refused(arm.move_to(25.0).unwrap_err()),
            ReplayError::NoPosition { k: 2, recorded: 2 }
        );

        // The camera stands alone: it jumps to any recorded position with no arm at all
        // (a resumed session's live camera starts at the first uncommitted position).
        let mut cam = ReplayCamera::new(dir.path(), m);
        cam.begin_position(1, 15.0, None).unwrap();
        cam.set_exposure(0.01).unwrap();
        cam.capture(&mut |f| {
            if let FrameData::Ldr(v) = f.data {
                got = v.samples().to_vec();
            }
        })
        .unwrap();
        assert_eq!(got, vec![100, 100]);
    }
}
