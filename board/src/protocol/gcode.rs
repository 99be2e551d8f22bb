//! GRBL 1.1 protocol as pure code: a line encoder, a response parser and the
//! character-counting flow control, with no I/O and no clock.
//!
//! The link ([`crate::device::GrblArm`]) owns the transport and the timing; everything here is a pure
//! function of its inputs, so it is tested byte for byte (one construct and one parse test
//! per message, like smoltcp's `wire` modules).
//!
//! * Lines ([`Line`]) end in `\n` and are buffered by GRBL in its 128-byte serial receive
//!   buffer; every line is answered by exactly one `ok` or `error:N`, in order.
//! * Realtime bytes ([`Realtime`]: `?`, `!`, `~`, 0x18) bypass that buffer and are never
//!   acknowledged.
//! * [`CharCounter`] is GRBL's recommended "character counting" streaming protocol: a line
//!   may be sent only while the bytes of all unacknowledged lines plus its own fit in
//!   [`RX_BUFFER_SIZE`].
//!
//! Units: positions and feeds are in the controller's configured units (G21: mm, or
//! degrees on a rotary axis whose steps/mm setting holds steps/degree); feeds per minute.

use core::fmt;
use std::collections::VecDeque;

/// GRBL's line ending on what it sends (it accepts `\n` or `\r\n` from the host).
pub const EOL: &str = "\r\n";

/// GRBL 1.1's serial receive buffer (`RX_BUFFER_SIZE` in `serial.h`), bytes.
pub const RX_BUFFER_SIZE: usize = 128;

/// Decimal places of encoded positions (GRBL parses floats; 3 digits = 1 µm / 0.001°).
pub const POSITION_DECIMALS: usize = 3;

/// A machine axis letter.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[non_exhaustive]
pub enum Axis {
    /// X, the first axis.
    X,
    /// Y.
    Y,
    /// Z.
    Z,
    /// A (rotary on 4-axis builds).
    A,
}

impl Axis {
    /// The G-code word letter.
    pub fn letter(self) -> char {
        match self {
            Axis::X => 'X',
            Axis::Y => 'Y',
            Axis::Z => 'Z',
            Axis::A => 'A',
        }
    }
    /// Index into a status report's coordinate list.
    pub fn index(self) -> usize {
        match self {
            Axis::X => 0,
            Axis::Y => 1,
            Axis::Z => 2,
            Axis::A => 3,
        }
    }
}

/// One buffered command line.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Line {
    /// Absolute move of one axis: `G90 G0 X12.500` (rapid), or `G90 G1 X12.500 F600.0` with
    /// a feed in units/min.
    MoveAbs {
        /// Axis to move.
        axis: Axis,
        /// Target, configured units.
        position: f64,
        /// Feed (units/min) for a G1 move; `None` for a G0 rapid at the `$110..` max rate.
        feed: Option<f64>,
    },
    /// `G4 P0`: a zero dwell; its `ok` comes only once all queued motion has finished.
    SyncDwell,
    /// `G21`: millimetre (or degree) units.
    Metric,
    /// `$X`: kill the alarm lock.
    Unlock,
    /// `$H`: run the homing cycle (needs `$22=1`); its `ok` comes when homing is done.
    Home,
    /// `$$`: print all settings.
    Settings,
    /// `G10 L2 P1 X-100.000`: the G54 work origin of one axis, at machine coordinate
    /// `machine` (work position 0 is machine position `machine`).
    WorkOrigin {
        /// Axis.
        axis: Axis,
        /// Machine coordinate (MPos) of the work origin.
        machine: f64,
    },
}

