//! Writes a finished fit into an output directory. Every index in a file name or a JSON
//! value is 0-based and the same as in the JSON files: material `m` is
//! `material.json`'s `materials[m]`, weight channel `m{m}` and `reference-spheres/
//! material-{m}.png`; light `k` is position `k` of the recording, `hdr/light-{kk}.exr`,
//! `restored/light-{kk}.png` and `residuals.json`'s `"light": k` (`docs/recording.md`,
//! "Outputs").
//!
//! - `material.json`: `{"model": "ward-isotropic" | "lambert", "materials": [{"rho_d":
//!   [r,g,b], "rho_s": [r,g,b], "beta": b}, ...], "objective": Q, "iterations": n}`;
//! - `weights.exr`: f32 channels `m0`, `m1`, ... (the weights under the fit's scale
//!   convention) and `valid` (1 where the pixel is a fitted point with a usable sample);
//! - `material.json` also carries, beside each material's values, their standard
//!   deviations `sigma_rho_d` ([r,g,b]), `sigma_rho_s` ([r,g,b]) and `sigma_beta`
//!   ([`spherefit::fit::Fitter::covariance`] with [`NOISE_MODEL`], under the same scale
//!   convention), or null where the covariance cannot be formed;
//! - `weights-sigma.exr`: the standard deviation of every weight, channels as
//!   `weights.exr` (`m0`, `m1`, ..., `valid`); 0 where the weight is 0 (outside the
//!   pixel's support, where the linearisation says nothing); not written when the
//!   covariance cannot be formed;
//! - `weights.png`: the paper's Fig. 2c, 8-bit sRGB-free linear encoding R = γ of material
//!   0, G = γ of material 1, B = 1 − R − G (each clamped to [0, 1]); pixels outside the
//!   points are black;
//! - `reference-spheres/material-M.png` (M from 0): each material alone (γ = 1) on an
//!   orthographic sphere, whole, with a margin ([`REFERENCE_MARGIN`]), lit by a fixed
//!   directional light from upper left-front ([`REFERENCE_LIGHT`]) through
//!   [`spherefit::fit::relight`] (the renderer's shading), tone-mapped `(π L)^(1/2.2)` so a
//!   white Lambertian facing the light is 1;
//! - `restored/light-NN.exr` (NN from 00): the restored sphere under light NN, f32 R, G, B
//!   and `valid` (the fitted points with a usable sample): [`spherefit::fit::relight`] of the
//!   weights as `weights.exr` stores them (f32), the same values `spherefit render` gives the
//!   result under its own lights; `restored/light-NN.png`: source | restored side by side,
//!   both with the same exposure (the source's 99.5th percentile over the points maps to 1),
//!   gamma 1/2.2;
//! - `scene.json`: the capture camera (`model` `pinhole` with fx, fy, cx, cy, dist, or
//!   `orthographic`; width, height), the target sphere (`center`, `radius`, camera frame, in
//!   `units`: mm, or pixels for an orthographic camera), and the balls and the gray card
//!   when the capture had them: what `spherefit texture`, `render` and `report` need;
//! - `residuals.json`: per light (`"light"` from 0) and overall RMSE (absolute, in radiance units) and relative
//!   RMSE `sqrt(Σ(pred − obs)² / Σ obs²)` over valid, lit samples, plus
//!   `"holdout_relative_rmse"` when given;
//! - `fit-history.json` ([`write_fit_history`], written by the pipeline beside these): per
//!   position, what it did to the fit, the held-out error of its light before it was fitted,
//!   and how that update converged.
//!
//! Pixels are addressed by index `row * width + col` (row 0 at the top).
use super::imageio::{self, ImageIoError, LdrImage};
use super::recording::light_dir;
use serde_json::json;
use spherefit::fit::{relight, Fitter, LightSource, Model, NoiseModel, ResidualSums, SurfacePoint};
use spherefit::geometry::{Camera, Sphere};
use spherefit::response::Response;
use spherefit::ward::Ward;
use std::path::Path;

type Result<T> = std::result::Result<T, ImageIoError>;

/// The fit and the layout given to [`write_outputs`] do not fit together.
fn mismatch(dir: &Path, what: String) -> ImageIoError {
    ImageIoError::invalid(dir, what, None)
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| ImageIoError::io(dir, "cannot create", e))
}

/// The noise model of the σ's in `material.json` and `weights-sigma.exr` (the
/// calibration behind the choice: `docs/fit.md`, "Uncertainty").
pub const NOISE_MODEL: NoiseModel = NoiseModel::PerSample;

