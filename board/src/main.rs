//! `spherefit-rig`: the headless appliance. Parses the command line, installs the SIGTERM
//! flag and hands over to [`spherefit_board::app::run`]; exit status 0 when the session
//! completed or was stopped cleanly (SIGTERM/`abort`: resume with `--resume`), 1 on an error,
//! 3 when every position was recorded but no material was made (the layout was never found;
//! 2 is clap's for a bad command line).
#![forbid(unsafe_code)]

use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::Parser;
use spherefit_board::app::{self, Hooks, OneLine, RigArgs, RigError};
use spherefit_board::session::Outcome;

/// Exit status of a session that recorded everything but made no material.
const EXIT_NO_MATERIAL: u8 = 3;

/// The fit's worker threads (rayon's global pool): one core fewer than the board has, so
/// the step-timing thread and the camera always find a free core while the fit runs during
/// moves (with both cores fitting, the VM test's step timing under its CPU hog went from a
/// median 2 µs to 495 µs off the nominal interval). The fit gives the same bits on any
/// number of threads.
fn fit_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get().saturating_sub(1).max(1))
}

fn run() -> Result<ExitCode, RigError> {
    let args = RigArgs::parse();
    // Only fails if a pool exists already, which nothing here builds before this line.
    let _ = rayon::ThreadPoolBuilder::new()
        .num_threads(fit_threads())
        .build_global();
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
        Outcome::NoMaterial => {
            eprintln!(
                "spherefit-rig: no material was made: the sphere and balls were never found in the frames, so nothing was fitted (no material.json in {}); all {} positions are recorded in {} (check the framing and geometry hints, then `spherefit replay` it)",
                report.out.display(),
                report.committed,
                report.recording.display()
            );
            return Ok(ExitCode::from(EXIT_NO_MATERIAL));
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    match run() {
        Ok(code) => code,
        Err(e) => {
            eprintln!("spherefit-rig: {}", OneLine(&e));
            ExitCode::FAILURE
        }
    }
}
