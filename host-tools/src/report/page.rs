//! The HTML report of a result (`spherefit report RESULT --html FILE.html`): one page that
//! a person opens in a browser from the file system, with its pictures (PNG) and charts
//! (SVG, drawn by `plotters`) in `FILE_files/` beside it, linked relatively; no script or
//! style from elsewhere, nothing from the network (`docs/report.md`).
//!
//! What it reads from the result (`docs/recording.md`, "Outputs"): `material.json`,
//! `weights.exr`, `lights.json`, `scene.json` (all required, as for `spherefit render`),
//! `hdr/light-NN.exr` (the sources; without them, no sources or residuals),
//! `restored/light-NN.exr` (else rendered the same way, `crate::shade::captured_sphere`),
//! `reference-spheres/material-M.png`, `residuals.json`, `fit-history.json`,
//! `response.csv` and `fig3/{teapot,torus}-{a,b}.png` where present (else Fig. 3 is
//! rendered here at half the capture's size). With a truth directory, also its
//! `material.json`, `weights.exr` and `lights.json`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use plotters::prelude::ViridisRGB;
use serde_json::Value;
use spherefit::fit::LightSource;
use spherefit_board::storage::light_dir;

use super::images::{self, Crop, Plane, Rgb8};
use super::plots::{self, LightErrors, LightMark};
use crate::result::CaptureResult;
use crate::shade;
use crate::texture::WeightMap;

/// What [`write()`] made.
#[derive(Debug, Clone)]
pub struct Written {
    /// The page.
    pub html: PathBuf,
    /// The directory of its pictures and charts.
    pub files: PathBuf,
    /// Pictures (PNG) written.
    pub pictures: usize,
    /// Charts (SVG) written.
    pub charts: usize,
    /// Where Fig. 3 came from.
    pub fig3: Fig3,
    /// The text comparison with the truth, when a truth was given.
    pub comparison: Option<super::Comparison>,
}

/// Where the page's Fig. 3 came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fig3 {
    /// The result's own `fig3/` (what `spherefit demo` writes).
    FromResult,
    /// Rendered by the report, at half the capture's size.
    Rendered,
    /// Not shown: the result's lights are distant (a photometric set).
    NotRendered,
}

impl std::fmt::Display for Fig3 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Fig3::FromResult => "from-result",
            Fig3::Rendered => "rendered",
            Fig3::NotRendered => "not-rendered",
        })
    }
}

/// The side margin of the sphere crops, a fraction of the sphere's image diameter.
const CROP_MARGIN: f64 = 0.06;

/// The residual colour scale's limit: this quantile of |pred − obs| over every light.
const RESIDUAL_QUANTILE: f64 = 0.99;

/// Writes the report of `result` (compared with `truth` if given) as `html` and its
/// pictures in `html`'s `{stem}_files/` directory.
pub fn write(result: &Path, truth: Option<&Path>, html: &Path) -> anyhow::Result<Written> {
    let ext = html.extension().and_then(|e| e.to_str()).unwrap_or("");
    if html.is_dir() {
        bail!(
            "{}: is a directory; --html names the page to write",
            html.display()
        );
    }
    if !ext.eq_ignore_ascii_case("html") && !ext.eq_ignore_ascii_case("htm") {
        bail!("{}: --html must name an .html file", html.display());
    }
    let stem = html
        .file_stem()
        .and_then(|s| s.to_str())
        .with_context(|| format!("{}: not a UTF-8 file name", html.display()))?;
    let files_name = format!("{stem}_files");
    let files = html.with_file_name(&files_name);
    if files.exists() && !files.is_dir() {
        bail!(
            "{}: exists and is not a directory (the page's pictures go there)",
            files.display()
        );
    }
    // Everything read and checked before anything is written.
    let r = CaptureResult::open(result)?;
    let inputs = Inputs::read(&r)?;
    let comparison = match truth {
        Some(t) => Some(super::compare(t, result)?),
        None => None,
    };
    std::fs::create_dir_all(&files)
        .with_context(|| format!("{}: cannot create", files.display()))?;
    let mut page = Page {
        files: files.clone(),
        href: percent_encode(&files_name),
        pictures: 0,
        charts: 0,
    };
    let mut body = String::new();

    summary(&mut body, &r, &inputs, result, truth.is_some(), &mut page)?;
    let views = light_views(&r, &mut page)?;
    fig2(&mut body, &r, &inputs, &views, &page)?;
    per_light_section(&mut body, &inputs, &views);
    fit_section(&mut body, &r, &inputs, &mut page)?;
    lights_section(&mut body, &r, &inputs, truth, &mut page)?;
    let fig3 = fig3(&mut body, &r, &mut page)?;
    if let (Some(t), Some(cmp)) = (truth, &comparison) {
        truth_section(
            &mut body,
            &r,
            t,
            cmp,
            &views.crop,
            &views.weights,
            &mut page,
        )?;
    }

    let title = format!("spherefit report: {}", result.display());
    let doc = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<p id=\"broken\" hidden></p>\n{body}<footer>Made by <code>spherefit report</code>; pictures and charts in <code>{}/</code> beside this page.</footer>\n<script>{SCRIPT}</script>\n</body>\n</html>\n",
        esc(&title),
        esc(&files_name),
    );
    // (Its directory exists: FILE_files/ was made in it.)
    std::fs::write(html, doc).with_context(|| format!("{}: cannot write", html.display()))?;
    Ok(Written {
        html: html.to_path_buf(),
        files,
        pictures: page.pictures,
        charts: page.charts,
        fig3,
        comparison,
    })
}

/// Where the page's files go and how the page links them.
struct Page {
    files: PathBuf,
    href: String,
    pictures: usize,
    charts: usize,
}

/// A picture written beside the page.
#[derive(Debug, Clone, PartialEq)]
struct Pic {
    /// Its relative URL.
    src: String,
    width: u32,
    height: u32,
    alt: String,
}