/// Unit direction of the light used for the reference spheres.
pub const REFERENCE_LIGHT: [f64; 3] = [-0.381_0, 0.381_0, 0.842_4];
/// Side of the reference-sphere images, in pixels.
pub const REFERENCE_SIZE: usize = 256;
/// The reference sphere's radius as a fraction of half the image side: the rest is margin.
pub const REFERENCE_MARGIN: f64 = 0.9;

/// What [`write_outputs`] needs besides the fitter.
#[derive(Debug, Clone, Copy)]
pub struct OutputLayout<'a> {
    /// Image width in pixels.
    pub width: usize,
    /// Image height in pixels.
    pub height: usize,
    /// Pixel index (`row * width + col`) of each of the fitter's points.
    pub pixels: &'a [usize],
    /// Held-out relative RMSE to record, if any.
    pub holdout_relative_rmse: Option<f64>,
    /// The capture camera (`scene.json`).
    pub camera: Camera,
    /// The target sphere, camera frame (`scene.json`).
    pub target: Sphere,
    /// The calibration balls, if the capture had them (`scene.json`).
    pub balls: &'a [Sphere],
    /// The gray card's centre and unit normal, if the capture had one (`scene.json`).
    pub card: Option<([f64; 3], [f64; 3])>,
}

/// The files a run writes into its output directory, by name (and `light-NN` / `material-M`
/// pattern inside the sub-directories): what [`remove_stale_outputs`] removes.
pub const OUTPUT_FILES: [&str; 11] = [
    "material.json",
    "plan.json",
    "scene.json",
    "weights.exr",
    "weights-sigma.exr",
    "weights.png",
    "residuals.json",
    "fit-history.json",
    "lights.json",
    "layout-max.exr",
    "response.csv",
];

/// Sub-directories of the output directory and the name prefix of the files a run writes
/// in them.
const OUTPUT_DIRS: [(&str, &str); 4] = [
    ("reference-spheres", "material-"),
    ("restored", "light-"),
    ("masks", "light-"),
    ("hdr", "light-"),
];

/// Removes what an earlier run left in `dir` under the names a run writes ([`OUTPUT_FILES`],
/// `reference-spheres/material-*`, `restored/light-*`, `masks/light-*`, `hdr/light-*`, and
/// `extra`), so that after this run every output present is this run's: a run that makes
/// no material (or fails) leaves no `material.json` that looks current. Other files are
/// not touched; a missing `dir` is fine.
pub fn remove_stale_outputs(dir: &Path, extra: &[&str]) -> Result<()> {
    let remove = |p: &Path| match std::fs::symlink_metadata(p) {
        Ok(m) if !m.is_dir() => std::fs::remove_file(p)
            .map_err(|e| ImageIoError::io(p, "cannot remove the stale output", e)),
        _ => Ok(()),
    };
    for name in OUTPUT_FILES.iter().chain(extra) {
        remove(&dir.join(name))?;
    }
    for (sub, prefix) in OUTPUT_DIRS {
        let d = dir.join(sub);
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(prefix) {
                remove(&e.path())?;
            }
        }
    }
    Ok(())
}

