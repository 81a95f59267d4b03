//! The runtime control of a running simulator (`vcan-sim --control PATH`): a Unix stream
//! socket, one text command per line, each answered by one line, `ok` or
//! `error: REASON`.
//!
//! A command is a fault of [`crate::fault`] with its words separated by spaces (or `:`),
//! optionally with a trigger: `burst 5`, `drop 0.01`, `delay encoder 3`,
//! `heartbeat drive off`, `emcy drive 0x2310`, `leave-operation`, `glitch 5000`,
//! `slow 30`, `clear`, `burst 5 @sync:2000`. Besides: `help` (answers `ok: ` and the
//! syntax) and `ping` (`ok`). `ok` means the simulator has queued it; it acts within one
//! poll (10 ms), or at its trigger. Blank lines are ignored; a line longer than
//! [`MAX_LINE`] bytes or not UTF-8 is answered with an error. Any number of clients.
//!
//! The socket file is created with mode 0600 (the simulator's user only); a stale file
//! from a simulator that died is replaced, a live one is refused. It is removed when the
//! server is dropped.
//!
//! ```sh
//! vcan-sim --can vcan0 --control /tmp/vcan-sim.sock &
//! echo 'heartbeat drive off' | socat - UNIX-CONNECT:/tmp/vcan-sim.sock
//! ```

use std::io::{ErrorKind, Read, Write};
use std::os::unix::fs::{FileTypeExt, PermissionsExt};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::fault::{SYNTAX, ScheduledFault};
use crate::simulator::SimHandle;

/// The longest command line, bytes.
pub const MAX_LINE: usize = 1024;

/// How often the server threads look at their stop flag.
const POLL: Duration = Duration::from_millis(50);

/// Why the control socket cannot be created.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// Another live simulator answers on the path.
    #[error(
        "the control socket {} is in use by a running process; stop it or give another --control PATH",
        path.display()
    )]
    InUse {
        /// The socket path.
        path: PathBuf,
    },
    /// The path is something other than a socket.
    #[error(
        "{} exists and is not a socket; give another --control PATH",
        path.display()
    )]
    NotASocket {
        /// The path.
        path: PathBuf,
    },
    /// Binding or setting up the socket failed.
    #[error(
        "cannot create the control socket {} (does its directory exist and is it writable?)",
        path.display()
    )]
    Io {
        /// The socket path.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

/// The answer to one command line (without the newline): `ok`, `ok: ...` or
/// `error: ...`. Queues the fault on `handle`.
pub fn answer(line: &str, handle: &SimHandle) -> String {
    match line.trim() {
        "help" => format!("ok: {SYNTAX}"),
        "ping" => "ok".into(),
        cmd => match cmd.parse::<ScheduledFault>() {
            Ok(f) if handle.schedule(f) => "ok".into(),
            Ok(_) => "error: the simulator has stopped".into(),
            Err(e) => format!("error: {e}"),
        },
    }
}

/// A running control socket; dropping it stops its threads and removes the file.
#[derive(Debug)]
pub struct ControlServer {
    path: PathBuf,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl ControlServer {
    /// Creates the socket at `path` and serves it on its own threads, injecting into
    /// the simulator of `handle`.
    pub fn start(path: &Path, handle: SimHandle) -> Result<Self, ControlError> {
        let io = |source| ControlError::Io {
            path: path.to_path_buf(),
            source,
        };
        if let Ok(meta) = std::fs::symlink_metadata(path) {
            if !meta.file_type().is_socket() {
                return Err(ControlError::NotASocket {
                    path: path.to_path_buf(),
                });
            }
            if UnixStream::connect(path).is_ok() {
                return Err(ControlError::InUse {
                    path: path.to_path_buf(),
                });
            }
            std::fs::remove_file(path).map_err(io)?;
        }
        let listener = UnixListener::bind(path).map_err(io)?;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600)).map_err(io)?;
        listener.set_nonblocking(true).map_err(io)?;
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::Builder::new()
            .name("vcan-sim control".into())
            .spawn(move || accept(listener, handle, s))
            .map_err(io)?;
        Ok(Self {
            path: path.to_path_buf(),
            stop,
            thread: Some(thread),
        })
    }

    /// The socket path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        let _ = std::fs::remove_file(&self.path);
    }
}

fn accept(listener: UnixListener, handle: SimHandle, stop: Arc<AtomicBool>) {
    let mut clients = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => {
                let (h, s) = (handle.clone(), stop.clone());
                clients.push(std::thread::spawn(move || serve(stream, &h, &s)));
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => std::thread::sleep(POLL),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => {
                eprintln!("vcan-sim: control socket: {e}; no more clients are accepted");
                break;
            }
        }
        clients.retain(|c: &JoinHandle<()>| !c.is_finished());
    }
    for c in clients {
        let _ = c.join();
    }
}

