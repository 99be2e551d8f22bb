//! HDR stage: response recovery and the streaming merge, against Debevec's own merge of
//! the Memorial Church bracket, a synthetic bracket with known truth, and 16-bit linear
//! DiLiGenT frames; plus the `spherefit hdr` command line and its errors.
use crate::util::{self, median, read_response_csv, rel_err, spherefit, Dir};
use anyhow::{anyhow, Context, Result};
use spherefit::hdr::HdrAccumulator;
use spherefit::response::{Response, ResponseSampler};
use spherefit::rng::XorShift64;
use spherefit::FrameView;
use spherefit_board::storage::imageio;
use std::path::Path;

/// Log-luminance correlation with Debevec's memorial.hdr: measured 0.9997 (1 − r = 3e-4),
/// so the bound allows twice that. OpenCV's Debevec calibrate + merge with defaults on the
/// same 16 files reaches 0.989 (`../shared/data/README.md`; 0.9879 with opencv-python 5.1.0,
/// `benches/opencv_compare.sh memorial`), far below.
const MIN_CORR_MEMORIAL: f64 = 0.9994;
/// OpenCV's published figure, which [`MIN_CORR_MEMORIAL`] must stay above.
const OPENCV_CORR_MEMORIAL: f64 = 0.989;
/// Median absolute deviation of log luminance from memorial.hdr (after its median
/// offset): measured 0.014 (OpenCV: 0.11–0.15).
const TOL_MAD_LOG_MEMORIAL: f64 = 0.028;
/// Recovered response vs truth (exposure domain, after fixing the arbitrary scale), over
/// mid-range codes: the issue asked for 2%; measured 0.65%, bound twice that.
const TOL_RESPONSE_REL: f64 = 0.013;
/// Mid-range codes for that check: 10%..90% of the 8-bit range.
const MID_CODES: std::ops::RangeInclusive<u16> = 26..=230;
/// Median relative radiance error vs the noiseless truth where some exposure is unclipped:
/// the 1% (measured 0.63%).
const TOL_RADIANCE_MEDIAN_REL: f64 = 0.01;
/// "Some exposure is unclipped": a noiseless code clear of the clip and of the noise floor
/// (3%..98% of the range) in some exposure. Such pixels must all be valid.
const USABLE_CODES: std::ops::RangeInclusive<f64> = 8.0..=250.0;
/// 16-bit linear merge of exact 1x, 1/4x, 4x copies: quantisation of the 1/4x copy bounds
/// the error by 0.2% (0.5 code in Z/4 ≥ 250 codes); measured median 8.4e-8 and max 9.3e-5,
/// the bounds twice those.
const TOL_LINEAR_MEDIAN_REL: f64 = 2e-7;
const TOL_LINEAR_MAX_REL: f64 = 2e-4;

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

/// `spherefit hdr [--linear] --times TIMES --out OUT`, images still to add.
fn hdr(linear: bool, times: &Path, out: &Path) -> util::Cmd {
    let mut c = spherefit(["hdr"]);
    if linear {
        c.arg("--linear");
    }
    c.arg("--times").arg(times).arg("--out").arg(out);
    c
}

/// Issue 12 item 6: frames are decoded on one thread per pool thread, the held frames
/// merged and the EXR's tiles compressed on rayon's pool; the three output files must be
/// the same bytes with 1 thread as with 3 (the Memorial bracket, with its invalid border:
/// the masked path of the merge).
#[test]
fn hdr_outputs_do_not_depend_on_thread_count() {
    let dir = util::shared_data().join("hdr-memorial");
    let tmp = Dir::new();
    let mut images: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .map(|p| p.display().to_string())
        .collect();
    images.sort();
    let outs: Vec<_> = ["1", "3"]
        .iter()
        .map(|threads| {
            let out = tmp.join(format!("t{threads}.exr"));
            hdr(false, &dir.join("exposure_times_seconds.txt"), &out)
                .env("RAYON_NUM_THREADS", threads)
                .args(["--invalid-color", "0,0,255"])
                .args(&images)
                .ok();
            out
        })
        .collect();
    for suffix in [".exr", ".response.csv", ".response.png"] {
        let read = |out: &Path| {
            let p = out.with_extension("").display().to_string() + suffix;
            std::fs::read(&p).unwrap_or_else(|e| panic!("{p}: {e}"))
        };
        let (one, three) = (read(&outs[0]), read(&outs[1]));
        assert!(!one.is_empty());
        assert!(
            one == three,
            "{suffix}: 1 thread and 3 threads wrote different bytes"
        );
    }
}

