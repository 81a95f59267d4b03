//! SIGTERM ends `sea-tui` within the grace even while a thread computes: the demo
//! checking thousands of controllers (each a sampled-data passivity analysis) before it
//! serves. A handler that only sets a flag leaves the process running until the checks
//! end (a minute here); the signal thread exits it with 143 and one line saying why.
//! The 30 s limit only detects a hang; it does not judge speed.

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
fn sigterm_ends_the_demo_while_it_checks_its_controllers() {
    let dir = std::env::temp_dir().join(format!("sea-tui-signals-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let controllers = Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sea-tui"));
    cmd.current_dir(&controllers)
        .args(["--demo", "--headless", "--socket"])
        .arg(dir.join("demo.sock"));
    // 20,000 checks of a third-order controller: about a minute of work here.
    for _ in 0..20_000 {
        cmd.args(["--controller", "tuned-order3-0.6.toml"]);
    }
    let (status, err) = sigterm_while_computing(cmd, &dir);
    let status = status.unwrap_or_else(|| panic!("still running 30 s after SIGTERM: {err}"));
    assert_eq!(status.code(), Some(143), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert_eq!(
        last,
        "sea-tui: SIGTERM: the orderly shutdown did not end within 600 ms; exiting now (exit 143)"
    );
    assert!(
        !dir.join("demo.sock").exists(),
        "the demo's socket is removed"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
