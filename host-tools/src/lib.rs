//! spherefit desktop tools: the subcommands of the `spherefit` binary (`cmd`, dispatched by
//! `cli`) and the libraries they share.

// Comparisons are written `!(x > y)` on purpose throughout: a NaN must fail them.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
pub mod calib;
pub mod cli;
pub mod cmd;
pub mod export;
pub mod input;
pub mod photometric;
pub mod render;
pub mod report;
pub mod result;
pub mod shade;
pub mod synth;
pub mod texture;