#[test]
fn memorial_matches_debevec_merge_better_than_opencv() {
    let dir = util::shared_data().join("hdr-memorial");
    let tmp = Dir::new();
    let out = tmp.join("memorial.exr");
    let mut images: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .map(|p| p.display().to_string())
        .collect();
    images.sort();
    assert_eq!(images.len(), 16);
    hdr(false, &dir.join("exposure_times_seconds.txt"), &out)
        .args(["--invalid-color", "0,0,255"])
        .args(&images)
        .ok();

    let ours = imageio::read_hdr_exr(&out).unwrap();
    let (w, h, reference) = read_rgbe(&dir.join("memorial.hdr")).unwrap();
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
        "memorial: log-luminance correlation {corr:.4} (OpenCV {OPENCV_CORR_MEMORIAL}), median |dlog| {mad:.3}, {} pixels",
        a.len()
    );
    const { assert!(MIN_CORR_MEMORIAL > OPENCV_CORR_MEMORIAL) };
    assert!(
        corr >= MIN_CORR_MEMORIAL,
        "correlation {corr} < {MIN_CORR_MEMORIAL}"
    );
    assert!(mad <= TOL_MAD_LOG_MEMORIAL, "median |dlog| {mad}");
    assert!(a.len() > ours.pixels() * 9 / 10, "too few valid pixels");

    let curve = read_response_csv(&out.with_extension("response.csv"));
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
            if rel_err(r, s) > worst {
                worst = rel_err(r, s);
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
    let rel: Vec<f64> = ratios.iter().map(|&r| rel_err(r, s)).collect();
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
    let tmp = Dir::new();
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
        let p = tmp.join(name);
        imageio::write_png(&p, &scaled(k)).unwrap();
        times.push_str(&format!("{name} {k}\n"));
        paths.push(p.display().to_string());
    }
    let tpath = tmp.write("times.txt", times);
    let out = tmp.join("ball.exr");

    // 16-bit without --linear is refused with a pointer to --linear.
    let o = hdr(false, &tpath, &out).args(&paths).fails();
    assert!(
        o.stderr.contains("--linear") && o.stderr.contains("16-bit"),
        "{o}"
    );

    hdr(true, &tpath, &out).args(&paths).ok();
    let img = imageio::read_hdr_exr(&out).unwrap();
    let curve = read_response_csv(&out.with_extension("response.csv"));
    assert_eq!(curve.len(), 65536);

    // Radiance is full-scale per second: × 65535 it is the original code.
    let mut rel = Vec::new();
    for (i, px) in img.rgb.iter().enumerate() {
        for (c, &v) in px.iter().enumerate() {
            let z = base.data[i * 3 + c] as f64;
            if (1000.0..60000.0).contains(&z) {
                assert!(img.valid[i]);
                rel.push(rel_err(v as f64 * 65535.0, z));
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
    let tmp = Dir::new();
    let img = imageio::LdrImage {
        width: 2,
        height: 2,
        channels: 3,
        bit_depth: 8,
        data: vec![100; 12],
    };
    let a = tmp.join("a.png");
    let b = tmp.join("b.png");
    imageio::write_png(&a, &img).unwrap();
    imageio::write_png(&b, &img).unwrap();
    let out = tmp.join("o.exr");
    let run = |text: &str| {
        let times = tmp.write("times.txt", text);
        hdr(false, &times, &out).args([&a, &b]).fails().stderr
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
    assert!(rel_err(img.rgb[0][0] as f64, want0) < TOL_REL_F32);
    assert!(rel_err(img.rgb[1][0] as f64, want1) < TOL_REL_F32);
}

// ------------------------------------------------------------------------ reference files

/// Reads a Radiance RGBE `.hdr` (`-Y H +X W` orientation; flat or new-style run-length
/// scanlines). Returns (width, height, RGB per pixel, row-major, top row first).
fn read_rgbe(path: &Path) -> Result<(u32, u32, Vec<[f32; 3]>)> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let bad = |m: &str| anyhow!("{}: {m}", path.display());
    let mut pos = 0;
    let next_line = |pos: &mut usize| -> Option<String> {
        let start = *pos;
        let end = bytes[start..].iter().position(|&b| b == b'\n')? + start;
        *pos = end + 1;
        Some(String::from_utf8_lossy(&bytes[start..end]).into_owned())
    };
    let magic = next_line(&mut pos).ok_or_else(|| bad("empty file"))?;
    if !magic.starts_with("#?") {
        return Err(bad("not a Radiance file (no #? magic)"));
    }
    loop {
        let l = next_line(&mut pos).ok_or_else(|| bad("header does not end"))?;
        if l.trim().is_empty() {
            break;
        }
        if let Some(fmt) = l.strip_prefix("FORMAT=") {
            if fmt.trim() != "32-bit_rle_rgbe" {
                return Err(bad(&format!("unsupported FORMAT={fmt}")));
            }
        }
    }
    let res = next_line(&mut pos).ok_or_else(|| bad("no resolution line"))?;
    let f: Vec<&str> = res.split_whitespace().collect();
    let (h, w) = match f.as_slice() {
        ["-Y", h, "+X", w] => (
            h.parse::<usize>().map_err(|_| bad("bad height"))?,
            w.parse::<usize>().map_err(|_| bad("bad width"))?,
        ),
        _ => return Err(bad(&format!("unsupported resolution line `{res}`"))),
    };
    let mut out = Vec::with_capacity(w * h);
    let mut scan = vec![[0u8; 4]; w];
    let take = |pos: &mut usize, n: usize| -> Result<&[u8]> {
        let s = bytes
            .get(*pos..*pos + n)
            .ok_or_else(|| anyhow!("{}: truncated pixel data", path.display()))?;
        *pos += n;
        Ok(s)
    };
    for _ in 0..h {
        let head = take(&mut pos, 4)?;
        let rle = (8..0x8000).contains(&w)
            && head[0] == 2
            && head[1] == 2
            && ((head[2] as usize) << 8 | head[3] as usize) == w;
        if rle {
            for c in 0..4 {
                let mut x = 0;
                while x < w {
                    let count = take(&mut pos, 1)?[0] as usize;
                    if count > 128 {
                        let n = count - 128;
                        let v = take(&mut pos, 1)?[0];
                        if x + n > w {
                            return Err(bad("run past the end of a scanline"));
                        }
                        scan[x..x + n].iter_mut().for_each(|p| p[c] = v);
                        x += n;
                    } else {
                        if count == 0 || x + count > w {
                            return Err(bad("bad literal run"));
                        }
                        let lit = take(&mut pos, count)?;
                        for (p, &v) in scan[x..x + count].iter_mut().zip(lit) {
                            p[c] = v;
                        }
                        x += count;
                    }
                }
            }
        } else {
            if head[..3] == [1, 1, 1] {
                return Err(bad("old-style run-length RGBE is not supported"));
            }
            scan[0].copy_from_slice(head);
            for p in scan.iter_mut().skip(1) {
                p.copy_from_slice(take(&mut pos, 4)?);
            }
        }
        for p in &scan {
            out.push(if p[3] == 0 {
                [0.0; 3]
            } else {
                let f = 2f32.powi(p[3] as i32 - 136);
                [
                    (p[0] as f32 + 0.5) * f,
                    (p[1] as f32 + 0.5) * f,
                    (p[2] as f32 + 0.5) * f,
                ]
            });
        }
    }
    Ok((w as u32, h as u32, out))
}
