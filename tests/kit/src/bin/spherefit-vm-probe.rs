//! `spherefit-vm-probe`: the VM test's helper (tests/vm/run.sh). Test support, never shipped.
//!
//! * `switch` (in the VM): plays the stepper's home switch on a `gpio-sim` chip. It reads the
//!   `gpio_value` tracepoints (ftrace, `mono` clock = `CLOCK_MONOTONIC`, the V4L2 timestamp
//!   clock) from `trace_pipe`, counts STEP rising edges signed by DIR, and presses the switch
//!   (the simulated line's pull) while the count is at or below `--at`. Every event line goes
//!   to `--log`; it exits on the trace marker `spherefit-probe-stop`.
//! * `grbl-peer` (on the host): the test kit's GRBL peer with switches
//!   ([`PeerConfig::with_switches`]) on a pty; writes the pty path to `--path-file` and runs
//!   until killed.
//! * `analyse` (on the host): from a switch log (gpio and `v4l2_dqbuf` tracepoints) and a
//!   recording, per live position: when each recorded frame was generated against the end
//!   of its move + settle (issue 11 item 1), and the frames the rig dequeued but did not
//!   record (dropped per move); the enable line at the end (item 4); step intervals at
//!   cruise against the configured rate (item 10). Prints `key=value` figures, exits 1 if a
//!   check fails.
//! * `camera` (in the VM): the raw V4L2 stream, frame by frame (see [`camera`]).
#![forbid(unsafe_code)]

use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use spherefit_testkit::grbl_peer::{GrblPeer, PeerConfig};

const STOP_MARKER: &str = "spherefit-probe-stop";

fn arg<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
}

fn need<'a>(args: &'a [String], name: &str) -> Result<&'a str, String> {
    arg(args, name).ok_or_else(|| format!("missing {name}"))
}

fn num<T: std::str::FromStr>(args: &[String], name: &str) -> Result<T, String> {
    need(args, name)?
        .parse()
        .map_err(|_| format!("{name}: not a number"))
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let r = match args.first().map(String::as_str) {
        Some("switch") => switch(&args),
        Some("grbl-peer") => grbl_peer(&args),
        Some("analyse") => analyse(&args),
        Some("camera") => camera(&args),
        _ => Err("usage: spherefit-vm-probe switch|grbl-peer|analyse|camera ...".into()),
    };
    match r {
        Ok(code) => code,
        Err(e) => {
            eprintln!("spherefit-vm-probe: {e}");
            ExitCode::FAILURE
        }
    }
}

/// One `gpio_value` event: time (µs, CLOCK_MONOTONIC), line number, set/get, value.
#[derive(Debug, Clone, Copy, PartialEq)]
struct GpioEvent {
    t_us: u64,
    gpio: u32,
    set: bool,
    value: bool,
}

/// `task-pid [cpu] flags 123.456789: gpio_value: 508 set 1`.
fn parse_event(line: &str) -> Option<GpioEvent> {
    let (head, tail) = line.split_once(": gpio_value: ")?;
    let ts = head.rsplit(' ').next()?;
    let (s, us) = ts.split_once('.')?;
    let t_us = s.trim().parse::<u64>().ok()? * 1_000_000 + us.get(..6)?.parse::<u64>().ok()?;
    let mut w = tail.split_whitespace();
    let gpio = w.next()?.parse().ok()?;
    let set = w.next()? == "set";
    let value = w.next()? != "0";
    Some(GpioEvent {
        t_us,
        gpio,
        set,
        value,
    })
}

/// One `v4l2_dqbuf` event: when it was dequeued (µs, CLOCK_MONOTONIC), by which task,
/// the buffer's timestamp (µs) and sequence.
#[derive(Debug, Clone, PartialEq)]
struct Dqbuf {
    t_us: u64,
    task: String,
    stamp_us: u64,
    sequence: u64,
}

