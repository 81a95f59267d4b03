//! SIGTERM ends `sea-scenario` at once even while it computes: it installs no handler,
//! so the default action ends it (a scenario on the real rig, `--bus rig:can0`, leaves
//! the motor to the drive's own RPDO deadline and consumer heartbeat, which the bring-up
//! configured). The 30 s limit only detects a hang.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::Path;
use std::process::Command;

#[path = "../../synth/tests/support/signals.rs"]
mod signals;

use signals::sigterm_while_computing;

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
         controller = \"controllers/tuned-order3-0.6.toml\"\n\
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
