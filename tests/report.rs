//! Issue 9, item 5: `spherefit report RESULT --truth DIR --html FILE.html`, the page a person
//! opens, made for a replayed synthetic result and opened in headless Chromium: every
//! picture loads, the page renders (a screenshot that is not blank), nothing is fetched
//! from elsewhere. And `fit-history.json`, which the page plots, means what it says.
//!
//! Chromium is Debian's `chromium` (`.ci/setup` installs it), run as the machine's notes
//! say: headless, no sandbox (root), no GPU, none of the background networking the closed
//! network refuses, a fresh profile.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::util::{self, read_json, Dir};

/// The screenshot is not blank: the standard deviation of its luminance (0–255) is at
/// least this. A blank white page is 0; this page measured 76.
const MIN_SCREENSHOT_STDDEV: f64 = 20.0;
/// And at least this share of its pixels is not the page's white background (measured 27%).
const MIN_INKED_SHARE: f64 = 0.10;
/// The last update's convergence (the relative RMSE after its last alternation) against
/// `residuals.json`'s overall relative RMSE of the written estimate: the same quantity,
/// the second over every sample with the weights as stored (f32), the first over the
/// fit's BRDF subset when it caps the points.
const TOL_CONVERGENCE_VS_RESIDUALS_REL: f64 = 0.05;
/// How long Chromium may take to load the page and draw it.
const CHROMIUM_TIMEOUT: Duration = Duration::from_secs(120);

fn chromium() -> PathBuf {
    for p in ["/usr/bin/chromium", "/usr/bin/chromium-browser"] {
        if Path::new(p).is_file() {
            return PathBuf::from(p);
        }
    }
    panic!(
        "no Chromium at /usr/bin/chromium: `bash .ci/setup` installs Debian's package `chromium`"
    );
}

/// Runs headless Chromium on `page` with `extra` flags; returns its stdout.
fn run_chromium(page: &Path, extra: &[String]) -> String {
    let profile = Dir::new();
    let mut cmd = Command::new(chromium());
    cmd.args([
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        "--virtual-time-budget=10000",
    ])
    .arg(format!("--user-data-dir={}", profile.path().display()))
    .args(extra)
    .arg(format!("file://{}", page.display()))
    .stdin(Stdio::null())
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let line = format!("{cmd:?}");
    let mut child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("could not start {line}: {e}"));
    let t0 = Instant::now();
    loop {
        match child.try_wait().unwrap() {
            Some(_) => break,
            None if t0.elapsed() > CHROMIUM_TIMEOUT => {
                let _ = child.kill();
                panic!("{line}: still running after {CHROMIUM_TIMEOUT:?}");
            }
            None => std::thread::sleep(Duration::from_millis(100)),
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{line}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The value of `name="..."` on the `<html>` element of a dumped DOM.
fn html_attr(dom: &str, name: &str) -> Option<String> {
    let start = dom.find("<html")?;
    let head = &dom[start..start + dom[start..].find('>')?];
    let at = head.find(&format!(" {name}=\""))? + name.len() + 3;
    Some(head[at..].split('"').next()?.to_string())
}

/// Mean and standard deviation of the luminance of an 8-bit RGB(A) PNG, and the share of
/// pixels that are not (near) white.
fn screenshot_stats(path: &Path) -> (u32, u32, f64, f64, f64) {
    let dec = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())),
    ));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0u8; r.output_buffer_size()];
    let info = r.next_frame(&mut buf).unwrap();
    assert_eq!(info.bit_depth, png::BitDepth::Eight, "{}", path.display());
    let ch = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        t => panic!("{}: colour type {t:?}", path.display()),
    };
    let lum: Vec<f64> = buf[..info.buffer_size()]
        .chunks_exact(ch)
        .map(|p| 0.2126 * p[0] as f64 + 0.7152 * p[1] as f64 + 0.0722 * p[2] as f64)
        .collect();
    let n = lum.len() as f64;
    let mean = lum.iter().sum::<f64>() / n;
    let var = lum.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / n;
    let inked = lum.iter().filter(|&&l| l < 245.0).count() as f64 / n;
    (info.width, info.height, mean, var.sqrt(), inked)
}

