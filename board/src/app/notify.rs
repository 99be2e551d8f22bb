//! A tiny sd_notify(3) client: `READY=1`, `WATCHDOG=1`, `STOPPING=1`, `STATUS=...` sent as
//! datagrams to `$NOTIFY_SOCKET` (a path, or `@name` in the abstract namespace) with std's
//! `UnixDatagram`; no extra crate.
//!
//! Guarantees: without `$NOTIFY_SOCKET` (not started by systemd) every call is a no-op that
//! returns `Ok(false)`; a message is one datagram, newline-separated `KEY=value` lines, as
//! the protocol requires. [`Notifier::watchdog_interval`] is half of `$WATCHDOG_USEC` (the
//! keep-alive period systemd recommends), or `None` when no watchdog is configured for this
//! process.

use std::os::unix::net::UnixDatagram;
use std::time::Duration;

use crate::clock::Clock;
use crate::session::{Control, Event, Observer};

/// Where notifications go.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Notifier {
    socket: Option<String>,
    watchdog_usec: Option<u64>,
}

impl Notifier {
    /// From `$NOTIFY_SOCKET`, `$WATCHDOG_USEC` and `$WATCHDOG_PID` (which must be ours if
    /// set).
    pub fn from_env() -> Self {
        let socket = std::env::var("NOTIFY_SOCKET")
            .ok()
            .filter(|s| !s.is_empty());
        let pid_ok = std::env::var("WATCHDOG_PID")
            .ok()
            .is_none_or(|p| p.trim() == std::process::id().to_string());
        let watchdog_usec = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|v| v.trim().parse().ok())
            .filter(|_| pid_ok);
        Notifier {
            socket,
            watchdog_usec,
        }
    }

    /// To an explicit socket (tests, or a supervisor other than systemd).
    pub fn new(socket: Option<String>, watchdog_usec: Option<u64>) -> Self {
        Notifier {
            socket,
            watchdog_usec,
        }
    }

    /// How often to send `WATCHDOG=1`: half the configured timeout.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog_usec
            .filter(|&u| u > 0)
            .map(|u| Duration::from_micros(u / 2))
    }

    /// Sends `state` (e.g. `"READY=1\nSTATUS=homing"`). `Ok(false)` if there is no socket.
    pub fn notify(&self, state: &str) -> std::io::Result<bool> {
        let Some(path) = &self.socket else {
            return Ok(false);
        };
        let sock = UnixDatagram::unbound()?;
        if let Some(name) = path.strip_prefix('@') {
            use std::os::linux::net::SocketAddrExt;
            let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
            sock.send_to_addr(state.as_bytes(), &addr)?;
        } else {
            sock.send_to(state.as_bytes(), path)?;
        }
        Ok(true)
    }

    /// `READY=1`: start-up finished (devices open, arm homed).
    pub fn ready(&self) -> std::io::Result<bool> {
        self.notify("READY=1")
    }

    /// `WATCHDOG=1`: still alive.
    pub fn watchdog(&self) -> std::io::Result<bool> {
        self.notify("WATCHDOG=1")
    }

    /// `STOPPING=1`: shutting down cleanly.
    pub fn stopping(&self) -> std::io::Result<bool> {
        self.notify("STOPPING=1")
    }

    /// `STATUS=...`: one line shown by `systemctl status` (newlines become spaces).
    pub fn status(&self, text: &str) -> std::io::Result<bool> {
        self.notify(&format!("STATUS={}", text.replace('\n', " ")))
    }
}

/// An [`Observer`] wrapper that keeps the systemd watchdog fed from the session's own
/// progress: every event and checkpoint sends `WATCHDOG=1` if half the watchdog timeout has
/// passed since the last one (so a hung session is restarted, unlike a free-running ping
/// thread would allow), and each state change updates `STATUS=`.
#[derive(Debug)]
pub struct Watchdog<O, C> {
    inner: O,
    notifier: Notifier,
    clock: C,
    last_ping: Option<Duration>,
}

