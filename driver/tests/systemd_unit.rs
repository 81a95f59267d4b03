//! The shipped systemd unit, as systemd reads it: `systemd-analyze verify` finds nothing
//! to say (with the binary paths pointed at this build, and the network wait left out,
//! which needs a running systemd-networkd), and its `systemd-analyze security` exposure
//! is printed. Without systemd-analyze on the machine, says so and checks nothing.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::Path;
use std::process::Command;

#[test]
fn the_unit_verifies_and_its_exposure_is_printed() {
    if Command::new("systemd-analyze")
        .arg("--version")
        .output()
        .is_err()
    {
        eprintln!("skipped: no systemd-analyze on this machine");
        return;
    }
    let unit = Path::new(env!("CARGO_MANIFEST_DIR")).join("sea-driver.service");
    let text = std::fs::read_to_string(&unit).unwrap();
    for key in [
        "Type=notify",
        "WatchdogSec=",
        "StateDirectory=sea",
        "LimitNOFILE=",
    ] {
        assert!(text.lines().any(|l| l.starts_with(key)), "{key} missing");
    }
    let local = text
        .replace(
            "/usr/local/bin/sea-driver",
            env!("CARGO_BIN_EXE_sea-driver"),
        )
        .lines()
        .map(|l| {
            if l.starts_with("ExecStartPre=") {
                "ExecStartPre=/bin/true"
            } else {
                l
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    let dir = std::env::temp_dir().join(format!("sea-unit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let copy = dir.join("sea-driver.service");
    std::fs::write(&copy, local).unwrap();
    let out = Command::new("systemd-analyze")
        .args(["verify", "--man=no"])
        .arg(&copy)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success() && said.trim().is_empty(), "{said}");
    let security = Command::new("systemd-analyze")
        .args(["security", "--offline=yes"])
        .arg(&copy)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&security.stdout);
    let level = report
        .lines()
        .find(|l| l.contains("Overall exposure level"))
        .unwrap_or("no exposure level printed");
    println!("systemd-analyze security: {level}");
    let _ = std::fs::remove_dir_all(&dir);
}