/// Writes every output file of the fit into `dir` (created if missing).
pub fn write_outputs(dir: &Path, fitter: &Fitter, layout: &OutputLayout<'_>) -> Result<()> {
    let est = fitter.estimate().ok_or_else(|| {
        ImageIoError::invalid(dir, "the fit has no estimate yet: no light was added", None)
    })?;
    if layout.pixels.len() != fitter.points().len() {
        return Err(mismatch(
            dir,
            format!(
                "{} pixel indices for {} points",
                layout.pixels.len(),
                fitter.points().len()
            ),
        ));
    }
    let npx = layout.width * layout.height;
    if let Some(&bad) = layout.pixels.iter().find(|&&p| p >= npx) {
        return Err(mismatch(
            dir,
            format!(
                "pixel index {bad} outside a {}x{} image",
                layout.width, layout.height
            ),
        ));
    }
    create_dir(dir)?;
    let model = match fitter.config().model {
        Model::Lambert => "lambert",
        _ => "ward-isotropic",
    };
    // The uncertainty (`spherefit::fit::Fitter::covariance`); `None` when the information
    // matrix cannot be inverted, and then the σ fields are null and no weights-sigma.exr.
    let cov = fitter.covariance(NOISE_MODEL);
    let materials: Vec<_> = est
        .materials
        .iter()
        .enumerate()
        .map(|(i, m)| {
            let s = cov.as_ref().and_then(|c| c.sigma(i));
            json!({
                "rho_d": m.rho_d,
                "rho_s": m.rho_s,
                "beta": m.beta,
                "sigma_rho_d": s.map(|s| s.rho_d),
                "sigma_rho_s": s.map(|s| s.rho_s),
                "sigma_beta": s.map(|s| s.beta),
            })
        })
        .collect();
    let material = json!({
        "model": model,
        "materials": materials,
        "objective": est.objective,
        "iterations": est.iterations,
        "lights": est.lights,
    });
    write_json(&dir.join("material.json"), &material)?;

    write_json(&dir.join("scene.json"), &scene_json(layout))?;

    let k = est.materials.len();
    let valid_pts = fitter.valid_points();
    write_weights_exr(
        &dir.join("weights.exr"),
        layout,
        &est.weights,
        k,
        &valid_pts,
    )?;
    if let Some(sigma) = cov.as_ref().and_then(|c| fitter.weight_sigma(c)) {
        write_weights_exr(
            &dir.join("weights-sigma.exr"),
            layout,
            &sigma,
            k,
            &valid_pts,
        )?;
    }
    write_weights_png(
        &dir.join("weights.png"),
        layout,
        &est.weights,
        k,
        &valid_pts,
    )?;

    let refdir = dir.join("reference-spheres");
    create_dir(&refdir)?;
    for (m, mat) in est.materials.iter().enumerate() {
        write_reference_sphere(&refdir.join(format!("material-{m}.png")), mat)?;
    }

    let restored = dir.join("restored");
    create_dir(&restored)?;
    let mut per_light = Vec::new();
    let mut total = ResidualSums::default();
    // The weights as weights.exr stores them, so a render of the result reproduces these.
    let stored: Vec<f64> = est.weights.iter().map(|&w| w as f32 as f64).collect();
    for (l, light) in fitter.lights().iter().enumerate() {
        let (obs, valid) = fitter.observations(l);
        let pred: Vec<[f32; 3]> = fitter
            .points()
            .iter()
            .enumerate()
            .map(|(i, p)| {
                relight(&est.materials, &stored[i * k..(i + 1) * k], p, light).map(|x| x as f32)
            })
            .collect();
        let name = light_dir(l);
        write_restored_exr(
            &restored.join(format!("{name}.exr")),
            layout,
            &pred,
            &valid_pts,
        )?;
        write_restored(
            &restored.join(format!("{name}.png")),
            layout,
            &pred,
            obs,
            valid,
        )?;
        let s = fitter.residual_sums(light, obs, valid);
        total.add(&s);
        per_light.push(json!({
            "light": l,
            "rmse": s.rmse(),
            "relative_rmse": s.relative_rmse(),
            "samples": s.samples,
        }));
    }
    let mut residuals = json!({
        "per_light": per_light,
        "overall": {
            "rmse": total.rmse(),
            "relative_rmse": total.relative_rmse(),
            "samples": total.samples,
        },
    });
    if let Some(h) = layout.holdout_relative_rmse {
        residuals["holdout_relative_rmse"] = json!(h);
    }
    write_json(&dir.join("residuals.json"), &residuals)
}

/// What one position did to the fit (an entry of `fit-history.json`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum FitUpdateKind {
    /// The layout was not established yet: nothing was fitted.
    Deferred,
    /// The light was added and the estimate updated from the previous one.
    Incremental,
    /// The layout moved (or it is the first fit, or the last position): every light so far
    /// recalibrated and fitted in one batch.
    Batch,
}

impl FitUpdateKind {
    fn as_str(self) -> &'static str {
        match self {
            FitUpdateKind::Deferred => "deferred",
            FitUpdateKind::Incremental => "incremental",
            FitUpdateKind::Batch => "batch",
        }
    }
}

/// One position's entry of `fit-history.json` ([`write_fit_history`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FitUpdate {
    /// The position whose arrival made this update (0-based, as `hdr/light-NN`).
    pub light: usize,
    /// What was done.
    pub kind: FitUpdateKind,
    /// Lights in the fit after the update (0 when deferred).
    pub lights: usize,
    /// The held-out error of this light: the relative RMSE `sqrt(Σ(pred − obs)² / Σ obs²)`
    /// of the estimate from the lights before it predicting it, before it was fitted
    /// (`None` for the first light fitted, or without a signal).
    pub held_out_relative_rmse: Option<f64>,
    /// Objective (1) after the update (`None` when deferred).
    pub objective: Option<f64>,
    /// Alternations run.
    pub iterations: u32,
    /// The estimate's [`spherefit::fit::Estimate::convergence`]: relative RMSE after the
    /// initialisation or warm start and after each alternation.
    pub convergence: Vec<f64>,
}