impl<O: Observer, C: Clock> Watchdog<O, C> {
    /// Wraps `inner`.
    pub fn new(inner: O, notifier: Notifier, clock: C) -> Self {
        Watchdog {
            inner,
            notifier,
            clock,
            last_ping: None,
        }
    }

    /// The wrapped observer.
    pub fn into_inner(self) -> O {
        self.inner
    }

    fn feed(&mut self) {
        let Some(every) = self.notifier.watchdog_interval() else {
            return;
        };
        let now = self.clock.now();
        if self.last_ping.is_none_or(|t| now - t >= every) {
            // A lost notification only risks a restart; it must not stop the session.
            let _ = self.notifier.watchdog();
            self.last_ping = Some(now);
        }
    }
}

impl<O: Observer, C: Clock> Observer for Watchdog<O, C> {
    fn event(&mut self, event: &Event<'_>) {
        if let Event::State(s) = event {
            let _ = self.notifier.status(s.name());
        }
        self.feed();
        self.inner.event(event);
    }
    fn checkpoint(&mut self) -> Control {
        self.feed();
        self.inner.checkpoint()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn recv(sock: &UnixDatagram) -> String {
        let mut buf = [0u8; 256];
        sock.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let n = sock.recv(&mut buf).unwrap();
        String::from_utf8(buf[..n].to_vec()).unwrap()
    }

    #[test]
    fn messages_reach_a_path_socket() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify.sock");
        let server = UnixDatagram::bind(&path).unwrap();
        let n = Notifier::new(Some(path.to_string_lossy().into_owned()), Some(10_000_000));
        assert!(n.ready().unwrap());
        assert_eq!(recv(&server), "READY=1");
        assert!(n.watchdog().unwrap());
        assert_eq!(recv(&server), "WATCHDOG=1");
        n.status("capturing\nlight 3/7").unwrap();
        assert_eq!(recv(&server), "STATUS=capturing light 3/7");
        n.stopping().unwrap();
        assert_eq!(recv(&server), "STOPPING=1");
        assert_eq!(n.watchdog_interval(), Some(Duration::from_secs(5)));
    }

    #[test]
    fn messages_reach_an_abstract_socket() {
        use std::os::linux::net::SocketAddrExt;
        let name = format!("spherefit-notify-test-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let server = UnixDatagram::bind_addr(&addr).unwrap();
        let n = Notifier::new(Some(format!("@{name}")), None);
        assert!(n.ready().unwrap());
        assert_eq!(recv(&server), "READY=1");
        assert_eq!(n.watchdog_interval(), None);
    }

    #[test]
    fn watchdog_wrapper_pings_at_half_the_timeout_and_reports_state() {
        use crate::clock::ManualClock;
        use crate::session::{Quiet, State};
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wd.sock");
        let server = UnixDatagram::bind(&path).unwrap();
        server.set_nonblocking(true).unwrap();
        let clock = ManualClock::new();
        let n = Notifier::new(Some(path.to_string_lossy().into_owned()), Some(2_000_000));
        let mut w = Watchdog::new(Quiet, n, clock.clone());
        let drain = || {
            let mut got = Vec::new();
            let mut buf = [0u8; 64];
            while let Ok(k) = server.recv(&mut buf) {
                got.push(String::from_utf8(buf[..k].to_vec()).unwrap());
            }
            got
        };
        assert_eq!(w.checkpoint(), Control::Continue);
        assert_eq!(drain(), ["WATCHDOG=1"]);
        clock.advance(Duration::from_millis(500));
        w.checkpoint();
        assert!(drain().is_empty(), "pinged before the 1 s interval");
        clock.advance(Duration::from_millis(500));
        w.event(&Event::State(State::Moving));
        assert_eq!(drain(), ["STATUS=moving", "WATCHDOG=1"]);
    }

    #[test]
    fn without_a_socket_nothing_is_sent() {
        let n = Notifier::new(None, None);
        assert!(!n.ready().unwrap());
        assert!(!n.watchdog().unwrap());
    }
}
