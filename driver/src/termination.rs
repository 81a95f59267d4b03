//! Ending a process on SIGINT and SIGTERM (and SIGHUP where asked) within a second,
//! whatever it is doing.
//!
//! A handler that only sets a flag is not enough: a thread busy in a computation (a
//! controller check, a start-up waiting for nodes) does not read it, and the process
//! then needs SIGKILL. [`watch`] runs the signals on a thread of their own: the first
//! signal starts the orderly shutdown (`on_signal`: a flag, a channel), and if the
//! process has not ended [`GRACE`] later, or a second signal comes, the thread says so
//! on stderr and exits the process with `128 + signal` (130 for SIGINT, 143 for
//! SIGTERM, 129 for SIGHUP), the shell's convention for a process ended by a signal.
//!
//! For `sea-driver`, the orderly path stops the motor (ramp, quick stop held until
//! standstill, disable voltage) in about a quarter of a second at the rig's defaults.
//! A hard exit leaves that to the drive's own watchdogs, configured at start-up: its
//! RPDO deadline (0x1400:05, 20 ms) and consumer heartbeat for the master (0x1016:01,
//! 150 ms) run out, and by the abort connection option 0x6007 = 3 the drive quick-stops
//! by itself (5 s in lockstep runs). A rig file that disables them needs
//! `--allow-disabled-watchdog`.

use std::io;
use std::time::Duration;

use tokio::signal::unix::{Signal, SignalKind, signal};

/// How long the orderly shutdown may take after the first signal before the process
/// exits anyway: longer than the driver's stop at the rig's defaults (20 ms ramp, the
/// quick stop held up to 222 ms, disable voltage), well under the second the operator
/// and a service manager may expect.
pub const GRACE: Duration = Duration::from_millis(600);

/// A signal that ends the process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Caught {
    /// `SIGINT`, `SIGTERM`, `SIGHUP`.
    pub name: &'static str,
    /// Its number.
    pub number: i32,
}

impl Caught {
    /// The exit status of a hard exit on this signal: `128 + number`.
    pub fn exit_code(self) -> i32 {
        128 + self.number
    }

    const INT: Self = Self {
        name: "SIGINT",
        number: libc::SIGINT,
    };
    const TERM: Self = Self {
        name: "SIGTERM",
        number: libc::SIGTERM,
    };
    const HUP: Self = Self {
        name: "SIGHUP",
        number: libc::SIGHUP,
    };
}

/// The next delivery of `s`, or never without one.
async fn recv(s: &mut Option<Signal>) {
    match s {
        Some(s) => {
            s.recv().await;
        }
        None => std::future::pending().await,
    }
}

/// The next of the watched signals.
async fn next(
    int: &mut Option<Signal>,
    term: &mut Option<Signal>,
    hup: &mut Option<Signal>,
) -> Caught {
    tokio::select! {
        _ = recv(int) => Caught::INT,
        _ = recv(term) => Caught::TERM,
        _ = recv(hup) => Caught::HUP,
    }
}

/// Watches SIGINT and SIGTERM (and SIGHUP with `hangup`) on a thread of its own, from
/// now on. The first calls `on_signal` (start the orderly shutdown); after [`GRACE`]
/// without the process having ended, or at a second signal, it prints one line
/// `PROGRAM: SIGNAL: why; exiting now (exit N)` on stderr, calls `before_exit` (restore
/// the terminal, remove a temporary file) and exits with [`Caught::exit_code`].
pub fn watch(
    program: &'static str,
    hangup: bool,
    on_signal: impl FnOnce(Caught) + Send + 'static,
    before_exit: impl FnOnce() + Send + 'static,
) -> io::Result<()> {
    let grace = GRACE;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    // Registered here, so that a signal from now on is seen (and a failure reported).
    let (mut int, mut term, mut hup) = {
        let _in = rt.enter();
        (
            Some(signal(SignalKind::interrupt())?),
            Some(signal(SignalKind::terminate())?),
            if hangup {
                Some(signal(SignalKind::hangup())?)
            } else {
                None
            },
        )
    };
    std::thread::Builder::new()
        .name(format!("{program}-signals"))
        .spawn(move || {
            rt.block_on(async move {
                let first = next(&mut int, &mut term, &mut hup).await;
                on_signal(first);
                let why =
                    match tokio::time::timeout(grace, next(&mut int, &mut term, &mut hup)).await {
                        Ok(second) => format!("{} again", second.name),
                        Err(_) => format!(
                            "the orderly shutdown did not end within {} ms",
                            grace.as_millis()
                        ),
                    };
                eprintln!(
                    "{program}: {}: {why}; exiting now (exit {})",
                    first.name,
                    first.exit_code()
                );
                before_exit();
                std::process::exit(first.exit_code());
            })
        })?;
    Ok(())
}
