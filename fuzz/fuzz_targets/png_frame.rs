//! A frame file: the board's PNG reader (the size checks before any allocation), then the
//! core's checked view of what it decoded.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("frame.png");
    if let Ok(img) = spherefit_board::storage::imageio::decode_png(std::io::Cursor::new(data), path)
    {
        let view = img.view().expect("a decoded PNG is a valid frame");
        assert_eq!(view.samples().len(), img.data.len());
    }
});
