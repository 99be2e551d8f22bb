//! HDR benchmark (not a test): streaming-merge throughput on a 1920×1080 × 5 bracket, in
//! Mpx/s and as a fraction of memcpy bandwidth measured in the same run, plus response
//! sampling and solve times. `cargo bench -p spherefit --bench hdr`.
//!
//! Fractions: "frame" compares the time to fold one frame with the time to memcpy that
//! frame's samples (6 B/px for 8/16-bit RGB as u16); "traffic" counts the bytes the fold
//! really moves (6 B/px read + 24 B/px accumulator read and written) against memcpy's
//! read + write bytes per second.
use spherefit::hdr::HdrAccumulator;
use spherefit::response::{Response, ResponseSampler};
use spherefit::rng::XorShift64;
use spherefit::FrameView;
use std::hint::black_box;
use std::time::Instant;

const W: u32 = 1920;
const H: u32 = 1080;
const RUNS: usize = 7;

fn best<F: FnMut()>(mut f: F) -> f64 {
    (0..RUNS)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// A log-radiance ramp with texture through a toe+shoulder curve, quantised to `bits`.
fn bracket(bits: u8, times: &[f64]) -> Vec<Vec<u16>> {
    let n = (W * H) as usize;
    let max = ((1u32 << bits) - 1) as f64;
    let mut rng = XorShift64::new(3);
    times
        .iter()
        .map(|&t| {
            (0..n * 3)
                .map(|k| {
                    let i = k / 3;
                    let x = (i % W as usize) as f64 / W as f64;
                    let y = (i / W as usize) as f64 / H as f64;
                    let e = (-4.0 + 9.0 * x + 0.5 * (40.0 * x).sin() * (25.0 * y).cos()).exp()
                        * t
                        * (1.0 + 0.01 * rng.normal());
                    let v = if bits == 8 {
                        let p = e.max(0.0).powf(1.4);
                        260.0 * p / (p + 1.0)
                    } else {
                        e * max / 8.0
                    };
                    v.round().clamp(0.0, max) as u16
                })
                .collect()
        })
        .collect()
}

fn main() {
    if let Ok(l) = std::fs::read_to_string("/proc/loadavg") {
        let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
        println!(
            "load average {} on {cores} cores (figures are noisy under load)",
            l.trim()
        );
    }
    let times = [1.0 / 250.0, 1.0 / 60.0, 1.0 / 15.0, 0.25, 1.0];
    let px = (W * H) as f64;
    let frames8 = bracket(8, &times);

    // memcpy bandwidth on a frame-sized buffer.
    let src = frames8[2].clone();
    let mut dst = vec![0u16; src.len()];
    let t_copy = best(|| {
        dst.copy_from_slice(black_box(&src));
        black_box(&dst);
    });
    let frame_bytes = (src.len() * 2) as f64;
    let memcpy_gbs = 2.0 * frame_bytes / t_copy / 1e9;
    println!(
        "memcpy: {:.2} ms per 1080p RGB u16 frame, {:.1} GB/s (read + write)",
        t_copy * 1e3,
        memcpy_gbs
    );

    let mut sampler = ResponseSampler::new(W, H, 200);
    let t_add = best(|| {
        sampler = ResponseSampler::new(W, H, 200);
        for (f, &t) in frames8.iter().zip(&times) {
            let v = FrameView::new_checked(f, W, H, 3, 8).unwrap();
            sampler.add(&v, t).unwrap();
        }
    });
    let mut resp = None;
    let t_solve = best(|| resp = Some(sampler.solve(10.0).unwrap()));
    let resp = resp.unwrap();
    println!(
        "response: sampling 5 frames {:.2} ms, solve (3 channels) {:.1} ms",
        t_add * 1e3,
        t_solve * 1e3
    );

    for (label, frames, resp, bits) in [
        ("8-bit recovered", &frames8, resp, 8u8),
        (
            "16-bit linear",
            &bracket(16, &times),
            Response::linear(16),
            16u8,
        ),
    ] {
        let mut acc = HdrAccumulator::new(W, H);
        // No reset inside the timing: sums keep growing, which does not change the speed.
        let t_push = best(|| {
            for (f, &t) in frames.iter().zip(&times) {
                let v = FrameView::new_checked(f, W, H, 3, bits).unwrap();
                acc.push(&v, t, &resp).unwrap();
            }
            black_box(&acc);
        }) / times.len() as f64;
        let t_finish = best(|| {
            black_box(acc.finish());
        });
        let mpx = px / t_push / 1e6;
        let traffic = px * (6.0 + 48.0) / t_push / 1e9;
        println!(
            "accumulate {label}: {:.2} ms/frame = {:.0} Mpx/s; frame fraction of memcpy {:.2}, traffic {:.1} GB/s = {:.2} of memcpy; finish {:.1} ms",
            t_push * 1e3,
            mpx,
            t_copy / t_push,
            traffic,
            traffic / memcpy_gbs,
            t_finish * 1e3
        );
    }
}
