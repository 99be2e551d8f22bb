//! Command-line interface.
use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// spherefit: relightable textures (Ward BRDFs + material weight map) from reference spheres.
#[derive(Parser, Debug)]
#[command(name = "spherefit", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// The main job on a built-in default: synthesise a scene, replay it, print what was
    /// recovered against the truth.
    Demo(crate::democmd::DemoArgs),
    /// Compare a replay's outputs with a synthetic recording's truth.
    Report(crate::democmd::ReportArgs),
    /// Run the pipeline over a recording (HDR per light, lights, fit) and write OUT/.
    Replay(crate::replaycmd::ReplayArgs),
    /// Light directions from one mirror ball under distant lights (orthographic view).
    Lights {
        /// PNG marking the ball (non-zero inside).
        #[arg(long)]
        mask: PathBuf,
        /// Output lights.json.
        #[arg(long)]
        out: PathBuf,
        /// One image per light, in order.
        #[arg(required = true)]
        images: Vec<PathBuf>,
    },
    /// Render a synthetic recording with known truth.
    Synth(crate::synth::SynthArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Replay(a) => crate::replaycmd::run(&a),
        Command::Demo(a) => crate::democmd::run_demo(&a),
        Command::Report(a) => crate::democmd::run_report(&a),
        Command::Lights { mask, out, images } => crate::lightscmd::run(&mask, &out, &images),
        Command::Synth(a) => crate::synth::run(&a),
    }
}
