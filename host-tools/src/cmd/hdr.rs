//! `spherefit hdr`: merges a bracket of 8/16-bit PNGs on disk into one HDR EXR (f32 R, G, B
//! plus a `valid` channel) and writes the camera response next to it (CSV and a PNG plot).
//!
//! Flow: the times file is parsed and every image is matched to its time first (errors name
//! `file:line`, or the image without a time), so nothing is decoded for a bad job. Then each
//! decoded frame goes to the core's [`BracketMerger`] (the pipeline's merge): with
//! `--linear` it is merged at once; otherwise it is sampled for Debevec–Malik and held
//! while the held frames fit in [`FRAME_CACHE_BYTES`], the response is solved and the held
//! frames merged, and the frames beyond that bound are decoded again and merged, so memory
//! stays bounded for any bracket. Frames are decoded on one thread per core (each frame
//! on one thread, handed over in bracket order; `for_each_decoded`), the held frames are
//! merged in one pass on rayon's pool, and the EXR is written straight from the merged
//! pixels, its tiles compressed in parallel, while the response files are written on
//! another thread. Output bytes do not depend on the thread count.
//!
//! Units: exposure times in seconds; the EXR holds relative radiance (Debevec's `g(mid) = 0`
//! scale for a recovered response, full-scale code per second for `--linear`).

use anyhow::{anyhow, bail, Context, Result};
use spherefit::hdr::{BracketMerger, Pushed};
use spherefit::response::Response;
use spherefit::HdrImage;
use spherefit_board::storage::imageio::{self, LdrImage};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Decoded frames kept between the calibration and merge passes, in bytes; above this the
/// merge pass decodes again.
pub const FRAME_CACHE_BYTES: usize = 1 << 30;

/// Default samples per channel for response recovery.
pub const DEFAULT_SAMPLES: usize = 200;

/// Default Debevec smoothness λ (the pipeline's, [`spherefit::response::DEFAULT_LAMBDA`]).
pub const DEFAULT_LAMBDA: f64 = spherefit::response::DEFAULT_LAMBDA;

/// Arguments of `spherefit hdr`.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Exposure times: one line per image, `<file name> <seconds>` (seconds as a decimal or
    /// a fraction such as 1/250); blank lines and lines starting with `#` are skipped.
    /// Images are matched by file name, without their directory.
    #[arg(long, value_name = "TIMES.txt")]
    pub times: PathBuf,
    /// Output EXR (channels R, G, B: relative radiance, 0 where invalid; `valid`: 1 or 0).
    /// The response is written next to it as `<stem>.response.csv` (code,g_r,g_g,g_b, with g
    /// the natural log of relative exposure) and `<stem>.response.png` (a plot of g against
    /// the code: R, G, B curves, grid lines one unit of ln exposure apart). Any of the three
    /// naming an input (an image or the times file) is refused before anything is written.
    #[arg(long, value_name = "OUT.exr")]
    pub out: PathBuf,
    /// Pixels of exactly this colour (8-bit: 0..255; 16-bit: 0..65535) in any exposure are
    /// invalid input: weight 0 in every exposure, and invalid in the output.
    #[arg(long, value_name = "R,G,B", value_parser = parse_rgb)]
    pub invalid_color: Option<[u16; 3]>,
    /// Debevec–Malik smoothness weight λ for response recovery, as for 50 samples: it is
    /// scaled by √(samples / 50) so that --samples does not change the smoothing.
    #[arg(long, value_name = "L", default_value_t = DEFAULT_LAMBDA)]
    pub lambda: f64,
    /// Sample pixels per channel for response recovery.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_SAMPLES)]
    pub samples: usize,
    /// The images are linear (raw, or 16-bit linear PNG): skip response recovery and use
    /// g(Z) = ln(Z / max), with weights rising with the code and falling to 0 over the top
    /// 1/16 of the range. Required for 16-bit input, whose response is not recovered.
    #[arg(long)]
    pub linear: bool,
    /// The bracket: 8- or 16-bit PNGs of one static scene, all the same size, any order;
    /// each file name once (times are matched by name).
    #[arg(required = true, value_name = "IMAGE")]
    pub images: Vec<PathBuf>,
}

