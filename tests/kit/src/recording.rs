//! Recording fixtures: small recordings with known radiance, written through the board's
//! own [`RecordingWriter`] so they are exactly what the rig would have recorded.

use std::path::Path;

use spherefit::FrameView;
use spherefit_board::device::{CameraInfo, Frame, FrameData};
use spherefit_board::storage::{GeometryHints, Header, RecordingWriter};

/// Width and height of the [`ramp`] recording.
pub const RAMP_SIZE: (u32, u32) = (16, 4);
/// Degrees between the [`ramp`] recording's positions (0, 10, 20, …).
pub const RAMP_STEP_DEG: f64 = 10.0;

/// The header of a linear 16-bit grey `w`×`h` camera with a three-exposure bracket
/// (1, 4, 16 ms).
pub fn ramp_header(w: u32, h: u32) -> Header {
    Header {
        camera: CameraInfo {
            pixel_format: "synthetic".into(),
            width: w,
            height: h,
            channels: 1,
            bit_depth: 16,
        },
        intrinsics: None,
        geometry: GeometryHints::default(),
        exposures_s: vec![0.001, 0.004, 0.016],
        arm_units: "deg".into(),
        plan: None,
    }
}

/// Writes a linear 16-bit recording of a [`RAMP_SIZE`] ramp scene into `dir` under `lights`
/// positions (at 0, 10, 20, … degrees, reported as commanded), the [`ramp_header`] bracket;
/// radiance of pixel `i` under light `k` is `1000 (1 + i) (1 + k)` code units per second.
/// Returns that radiance per light.
pub fn ramp(dir: &Path, lights: usize) -> Vec<Vec<f32>> {
    let (w, h) = RAMP_SIZE;
    let hd = ramp_header(w, h);
    let mut wr = RecordingWriter::create(dir, hd.clone()).expect("create the ramp recording");
    let mut truth = Vec::new();
    for k in 0..lights {
        let radiance: Vec<f32> = (0..w * h)
            .map(|i| 1000.0 * (1.0 + i as f32) * (1.0 + k as f32))
            .collect();
        let at = RAMP_STEP_DEG * k as f64;
        wr.begin_position(at).expect("begin a ramp position");
        for (j, &t) in hd.exposures_s.iter().enumerate() {
            let data: Vec<u16> = radiance
                .iter()
                .map(|&r| (r * t as f32).round().min(65535.0) as u16)
                .collect();
            let frame = Frame {
                data: FrameData::Ldr(
                    FrameView::new_checked(&data, w, h, 1, 16).expect("ramp frame"),
                ),
                sequence: j as u64,
                timestamp_us: 0,
                exposure_s: t,
            };
            wr.write_frame(&frame, t).expect("write a ramp frame");
        }
        wr.commit_position(at).expect("commit a ramp position");
        truth.push(radiance);
    }
    truth
}

/// Copies the regular files of `from` into `to`, recursively (a recording to damage or cut).
pub fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), &t).unwrap();
        }
    }
}
