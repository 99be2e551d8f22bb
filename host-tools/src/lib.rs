//! spherefit desktop tools: the subcommands of the `spherefit` binary (`cmd`, dispatched by
//! `cli`) and the libraries they share.
pub mod calib;
pub mod cli;
pub mod cmd;
pub mod photometric;
pub mod render;
pub mod report;
pub mod result;
pub mod shade;
pub mod synth;
pub mod texture;
