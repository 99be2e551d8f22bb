//! HDR stage: response recovery and the streaming merge, against Debevec's own merge of
//! the Memorial Church bracket, a synthetic bracket with known truth, and 16-bit linear
//! DiLiGenT frames; plus the `spherefit hdr` command line and its errors.
use crate::util;
use spherefit::hdr::HdrAccumulator;
use spherefit::response::{Response, ResponseSampler};
use spherefit::rng::XorShift64;
use spherefit::FrameView;
use spherefit_board::storage::imageio;
use spherefit_host::hdrcmd;
use std::path::Path;
use std::process::Command;

/// OpenCV 5.1's Debevec calibrate + merge with defaults on the same 16 files correlates with
/// memorial.hdr at 0.988 in log luminance (benches/opencv_compare.py memorial measures it):
/// we must do at least as well.
const MIN_CORR_MEMORIAL: f64 = 0.988;
/// Recovered response vs truth (exposure domain, after fixing the arbitrary scale), over
/// mid-range codes: the 2%.
const TOL_RESPONSE_REL: f64 = 0.02;
/// Mid-range codes for that check: 10%..90% of the 8-bit range.
const MID_CODES: std::ops::RangeInclusive<u16> = 26..=230;
/// Median relative radiance error vs the noiseless truth where some exposure is unclipped:
/// the 1%.
const TOL_RADIANCE_MEDIAN_REL: f64 = 0.01;
/// "Some exposure is unclipped": a noiseless code clear of the clip and of the noise floor
/// (3%..98% of the range) in some exposure. Such pixels must all be valid.
const USABLE_CODES: std::ops::RangeInclusive<f64> = 8.0..=250.0;
/// 16-bit linear merge of exact 1x, 1/4x, 4x copies: quantisation of the 1/4x copy bounds
/// the error (0.5 code in Z/4 ≥ 250 codes is 0.2%); the median is far smaller.
const TOL_LINEAR_MEDIAN_REL: f64 = 1e-3;
const TOL_LINEAR_MAX_REL: f64 = 5e-3;

