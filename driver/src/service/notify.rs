//! The service manager's notification protocol (`sd_notify(3)`): one datagram of
//! `KEY=VALUE` lines to the Unix socket systemd names in `$NOTIFY_SOCKET` (a path, or
//! an abstract name after `@`). `READY=1` once the bus is up and the socket served
//! (the unit is `Type=notify`), `STOPPING=1` on the way down, `WATCHDOG=1` every half
//! `$WATCHDOG_USEC` while the control loop's cycle count advances, and `STATUS=` lines
//! for `systemctl status`. Without `$NOTIFY_SOCKET` every call does nothing.

use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::time::Duration;

/// Where notifications go, and the watchdog period the unit asked for.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SystemdNotify {
    /// The notification socket (`$NOTIFY_SOCKET`): a path, or `@name` (abstract).
    pub socket: Option<PathBuf>,
    /// `$WATCHDOG_USEC`: the service must send `WATCHDOG=1` within this period.
    pub watchdog: Option<Duration>,
}

impl SystemdNotify {
    /// From `$NOTIFY_SOCKET` and `$WATCHDOG_USEC` (honoured only when `$WATCHDOG_PID`
    /// is absent or this process's pid, as `sd_watchdog_enabled(3)` does).
    pub fn from_env() -> Self {
        let socket = std::env::var_os("NOTIFY_SOCKET").map(PathBuf::from);
        let for_us = std::env::var("WATCHDOG_PID")
            .ok()
            .is_none_or(|p| p.parse() == Ok(std::process::id()));
        let watchdog = std::env::var("WATCHDOG_USEC")
            .ok()
            .and_then(|u| u.parse::<u64>().ok())
            .filter(|&u| u > 0 && for_us)
            .map(Duration::from_micros);
        Self { socket, watchdog }
    }

    /// Sends `state` (newline-separated `KEY=VALUE` lines); errors are the caller's to
    /// log once.
    pub fn send(&self, state: &str) -> std::io::Result<()> {
        let Some(path) = &self.socket else {
            return Ok(());
        };
        let s = UnixDatagram::unbound()?;
        let text = path.to_string_lossy();
        match text.strip_prefix('@') {
            Some(name) => {
                use std::os::linux::net::SocketAddrExt;
                let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
                s.send_to_addr(state.as_bytes(), &addr)?;
            }
            None => {
                s.send_to(state.as_bytes(), path)?;
            }
        }
        Ok(())
    }

    /// How often to send `WATCHDOG=1`: half the unit's period, as systemd advises.
    pub fn watchdog_interval(&self) -> Option<Duration> {
        self.watchdog.map(|w| w / 2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_notification_reaches_the_socket_named() {
        let dir = std::env::temp_dir().join(format!("sea-notify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("notify.sock");
        let _ = std::fs::remove_file(&path);
        let rx = UnixDatagram::bind(&path).unwrap();
        let n = SystemdNotify {
            socket: Some(path.clone()),
            watchdog: Some(Duration::from_secs(2)),
        };
        n.send("READY=1\nSTATUS=running").unwrap();
        let mut buf = [0u8; 64];
        let len = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"READY=1\nSTATUS=running");
        assert_eq!(n.watchdog_interval(), Some(Duration::from_secs(1)));
        // Abstract names too.
        use std::os::linux::net::SocketAddrExt;
        let name = format!("sea-notify-test-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
        let rx = UnixDatagram::bind_addr(&addr).unwrap();
        let n = SystemdNotify {
            socket: Some(PathBuf::from(format!("@{name}"))),
            watchdog: None,
        };
        n.send("STOPPING=1").unwrap();
        let len = rx.recv(&mut buf).unwrap();
        assert_eq!(&buf[..len], b"STOPPING=1");
        // None: nothing to do.
        assert!(SystemdNotify::default().send("READY=1").is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
