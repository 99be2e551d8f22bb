//! `spherefit synth` then `spherefit replay`: what the pipeline recovers from a synthetic
//! recording against the truth the renderer wrote.

use std::path::{Path, PathBuf};

use spherefit_board::storage::{self, imageio};

use crate::util::{self, median, read_json, read_response_csv, rel_err, spherefit, Dir};

/// Recovered response vs truth over mid-range codes, in exposure (the 2%).
const TOL_RESPONSE_REL: f64 = 0.02;
/// Median relative error of the merged radiance vs the noiseless truth (the 1%).
const TOL_MERGE_MEDIAN_REL: f64 = 0.01;
/// Mid-range codes: away from the toe and the shoulder where the hat weight is small.
const MID_CODES: std::ops::RangeInclusive<usize> = 32..=223;

/// One synthetic stripes recording replayed (shared by the checks below).
fn synth_and_replay() -> (Dir, Dir) {
    let (rec, out) = (Dir::new(), Dir::new());
    spherefit(["synth", "--scene", "stripes", "--out"])
        .arg(rec.path())
        .ok();
    util::replay(rec.path(), out.path(), &[]);
    (rec, out)
}

#[test]
fn hdr_stage_recovers_response_and_radiance() {
    let (rec, out) = synth_and_replay();

    // Response: g is defined up to an offset per channel; compare exposures after removing
    // the median offset over mid-range codes.
    let truth = read_response_csv(&rec.join("truth/response.csv"));
    let got = read_response_csv(&out.join("response.csv"));
    assert_eq!(truth.len(), got.len());
    let mut worst = 0.0f64;
    for c in 0..3 {
        let offset = median(MID_CODES.map(|z| got[z][c] - truth[z][c]).collect());
        for z in MID_CODES {
            let rel = (got[z][c] - truth[z][c] - offset).exp() - 1.0;
            worst = worst.max(rel.abs());
        }
    }
    println!("response: worst relative exposure error over codes {MID_CODES:?}: {worst:.4}");
    assert!(worst <= TOL_RESPONSE_REL, "response off by {worst}");

    let manifest = storage::read_manifest(rec.path()).unwrap();
    for k in 0..manifest.positions.len() {
        let name = format!("hdr/light-{k:02}.exr");
        let t = imageio::read_hdr_exr(&rec.path().join("truth").join(&name)).unwrap();
        let m = imageio::read_hdr_exr(&out.path().join(&name)).unwrap();
        // Pixels clipped in every exposure: saturated in the shortest one.
        let shortest = manifest.positions[k]
            .frames
            .iter()
            .min_by(|a, b| a.exposure_reported_s.total_cmp(&b.exposure_reported_s))
            .unwrap();
        let f = storage::read_frame(rec.path(), &manifest.header, shortest).unwrap();
        let mut clipped = 0;
        for i in 0..m.pixels() {
            if (0..3).any(|c| f.data[i * 3 + c] >= 255) {
                clipped += 1;
                assert!(
                    !m.valid[i],
                    "light {k}: pixel {i} clipped in all exposures but valid"
                );
            }
        }
        // Radiance: the recovered response fixes each channel's scale arbitrarily.
        let lit: Vec<usize> = (0..m.pixels())
            .filter(|&i| m.valid[i] && t.rgb[i].iter().all(|&v| v > 1e-6))
            .collect();
        let mut errs = Vec::new();
        for c in 0..3 {
            let scale = median(
                lit.iter()
                    .map(|&i| m.rgb[i][c] as f64 / t.rgb[i][c] as f64)
                    .collect(),
            );
            errs.extend(
                lit.iter()
                    .map(|&i| rel_err(m.rgb[i][c] as f64 / scale, t.rgb[i][c] as f64)),
            );
        }
        let med = median(errs);
        println!(
            "light {k}: {} lit valid px, {clipped} clipped in all exposures (all invalid), \
             median relative radiance error {med:.5}",
            lit.len()
        );
        assert!(med <= TOL_MERGE_MEDIAN_REL, "light {k}: median error {med}");
    }
}