/// What a merge produced, for printing and tests.
#[derive(Debug)]
pub struct HdrSummary {
    /// The merged image.
    pub image: HdrImage,
    /// The response used.
    pub response: Response,
    /// The CSV and PNG written next to the EXR.
    pub response_csv: PathBuf,
    /// The plot.
    pub response_png: PathBuf,
}

/// `R,G,B` → three codes.
pub fn parse_rgb(s: &str) -> std::result::Result<[u16; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!("`{s}`: expected three comma-separated codes R,G,B"));
    }
    let mut out = [0u16; 3];
    for (o, p) in out.iter_mut().zip(&parts) {
        *o = p
            .parse()
            .map_err(|_| format!("`{p}` in `{s}`: not a code 0..65535"))?;
    }
    Ok(out)
}

/// Parses a times file: `<file name> <seconds>` per line (the last whitespace separates,
/// so names may contain spaces). Errors name `path:line`.
pub fn parse_times(path: &Path, text: &str) -> Result<Vec<(String, f64)>> {
    let mut out: Vec<(String, f64)> = Vec::new();
    let mut seen: HashMap<String, usize> = HashMap::new();
    for (i, raw) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let at = || format!("{}:{line_no}", path.display());
        let Some((name, secs)) = line.rsplit_once(char::is_whitespace) else {
            bail!("{}: expected `<file name> <seconds>`, got `{line}`", at());
        };
        let name = name.trim();
        let t = parse_seconds(secs).ok_or_else(|| {
            anyhow!(
                "{}: exposure time `{secs}` is not a number of seconds from 1e-7 to 3600",
                at()
            )
        })?;
        if let Some(prev) = seen.insert(name.to_string(), line_no) {
            bail!("{}: `{name}` already has a time on line {prev}", at());
        }
        out.push((name.to_string(), t));
    }
    if out.is_empty() {
        bail!("{}: no exposure times", path.display());
    }
    Ok(out)
}

/// A decimal or `a/b`: an exposure time, finite and within the recording's range
/// ([`spherefit_board::storage::MIN_EXPOSURE_S`] to `MAX_EXPOSURE_S`: 5e-324 s is no
/// exposure, and would make every radiance infinite).
fn parse_seconds(s: &str) -> Option<f64> {
    use spherefit_board::storage::{MAX_EXPOSURE_S, MIN_EXPOSURE_S};
    let v = match s.split_once('/') {
        Some((a, b)) => a.parse::<f64>().ok()? / b.parse::<f64>().ok()?,
        None => s.parse::<f64>().ok()?,
    };
    (v.is_finite() && (MIN_EXPOSURE_S..=MAX_EXPOSURE_S).contains(&v)).then_some(v)
}

/// Runs `spherefit hdr` and prints a one-line summary.
pub fn run(args: &Args) -> Result<()> {
    let s = merge(args)?;
    let valid = s.image.valid.iter().filter(|v| **v).count();
    println!(
        "merged {} images ({}x{}, {}) into {}: {} of {} pixels valid ({:.1}%); response: {}, {}",
        args.images.len(),
        s.image.width,
        s.image.height,
        match s.response {
            Response::Table { black, .. } => format!("recovered response, black codes {black:?}"),
            _ => "linear response".to_string(),
        },
        args.out.display(),
        valid,
        s.image.pixels(),
        100.0 * valid as f64 / s.image.pixels().max(1) as f64,
        s.response_csv.display(),
        s.response_png.display()
    );
    Ok(())
}

