//! Shared helpers for the integration tests.
#![allow(dead_code)]
use std::path::PathBuf;

/// `../shared/data` relative to the workspace root.
pub fn shared_data() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
}

/// The `spherefit` binary built for this test run.
pub fn spherefit_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_spherefit"))
}