impl Pic {
    /// Its `<img>`, `width` CSS pixels wide.
    fn tag(&self, width: u32) -> String {
        let height = (self.height as f64 * width as f64 / self.width.max(1) as f64).round();
        format!(
            "<img src=\"{}\" width=\"{width}\" height=\"{height}\" alt=\"{}\">",
            self.src,
            esc(&self.alt)
        )
    }
}

impl Page {
    fn pic(&self, name: &str, width: u32, height: u32, alt: &str) -> Pic {
        Pic {
            src: format!("{}/{}", self.href, percent_encode(name)),
            width,
            height,
            alt: alt.to_string(),
        }
    }

    /// Writes a picture.
    fn picture(&mut self, name: &str, img: &Rgb8, alt: &str) -> anyhow::Result<Pic> {
        img.write_png(&self.files.join(name))?;
        self.pictures += 1;
        Ok(self.pic(name, img.width, img.height, alt))
    }

    /// Copies a PNG from the result.
    fn copy(&mut self, from: &Path, name: &str, alt: &str) -> anyhow::Result<Pic> {
        let png = spherefit_board::storage::imageio::read_png(from)?;
        std::fs::copy(from, self.files.join(name))
            .with_context(|| format!("{}: cannot copy", from.display()))?;
        self.pictures += 1;
        Ok(self.pic(name, png.width, png.height, alt))
    }

    /// Writes a chart; returns its `<img>` at its own size.
    fn chart(&mut self, name: &str, svg: &str, alt: &str) -> anyhow::Result<String> {
        let path = self.files.join(name);
        std::fs::write(&path, svg).with_context(|| format!("{}: cannot write", path.display()))?;
        self.charts += 1;
        let (w, h) = svg_size(svg).unwrap_or((600, 400));
        Ok(format!(
            "<img class=\"chart\" src=\"{}/{}\" width=\"{w}\" height=\"{h}\" alt=\"{}\">",
            self.href,
            percent_encode(name),
            esc(alt)
        ))
    }
}

/// `width` and `height` of an SVG document's root element.
fn svg_size(svg: &str) -> Option<(u32, u32)> {
    let head = &svg[..svg.find('>')?];
    let attr = |name: &str| -> Option<u32> {
        let at = head.find(&format!(" {name}=\""))? + name.len() + 3;
        head[at..].split('"').next()?.parse().ok()
    };
    Some((attr("width")?, attr("height")?))
}

/// Everything besides [`CaptureResult`] the page reads from the result.
struct Inputs {
    /// `material.json`.
    material: Value,
    /// `lights.json`'s `lights`.
    lights: Vec<Value>,
    /// `scene.json`.
    scene: Value,
    /// `residuals.json`, if present.
    residuals: Option<Value>,
    /// `fit-history.json`'s updates, if present.
    history: Option<Vec<HistoryEntry>>,
    /// `response.csv`, if present: code, g per channel.
    response: Option<Vec<(f64, [f64; 3])>>,
}

/// One entry of `fit-history.json`.
#[derive(Debug, Clone, PartialEq)]
struct HistoryEntry {
    light: usize,
    kind: String,
    lights: usize,
    held_out: Option<f64>,
    iterations: u64,
    convergence: Vec<f64>,
}

fn read_json(path: &Path) -> anyhow::Result<Value> {
    let text = crate::input::read_text(path)?;
    serde_json::from_str(&text).with_context(|| path.display().to_string())
}

fn optional_json(path: &Path) -> anyhow::Result<Option<Value>> {
    if path.is_file() {
        read_json(path).map(Some)
    } else {
        Ok(None)
    }
}

/// A number or null; anything else is an error naming the file and field.
fn opt_num(v: &Value, path: &Path, field: &str) -> anyhow::Result<Option<f64>> {
    match v {
        Value::Null => Ok(None),
        Value::Number(n) => Ok(n.as_f64()),
        _ => bail!("{}: {field}: not a number", path.display()),
    }
}

impl Inputs {
    fn read(r: &CaptureResult) -> anyhow::Result<Inputs> {
        let dir = &r.dir;
        let material = read_json(&dir.join("material.json"))?;
        let lights = read_json(&dir.join("lights.json"))?["lights"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        let scene = read_json(&dir.join("scene.json"))?;
        let residuals = optional_json(&dir.join("residuals.json"))?;
        let hpath = dir.join("fit-history.json");
        let history = match optional_json(&hpath)? {
            None => None,
            Some(v) => {
                let list = v["updates"]
                    .as_array()
                    .with_context(|| format!("{}: updates: missing", hpath.display()))?;
                let mut out = Vec::new();
                for (i, u) in list.iter().enumerate() {
                    let f = |name: &str| format!("updates[{i}].{name}");
                    let int = |name: &str| {
                        u[name].as_u64().with_context(|| {
                            format!("{}: {}: not a count", hpath.display(), f(name))
                        })
                    };
                    let convergence = u["convergence"]
                        .as_array()
                        .with_context(|| {
                            format!("{}: {}: not a list", hpath.display(), f("convergence"))
                        })?
                        .iter()
                        .enumerate()
                        .map(|(j, x)| {
                            x.as_f64().with_context(|| {
                                format!(
                                    "{}: {}[{j}]: not a number",
                                    hpath.display(),
                                    f("convergence")
                                )
                            })
                        })
                        .collect::<anyhow::Result<Vec<f64>>>()?;
                    out.push(HistoryEntry {
                        light: int("light")? as usize,
                        kind: u["kind"].as_str().unwrap_or("?").to_string(),
                        lights: int("lights")? as usize,
                        held_out: opt_num(
                            &u["held_out_relative_rmse"],
                            &hpath,
                            &f("held_out_relative_rmse"),
                        )?,
                        iterations: int("iterations")?,
                        convergence,
                    });
                }
                Some(out)
            }
        };
        let cpath = dir.join("response.csv");
        let response = if cpath.is_file() {
            Some(read_response(&cpath)?)
        } else {
            None
        };
        Ok(Inputs {
            material,
            lights,
            scene,
            residuals,
            history,
            response,
        })
    }

    /// `residuals.json`'s entry for light `k`.
    fn residual(&self, k: usize) -> Option<&Value> {
        self.residuals.as_ref()?["per_light"]
            .as_array()?
            .iter()
            .find(|l| l["light"].as_u64() == Some(k as u64))
    }

    /// The final fit's relative RMSE on light `k`.
    fn fitted(&self, k: usize) -> Option<f64> {
        self.residual(k)?["relative_rmse"].as_f64()
    }

    /// The last fit-history entry of light `k` (the update it made).
    fn update(&self, k: usize) -> Option<&HistoryEntry> {
        self.history.as_ref()?.iter().rev().find(|u| u.light == k)
    }
}

/// `code,g_r,g_g,g_b` lines.
fn read_response(path: &Path) -> anyhow::Result<Vec<(f64, [f64; 3])>> {
    let text = crate::input::read_text(path)?;
    let mut rows = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        if line.trim().is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .with_context(|| format!("{}: line {}: not numbers", path.display(), n + 1))?;
        if v.len() != 4 {
            bail!("{}: line {}: needs code,g_r,g_g,g_b", path.display(), n + 1);
        }
        rows.push((v[0], [v[1], v[2], v[3]]));
    }
    Ok(rows)
}