impl Line {
    /// The exact bytes to send, trailing `\n` included.
    pub fn encode(&self) -> String {
        match *self {
            Line::MoveAbs {
                axis,
                position,
                feed: None,
            } => format!(
                "G90 G0 {}{:.*}\n",
                axis.letter(),
                POSITION_DECIMALS,
                position
            ),
            Line::MoveAbs {
                axis,
                position,
                feed: Some(f),
            } => format!(
                "G90 G1 {}{:.*} F{:.1}\n",
                axis.letter(),
                POSITION_DECIMALS,
                position,
                f
            ),
            Line::SyncDwell => "G4 P0\n".to_string(),
            Line::Metric => "G21\n".to_string(),
            Line::Unlock => "$X\n".to_string(),
            Line::Home => "$H\n".to_string(),
            Line::Settings => "$$\n".to_string(),
            Line::WorkOrigin { axis, machine } => format!(
                "G10 L2 P1 {}{:.*}\n",
                axis.letter(),
                POSITION_DECIMALS,
                machine
            ),
        }
    }
}

/// Realtime commands: single bytes GRBL acts on at once, outside the line buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Realtime {
    /// `?`: request a status report.
    Status,
    /// `!`: feed hold (decelerate to a stop, keep position).
    FeedHold,
    /// `~`: cycle start / resume from hold.
    CycleStart,
    /// 0x18 (ctrl-X): soft reset; answered by the banner.
    SoftReset,
}

impl Realtime {
    /// The byte on the wire.
    pub fn byte(self) -> u8 {
        match self {
            Realtime::Status => b'?',
            Realtime::FeedHold => b'!',
            Realtime::CycleStart => b'~',
            Realtime::SoftReset => 0x18,
        }
    }
    /// The realtime command a received byte stands for, if any.
    pub fn from_byte(b: u8) -> Option<Self> {
        match b {
            b'?' => Some(Realtime::Status),
            b'!' => Some(Realtime::FeedHold),
            b'~' => Some(Realtime::CycleStart),
            0x18 => Some(Realtime::SoftReset),
            _ => None,
        }
    }
}

/// The machine state word of a status report.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum MachineState {
    /// Ready, nothing queued.
    Idle,
    /// Executing motion.
    Run,
    /// Feed hold: `0` complete (safe to reset), `1` decelerating.
    Hold(u8),
    /// Jogging.
    Jog,
    /// Alarm lock: needs `$X` or `$H`.
    Alarm,
    /// Safety door, with substate.
    Door(u8),
    /// `$C` check mode.
    Check,
    /// Homing cycle running.
    Home,
    /// Sleep mode.
    Sleep,
}

impl MachineState {
    fn parse(s: &str) -> Result<Self, ParseError> {
        let (word, sub) = match s.split_once(':') {
            Some((w, n)) => (w, Some(n.parse::<u8>().map_err(|_| ParseError::BadNumber)?)),
            None => (s, None),
        };
        Ok(match (word, sub) {
            ("Idle", None) => MachineState::Idle,
            ("Run", None) => MachineState::Run,
            ("Hold", n) => MachineState::Hold(n.unwrap_or(0)),
            ("Jog", None) => MachineState::Jog,
            ("Alarm", None) => MachineState::Alarm,
            ("Door", n) => MachineState::Door(n.unwrap_or(0)),
            ("Check", None) => MachineState::Check,
            ("Home", None) => MachineState::Home,
            ("Sleep", None) => MachineState::Sleep,
            _ => return Err(ParseError::BadStatus),
        })
    }
    /// The word GRBL prints (`Hold:0` style substates included by `Display`).
    pub fn word(self) -> &'static str {
        match self {
            MachineState::Idle => "Idle",
            MachineState::Run => "Run",
            MachineState::Hold(_) => "Hold",
            MachineState::Jog => "Jog",
            MachineState::Alarm => "Alarm",
            MachineState::Door(_) => "Door",
            MachineState::Check => "Check",
            MachineState::Home => "Home",
            MachineState::Sleep => "Sleep",
        }
    }
}

impl fmt::Display for MachineState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MachineState::Hold(n) | MachineState::Door(n) => write!(f, "{}:{n}", self.word()),
            _ => f.write_str(self.word()),
        }
    }
}

/// Most axes a status report may carry here.
pub const MAX_AXES: usize = 6;

