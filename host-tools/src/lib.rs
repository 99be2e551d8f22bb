//! spherefit desktop tools: the subcommands of the `spherefit` binary.
pub mod cli;
pub mod hdrcmd;
