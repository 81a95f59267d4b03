//! SIGTERM ends `sea-driver` within the grace even while it computes: the checks of
//! thousands of controllers at the rig's rate, before the bus is opened (so no CAN
//! interface is needed). The signal thread is there from the start and exits with 143
//! and one line saying why; without it the default action killed the process silently
//! (no exit status, no reason). The 30 s limit only detects a hang.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::Path;
use std::process::{Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// CPU time (user + system) of `pid`, in clock ticks, from /proc.
fn cpu_ticks(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let f: Vec<&str> = s[s.rfind(')')? + 2..].split_whitespace().collect();
    Some(f.get(11)?.parse::<u64>().ok()? + f.get(12)?.parse::<u64>().ok()?)
}

/// Starts `cmd`, waits until it has used 0.3 s of CPU (it is computing), sends SIGTERM
/// and waits up to 30 s for it to end (then SIGKILL: a hang, `None`). Also its stderr.
fn sigterm_while_computing(mut cmd: Command, scratch: &Path) -> (Option<ExitStatus>, String) {
    let err_path = scratch.join("stderr.txt");
    let err = std::fs::File::create(&err_path).unwrap();
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(err)
        .spawn()
        .unwrap();
    let pid = child.id();
    while cpu_ticks(pid).unwrap_or(0) < 30 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "it ended before it was signalled: {}",
            std::fs::read_to_string(&err_path).unwrap()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    let kill = |sig: &str| {
        Command::new("kill")
            .args([sig, &pid.to_string()])
            .status()
            .unwrap()
    };
    assert!(kill("-TERM").success());
    let t = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break Some(s);
        }
        if t.elapsed() > Duration::from_secs(30) {
            kill("-KILL");
            child.wait().unwrap();
            break None;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    (status, std::fs::read_to_string(&err_path).unwrap())
}

#[test]
fn sigterm_ends_the_driver_while_it_checks_its_controllers() {
    let dir = std::env::temp_dir().join(format!("sea-driver-signals-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let controllers = Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sea-driver"));
    cmd.current_dir(&controllers)
        .args(["--can", "sea-no-such-can0", "--no-socket", "--quiet"]);
    for _ in 0..20_000 {
        cmd.args(["--controller", "tuned-order3-0.6.toml"]);
    }
    let (status, err) = sigterm_while_computing(cmd, &dir);
    let status = status.unwrap_or_else(|| panic!("still running 30 s after SIGTERM: {err}"));
    assert_eq!(status.code(), Some(143), "{status:?}: {err}");
    assert_eq!(
        err.lines().last().unwrap_or_default(),
        "sea-driver: SIGTERM: the orderly shutdown did not end within 600 ms; exiting now (exit 143)"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
