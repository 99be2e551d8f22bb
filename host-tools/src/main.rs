//! `spherefit`: thin binary; all work is in the library.
use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = spherefit_host::cli::Cli::parse();
    match spherefit_host::cli::run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spherefit: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
