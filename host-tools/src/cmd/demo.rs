//! `spherefit demo`: synthesise a scene, replay it, compare with the truth (the three steps
//! are `spherefit synth`, `spherefit replay` and `spherefit report`).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

use crate::cmd::{replay, synth};

/// Arguments of `spherefit demo`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Working directory: the recording goes to OUT/recording, the results to OUT/result.
    /// Must be empty, missing, or a previous demo's directory (which is then replaced).
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Scene: `stripes`, `marble` or a scene file.
    #[arg(long, default_value = "stripes")]
    pub scene: String,
    /// Light positions.
    #[arg(long)]
    pub lights: Option<usize>,
}

const MARKER: &str = ".spherefit-demo";

/// Clears a previous demo's directory; refuses anything else that is not empty.
fn prepare(out: &Path) -> anyhow::Result<()> {
    if out.exists() {
        let empty = std::fs::read_dir(out)
            .with_context(|| format!("{}", out.display()))?
            .next()
            .is_none();
        if !empty {
            if !out.join(MARKER).exists() {
                bail!(
                    "{}: exists, is not empty and was not made by `spherefit demo`; \
                     choose another --out (nothing was changed)",
                    out.display()
                );
            }
            for sub in ["recording", "result"] {
                let p = out.join(sub);
                if p.exists() {
                    std::fs::remove_dir_all(&p).with_context(|| format!("{}", p.display()))?;
                }
            }
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("{}", out.display()))?;
    std::fs::write(out.join(MARKER), "made by spherefit demo; safe to delete\n")
        .with_context(|| format!("{}", out.display()))?;
    Ok(())
}

/// Runs `spherefit demo`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    prepare(&args.out)?;
    let recording = args.out.join("recording");
    let result = args.out.join("result");
    synth::run(&synth::Args {
        scene: args.scene.clone(),
        out: recording.clone(),
        lights: args.lights,
        seed: None,
        exposures: None,
    })?;
    replay::run(&replay::Args {
        recording: recording.clone(),
        out: result.clone(),
        response: "auto".into(),
        lambda: spherefit_board::session::DEFAULT_LAMBDA,
        calib: None,
    })?;
    let cmp = crate::report::compare(&recording.join("truth"), &result)?;
    println!("\nrecovered vs truth ({}):\n{cmp}", args.scene);
    println!("outputs in {}", result.display());
    Ok(())
}
