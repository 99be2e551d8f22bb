//! Fault injection at the rig's device seams, as wrappers (smoltcp's `phy::FaultInjector`
//! is the model): each wraps a working device and, from a trigger point on, misbehaves in
//! one way, so a test sees what the rig does about it. Nothing in the board asks whether it
//! is being tested.
//!
//! * [`FaultyLink`]: an `embedded_io` transport (the GRBL serial link) that, from the N-th
//!   move line it carries on, drops one reply, garbles one, delays every reply, stalls (the
//!   controller hears but never answers), or disconnects (every call fails).
//! * [`FaultyCamera`]: a [`Camera`] that at a given position and exposure delivers a short
//!   frame (one row missing), an all-zero frame (an empty buffer), a corrupt one (a
//!   reported exposure of NaN), times out, or disconnects (every later call fails).
//!
//! Time base: [`std::time::Instant`] (delays are real time, as on the wire).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use embedded_io::{ErrorKind, ErrorType, Read, ReadReady, Write};
use spherefit::FrameView;
use spherefit_board::device::{Camera, CameraInfo, DeviceError, Frame, FrameData};

/// How the link misbehaves once triggered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkFault {
    /// The next line from the controller is lost.
    Drop,
    /// The next line from the controller arrives garbled (bytes that are not UTF-8).
    Garble,
    /// Every line from the controller arrives this much later.
    Delay(Duration),
    /// Nothing from the controller arrives any more (it hears, but says nothing).
    Stall,
    /// Every read and write fails (`BrokenPipe`): the cable is out.
    Disconnect,
}

/// A transport that injects [`LinkFault`] after the N-th move line (`G90 G0/G1 …`) it
/// carried to the controller: the move is sent, its answers are not (as they should be).
#[derive(Debug)]
pub struct FaultyLink<T> {
    inner: T,
    fault: LinkFault,
    after_moves: usize,
    moves: usize,
    active: bool,
    /// The one-shot faults (drop, garble) have happened.
    spent: bool,
    tx_line: Vec<u8>,
    rx_line: Vec<u8>,
    rx: VecDeque<(Instant, u8)>,
    /// Raised once the fault is active (a test can wait for it).
    triggered: Arc<AtomicBool>,
}

impl<T> FaultyLink<T> {
    /// `inner`, misbehaving with `fault` from the `after_moves`-th move line on (1-based).
    pub fn new(inner: T, fault: LinkFault, after_moves: usize) -> Self {
        FaultyLink {
            inner,
            fault,
            after_moves,
            moves: 0,
            active: false,
            spent: false,
            tx_line: Vec::new(),
            rx_line: Vec::new(),
            rx: VecDeque::new(),
            triggered: Arc::new(AtomicBool::new(false)),
        }
    }
    /// Raised once the fault is in effect.
    pub fn triggered(&self) -> Arc<AtomicBool> {
        self.triggered.clone()
    }
}

impl<T: embedded_io::ErrorType> FaultyLink<T> {
    fn disconnected(&self) -> bool {
        self.active && self.fault == LinkFault::Disconnect
    }
    /// Moves what the controller sent into `rx`, a whole line at a time, faults applied.
    fn pump(&mut self) -> Result<(), ErrorKind>
    where
        T: Read + ReadReady,
    {
        use embedded_io::Error as _;
        while self.inner.read_ready().map_err(|e| e.kind())? {
            let mut buf = [0u8; 64];
            let n = self.inner.read(&mut buf).map_err(|e| e.kind())?;
            if n == 0 {
                break;
            }
            for &b in &buf[..n] {
                self.rx_line.push(b);
                if b == b'\n' {
                    let line = std::mem::take(&mut self.rx_line);
                    self.deliver(line);
                }
            }
        }
        Ok(())
    }
    fn deliver(&mut self, line: Vec<u8>) {
        let now = Instant::now();
        let blank = line.iter().all(|b| b.is_ascii_whitespace());
        let (due, bytes) = match (self.active, self.fault) {
            (true, LinkFault::Stall) => return,
            (true, LinkFault::Drop) if !self.spent && !blank => {
                self.spent = true;
                return;
            }
            (true, LinkFault::Garble) if !self.spent && !blank => {
                self.spent = true;
                (now, b"\xff\xfeo\x80k\r\n".to_vec())
            }
            (true, LinkFault::Delay(d)) => (now + d, line),
            _ => (now, line),
        };
        self.rx.extend(bytes.into_iter().map(|b| (due, b)));
    }
}

