//! Bytes typed on the rig's serial console: the reader thread splits them into command lines
//! and answers each; it must answer (or refuse) every line and end when the input ends.
#![no_main]
use libfuzzer_sys::fuzz_target;
use spherefit_board::app::{Console, ConsoleConfig};
use spherefit_board::clock::ManualClock;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

fuzz_target!(|data: &[u8]| {
    let stop = Arc::new(AtomicBool::new(false));
    let console = Console::new(
        std::io::Cursor::new(data.to_vec()),
        std::io::sink(),
        stop,
        ManualClock::new(),
        ConsoleConfig {
            autostart: true,
            crlf: true,
        },
    )
    .expect("a console over memory");
    while console.input_open() {
        std::thread::yield_now();
    }
});