/// The sources, restored spheres and residuals of every light, cropped to the sphere.
struct LightViews {
    crop: Crop,
    /// Per light: its source, restored and residual pictures.
    cards: Vec<[Option<Pic>; 3]>,
    /// The weight map, cropped as the others.
    weights: Pic,
    /// The residual scale's limit and its colour bar.
    residual_limit: Option<f64>,
    colour_bar: Option<String>,
    /// The exposure of every source and restored picture.
    exposure: f64,
    /// Whether the result had its sources (`hdr/`).
    sources: bool,
}

const THUMB: u32 = 136;

fn light_views(r: &CaptureResult, page: &mut Page) -> anyhow::Result<LightViews> {
    let g = &r.geometry;
    let crop = Crop::about_sphere(g, CROP_MARGIN);
    let size = (g.width, g.height);
    let n = r.lights.len();
    let mut sources = Vec::with_capacity(n);
    let mut restored = Vec::with_capacity(n);
    for (k, light) in r.lights.iter().enumerate() {
        let name = format!("{}.exr", light_dir(k));
        let hdr = r.dir.join("hdr").join(&name);
        sources.push(if hdr.is_file() {
            Some(Plane::read(&hdr, size, crop)?)
        } else {
            None
        });
        let rest = r.dir.join("restored").join(&name);
        restored.push(if rest.is_file() {
            Plane::read(&rest, size, crop)?
        } else {
            rendered_plane(r, light, crop)
        });
    }
    let have_sources = sources.iter().any(Option::is_some);
    let on_sphere = images::sphere_mask(g, crop);
    let exposure = if have_sources {
        images::exposure(sources.iter().flatten())
    } else {
        images::exposure(&restored)
    };
    let residuals: Vec<Option<Vec<Option<f64>>>> = sources
        .iter()
        .zip(&restored)
        .map(|(s, p)| s.as_ref().map(|s| images::residual(s, p)))
        .collect();
    let all: Vec<f64> = residuals
        .iter()
        .flatten()
        .flat_map(|v| v.iter().flatten().map(|x| x.abs()))
        .collect();
    let residual_limit = images::quantile(all, RESIDUAL_QUANTILE).map(|l| l.max(1e-12));
    let map = images::diverging();
    let mut cards = Vec::with_capacity(n);
    for k in 0..n {
        let nn = light_dir(k);
        let src = match &sources[k] {
            Some(s) => Some(page.picture(
                &format!("source-{nn}.png"),
                &images::tone_map(s, exposure, Some(&on_sphere)),
                &format!("source image, light {k}"),
            )?),
            None => None,
        };
        let rest = page.picture(
            &format!("restored-{nn}.png"),
            &images::tone_map(&restored[k], exposure, None),
            &format!("restored sphere, light {k}"),
        )?;
        let res = match (&residuals[k], residual_limit) {
            (Some(v), Some(l)) => Some(page.picture(
                &format!("residual-{nn}.png"),
                &images::colour_mapped(crop.width, crop.height, v, &map, -l, l),
                &format!("residual, light {k}"),
            )?),
            _ => None,
        };
        cards.push([src, Some(rest), res]);
    }
    let colour_bar = match residual_limit {
        Some(l) => Some(page.chart(
            "residual-scale.svg",
            &plots::colour_bar(
                &map,
                -l,
                l,
                "restored − source, mean of R, G, B (radiance units)",
            )?,
            "residual colour scale",
        )?),
        None => None,
    };
    let slots: Vec<usize> = (0..r.materials.len()).collect();
    let weights = page.picture(
        "weights.png",
        &images::weight_colours(&r.weights, crop, &slots),
        "weight map",
    )?;
    Ok(LightViews {
        crop,
        cards,
        weights,
        residual_limit,
        colour_bar,
        exposure,
        sources: have_sources,
    })
}

/// The restored sphere under `light` rendered as `restored/` is made (for a result written
/// before `restored/*.exr` existed).
fn rendered_plane(r: &CaptureResult, light: &LightSource, crop: Crop) -> Plane {
    let img = shade::captured_sphere(r, std::slice::from_ref(light));
    let w = img.width as usize;
    let mut plane = Plane {
        width: crop.width,
        height: crop.height,
        rgb: Vec::new(),
        valid: Vec::new(),
    };
    for y in crop.y0..crop.y0 + crop.height {
        for x in crop.x0..crop.x0 + crop.width {
            let i = y as usize * w + x as usize;
            plane.rgb.push(img.rgb[i]);
            plane
                .valid
                .push(img.coverage[i] > 0.0 && img.unobserved[i] == 0.0);
        }
    }
    plane
}

