//! spherefit desktop tools: the subcommands of the `spherefit` binary.
pub mod calib;
pub mod cli;
pub mod democmd;
pub mod export;
pub mod fitcmd;
pub mod hdrcmd;
pub mod lightscmd;
pub mod photometric;
pub mod render;
pub mod replaycmd;
pub mod report;
pub mod synth;
