//! The exposure times file of `spherefit hdr`.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = spherefit_host::cmd::hdr::parse_times(Path::new("times.txt"), text);
    }
});