/// A coordinate tuple from a status report (`MPos:1.000,2.000,0.000`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Coords {
    values: [f64; MAX_AXES],
    len: u8,
}

impl Coords {
    /// From values (at most [`MAX_AXES`]; extra ones are dropped).
    pub fn new(v: &[f64]) -> Self {
        let mut values = [0.0; MAX_AXES];
        let len = v.len().min(MAX_AXES);
        values[..len].copy_from_slice(&v[..len]);
        Coords {
            values,
            len: len as u8,
        }
    }
    /// The coordinates.
    pub fn as_slice(&self) -> &[f64] {
        &self.values[..self.len as usize]
    }
    /// Coordinate of `axis`, if the report has it.
    pub fn get(&self, axis: Axis) -> Option<f64> {
        self.as_slice().get(axis.index()).copied()
    }
    fn parse(s: &str) -> Result<Self, ParseError> {
        let mut values = [0.0; MAX_AXES];
        let mut len = 0;
        for part in s.split(',') {
            if len == MAX_AXES {
                return Err(ParseError::BadStatus);
            }
            values[len] = part.trim().parse().map_err(|_| ParseError::BadNumber)?;
            len += 1;
        }
        Ok(Coords {
            values,
            len: len as u8,
        })
    }
}

/// A parsed `<...>` status report. Fields GRBL did not send (it rotates `WCO`, `Ov`) are
/// `None`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StatusReport {
    /// Machine state.
    pub state: MachineState,
    /// Machine position (`MPos`), if reported.
    pub mpos: Option<Coords>,
    /// Work position (`WPos`), if reported (`$10` selects which one GRBL sends).
    pub wpos: Option<Coords>,
    /// Work coordinate offset (`WCO`), sent every few reports.
    pub wco: Option<Coords>,
    /// Planner blocks and RX bytes free (`Bf:15,128`).
    pub buffer: Option<(u16, u16)>,
    /// Feed rate (first value of `FS:` or `F:`).
    pub feed: Option<f64>,
}

impl StatusReport {
    /// Work position of `axis`: `WPos` if given, else `MPos − WCO` with the last known
    /// offset (`wco_known`, zero if none seen yet).
    pub fn work_position(&self, axis: Axis, wco_known: Option<Coords>) -> Option<f64> {
        if let Some(w) = self.wpos {
            return w.get(axis);
        }
        let m = self.mpos?.get(axis)?;
        let off = self
            .wco
            .or(wco_known)
            .and_then(|c| c.get(axis))
            .unwrap_or(0.0);
        Some(m - off)
    }

    fn parse(body: &str) -> Result<Self, ParseError> {
        let mut fields = body.split('|');
        let state = MachineState::parse(fields.next().ok_or(ParseError::BadStatus)?)?;
        let mut r = StatusReport {
            state,
            mpos: None,
            wpos: None,
            wco: None,
            buffer: None,
            feed: None,
        };
        for f in fields {
            let (key, val) = f.split_once(':').ok_or(ParseError::BadStatus)?;
            match key {
                "MPos" => r.mpos = Some(Coords::parse(val)?),
                "WPos" => r.wpos = Some(Coords::parse(val)?),
                "WCO" => r.wco = Some(Coords::parse(val)?),
                "Bf" => {
                    let (a, b) = val.split_once(',').ok_or(ParseError::BadStatus)?;
                    r.buffer = Some((
                        a.parse().map_err(|_| ParseError::BadNumber)?,
                        b.parse().map_err(|_| ParseError::BadNumber)?,
                    ));
                }
                "FS" | "F" => {
                    let first = val.split(',').next().unwrap_or("");
                    r.feed = Some(first.parse().map_err(|_| ParseError::BadNumber)?);
                }
                // Pn, Ov, A, Ln: reported but not needed by the arm.
                _ => {}
            }
        }
        Ok(r)
    }
}

