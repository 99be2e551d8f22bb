//! Reading a result directory (what `spherefit replay`, `fit` and the rig write into OUT/,
//! `docs/recording.md`): the materials, the lights, the capture geometry and the weight map,
//! each checked once with errors that name the file and the field.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};
use serde_json::Value;
use spherefit::fit::LightSource;
use spherefit::geometry::{Camera, Intrinsics, Sphere};
use spherefit::ward::Ward;

use crate::texture::{CaptureGeometry, WeightMap};

/// A result directory, read and validated.
#[derive(Debug, Clone)]
pub struct CaptureResult {
    /// The directory.
    pub dir: PathBuf,
    /// `material.json` `model`: `ward-isotropic` or `lambert`.
    pub model: String,
    /// The materials, in `material.json` order (weight channel `m{i}` is material i).
    pub materials: Vec<Ward>,
    /// The capture's lights (`lights.json`), in capture order, camera frame.
    pub lights: Vec<LightSource>,
    /// The capture camera and sphere (`scene.json`).
    pub geometry: CaptureGeometry,
    /// The weight map (`weights.exr`).
    pub weights: WeightMap,
}

impl CaptureResult {
    /// Reads `dir/{material.json, lights.json, scene.json, weights.exr}`.
    pub fn open(dir: &Path) -> anyhow::Result<CaptureResult> {
        if !dir.is_dir() {
            bail!("{}: not a result directory", dir.display());
        }
        let (model, materials) = read_materials(&dir.join("material.json"))?;
        let lights = read_lights(&dir.join("lights.json"))?;
        let geometry = read_scene(&dir.join("scene.json"))?;
        let wpath = dir.join("weights.exr");
        if !wpath.is_file() {
            bail!(
                "{}: no weight map in this result (was the fit ever made?)",
                wpath.display()
            );
        }
        let weights = WeightMap::read(&wpath)?;
        if weights.materials() != materials.len() {
            bail!(
                "{}: {} weight channels but material.json has {} materials",
                wpath.display(),
                weights.materials(),
                materials.len()
            );
        }
        if weights.size() != (geometry.width, geometry.height) {
            bail!(
                "{}: {}x{} but scene.json's camera is {}x{}",
                wpath.display(),
                weights.size().0,
                weights.size().1,
                geometry.width,
                geometry.height
            );
        }
        Ok(CaptureResult {
            dir: dir.to_path_buf(),
            model,
            materials,
            lights,
            geometry,
            weights,
        })
    }
}

fn read_json(path: &Path) -> anyhow::Result<Value> {
    let text = crate::input::read_text(path)?;
    serde_json::from_str(&text).with_context(|| path.display().to_string())
}

fn num(v: &Value, path: &Path, field: &str) -> anyhow::Result<f64> {
    let x = v
        .as_f64()
        .with_context(|| format!("{}: {field}: not a number", path.display()))?;
    if !x.is_finite() {
        bail!("{}: {field}: not finite", path.display());
    }
    Ok(x)
}

fn vec3(v: &Value, path: &Path, field: &str) -> anyhow::Result<[f64; 3]> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 3)
        .with_context(|| format!("{}: {field}: not a 3-vector", path.display()))?;
    let mut out = [0.0; 3];
    for (c, (o, x)) in out.iter_mut().zip(a).enumerate() {
        *o = num(x, path, &format!("{field}[{c}]"))?;
    }
    Ok(out)
}

/// `material.json`: the model name and the materials.
pub fn read_materials(path: &Path) -> anyhow::Result<(String, Vec<Ward>)> {
    let v = read_json(path)?;
    let model = v["model"]
        .as_str()
        .with_context(|| format!("{}: model: missing", path.display()))?
        .to_string();
    let list = v["materials"]
        .as_array()
        .filter(|a| !a.is_empty())
        .with_context(|| format!("{}: materials: missing or empty", path.display()))?;
    let mut out = Vec::new();
    for (i, m) in list.iter().enumerate() {
        let w = Ward {
            rho_d: vec3(&m["rho_d"], path, &format!("materials[{i}].rho_d"))?,
            rho_s: vec3(&m["rho_s"], path, &format!("materials[{i}].rho_s"))?,
            beta: num(&m["beta"], path, &format!("materials[{i}].beta"))?,
        };
        if w.rho_d.iter().chain(&w.rho_s).any(|&x| x < 0.0) || !(w.beta > 0.0) {
            bail!(
                "{}: materials[{i}]: ρ must be ≥ 0 and β > 0",
                path.display()
            );
        }
        out.push(w);
    }
    Ok((model, out))
}

