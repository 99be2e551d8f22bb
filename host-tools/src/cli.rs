//! Command-line interface.
use clap::{Parser, Subcommand};

/// spherefit: relightable textures (Ward BRDFs + material weight map) from reference spheres.
#[derive(Parser, Debug)]
#[command(name = "spherefit", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Render a synthetic recording with known truth.
    Synth(crate::synth::SynthArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Synth(a) => crate::synth::run(&a),
    }
}
