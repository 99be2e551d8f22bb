//! OpenCV camera calibration files → [`Intrinsics`], for `spherefit replay --calib FILE`.
//!
//! Reads the two matrices OpenCV's `calibrateCamera` samples write with `FileStorage`:
//! `camera_matrix` (3×3) and `distortion_coefficients` (1×N or N×1, N = 4, 5, 8, 12, 14),
//! from YAML (`!!opencv-matrix` with `rows`, `cols`, `dt`, `data`) or JSON (the same fields
//! as an object). Aliases `cameraMatrix`/`K` and `distCoeffs`/`dist_coeffs`/`D` are accepted.
//! Only k1 k2 p1 p2 k3 are modelled: non-zero rational or thin-prism terms are refused, not
//! dropped. OpenCV puts the centre of pixel (0, 0) at (0, 0); spherefit at (0.5, 0.5), so
//! the principal point is shifted by +0.5 here. The image size the calibration was made at
//! (`image_width`, `image_height`, as OpenCV's sample writes them) is read when present, and
//! [`for_image`] refuses a file made for another size: intrinsics scale with the image.
use anyhow::{anyhow, bail, Context, Result};
use spherefit::geometry::Intrinsics;
use std::path::Path;

const CAMERA_KEYS: [&str; 3] = ["camera_matrix", "cameraMatrix", "K"];
const DIST_KEYS: [&str; 4] = ["distortion_coefficients", "distCoeffs", "dist_coeffs", "D"];

/// A matrix as read: rows, cols, row-major data.
#[derive(Debug, Clone, PartialEq)]
struct Mat {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

/// What a calibration file says about the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Calibration {
    /// Pinhole intrinsics and distortion, spherefit's pixel convention (centres at i + 0.5).
    pub intrinsics: Intrinsics,
    /// `(image_width, image_height)` the calibration was made at, when the file gives them.
    pub image_size: Option<(u32, u32)>,
}

/// Reads a YAML or JSON calibration file (by content: JSON starts with `{`).
pub fn read(path: &Path) -> Result<Calibration> {
    let text = crate::input::read_text(path)?;
    parse(&text).with_context(|| format!("{}", path.display()))
}

/// Reads the calibration file at `path` for a camera delivering `width`×`height` images:
/// refuses a file calibrated at another size (the error names the file and both sizes).
pub fn for_image(path: &Path, width: u32, height: u32) -> Result<Intrinsics> {
    let c = read(path)?;
    if let Some((w, h)) = c.image_size {
        if (w, h) != (width, height) {
            bail!(
                "{}: calibrated for {w}x{h} images, but the camera delivers {width}x{height}",
                path.display()
            );
        }
    }
    Ok(c.intrinsics)
}

/// Parses the text of a calibration file.
pub fn parse(text: &str) -> Result<Calibration> {
    let (k, d, w, h) = if text.trim_start().starts_with('{') {
        let v: serde_json::Value = serde_json::from_str(text).context("invalid JSON")?;
        (
            json_mat(&v, &CAMERA_KEYS)?,
            json_mat(&v, &DIST_KEYS)?,
            json_size(&v, "image_width")?,
            json_size(&v, "image_height")?,
        )
    } else {
        (
            yaml_mat(text, &CAMERA_KEYS)?,
            yaml_mat(text, &DIST_KEYS)?,
            yaml_size(text, "image_width")?,
            yaml_size(text, "image_height")?,
        )
    };
    let image_size = match (w, h) {
        (Some(w), Some(h)) => Some((w, h)),
        (None, None) => None,
        _ => bail!("image_width and image_height: one is given without the other"),
    };
    Ok(Calibration {
        intrinsics: intrinsics(&k, &d)?,
        image_size,
    })
}

/// A top-level `key: N` line (N > 0), if there is one.
fn yaml_size(text: &str, key: &str) -> Result<Option<u32>> {
    for (i, l) in text.lines().enumerate() {
        if let Some(v) = l.strip_prefix(key).and_then(|r| r.strip_prefix(':')) {
            let v = v.trim();
            return match v.parse::<u32>() {
                Ok(n) if n > 0 => Ok(Some(n)),
                _ => Err(anyhow!(
                    "line {}: {key}: `{v}` is not a positive integer",
                    i + 1
                )),
            };
        }
    }
    Ok(None)
}

fn json_size(v: &serde_json::Value, key: &str) -> Result<Option<u32>> {
    match v.get(key) {
        None => Ok(None),
        Some(x) => match x.as_u64().and_then(|n| u32::try_from(n).ok()) {
            Some(n) if n > 0 => Ok(Some(n)),
            _ => Err(anyhow!("{key}: `{x}` is not a positive integer")),
        },
    }
}

