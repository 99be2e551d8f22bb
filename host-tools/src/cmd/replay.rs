//! `spherefit replay DIR --out OUT`: runs the pipeline over a recording, with the
//! recording's replay devices plugged in where the rig plugs in its camera and arm.
//!
//! `--calib FILE` replaces the intrinsics of the recording's header with an OpenCV
//! calibration file's ([`crate::calib`]): a lab calibrates its camera with OpenCV (or
//! Bouguet's toolbox, which OpenCV follows), often after the capture, and replays with it.

use std::io::IsTerminal;
use std::path::PathBuf;

use anyhow::Context;
use spherefit_board::session::{Event, Observer};
use spherefit_board::session::{NoJournal, Outcome, Pipeline, Plan, ResponsePlan};
use spherefit_board::storage::replay;
use spherefit_board::storage::Intrinsics;

/// Arguments of `spherefit replay`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Recording directory (with manifest.json), as the rig or `spherefit synth` wrote it.
    pub recording: PathBuf,
    /// Output directory (created; outputs an earlier run left there are removed first, so
    /// every output present afterwards is this run's; a recording directory is refused).
    #[arg(long)]
    pub out: PathBuf,
    /// Camera response: `recover` (Debevec–Malik from the first bracket), `linear`, or
    /// `auto` (recover for ≤ 10-bit codes, linear above).
    #[arg(long, default_value = "auto")]
    pub response: String,
    /// Smoothness λ for response recovery, as for 50 samples (it is scaled by
    /// √(samples / 50)).
    #[arg(long, value_name = "L", default_value_t = spherefit_board::session::DEFAULT_LAMBDA)]
    pub lambda: f64,
    /// OpenCV calibration file (YAML or JSON with `camera_matrix` and
    /// `distortion_coefficients`, as `calibrateCamera` writes them): its pinhole intrinsics
    /// and distortion replace the recording header's. A file that names another
    /// `image_width`/`image_height` than the recording's is refused.
    #[arg(long, value_name = "FILE")]
    pub calib: Option<PathBuf>,
    /// Number of materials K (1..=8), or `auto`: the incremental updates fit K = 2 and,
    /// after the last position, K in 1..=4 is chosen by held-out-light error over 3 folds
    /// of the lights (each fold fitted as the final fit; a larger K must lower it by more
    /// than 5%, and, when the gray card gives the light intensities, keep rho_d + rho_s <= 1
    /// per channel; the sweep stops at the first K that does not), then fitted once more
    /// from scratch on every light. The scores are printed and written to
    /// materials-selection.json. The rig uses `[session] materials` (default `auto`).
    #[arg(long, default_value_t = crate::cmd::fit::MaterialsArg::Auto)]
    pub materials: crate::cmd::fit::MaterialsArg,
}

/// Prints each estimate as a `key=value` line on stdout (the sequence the rig's console
/// shows) and drives a progress bar on stderr when stderr is a terminal.
pub struct Reporter {
    bar: Option<indicatif::ProgressBar>,
}

impl Reporter {
    /// A reporter for `positions × exposures` frames.
    pub fn new(total_frames: u64) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = indicatif::ProgressBar::new(total_frames);
            b.set_style(
                indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames {msg}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        });
        Reporter { bar }
    }

    fn line(&self, s: String) {
        match &self.bar {
            Some(b) => b.println(s),
            None => println!("{s}"),
        }
    }
}

impl Observer for Reporter {
    fn event(&mut self, event: &Event<'_>) {
        match event {
            Event::Exposure { .. } => {
                if let Some(b) = &self.bar {
                    b.inc(1);
                }
            }
            Event::Position { k, n, .. } => {
                if let Some(b) = &self.bar {
                    b.set_message(format!("light {}/{n}", k + 1));
                }
            }
            Event::Fit {
                k,
                n,
                objective,
                iterations,
            } => self.line(format!(
                "light={}/{n} objective={objective:.6e} iterations={iterations}",
                k + 1
            )),
            Event::Plan(p) => self.line(format!("plan={p:?}")),
            Event::Warning(w) => self.line(format!("warning={w:?}")),
            _ => {}
        }
    }
}

