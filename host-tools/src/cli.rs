//! Command-line interface: the subcommands and their one-line descriptions; each
//! subcommand's options and work are in `crate::cmd::<name>`.
use clap::{Parser, Subcommand};

use crate::cmd;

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
    ///
    /// Without --linear the response is recovered per channel (Debevec–Malik). Codes at or
    /// below a channel's detected floor (black, or a film's fog), and the clipped code, get
    /// weight 0; a pixel with no usable exposure in some channel is invalid (radiance 0).
    Hdr(cmd::hdr::Args),
    /// The main job on a built-in default: synthesise a scene, replay it, print what was
    /// recovered against the truth.
    Demo(cmd::demo::Args),
    /// A result for a person: an HTML page (--html), and/or a comparison with a synthetic truth (--truth).
    Report(cmd::report::Args),
    /// Geometry and fit on a photometric set (DiLiGenT layout).
    Fit(cmd::fit::Args),
    /// Run the pipeline over a recording (HDR per light, lights, fit) and write OUT/.
    Replay(cmd::replay::Args),
    /// Light directions from one mirror ball under distant lights (orthographic view).
    Lights(cmd::lights::Args),
    /// Render a synthetic recording with known truth.
    Synth(cmd::synth::Args),
    /// Unwrap a result's weight map into a square UV texture (EXR + PNG preview).
    Texture(cmd::texture::Args),
    /// Render a result's material under any lights: on the captured sphere, or on a mesh.
    Render(cmd::render::Args),
    /// Export a result's material to glTF 2.0, Mitsuba 3 or MaterialX, converted, with the
    /// conversion's error measured (DIR/export-report.json).
    ///
    /// The scene options are `spherefit render`'s, with the same meaning and defaults; an
    /// export is one scene, so it holds every light at once (render's one image per light
    /// sums to it), and without --mesh the captured sphere is exported as a mesh (the cube
    /// sphere carrying the texture), seen from the capture camera.
    Export(cmd::export::Args),
}

/// Runs the chosen subcommand.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Hdr(a) => cmd::hdr::run(&a),
        Command::Demo(a) => cmd::demo::run(&a),
        Command::Report(a) => cmd::report::run(&a),
        Command::Fit(a) => cmd::fit::run(&a),
        Command::Replay(a) => cmd::replay::run(&a),
        Command::Lights(a) => cmd::lights::run(&a),
        Command::Synth(a) => cmd::synth::run(&a),
        Command::Texture(a) => cmd::texture::run(&a),
        Command::Render(a) => cmd::render::run(&a),
        Command::Export(a) => cmd::export::run(&a),
    }
}
