//! Integration tests: replay recorded and real data through the CLI and the libraries.
//! Topic modules below; shared helpers in `util.rs`.
mod accuracy;
mod brdf;
mod corpus;
mod demo;
mod export;
mod fit;
mod hdr;
mod lights;
mod nist;
mod render;
mod replay;
mod report;
mod session;
mod synth;
mod util;
mod virtual_rig;
