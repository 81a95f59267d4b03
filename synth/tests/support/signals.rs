//! Signals a child process while it computes: shared by the signal tests of every tool's
//! crate (included with `#[path]`, as `bad_input.rs` beside it is).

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
pub fn sigterm_while_computing(mut cmd: Command, scratch: &Path) -> (Option<ExitStatus>, String) {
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