/// The whole job; see the module doc.
pub fn merge(args: &Args) -> Result<HdrSummary> {
    // Nothing is written onto an input: the EXR and the two response files are checked
    // against every image and the times file before anything is read or written.
    let stem = args.out.with_extension("");
    let response_csv = PathBuf::from(format!("{}.response.csv", stem.display()));
    let response_png = PathBuf::from(format!("{}.response.png", stem.display()));
    let inputs: Vec<&Path> = std::iter::once(args.times.as_path())
        .chain(args.images.iter().map(PathBuf::as_path))
        .collect();
    crate::input::refuse_overwriting_inputs(
        [
            ("--out", args.out.as_path()),
            ("--out (its response CSV)", response_csv.as_path()),
            ("--out (its response plot)", response_png.as_path()),
        ],
        &inputs,
    )?;
    let text = crate::input::read_text(&args.times)?;
    let times: HashMap<String, f64> = parse_times(&args.times, &text)?.into_iter().collect();
    let mut bracket: Vec<(PathBuf, f64)> = Vec::with_capacity(args.images.len());
    // Images are matched to times by file name: two images of one name would both get
    // that name's time, so they are refused.
    let mut names: HashMap<String, &Path> = HashMap::new();
    for img in &args.images {
        let name = img
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        if let Some(prev) = names.insert(name.clone(), img) {
            bail!(
                "{}: has the same file name as {}; images are matched to {} by name, so each name may appear once",
                img.display(),
                prev.display(),
                args.times.display()
            );
        }
        let t = times.get(&name).copied().ok_or_else(|| {
            anyhow!(
                "{}: no exposure time for `{name}` in {}",
                img.display(),
                args.times.display()
            )
        })?;
        bracket.push((img.clone(), t));
    }
    if !(args.lambda.is_finite() && args.lambda >= 0.0) {
        bail!("--lambda {}: must be finite and >= 0", args.lambda);
    }
    if args.samples < 2 {
        bail!("--samples {}: need at least 2", args.samples);
    }

    if !args.linear && bracket.len() < 2 {
        bail!("response recovery needs at least 2 exposures (or pass --linear)");
    }
    // Pass 1: every frame into the merger (linear: merged; else sampled for the response
    // and held while they fit in FRAME_CACHE_BYTES). Then solve, and pass 2 decodes again
    // the frames that were only sampled.
    let mut merger: Option<BracketMerger> = None;
    let mut again: Vec<usize> = Vec::new();
    let mut first: Option<(u32, u32, u8, u8)> = None;
    for_each_decoded(&bracket, |i, img| {
        let (path, t) = &bracket[i];
        check_same(&mut first, path, &img)?;
        if !args.linear && img.bit_depth > spherefit::response::MAX_TABLE_BITS {
            bail!(
                "{}: {}-bit input: the response is only recovered for 8-bit images; pass --linear for linear data",
                path.display(),
                img.bit_depth
            );
        }
        let m = merger.get_or_insert_with(|| {
            let mut m = if args.linear {
                BracketMerger::new(img.width, img.height, Response::linear(img.bit_depth))
            } else {
                BracketMerger::recovering(img.width, img.height, args.samples, args.lambda)
            };
            m.set_invalid_colour(args.invalid_color);
            m.set_hold_limit(FRAME_CACHE_BYTES);
            m
        });
        // Given away: a held frame is kept as decoded, not copied.
        let pushed = m
            .push_owned(
                img.data,
                img.width,
                img.height,
                img.channels,
                img.bit_depth,
                *t,
            )
            .with_context(|| format!("{}", path.display()))?;
        if pushed == Pushed::SampledOnly {
            again.push(i);
        }
        Ok(())
    })?;
    let mut merger = merger.ok_or_else(|| anyhow!("no images"))?;
    merger.solve().context("recovering the camera response")?;
    let rest: Vec<(PathBuf, f64)> = again.iter().map(|&i| bracket[i].clone()).collect();
    let mut first: Option<(u32, u32, u8, u8)> = None;
    for_each_decoded(&rest, |k, img| {
        let (path, t) = &rest[k];
        check_same(&mut first, path, &img)?;
        let view = img.view().with_context(|| format!("{}", path.display()))?;
        merger
            .push(&view, *t)
            .with_context(|| format!("{}", path.display()))?;
        Ok(())
    })?;
    let image = merger.finish().context("merging the bracket")?;
    let response = merger
        .response()
        .cloned()
        .ok_or_else(|| anyhow!("no response"))?;

    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    // The response files on a second thread while the EXR is written: each write ends in
    // an fsync, and the waits overlap.
    let (exr, curve) = std::thread::scope(|scope| {
        let curve = scope.spawn(|| {
            write_response_csv(&response_csv, &response)?;
            write_response_plot(&response_png, &response)
        });
        let exr = imageio::write_hdr_exr(&args.out, &image);
        (exr, curve.join())
    });
    exr?;
    curve.map_err(|_| anyhow!("{}: writing the response panicked", response_csv.display()))??;
    Ok(HdrSummary {
        image,
        response,
        response_csv,
        response_png,
    })
}