fn esc(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&#39;"),
            c => o.push(c),
        }
    }
    o
}

/// A file name as a relative URL path segment.
fn percent_encode(s: &str) -> String {
    let mut o = String::new();
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
            o.push(b as char);
        } else {
            let _ = write!(o, "%{b:02X}");
        }
    }
    o
}

fn pct(v: Option<f64>) -> String {
    match v {
        Some(v) if v.is_finite() => format!("{:.2}%", 100.0 * v),
        _ => "–".into(),
    }
}

fn triple(v: [f64; 3]) -> String {
    format!("{:.4}, {:.4}, {:.4}", v[0], v[1], v[2])
}

/// The `k`-th light's colour dot.
fn dot(k: usize) -> String {
    format!(
        "<span class=\"dot\" style=\"background:{}\"></span>",
        plots::hex(plots::light_colour(k))
    )
}

fn summary(
    body: &mut String,
    r: &CaptureResult,
    inputs: &Inputs,
    dir: &Path,
    truth: bool,
    page: &mut Page,
) -> anyhow::Result<()> {
    let g = &r.geometry;
    let units = inputs.scene["units"].as_str().unwrap_or("?");
    let overall = inputs
        .residuals
        .as_ref()
        .and_then(|v| v["overall"]["relative_rmse"].as_f64());
    let _ = write!(
        body,
        "<header><h1>spherefit report</h1><p class=\"path\">{}</p>\n<p>{} model, <b>{}</b> materials from <b>{}</b> lights; camera {} {}×{} px, target radius {:.1} {units}. Objective (1) Q = {:.4e} after {} alternations of the last update; relative RMSE of the final fit over every light <b>{}</b>.</p>\n<nav><a href=\"#materials\">Materials</a><a href=\"#fig2\">Fig. 2</a><a href=\"#lights\">Every light</a><a href=\"#fit\">The fit</a><a href=\"#layout\">Lights in 3D</a><a href=\"#fig3\">Fig. 3</a>{}</nav></header>\n",
        esc(&dir.display().to_string()),
        esc(&r.model),
        r.materials.len(),
        r.lights.len(),
        match g.camera {
            spherefit::geometry::Camera::Orthographic => "orthographic",
            spherefit::geometry::Camera::Pinhole(_) => "pinhole",
        },
        g.width,
        g.height,
        g.sphere.radius,
        inputs.material["objective"].as_f64().unwrap_or(f64::NAN),
        inputs.material["iterations"].as_u64().unwrap_or(0),
        pct(overall),
        if truth { "<a href=\"#truth\">Against the truth</a>" } else { "" },
    );
    body.push_str("<section id=\"materials\"><h2>Materials</h2>\n<table class=\"num\"><tr><th>material</th><th>reference sphere</th><th>weight map colour</th><th>ρ<sub>d</sub> (R, G, B)</th><th>ρ<sub>s</sub> (R, G, B)</th><th>β</th></tr>\n");
    for (m, w) in r.materials.iter().enumerate() {
        let refpng = r
            .dir
            .join("reference-spheres")
            .join(format!("material-{m}.png"));
        let img = if refpng.is_file() {
            page.copy(
                &refpng,
                &format!("reference-{m}.png"),
                &format!("material {m}"),
            )?
            .tag(72)
        } else {
            "–".into()
        };
        let chip = match m {
            0 => "<span class=\"chip\" style=\"background:#f00\"></span> R",
            1 => "<span class=\"chip\" style=\"background:#0f0\"></span> G",
            _ => "not shown",
        };
        let _ = writeln!(
            body,
            "<tr><td>{m}</td><td>{img}</td><td>{chip}</td><td>{}</td><td>{}</td><td>{:.4}</td></tr>",
            triple(w.rho_d),
            triple(w.rho_s),
            w.beta
        );
    }
    body.push_str("</table></section>\n");
    Ok(())
}

/// The light shown in Fig. 2: the one with the most fitted samples (`residuals.json`), or 0.
fn fig2_light(inputs: &Inputs, n: usize) -> usize {
    (0..n)
        .max_by_key(|&k| {
            inputs
                .residual(k)
                .and_then(|v| v["samples"].as_u64())
                .unwrap_or(0)
        })
        .unwrap_or(0)
}

fn fig2(
    body: &mut String,
    r: &CaptureResult,
    inputs: &Inputs,
    views: &LightViews,
    page: &Page,
) -> anyhow::Result<()> {
    let k = fig2_light(inputs, r.lights.len());
    let big = 240;
    let [src, rest, _] = &views.cards[k];
    let mut refs = String::new();
    for m in 0..r.materials.len() {
        let name = format!("reference-{m}.png");
        if page.files.join(&name).is_file() {
            let p = page.pic(&name, 256, 256, &format!("material {m}"));
            refs.push_str(&p.tag(116));
        }
    }
    let _ = write!(
        body,
        "<section id=\"fig2\"><h2>Fig. 2</h2>\n<div class=\"fig2\">\n<figure>{}<figcaption>(a) source image, light {k}</figcaption></figure>\n<figure><div class=\"refs\">{refs}</div><figcaption>(b) reference spheres, one per material</figcaption></figure>\n<figure>{}<figcaption>(c) weight map: R, G = weights of materials 0, 1; B = 1 − R − G</figcaption></figure>\n<figure>{}<figcaption>(d) restored sphere, light {k}</figcaption></figure>\n</div>\n<p class=\"note\">As the paper's Fig. 2 (section 4), for the light with the most fitted samples. Sources and restored spheres share one exposure (the sources' 99.5th percentile maps to white, then gamma 1/2.2){}.</p></section>\n",
        src.as_ref()
            .map_or("<p class=\"missing\">no hdr/ in this result</p>".into(), |p| p.tag(big)),
        views.weights.tag(big),
        rest.as_ref().map_or(String::new(), |p| p.tag(big)),
        if views.sources { "; grey on a source: no valid HDR sample (clipped or too dark in every exposure)" } else { "" },
    );
    Ok(())
}