/// Writes `fit-history.json`: `{"updates": [{"light", "kind", "lights",
/// "held_out_relative_rmse", "objective", "iterations", "convergence"}, …]}`, one entry per
/// position in capture order (`docs/recording.md`, "Outputs").
pub fn write_fit_history(path: &Path, updates: &[FitUpdate]) -> Result<()> {
    let list: Vec<_> = updates
        .iter()
        .map(|u| {
            json!({
                "light": u.light,
                "kind": u.kind.as_str(),
                "lights": u.lights,
                "held_out_relative_rmse": u.held_out_relative_rmse,
                "objective": u.objective,
                "iterations": u.iterations,
                "convergence": u.convergence,
            })
        })
        .collect();
    write_json(path, &json!({ "updates": list }))
}

/// Writes pretty JSON plus a newline (fsynced, atomic rename).
pub fn write_json(path: &Path, v: &serde_json::Value) -> Result<()> {
    let mut s = serde_json::to_string_pretty(v)
        .map_err(|e| ImageIoError::invalid(path, "cannot serialise", Some(Box::new(e))))?;
    s.push('\n');
    write_text(path, &s)
}

/// Writes `text` (fsynced, atomic rename).
fn write_text(path: &Path, text: &str) -> Result<()> {
    imageio::write_atomically(path, |w| {
        use std::io::Write;
        Ok(w.write_all(text.as_bytes())?)
    })
}

/// Writes `code,g_r,g_g,g_b` (g = ln exposure, g(mid) = 0) for every code (fsynced, atomic
/// rename): the camera response as `OUT/response.csv`.
pub fn write_response_csv(path: &Path, response: &Response) -> Result<()> {
    use std::fmt::Write as _;
    let t = [response.table(0), response.table(1), response.table(2)];
    let mut text = String::from("code,g_r,g_g,g_b\n");
    for (z, ((r, g), b)) in t[0].iter().zip(&t[1]).zip(&t[2]).enumerate() {
        let _ = writeln!(text, "{z},{r},{g},{b}");
    }
    write_text(path, &text)
}

fn write_png_rgb8(path: &Path, width: usize, height: usize, data: &[u8]) -> Result<()> {
    imageio::write_png(
        path,
        &LdrImage {
            width: width as u32,
            height: height as u32,
            channels: 3,
            bit_depth: 8,
            data: data.iter().map(|&b| b as u16).collect(),
        },
    )
}

fn to_u8(x: f64) -> u8 {
    (x.clamp(0.0, 1.0) * 255.0).round() as u8
}

fn write_weights_exr(
    path: &Path,
    layout: &OutputLayout<'_>,
    weights: &[f64],
    k: usize,
    valid: &[bool],
) -> Result<()> {
    let npx = layout.width * layout.height;
    let mut planes: Vec<(String, Vec<f32>)> = Vec::with_capacity(k + 1);
    for m in 0..k {
        let mut v = vec![0.0f32; npx];
        for (i, &p) in layout.pixels.iter().enumerate() {
            v[p] = weights[i * k + m] as f32;
        }
        planes.push((format!("m{m}"), v));
    }
    let mut v = vec![0.0f32; npx];
    for (i, &p) in layout.pixels.iter().enumerate() {
        v[p] = if valid[i] { 1.0 } else { 0.0 };
    }
    planes.push(("valid".into(), v));
    let refs: Vec<(&str, &[f32])> = planes
        .iter()
        .map(|(n, v)| (n.as_str(), v.as_slice()))
        .collect();
    imageio::write_exr_channels(path, layout.width as u32, layout.height as u32, &refs)
}

fn write_weights_png(
    path: &Path,
    layout: &OutputLayout<'_>,
    weights: &[f64],
    k: usize,
    valid: &[bool],
) -> Result<()> {
    let mut data = vec![0u8; layout.width * layout.height * 3];
    for (i, &p) in layout.pixels.iter().enumerate() {
        if !valid[i] {
            continue;
        }
        let g1 = weights[i * k];
        let g2 = if k > 1 { weights[i * k + 1] } else { 0.0 };
        data[p * 3] = to_u8(g1);
        data[p * 3 + 1] = to_u8(g2);
        data[p * 3 + 2] = to_u8(1.0 - g1.clamp(0.0, 1.0) - g2.clamp(0.0, 1.0));
    }
    write_png_rgb8(path, layout.width, layout.height, &data)
}

fn write_reference_sphere(path: &Path, mat: &Ward) -> Result<()> {
    let n = REFERENCE_SIZE;
    let light = LightSource::Directional {
        direction: REFERENCE_LIGHT,
        irradiance: [1.0; 3],
    };
    let mut data = vec![0u8; n * n * 3];
    for row in 0..n {
        for col in 0..n {
            let x = ((col as f64 + 0.5) / n as f64 * 2.0 - 1.0) / REFERENCE_MARGIN;
            let y = (1.0 - (row as f64 + 0.5) / n as f64 * 2.0) / REFERENCE_MARGIN;
            let r2 = x * x + y * y;
            if r2 >= 1.0 {
                continue;
            }
            let p = SurfacePoint {
                normal: [x, y, (1.0 - r2).sqrt()],
                view: [0.0, 0.0, 1.0],
                position: [0.0; 3],
            };
            let l = relight(core::slice::from_ref(mat), &[1.0], &p, &light);
            for c in 0..3 {
                data[(row * n + col) * 3 + c] =
                    to_u8((std::f64::consts::PI * l[c]).max(0.0).powf(1.0 / 2.2));
            }
        }
    }
    write_png_rgb8(path, n, n, &data)
}

