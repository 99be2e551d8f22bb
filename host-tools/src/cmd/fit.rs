//! `spherefit fit --photometric DIR --out OUT`: geometry and the fit on a photometric set
//! (DiLiGenT layout: orthographic view, distant lights of known direction and intensity).
//!
//! Observations are the linear images divided by their row of `light_intensities.txt`, in
//! full-scale units (code / max code); each light is then a distant light of irradiance 1.
//! Clipped samples (top code in any channel) are not used. `--holdout odd` fits on the 1st,
//! 3rd, … lights of `filenames.txt` and reports the relative RMSE on the 2nd, 4th, … in
//! `residuals.json` (`holdout_relative_rmse`): `sqrt(Σ(pred − obs)² / Σ obs²)` over held-out
//! (pixel, light, channel) samples that are lit (n·l > 0.05) and not clipped.

use std::path::PathBuf;

use anyhow::Context;
use clap::ValueEnum;
use spherefit::fit::{
    holdout_relative_rmse, FitConfig, Fitter, LightSource, Model, SurfacePoint, MAX_MATERIALS,
};
use spherefit_board::session::{describe_selection, selection_json};
use spherefit_board::storage::{write_outputs, FitUpdate, FitUpdateKind, OutputLayout};

use crate::photometric;

/// Reflectance model on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModelArg {
    /// Isotropic Ward (ρd, ρs, β per material).
    Ward,
    /// Lambertian (ρd only).
    Lambert,
}

/// Which lights to hold out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Holdout {
    /// Fit on every light.
    None,
    /// Hold out the 2nd, 4th, … lights of filenames.txt.
    Odd,
}

/// `--materials`: a fixed K, or `auto` (K chosen by held-out-light error).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MaterialsArg {
    /// K chosen from the data ([`Fitter::select_materials`]).
    Auto,
    /// This K.
    Fixed(usize),
}

impl std::str::FromStr for MaterialsArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "auto" {
            return Ok(MaterialsArg::Auto);
        }
        match s.parse::<usize>() {
            Ok(k) if (1..=MAX_MATERIALS).contains(&k) => Ok(MaterialsArg::Fixed(k)),
            _ => Err(format!(
                "`{s}` is neither `auto` nor a number of materials in 1..={MAX_MATERIALS}"
            )),
        }
    }
}

impl std::fmt::Display for MaterialsArg {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MaterialsArg::Auto => write!(f, "auto"),
            MaterialsArg::Fixed(k) => write!(f, "{k}"),
        }
    }
}

/// Arguments of `spherefit fit`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// A DiLiGenT-layout directory: filenames.txt, light_directions.txt,
    /// light_intensities.txt, optional mask.png (not used to find the sphere), 16-bit PNGs.
    #[arg(long)]
    pub photometric: PathBuf,
    /// Output directory: geometry.json, normals.exr, material.json, weights.exr/png,
    /// reference-spheres/, restored/, residuals.json, fit-history.json (the one batch update).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of materials K (1..=8), or `auto`: K in 1..=4 chosen by held-out-light
    /// error over 3 folds of the fitted lights, each fold fitted exactly as the final fit;
    /// a larger K must lower it by more than 5% and keep every material inside the energy
    /// bound (rho_d + rho_s <= 1 per channel), and the sweep stops at the first K that does
    /// not. The scores are printed and written to materials-selection.json.
    #[arg(long, default_value_t = MaterialsArg::Auto)]
    pub materials: MaterialsArg,
    /// Reflectance model.
    #[arg(long, value_enum, default_value_t = ModelArg::Ward)]
    pub model: ModelArg,
    /// Lights held out of the fit and scored.
    #[arg(long, value_enum, default_value_t = Holdout::None)]
    pub holdout: Holdout,
}

