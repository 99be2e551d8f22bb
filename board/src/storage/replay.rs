//! Replay devices: a recording on disk played back as a camera and an arm.
//!
//! [`open`] gives a [`ReplayCamera`] and a [`ReplayArm`] that share a cursor into the
//! recording, as a real camera and a real arm share a physical scene: moving the arm to
//! the next recorded position makes the camera see that position's frames. The session
//! drives them exactly as it drives V4L2 and GRBL; nothing downstream knows the difference.
//!
//! Replay is strict: the session must ask for the positions and exposures the recording
//! holds, in order (the plan from [`plan_of`] does). Anything else is an error that names
//! the position and exposure, never a silent substitution.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use super::recording::{self, Manifest, RecordingError};
use crate::device::{Arm, Camera, CameraInfo, DeviceError, Frame, FrameData};
use crate::storage::imageio;

#[derive(Debug)]
struct Cursor {
    /// Index of the position the arm is at, once it has moved.
    position: Option<usize>,
    /// Frame chosen by the last `set_exposure`.
    frame: Option<usize>,
    /// Frames already delivered at this position.
    used: Vec<bool>,
    sequence: u64,
}

/// Plays back a recording's frames.
#[derive(Debug)]
pub struct ReplayCamera {
    dir: PathBuf,
    manifest: Arc<Manifest>,
    cursor: Arc<Mutex<Cursor>>,
}

/// Plays back a recording's arm positions.
#[derive(Debug)]
pub struct ReplayArm {
    manifest: Arc<Manifest>,
    cursor: Arc<Mutex<Cursor>>,
    next: usize,
}

/// Opens `dir` for replay: the manifest is read and validated once.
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
    let cursor = Arc::new(Mutex::new(Cursor {
        position: None,
        frame: None,
        used: Vec::new(),
        sequence: 0,
    }));
    (
        ReplayCamera {
            dir: dir.to_path_buf(),
            manifest: manifest.clone(),
            cursor: cursor.clone(),
        },
        ReplayArm {
            manifest: manifest.clone(),
            cursor,
            next: 0,
        },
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

fn lock(c: &Mutex<Cursor>) -> std::sync::MutexGuard<'_, Cursor> {
    // A poisoned cursor only means another thread panicked mid-update; the data is plain.
    c.lock().unwrap_or_else(|p| p.into_inner())
}

impl Arm for ReplayArm {
    fn home(&mut self) -> Result<(), DeviceError> {
        Ok(())
    }

    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        let k = self.next;
        let rec = self.manifest.positions.get(k).ok_or_else(|| {
            format!(
                "replay: the recording has {} positions; asked for a move to {position} after the last",
                self.manifest.positions.len()
            )
        })?;
        if rec.commanded != position {
            return Err(format!(
                "replay: position {k} was recorded at {} but the session asked for {position}",
                rec.commanded
            )
            .into());
        }
        self.next += 1;
        let mut c = lock(&self.cursor);
        c.position = Some(k);
        c.frame = None;
        c.used = vec![false; rec.frames.len().max(1)];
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

    fn set_exposure(&mut self, seconds: f64) -> Result<f64, DeviceError> {
        let mut c = lock(&self.cursor);
        let k = c
            .position
            .ok_or("replay: set_exposure before the arm moved to a recorded position")?;
        let rec = &self.manifest.positions[k];
        if rec.hdr.is_some() {
            // A merged HDR per light: every exposure request gets that one image.
            c.frame = Some(0);
            return Ok(seconds);
        }
        let j = rec
            .frames
            .iter()
            .enumerate()
            .position(|(j, f)| f.exposure_requested_s == seconds && !c.used[j])
            .ok_or_else(|| {
                format!(
                    "replay: position {k} has no (unused) frame recorded at exposure {seconds} s"
                )
            })?;
        c.frame = Some(j);
        Ok(rec.frames[j].exposure_reported_s)
    }

    fn capture(&mut self, consume: &mut dyn FnMut(&Frame<'_>)) -> Result<(), DeviceError> {
        let (k, j, seq) = {
            let mut c = lock(&self.cursor);
            let k = c.position.ok_or("replay: capture before the arm moved")?;
            let j = c
                .frame
                .take()
                .ok_or("replay: capture before set_exposure")?;
            c.used[j] = true;
            c.sequence += 1;
            (k, j, c.sequence)
        };
        let rec = &self.manifest.positions[k];
        if let Some(h) = &rec.hdr {
            let img = imageio::read_hdr_exr(&self.dir.join(h))?;
            consume(&Frame {
                data: FrameData::Hdr(&img),
                sequence: seq,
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
        assert!(cam.set_exposure(0.01).is_err(), "before any move");
        assert_eq!(arm.move_to(5.0).unwrap(), 5.5);
        assert_eq!(cam.set_exposure(0.02).unwrap(), 0.02 * 1.01);
        let mut got = Vec::new();
        cam.capture(&mut |f| {
            if let FrameData::Ldr(v) = f.data {
                got = v.samples().to_vec();
            }
        })
        .unwrap();
        assert_eq!(got, vec![11, 12]);
        assert!(cam.set_exposure(0.03).is_err());
        let e = arm.move_to(16.0).unwrap_err().to_string();
        assert!(e.contains("position 1 was recorded at 15"), "{e}");
        assert_eq!(arm.move_to(15.0).unwrap(), 15.5);
        assert!(arm.move_to(25.0).is_err());
    }
}
