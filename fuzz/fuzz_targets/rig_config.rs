//! The rig's TOML config, parsed and validated as `spherefit-rig --config` does.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = spherefit_board::app::Config::from_toml(text, Path::new("rig.toml"));
    }
});
