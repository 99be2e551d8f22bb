//! `spherefit synth` then `spherefit replay`: what the pipeline recovers from a synthetic
//! recording against the truth the renderer wrote.

use std::path::Path;
use std::process::Command;

use spherefit_board::storage::{self, imageio};

use crate::util::spherefit_bin;

/// Recovered response vs truth over mid-range codes, in exposure (the 2%).
const TOL_RESPONSE_REL: f64 = 0.02;
/// Median relative error of the merged radiance vs the noiseless truth (the 1%).
const TOL_MERGE_MEDIAN_REL: f64 = 0.01;
/// Mid-range codes: away from the toe and the shoulder where the hat weight is small.
const MID_CODES: std::ops::RangeInclusive<usize> = 32..=223;

fn run(args: &[&str]) {
    let out = Command::new(spherefit_bin())
        .args(args)
        .output()
        .expect("run spherefit");
    assert!(
        out.status.success(),
        "spherefit {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn read_csv(path: &Path) -> Vec<[f64; 3]> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let v: Vec<f64> = l.split(',').map(|x| x.trim().parse().unwrap()).collect();
            [v[1], v[2], v[3]]
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One synthetic stripes recording replayed (shared by the checks below).
fn synth_and_replay() -> (tempfile::TempDir, tempfile::TempDir) {
    let rec = tempfile::tempdir().unwrap();
    let out = tempfile::tempdir().unwrap();
    let r = rec.path().to_str().unwrap();
    run(&["synth", "--scene", "stripes", "--out", r]);
    run(&["replay", r, "--out", out.path().to_str().unwrap()]);
    (rec, out)
}

#[test]
fn hdr_stage_recovers_response_and_radiance() {
    let (rec, out) = synth_and_replay();

    // Response: g is defined up to an offset per channel; compare exposures after removing
    // the median offset over mid-range codes.
    let truth = read_csv(&rec.path().join("truth/response.csv"));
    let got = read_csv(&out.path().join("response.csv"));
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
                    .map(|&i| (m.rgb[i][c] as f64 / scale / t.rgb[i][c] as f64 - 1.0).abs()),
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
