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
use std::process::Command;

#[path = "../../synth/tests/support/signals.rs"]
mod signals;

use signals::sigterm_while_computing;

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
