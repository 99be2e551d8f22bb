//! `spherefit synth --scene stripes|marble|FILE.toml --out DIR`: renders a recording with
//! known truth ([`crate::synth`]: the scene, the renderer and the writer) into `DIR`, the
//! truth into `DIR/truth/`.

use std::path::{Path, PathBuf};

use anyhow::bail;

use crate::synth::{label, render, write, Preset, Scene};

/// `spherefit synth` arguments.
#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// `stripes`, `marble`, or a scene file (TOML, see docs/synth.md).
    #[arg(long)]
    pub scene: String,
    /// Output directory (the recording; the truth goes in DIR/truth/).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of light positions (overrides the scene).
    #[arg(long)]
    pub lights: Option<usize>,
    /// Sensor-noise seed (overrides the scene).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Exposures per light position (overrides the scene), from its shortest exposure up by
    /// its exposure ratios in turn, repeated as needed.
    #[arg(long)]
    pub exposures: Option<usize>,
}

/// Resolves `--scene` and the overrides into a validated scene.
pub fn scene_of(args: &Args) -> anyhow::Result<Scene> {
    let mut scene = match args.scene.as_str() {
        "stripes" => Scene::preset(Preset::Stripes),
        "marble" => Scene::preset(Preset::Marble),
        file => {
            let p = Path::new(file);
            if !p.exists() {
                bail!("--scene {file:?}: not `stripes`, `marble` or an existing scene file");
            }
            Scene::from_toml_file(p).map_err(anyhow::Error::msg)?
        }
    };
    if let Some(n) = args.lights {
        if n == 0 || n > 99 {
            bail!("--lights {n}: must be 1..=99");
        }
        scene.set_light_count(n);
    }
    if let Some(n) = args.exposures {
        if n == 0 || n > 16 {
            bail!("--exposures {n}: must be 1..=16");
        }
        scene.exposures.count = n;
    }
    if let Some(s) = args.seed {
        scene.seed = s;
    }
    scene.validate().map_err(anyhow::Error::msg)?;
    Ok(scene)
}

/// Runs `spherefit synth`.
pub fn run(args: &Args) -> anyhow::Result<()> {
    let scene = scene_of(args)?;
    let r = render(&scene, scene.seed);
    write(&scene, &r, &args.out)?;
    let t = &r.truth;
    println!(
        "synth: {} light positions x {} exposures, {}x{} px -> {}",
        r.frames.len(),
        scene.exposures.count,
        scene.camera.width,
        scene.camera.height,
        args.out.display()
    );
    println!(
        "target: circle ({:.2}, {:.2}) r {:.2} px; {} target pixels",
        t.target.outline.cx,
        t.target.outline.cy,
        t.target.outline.r,
        t.labels.iter().filter(|&&l| l == label::TARGET).count()
    );
    Ok(())
}
