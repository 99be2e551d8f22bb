//! `spherefit-rig`: the headless appliance. Parses the command line, installs the SIGTERM
//! flag and hands over to [`spherefit_board::app::run`]; exit status 0 when the session
//! completed or was stopped cleanly (SIGTERM/`abort`: resume with `--resume`), 1 on an error.
#![forbid(unsafe_code)]

use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::Parser;
use spherefit_board::app::{self, Hooks, OneLine, RigArgs, RigError};
use spherefit_board::session::Outcome;

fn run() -> Result<(), RigError> {
    let args = RigArgs::parse();
    let stop = Arc::new(AtomicBool::new(false));
    app::register_sigterm(&stop)?;
    let hooks = Hooks {
        stop: Some(stop),
        ..Hooks::default()
    };
    let report = app::run_with(&args, hooks)?;
    match report.outcome {
        Outcome::Completed => eprintln!(
            "spherefit-rig: session complete: {} positions in {}, results in {}",
            report.committed,
            report.recording.display(),
            report.out.display()
        ),
        Outcome::Aborted { next } => eprintln!(
            "spherefit-rig: stopped before position {next} of {}; {} committed in {}; continue with --resume",
            report.planned,
            report.committed,
            report.recording.display()
        ),
    }
    Ok(())
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("spherefit-rig: {}", OneLine(&e));
            ExitCode::FAILURE
        }
    }
}
