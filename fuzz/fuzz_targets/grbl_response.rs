//! One line from a GRBL controller (`ok`, `error:N`, `<Idle|MPos:…>`, `[MSG:…]`, `ALARM:N`…).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(line) = std::str::from_utf8(data) {
        let _ = spherefit_board::protocol::gcode::parse_line(line);
    }
});