/// One line received from GRBL, borrowing from the input.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub enum Response<'a> {
    /// The oldest unacknowledged line was accepted (queued, not necessarily executed).
    Ok,
    /// The oldest unacknowledged line was rejected with GRBL error code `N`.
    Error(u8),
    /// An alarm; motion is stopped and the controller is locked.
    Alarm(u8),
    /// A status report answering `?`.
    Status(StatusReport),
    /// The welcome banner after a (soft) reset: `Grbl 1.1h ['$' for help]`; holds `1.1h`.
    Banner {
        /// Version string after `Grbl `.
        version: &'a str,
    },
    /// A `[MSG:...]` feedback message; holds the text inside.
    Message(&'a str),
    /// Other bracketed feedback (`[GC:...]`, `[VER:...]`, `[PRB:...]`); holds the inside.
    Feedback(&'a str),
    /// A `$N=value` setting line from `$$`.
    Setting {
        /// Setting number.
        number: u16,
        /// Value as printed.
        value: &'a str,
    },
}

/// Why a received line could not be parsed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ParseError {
    /// Empty line (GRBL does not send them; noise on the wire).
    Empty,
    /// A number field did not parse.
    BadNumber,
    /// A `<...>` report with an unknown state or malformed field.
    BadStatus,
    /// Nothing GRBL 1.1 sends looks like this.
    Unrecognised,
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ParseError::Empty => "empty line",
            ParseError::BadNumber => "malformed number",
            ParseError::BadStatus => "malformed status report",
            ParseError::Unrecognised => "not a GRBL 1.1 response",
        })
    }
}

impl std::error::Error for ParseError {}

/// Parses one received line (without its line ending; surrounding whitespace is ignored).
pub fn parse_line(line: &str) -> Result<Response<'_>, ParseError> {
    let line = line.trim();
    if line.is_empty() {
        return Err(ParseError::Empty);
    }
    if line == "ok" {
        return Ok(Response::Ok);
    }
    if let Some(n) = line.strip_prefix("error:") {
        return n
            .parse()
            .map(Response::Error)
            .map_err(|_| ParseError::BadNumber);
    }
    if let Some(n) = line.strip_prefix("ALARM:") {
        return n
            .parse()
            .map(Response::Alarm)
            .map_err(|_| ParseError::BadNumber);
    }
    if let Some(body) = line.strip_prefix('<').and_then(|l| l.strip_suffix('>')) {
        return StatusReport::parse(body).map(Response::Status);
    }
    if let Some(body) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
        return Ok(match body.strip_prefix("MSG:") {
            Some(m) => Response::Message(m),
            None => Response::Feedback(body),
        });
    }
    if let Some(rest) = line.strip_prefix("Grbl ") {
        let version = rest
            .split_whitespace()
            .next()
            .ok_or(ParseError::Unrecognised)?;
        return Ok(Response::Banner { version });
    }
    if let Some(rest) = line.strip_prefix('$') {
        if let Some((n, v)) = rest.split_once('=') {
            let number = n.parse().map_err(|_| ParseError::BadNumber)?;
            return Ok(Response::Setting { number, value: v });
        }
    }
    Err(ParseError::Unrecognised)
}