/// A camera matrix and distortion as OpenCV's `calibrateCamera` sample writes them with
/// `cv::FileStorage` (YAML, `%.16e` numbers, distortion as a 5×1 matrix, the principal
/// point in OpenCV's convention: pixel (0, 0)'s centre at (0, 0)).
fn opencv_calibration_yaml(size: (u32, u32), k: [f64; 4], dist: [f64; 5]) -> String {
    // `%.16e`: 17 significant digits, exponent sign and two digits.
    let cv = |x: f64| {
        let s = format!("{x:.16e}");
        let (mant, exp) = s.split_once('e').expect("an exponent");
        let e: i32 = exp.parse().expect("an integer exponent");
        format!("{mant}e{}{:02}", if e < 0 { '-' } else { '+' }, e.abs())
    };
    let [fx, fy, cx, cy] = k;
    format!(
        "%YAML:1.0\n---\ncalibration_time: \"Thu 01 Jan 2025 10:00:00 CET\"\nnframes: 24\n\
         image_width: {}\nimage_height: {}\nboard_width: 9\nboard_height: 6\n\
         square_size: 2.5e+01\nflags: 0\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n\
         \x20  dt: d\n   data: [ {}, 0., {}, 0.,\n       {}, {}, 0., 0., 1. ]\n\
         distortion_coefficients: !!opencv-matrix\n   rows: 5\n   cols: 1\n   dt: d\n\
         \x20  data: [ {}, {},\n       {}, {}, {} ]\navg_reprojection_error: 3.1e-01\n",
        size.0,
        size.1,
        cv(fx),
        cv(cx),
        cv(fy),
        cv(cy),
        cv(dist[0]),
        cv(dist[1]),
        cv(dist[2]),
        cv(dist[3]),
        cv(dist[4]),
    )
}

/// `replay --calib FILE`: an OpenCV calibration file's intrinsics replace the recording
/// header's. A recording whose header has the wrong focal length and principal point
/// (a wrong guess of the lens) replays to other lights; with the calibration file of the
/// true camera it replays to exactly the bytes of the correct header. A file made for
/// another image size is refused before anything is written.
#[test]
fn calib_file_replaces_the_header_intrinsics() {
    let scene = "[camera]\nwidth = 320\nheight = 240\n[light]\ncount = 3\n";
    let (dir, rec) = util::synth(scene, &[]);
    let replay = |name: &str, calib: Option<&Path>| {
        let out = dir.join(name);
        let calib = calib.map(|f| f.to_str().expect("a UTF-8 temporary path"));
        let extra: Vec<&str> = calib.into_iter().flat_map(|f| ["--calib", f]).collect();
        let o = util::replay(&rec, &out, &extra);
        (out, o.stdout)
    };
    let (base, _) = replay("base", None);

    let cam = read_json(&rec.join("truth/geometry.json"))["camera"].clone();
    let f = |k: &str| cam[k].as_f64().expect("a number");
    let manifest = rec.join("manifest.json");
    let mut m = read_json(&manifest);
    let k = &mut m["header"]["intrinsics"];
    k["fx"] = (f("fx") * 1.03).into();
    k["fy"] = (f("fy") * 1.03).into();
    k["cx"] = (f("cx") + 3.0).into();
    std::fs::write(&manifest, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let (spoiled, _) = replay("spoiled", None);
    let bytes = |p: PathBuf| std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert_ne!(
        bytes(base.join("lights.json")),
        bytes(spoiled.join("lights.json")),
        "the header's intrinsics must matter for this check to mean anything"
    );

    let size = (320, 240);
    let truth_k = [f("fx"), f("fy"), f("cx") - 0.5, f("cy") - 0.5];
    let dist: [f64; 5] = core::array::from_fn(|i| cam["dist"][i].as_f64().expect("a number"));
    let calib = dir.write("camera.yml", opencv_calibration_yaml(size, truth_k, dist));
    let (fixed, stdout) = replay("calibrated", Some(&calib));
    assert!(
        stdout.contains("intrinsics from") && stdout.contains("camera.yml"),
        "{stdout}"
    );
    for name in [
        "material.json",
        "lights.json",
        "residuals.json",
        "weights.exr",
        "response.csv",
    ] {
        assert!(
            bytes(base.join(name)) == bytes(fixed.join(name)),
            "{name}: replay with --calib differs from the correct header's"
        );
    }

    let other = dir.write(
        "other.yml",
        opencv_calibration_yaml((640, 480), truth_k, dist),
    );
    let out = dir.join("refused");
    let o = spherefit(["replay"])
        .arg(&rec)
        .arg("--out")
        .arg(&out)
        .arg("--calib")
        .arg(&other)
        .fails();
    assert!(
        o.stderr.contains("other.yml")
            && o.stderr.contains("640x480")
            && o.stderr.contains("320x240"),
        "{o}"
    );
    assert!(
        !out.exists(),
        "nothing is written for a refused calibration"
    );
}