fn per_light_section(body: &mut String, inputs: &Inputs, views: &LightViews) {
    body.push_str("<section id=\"lights\"><h2>Every light: source | restored | residual</h2>\n");
    match (&views.colour_bar, views.residual_limit) {
        (Some(bar), Some(l)) => {
            let _ = writeln!(
                body,
                "<div class=\"scale\">{bar}<p class=\"note\">One colour scale for every light, ±{l:.4} (the {}th percentile of |restored − source| over every light's fitted pixels): red where the fit predicts more light than was observed, blue less; grey: not compared (outside the fitted points or no valid sample). Exposure {:.4} for every source and restored picture.</p></div>",
                (RESIDUAL_QUANTILE * 100.0).round(),
                views.exposure
            );
        }
        _ => body.push_str(
            "<p class=\"missing\">No source images in this result (no hdr/: a photometric set's images stay where they are): the restored spheres only; the fit's residuals per light are in the chart below.</p>\n",
        ),
    }
    body.push_str("<div class=\"cards\">\n");
    for (k, pics) in views.cards.iter().enumerate() {
        let arm = inputs
            .lights
            .get(k)
            .and_then(|l| l["commanded"].as_f64())
            .map(|a| format!(" <span>arm {a:.1}</span>"))
            .unwrap_or_default();
        let _ = write!(
            body,
            "<div class=\"card\"><h3>{}light {k}{arm}</h3>",
            dot(k)
        );
        for (pic, what) in pics.iter().zip(["source", "restored", "residual"]) {
            match pic {
                Some(p) => {
                    let _ = write!(
                        body,
                        "<div class=\"pic\">{}<span>{what}</span></div>",
                        p.tag(THUMB)
                    );
                }
                // A result without any source shows its restored spheres alone.
                None if !views.sources => {}
                None => {
                    let _ = write!(body, "<div class=\"pic none\"><span>no {what}</span></div>");
                }
            }
        }
        let held = inputs.update(k).and_then(|u| u.held_out);
        let _ = writeln!(
            body,
            "<p>fit {}<br>held out {}</p></div>",
            pct(inputs.fitted(k)),
            pct(held)
        );
    }
    body.push_str("</div>\n<p class=\"note\"><i>fit</i>: relative RMSE √(Σ(pred − obs)² / Σ obs²) of the final estimate on this light's valid, lit samples (residuals.json). <i>held out</i>: the same for the estimate from the lights before it, predicting this light before it was fitted (fit-history.json).</p></section>\n");
}

fn fit_section(
    body: &mut String,
    r: &CaptureResult,
    inputs: &Inputs,
    page: &mut Page,
) -> anyhow::Result<()> {
    body.push_str("<section id=\"fit\"><h2>The fit</h2>\n<div class=\"charts\">\n");
    match &inputs.history {
        Some(h) => {
            let updates: Vec<plots::Update<'_>> = h
                .iter()
                .filter(|u| !u.convergence.is_empty())
                .map(|u| plots::Update {
                    light: u.light,
                    kind: &u.kind,
                    convergence: &u.convergence,
                })
                .collect();
            let img = page.chart(
                "convergence.svg",
                &plots::convergence(&updates)?,
                "convergence",
            )?;
            let _ = writeln!(
                body,
                "<figure>{img}<figcaption>Convergence: relative RMSE √(Q / Σ obs²) after each alternation (BRDFs, then weights) of the update each light made; dashed: a batch fit of every light so far (the layout moved), solid: an incremental update. Over the BRDF subset when the fit caps it.</figcaption></figure>"
            );
        }
        None => body.push_str(
            "<p class=\"missing\">No fit-history.json in this result: no convergence.</p>\n",
        ),
    }
    let n = r.lights.len();
    let errors: Vec<LightErrors> = (0..n)
        .map(|k| {
            let u = inputs.update(k);
            LightErrors {
                fitted: inputs.fitted(k),
                held_out: u.and_then(|u| u.held_out),
                after_update: u.and_then(|u| u.convergence.last().copied()),
            }
        })
        .collect();
    let overall = inputs
        .residuals
        .as_ref()
        .and_then(|v| v["overall"]["relative_rmse"].as_f64());
    let holdout = inputs
        .residuals
        .as_ref()
        .and_then(|v| v["holdout_relative_rmse"].as_f64());
    if inputs.residuals.is_some() || inputs.history.is_some() {
        let img = page.chart(
            "per-light.svg",
            &plots::per_light(&errors, overall, holdout)?,
            "errors per light",
        )?;
        let _ = writeln!(
            body,
            "<figure>{img}<figcaption>Per light: the final fit's relative RMSE on it, its held-out error before it was fitted, and the fit's in-sample error right after taking it in.{}</figcaption></figure>",
            match holdout {
                Some(h) => format!(" Held-out lights of <code>fit --holdout</code>: {}.", pct(Some(h))),
                None => String::new(),
            }
        );
    }
    match &inputs.response {
        Some(rows) => {
            let img = page.chart("response.svg", &plots::response(rows)?, "camera response")?;
            let _ = writeln!(
                body,
                "<figure>{img}<figcaption>The recovered camera response (response.csv): g = ln exposure of each code, per channel.</figcaption></figure>"
            );
        }
        None => body.push_str("<figure class=\"missing\"><p>No response.csv: the response was linear or given, not recovered.</p></figure>\n"),
    }
    if let Some(h) = &inputs.history {
        body.push_str("<figure><table class=\"num\"><tr><th>light</th><th>update</th><th>lights fitted</th><th>alternations</th><th>held out before</th><th>start</th><th>after</th></tr>\n");
        for u in h {
            let _ = writeln!(
                body,
                "<tr><td>{}{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                dot(u.light),
                u.light,
                esc(&u.kind),
                u.lights,
                u.iterations,
                pct(u.held_out),
                pct(u.convergence.first().copied()),
                pct(u.convergence.last().copied()),
            );
        }
        body.push_str("</table><figcaption>Each position's update (fit-history.json): the relative RMSE of its light held out before it was fitted, and of the fit at the start and the end of the update.</figcaption></figure>\n");
    }
    body.push_str("</div></section>\n");
    Ok(())
}