/// A file in the `lights.json` format: `{"lights": [{"position": [x,y,z] | null,
/// "direction": [x,y,z], "intensity": [r,g,b] | null, ...}]}` in the capture camera's
/// frame. A light with a position is a point light (intensity in radiance·length²), one
/// without is distant (irradiance); a missing intensity (no gray card) is 1, as the fit took it.
pub fn read_lights(path: &Path) -> anyhow::Result<Vec<LightSource>> {
    let v = read_json(path)?;
    let list = v["lights"]
        .as_array()
        .filter(|a| !a.is_empty())
        .with_context(|| format!("{}: lights: missing or empty", path.display()))?;
    let mut out = Vec::new();
    for (i, l) in list.iter().enumerate() {
        let intensity = match &l["intensity"] {
            Value::Null => [1.0; 3],
            x => vec3(x, path, &format!("lights[{i}].intensity"))?,
        };
        if intensity.iter().any(|&x| x < 0.0) {
            bail!("{}: lights[{i}].intensity: negative", path.display());
        }
        let light = match &l["position"] {
            Value::Null => {
                let d = vec3(&l["direction"], path, &format!("lights[{i}].direction"))?;
                let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                if !(n > 0.0) {
                    bail!("{}: lights[{i}].direction: zero", path.display());
                }
                LightSource::Directional {
                    direction: d.map(|x| x / n),
                    irradiance: intensity,
                }
            }
            p => LightSource::Point {
                position: vec3(p, path, &format!("lights[{i}].position"))?,
                intensity,
            },
        };
        out.push(light);
    }
    Ok(out)
}

/// `scene.json`: the capture camera and the captured sphere.
pub fn read_scene(path: &Path) -> anyhow::Result<CaptureGeometry> {
    let v = read_json(path)?;
    let cam = &v["camera"];
    let dim = |f: &str| -> anyhow::Result<u32> {
        let x = cam[f]
            .as_u64()
            .filter(|&x| x > 0 && x <= u32::MAX as u64)
            .with_context(|| format!("{}: camera.{f}: not a positive integer", path.display()))?;
        Ok(x as u32)
    };
    let (width, height) = (dim("width")?, dim("height")?);
    let camera = match cam["model"].as_str() {
        Some("orthographic") => Camera::Orthographic,
        Some("pinhole") => {
            let f = |k: &str| num(&cam[k], path, &format!("camera.{k}"));
            let mut dist = [0.0; 5];
            if let Some(d) = cam["dist"].as_array() {
                if d.len() != 5 {
                    bail!(
                        "{}: camera.dist: needs 5 numbers (k1 k2 p1 p2 k3)",
                        path.display()
                    );
                }
                for (i, x) in d.iter().enumerate() {
                    dist[i] = num(x, path, &format!("camera.dist[{i}]"))?;
                }
            }
            let k = Intrinsics {
                fx: f("fx")?,
                fy: f("fy")?,
                cx: f("cx")?,
                cy: f("cy")?,
                dist,
            };
            if !(k.fx > 0.0 && k.fy > 0.0) {
                bail!("{}: camera.fx, fy: must be positive", path.display());
            }
            Camera::Pinhole(k)
        }
        _ => bail!(
            "{}: camera.model: must be \"pinhole\" or \"orthographic\"",
            path.display()
        ),
    };
    let t = &v["target"];
    let sphere = Sphere {
        center: vec3(&t["center"], path, "target.center")?,
        radius: num(&t["radius"], path, "target.radius")?,
    };
    if !(sphere.radius > 0.0) {
        bail!("{}: target.radius: must be positive", path.display());
    }
    Ok(CaptureGeometry {
        camera,
        width,
        height,
        sphere,
    })
}