impl<T> ErrorType for FaultyLink<T> {
    type Error = ErrorKind;
}

impl<T: Read + ReadReady> Read for FaultyLink<T> {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        if self.disconnected() {
            return Err(ErrorKind::BrokenPipe);
        }
        self.pump()?;
        let now = Instant::now();
        let mut n = 0;
        while n < buf.len() {
            match self.rx.front() {
                Some(&(due, b)) if due <= now => {
                    buf[n] = b;
                    self.rx.pop_front();
                    n += 1;
                }
                _ => break,
            }
        }
        Ok(n)
    }
}

impl<T: Read + ReadReady> ReadReady for FaultyLink<T> {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        if self.disconnected() {
            return Err(ErrorKind::BrokenPipe);
        }
        self.pump()?;
        Ok(self
            .rx
            .front()
            .is_some_and(|&(due, _)| due <= Instant::now()))
    }
}

impl<T: Write> Write for FaultyLink<T> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        use embedded_io::Error as _;
        if self.disconnected() {
            return Err(ErrorKind::BrokenPipe);
        }
        let n = self.inner.write(buf).map_err(|e| e.kind())?;
        for &b in &buf[..n] {
            if b == b'\n' {
                let line = std::mem::take(&mut self.tx_line);
                if line.starts_with(b"G90 G0") || line.starts_with(b"G90 G1") {
                    self.moves += 1;
                    if self.moves == self.after_moves {
                        self.active = true;
                        self.triggered.store(true, Ordering::SeqCst);
                    }
                }
            } else if !(b < 0x20 || b == b'?' || b == b'!' || b == b'~' || b >= 0x80) {
                self.tx_line.push(b);
            }
        }
        Ok(n)
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        use embedded_io::Error as _;
        if self.disconnected() {
            return Err(ErrorKind::BrokenPipe);
        }
        self.inner.flush().map_err(|e| e.kind())
    }
}

/// How the camera misbehaves at the trigger.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CameraFault {
    /// A frame one row short (a truncated buffer).
    Short,
    /// A frame whose every sample is 0 (an empty buffer handed up as a frame).
    Zero,
    /// A frame that claims an exposure of NaN seconds (corrupt metadata).
    Corrupt,
    /// No frame: the capture times out.
    Timeout,
    /// The device is gone: this capture and every later call fail.
    Disconnect,
}

/// The camera's error for [`CameraFault::Timeout`] and [`CameraFault::Disconnect`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InjectedCameraError(pub CameraFault);

impl std::fmt::Display for InjectedCameraError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            CameraFault::Timeout => f.write_str("no frame within the dequeue timeout"),
            _ => f.write_str("the camera is gone (ENODEV)"),
        }
    }
}

impl std::error::Error for InjectedCameraError {}

/// A camera that injects a [`CameraFault`] at position `k`'s exposure `index` (0-based);
/// a hook can also run then (e.g. fill the disk before or after the frame is handed on).
pub struct FaultyCamera {
    inner: Box<dyn Camera>,
    fault: Option<CameraFault>,
    at: (usize, usize),
    position: usize,
    exposure: usize,
    gone: bool,
    before: Option<Box<dyn FnMut() + Send>>,
    after: Option<Box<dyn FnMut() + Send>>,
    samples: Vec<u16>,
}

impl std::fmt::Debug for FaultyCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FaultyCamera")
            .field("fault", &self.fault)
            .field("at", &self.at)
            .finish_non_exhaustive()
    }
}