/// Serves one client until it closes, an I/O error or `stop`.
fn serve(mut stream: UnixStream, handle: &SimHandle, stop: &AtomicBool) {
    if stream.set_nonblocking(false).is_err() || stream.set_read_timeout(Some(POLL)).is_err() {
        return;
    }
    let mut line = Vec::with_capacity(MAX_LINE);
    let mut too_long = false;
    let mut chunk = [0u8; 512];
    while !stop.load(Ordering::Relaxed) {
        let n = match stream.read(&mut chunk) {
            Ok(0) => return,
            Ok(n) => n,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) =>
            {
                continue;
            }
            Err(_) => return,
        };
        for &b in &chunk[..n] {
            if b != b'\n' {
                if line.len() < MAX_LINE {
                    line.push(b);
                } else {
                    too_long = true;
                }
                continue;
            }
            let reply = if too_long {
                Some(format!(
                    "error: a command is at most {MAX_LINE} bytes; this line was ignored"
                ))
            } else {
                match std::str::from_utf8(&line) {
                    Ok(s) if s.trim().is_empty() => None,
                    Ok(s) => Some(answer(s, handle)),
                    Err(_) => Some("error: a command is UTF-8 text".into()),
                }
            };
            line.clear();
            too_long = false;
            if let Some(r) = reply
                && writeln!(stream, "{r}").is_err()
            {
                return;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault::{BusFault, NodeFault, Trigger};
    use crate::simulator::{SimConfig, Simulator};
    use sea_canopen::bus::MemoryBus;
    use std::io::{BufRead, BufReader};

    fn sim() -> (Simulator, SimHandle, sea_canopen::bus::MemoryEndpoint) {
        let (master, s) = MemoryBus::pair();
        let sim = Simulator::new(Box::new(s), SimConfig::default()).unwrap();
        let h = sim.handle();
        (sim, h, master)
    }

    #[test]
    fn answers_commands_and_errors() {
        let (sim, h, _master) = sim();
        assert_eq!(answer("burst 5", &h), "ok");
        assert_eq!(answer("  heartbeat drive off ", &h), "ok");
        assert_eq!(answer("ping", &h), "ok");
        assert!(answer("help", &h).starts_with("ok: drop RATE"));
        let e = answer("burst", &h);
        assert!(e.starts_with("error: fault `burst`: missing"), "{e}");
        let e = answer("error-frame", &h);
        assert!(e.contains("cannot be injected"), "{e}");
        drop(sim);
        assert_eq!(answer("burst 5", &h), "error: the simulator has stopped");
    }

    #[test]
    fn a_round_trip_over_the_socket_injects_into_the_simulator() {
        let dir = std::env::temp_dir().join(format!("vcan-sim-control-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("c.sock");
        let (sim, h, _master) = sim();
        let server = ControlServer::start(&path, h.clone()).unwrap();
        let mode = std::fs::metadata(&path).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert!(matches!(
            ControlServer::start(&path, h.clone()),
            Err(ControlError::InUse { .. })
        ));
        let mut c = UnixStream::connect(&path).unwrap();
        c.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
        let long = "x".repeat(MAX_LINE + 10);
        write!(c, "glitch 5000\n\nbogus\n{long}\nslow 30 @sync:4\n").unwrap();
        let mut r = BufReader::new(c.try_clone().unwrap());
        let mut lines = Vec::new();
        for _ in 0..4 {
            let mut l = String::new();
            r.read_line(&mut l).unwrap();
            lines.push(l.trim_end().to_string());
        }
        assert_eq!(lines[0], "ok");
        assert!(lines[1].starts_with("error: fault `bogus`: unknown fault"));
        assert!(lines[2].contains("at most 1024 bytes"), "{}", lines[2]);
        assert_eq!(lines[3], "ok");
        // What the socket queued is what the simulator receives.
        let got: Vec<ScheduledFault> = sim.pending_injections();
        assert_eq!(
            got.iter().map(|f| (f.injection, f.at)).collect::<Vec<_>>(),
            vec![
                (
                    NodeFault::Glitch {
                        um: 5000,
                        cycles: 1
                    }
                    .into(),
                    Trigger::Now
                ),
                (BusFault::Slow { ms: 30 }.into(), Trigger::Sync(4)),
            ]
        );
        drop(server);
        assert!(!path.exists(), "removed on drop");
        // A stale socket file is replaced.
        let stale = UnixListener::bind(&path).unwrap();
        drop(stale);
        let server = ControlServer::start(&path, h).unwrap();
        drop(server);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
