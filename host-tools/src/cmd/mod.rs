//! One module per subcommand of `spherefit`: each has its clap `Args` and a `run(&Args)`.
//! `crate::cli` only dispatches to them; what is not a subcommand (photometric sets, the
//! report comparison, the synthetic renderer, calibration files) lives in modules of its own.
pub mod demo;
pub mod export;
pub mod fit;
pub mod hdr;
pub mod lights;
pub mod render;
pub mod replay;
pub mod report;
pub mod synth;
pub mod texture;
