//! Heap allocations in the core's hot loops, counted by a counting global allocator (which
//! is why this is its own test binary): the module docs promise that the streaming HDR
//! merge allocates nothing per frame after the first and nothing per pixel
//! (`spherefit::hdr`), that the fit never allocates per pixel in its per-pixel weight solve,
//! and that it stores 12 + 1 bytes per sample (`spherefit::fit`).
//!
//! Counts are per thread (the harness runs tests on several threads), of calls to `alloc`,
//! `alloc_zeroed` and `realloc`, and of live bytes.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use spherefit::fit::{FitConfig, Fitter, LightSource, SurfacePoint};
use spherefit::hdr::{BracketMerger, HdrAccumulator};
use spherefit::response::Response;
use spherefit::FrameView;
use spherefit_testkit::synthetic::{Pattern, SphereScene, STRIPE_MATERIALS};

struct Counting;

thread_local! {
    static CALLS: Cell<usize> = const { Cell::new(0) };
    static LIVE: Cell<isize> = const { Cell::new(0) };
}

fn note(calls: usize, bytes: isize) {
    // try_with: the allocator also runs while thread-locals are torn down.
    let _ = CALLS.try_with(|c| c.set(c.get() + calls));
    let _ = LIVE.try_with(|c| c.set(c.get() + bytes));
}

// SAFETY: every call is forwarded to the system allocator unchanged; the counters are
// const-initialised thread-locals, which never allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        note(1, l.size() as isize);
        System.alloc(l)
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        note(1, l.size() as isize);
        System.alloc_zeroed(l)
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        note(1, new as isize - l.size() as isize);
        System.realloc(p, l, new)
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        note(0, -(l.size() as isize));
        System.dealloc(p, l)
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Allocation calls made by this thread while `f` runs, and its result.
fn allocations<T>(f: impl FnOnce() -> T) -> (usize, T) {
    let before = CALLS.with(Cell::get);
    let out = f();
    (CALLS.with(Cell::get) - before, out)
}

/// Live bytes this thread holds more after `f` than before it, and its result.
fn live_bytes<T>(f: impl FnOnce() -> T) -> (isize, T) {
    let before = LIVE.with(Cell::get);
    let out = f();
    (LIVE.with(Cell::get) - before, out)
}

/// A `w`×`h` RGB frame of `bits`-bit codes, a ramp with some texture.
fn frame(w: u32, h: u32, bits: u8, seed: u32) -> Vec<u16> {
    let max = (1u32 << bits) - 1;
    (0..w * h * 3)
        .map(|i| ((i.wrapping_mul(2654435761).wrapping_add(seed) >> 7) % (max + 1)) as u16)
        .collect()
}

/// An 8-bit tabulated response: g(z) = ln((z + 1) / 256).
fn table_response() -> Response {
    let g: Vec<f32> = (0..256).map(|z| ((z as f32 + 1.0) / 256.0).ln()).collect();
    Response::from_table(8, [0; 3], [g.clone(), g.clone(), g]).unwrap()
}

#[test]
fn hdr_push_allocates_once_per_accumulator_and_never_per_frame_or_pixel() {
    let times = [0.001, 0.004, 0.016, 0.064, 0.256];
    // With the core's `parallel` feature (on in this workspace) the first parallel pass of
    // the process builds rayon's global pool and its threads (35 allocations measured): a
    // one-time cost of the process, not of an accumulator, a frame or a pixel. Paid here.
    {
        let data = frame(640, 480, 8, 0);
        let view = FrameView::new_checked(&data, 640, 480, 3, 8).unwrap();
        let mut warm = HdrAccumulator::new(640, 480);
        warm.push(&view, times[0], &table_response()).unwrap();
        let _ = warm.finish();
    }
    let mut first_push = Vec::new();
    for (w, h) in [(64, 48), (640, 480)] {
        for (bits, response) in [(8u8, table_response()), (16, Response::linear(16))] {
            let frames: Vec<Vec<u16>> = (0..times.len())
                .map(|j| frame(w, h, bits, j as u32))
                .collect();
            let mut acc = HdrAccumulator::new(w, h);
            for round in 0..2 {
                for (j, (data, &t)) in frames.iter().zip(&times).enumerate() {
                    let view = FrameView::new_checked(data, w, h, 3, bits).unwrap();
                    let (n, r) = allocations(|| acc.push(&view, t, &response));
                    r.unwrap();
                    if round == 0 && j == 0 {
                        // The per-code lookup table, made on the first push.
                        first_push.push(n);
                    } else {
                        assert_eq!(n, 0, "{w}x{h} {bits}-bit: push {j} of round {round}");
                    }
                }
                // finish() allocates the image it returns (two buffers); reset() nothing.
                let (n, img) = allocations(|| acc.finish());
                assert!(n <= 2, "finish: {n} allocations");
                assert!(img.valid.iter().any(|&v| v));
                let (n, ()) = allocations(|| acc.reset());
                assert_eq!(n, 0, "reset");
            }
            // The merger with a known response is the same accumulator behind one match.
            let mut m = BracketMerger::new(w, h, response.clone());
            for (j, (data, &t)) in frames.iter().zip(&times).enumerate() {
                let view = FrameView::new_checked(data, w, h, 3, bits).unwrap();
                let (n, r) = allocations(|| m.push(&view, t));
                r.unwrap();
                assert!(j == 0 || n == 0, "BracketMerger push {j}: {n} allocations");
            }
        }
    }
    println!("first push of an accumulator (64x48 and 640x480, 8 and 16 bits): {first_push:?} allocations");
    // The first push allocates the lookup table alone, whatever the size: nothing per pixel.
    assert!(first_push.iter().all(|&n| n == 1), "{first_push:?}");
}

