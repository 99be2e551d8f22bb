//! Test support for spherefit: peers that model real devices, recorded fixtures and
//! deterministic generators, shared by the integration tests (`tests/`), the board's
//! tests and the benches.
//!
//! Nothing here is a dependency of a production crate: `spherefit-rig` and `spherefit`
//! never link it (checked with `nm -C` on the release binaries).
#![forbid(unsafe_code)]

pub mod corpus;
pub mod faults;
pub mod grbl_peer;
pub mod recording;
pub mod synthetic;
pub mod transcript;
