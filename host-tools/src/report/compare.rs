//! Compares what a replay recovered (`OUT/`) with the truth a synthetic recording carries
//! (`DIR/truth/`): materials (matched by weight map), weight maps, lights.

use std::path::Path;

use anyhow::{bail, Context};
use serde_json::Value;
use spherefit_board::storage::imageio;

/// One material, truth against recovered.
#[derive(Debug, Clone)]
pub struct MaterialMatch {
    /// Truth ρd, ρs, β.
    pub truth: Params,
    /// Recovered ρd, ρs, β.
    pub got: Params,
    /// Index of the recovered material matched to this truth material.
    pub index: usize,
    /// RMSE of the recovered weight map against the truth's, over pixels valid in both.
    pub weight_rmse: f64,
}

impl MaterialMatch {
    /// Largest relative error of ρd over the channels.
    pub fn rho_d_rel(&self) -> f64 {
        max_rel(self.got.0, self.truth.0)
    }
    /// Largest relative error of ρs over the channels.
    pub fn rho_s_rel(&self) -> f64 {
        max_rel(self.got.1, self.truth.1)
    }
    /// Relative error of β.
    pub fn beta_rel(&self) -> f64 {
        (self.got.2 - self.truth.2).abs() / self.truth.2
    }
}

fn max_rel(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3)
        .map(|c| (a[c] - b[c]).abs() / b[c].abs().max(1e-12))
        .fold(0.0, f64::max)
}

/// One light, truth against recovered.
#[derive(Debug, Clone)]
pub struct LightMatch {
    /// |p − p_true| / |p_true − target centre|.
    pub position_rel: Option<f64>,
    /// Largest relative intensity error over the channels, after removing one scale per
    /// channel common to all lights (a recovered camera response fixes radiance only up to
    /// such a scale: ρ stays absolute because the gray card is measured in the same units).
    pub intensity_rel: Option<f64>,
}

/// The whole comparison.
#[derive(Debug, Clone)]
pub struct Comparison {
    /// Per truth material.
    pub materials: Vec<MaterialMatch>,
    /// Per light.
    pub lights: Vec<LightMatch>,
}

fn json(path: &Path) -> anyhow::Result<Value> {
    let text = std::fs::read_to_string(path).with_context(|| format!("{}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{}", path.display()))
}

fn v3(v: &Value, what: &str) -> anyhow::Result<[f64; 3]> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 3)
        .with_context(|| format!("{what}: not a 3-vector"))?;
    let mut out = [0.0; 3];
    for (o, x) in out.iter_mut().zip(a) {
        *o = x
            .as_f64()
            .with_context(|| format!("{what}: not a number"))?;
    }
    Ok(out)
}

/// ρd, ρs, β of one material.
pub type Params = ([f64; 3], [f64; 3], f64);

fn materials(path: &Path) -> anyhow::Result<Vec<Params>> {
    let v = json(path)?;
    let list = v["materials"]
        .as_array()
        .with_context(|| format!("{}: no materials", path.display()))?;
    list.iter()
        .map(|m| {
            Ok((
                v3(&m["rho_d"], "rho_d")?,
                v3(&m["rho_s"], "rho_s")?,
                m["beta"].as_f64().context("beta")?,
            ))
        })
        .collect()
}

fn weights(path: &Path) -> anyhow::Result<(Vec<Vec<f32>>, Vec<f32>)> {
    let (_, _, ch) = imageio::read_exr_channels(path)?;
    let get = |name: &str| ch.iter().find(|(n, _)| n == name).map(|(_, v)| v.clone());
    let valid = get("valid").with_context(|| format!("{}: no valid channel", path.display()))?;
    let mut maps = Vec::new();
    while let Some(m) = get(&format!("m{}", maps.len())) {
        maps.push(m);
    }
    Ok((maps, valid))
}