fn vec3(v: &Value) -> Option<[f64; 3]> {
    let a = v.as_array().filter(|a| a.len() == 3)?;
    Some([a[0].as_f64()?, a[1].as_f64()?, a[2].as_f64()?])
}

fn lights_section(
    body: &mut String,
    r: &CaptureResult,
    inputs: &Inputs,
    truth: Option<&Path>,
    page: &mut Page,
) -> anyhow::Result<()> {
    let c = r.geometry.sphere.center;
    let rel = |p: [f64; 3]| [p[0] - c[0], p[1] - c[1], p[2] - c[2]];
    let scene = &inputs.scene;
    let balls = scene["balls"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|b| Some((rel(vec3(&b["center"])?), b["radius"].as_f64()?)))
                .collect()
        })
        .unwrap_or_default();
    let card = vec3(&scene["card"]["center"])
        .zip(vec3(&scene["card"]["normal"]))
        .map(|(p, n)| (rel(p), n));
    let truth_positions = match truth {
        Some(t) => read_json(&t.join("lights.json"))?["lights"]
            .as_array()
            .map(|a| {
                a.iter()
                    .filter_map(|l| vec3(&l["position"]).map(rel))
                    .collect()
            })
            .unwrap_or_default(),
        None => Vec::new(),
    };
    let layout = plots::Layout {
        units: scene["units"].as_str().unwrap_or("").to_string(),
        target_radius: r.geometry.sphere.radius,
        balls,
        card,
        lights: r
            .lights
            .iter()
            .map(|l| match *l {
                LightSource::Point { position, .. } => LightMark::Point(rel(position)),
                LightSource::Directional { direction, .. } => LightMark::Distant(direction),
            })
            .collect(),
        truth: truth_positions,
        camera: match r.geometry.camera {
            spherefit::geometry::Camera::Pinhole(_) => Some(rel([0.0; 3])),
            spherefit::geometry::Camera::Orthographic => None,
        },
    };
    let img = page.chart("lights.svg", &plots::lights(&layout)?, "light positions")?;
    let distant = r
        .lights
        .iter()
        .any(|l| matches!(l, LightSource::Directional { .. }));
    let _ = writeln!(
        body,
        "<section id=\"layout\"><h2>The lights around the sphere</h2>\n<figure class=\"wide\">{img}<figcaption>Scene frame: the capture camera's axes, origin at the target's centre. Brown: the target; green: the calibration balls; grey square and line: the gray card's centre and normal; numbered dots: the recovered lights{}{}.</figcaption></figure>",
        if distant { " (distant lights, drawn at 4 target radii along their direction)" } else { "" },
        if layout.truth.is_empty() { "" } else { "; rings: the true positions" },
    );
    body.push_str("<table class=\"num\"><tr><th>light</th><th>arm</th><th>position (camera frame)</th><th>distance to target</th><th>intensity (R, G, B)</th><th>triangulation residual</th></tr>\n");
    let units = layout.units.as_str();
    for (k, l) in inputs.lights.iter().enumerate() {
        let pos = vec3(&l["position"]);
        let _ = writeln!(
            body,
            "<tr><td>{}{k}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
            dot(k),
            l["commanded"]
                .as_f64()
                .map_or("–".into(), |a| format!("{a:.1}")),
            match (pos, vec3(&l["direction"])) {
                (Some(p), _) => format!("{:.1}, {:.1}, {:.1}", p[0], p[1], p[2]),
                (None, Some(d)) => format!("distant, from {:.3}, {:.3}, {:.3}", d[0], d[1], d[2]),
                (None, None) => "–".into(),
            },
            pos.map_or("–".into(), |p| {
                let d = rel(p);
                format!(
                    "{:.1} {units}",
                    (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
                )
            }),
            vec3(&l["intensity"]).map_or("–".into(), |i| format!(
                "{:.4e}, {:.4e}, {:.4e}",
                i[0], i[1], i[2]
            )),
            l["residual"]
                .as_f64()
                .map_or("–".into(), |x| format!("{x:.3} {units}")),
        );
    }
    body.push_str("</table></section>\n");
    Ok(())
}

