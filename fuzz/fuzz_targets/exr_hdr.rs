//! A merged-HDR EXR: the board's EXR reader (header sizes checked before decoding) and the
//! validity rules (a pixel marked valid holds a radiance).
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("light-00.exr");
    if let Ok(img) =
        spherefit_board::storage::imageio::decode_hdr_exr(std::io::Cursor::new(data), path)
    {
        for (px, ok) in img.rgb.iter().zip(&img.valid) {
            if *ok {
                assert!(px.iter().all(|v| v.is_finite() && *v >= 0.0));
            }
        }
    }
});
