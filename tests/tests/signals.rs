//! SIGTERM ends `sea-scenario` at once even while it computes: it installs no handler,
//! so the default action ends it (a scenario on the real rig, `--bus rig:can0`, leaves
//! the motor to the drive's own RPDO deadline and consumer heartbeat, which the bring-up
//! configured). The 30 s limit only detects a hang.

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
fn sigterm_ends_a_long_scenario_at_once() {
    use std::os::unix::process::ExitStatusExt;
    let dir = std::env::temp_dir().join(format!("sea-scenario-signals-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    // An hour of the chirp: the reference simulation and the lockstep run take minutes.
    let scenario = dir.join("long.toml");
    std::fs::write(
        &scenario,
        "description = \"an hour of the chirp\"\n\
         controller = \"controllers/paper-hinf-0.6.toml\"\n\
         motion = \"chirp:0:6:1.0\"\n\
         duration_s = 3600.0\n",
    )
    .unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sea-scenario"));
    cmd.arg("--root").arg(&root).arg(&scenario);
    let (status, err) = sigterm_while_computing(cmd, &dir);
    let status = status.unwrap_or_else(|| panic!("still running 30 s after SIGTERM: {err}"));
    assert_eq!(status.signal(), Some(15), "{status:?}: {err}");
    let _ = std::fs::remove_dir_all(&dir);
}