/// The weight step over every point after the BRDF step on a fixed subset
/// (`FitConfig::brdf_points`): scenes of 2×, 4× and 8× the subset whose every s-th point
/// is the same 256 points (so the BRDF fit on the subset is the same, allocation for
/// allocation), the other points copies. Any allocation per point in the weight solve, the
/// scale convention or the objective would add at least one per added point.
#[test]
fn weight_solve_allocates_nothing_per_pixel() {
    /// Extra allocations allowed per added point (any per-point allocation is ≥ 1).
    const MAX_PER_POINT: f64 = 0.01;
    const SUBSET: usize = 256;
    let sc = SphereScene::new(STRIPE_MATERIALS, Pattern::Stripes, 7, 24, 3);
    let stride = sc.points.len() / SUBSET;
    let base: Vec<usize> = (0..SUBSET).map(|i| i * stride).collect();
    let run = |s: usize| -> (usize, usize) {
        let pick: Vec<usize> = (0..SUBSET * s).map(|i| base[i / s]).collect();
        let points: Vec<SurfacePoint> = pick.iter().map(|&i| sc.points[i]).collect();
        let config = FitConfig {
            brdf_points: SUBSET,
            ..FitConfig::default()
        };
        let mut f = Fitter::new(config, points).unwrap();
        let valid = vec![true; pick.len()];
        for (l, o) in sc.lights.iter().zip(&sc.obs) {
            let obs: Vec<[f32; 3]> = pick.iter().map(|&i| o[i]).collect();
            f.push_light(*l, &obs, &valid).unwrap();
        }
        let (n, e) = allocations(|| f.refit().map(|e| e.objective));
        assert!(e.unwrap().is_finite());
        (pick.len(), n)
    };
    let counts: Vec<(usize, usize)> = [2, 4, 8].into_iter().map(run).collect();
    println!("refit allocations (points, allocations): {counts:?}");
    for w in counts.windows(2) {
        let per_point = (w[1].1 as f64 - w[0].1 as f64) / (w[1].0 - w[0].0) as f64;
        assert!(
            per_point <= MAX_PER_POINT,
            "{} more allocations for {} more points",
            w[1].1 as i64 - w[0].1 as i64,
            w[1].0 - w[0].0
        );
    }
}

/// Stored samples cost 12 + 1 bytes each (f32 RGB, a valid flag), up to the vectors'
/// amortised growth (at most twice what is stored).
#[test]
fn stored_samples_cost_13_bytes_each() {
    /// The vectors' growth may leave up to one doubling unused.
    const MAX_BYTES_PER_SAMPLE: f64 = 2.0 * 13.0;
    let sc = SphereScene::new(STRIPE_MATERIALS, Pattern::Stripes, 40, 56, 3);
    let n = sc.points.len();
    let valid = vec![true; n];
    let mut f = Fitter::new(FitConfig::default(), sc.points.clone()).unwrap();
    let (bytes, ()) = live_bytes(|| {
        for (l, o) in sc.lights.iter().zip(&sc.obs) {
            f.push_light(*l, o, &valid).unwrap();
        }
    });
    let samples = n * sc.lights.len();
    let per = bytes as f64 / samples as f64;
    let lights = sc.lights.len() * std::mem::size_of::<LightSource>();
    println!(
        "{samples} samples ({n} points x {} lights): {bytes} live bytes, {per:.2} per sample \
         (lights: {lights} bytes)",
        sc.lights.len()
    );
    assert!(
        per >= 13.0,
        "{per} bytes per sample: less than the samples themselves?"
    );
    assert!(per <= MAX_BYTES_PER_SAMPLE, "{per} bytes per sample");
}
