//! `spherefit hdr`: merges a bracket of 8/16-bit PNGs on disk into one HDR EXR (f32 R, G, B
//! plus a `valid` channel) and writes the camera response next to it (CSV and a PNG plot).
//!
//! Flow: the times file is parsed and every image is matched to its time first (errors name
//! `file:line`, or the image without a time), so nothing is decoded for a bad job. Then,
//! unless `--linear`, pass 1 feeds each decoded frame to a [`ResponseSampler`] and solves
//! Debevec–Malik; pass 2 folds each frame into an [`HdrAccumulator`]. Frames decoded in pass
//! 1 are kept for pass 2 only while they fit in [`FRAME_CACHE_BYTES`]; beyond that they are
//! decoded again, so memory stays bounded for any bracket. Decoding runs on a second thread,
//! one frame ahead of the merge.
//!
//! Units: exposure times in seconds; the EXR holds relative radiance (Debevec's `g(mid) = 0`
//! scale for a recovered response, full-scale code per second for `--linear`).
//!
//! Also here: [`read_rgbe`], a small Radiance `.hdr` (RGBE) reader, for comparing with
//! reference merges such as Debevec's own `memorial.hdr`.

use anyhow::{anyhow, bail, Context, Result};
use spherefit::hdr::HdrAccumulator;
use spherefit::response::{Response, ResponseSampler};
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
pub struct HdrArgs {
    /// Exposure times: one line per image, `<file name> <seconds>` (seconds as a decimal or
    /// a fraction such as 1/250); blank lines and lines starting with `#` are skipped.
    /// Images are matched by file name, without their directory.
    #[arg(long, value_name = "TIMES.txt")]
    pub times: PathBuf,
    /// Output EXR (channels R, G, B: relative radiance, 0 where invalid; `valid`: 1 or 0).
    /// The response is written next to it as `<stem>.response.csv` (code,g_r,g_g,g_b, with g
    /// the natural log of relative exposure) and `<stem>.response.png` (a plot of g against
    /// the code: R, G, B curves, grid lines one unit of ln exposure apart).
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
    /// The bracket: 8- or 16-bit PNGs of one static scene, all the same size, any order.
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
                "{}: exposure time `{secs}` is not a positive number of seconds",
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

/// A decimal or `a/b`, finite and > 0.
fn parse_seconds(s: &str) -> Option<f64> {
    let v = match s.split_once('/') {
        Some((a, b)) => a.parse::<f64>().ok()? / b.parse::<f64>().ok()?,
        None => s.parse::<f64>().ok()?,
    };
    (v.is_finite() && v > 0.0).then_some(v)
}

/// Runs `spherefit hdr` and prints a one-line summary.
pub fn run(args: &HdrArgs) -> Result<()> {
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
pub fn merge(args: &HdrArgs) -> Result<HdrSummary> {
    let text = std::fs::read_to_string(&args.times)
        .with_context(|| format!("reading {}", args.times.display()))?;
    let times: HashMap<String, f64> = parse_times(&args.times, &text)?.into_iter().collect();
    let mut bracket: Vec<(PathBuf, f64)> = Vec::with_capacity(args.images.len());
    for img in &args.images {
        let name = img
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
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

    let mut cache: Vec<Option<LdrImage>> = Vec::with_capacity(bracket.len());
    let response = if args.linear {
        None
    } else {
        if bracket.len() < 2 {
            bail!("response recovery needs at least 2 exposures (or pass --linear)");
        }
        let mut sampler: Option<ResponseSampler> = None;
        let mut first: Option<(u32, u32, u8, u8)> = None;
        let mut cached_bytes = 0usize;
        for_each_decoded(&bracket, |i, img| {
            let (path, t) = &bracket[i];
            check_same(&mut first, path, &img)?;
            if img.bit_depth > spherefit::response::MAX_TABLE_BITS {
                bail!(
                    "{}: {}-bit input: the response is only recovered for 8-bit images; pass --linear for linear data",
                    path.display(),
                    img.bit_depth
                );
            }
            let s = sampler.get_or_insert_with(|| {
                let mut s = ResponseSampler::new(img.width, img.height, args.samples);
                s.set_invalid_colour(args.invalid_color);
                s
            });
            let view = img.view().with_context(|| format!("{}", path.display()))?;
            s.add(&view, *t)
                .with_context(|| format!("{}", path.display()))?;
            let bytes = img.data.len() * 2;
            if cached_bytes + bytes <= FRAME_CACHE_BYTES {
                cached_bytes += bytes;
                cache.push(Some(img));
            } else {
                cache.push(None);
            }
            Ok(())
        })?;
        let sampler = sampler.ok_or_else(|| anyhow!("no images"))?;
        Some(
            sampler
                .solve(args.lambda)
                .context("recovering the camera response")?,
        )
    };

    let mut acc: Option<HdrAccumulator> = None;
    let mut first: Option<(u32, u32, u8, u8)> = None;
    let mut used: Option<Response> = response.clone();
    let mut fold = |i: usize, img: &LdrImage| -> Result<()> {
        let (path, t) = &bracket[i];
        check_same(&mut first, path, img)?;
        let resp = used.get_or_insert_with(|| Response::linear(img.bit_depth));
        let a = acc.get_or_insert_with(|| {
            let mut a = HdrAccumulator::new(img.width, img.height);
            a.set_invalid_colour(args.invalid_color);
            a
        });
        let view = img.view().with_context(|| format!("{}", path.display()))?;
        a.push(&view, *t, resp)
            .with_context(|| format!("{}", path.display()))
    };
    {
        let cached: Vec<bool> = (0..bracket.len())
            .map(|i| cache.get(i).is_some_and(|c| c.is_some()))
            .collect();
        for (i, img) in cache.iter().enumerate() {
            if let Some(img) = img {
                fold(i, img)?;
            }
        }
        let rest: Vec<(PathBuf, f64)> = bracket
            .iter()
            .zip(&cached)
            .filter(|(_, c)| !**c)
            .map(|(b, _)| b.clone())
            .collect();
        let index: Vec<usize> = (0..bracket.len()).filter(|&i| !cached[i]).collect();
        for_each_decoded(&rest, |k, img| fold(index[k], &img))?;
    }
    drop(cache);
    let acc = acc.ok_or_else(|| anyhow!("no images"))?;
    let response = used.ok_or_else(|| anyhow!("no images"))?;
    let image = acc.finish();

    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    imageio::write_hdr_exr(&args.out, &image)?;
    let stem = args.out.with_extension("");
    let response_csv = PathBuf::from(format!("{}.response.csv", stem.display()));
    let response_png = PathBuf::from(format!("{}.response.png", stem.display()));
    write_response_csv(&response_csv, &response)?;
    write_response_plot(&response_png, &response)?;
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

/// Decodes the images on a second thread, one ahead, and hands each to `f` in order.
fn for_each_decoded(
    bracket: &[(PathBuf, f64)],
    mut f: impl FnMut(usize, LdrImage) -> Result<()>,
) -> Result<()> {
    std::thread::scope(|scope| {
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        scope.spawn(move || {
            for (path, _) in bracket {
                let r = imageio::read_png(path);
                let stop = r.is_err();
                if tx.send(r).is_err() || stop {
                    break;
                }
            }
        });
        for (i, r) in rx.iter().enumerate() {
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

/// Reads a CSV written by [`write_response_csv`]: per code, (g_r, g_g, g_b).
pub fn read_response_csv(path: &Path) -> Result<Vec<[f32; 3]>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let parse = |k: usize| -> Result<f32> {
            f.get(k).and_then(|v| v.parse().ok()).ok_or_else(|| {
                anyhow!(
                    "{}:{}: field {} is not a number",
                    path.display(),
                    i + 1,
                    k + 1
                )
            })
        };
        out.push([parse(1)?, parse(2)?, parse(3)?]);
    }
    Ok(out)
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

/// Reads a Radiance RGBE `.hdr` (`-Y H +X W` orientation; flat or new-style run-length
/// scanlines). Returns (width, height, RGB per pixel, row-major, top row first).
pub fn read_rgbe(path: &Path) -> Result<(u32, u32, Vec<[f32; 3]>)> {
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
        assert!(parse_times(p, "lonely\n").is_err());
    }

    #[test]
    fn rgb_parses() {
        assert_eq!(parse_rgb("0,0,255"), Ok([0, 0, 255]));
        assert!(parse_rgb("0,0").is_err());
        assert!(parse_rgb("0,0,70000").is_err());
    }
}