/// `scene.json` (module docs).
fn scene_json(layout: &OutputLayout<'_>) -> serde_json::Value {
    let sphere = |s: &Sphere| json!({"center": s.center, "radius": s.radius});
    let (camera, units) = match layout.camera {
        Camera::Orthographic => (
            json!({"model": "orthographic", "width": layout.width, "height": layout.height}),
            "px",
        ),
        Camera::Pinhole(k) => (
            json!({
                "model": "pinhole",
                "width": layout.width,
                "height": layout.height,
                "fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy,
                "dist": k.dist,
            }),
            "mm",
        ),
    };
    json!({
        "camera": camera,
        "units": units,
        "target": sphere(&layout.target),
        "balls": layout.balls.iter().map(sphere).collect::<Vec<_>>(),
        "card": layout.card.map(|(c, n)| json!({"center": c, "normal": n})),
    })
}

fn write_restored_exr(
    path: &Path,
    layout: &OutputLayout<'_>,
    pred: &[[f32; 3]],
    valid: &[bool],
) -> Result<()> {
    let npx = layout.width * layout.height;
    let mut planes = vec![vec![0.0f32; npx]; 4];
    for (i, &p) in layout.pixels.iter().enumerate() {
        for c in 0..3 {
            planes[c][p] = pred[i][c];
        }
        planes[3][p] = if valid[i] { 1.0 } else { 0.0 };
    }
    imageio::write_exr_channels(
        path,
        layout.width as u32,
        layout.height as u32,
        &[
            ("R", &planes[0]),
            ("G", &planes[1]),
            ("B", &planes[2]),
            ("valid", &planes[3]),
        ],
    )
}