impl FaultyCamera {
    /// `inner` with `fault` (or none: only the hooks) at position `k`, exposure `index`.
    pub fn new(inner: Box<dyn Camera>, fault: Option<CameraFault>, k: usize, index: usize) -> Self {
        FaultyCamera {
            inner,
            fault,
            at: (k, index),
            position: usize::MAX,
            exposure: 0,
            gone: false,
            before: None,
            after: None,
            samples: Vec::new(),
        }
    }
    /// Runs `f` at the trigger, before the frame is captured.
    pub fn before(mut self, f: impl FnMut() + Send + 'static) -> Self {
        self.before = Some(Box::new(f));
        self
    }
    /// Runs `f` at the trigger, after the frame was handed on (and written).
    pub fn after(mut self, f: impl FnMut() + Send + 'static) -> Self {
        self.after = Some(Box::new(f));
        self
    }
}

impl Camera for FaultyCamera {
    fn info(&self) -> CameraInfo {
        self.inner.info()
    }
    fn begin_position(
        &mut self,
        k: usize,
        commanded: f64,
        settled_at: Option<Duration>,
    ) -> Result<(), DeviceError> {
        if self.gone {
            return Err(Box::new(InjectedCameraError(CameraFault::Disconnect)));
        }
        self.position = k;
        self.exposure = 0;
        self.inner.begin_position(k, commanded, settled_at)
    }
    fn set_exposure(&mut self, seconds: f64) -> Result<f64, DeviceError> {
        if self.gone {
            return Err(Box::new(InjectedCameraError(CameraFault::Disconnect)));
        }
        self.inner.set_exposure(seconds)
    }
    fn capture(&mut self, consume: &mut dyn FnMut(&Frame<'_>)) -> Result<(), DeviceError> {
        if self.gone {
            return Err(Box::new(InjectedCameraError(CameraFault::Disconnect)));
        }
        let index = self.exposure;
        self.exposure += 1;
        if (self.position, index) != self.at {
            return self.inner.capture(consume);
        }
        if let Some(f) = self.before.as_mut() {
            f();
        }
        let r = match self.fault {
            None => self.inner.capture(consume),
            Some(CameraFault::Timeout) => {
                Err(Box::new(InjectedCameraError(CameraFault::Timeout)) as DeviceError)
            }
            Some(CameraFault::Disconnect) => {
                self.gone = true;
                Err(Box::new(InjectedCameraError(CameraFault::Disconnect)) as DeviceError)
            }
            Some(fault) => {
                let samples = &mut self.samples;
                self.inner.capture(&mut |frame| {
                    let FrameData::Ldr(v) = frame.data else {
                        return consume(frame);
                    };
                    let (w, h, c) = (v.width(), v.height(), v.channels());
                    samples.clear();
                    samples.extend_from_slice(v.samples());
                    let (rows, exposure_s) = match fault {
                        CameraFault::Short => (h - 1, frame.exposure_s),
                        CameraFault::Zero => {
                            samples.iter_mut().for_each(|s| *s = 0);
                            (h, frame.exposure_s)
                        }
                        _ => (h, f64::NAN),
                    };
                    samples.truncate(w as usize * rows as usize * c as usize);
                    let Ok(view) = FrameView::new_checked(samples, w, rows, c, v.bit_depth())
                    else {
                        return consume(frame);
                    };
                    consume(&Frame {
                        data: FrameData::Ldr(view),
                        exposure_s,
                        ..*frame
                    });
                })
            }
        };
        if let Some(f) = self.after.as_mut() {
            f();
        }
        r
    }
}

/// Fills the file system holding `dir` (one file, `dir/filler`, written until `ENOSPC`);
/// returns the bytes written. Remove the file to end the fault.
pub fn fill_disk(dir: &std::path::Path) -> std::io::Result<u64> {
    use std::io::Write as _;
    let mut f = std::fs::File::create(dir.join("filler"))?;
    let chunk = vec![0u8; 1 << 16];
    let mut total = 0u64;
    loop {
        match f.write(&chunk) {
            Ok(0) => break,
            Ok(n) => total += n as u64,
            Err(e) if e.raw_os_error() == Some(28) => break,
            Err(e) => return Err(e),
        }
    }
    // The last partial page too.
    while let Ok(1) = f.write(&[0u8]) {
        total += 1;
    }
    Ok(total)
}
