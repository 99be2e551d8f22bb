//! An OpenCV calibration file (YAML or JSON), as `spherefit replay --calib` reads it.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        let _ = spherefit_host::calib::parse(text);
    }
});