fn write_restored(
    path: &Path,
    layout: &OutputLayout<'_>,
    pred: &[[f32; 3]],
    obs: &[[f32; 3]],
    valid: &[bool],
) -> Result<()> {
    let (w, h) = (layout.width, layout.height);
    // Exposure: the source's 99.5th percentile over the valid points maps to 1.
    let mut v: Vec<f64> = obs
        .iter()
        .zip(valid)
        .filter(|(_, &ok)| ok)
        .flat_map(|(o, _)| o.iter().map(|&x| x as f64))
        .filter(|x| x.is_finite())
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    let scale = v
        .get(((v.len() as f64 * 0.995).ceil() as usize).saturating_sub(1))
        .copied()
        .filter(|&s| s > 0.0)
        .unwrap_or(1.0);
    let tone = |x: f64| to_u8((x / scale).max(0.0).powf(1.0 / 2.2));
    let mut data = vec![0u8; 2 * w * h * 3];
    for (i, &p) in layout.pixels.iter().enumerate() {
        let (row, col) = (p / w, p % w);
        for c in 0..3 {
            if valid[i] {
                data[(row * 2 * w + col) * 3 + c] = tone(obs[i][c] as f64);
            }
            data[(row * 2 * w + w + col) * 3 + c] = tone(pred[i][c] as f64);
        }
    }
    write_png_rgb8(path, 2 * w, h, &data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use spherefit::fit::FitConfig;

    /// The points of an orthographic unit sphere of radius `r` px centred at (`cx`, `cy`) in
    /// a `w`×`h` image (pixel centres with r² < 0.95), and their row-major pixel indices.
    fn sphere_grid(
        w: usize,
        h: usize,
        cx: f64,
        cy: f64,
        r: f64,
    ) -> (Vec<SurfacePoint>, Vec<usize>) {
        let mut pts = Vec::new();
        let mut pix = Vec::new();
        for row in 0..h {
            for col in 0..w {
                let x = (col as f64 + 0.5 - cx) / r;
                let y = -(row as f64 + 0.5 - cy) / r;
                let r2 = x * x + y * y;
                if r2 < 0.95 {
                    pts.push(SurfacePoint {
                        normal: [x, y, (1.0 - r2).sqrt()],
                        view: [0.0, 0.0, 1.0],
                        position: [0.0; 3],
                    });
                    pix.push(row * w + col);
                }
            }
        }
        (pts, pix)
    }

    /// A 12×10 image with a small orthographic sphere, one Ward material, 4 lights.
    fn tiny() -> (Fitter, Vec<usize>, usize, usize) {
        let (w, h) = (12usize, 10usize);
        let truth = Ward {
            rho_d: [0.5, 0.4, 0.3],
            rho_s: [0.2; 3],
            beta: 0.2,
        };
        let (pts, pix) = sphere_grid(w, h, 6.0, 5.0, 4.5);
        let cfg = FitConfig {
            materials: 2,
            ..FitConfig::default()
        };
        let mut f = Fitter::new(cfg, pts.clone()).unwrap();
        for d in [
            [0.0, 0.0, 1.0],
            [0.5, 0.0, 0.866],
            [0.0, 0.5, 0.866],
            [-0.4, -0.3, 0.866],
        ] {
            let l = LightSource::Directional {
                direction: d,
                irradiance: [1.0; 3],
            };
            let obs: Vec<[f32; 3]> = pts
                .iter()
                .map(|p| match l.at(p) {
                    Some((g, irr)) => truth.radiance(&g, irr).map(|x| x as f32),
                    None => [0.0; 3],
                })
                .collect();
            f.add_light(l, &obs, &vec![true; pts.len()]).unwrap();
        }
        (f, pix, w, h)
    }

    /// K = 2 on the 5 points of [`tiny`]'s sphere nearest its centre under one light: 15
    /// sample channels for 14 BRDF parameters plus the weights, so no covariance can be
    /// formed. Returns the fitter and the points' pixels.
    fn underdetermined(w: usize, h: usize) -> (Fitter, Vec<usize>) {
        let (pts, pix) = sphere_grid(w, h, 6.0, 5.0, 4.5);
        let mut near: Vec<usize> = (0..pts.len()).collect();
        near.sort_by(|&a, &b| pts[b].normal[2].total_cmp(&pts[a].normal[2]));
        near.truncate(5);
        near.sort();
        let cfg = FitConfig {
            materials: 2,
            ..FitConfig::default()
        };
        let mut f = Fitter::new(cfg, near.iter().map(|&i| pts[i]).collect()).unwrap();
        let truth = Ward {
            rho_d: [0.5, 0.4, 0.3],
            rho_s: [0.2; 3],
            beta: 0.2,
        };
        let l = LightSource::Directional {
            direction: [0.3, 0.2, 0.93],
            irradiance: [1.0; 3],
        };
        let obs: Vec<[f32; 3]> = f
            .points()
            .iter()
            .map(|p| match l.at(p) {
                Some((g, irr)) => truth.radiance(&g, irr).map(|x| x as f32),
                None => [0.0; 3],
            })
            .collect();
        f.add_light(l, &obs, &[true; 5]).unwrap();
        (f, near.iter().map(|&i| pix[i]).collect())
    }

    /// As [`tiny`] but two materials (left and right half, a blend between) under six
    /// lights, so the covariance can be formed.
    fn tiny_two() -> (Fitter, Vec<usize>, usize, usize) {
        let (w, h) = (16usize, 14usize);
        let mats = [
            Ward {
                rho_d: [0.6, 0.3, 0.2],
                rho_s: [0.2; 3],
                beta: 0.15,
            },
            Ward {
                rho_d: [0.2, 0.3, 0.6],
                rho_s: [0.1; 3],
                beta: 0.3,
            },
        ];
        let (pts, pix) = sphere_grid(w, h, 8.0, 7.0, 6.5);
        let gam: Vec<[f64; 2]> = pts
            .iter()
            .map(|p| {
                let t = (0.5 - 2.0 * p.normal[0]).clamp(0.0, 1.0);
                [t, 1.0 - t]
            })
            .collect();
        let mut f = Fitter::new(FitConfig::default(), pts.clone()).unwrap();
        for d in [
            [0.0, 0.0, 1.0],
            [0.5, 0.0, 0.866],
            [0.0, 0.5, 0.866],
            [-0.4, -0.3, 0.866],
            [-0.5, 0.2, 0.843],
            [0.3, -0.5, 0.812],
        ] {
            let l = LightSource::Directional {
                direction: d,
                irradiance: [1.0; 3],
            };
            let obs: Vec<[f32; 3]> = pts
                .iter()
                .zip(&gam)
                .map(|(p, g)| match l.at(p) {
                    Some((geo, irr)) => {
                        let (a, b) = (mats[0].radiance(&geo, irr), mats[1].radiance(&geo, irr));
                        std::array::from_fn(|c| (g[0] * a[c] + g[1] * b[c]) as f32)
                    }
                    None => [0.0; 3],
                })
                .collect();
            f.push_light(l, &obs, &vec![true; pts.len()]).unwrap();
        }
        f.refit().unwrap();
        (f, pix, w, h)
    }

    /// `material.json`'s σ fields and `weights-sigma.exr` carry the fit's covariance.
    #[test]
    fn uncertainty_is_written() {
        let (f, pix, w, h) = tiny_two();
        let dir = tempfile::tempdir().unwrap();
        let layout = OutputLayout {
            width: w,
            height: h,
            pixels: &pix,
            holdout_relative_rmse: None,
            camera: Camera::Orthographic,
            target: Sphere {
                center: [8.0, -7.0, 0.0],
                radius: 6.5,
            },
            balls: &[],
            card: None,
        };
        write_outputs(dir.path(), &f, &layout).unwrap();
        let m: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("material.json")).unwrap(),
        )
        .unwrap();
        // The uncertainty: σ fields beside each material's values, weights-sigma.exr.
        let cov = f
            .covariance(NOISE_MODEL)
            .expect("covariance of the tiny fit");
        for i in 0..2 {
            let s = cov.sigma(i).unwrap();
            let got = &m["materials"][i];
            assert_eq!(got["sigma_beta"].as_f64(), Some(s.beta));
            for (key, want) in [("sigma_rho_d", s.rho_d), ("sigma_rho_s", s.rho_s)] {
                let v: Vec<f64> = got[key]
                    .as_array()
                    .unwrap_or_else(|| panic!("material {i}: no {key}"))
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                assert_eq!(v, want, "material {i} {key}");
            }
        }
        let (sw, sh, planes) =
            imageio::read_exr_channels(&dir.path().join("weights-sigma.exr")).unwrap();
        assert_eq!((sw as usize, sh as usize), (w, h));
        let names: Vec<&str> = planes.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["m0", "m1", "valid"]);
        let weight_sigma = f.weight_sigma(&cov).expect("the estimate's weight sigmas");
        let mut positive = 0;
        for (i, &p) in pix.iter().enumerate() {
            for (m, (_, plane)) in planes.iter().take(2).enumerate() {
                let got = plane[p];
                assert_eq!(got, weight_sigma[i * 2 + m] as f32);
                assert!(got >= 0.0 && got.is_finite());
                positive += usize::from(got > 0.0);
            }
        }
        assert!(positive > 0, "every weight sigma is 0");
    }

    fn read_png(path: &Path) -> (u32, u32) {
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0u8; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        (info.width, info.height)
    }

    #[test]
    fn written_files_parse_back() {
        let (f, pix, w, h) = tiny();
        let dir = tempfile::tempdir().unwrap();
        let layout = OutputLayout {
            width: w,
            height: h,
            pixels: &pix,
            holdout_relative_rmse: Some(0.125),
            camera: Camera::Orthographic,
            target: Sphere {
                center: [6.0, -5.0, 0.0],
                radius: 4.5,
            },
            balls: &[],
            card: None,
        };
        write_outputs(dir.path(), &f, &layout).unwrap();
        let est = f.estimate().unwrap();

        let m: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("material.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(m["model"], "ward-isotropic");
        assert_eq!(m["materials"].as_array().unwrap().len(), 2);
        assert_eq!(
            m["materials"][0]["beta"].as_f64().unwrap(),
            est.materials[0].beta
        );
        assert_eq!(m["iterations"].as_u64().unwrap(), est.iterations as u64);

        let r: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("residuals.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(r["per_light"].as_array().unwrap().len(), 4);
        for (k, l) in r["per_light"].as_array().unwrap().iter().enumerate() {
            assert_eq!(
                l["light"].as_u64(),
                Some(k as u64),
                "0-based, as hdr/light-NN"
            );
        }
        assert_eq!(r["holdout_relative_rmse"].as_f64().unwrap(), 0.125);
        assert!(r["overall"]["relative_rmse"].as_f64().unwrap() < 0.05);

        use exr::prelude::*;
        let img = read_all_flat_layers_from_file(dir.path().join("weights.exr")).unwrap();
        let layer = &img.layer_data[0];
        let names: Vec<String> = layer
            .channel_data
            .list
            .iter()
            .map(|c| c.name.to_string())
            .collect();
        assert_eq!(names, ["m0", "m1", "valid"]);
        let m0: Vec<f32> = layer.channel_data.list[0]
            .sample_data
            .values_as_f32()
            .collect();
        assert_eq!(m0.len(), w * h);
        assert_eq!(m0[pix[3]], est.weights[3 * 2] as f32);

        // A fit no covariance can be formed for: the σ's are null and there is no
        // weights-sigma.exr.
        let (fu, pixu) = underdetermined(w, h);
        assert!(fu.covariance(NOISE_MODEL).is_none());
        let dir_u = tempfile::tempdir().unwrap();
        write_outputs(
            dir_u.path(),
            &fu,
            &OutputLayout {
                pixels: &pixu,
                ..layout
            },
        )
        .unwrap();
        let mu: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir_u.path().join("material.json")).unwrap(),
        )
        .unwrap();
        for key in ["sigma_rho_d", "sigma_rho_s", "sigma_beta"] {
            assert!(mu["materials"][0][key].is_null(), "{key}");
        }
        assert!(!dir_u.path().join("weights-sigma.exr").exists());

        assert_eq!(
            read_png(&dir.path().join("weights.png")),
            (w as u32, h as u32)
        );
        assert_eq!(
            read_png(&dir.path().join("restored/light-03.png")),
            (2 * w as u32, h as u32)
        );
        assert!(!dir.path().join("restored/light-04.png").exists());
        // restored/*.exr: the renderer's shading of the stored (f32) weights; where the fit
        // samples (n·l > LIT_COS_MIN) that is the fit's own prediction to f32 rounding.
        let (rw, rh, planes) =
            imageio::read_exr_channels(&dir.path().join("restored/light-03.exr")).unwrap();
        assert_eq!((rw as usize, rh as usize), (w, h));
        let plane = |n: &str| &planes.iter().find(|(c, _)| c == n).unwrap().1;
        let light = f.lights()[3];
        let mut compared = 0;
        for (i, &p) in pix.iter().enumerate() {
            let pt = &f.points()[i];
            if light.at(pt).is_none() {
                continue;
            }
            let want = f.predict(i, &light);
            for (c, name) in ["R", "G", "B"].iter().enumerate() {
                let got = plane(name)[p] as f64;
                assert!(
                    (got - want[c]).abs() <= 1e-6 * want[c].abs().max(1e-3),
                    "{got} vs {}",
                    want[c]
                );
            }
            assert_eq!(plane("valid")[p], 1.0);
            compared += 1;
        }
        assert!(
            compared > pix.len() / 3,
            "{compared} of {} points compared",
            pix.len()
        );
        let scene: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("scene.json")).unwrap())
                .unwrap();
        assert_eq!(scene["camera"]["model"], "orthographic");
        assert_eq!(scene["target"]["radius"].as_f64().unwrap(), 4.5);
        assert_eq!(scene["units"], "px");
        assert!(!dir.path().join("reference-spheres/material-2.png").exists());
        for n in 0..2 {
            let p = dir
                .path()
                .join(format!("reference-spheres/material-{n}.png"));
            assert_eq!(read_png(&p), (REFERENCE_SIZE as u32, REFERENCE_SIZE as u32));
        }
    }

    #[test]
    fn fit_history_parses_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fit-history.json");
        let updates = [
            FitUpdate {
                light: 0,
                kind: FitUpdateKind::Deferred,
                lights: 0,
                held_out_relative_rmse: None,
                objective: None,
                iterations: 0,
                convergence: Vec::new(),
            },
            FitUpdate {
                light: 1,
                kind: FitUpdateKind::Incremental,
                lights: 2,
                held_out_relative_rmse: Some(0.125),
                objective: Some(3.5),
                iterations: 2,
                convergence: vec![0.5, 0.25, 0.125],
            },
        ];
        write_fit_history(&path, &updates).unwrap();
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let list = v["updates"].as_array().unwrap();
        assert_eq!(list.len(), 2);
        assert_eq!(list[0]["kind"], "deferred");
        assert!(list[0]["held_out_relative_rmse"].is_null());
        assert!(list[0]["objective"].is_null());
        assert_eq!(list[1]["light"], 1);
        assert_eq!(list[1]["kind"], "incremental");
        assert_eq!(list[1]["lights"], 2);
        assert_eq!(list[1]["held_out_relative_rmse"], 0.125);
        assert_eq!(list[1]["objective"], 3.5);
        assert_eq!(list[1]["iterations"], 2);
        assert_eq!(
            list[1]["convergence"],
            serde_json::json!([0.5, 0.25, 0.125])
        );
    }

    #[test]
    fn mismatched_pixels_are_an_error() {
        let (f, pix, w, h) = tiny();
        let dir = tempfile::tempdir().unwrap();
        let layout = OutputLayout {
            width: w,
            height: h,
            pixels: &pix[1..],
            holdout_relative_rmse: None,
            camera: Camera::Orthographic,
            target: Sphere {
                center: [6.0, -5.0, 0.0],
                radius: 4.5,
            },
            balls: &[],
            card: None,
        };
        let e = write_outputs(dir.path(), &f, &layout).unwrap_err();
        assert_eq!(e.kind(), crate::storage::ErrorKind::Invalid, "{e}");
    }
}
