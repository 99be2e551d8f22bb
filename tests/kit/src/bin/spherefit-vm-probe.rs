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
//! * `analyse` (on the host): from a switch log and a recording, per live position: the
//!   frames' exposure start against the end of its move + settle (issue 11 item 1), frames
//!   dropped; the enable line at the end (item 4); step intervals at cruise against the
//!   configured rate (item 10). Prints `key=value` figures, exits 1 if a check fails.
#![forbid(unsafe_code)]

use std::collections::BTreeMap;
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
        _ => Err("usage: spherefit-vm-probe switch|grbl-peer|analyse ...".into()),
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
    // Item 10: intervals at cruise (the middle third of bursts of ≥ 60 steps).
    let nominal = 1e6 / cruise_hz;
    let mut dev: Vec<f64> = Vec::new();
    let (mut cruise_steps, mut cruise_time) = (0usize, 0.0f64);
    for b in bursts.iter().filter(|b| b.edges.len() >= 60) {
        let n = b.edges.len();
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
            "session={session} cruise_nominal_us={nominal:.0} cruise_rate_ratio={:.3} jitter_p50_us={:.0} jitter_p99_us={:.0} jitter_max_us={:.0}",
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
        if let Some(r) = arg(args, "--min-rate-ratio").and_then(|v| v.parse::<f64>().ok()) {
            if rate / cruise_hz < r {
                failed.push(format!(
                    "cruise ran at {:.2} of the configured rate (limit {r})",
                    rate / cruise_hz
                ));
            }
        }
    }
    // Item 1: every frame of a live position exposed after its move's last step + settle.
    if let Some(rec) = arg(args, "--recording") {
        let m =
            spherefit_board::storage::read_manifest(Path::new(rec)).map_err(|e| e.to_string())?;
        let first_live: usize = arg(args, "--first-live")
            .and_then(|v| v.parse().ok())
            .unwrap_or(0);
        let live = &m.positions[first_live.min(m.positions.len())..];
        // The last `live.len()` bursts are the session's position moves (homing comes first).
        if bursts.len() < live.len() {
            failed.push(format!(
                "{} moves traced for {} live positions",
                bursts.len(),
                live.len()
            ));
        } else {
            let moves = &bursts[bursts.len() - live.len()..];
            let mut dropped = BTreeMap::new();
            for (j, (pos, mv)) in live.iter().zip(moves).enumerate() {
                let k = first_live + j;
                let end = mv.edges.last().copied().unwrap_or(0) + settle_us;
                for (i, f) in pos.frames.iter().enumerate() {
                    let start = f
                        .timestamp_us
                        .saturating_sub((f.exposure_reported_s * 1e6).ceil() as u64);
                    if start < end {
                        failed.push(format!(
                            "position {k} frame {i}: exposed from {start} µs, {} µs before the arm came to rest",
                            end - start
                        ));
                    }
                }
                // After STREAMON the driver's sequence restarts at 0: the first frame's
                // sequence is the frames dropped before it.
                dropped.insert(k, pos.frames.first().map_or(0, |f| f.sequence));
                let first = pos
                    .frames
                    .first()
                    .map_or(0, |f| f.timestamp_us as i64 - end as i64);
                println!("session={session} position={k} first_frame_after_rest_us={first} first_sequence={}", dropped[&k]);
            }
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
    }
}