/// `rig-12 [000] ..... 16.272274: v4l2_dqbuf: minor = 0, index = 0, ..., timestamp =
/// 16416205000, timecode = { ... }, sequence = 0`.
fn parse_dqbuf(line: &str) -> Option<Dqbuf> {
    let (head, tail) = line.split_once(": v4l2_dqbuf: ")?;
    let mut words = head.split_whitespace();
    let task = words.next()?;
    let task = task
        .rsplit_once('-')
        .map_or(task, |(name, _pid)| name)
        .to_string();
    let ts = head.rsplit(' ').next()?;
    let (s, us) = ts.split_once('.')?;
    let t_us = s.trim().parse::<u64>().ok()? * 1_000_000 + us.get(..6)?.parse::<u64>().ok()?;
    let field = |name: &str| -> Option<u64> {
        let (_, rest) = tail.split_once(&format!(" {name} = "))?;
        rest.split(|c: char| !c.is_ascii_digit())
            .next()?
            .parse()
            .ok()
    };
    Some(Dqbuf {
        t_us,
        task,
        stamp_us: field("timestamp")? / 1000,
        sequence: field("sequence")?,
    })
}

/// The marker time of `echo TEXT > trace_marker` lines: `... 12.345678: tracing_mark_write: TEXT`.
fn parse_marker(line: &str) -> Option<(u64, &str)> {
    let (head, text) = line.split_once(": tracing_mark_write: ")?;
    let ts = head.rsplit(' ').next()?;
    let (s, us) = ts.split_once('.')?;
    let t = s.trim().parse::<u64>().ok()? * 1_000_000 + us.get(..6)?.parse::<u64>().ok()?;
    Some((t, text.trim()))
}

fn write_sys(path: &Path, value: &str) -> Result<(), String> {
    std::fs::write(path, value).map_err(|e| format!("{}: {e}", path.display()))
}

fn switch(args: &[String]) -> Result<ExitCode, String> {
    let base: u32 = num(args, "--base")?;
    let step = base + num::<u32>(args, "--step")?;
    let dir = base + num::<u32>(args, "--dir")?;
    let pull = PathBuf::from(need(args, "--home-pull")?);
    let at: i64 = num(args, "--at")?;
    let never = args.iter().any(|a| a == "--never");
    let log = PathBuf::from(need(args, "--log")?);
    let tracing = Path::new("/sys/kernel/tracing");
    let mut out =
        BufWriter::new(std::fs::File::create(&log).map_err(|e| format!("{}: {e}", log.display()))?);
    let pipe = std::fs::File::open(tracing.join("trace_pipe")).map_err(|e| e.to_string())?;
    let (mut count, mut dir_high, mut step_high, mut pressed) = (0i64, false, false, false);
    // Active low: released = pulled up.
    write_sys(&pull, "pull-up")?;
    for line in BufReader::new(pipe).lines() {
        let line = line.map_err(|e| e.to_string())?;
        writeln!(out, "{line}").map_err(|e| e.to_string())?;
        if let Some((_, text)) = parse_marker(&line) {
            if text == STOP_MARKER {
                break;
            }
            continue;
        }
        let Some(e) = parse_event(&line) else {
            continue;
        };
        if !e.set {
            continue;
        }
        if e.gpio == dir {
            dir_high = e.value;
        } else if e.gpio == step {
            if e.value && !step_high {
                count += if dir_high { 1 } else { -1 };
                let now = !never && count <= at;
                if now != pressed {
                    pressed = now;
                    write_sys(&pull, if pressed { "pull-down" } else { "pull-up" })?;
                    writeln!(out, "# switch {} at count {count}", u8::from(pressed))
                        .map_err(|e| e.to_string())?;
                }
            }
            step_high = e.value;
        }
    }
    out.flush().map_err(|e| e.to_string())?;
    Ok(ExitCode::SUCCESS)
}