#[test]
fn report_page_opens_in_chromium_with_every_picture() {
    let fx = util::replayed("stripes", 7, 3);
    let dir = Dir::new();
    let html = dir.join("report.html");
    let t0 = Instant::now();
    let o = util::spherefit(["report"])
        .arg(&fx.result)
        .arg("--truth")
        .arg(fx.recording.join("truth"))
        .arg("--html")
        .arg(&html)
        .ok();
    let made_s = t0.elapsed().as_secs_f64();
    // The text comparison is still printed, and the page says what it made.
    assert!(o.stdout.contains("rho_d truth"), "{o}");
    let summary = o
        .stdout
        .lines()
        .find(|l| l.starts_with("report="))
        .unwrap_or_else(|| panic!("no report= line:\n{o}"));
    let files = dir.join("report_files");
    for name in [
        "source-light-00.png",
        "restored-light-06.png",
        "residual-light-03.png",
        "residual-scale.svg",
        "weights.png",
        "reference-1.png",
        "convergence.svg",
        "per-light.svg",
        "response.svg",
        "lights.svg",
        "fig3-teapot-a.png",
        "fig3-torus-b.png",
        "truth-weights.png",
        "weights-error.png",
    ] {
        assert!(
            files.join(name).is_file(),
            "no {name} in {}",
            files.display()
        );
    }

    let page = std::fs::read_to_string(&html).unwrap();
    // Self-contained: every link is relative, into report_files/ or within the page.
    for attr in ["src=\"", "href=\""] {
        for (i, _) in page.match_indices(attr) {
            let v = page[i + attr.len()..].split('"').next().unwrap();
            assert!(
                v.starts_with("report_files/") || v.starts_with('#'),
                "{attr}{v}\": not a link into report_files/"
            );
        }
    }
    let imgs = page.matches("<img ").count();
    for section in [
        "Fig. 2",
        "Every light",
        "The fit",
        "The lights around the sphere",
        "Fig. 3",
        "Against the truth",
    ] {
        assert!(page.contains(section), "no section {section:?}");
    }

    // Every picture loads: the page's script lists those with naturalWidth 0 on its root.
    let dom = run_chromium(&html, &["--dump-dom".into()]);
    let loaded = html_attr(&dom, "data-images").unwrap_or_else(|| {
        panic!(
            "the page's load handler did not run: no data-images in\n{}",
            &dom[..dom.len().min(400)]
        )
    });
    let broken = html_attr(&dom, "data-broken-images").unwrap();
    assert_eq!(loaded, imgs.to_string(), "pictures the browser saw");
    assert_eq!(broken, "", "pictures that did not load");

    // The page renders: a screenshot that is not blank.
    let shot = dir.join("screenshot.png");
    run_chromium(
        &html,
        &[
            "--window-size=1280,2400".into(),
            format!("--screenshot={}", shot.display()),
        ],
    );
    let (w, h, mean, stddev, inked) = screenshot_stats(&shot);
    println!(
        "report: {summary} in {made_s:.1} s; Chromium loaded {loaded} of {imgs} <img>, none broken; screenshot {w}x{h}, luminance mean {mean:.1} stddev {stddev:.1}, {:.1}% of pixels not white",
        100.0 * inked
    );
    assert!(
        stddev >= MIN_SCREENSHOT_STDDEV,
        "screenshot luminance stddev {stddev:.1}"
    );
    assert!(
        inked >= MIN_INKED_SHARE,
        "screenshot {:.1}% not white",
        100.0 * inked
    );
}

#[test]
fn fit_history_has_every_position_and_true_held_out_errors() {
    let fx = util::replayed("stripes", 7, 3);
    let h = read_json(&fx.result.join("fit-history.json"));
    let updates = h["updates"].as_array().expect("updates");
    assert_eq!(updates.len(), 7, "one entry per position");
    let mut first_fit = None;
    for (k, u) in updates.iter().enumerate() {
        assert_eq!(
            u["light"].as_u64(),
            Some(k as u64),
            "in capture order, 0-based"
        );
        if u["kind"] == "deferred" {
            assert!(u["convergence"].as_array().unwrap().is_empty());
            continue;
        }
        assert_eq!(
            u["lights"].as_u64(),
            Some(k as u64 + 1),
            "light {k}: lights fitted"
        );
        let conv: Vec<f64> = u["convergence"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(
            conv.len() as u64,
            u["iterations"].as_u64().unwrap() + 1,
            "light {k}: the start and one value per alternation"
        );
        let after = *conv.last().unwrap();
        match first_fit {
            None => {
                first_fit = Some(k);
                assert!(
                    u["held_out_relative_rmse"].is_null(),
                    "nothing to predict light {k} with"
                );
            }
            Some(_) => {
                let held = u["held_out_relative_rmse"]
                    .as_f64()
                    .unwrap_or_else(|| panic!("light {k}: no held-out error"));
                // Held out means before the light was fitted: worse than the fit that then
                // took it in (a held-out figure computed after the update would not be).
                assert!(
                    held > after,
                    "light {k}: held-out {held} is not above the in-sample {after} after the update"
                );
                println!(
                    "light {k}: held out {:.3}%, after the update {:.3}%",
                    100.0 * held,
                    100.0 * after
                );
            }
        }
    }
    let last: Vec<f64> = updates[6]["convergence"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let overall = read_json(&fx.result.join("residuals.json"))["overall"]["relative_rmse"]
        .as_f64()
        .unwrap();
    let got = *last.last().unwrap();
    println!("last update's convergence {got:.5}, residuals.json overall {overall:.5}");
    assert!(
        util::rel_err(got, overall) <= TOL_CONVERGENCE_VS_RESIDUALS_REL,
        "last convergence {got} vs residuals.json {overall}"
    );
}

#[test]
fn report_bad_arguments_are_one_clear_error() {
    let fx = util::replayed("stripes", 7, 3);
    let dir = Dir::new();
    let o = util::spherefit(["report"]).arg(&fx.result).fails();
    assert!(o.stderr.contains("nothing to report"), "{o}");
    let o = util::spherefit(["report"])
        .arg(&fx.result)
        .arg("--html")
        .arg(dir.join("page.txt"))
        .fails();
    assert!(o.stderr.contains("must name an .html file"), "{o}");
    let o = util::spherefit(["report"])
        .arg(&fx.result)
        .arg("--html")
        .arg(dir.path())
        .fails();
    assert!(o.stderr.contains("is a directory"), "{o}");
    let o = util::spherefit(["report"])
        .arg(dir.join("no-such-result"))
        .arg("--html")
        .arg(dir.join("r.html"))
        .fails();
    assert!(o.stderr.contains("no-such-result"), "{o}");
}
