//! spherefit core: from bracketed photographs of a reference sphere to K isotropic Ward
//! BRDFs and a per-pixel material weight map (Zheng, Ma & Zeng, "Extracting realistic
//! textures from reference spheres").
//!
//! The core is `no_std` + `alloc`: it has no clock, no files and no devices. Callers own
//! buffers and time; every stage takes borrowed, validated input (see [`image::FrameView`])
//! and returns typed errors. The stages, in pipeline order:
//!
//! 1. [`response`]: camera response recovery (Debevec–Malik) or a linear response.
//! 2. [`hdr`]: streaming HDR merge, one frame at a time, into per-pixel accumulators.
//! 3. [`geometry`]: sphere detection, masks, normals and view vectors.
//! 4. [`lights`]: light positions from highlights on shiny balls, intensities from a gray card.
//! 5. [`ward`], [`kmeans`], [`lm`], [`fit`]: the alternating fit of objective (1).
//!
//! Vectors are in the camera frame: x right, y up, z toward the viewer. Pixel coordinates
//! are (column, row) with the origin at the top-left corner of the top-left pixel, so the
//! centre of pixel (i, j) is (i + 0.5, j + 0.5).
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

extern crate alloc;

pub mod fit;
pub mod geometry;
pub mod hdr;
pub mod image;
pub mod kmeans;
pub mod lights;
pub mod linalg;
pub mod lm;
pub mod par;
pub mod response;
pub mod rng;
pub mod ward;

pub use image::{FrameView, HdrImage};
