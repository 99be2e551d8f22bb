//! A recording's manifest: parsed and validated as `spherefit replay` and the rig read it.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(m) = spherefit_board::storage::parse_manifest(text, Path::new("manifest.json")) {
            // A valid manifest plans a replay: that must not panic either.
            let _ = spherefit_board::storage::replay::plan_of(&m);
        }
    }
});