fn log_lum(p: [f32; 3]) -> f64 {
    let y = 0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64;
    y.max(1e-30).ln()
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    sab / (saa * sbb).sqrt()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

fn run_hdr(args: &[&str]) -> std::process::Output {
    Command::new(util::spherefit_bin())
        .arg("hdr")
        .args(args)
        .output()
        .expect("run spherefit")
}

#[test]
fn memorial_matches_debevec_merge_better_than_opencv() {
    let dir = util::shared_data().join("hdr-memorial");
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("memorial.exr");
    let mut images: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .map(|p| p.display().to_string())
        .collect();
    images.sort();
    assert_eq!(images.len(), 16);
    let times = dir.join("exposure_times_seconds.txt");
    let mut args = vec![
        "--times",
        times.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--invalid-color",
        "0,0,255",
    ];
    args.extend(images.iter().map(String::as_str));
    let o = run_hdr(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let ours = imageio::read_hdr_exr(&out).unwrap();
    let (w, h, reference) = hdrcmd::read_rgbe(&dir.join("memorial.hdr")).unwrap();
    assert_eq!((w, h), (ours.width, ours.height));
    let first = imageio::read_png(Path::new(&images[0])).unwrap();
    let (mut a, mut b) = (Vec::new(), Vec::new());
    let mut border_valid = 0;
    for (i, &r) in reference.iter().enumerate() {
        let px = &first.data[i * 3..i * 3 + 3];
        let border = px == [0, 0, 255];
        if border && ours.valid[i] {
            border_valid += 1;
        }
        if border || !ours.valid[i] || r.iter().any(|&v| v <= 0.0) {
            continue;
        }
        a.push(log_lum(ours.rgb[i]));
        b.push(log_lum(r));
    }
    assert_eq!(border_valid, 0, "blue border pixels must be invalid");
    let corr = correlation(&a, &b);
    let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
    let md = median(d.clone());
    let mad = median(d.iter().map(|v| (v - md).abs()).collect());
    eprintln!(
        "memorial: log-luminance correlation {corr:.4} (OpenCV 0.988), median |dlog| {mad:.3}, {} pixels",
        a.len()
    );
    assert!(
        corr >= MIN_CORR_MEMORIAL,
        "correlation {corr} < {MIN_CORR_MEMORIAL}"
    );
    assert!(a.len() > ours.pixels() * 9 / 10, "too few valid pixels");

    let curve = hdrcmd::read_response_csv(&out.with_extension("response.csv")).unwrap();
    assert_eq!(curve.len(), 256);
    for c in 0..3 {
        assert!(
            curve.windows(2).all(|p| p[1][c] >= p[0][c]),
            "channel {c} not monotonic"
        );
    }
    assert!(out.with_extension("response.png").exists());
}

/// The synthetic camera: toe (x^p near 0) and shoulder (saturation), 8-bit.
const P: f64 = 1.4;
fn camera(x: f64) -> f64 {
    let xp = x.max(0.0).powf(P);
    260.0 * xp / (xp + 1.0)
}
/// Exposure of the centre of code z: the inverse of `camera`.
fn camera_inv(z: f64) -> f64 {
    let y = z / 260.0;
    (y / (1.0 - y)).powf(1.0 / P)
}

#[test]
fn synthetic_bracket_recovers_response_and_radiance() {
    let (w, h) = (192u32, 96u32);
    let n = (w * h) as usize;
    let mut rng = XorShift64::new(42);
    // Radiance: a log ramp over 12 nats along x, a texture, colour differences per channel.
    let truth: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            let (x, y) = ((i % w as usize) as f64 / w as f64, (i / w as usize) as f64);
            let base = (-5.0 + 12.0 * x + 0.3 * (y * 0.4).sin()).exp();
            [base, base * 0.7, base * 0.45]
        })
        .collect();
    let times = [1.0 / 64.0, 1.0 / 16.0, 0.25, 1.0, 4.0];
    let frames: Vec<Vec<u16>> = times
        .iter()
        .map(|&t| {
            truth
                .iter()
                .flat_map(|e| *e)
                .map(|e| {
                    // 1% shot-like noise and read noise, then quantisation and clipping.
                    let x = e * t * (1.0 + 0.01 * rng.normal()) + 0.0005 * rng.normal();
                    camera(x).round().clamp(0.0, 255.0) as u16
                })
                .collect()
        })
        .collect();

    let mut sampler = ResponseSampler::new(w, h, 200);
    for (f, &t) in frames.iter().zip(&times) {
        sampler
            .add(&FrameView::new_checked(f, w, h, 3, 8).unwrap(), t)
            .unwrap();
    }
    let resp = sampler.solve(10.0).unwrap();
    assert!(resp.is_monotonic());
    if let Response::Table { black, .. } = &resp {
        eprintln!("synthetic: detected black codes {black:?}");
    }

    // Response: exp(g(z)) ∝ camera_inv(z); fix the scale by the median ratio.
    let mut worst: f64 = 0.0;
    let mut worst_at = (0, 0);
    for c in 0..3 {
        let ratio: Vec<f64> = MID_CODES
            .map(|z| camera_inv(z as f64) / (resp.log_exposure(c, z) as f64).exp())
            .collect();
        let s = median(ratio.clone());
        for (r, z) in ratio.into_iter().zip(MID_CODES) {
            if (r / s - 1.0).abs() > worst {
                worst = (r / s - 1.0).abs();
                worst_at = (c, z);
            }
        }
    }
    eprintln!("synthetic: response max relative error over codes {MID_CODES:?}: {worst:.4} (channel, code) {worst_at:?}");
    assert!(worst <= TOL_RESPONSE_REL, "response error {worst}");

    let mut acc = HdrAccumulator::new(w, h);
    for (f, &t) in frames.iter().zip(&times) {
        acc.push(&FrameView::new_checked(f, w, h, 3, 8).unwrap(), t, &resp)
            .unwrap();
    }
    let img = acc.finish();
    // Noiseless codes decide which pixels are recoverable.
    let code = |e: f64, t: f64| camera(e * t).round();
    let mut ratios = Vec::new();
    let mut idx = Vec::new();
    let (mut clipped_all, mut clipped_all_valid) = (0, 0);
    for i in 0..n {
        let e = truth[i];
        let unclipped =
            (0..3).all(|c| times.iter().any(|&t| USABLE_CODES.contains(&code(e[c], t))));
        // Clipped in every exposure: the recorded code is 255 in all frames (in a channel).
        let clipped = (0..3).any(|c| frames.iter().all(|f| f[i * 3 + c] == 255));
        if clipped {
            clipped_all += 1;
            clipped_all_valid += img.valid[i] as usize;
        }
        if unclipped {
            assert!(img.valid[i], "pixel {i} unclipped somewhere but invalid");
            for (ec, oc) in e.iter().zip(img.rgb[i]) {
                ratios.push(ec / oc as f64);
            }
            idx.push(i);
        }
    }
    let s = median(ratios.clone());
    let rel: Vec<f64> = ratios.iter().map(|r| (r / s - 1.0).abs()).collect();
    let med = median(rel);
    eprintln!(
        "synthetic: radiance median relative error {med:.4} over {} unclipped pixels; {clipped_all} clipped everywhere, {clipped_all_valid} of them valid",
        idx.len()
    );
    assert!(med <= TOL_RADIANCE_MEDIAN_REL, "radiance error {med}");
    assert!(
        clipped_all > 0,
        "the scene must have pixels clipped everywhere"
    );
    assert_eq!(
        clipped_all_valid, 0,
        "pixels clipped everywhere must be invalid"
    );
    for i in 0..n {
        if !img.valid[i] {
            assert_eq!(img.rgb[i], [0.0; 3]);
        }
    }
}

