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
    /// Run the pipeline over a recording (HDR per light, lights, fit) and write OUT/.
    Replay(crate::replaycmd::ReplayArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Replay(a) => crate::replaycmd::run(&a),
    }
}