/// What GRBL 1.1 means by `error:N` (from its `error_codes_en_US.csv`).
pub fn error_meaning(code: u8) -> &'static str {
    match code {
        1 => "G-code words consist of a letter and a value. Letter was not found",
        2 => "Numeric value format is not valid or missing an expected value",
        3 => "Grbl '$' system command was not recognized or supported",
        4 => "Negative value received for an expected positive value",
        5 => "Homing cycle is not enabled via settings ($22=1 needed for $H)",
        6 => "Minimum step pulse time must be greater than 3usec",
        7 => "EEPROM read failed. Reset and restored to default values",
        8 => "Grbl '$' command cannot be used unless Grbl is IDLE",
        9 => "G-code locked out during alarm or jog state",
        10 => "Soft limits cannot be enabled without homing also enabled",
        11 => "Max characters per line exceeded. Line was not processed and executed",
        12 => "Grbl '$' setting value exceeds the maximum step rate supported",
        13 => "Safety door detected as opened and door state initiated",
        14 => "Build info or startup line exceeded EEPROM line length limit",
        15 => "Jog target exceeds machine travel. Command ignored",
        16 => "Jog command with no '=' or contains prohibited g-code",
        17 => "Laser mode requires PWM output",
        20 => "Unsupported or invalid g-code command found in block",
        21 => "More than one g-code command from same modal group found in block",
        22 => "Feed rate has not yet been set or is undefined",
        23 => "G-code command in block requires an integer value",
        24 => "Two G-code commands that both require the use of the XYZ axis words were detected in the block",
        25 => "A G-code word was repeated in the block",
        26 => "A G-code command implicitly or explicitly requires XYZ axis words in the block, but none were detected",
        27 => "N line number value is not within the valid range of 1 - 9,999,999",
        28 => "A G-code command was sent, but is missing some required P or L value words in the line",
        29 => "Grbl supports six work coordinate systems G54-G59. G59.1, G59.2, and G59.3 are not supported",
        30 => "The G53 G-code command requires either a G0 seek or G1 feed motion mode to be active",
        31 => "There are unused axis words in the block and G80 motion mode cancel is active",
        32 => "A G2 or G3 arc was commanded but there are no XYZ axis words in the selected plane to trace the arc",
        33 => "The motion command has an invalid target",
        34 => "A G2 or G3 arc, traced with the radius definition, had a mathematical error when computing the arc geometry",
        35 => "A G2 or G3 arc, traced with the offset definition, is missing the IJK offset word in the selected plane",
        36 => "There are unused, leftover G-code words that aren't used by any command in the block",
        37 => "The G43.1 dynamic tool length offset command cannot apply an offset to an axis other than its configured axis",
        38 => "Tool number greater than max supported value",
        _ => "unknown error code",
    }
}

/// What GRBL 1.1 means by `ALARM:N` (from its `alarm_codes_en_US.csv`).
pub fn alarm_meaning(code: u8) -> &'static str {
    match code {
        1 => "Hard limit triggered. Machine position is likely lost due to sudden and immediate halt. Re-homing is highly recommended",
        2 => "G-code motion target exceeds machine travel (soft limit). Machine position safely retained. Alarm may be unlocked",
        3 => "Reset while in motion. Grbl cannot guarantee position. Lost steps are likely. Re-homing is highly recommended",
        4 => "Probe fail. The probe is not in the expected initial state before starting probe cycle",
        5 => "Probe fail. Probe did not contact the workpiece within the programmed travel",
        6 => "Homing fail. Reset during active homing cycle",
        7 => "Homing fail. Safety door was opened during active homing cycle",
        8 => "Homing fail. Cycle failed to clear limit switch when pulling off. Try increasing pull-off setting or check wiring",
        9 => "Homing fail. Could not find limit switch within search distance",
        _ => "unknown alarm code",
    }
}

/// Why the flow controller refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum FlowError {
    /// The line alone is longer than GRBL's receive buffer.
    LineTooLong {
        /// Bytes in the line.
        len: usize,
    },
    /// The line does not fit next to the unacknowledged ones; wait for an `ok`.
    Full,
    /// An `ok`/`error:N` arrived with no line in flight.
    UnexpectedAck,
}

impl fmt::Display for FlowError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FlowError::LineTooLong { len } => {
                write!(
                    f,
                    "line of {len} bytes exceeds GRBL's {RX_BUFFER_SIZE}-byte buffer"
                )
            }
            FlowError::Full => f.write_str("GRBL receive buffer full"),
            FlowError::UnexpectedAck => f.write_str("acknowledgement with no line in flight"),
        }
    }
}

impl std::error::Error for FlowError {}

/// Character-counting flow control: tracks the byte length of every line sent but not yet
/// acknowledged, so that the sum never exceeds the controller's receive buffer.
#[derive(Debug, Clone)]
pub struct CharCounter {
    capacity: usize,
    in_flight: VecDeque<usize>,
    used: usize,
}