/// All frames of a bracket must share size, channels and bit depth; the error names the file.
fn check_same(first: &mut Option<(u32, u32, u8, u8)>, path: &Path, img: &LdrImage) -> Result<()> {
    let this = (img.width, img.height, img.channels, img.bit_depth);
    match first {
        None => *first = Some(this),
        Some(f) if *f != this => bail!(
            "{}: {}x{}, {} channel(s), {}-bit; earlier images are {}x{}, {} channel(s), {}-bit",
            path.display(),
            this.0,
            this.1,
            this.2,
            this.3,
            f.0,
            f.1,
            f.2,
            f.3
        ),
        _ => {}
    }
    Ok(())
}

/// Threads decoding frames at once: as many as rayon's pool has (one per core unless
/// `RAYON_NUM_THREADS` says otherwise), at most one per frame.
fn decode_threads(frames: usize) -> usize {
    rayon::current_num_threads().clamp(1, frames.max(1))
}

/// Decodes the images on [`decode_threads`] threads, frame `i` on thread `i mod k`, and
/// hands each to `f` in bracket order. A thread hands over one decoded frame at a time
/// (a rendezvous channel) and decodes its next only once that one is taken, so at most `k`
/// decoded frames wait besides the one `f` holds. The first failing frame in bracket order
/// is the error (later frames may have been decoded; nothing of them is kept).
fn for_each_decoded(
    bracket: &[(PathBuf, f64)],
    mut f: impl FnMut(usize, LdrImage) -> Result<()>,
) -> Result<()> {
    let k = decode_threads(bracket.len());
    std::thread::scope(|scope| {
        let rxs: Vec<_> = (0..k)
            .map(|j| {
                let (tx, rx) = std::sync::mpsc::sync_channel(0);
                scope.spawn(move || {
                    for (path, _) in bracket.iter().skip(j).step_by(k) {
                        let r = imageio::read_png(path);
                        let stop = r.is_err();
                        if tx.send(r).is_err() || stop {
                            break;
                        }
                    }
                });
                rx
            })
            .collect();
        for i in 0..bracket.len() {
            // A thread only stops early after sending an error, which ends this loop first.
            let r = rxs[i % k]
                .recv()
                .map_err(|_| anyhow!("{}: decoder thread ended", bracket[i].0.display()))?;
            f(i, r?)?;
        }
        Ok(())
    })
}

/// Writes `code,g_r,g_g,g_b` for every code (the pipeline's writer, so `spherefit hdr`
/// and `spherefit replay` write the same file).
pub fn write_response_csv(path: &Path, r: &Response) -> Result<()> {
    Ok(spherefit_board::storage::write_response_csv(path, r)?)
}

/// Plot size in pixels.
const PLOT_W: usize = 640;
const PLOT_H: usize = 400;
const MARGIN: usize = 24;

