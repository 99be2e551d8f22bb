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
    /// Merge a bracket of 8/16-bit PNGs into an HDR EXR (plus validity) and write the camera response.
    Hdr(crate::hdrcmd::HdrArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Hdr(a) => crate::hdrcmd::run(&a),
    }
}