/// Fig. 3: the result's own `fig3/` pictures, else rendered here (point lights only: its
/// lights are placed in mm about the target).
fn fig3(body: &mut String, r: &CaptureResult, page: &mut Page) -> anyhow::Result<Fig3> {
    use crate::cmd::demo::{fig3_images, FIG3_LIGHTS, FIG3_MESHES};
    let point_lights = r
        .lights
        .iter()
        .all(|l| matches!(l, LightSource::Point { .. }));
    let names: Vec<String> = FIG3_MESHES
        .iter()
        .flat_map(|m| ["a", "b"].map(|t| format!("{m}-{t}")))
        .collect();
    let dir = r.dir.join("fig3");
    let present = names.iter().all(|n| dir.join(format!("{n}.png")).is_file());
    let mut pics = Vec::new();
    let rendered = if present {
        for n in &names {
            pics.push(page.copy(&dir.join(format!("{n}.png")), &format!("fig3-{n}.png"), n)?);
        }
        false
    } else if !point_lights {
        body.push_str("<section id=\"fig3\"><h2>Fig. 3</h2>\n<p class=\"missing\">Not rendered: this result's lights are distant (a photometric set, in pixel units), and Fig. 3 places point lights in millimetres about the target. <code>spherefit render RESULT --mesh teapot --light X,Y,Z:R,G,B</code> renders one with lights you give.</p></section>\n");
        return Ok(Fig3::NotRendered);
    } else {
        let g = &r.geometry;
        let size = format!("{}x{}", (g.width / 2).max(1), (g.height / 2).max(1));
        let images = fig3_images(&r.dir, Some(&size)).context("rendering Fig. 3")?;
        let exposure = shade::exposure(&images.iter().map(|(_, i)| i.clone()).collect::<Vec<_>>());
        for (n, img) in &images {
            let rgb = Rgb8 {
                width: img.width,
                height: img.height,
                data: shade::tone_map(img, exposure)
                    .iter()
                    .map(|&v| v as u8)
                    .collect(),
            };
            pics.push(page.picture(&format!("fig3-{n}.png"), &rgb, n)?);
        }
        true
    };
    let _ = write!(
        body,
        "<section id=\"fig3\"><h2>Fig. 3</h2>\n<div class=\"fig3\">"
    );
    for (p, n) in pics.iter().zip(&names) {
        let (mesh, tag) = n.split_once('-').unwrap_or((n, ""));
        let light = if tag == "a" {
            FIG3_LIGHTS[0]
        } else {
            FIG3_LIGHTS[1]
        };
        let _ = write!(
            body,
            "<figure>{}<figcaption>{mesh}, light at {light} mm</figcaption></figure>",
            p.tag(540)
        );
    }
    let _ = writeln!(
        body,
        "</div>\n<p class=\"note\">As the paper's Fig. 3: the recovered texture (tiled) on other objects under two lights that were never captured (scene frame, from the target's centre), ray traced with shadows through the fit's own model. {}</p></section>",
        if rendered {
            "The result has no fig3/ (spherefit demo writes one): rendered by this report at half the capture's size."
        } else {
            "From the result's fig3/."
        }
    );
    Ok(if rendered {
        Fig3::Rendered
    } else {
        Fig3::FromResult
    })
}

fn truth_section(
    body: &mut String,
    r: &CaptureResult,
    truth: &Path,
    cmp: &super::Comparison,
    crop: &Crop,
    weights: &Pic,
    page: &mut Page,
) -> anyhow::Result<()> {
    let _ = write!(
        body,
        "<section id=\"truth\"><h2>Against the truth</h2>\n<p class=\"path\">{}</p>\n<table class=\"num\"><tr><th>material</th><th></th><th>ρ<sub>d</sub> (R, G, B)</th><th>ρ<sub>s</sub> (R, G, B)</th><th>β</th><th>weight map RMSE</th></tr>\n",
        esc(&truth.display().to_string())
    );
    for (m, mm) in cmp.materials.iter().enumerate() {
        let _ = write!(
            body,
            "<tr><td rowspan=\"3\">{m} (recovered {})</td><td>truth</td><td>{}</td><td>{}</td><td>{:.4}</td><td rowspan=\"3\">{:.4}</td></tr>\n<tr><td>recovered</td><td>{}</td><td>{}</td><td>{:.4}</td></tr>\n<tr class=\"err\"><td>error</td><td>{}</td><td>{}</td><td>{}</td></tr>\n",
            mm.index,
            triple(mm.truth.0),
            triple(mm.truth.1),
            mm.truth.2,
            mm.weight_rmse,
            triple(mm.got.0),
            triple(mm.got.1),
            mm.got.2,
            pct(Some(mm.rho_d_rel())),
            pct(Some(mm.rho_s_rel())),
            pct(Some(mm.beta_rel())),
        );
    }
    body.push_str("</table>\n<p class=\"note\">Errors: the largest relative error over R, G, B (β: relative). Materials are matched by their weight maps.</p>\n");
    body.push_str("<table class=\"num\"><tr><th>light</th><th>position error (of the light's distance)</th><th>intensity error (up to the response scale)</th></tr>\n");
    for (k, l) in cmp.lights.iter().enumerate() {
        let _ = writeln!(
            body,
            "<tr><td>{}{k}</td><td>{}</td><td>{}</td></tr>",
            dot(k),
            l.position_rel
                .map_or("–".into(), |x| format!("{:.3}%", 100.0 * x)),
            l.intensity_rel
                .map_or("–".into(), |x| format!("{:.3}%", 100.0 * x)),
        );
    }
    body.push_str("</table>\n");

    let wpath = truth.join("weights.exr");
    let tw = WeightMap::read(&wpath)?;
    if tw.size() != r.weights.size() {
        bail!(
            "{}: {}x{}, the result's weight map is {}x{}",
            wpath.display(),
            tw.size().0,
            tw.size().1,
            r.weights.size().0,
            r.weights.size().1
        );
    }
    // The truth's material m drawn in the colour of the recovered material matched to it.
    let slots: Vec<usize> = cmp.materials.iter().map(|m| m.index).collect();
    let k = r.materials.len();
    let truth_pic = page
        .picture(
            "truth-weights.png",
            &images::weight_colours(&tw, *crop, &slots),
            "true weight map",
        )?
        .tag(240);
    let got_pic = weights.tag(240);
    let mut diff = Vec::with_capacity((crop.width * crop.height) as usize);
    for y in crop.y0..crop.y0 + crop.height {
        for x in crop.x0..crop.x0 + crop.width {
            diff.push(match (tw.at(x, y), r.weights.at(x, y)) {
                (Some(t), Some(g)) => Some(
                    (0..k.min(slots.len()))
                        .map(|m| (g[slots[m]] as f64 - t[m] as f64).abs())
                        .fold(0.0, f64::max),
                ),
                _ => None,
            });
        }
    }
    let limit = images::quantile(diff.iter().flatten().copied().collect(), RESIDUAL_QUANTILE)
        .unwrap_or(1.0)
        .max(1e-6);
    let diff_pic = page
        .picture(
            "weights-error.png",
            &images::colour_mapped(crop.width, crop.height, &diff, &ViridisRGB, 0.0, limit),
            "weight map error",
        )?
        .tag(240);
    let bar = page.chart(
        "weights-error-scale.svg",
        &plots::colour_bar(
            &ViridisRGB,
            0.0,
            limit,
            "|recovered − true| weight, largest over the materials",
        )?,
        "weight error colour scale",
    )?;
    let _ = writeln!(
        body,
        "<div class=\"fig2\"><figure>{truth_pic}<figcaption>true weight map (coloured as the recovered material it matches)</figcaption></figure><figure>{got_pic}<figcaption>recovered weight map</figcaption></figure><figure>{diff_pic}<figcaption>|recovered − true|; grey: not in both maps</figcaption></figure></div>\n<div class=\"scale\">{bar}</div></section>"
    );
    Ok(())
}