impl Default for CharCounter {
    fn default() -> Self {
        Self::new(RX_BUFFER_SIZE)
    }
}

impl CharCounter {
    /// A counter for a receive buffer of `capacity` bytes.
    pub fn new(capacity: usize) -> Self {
        CharCounter {
            capacity,
            in_flight: VecDeque::new(),
            used: 0,
        }
    }
    /// Whether a line of `len` bytes (newline included) may be sent now.
    pub fn can_send(&self, len: usize) -> bool {
        self.used + len <= self.capacity
    }
    /// Records that a line of `len` bytes is being sent. Refuses (and records nothing) if it
    /// would overflow the buffer.
    pub fn on_send(&mut self, len: usize) -> Result<(), FlowError> {
        if len > self.capacity {
            return Err(FlowError::LineTooLong { len });
        }
        if !self.can_send(len) {
            return Err(FlowError::Full);
        }
        self.in_flight.push_back(len);
        self.used += len;
        Ok(())
    }
    /// Records an `ok` or `error:N`: the oldest line left the buffer. Returns its length.
    pub fn on_ack(&mut self) -> Result<usize, FlowError> {
        let len = self.in_flight.pop_front().ok_or(FlowError::UnexpectedAck)?;
        self.used -= len;
        Ok(len)
    }
    /// Lines awaiting acknowledgement.
    pub fn pending(&self) -> usize {
        self.in_flight.len()
    }
    /// Bytes of the buffer taken by unacknowledged lines.
    pub fn used(&self) -> usize {
        self.used
    }
    /// A soft reset empties GRBL's buffer: forget everything in flight.
    pub fn reset(&mut self) {
        self.in_flight.clear();
        self.used = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    static STATUS_MPOS: &str = "<Idle|MPos:12.500,0.000,-1.250|FS:0,0|WCO:2.000,0.000,0.000>";
    static STATUS_WPOS_BF: &str = "<Run|WPos:3.000,4.000,5.000|Bf:15,128|F:600.0|Ov:100,100,100>";

    #[test]
    fn encode_moves_and_commands() {
        let m = Line::MoveAbs {
            axis: Axis::X,
            position: 12.5,
            feed: None,
        };
        assert_eq!(m.encode(), "G90 G0 X12.500\n");
        let m = Line::MoveAbs {
            axis: Axis::A,
            position: -0.0004,
            feed: Some(600.0),
        };
        assert_eq!(m.encode(), "G90 G1 A-0.000 F600.0\n");
        assert_eq!(Line::SyncDwell.encode(), "G4 P0\n");
        assert_eq!(Line::Unlock.encode(), "$X\n");
        assert_eq!(Line::Home.encode(), "$H\n");
        assert_eq!(Line::Metric.encode(), "G21\n");
        assert_eq!(Line::Settings.encode(), "$$\n");
        let o = Line::WorkOrigin {
            axis: Axis::X,
            machine: -100.0,
        };
        assert_eq!(o.encode(), "G10 L2 P1 X-100.000\n");
    }

    #[test]
    fn realtime_bytes_round_trip() {
        for r in [
            Realtime::Status,
            Realtime::FeedHold,
            Realtime::CycleStart,
            Realtime::SoftReset,
        ] {
            assert_eq!(Realtime::from_byte(r.byte()), Some(r));
        }
        assert_eq!(Realtime::SoftReset.byte(), 0x18);
        assert_eq!(Realtime::FeedHold.byte(), b'!');
        assert_eq!(Realtime::CycleStart.byte(), b'~');
        assert_eq!(Realtime::from_byte(b'G'), None);
    }

    #[test]
    fn parse_ok_error_alarm() {
        assert_eq!(parse_line("ok\r"), Ok(Response::Ok));
        assert_eq!(parse_line("error:15"), Ok(Response::Error(15)));
        assert_eq!(parse_line("ALARM:1"), Ok(Response::Alarm(1)));
        assert_eq!(parse_line("error:x"), Err(ParseError::BadNumber));
        assert!(error_meaning(15).starts_with("Jog target exceeds"));
        assert!(error_meaning(9).contains("alarm"));
        assert!(alarm_meaning(1).starts_with("Hard limit"));
        assert!(alarm_meaning(3).starts_with("Reset while in motion"));
        assert_eq!(alarm_meaning(200), "unknown alarm code");
    }

    #[test]
    fn parse_status_with_mpos_and_wco() {
        let Ok(Response::Status(s)) = parse_line(STATUS_MPOS) else {
            panic!("not a status: {:?}", parse_line(STATUS_MPOS));
        };
        assert_eq!(s.state, MachineState::Idle);
        assert_eq!(s.mpos.unwrap().as_slice(), &[12.5, 0.0, -1.25]);
        assert_eq!(s.feed, Some(0.0));
        assert_eq!(s.work_position(Axis::X, None), Some(10.5));
        assert_eq!(s.work_position(Axis::Z, None), Some(-1.25));
    }

    #[test]
    fn parse_status_with_wpos_buffer_and_substates() {
        let Ok(Response::Status(s)) = parse_line(STATUS_WPOS_BF) else {
            panic!("not a status");
        };
        assert_eq!(s.state, MachineState::Run);
        assert_eq!(s.buffer, Some((15, 128)));
        assert_eq!(s.feed, Some(600.0));
        assert_eq!(s.work_position(Axis::Y, None), Some(4.0));
        let Ok(Response::Status(h)) = parse_line("<Hold:1|MPos:0.000,0.000,0.000|FS:0,0>") else {
            panic!("not a status");
        };
        assert_eq!(h.state, MachineState::Hold(1));
        assert_eq!(h.state.to_string(), "Hold:1");
        // MPos with an offset learned from an earlier report.
        let wco = Some(Coords::new(&[1.0, 0.0, 0.0]));
        assert_eq!(h.work_position(Axis::X, wco), Some(-1.0));
        assert_eq!(
            parse_line("<Flying|MPos:0,0,0>"),
            Err(ParseError::BadStatus)
        );
        assert_eq!(parse_line("<Idle|MPos:a,0,0>"), Err(ParseError::BadNumber));
    }

    #[test]
    fn parse_banner_messages_settings() {
        assert_eq!(
            parse_line("Grbl 1.1h ['$' for help]"),
            Ok(Response::Banner { version: "1.1h" })
        );
        assert_eq!(
            parse_line("[MSG:'$H'|'$X' to unlock]"),
            Ok(Response::Message("'$H'|'$X' to unlock"))
        );
        assert_eq!(
            parse_line("[GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0]"),
            Ok(Response::Feedback(
                "GC:G0 G54 G17 G21 G90 G94 M5 M9 T0 F0 S0"
            ))
        );
        assert_eq!(
            parse_line("$22=1"),
            Ok(Response::Setting {
                number: 22,
                value: "1"
            })
        );
        assert_eq!(parse_line(""), Err(ParseError::Empty));
        assert_eq!(parse_line("hello"), Err(ParseError::Unrecognised));
    }

    #[test]
    fn char_counter_respects_128_byte_buffer() {
        let mut c = CharCounter::default();
        let line = Line::MoveAbs {
            axis: Axis::X,
            position: 100.0,
            feed: None,
        }
        .encode();
        assert_eq!(line.len(), 16);
        for _ in 0..8 {
            c.on_send(line.len()).unwrap();
        }
        assert_eq!(c.used(), 128);
        assert!(!c.can_send(1));
        assert_eq!(c.on_send(6), Err(FlowError::Full));
        assert_eq!(c.pending(), 8, "a refused line is not recorded");
        assert_eq!(c.on_ack(), Ok(16));
        assert!(c.can_send(16) && !c.can_send(17));
        c.reset();
        assert_eq!((c.used(), c.pending()), (0, 0));
        assert_eq!(c.on_ack(), Err(FlowError::UnexpectedAck));
        assert_eq!(c.on_send(129), Err(FlowError::LineTooLong { len: 129 }));
    }
}
