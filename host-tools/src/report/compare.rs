//! Compares what a replay recovered (`OUT/`) with the truth a synthetic recording carries
//! (`DIR/truth/`): materials (matched by weight map), weight maps, lights.
//!
//! The weight maps are compared where both are valid, and only if that covers at least
//! [`MIN_COVERAGE`] of the truth's valid pixels: a replay that leaves most of the target
//! without weights is an error, not a small RMSE over the few pixels it kept.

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
    /// How much of the truth's weight map the recovered one covers.
    pub coverage: Coverage,
}

/// The truth's valid weight-map pixels, and how many of them are valid in the recovered map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Coverage {
    /// Pixels valid in the truth's `weights.exr`.
    pub truth_valid: usize,
    /// Of those, the pixels valid in the recovered `weights.exr` too (the weight RMSE's).
    pub both_valid: usize,
}

impl Coverage {
    /// `both_valid / truth_valid`.
    pub fn fraction(&self) -> f64 {
        self.both_valid as f64 / self.truth_valid as f64
    }
}

/// Least fraction of the truth's valid pixels the recovered weight map must cover for
/// [`compare`] to score it (the stripes preset's replay at 1280×960 with 7 lights covers
/// 97.5%: the rest is lit by no position, `weights.exr` `lit` = 0).
pub const MIN_COVERAGE: f64 = 0.95;