/// Compares `out` (a replay's output directory) with `truth` (a synthetic recording's
/// `truth/` directory).
pub fn compare(truth: &Path, out: &Path) -> anyhow::Result<Comparison> {
    let tm = materials(&truth.join("material.json"))?;
    let gm = materials(&out.join("material.json"))?;
    if tm.len() != gm.len() {
        bail!("{} truth materials, {} recovered", tm.len(), gm.len());
    }
    let (tw, tvalid) = weights(&truth.join("weights.exr"))?;
    let (gw, gvalid) = weights(&out.join("weights.exr"))?;
    let both: Vec<usize> = (0..tvalid.len())
        .filter(|&i| tvalid[i] > 0.5 && gvalid.get(i).is_some_and(|&v| v > 0.5))
        .collect();
    if both.is_empty() {
        bail!("no pixel is valid in both weight maps");
    }
    let rmse = |a: &[f32], b: &[f32]| {
        (both
            .iter()
            .map(|&i| (a[i] as f64 - b[i] as f64).powi(2))
            .sum::<f64>()
            / both.len() as f64)
            .sqrt()
    };
    // Material order: the permutation with the smallest total weight RMSE.
    let k = tm.len();
    let mut best: Option<(f64, Vec<usize>)> = None;
    for perm in permutations(k) {
        let total: f64 = (0..k).map(|m| rmse(&tw[m], &gw[perm[m]])).sum();
        if best.as_ref().is_none_or(|(b, _)| total < *b) {
            best = Some((total, perm));
        }
    }
    let perm = best.map(|(_, p)| p).unwrap_or_default();
    let materials = (0..k)
        .map(|m| MaterialMatch {
            truth: tm[m],
            got: gm[perm[m]],
            index: perm[m],
            weight_rmse: rmse(&tw[m], &gw[perm[m]]),
        })
        .collect();

    let tl = json(&truth.join("lights.json"))?;
    let gl = json(&out.join("lights.json"))?;
    let (tl, gl) = (
        tl["lights"].as_array().cloned().unwrap_or_default(),
        gl["lights"].as_array().cloned().unwrap_or_default(),
    );
    let pairs: Vec<(&Value, &Value)> = tl.iter().zip(&gl).collect();
    let intensities: Vec<Option<([f64; 3], [f64; 3])>> = pairs
        .iter()
        .map(
            |(t, g)| match (v3(&t["intensity"], "i"), v3(&g["intensity"], "i")) {
                (Ok(a), Ok(b)) => Some((a, b)),
                _ => None,
            },
        )
        .collect();
    let scale: [f64; 3] = std::array::from_fn(|c| {
        let mut r: Vec<f64> = intensities
            .iter()
            .flatten()
            .map(|(a, b)| b[c] / a[c])
            .collect();
        r.sort_by(f64::total_cmp);
        r.get(r.len() / 2).copied().unwrap_or(1.0)
    });
    let lights = pairs
        .iter()
        .zip(&intensities)
        .map(|((t, g), int)| {
            let dist = t["distance_mm"].as_f64();
            let position_rel = match (v3(&t["position"], "p"), v3(&g["position"], "p"), dist) {
                (Ok(a), Ok(b), Some(d)) => {
                    Some((0..3).map(|c| (a[c] - b[c]).powi(2)).sum::<f64>().sqrt() / d)
                }
                _ => None,
            };
            let intensity_rel = int.map(|(a, b)| {
                (0..3)
                    .map(|c| (b[c] / (scale[c] * a[c]) - 1.0).abs())
                    .fold(0.0, f64::max)
            });
            LightMatch {
                position_rel,
                intensity_rel,
            }
        })
        .collect();
    Ok(Comparison { materials, lights })
}

fn permutations(k: usize) -> Vec<Vec<usize>> {
    if k == 0 {
        return vec![Vec::new()];
    }
    let mut out = Vec::new();
    for p in permutations(k - 1) {
        for i in 0..=p.len() {
            let mut q = p.clone();
            q.insert(i, k - 1);
            out.push(q);
        }
    }
    out
}

impl std::fmt::Display for Comparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let v = |a: [f64; 3]| format!("[{:.4}, {:.4}, {:.4}]", a[0], a[1], a[2]);
        for (m, mm) in self.materials.iter().enumerate() {
            writeln!(f, "material {m} (recovered #{}):", mm.index)?;
            writeln!(
                f,
                "  rho_d truth {} got {}  max rel err {:.2}%",
                v(mm.truth.0),
                v(mm.got.0),
                100.0 * mm.rho_d_rel()
            )?;
            writeln!(
                f,
                "  rho_s truth {} got {}  max rel err {:.2}%",
                v(mm.truth.1),
                v(mm.got.1),
                100.0 * mm.rho_s_rel()
            )?;
            writeln!(
                f,
                "  beta  truth {:.4} got {:.4}  rel err {:.2}%",
                mm.truth.2,
                mm.got.2,
                100.0 * mm.beta_rel()
            )?;
            writeln!(f, "  weight map RMSE {:.4}", mm.weight_rmse)?;
        }
        for (k, l) in self.lights.iter().enumerate() {
            let pct = |x: Option<f64>| x.map_or("n/a".into(), |x| format!("{:.3}%", 100.0 * x));
            writeln!(
                f,
                "light {k}: position error {} of the light distance, intensity error {} (up to the response scale)",
                pct(l.position_rel),
                pct(l.intensity_rel)
            )?;
        }
        Ok(())
    }
}