fn grbl_peer(args: &[String]) -> Result<ExitCode, String> {
    let path_file = PathBuf::from(need(args, "--path-file")?);
    let peer = GrblPeer::spawn(PeerConfig {
        rate_per_s: 400.0,
        home_time: Duration::from_millis(300),
        ..PeerConfig::with_switches()
    })
    .map_err(|e| format!("pty: {e}"))?;
    std::fs::write(&path_file, peer.path()).map_err(|e| e.to_string())?;
    let log_file = arg(args, "--log").map(PathBuf::from);
    loop {
        std::thread::sleep(Duration::from_millis(500));
        if let Some(f) = &log_file {
            let log = peer.log();
            let text = format!(
                "lines={}\nmoves={:?}\nresets={}\nposition={}\n{}\n",
                log.lines.len(),
                log.moves,
                log.resets,
                peer.position(),
                log.lines.join("\n")
            );
            let _ = std::fs::write(f, text);
        }
    }
}

/// A run of STEP rising edges with no gap longer than `gap_us`.
#[derive(Debug, Clone)]
struct Burst {
    edges: Vec<u64>,
}

fn analyse(args: &[String]) -> Result<ExitCode, String> {
    let log = PathBuf::from(need(args, "--log")?);
    let base: u32 = num(args, "--base")?;
    let step = base + num::<u32>(args, "--step")?;
    let enable = base + num::<u32>(args, "--enable")?;
    let session = need(args, "--session")?;
    let settle_us: u64 = num::<u64>(args, "--settle-ms")? * 1000;
    let cruise_hz: f64 = num(args, "--cruise-steps-per-s")?;
    let text = std::fs::read_to_string(&log).map_err(|e| format!("{}: {e}", log.display()))?;
    // The events between the markers `session NAME` and the next `session` marker.
    let mut inside = false;
    let mut events = Vec::new();
    let mut dqbufs = Vec::new();
    for line in text.lines() {
        if let Some((_, m)) = parse_marker(line) {
            if let Some(name) = m.strip_prefix("session ") {
                inside = name == session;
            }
            continue;
        }
        if inside {
            if let Some(e) = parse_event(line) {
                events.push(e);
            } else if let Some(d) = parse_dqbuf(line) {
                // The rig's own dequeues (the probe's are not in a session).
                if d.task.starts_with("spherefit-rig") {
                    dqbufs.push(d);
                }
            }
        }
    }
    if events.is_empty() {
        return Err(format!(
            "no gpio events for session {session} in {}",
            log.display()
        ));
    }
    let mut failed = Vec::new();
    // Item 4: the enable line's last value (active low: high = disabled).
    let last_enable = events.iter().rev().find(|e| e.set && e.gpio == enable);
    let disabled = last_enable.is_some_and(|e| e.value);
    println!(
        "session={session} enable_last={}",
        last_enable.map_or("-".into(), |e| u8::from(e.value).to_string())
    );
    if !disabled {
        failed.push("the driver was left enabled at the end".to_string());
    }
    // Bursts of STEP rising edges.
    let mut edges = Vec::new();
    let mut high = false;
    for e in events.iter().filter(|e| e.set && e.gpio == step) {
        if e.value && !high {
            edges.push(e.t_us);
        }
        high = e.value;
    }
    let mut bursts: Vec<Burst> = Vec::new();
    for &t in &edges {
        match bursts.last_mut() {
            Some(b) if t - b.edges.last().copied().unwrap_or(t) < 100_000 => b.edges.push(t),
            _ => bursts.push(Burst { edges: vec![t] }),
        }
    }
    println!(
        "session={session} step_edges={} moves={}",
        edges.len(),
        bursts.len()
    );
    // Item 10: intervals at cruise, the middle third of every move of ≥ 60 steps after the
    // session's homing (its first `--homing-moves` bursts, default 1: homing runs at its own
    // speed). Every such move counts, however slow it ran.
    let nominal = 1e6 / cruise_hz;
    let homing_moves: usize = arg(args, "--homing-moves").map_or(Ok(1), |v| {
        v.parse().map_err(|e| format!("--homing-moves {v}: {e}"))
    })?;
    let mut dev: Vec<f64> = Vec::new();
    let (mut cruise_steps, mut cruise_time, mut cruise_moves) = (0usize, 0.0f64, 0usize);
    for b in bursts
        .iter()
        .skip(homing_moves)
        .filter(|b| b.edges.len() >= 60)
    {
        let n = b.edges.len();
        cruise_moves += 1;
        let mid = &b.edges[n / 3..2 * n / 3];
        for w in mid.windows(2) {
            let dt = (w[1] - w[0]) as f64;
            dev.push((dt - nominal).abs());
            cruise_time += dt;
            cruise_steps += 1;
        }
    }
    if let Some(jitter) = jitter_figures(&mut dev) {
        let rate = cruise_steps as f64 / (cruise_time * 1e-6);
        println!(
            "session={session} cruise_moves={cruise_moves} cruise_intervals={cruise_steps} cruise_nominal_us={nominal:.0} cruise_rate_ratio={:.3} jitter_p50_us={:.0} jitter_p99_us={:.0} jitter_max_us={:.0}",
            rate / cruise_hz,
            jitter.0,
            jitter.1,
            jitter.2
        );
        if let Some(limit) = arg(args, "--max-stall-us").and_then(|v| v.parse::<f64>().ok()) {
            if jitter.2 > limit {
                failed.push(format!(
                    "a cruise interval was {:.0} µs off (limit {limit:.0})",
                    jitter.2
                ));
            }
        }
        if let Some(limit) = arg(args, "--max-median-jitter-us").and_then(|v| v.parse::<f64>().ok())
        {
            if jitter.0 > limit {
                failed.push(format!(
                    "the median cruise interval was {:.0} µs off (limit {limit:.0})",
                    jitter.0
                ));
            }
        }
        if let Some(r) = arg(args, "--min-rate-ratio").and_then(|v| v.parse::<f64>().ok()) {
            if rate / cruise_hz < r {
                failed.push(format!(
                    "cruise ran at {:.2} of the configured rate (limit {r})",
                    rate / cruise_hz
                ));
            }
        }
    } else if arg(args, "--max-stall-us").is_some() {
        failed.push("no move at cruise to time".into());
    }
    // Item 1: every recorded frame of a position this session captured was generated after
    // its move's last step + settle. The driver's stamp is not the time the frame was
    // taken (vivid stamps the generation time plus `--stamp-offset-us`, 0.9 frame periods;
    // `spherefit-vm-probe camera` measures the period), so each frame is found by its
    // stamp among the session's traced dequeues, and its generation time is the stamp less
    // the offset, and no later than its dequeue. A position's move is the last one that
    // ended before its first frame was dequeued; positions none of whose frames this
    // session dequeued were captured by another session.
    if let Some(rec) = arg(args, "--recording") {
        let offset_us: u64 = num(args, "--stamp-offset-us")?;
        let m =
            spherefit_board::storage::read_manifest(Path::new(rec)).map_err(|e| e.to_string())?;
        let mut drops = Vec::new();
        for (k, pos) in m.positions.iter().enumerate() {
            let found: Vec<Option<&Dqbuf>> = pos
                .frames
                .iter()
                .map(|f| dqbufs.iter().find(|d| d.stamp_us == f.timestamp_us))
                .collect();
            if found.iter().all(Option::is_none) {
                continue;
            }
            let Some(Some(first)) = found.first() else {
                failed.push(format!(
                    "position {k}: its first frame is not among this session's dequeues"
                ));
                continue;
            };
            let Some(mv) = bursts
                .iter()
                .rev()
                .find(|b| b.edges.last().is_some_and(|&t| t < first.t_us))
            else {
                failed.push(format!("position {k}: no move before its first frame"));
                continue;
            };
            let rest = mv.edges.last().copied().unwrap_or(0) + settle_us;
            let mut earliest = i64::MAX;
            let mut last_dq = first.t_us;
            for (i, (f, d)) in pos.frames.iter().zip(&found).enumerate() {
                let Some(d) = d else {
                    failed.push(format!(
                        "position {k} frame {i}: stamp {} µs not among this session's dequeues",
                        f.timestamp_us
                    ));
                    continue;
                };
                let generated = f.timestamp_us.saturating_sub(offset_us).min(d.t_us);
                earliest = earliest.min(generated as i64 - rest as i64);
                if generated < rest {
                    failed.push(format!(
                        "position {k} frame {i}: generated at {generated} µs, {} µs before the arm came to rest",
                        rest - generated
                    ));
                }
                last_dq = last_dq.max(d.t_us);
            }
            // Dequeued by the rig between rest and the position's last recorded frame, and
            // not recorded: dropped by the camera's gate.
            let dequeued = dqbufs
                .iter()
                .filter(|d| d.t_us >= rest && d.t_us <= last_dq)
                .count();
            let dropped = dequeued.saturating_sub(pos.frames.len());
            drops.push(dropped);
            println!(
                "session={session} position={k} frames={} dequeued={dequeued} dropped={dropped} first_generated_after_rest_us={earliest}",
                pos.frames.len()
            );
        }
        if drops.is_empty() {
            failed.push("no recorded position was captured in this session".into());
        } else {
            println!(
                "session={session} positions={} dropped_per_move_mean={:.1} dropped_per_move_max={}",
                drops.len(),
                drops.iter().sum::<usize>() as f64 / drops.len() as f64,
                drops.iter().max().copied().unwrap_or(0)
            );
        }
    }
    for f in &failed {
        println!("FAIL session={session}: {f}");
    }
    Ok(if failed.is_empty() {
        println!("ok session={session}");
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Measures the camera the rig would see (`--device`, YUYV `--width`×`--height`): per
/// dequeued frame its sequence, V4L2 timestamp, the CLOCK_MONOTONIC time it was dequeued,
/// the timestamp flags, and its mean level and clipped fraction through the board's own
/// conversion; with exposure changes and a stream restart (as at a new position) between
/// runs of `--frames` frames. One `key=value` line per frame or step.
fn camera(args: &[String]) -> Result<ExitCode, String> {
    use spherefit_board::clock::monotonic_now;
    use spherefit_board::device::pixfmt::{convert, mean_level, PixelFormat};
    use v4l::buffer::{Flags, Type};
    use v4l::control::{Control, Value};
    use v4l::io::mmap::Stream;
    use v4l::io::traits::{CaptureStream, Stream as _};
    use v4l::video::Capture;

    let path = need(args, "--device")?;
    let w: u32 = num(args, "--width")?;
    let h: u32 = num(args, "--height")?;
    let frames: usize = num(args, "--frames")?;
    let exposures: Vec<u32> = need(args, "--exposure-units")?
        .split(',')
        .map(|v| {
            v.parse()
                .map_err(|_| "--exposure-units: not a number".to_string())
        })
        .collect::<Result<_, _>>()?;
    let e = |during: &'static str| move |err: std::io::Error| format!("{path}: {during}: {err}");
    let dev = v4l::Device::with_path(path).map_err(e("open"))?;
    let mut fmt = dev.format().map_err(e("get format"))?;
    fmt.fourcc = v4l::FourCC::new(b"YUYV");
    fmt.width = w;
    fmt.height = h;
    let fmt = dev.set_format(&fmt).map_err(e("set format"))?;
    let params = dev.params().map_err(e("get params"))?;
    let interval_us =
        1e6 * f64::from(params.interval.numerator) / f64::from(params.interval.denominator.max(1));
    println!(
        "camera format={} {}x{} interval={}/{} interval_us={interval_us:.0}",
        fmt.fourcc, fmt.width, fmt.height, params.interval.numerator, params.interval.denominator
    );
    // How far the stamps run ahead of (positive) or behind the dequeue.
    let mut ahead = Vec::new();
    let set = |units: u32| -> Result<(), String> {
        dev.set_control(Control {
            id: 0x009a_0901,
            value: Value::Integer(1),
        })
        .map_err(e("manual exposure"))?;
        dev.set_control(Control {
            id: 0x009a_0902,
            value: Value::Integer(i64::from(units)),
        })
        .map_err(e("exposure"))
    };
    let mut stream = Stream::with_buffers(&dev, Type::VideoCapture, 4).map_err(e("mmap"))?;
    let mut samples = Vec::new();
    let us = |d: Duration| d.as_micros() as u64;
    for (run, &units) in exposures.iter().enumerate() {
        if run > 0 && run % 2 == 0 {
            // A new position: STREAMOFF, a stand-in for the move, then the rest time.
            stream.stop().map_err(e("streamoff"))?;
            std::thread::sleep(Duration::from_millis(300));
            println!("camera step=restart rest_us={}", us(monotonic_now()));
        }
        set(units)?;
        println!(
            "camera step=exposure units={units} at_us={}",
            us(monotonic_now())
        );
        for _ in 0..frames {
            let (buf, meta) = stream.next().map_err(e("dequeue"))?;
            let dq = us(monotonic_now());
            let ts = meta.timestamp.sec as u64 * 1_000_000 + meta.timestamp.usec as u64;
            let mono = meta.flags & Flags::TIMESTAMP_MASK == Flags::TIMESTAMP_MONOTONIC;
            let soe = meta.flags & Flags::TSTAMP_SRC_MASK == Flags::TSTAMP_SRC_SOE;
            let stride = (fmt.stride as usize).max(w as usize * 2);
            let (_, depth) = convert(
                PixelFormat::Yuyv,
                buf,
                w as usize,
                h as usize,
                stride,
                &mut samples,
            )
            .map_err(|err| err.to_string())?;
            let max = (1u32 << depth) - 1;
            let clipped = samples.iter().filter(|&&v| u32::from(v) >= max).count();
            ahead.push(ts as i64 - dq as i64);
            println!(
                "camera frame seq={} ts_us={ts} dq_us={dq} dq_minus_ts_us={} mono={} soe={} units={units} mean={:.1} clipped={:.3}",
                meta.sequence,
                dq as i64 - ts as i64,
                u8::from(mono),
                u8::from(soe),
                mean_level(&samples, 7),
                clipped as f64 / samples.len().max(1) as f64
            );
        }
    }
    stream.stop().map_err(e("streamoff"))?;
    println!(
        "camera summary interval_us={interval_us:.0} frames={} stamp_ahead_of_dequeue_us_min={} stamp_ahead_of_dequeue_us_max={}",
        ahead.len(),
        ahead.iter().min().copied().unwrap_or(0),
        ahead.iter().max().copied().unwrap_or(0)
    );
    Ok(ExitCode::SUCCESS)
}

/// Median, 99th percentile and maximum of `v` (sorted in place).
fn jitter_figures(v: &mut [f64]) -> Option<(f64, f64, f64)> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    Some((at(0.5), at(0.99), v[v.len() - 1]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_gpio_and_marker_lines() {
        let e = parse_event("   spherefit-rig-88  [000] .....    12.345678: gpio_value: 508 set 1")
            .unwrap();
        assert_eq!(
            e,
            GpioEvent {
                t_us: 12_345_678,
                gpio: 508,
                set: true,
                value: true
            }
        );
        let e = parse_event("sh-1 [001] ..... 3.000001: gpio_value: 511 get 0").unwrap();
        assert!(!e.set && !e.value && e.t_us == 3_000_001);
        assert_eq!(
            parse_marker("sh-1 [0] ..... 5.000002: tracing_mark_write: session s2"),
            Some((5_000_002, "session s2"))
        );
        assert_eq!(parse_event("garbage"), None);
        let d = parse_dqbuf(" spherefit-rig-134     [001] .....    16.272274: v4l2_dqbuf: minor = 0, index = 0, type = VIDEO_CAPTURE, bytesused = 230400, flags = MAPPED|TIMESTAMP_UNKNOWN|TIMESTAMP_MONOTONIC, field = NONE, timestamp = 16416205000, timecode = { type = 0x0, flags = , frames = 0, seconds = 0, minutes = 0, hours = 0, userbits = { 0 0 0 0 } }, sequence = 7").unwrap();
        assert_eq!(
            d,
            Dqbuf {
                t_us: 16_272_274,
                task: "spherefit-rig".into(),
                stamp_us: 16_416_205,
                sequence: 7
            }
        );
    }
}