const STYLE: &str = r#"
:root { --ink: #222; --muted: #666; --line: #ddd; --bg: #fafafa; }
* { box-sizing: border-box; }
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, "DejaVu Sans", sans-serif; color: var(--ink); background: #fff; margin: 0 auto; max-width: 1220px; padding: 18px 28px 40px; }
header { border-bottom: 2px solid var(--ink); margin-bottom: 8px; }
h1 { font-size: 26px; margin: 6px 0 0; letter-spacing: .01em; }
h2 { font-size: 19px; margin: 30px 0 10px; padding-bottom: 4px; border-bottom: 1px solid var(--line); }
h3 { font-size: 13px; margin: 0 0 6px; font-weight: 600; white-space: nowrap; }
h3 span { font-weight: 400; color: var(--muted); font-size: 12px; }
nav { margin: 0 0 10px; font-size: 13px; }
nav a { color: #2a5db0; text-decoration: none; margin-right: 16px; }
.path { color: var(--muted); font-family: ui-monospace, "DejaVu Sans Mono", monospace; font-size: 13px; margin: 2px 0 8px; word-break: break-all; }
.note { color: var(--muted); font-size: 13px; max-width: 900px; }
.missing { color: #a33; font-style: italic; }
#broken { background: #fdd; border: 1px solid #c66; padding: 8px 12px; color: #800; }
figure { margin: 0; }
figcaption { font-size: 13px; color: var(--muted); margin-top: 4px; max-width: 560px; }
img { display: block; }
.fig2 { display: flex; flex-wrap: wrap; gap: 22px; align-items: flex-start; }
.fig2 figure { width: 240px; }
.fig2 img { background: #000; border-radius: 3px; }
.refs { display: flex; flex-wrap: wrap; gap: 8px; width: 240px; }
.refs img { background: #000; }
.cards { display: flex; flex-wrap: wrap; gap: 10px; }
.card { background: var(--bg); border: 1px solid var(--line); border-radius: 6px; padding: 6px; width: 150px; }
.card p { font-size: 12px; margin: 4px 0 0; color: var(--muted); }
.pic { position: relative; margin-bottom: 5px; }
.pic img { border-radius: 3px; background: #000; }
.pic span { position: absolute; left: 4px; top: 3px; font-size: 11px; color: #fff; background: rgba(0,0,0,.55); padding: 0 4px; border-radius: 2px; }
.pic.none { width: 136px; height: 136px; background: #eee; border-radius: 3px; }
.pic.none span { color: #777; background: none; }
.scale { display: flex; align-items: center; gap: 18px; flex-wrap: wrap; margin-bottom: 10px; }
.scale .note { max-width: 560px; }
.charts { display: flex; flex-wrap: wrap; gap: 24px; }
.charts figure { width: 560px; }
.chart { max-width: 100%; height: auto; }
figure.wide { width: 100%; }
table.num { border-collapse: collapse; font-size: 13px; margin: 12px 0; font-variant-numeric: tabular-nums; }
table.num th, table.num td { border-bottom: 1px solid var(--line); padding: 4px 10px; text-align: left; vertical-align: middle; }
table.num th { background: var(--bg); font-weight: 600; }
table.num tr.err td { color: #a34; }
table.num img { background: #000; border-radius: 3px; }
.dot { display: inline-block; width: 10px; height: 10px; border-radius: 50%; margin-right: 6px; vertical-align: baseline; }
.chip { display: inline-block; width: 12px; height: 12px; border: 1px solid #999; vertical-align: middle; }
.fig3 { display: grid; grid-template-columns: repeat(2, 540px); gap: 16px; }
.fig3 img { border-radius: 3px; background: #000; }
footer { margin-top: 36px; color: var(--muted); font-size: 12px; border-top: 1px solid var(--line); padding-top: 8px; }
"#;

/// Marks the page's root with how many pictures it has and which did not load
/// (`data-images`, `data-broken-images`), and says so at the top if any did not: a page
/// moved without its `_files` directory tells the reader.
const SCRIPT: &str = r#"
window.addEventListener('load', function () {
  var bad = [], imgs = document.images;
  for (var i = 0; i < imgs.length; i++) {
    if (!imgs[i].complete || imgs[i].naturalWidth === 0) bad.push(imgs[i].getAttribute('src'));
  }
  var root = document.documentElement;
  root.setAttribute('data-images', String(imgs.length));
  root.setAttribute('data-broken-images', bad.join(' '));
  if (bad.length) {
    var b = document.getElementById('broken');
    b.textContent = bad.length + ' picture(s) did not load: ' + bad.join(', ') +
      '. Keep the _files directory beside this page.';
    b.hidden = false;
  }
});
"#;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn svg_size_reads_the_root_element() {
        let svg = "<svg width=\"560\" height=\"340\" viewBox=\"0 0 560 340\" xmlns=\"http://www.w3.org/2000/svg\">\n</svg>";
        assert_eq!(svg_size(svg), Some((560, 340)));
        assert_eq!(svg_size("<svg>"), None);
    }

    #[test]
    fn names_are_escaped_for_html_and_urls() {
        assert_eq!(esc("a<b & \"c\""), "a&lt;b &amp; &quot;c&quot;");
        assert_eq!(percent_encode("my report_files"), "my%20report_files");
        assert_eq!(percent_encode("ü.png"), "%C3%BC.png");
    }
}
