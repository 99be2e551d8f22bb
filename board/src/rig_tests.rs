//! Rig-level tests: the session pipeline driving this crate's real device drivers — the
//! GRBL arm on the pty simulator (opened through `serialport` by path) and the console as
//! observer — with frames from a replay camera. The replay arm is moved in lock-step (a
//! test-only tee) only so that the replay camera knows which position's frames to serve.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

use crate::clock::StdClock;
use crate::console::{Console, ConsoleConfig};
use crate::devices::{Arm, DeviceError};
use crate::grbl::{open_serial, GrblArm, GrblConfig, DEFAULT_BAUD};
use crate::grbl_sim::{spawn_sim_on_pty, SimConfig};
use crate::pipeline::{Outcome, Pipeline, Plan, ResponsePlan};
use crate::recording::{read_manifest, Header, RecordingWriter};
use crate::replay;
use crate::session::{Control, Event, Observer};

/// Moves the live arm and mirrors the move to the replay arm; reports the live position.
struct Tee<'a> {
    live: &'a mut dyn Arm,
    replay: replay::ReplayArm,
}

impl Arm for Tee<'_> {
    fn home(&mut self) -> Result<(), DeviceError> {
        self.live.home()?;
        self.replay.home()
    }
    fn move_to(&mut self, position: f64) -> Result<f64, DeviceError> {
        let reported = self.live.move_to(position)?;
        self.replay.move_to(position)?;
        Ok(reported)
    }
    fn stop(&mut self) -> Result<(), DeviceError> {
        self.live.stop()
    }
}

const POSITIONS: [f64; 3] = [0.0, 10.0, 20.0];

/// The pipeline tests' 16×4 ramp recording at `POSITIONS`, three exposures.
fn record(dir: &Path) -> Header {
    crate::pipeline::tests::record(dir, POSITIONS.len());
    read_manifest(dir).unwrap().header
}

#[derive(Clone, Default)]
struct Transcript(Arc<Mutex<Vec<u8>>>);
impl std::io::Write for Transcript {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(b);
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}
impl Transcript {
    fn text(&self) -> String {
        String::from_utf8(self.0.lock().unwrap().clone()).unwrap()
    }
}

/// Input that never sends anything until dropped.
struct Silent(mpsc::Receiver<Vec<u8>>);
impl std::io::Read for Silent {
    fn read(&mut self, _: &mut [u8]) -> std::io::Result<usize> {
        let _ = self.0.recv();
        Ok(0)
    }
}

/// Raises the stop flag (as the SIGTERM handler would) once `after` positions committed.
struct SignalAfter<O> {
    inner: O,
    after: usize,
    stop: Arc<AtomicBool>,
}
impl<O: Observer> Observer for SignalAfter<O> {
    fn event(&mut self, e: &Event<'_>) {
        if let Event::Committed { k, .. } = e {
            if k + 1 == self.after {
                self.stop.store(true, Ordering::SeqCst);
            }
        }
        self.inner.event(e);
    }
    fn checkpoint(&mut self) -> Control {
        self.inner.checkpoint()
    }
}

fn grbl_cfg() -> GrblConfig {
    GrblConfig {
        answer_timeout: Duration::from_secs(10),
        banner_timeout: Duration::from_secs(5),
        reply_timeout: Duration::from_secs(5),
        motion_timeout: Duration::from_secs(20),
        poll_interval: Duration::from_millis(10),
        ..GrblConfig::default()
    }
}

fn run_session(signal_after: Option<usize>) -> (Outcome, String, crate::grbl_sim::SimLog, usize) {
    let rec = tempfile::tempdir().unwrap();
    let header = record(rec.path());
    let (mut cam, replay_arm, _) = replay::open(rec.path()).unwrap();
    let sim = spawn_sim_on_pty(SimConfig::default()).unwrap();
    let port = open_serial(sim.path(), DEFAULT_BAUD).unwrap();
    let mut grbl = GrblArm::open(port, StdClock::new(), grbl_cfg()).unwrap();
    let mut arm = Tee {
        live: &mut grbl,
        replay: replay_arm,
    };
    let out = Transcript::default();
    let (_keep_open, rx) = mpsc::channel();
    let stop = Arc::new(AtomicBool::new(false));
    let console = Console::new(
        Silent(rx),
        out.clone(),
        stop.clone(),
        StdClock::new(),
        ConsoleConfig {
            autostart: true,
            crlf: false,
        },
    )
    .unwrap();
    let mut observer = SignalAfter {
        inner: console,
        after: signal_after.unwrap_or(usize::MAX),
        stop,
    };
    let rec2 = tempfile::tempdir().unwrap();
    let outdir = tempfile::tempdir().unwrap();
    let mut writer = RecordingWriter::create(rec2.path(), header.clone()).unwrap();
    let plan = Plan {
        positions: POSITIONS.to_vec(),
        exposures_s: header.exposures_s.clone(),
        response: ResponsePlan::Linear,
        fit: spherefit::fit::FitConfig::default(),
    };
    let mut p = Pipeline::new(header, plan, outdir.path()).unwrap();
    let outcome = p
        .run(&mut cam, &mut arm, &mut writer, &mut observer)
        .unwrap();
    drop(writer);
    let committed = read_manifest(rec2.path()).unwrap().positions.len();
    (outcome, out.text(), sim.shutdown(), committed)
}

#[test]
fn session_with_grbl_on_a_pty_and_the_console_transcript() {
    let (outcome, transcript, log, committed) = run_session(None);
    // `cargo test rig_tests -- --nocapture` shows the console transcript.
    println!("{transcript}");
    assert_eq!(outcome, Outcome::Completed);
    assert_eq!(committed, 3);
    assert_eq!(log.moves, POSITIONS.to_vec());
    assert_eq!(log.lines.iter().filter(|l| *l == "G4 P0").count(), 3);
    for state in ["homing", "moving", "capturing", "committing"] {
        assert!(
            transcript.contains(&format!("event=state state={state}")),
            "no state={state} in\n{transcript}"
        );
    }
    assert!(
        transcript.contains("event=committed state=committing light=3/3"),
        "{transcript}"
    );
    assert!(transcript.contains("reported=20.000"), "{transcript}");
}

#[test]
fn sigterm_flag_mid_session_stops_the_grbl_arm() {
    let (outcome, transcript, log, committed) = run_session(Some(2));
    assert_eq!(outcome, Outcome::Aborted { next: 2 });
    assert_eq!(committed, 2);
    assert!(transcript.contains("event=abort"), "{transcript}");
    assert!(transcript.contains("by=signal"), "{transcript}");
    assert!(
        transcript.contains("event=state state=aborted"),
        "{transcript}"
    );
    // stop(): feed hold, then soft reset, after the bring-up reset.
    let rt = &log.realtime;
    let bang = rt.iter().rposition(|&b| b == b'!').expect("no feed hold");
    assert_eq!(rt.last(), Some(&0x18), "{rt:?}");
    assert!(bang < rt.len() - 1);
    assert_eq!(log.resets, 2);
    assert_eq!(log.moves, POSITIONS[..2].to_vec());
}
