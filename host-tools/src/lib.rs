//! spherefit desktop tools: the subcommands of the `spherefit` binary.
pub mod calib;
pub mod cli;
pub mod lightscmd;
pub mod outputs;
pub mod photometric;
pub mod replaycmd;
pub mod synth;