#[test]
fn diligent_16bit_goes_through_linear_path() {
    let src = util::shared_data().join("diligent-ball/001.png");
    let base = imageio::read_png(&src).unwrap();
    assert_eq!(base.bit_depth, 16);
    let tmp = tempfile::tempdir().unwrap();
    // Exposure 1 is the file; 1/4 and 4 are scaled, re-quantised and clipped copies.
    let scaled = |k: f64| imageio::LdrImage {
        data: base
            .data
            .iter()
            .map(|&z| (z as f64 * k).round().min(65535.0) as u16)
            .collect(),
        ..base.clone()
    };
    let mut times = String::new();
    let mut paths = Vec::new();
    for (name, k) in [("quarter.png", 0.25), ("one.png", 1.0), ("four.png", 4.0)] {
        let p = tmp.path().join(name);
        imageio::write_png(&p, &scaled(k)).unwrap();
        times.push_str(&format!("{name} {k}\n"));
        paths.push(p.display().to_string());
    }
    let tpath = tmp.path().join("times.txt");
    std::fs::write(&tpath, times).unwrap();
    let out = tmp.path().join("ball.exr");
    let mut args = vec![
        "--times",
        tpath.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend(paths.iter().map(String::as_str));

    // 16-bit without --linear is refused with a pointer to --linear.
    let o = run_hdr(&args);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--linear") && err.contains("16-bit"), "{err}");

    args.insert(0, "--linear");
    let o = run_hdr(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let img = imageio::read_hdr_exr(&out).unwrap();
    let curve = hdrcmd::read_response_csv(&out.with_extension("response.csv")).unwrap();
    assert_eq!(curve.len(), 65536);

    // Radiance is full-scale per second: × 65535 it is the original code.
    let mut rel = Vec::new();
    for (i, px) in img.rgb.iter().enumerate() {
        for (c, &v) in px.iter().enumerate() {
            let z = base.data[i * 3 + c] as f64;
            if (1000.0..60000.0).contains(&z) {
                assert!(img.valid[i]);
                rel.push((v as f64 * 65535.0 / z - 1.0).abs());
            }
        }
    }
    assert!(
        rel.len() > 10_000,
        "too few well-exposed samples: {}",
        rel.len()
    );
    let worst = rel.iter().cloned().fold(0.0, f64::max);
    let med = median(rel.clone());
    eprintln!(
        "diligent linear: {} samples, median rel error {med:.2e}, max {worst:.2e}",
        rel.len()
    );
    assert!(med <= TOL_LINEAR_MEDIAN_REL && worst <= TOL_LINEAR_MAX_REL);

    // The same through the library: the linear response, one frame at a time.
    let resp = Response::linear(16);
    let mut acc = HdrAccumulator::new(base.width, base.height);
    acc.push(&base.view().unwrap(), 1.0, &resp).unwrap();
    let lib = acc.finish();
    assert_eq!(lib.valid.iter().filter(|v| **v).count(), {
        // valid iff every channel is above black and below clip in the one frame.
        (0..base.width as usize * base.height as usize)
            .filter(|&i| (0..3).all(|c| (1..65535).contains(&base.data[i * 3 + c])))
            .count()
    });
}

#[test]
fn cli_errors_name_file_and_line() {
    let tmp = tempfile::tempdir().unwrap();
    let img = imageio::LdrImage {
        width: 2,
        height: 2,
        channels: 3,
        bit_depth: 8,
        data: vec![100; 12],
    };
    let a = tmp.path().join("a.png");
    let b = tmp.path().join("b.png");
    imageio::write_png(&a, &img).unwrap();
    imageio::write_png(&b, &img).unwrap();
    let times = tmp.path().join("times.txt");
    let out = tmp.path().join("o.exr");
    let run = |text: &str| {
        std::fs::write(&times, text).unwrap();
        let o = run_hdr(&[
            "--times",
            times.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            a.to_str().unwrap(),
            b.to_str().unwrap(),
        ]);
        assert!(!o.status.success());
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let e = run("a.png 1\n");
    assert!(e.contains("b.png") && e.contains("no exposure time"), "{e}");
    let e = run("a.png 1\nb.png fast\n");
    assert!(e.contains("times.txt:2"), "{e}");
    assert!(!out.exists());
    // A bracket clipped everywhere cannot calibrate: a typed error, not a panic.
    let white = imageio::LdrImage {
        data: vec![255; 12],
        ..img
    };
    imageio::write_png(&a, &white).unwrap();
    imageio::write_png(&b, &white).unwrap();
    let e = run("a.png 1\nb.png 2\n");
    assert!(e.contains("response"), "{e}");
}

/// opencv#24966: MergeDebevec gives clipped (and black) pixels weight 1, so a pixel clipped
/// in the long exposure is pulled towards the clip level. Here a clipped or black sample must
/// not move the result at all: the merge equals the one good exposure's estimate exactly.
#[test]
fn regression_opencv_24966_clipped_and_black_samples_have_no_weight() {
    let g: Vec<f32> = (0..256).map(|z| ((z as f32 + 1.0) / 256.0).ln()).collect();
    let resp = Response::from_table(8, [0; 3], [g.clone(), g.clone(), g]).unwrap();
    // Pixel 0: good at t = 1, clipped at t = 4. Pixel 1: black at t = 1, good at t = 4.
    let short = [100u16, 100, 100, 0, 0, 0];
    let long = [255u16, 255, 255, 60, 60, 60];
    let mut acc = HdrAccumulator::new(2, 1);
    acc.push(
        &FrameView::new_checked(&short, 2, 1, 3, 8).unwrap(),
        1.0,
        &resp,
    )
    .unwrap();
    acc.push(
        &FrameView::new_checked(&long, 2, 1, 3, 8).unwrap(),
        4.0,
        &resp,
    )
    .unwrap();
    let img = acc.finish();
    assert_eq!(img.valid, [true, true]);
    let want0 = (resp.log_exposure(0, 100) as f64).exp();
    let want1 = (resp.log_exposure(0, 60) as f64 - 4f64.ln()).exp();
    // f32 exp/log round trip only.
    const TOL_REL_F32: f64 = 1e-6;
    assert!((img.rgb[0][0] as f64 / want0 - 1.0).abs() < TOL_REL_F32);
    assert!((img.rgb[1][0] as f64 / want1 - 1.0).abs() < TOL_REL_F32);
}