fn json(path: &Path) -> anyhow::Result<Value> {
    let text = crate::input::read_text(path)?;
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

/// The maps `m0, m1, …`, the `valid` channel and the size of a `weights.exr`.
type WeightMaps = (Vec<Vec<f32>>, Vec<f32>, (u32, u32));

fn weights(path: &Path) -> anyhow::Result<WeightMaps> {
    let (w, h, ch) = imageio::read_exr_channels(path)?;
    let get = |name: &str| ch.iter().find(|(n, _)| n == name).map(|(_, v)| v.clone());
    let valid = get("valid").with_context(|| format!("{}: no valid channel", path.display()))?;
    let mut maps = Vec::new();
    while let Some(m) = get(&format!("m{}", maps.len())) {
        maps.push(m);
    }
    Ok((maps, valid, (w, h)))
}

/// Compares `out` (a replay's output directory) with `truth` (a synthetic recording's
/// `truth/` directory). Errors if a file is missing or malformed, the material counts or
/// the weight maps' sizes differ, or the recovered map covers less than [`MIN_COVERAGE`]
/// of the truth's valid pixels.
pub fn compare(truth: &Path, out: &Path) -> anyhow::Result<Comparison> {
    let tm = materials(&truth.join("material.json"))?;
    let gm = materials(&out.join("material.json"))?;
    if tm.len() != gm.len() {
        bail!("{} truth materials, {} recovered", tm.len(), gm.len());
    }
    let (t_path, g_path) = (truth.join("weights.exr"), out.join("weights.exr"));
    let (tw, tvalid, t_size) = weights(&t_path)?;
    let (gw, gvalid, g_size) = weights(&g_path)?;
    if t_size != g_size {
        bail!(
            "{} is {}x{}, {} is {}x{}",
            g_path.display(),
            g_size.0,
            g_size.1,
            t_path.display(),
            t_size.0,
            t_size.1
        );
    }
    for (path, maps) in [(&t_path, &tw), (&g_path, &gw)] {
        if maps.len() < tm.len() {
            bail!(
                "{}: {} weight maps (m0, m1, …) for {} materials",
                path.display(),
                maps.len(),
                tm.len()
            );
        }
    }
    let both: Vec<usize> = (0..tvalid.len())
        .filter(|&i| tvalid[i] > 0.5 && gvalid[i] > 0.5)
        .collect();
    let coverage = Coverage {
        truth_valid: tvalid.iter().filter(|&&v| v > 0.5).count(),
        both_valid: both.len(),
    };
    if coverage.truth_valid == 0 {
        bail!("{}: no valid pixel", t_path.display());
    }
    if !(coverage.fraction() >= MIN_COVERAGE) {
        bail!(
            "{}: valid on {} of the truth's {} valid pixels ({:.1}%), under the {:.0}% a comparison needs",
            g_path.display(),
            coverage.both_valid,
            coverage.truth_valid,
            100.0 * coverage.fraction(),
            100.0 * MIN_COVERAGE
        );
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
    Ok(Comparison {
        materials,
        lights,
        coverage,
    })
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
        writeln!(
            f,
            "weight maps compared on {} of the truth's {} valid pixels ({:.2}%)",
            self.coverage.both_valid,
            self.coverage.truth_valid,
            100.0 * self.coverage.fraction()
        )?;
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

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    /// Image size of the fixtures: 10×10, so one pixel is 1% of the map.
    const W: u32 = 10;
    const N: usize = (W * W) as usize;

    type Mat = ([f64; 3], [f64; 3], f64);

    /// Writes material.json, weights.exr (m0.., valid) and lights.json (position,
    /// intensity, distance_mm) into `dir`.
    fn write(dir: &Path, mats: &[Mat], maps: &[Vec<f32>], valid: &[f32], lights: &[[f64; 6]]) {
        let m: Vec<_> = mats
            .iter()
            .map(|(d, s, b)| json!({"rho_d": d, "rho_s": s, "beta": b}))
            .collect();
        std::fs::write(
            dir.join("material.json"),
            json!({ "materials": m }).to_string(),
        )
        .unwrap();
        let names: Vec<String> = (0..maps.len()).map(|m| format!("m{m}")).collect();
        let mut ch: Vec<(&str, &[f32])> = names
            .iter()
            .zip(maps)
            .map(|(n, v)| (n.as_str(), v.as_slice()))
            .collect();
        ch.push(("valid", valid));
        imageio::write_exr_channels(&dir.join("weights.exr"), W, W, &ch).unwrap();
        let l: Vec<_> = lights
            .iter()
            .map(|l| {
                json!({"position": [l[0], l[1], l[2]], "intensity": [l[3], l[4], l[5]],
                       "distance_mm": 800.0})
            })
            .collect();
        std::fs::write(dir.join("lights.json"), json!({ "lights": l }).to_string()).unwrap();
    }

    const MATS: [Mat; 2] = [
        ([0.5, 0.4, 0.3], [0.05; 3], 0.2),
        ([0.1, 0.2, 0.3], [0.1; 3], 0.1),
    ];
    const LIGHTS: [[f64; 6]; 2] = [
        [0.0, 0.0, -700.0, 1e6, 1e6, 1e6],
        [300.0, 0.0, -800.0, 1e6, 2e6, 1e6],
    ];

    /// A truth: left half material 0, right half material 1, all valid.
    fn truth_maps() -> Vec<Vec<f32>> {
        let m0: Vec<f32> = (0..N).map(|i| ((i % 10) < 5) as u8 as f32).collect();
        let m1 = m0.iter().map(|x| 1.0 - x).collect();
        vec![m0, m1]
    }

    fn dirs() -> (tempfile::TempDir, tempfile::TempDir) {
        let (t, o) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        write(t.path(), &MATS, &truth_maps(), &[1.0; N], &LIGHTS);
        (t, o)
    }

    #[test]
    fn a_perfect_recovery_scores_zero_everywhere() {
        let (t, o) = dirs();
        write(o.path(), &MATS, &truth_maps(), &[1.0; N], &LIGHTS);
        let c = compare(t.path(), o.path()).unwrap();
        assert_eq!(
            c.coverage,
            Coverage {
                truth_valid: N,
                both_valid: N
            }
        );
        for (m, mm) in c.materials.iter().enumerate() {
            assert_eq!(mm.index, m);
            assert_eq!(
                (
                    mm.rho_d_rel(),
                    mm.rho_s_rel(),
                    mm.beta_rel(),
                    mm.weight_rmse
                ),
                (0.0, 0.0, 0.0, 0.0)
            );
        }
        for l in &c.lights {
            assert_eq!((l.position_rel, l.intensity_rel), (Some(0.0), Some(0.0)));
        }
    }

    /// Errors of known size: ρ 10% high, β 5% low, every weight 0.1 off, a light 8 mm
    /// off (1% of 800 mm), intensities ×3 (a common scale: no error) with one channel of one
    /// light 10% off the others' scale; the materials swapped in the output.
    #[test]
    fn known_errors_are_measured_and_the_order_matched() {
        let (t, o) = dirs();
        let off: Vec<Mat> = MATS
            .iter()
            .map(|(d, s, b)| (d.map(|x| x * 1.1), s.map(|x| x * 1.1), b * 0.95))
            .rev()
            .collect();
        let maps: Vec<Vec<f32>> = truth_maps()
            .into_iter()
            .rev()
            .map(|m| m.iter().map(|x| x + 0.1).collect())
            .collect();
        let mut lights = LIGHTS.map(|l| [l[0], l[1], l[2], 3.0 * l[3], 3.0 * l[4], 3.0 * l[5]]);
        lights[0][0] += 8.0;
        let mut three = vec![LIGHTS[0], LIGHTS[1], LIGHTS[1]];
        write(t.path(), &MATS, &truth_maps(), &[1.0; N], &three);
        three = vec![lights[0], lights[1], lights[1]];
        three[2][4] *= 1.1;
        write(o.path(), &off, &maps, &[1.0; N], &three);
        let c = compare(t.path(), o.path()).unwrap();
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        for (m, mm) in c.materials.iter().enumerate() {
            assert_eq!(mm.index, 1 - m, "material order");
            assert!(close(mm.rho_d_rel(), 0.1) && close(mm.rho_s_rel(), 0.1));
            assert!(close(mm.beta_rel(), 0.05));
            assert!(close(mm.weight_rmse, 0.1), "{}", mm.weight_rmse);
        }
        assert!(close(c.lights[0].position_rel.unwrap(), 0.01));
        assert_eq!(c.lights[1].position_rel, Some(0.0));
        // Scale per channel = the median ratio over lights (3 in every channel), so light 2's
        // green is 10% off it and the others exact.
        assert!(close(c.lights[0].intensity_rel.unwrap(), 0.0));
        assert!(close(c.lights[1].intensity_rel.unwrap(), 0.0));
        assert!(close(c.lights[2].intensity_rel.unwrap(), 0.1));
    }

    /// The weight RMSE is over the pixels valid in both maps, and the recovered map must
    /// cover 95% of the truth's valid pixels: 95 of 100 passes, 94 fails, naming the file
    /// and the figures; pixels the truth does not count do not count.
    #[test]
    fn coverage_under_95_percent_of_the_truth_is_an_error() {
        let (t, o) = dirs();
        // Invalid pixels carry garbage that must not enter the RMSE.
        let garbage = |k: usize| -> (Vec<Vec<f32>>, Vec<f32>) {
            let valid: Vec<f32> = (0..N).map(|i| (i >= k) as u8 as f32).collect();
            let maps = truth_maps()
                .into_iter()
                .map(|m| {
                    m.iter()
                        .zip(&valid)
                        .map(|(x, v)| if *v > 0.5 { *x } else { 7.0 })
                        .collect()
                })
                .collect();
            (maps, valid)
        };
        let (maps, valid) = garbage(5);
        write(o.path(), &MATS, &maps, &valid, &LIGHTS);
        let c = compare(t.path(), o.path()).unwrap();
        assert_eq!(
            c.coverage,
            Coverage {
                truth_valid: N,
                both_valid: 95
            }
        );
        assert!(c.materials.iter().all(|m| m.weight_rmse == 0.0));
        assert!(c.to_string().contains("95 of the truth's 100 valid pixels"));
        let (maps, valid) = garbage(6);
        write(o.path(), &MATS, &maps, &valid, &LIGHTS);
        let e = compare(t.path(), o.path()).unwrap_err().to_string();
        assert!(
            e.contains("weights.exr") && e.contains("94 of the truth's 100") && e.contains("95%"),
            "{e}"
        );
        // A truth with only 50 valid pixels: the same recovered map covers 44 of them.
        let tvalid: Vec<f32> = (0..N).map(|i| (i < 50) as u8 as f32).collect();
        write(t.path(), &MATS, &truth_maps(), &tvalid, &LIGHTS);
        let e = compare(t.path(), o.path()).unwrap_err().to_string();
        assert!(e.contains("44 of the truth's 50"), "{e}");
    }

    #[test]
    fn mismatched_outputs_are_errors_naming_what_differs() {
        let (t, o) = dirs();
        // One material recovered for two.
        write(o.path(), &MATS[..1], &truth_maps()[..1], &[1.0; N], &LIGHTS);
        let e = compare(t.path(), o.path()).unwrap_err().to_string();
        assert!(e.contains("2 truth materials, 1 recovered"), "{e}");
        // Another image size.
        write(o.path(), &MATS, &truth_maps(), &[1.0; N], &LIGHTS);
        imageio::write_exr_channels(
            &o.path().join("weights.exr"),
            5,
            20,
            &[
                ("m0", &truth_maps()[0]),
                ("m1", &truth_maps()[1]),
                ("valid", &[1.0; N]),
            ],
        )
        .unwrap();
        let e = compare(t.path(), o.path()).unwrap_err().to_string();
        assert!(e.contains("5x20") && e.contains("10x10"), "{e}");
        // No valid channel.
        imageio::write_exr_channels(
            &o.path().join("weights.exr"),
            W,
            W,
            &[("m0", &truth_maps()[0]), ("m1", &truth_maps()[1])],
        )
        .unwrap();
        let e = compare(t.path(), o.path()).unwrap_err().to_string();
        assert!(e.contains("no valid channel"), "{e}");
        // A missing file names it.
        std::fs::remove_file(o.path().join("material.json")).unwrap();
        let e = format!("{:#}", compare(t.path(), o.path()).unwrap_err());
        assert!(e.contains("material.json"), "{e}");
    }
}
