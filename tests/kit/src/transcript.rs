//! A console's two ends in memory: [`Transcript`] collects what it writes, [`Keys`] is what
//! the test types into it.
//!
//! Both are plain `std::io` streams, so they plug into `spherefit_board::app::Console::new`
//! (or the rig's `ConsoleIo`) where the rig plugs in its tty.

use std::io::{Read, Write};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// How long [`Transcript::wait_for`] waits for a line before failing the test. Generous: a
/// passing test never waits it out, but a whole session with fits runs behind some lines.
pub const LINE_WAIT: Duration = Duration::from_secs(60);

/// Console output collected in memory; clones share one buffer (the console writes into one,
/// the test reads the other).
#[derive(Debug, Clone, Default)]
pub struct Transcript(Arc<Mutex<Vec<u8>>>);

impl Transcript {
    fn bytes(&self) -> MutexGuard<'_, Vec<u8>> {
        // A poisoned buffer only means a writer panicked mid-append; the bytes are plain.
        self.0.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Everything written so far (invalid UTF-8 replaced).
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.bytes()).into_owned()
    }

    /// The lines written so far.
    pub fn lines(&self) -> Vec<String> {
        self.text().lines().map(str::to_string).collect()
    }

    /// Waits until a line containing `needle` appears and returns that line; fails the test
    /// with the transcript after [`LINE_WAIT`].
    pub fn wait_for(&self, needle: &str) -> String {
        let t0 = Instant::now();
        loop {
            if let Some(l) = self.lines().into_iter().find(|l| l.contains(needle)) {
                return l;
            }
            assert!(
                t0.elapsed() < LINE_WAIT,
                "no line with {needle:?} after {LINE_WAIT:?}:\n{}",
                self.text()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The `state=` value of every `event=state` line, in order.
    pub fn states(&self) -> Vec<String> {
        states(&self.text())
    }
}

impl Write for Transcript {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.bytes().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// The `state=` value of every `event=state` line of `transcript`, in order.
pub fn states(transcript: &str) -> Vec<String> {
    transcript
        .lines()
        .filter(|l| l.starts_with("event=state "))
        .filter_map(|l| {
            l.split(' ')
                .find_map(|kv| kv.strip_prefix("state="))
                .map(str::to_string)
        })
        .collect()
}

/// Console input the test types into: each `send` on the paired sender arrives as bytes;
/// `read` blocks until then, and reports end of input once every sender is dropped.
#[derive(Debug)]
pub struct Keys {
    rx: mpsc::Receiver<Vec<u8>>,
    pending: Vec<u8>,
}

impl Keys {
    /// A keyboard and the sender that types on it.
    pub fn new() -> (Keys, mpsc::Sender<Vec<u8>>) {
        let (tx, rx) = mpsc::channel();
        (
            Keys {
                rx,
                pending: Vec::new(),
            },
            tx,
        )
    }
}

impl Read for Keys {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        if self.pending.is_empty() {
            match self.rx.recv() {
                Ok(v) => self.pending = v,
                Err(_) => return Ok(0),
            }
        }
        let n = buf.len().min(self.pending.len());
        buf[..n].copy_from_slice(&self.pending[..n]);
        self.pending.drain(..n);
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_deliver_what_is_sent_then_end_of_input() {
        let (mut k, tx) = Keys::new();
        tx.send(b"start\n".to_vec()).unwrap();
        drop(tx);
        let mut got = String::new();
        k.read_to_string(&mut got).unwrap();
        assert_eq!(got, "start\n");
    }

    #[test]
    fn transcript_clones_share_lines_and_states_are_parsed() {
        let t = Transcript::default();
        let mut w = t.clone();
        w.write_all(b"event=hello\nevent=state state=homing light=-\n")
            .unwrap();
        w.write_all(b"event=state state=idle\n").unwrap();
        assert_eq!(t.wait_for("homing"), "event=state state=homing light=-");
        assert_eq!(t.states(), ["homing", "idle"]);
        assert_eq!(t.lines().len(), 3);
    }
}