fn intrinsics(k: &Mat, d: &Mat) -> Result<Intrinsics> {
    if (k.rows, k.cols) != (3, 3) || k.data.len() != 9 {
        bail!("camera_matrix: must be 3x3, is {}x{}", k.rows, k.cols);
    }
    let m = &k.data;
    if let Some(i) = m.iter().position(|v| !v.is_finite()) {
        bail!("camera_matrix: data[{i}] = {} is not a finite number", m[i]);
    }
    if let Some(i) = d.data.iter().position(|v| !v.is_finite()) {
        bail!(
            "distortion_coefficients: data[{i}] = {} is not a finite number",
            d.data[i]
        );
    }
    if m[1].abs() > 1e-9 * m[0].abs() || m[3] != 0.0 || m[6] != 0.0 || m[7] != 0.0 || m[8] != 1.0 {
        bail!("camera_matrix: expected [fx 0 cx; 0 fy cy; 0 0 1] (no skew)");
    }
    if !(m[0] > 0.0 && m[4] > 0.0) {
        bail!("camera_matrix: focal lengths must be positive");
    }
    let n = d.data.len();
    if d.rows.min(d.cols) != 1 || d.rows * d.cols != n || ![4, 5, 8, 12, 14].contains(&n) {
        bail!(
            "distortion_coefficients: expected 1xN with N in 4, 5, 8, 12, 14; got {}x{}",
            d.rows,
            d.cols
        );
    }
    if d.data.iter().skip(5).any(|&v| v != 0.0) {
        bail!(
            "distortion_coefficients: rational/thin-prism/tilt terms (index 5+) are not supported"
        );
    }
    let mut dist = [0.0; 5];
    dist[..n.min(5)].copy_from_slice(&d.data[..n.min(5)]);
    Ok(Intrinsics {
        fx: m[0],
        fy: m[4],
        cx: m[2] + 0.5,
        cy: m[5] + 0.5,
        dist,
    })
}

fn json_mat(v: &serde_json::Value, keys: &[&str]) -> Result<Mat> {
    let (key, m) = keys
        .iter()
        .find_map(|k| v.get(*k).map(|m| (*k, m)))
        .ok_or_else(|| anyhow!("no `{}` entry", keys[0]))?;
    let field = |f: &str| {
        m.get(f)
            .and_then(|x| x.as_u64())
            .map(|x| x as usize)
            .ok_or_else(|| anyhow!("{key}: missing or non-integer `{f}`"))
    };
    let (rows, cols) = (field("rows")?, field("cols")?);
    let data = m
        .get("data")
        .and_then(|x| x.as_array())
        .ok_or_else(|| anyhow!("{key}: missing `data` array"))?
        .iter()
        .enumerate()
        .map(|(i, x)| {
            x.as_f64()
                .ok_or_else(|| anyhow!("{key}: data[{i}] is not a number"))
        })
        .collect::<Result<Vec<_>>>()?;
    if Some(data.len()) != rows.checked_mul(cols) {
        bail!("{key}: {} values for {rows}x{cols}", data.len());
    }
    Ok(Mat { rows, cols, data })
}

