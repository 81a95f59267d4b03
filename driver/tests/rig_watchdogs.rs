//! A rig file that switches off one of the drive's watchdogs (`rpdo_timeout_ms = 0`,
//! `heartbeat_consumer_ms = 0`) is refused at start-up (exit 2, naming file, line and
//! key) unless `--allow-disabled-watchdog`, which warns and runs. The check runs before
//! the bus is opened, so no CAN interface is needed.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn driver(rig: &Path, extra: &[&str]) -> Output {
    let controller =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers/tuned-order3-0.6.toml");
    Command::new(env!("CARGO_BIN_EXE_sea-driver"))
        .args(["--can", "sea-no-such-can0", "--no-socket", "--quiet"])
        .arg("--controller")
        .arg(controller)
        .arg("--rig")
        .arg(rig)
        .args(extra)
        .output()
        .unwrap()
}

fn rig_file(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sea-rig-watchdogs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_rig_without_the_drive_s_watchdogs_is_refused_naming_line_and_key() {
    let p = rig_file(
        "off.toml",
        "rate_hz = 1000.0\n[drive]\nrpdo_timeout_ms = 0\nheartbeat_consumer_ms = 0\n",
    );
    let out = driver(&p, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 2, "one line per watchdog: {err}");
    let file = p.display().to_string();
    for (line, n, key) in [
        (lines[0], 3, "`[drive] rpdo_timeout_ms = 0`"),
        (lines[1], 4, "`[drive] heartbeat_consumer_ms = 0`"),
    ] {
        assert!(
            line.starts_with(&format!(
                "sea-driver: error: {file}:{n}: {key} switches off"
            )),
            "{line}"
        );
    }
    assert!(err.contains("--allow-disabled-watchdog"), "{err}");
}

#[test]
fn allow_disabled_watchdog_warns_and_runs() {
    let p = rig_file("rpdo-off.toml", "[drive]\nrpdo_timeout_ms = 0\n");
    let out = driver(&p, &["--allow-disabled-watchdog"]);
    let err = String::from_utf8_lossy(&out.stderr);
    // Past the input checks: it fails only on the missing CAN interface (exit 1).
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("sea-no-such-can0"), "{err}");
    let file = p.display().to_string();
    assert!(
        err.lines().any(|l| l.starts_with(&format!(
            "sea-driver: WARNING: {file}:2: `[drive] rpdo_timeout_ms = 0` switches off the drive's RPDO deadline"
        )) && l.ends_with("running under --allow-disabled-watchdog")),
        "{err}"
    );
    // The paper's rig, with its watchdogs: no warning, past the checks as well.
    let on = rig_file("on.toml", "[drive]\nrpdo_timeout_ms = 20\n");
    let out = driver(&on, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("WARNING"), "{err}");
}