/// Runs `spherefit fit`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let set = photometric::load(&args.photometric)?;
    let geo = photometric::geometry(&set)?;
    photometric::write_geometry(&args.out, &geo)?;
    println!(
        "sphere: centre ({:.3}, {:.3}) px, radius {:.3} px",
        geo.circle.cx, geo.circle.cy, geo.circle.r
    );
    let (mut pixels, mut points) = (Vec::new(), Vec::new());
    for (i, n) in geo.normals.iter().enumerate() {
        if let Some(n) = n {
            pixels.push(i);
            points.push(SurfacePoint {
                normal: *n,
                view: [0.0, 0.0, 1.0],
                position: [0.0; 3],
            });
        }
    }
    let config = FitConfig {
        materials: match args.materials {
            MaterialsArg::Fixed(k) => k,
            MaterialsArg::Auto => 1,
        },
        select: match args.materials {
            MaterialsArg::Fixed(_) => None,
            MaterialsArg::Auto => FitConfig::default().select,
        },
        model: match args.model {
            ModelArg::Ward => Model::Ward,
            ModelArg::Lambert => Model::Lambert,
        },
        ..FitConfig::default()
    };
    let mut fitter = Fitter::new(config, points).context("setting up the fit")?;
    let (mut held_lights, mut held_obs, mut held_valid) = (Vec::new(), Vec::new(), Vec::new());
    for j in 0..set.files.len() {
        let img = set.image(j)?;
        let inten = set.intensities[j];
        let obs: Vec<[f32; 3]> = pixels
            .iter()
            .map(|&p| std::array::from_fn(|c| img.rgb[p][c] / 65535.0 / inten[c] as f32))
            .collect();
        let valid: Vec<bool> = pixels.iter().map(|&p| img.valid[p]).collect();
        let light = LightSource::Directional {
            direction: set.directions[j],
            irradiance: [1.0; 3],
        };
        let held = args.holdout == Holdout::Odd && j % 2 == 1;
        if held {
            held_lights.push(light);
            held_obs.push(obs);
            held_valid.push(valid);
        } else {
            fitter
                .push_light(light, &obs, &valid)
                .with_context(|| format!("light {} ({})", j + 1, set.files[j].display()))?;
        }
    }
    let (mut fitter, selection) = match fitter.config().select {
        None => (fitter, None),
        Some(opts) => {
            let sel = fitter
                .select_materials(&opts)
                .context("choosing the number of materials (--materials auto)")?;
            print!("{}", describe_selection(&sel));
            (fitter.with_materials(sel.chosen)?, Some(sel))
        }
    };
    let est = fitter.refit().context("fitting")?;
    println!(
        "fit: K={}, {} lights, objective {:.6e}, {} alternations, {} LM steps",
        est.materials.len(),
        est.lights,
        est.objective,
        est.iterations,
        est.lm_iterations
    );
    let obs_refs: Vec<&[[f32; 3]]> = held_obs.iter().map(|o| o.as_slice()).collect();
    let valid_refs: Vec<&[bool]> = held_valid.iter().map(|v| v.as_slice()).collect();
    let holdout = (!held_lights.is_empty())
        .then(|| holdout_relative_rmse(&fitter, &held_lights, &obs_refs, &valid_refs))
        .flatten();
    if let Some(h) = holdout {
        println!(
            "held-out relative RMSE ({} lights): {h:.4}",
            held_lights.len()
        );
    }
    write_outputs(
        &args.out,
        &fitter,
        &OutputLayout {
            width: geo.width as usize,
            height: geo.height as usize,
            pixels: &pixels,
            holdout_relative_rmse: holdout,
            camera: spherefit::geometry::Camera::Orthographic,
            target: spherefit::geometry::sphere_from_circle(
                &spherefit::geometry::Camera::Orthographic,
                &geo.circle,
                1.0,
            ),
            balls: &[],
            card: None,
        },
    )?;
    // One batch fit of every fitted light: its history is that one update (no light was
    // predicted before it was fitted; `--holdout` scores held-out lights instead).
    if let Some(e) = fitter.estimate() {
        spherefit_board::storage::write_fit_history(
            &args.out.join("fit-history.json"),
            &[FitUpdate {
                light: e.lights.saturating_sub(1),
                kind: FitUpdateKind::Batch,
                lights: e.lights,
                held_out_relative_rmse: None,
                objective: Some(e.objective),
                iterations: e.iterations,
                convergence: e.convergence.clone(),
            }],
        )?;
    }
    // The fitted lights, as a result's lights.json: distant, in the set's normalised units.
    let lights: Vec<serde_json::Value> = (0..set.files.len())
        .filter(|j| !(args.holdout == Holdout::Odd && j % 2 == 1))
        .map(|j| {
            serde_json::json!({
                "direction": set.directions[j],
                "position": null,
                "intensity": [1.0, 1.0, 1.0],
                "file": set.files[j].file_name().map(|f| f.to_string_lossy().into_owned()),
            })
        })
        .collect();
    spherefit_board::storage::write_json(
        &args.out.join("lights.json"),
        &serde_json::json!({ "lights": lights }),
    )?;
    if let Some(sel) = &selection {
        spherefit_board::storage::write_json(
            &args.out.join("materials-selection.json"),
            &selection_json(sel),
        )?;
    }
    println!("outputs in {}", args.out.display());
    Ok(())
}