impl Drop for Reporter {
    fn drop(&mut self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

/// Parses `--response` and checks `--lambda`.
pub fn response_plan(name: &str, lambda: f64, bit_depth: u8) -> anyhow::Result<ResponsePlan> {
    if !(lambda.is_finite() && lambda >= 0.0) {
        anyhow::bail!("--lambda {lambda}: must be finite and >= 0");
    }
    Ok(match name {
        "auto" => match ResponsePlan::default_for(bit_depth) {
            ResponsePlan::Recover { samples, .. } => ResponsePlan::Recover { lambda, samples },
            other => other,
        },
        "linear" => ResponsePlan::Linear,
        "recover" => ResponsePlan::Recover {
            lambda,
            samples: spherefit_board::session::DEFAULT_SAMPLES,
        },
        other => anyhow::bail!("--response {other:?}: expected auto, linear or recover"),
    })
}

/// Runs `spherefit replay`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let (mut camera, mut arm, manifest) = replay::open(&args.recording)?;
    if manifest.positions.is_empty() {
        anyhow::bail!(
            "{}: the recording has no committed light positions",
            args.recording.display()
        );
    }
    let mut header = manifest.header.clone();
    if let Some(path) = &args.calib {
        let k = crate::calib::for_image(path, header.camera.width, header.camera.height)?;
        println!(
            "intrinsics from {}: fx {} fy {} cx {} cy {} dist {:?}",
            path.display(),
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            k.dist
        );
        header.intrinsics = Some(Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            dist: k.dist,
        });
    }
    // A fixed plan replays the recorded positions; an adaptive one (`header.plan`) opens
    // with its opening positions and chooses the rest again, which the replay devices
    // check against the recording position by position.
    let (mut positions, exposures_s) = replay::plan_of(&manifest);
    let recorded = positions.len();
    if let Some(a) = &manifest.header.plan {
        positions = a.opening.clone();
    }
    let plan = Plan {
        adaptive: manifest.header.plan.clone(),
        response: response_plan(
            &args.response,
            args.lambda,
            manifest.header.camera.bit_depth,
        )?,
        positions,
        exposures_s,
        fit: match args.materials {
            crate::cmd::fit::MaterialsArg::Auto => spherefit::fit::FitConfig::default(),
            crate::cmd::fit::MaterialsArg::Fixed(k) => spherefit::fit::FitConfig {
                materials: k,
                select: None,
                ..spherefit::fit::FitConfig::default()
            },
        },
    };
    let frames = (recorded * plan.exposures_s.len()) as u64;
    let mut pipeline = Pipeline::new(header, plan, &args.out)
        .with_context(|| format!("output directory {}", args.out.display()))?;
    let mut reporter = Reporter::new(frames);
    pipeline.home(&mut arm, &mut reporter)?;
    let ran = pipeline.run_to(
        recorded,
        &mut camera,
        &mut arm,
        &mut NoJournal,
        &mut reporter,
    )?;
    let ran = match ran {
        Outcome::Completed => pipeline.close("the recording ends", &mut reporter)?,
        other => other,
    };
    let material = match ran {
        Outcome::Completed => true,
        Outcome::NoMaterial => false,
        Outcome::Aborted { next } => anyhow::bail!("replay stopped at position {next}"),
    };
    drop(reporter);
    println!(
        "replayed {} positions from {} into {}",
        pipeline.processed(),
        args.recording.display(),
        args.out.display()
    );
    if let Some(sel) = pipeline.selection() {
        print!("{}", spherefit_board::session::describe_selection(sel));
    }
    let (kept, obs) = pipeline.kept_bytes();
    let mib = |b: usize| b as f64 / (1024.0 * 1024.0);
    println!(
        "kept for the lights: observations {obs} B ({:.1} MiB, 13 B per sample), frames {kept} B ({:.1} MiB)",
        mib(obs),
        mib(kept)
    );
    if !material {
        println!("no material was made: the layout (sphere, balls) was never found, so nothing was fitted");
    }
    if pipeline.processed() < recorded {
        anyhow::bail!(
            "the adaptive plan stopped after {} of the recording's {recorded} positions: its choices differ from the recording's (outputs written for the {} positions replayed)",
            pipeline.processed(),
            pipeline.processed()
        );
    }
    Ok(())
}
