//! `spherefit-rig`: the headless appliance.
fn main() -> std::process::ExitCode {
    eprintln!("spherefit-rig: not built yet");
    std::process::ExitCode::FAILURE
}