/// Draws g(Z) for R, G, B into an RGB buffer (white background, grey grid lines one unit of
/// ln exposure apart and every eighth of the code range, black axes) and writes it as PNG.
pub fn write_response_plot(path: &Path, r: &Response) -> Result<()> {
    let t = [r.table(0), r.table(1), r.table(2)];
    let n = t[0].len();
    // y range over codes that carry weight (the ends are extrapolated and can run far).
    let (mut lo, mut hi) = (f32::INFINITY, f32::NEG_INFINITY);
    for ch in &t {
        for (z, &g) in ch.iter().enumerate() {
            if r.weight(z as u16) > 0.0 {
                lo = lo.min(g);
                hi = hi.max(g);
            }
        }
    }
    if !(lo.is_finite() && hi.is_finite()) || hi <= lo {
        lo = -1.0;
        hi = 1.0;
    }
    let mut buf = vec![255u8; PLOT_W * PLOT_H * 3];
    let (x0, x1) = (MARGIN as f32, (PLOT_W - MARGIN) as f32);
    let (y0, y1) = ((PLOT_H - MARGIN) as f32, MARGIN as f32);
    let px = |z: f32| x0 + (x1 - x0) * z / (n - 1).max(1) as f32;
    let py = |g: f32| y0 + (y1 - y0) * (g.clamp(lo, hi) - lo) / (hi - lo);
    let grey = [210, 210, 210];
    let mut v = lo.ceil();
    while v <= hi {
        line(&mut buf, (x0, py(v)), (x1, py(v)), grey);
        v += 1.0;
    }
    for k in 0..=8 {
        let x = px((n - 1) as f32 * k as f32 / 8.0);
        line(&mut buf, (x, y0), (x, y1), grey);
    }
    line(&mut buf, (x0, y0), (x1, y0), [0, 0, 0]);
    line(&mut buf, (x0, y0), (x0, y1), [0, 0, 0]);
    let colours = [[220, 0, 0], [0, 160, 0], [0, 0, 230]];
    let step = (n / 1024).max(1);
    for (ch, col) in t.iter().zip(colours) {
        let mut prev: Option<(f32, f32)> = None;
        for z in (0..n).step_by(step) {
            let p = (px(z as f32), py(ch[z]));
            if let Some(q) = prev {
                line(&mut buf, q, p, col);
            }
            prev = Some(p);
        }
    }
    let img = LdrImage {
        width: PLOT_W as u32,
        height: PLOT_H as u32,
        channels: 3,
        bit_depth: 8,
        data: buf.into_iter().map(u16::from).collect(),
    };
    imageio::write_png(path, &img)?;
    Ok(())
}

/// A 1-pixel line from `a` to `b` (pixel coordinates), clipped to the buffer.
fn line(buf: &mut [u8], a: (f32, f32), b: (f32, f32), col: [u8; 3]) {
    let steps = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
    for s in 0..=steps {
        let f = s as f32 / steps as f32;
        let x = (a.0 + (b.0 - a.0) * f).round();
        let y = (a.1 + (b.1 - a.1) * f).round();
        if x >= 0.0 && y >= 0.0 && (x as usize) < PLOT_W && (y as usize) < PLOT_H {
            let o = (y as usize * PLOT_W + x as usize) * 3;
            buf[o..o + 3].copy_from_slice(&col);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_file_errors_name_the_line() {
        let p = Path::new("t.txt");
        let ok = parse_times(p, "# c\na.png 1/4\n\nb c.png 2\n").unwrap();
        assert_eq!(ok, [("a.png".into(), 0.25), ("b c.png".into(), 2.0)]);
        let e = parse_times(p, "a.png 1\nb.png x\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.txt:2"), "{e}");
        let e = parse_times(p, "a.png 1\na.png 2\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.txt:2") && e.contains("line 1"), "{e}");
        let e = parse_times(p, "a.png -1\n").unwrap_err().to_string();
        assert!(e.contains("t.txt:1"), "{e}");
        let e = parse_times(p, "a.png 5e-324\n").unwrap_err().to_string();
        assert!(e.contains("t.txt:1"), "{e}");
        assert!(parse_times(p, "lonely\n").is_err());
    }

    #[test]
    fn rgb_parses() {
        assert_eq!(parse_rgb("0,0,255"), Ok([0, 0, 255]));
        assert!(parse_rgb("0,0").is_err());
        assert!(parse_rgb("0,0,70000").is_err());
    }
}