fn yaml_mat(text: &str, keys: &[&str]) -> Result<Mat> {
    let lines: Vec<&str> = text.lines().collect();
    let (start, key) = lines
        .iter()
        .enumerate()
        .find_map(|(i, l)| {
            let t = l.trim_start();
            keys.iter()
                .find(|k| t.starts_with(&format!("{k}:")) && l.len() - t.len() == 0)
                .map(|k| (i, *k))
        })
        .ok_or_else(|| anyhow!("no `{}` entry", keys[0]))?;
    let (mut rows, mut cols, mut data): (Option<usize>, Option<usize>, Option<Vec<f64>>) =
        (None, None, None);
    let mut i = start + 1;
    while i < lines.len() {
        let l = lines[i];
        let t = l.trim();
        if t.is_empty() || t.starts_with('#') {
            i += 1;
            continue;
        }
        if !l.starts_with(' ') && !l.starts_with('\t') {
            break; // next top-level key
        }
        let lineno = i + 1;
        let (name, val) = t
            .split_once(':')
            .ok_or_else(|| anyhow!("line {lineno}: {key}: expected `field: value`"))?;
        let val = val.trim();
        match name.trim() {
            "rows" | "cols" => {
                let n: usize = val.parse().map_err(|_| {
                    anyhow!(
                        "line {lineno}: {key}.{}: `{val}` is not an integer",
                        name.trim()
                    )
                })?;
                if name.trim() == "rows" {
                    rows = Some(n);
                } else {
                    cols = Some(n);
                }
            }
            "dt" if !matches!(val, "d" | "f") => {
                bail!("line {lineno}: {key}.dt: `{val}` (only d or f)");
            }
            "data" => {
                // Collect through the closing bracket, possibly over several lines.
                let mut body = String::from(val);
                while !body.contains(']') {
                    i += 1;
                    let more = lines
                        .get(i)
                        .ok_or_else(|| anyhow!("line {lineno}: {key}.data: no closing `]`"))?;
                    body.push(' ');
                    body.push_str(more.trim());
                }
                let inner = body
                    .trim()
                    .strip_prefix('[')
                    .and_then(|b| b.split(']').next())
                    .ok_or_else(|| anyhow!("line {lineno}: {key}.data: expected `[ ... ]`"))?;
                let vals = inner
                    .split(',')
                    .map(str::trim)
                    .filter(|s| !s.is_empty())
                    .map(|s| {
                        s.parse::<f64>().map_err(|_| {
                            anyhow!("line {lineno}: {key}.data: `{s}` is not a number")
                        })
                    })
                    .collect::<Result<Vec<_>>>()?;
                data = Some(vals);
            }
            _ => {}
        }
        i += 1;
    }
    let rows = rows.ok_or_else(|| anyhow!("{key}: missing `rows`"))?;
    let cols = cols.ok_or_else(|| anyhow!("{key}: missing `cols`"))?;
    let data = data.ok_or_else(|| anyhow!("{key}: missing `data`"))?;
    if Some(data.len()) != rows.checked_mul(cols) {
        bail!("{key}: {} values for {rows}x{cols}", data.len());
    }
    Ok(Mat { rows, cols, data })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parsed numbers are the printed ones: exact up to float parsing.
    const TOL_PARSE: f64 = 1e-12;

    static YAML: &str = "%YAML:1.0\n---\nimage_width: 1280\nimage_height: 960\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1.5012e+03, 0., 6.395e+02, 0.,\n       1.4998e+03, 4.801e+02, 0., 0., 1. ]\ndistortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -1.2e-01, 5.0e-02, 1.0e-03, -7.0e-04, 1.0e-02 ]\navg_reprojection_error: 0.31\n";

    #[test]
    fn reads_opencv_yaml_and_json_from_files() {
        let dir = tempfile::tempdir().unwrap();
        let y = dir.path().join("calib.yml");
        std::fs::write(&y, YAML).unwrap();
        let c = read(&y).unwrap();
        assert_eq!(c.image_size, Some((1280, 960)));
        let k = c.intrinsics;
        let want = Intrinsics {
            fx: 1501.2,
            fy: 1499.8,
            cx: 640.0,
            cy: 480.6,
            dist: [-0.12, 0.05, 0.001, -0.0007, 0.01],
        };
        for (a, b) in [
            (k.fx, want.fx),
            (k.fy, want.fy),
            (k.cx, want.cx),
            (k.cy, want.cy),
        ] {
            assert!((a - b).abs() < TOL_PARSE, "{k:?}");
        }
        for i in 0..5 {
            assert!((k.dist[i] - want.dist[i]).abs() < TOL_PARSE);
        }
        let j = dir.path().join("calib.json");
        std::fs::write(
            &j,
            r#"{"camera_matrix": {"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d",
                "data": [1501.2, 0, 639.5, 0, 1499.8, 480.1, 0, 0, 1]},
               "distortion_coefficients": {"type_id": "opencv-matrix", "rows": 5, "cols": 1,
                "dt": "d", "data": [-0.12, 0.05, 0.001, -0.0007, 0.01]}}"#,
        )
        .unwrap();
        let kj = read(&j).unwrap();
        assert_eq!(kj.image_size, None);
        let kj = kj.intrinsics;
        assert!((kj.cx - 640.0).abs() < TOL_PARSE && (kj.dist[4] - 0.01).abs() < TOL_PARSE);
    }

    #[test]
    fn bad_files_name_the_field() {
        let cases: [(String, &[&str]); 5] = [
            (YAML.replace("1.4998e+03", "oops"), &["line 9", "oops"]),
            (YAML.replace("cols: 5", "cols: 4"), &["5 values for 1x4"]),
            ("{\"camera_matrix\": {}}".into(), &["rows"]),
            (
                YAML.replace("image_height: 960", "image_height: tall"),
                &["line 4", "image_height"],
            ),
            (
                YAML.replace("image_height: 960\n", ""),
                &["without the other"],
            ),
        ];
        for (text, want) in cases {
            let e = format!("{:#}", parse(&text).unwrap_err());
            assert!(want.iter().all(|w| e.contains(w)), "{e}");
        }
    }

    #[test]
    fn a_file_for_another_image_size_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let y = dir.path().join("calib.yml");
        std::fs::write(&y, YAML).unwrap();
        assert!(for_image(&y, 1280, 960).is_ok());
        let e = format!("{:#}", for_image(&y, 640, 480).unwrap_err());
        assert!(
            e.contains("calib.yml") && e.contains("1280x960") && e.contains("640x480"),
            "{e}"
        );
    }
}
