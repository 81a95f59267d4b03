//! `sea-driver --record FILE` never truncates an existing FILE: refused at start-up
//! (exit 2, naming it) unless `--overwrite`. The check runs before the bus is opened, so
//! no CAN interface is needed.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::{Path, PathBuf};
use std::process::Command;

fn driver(record: &Path, extra: &[&str]) -> std::process::Output {
    let controller =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers/paper-hinf-0.6.toml");
    Command::new(env!("CARGO_BIN_EXE_sea-driver"))
        .args([
            "--can",
            "sea-no-such-can0",
            "--no-socket",
            "--quiet",
            // The paper's printed controller fails on plants of the family: a study.
            "--allow-nonrobust",
            "--controller",
        ])
        .arg(controller)
        .arg("--record")
        .arg(record)
        .args(extra)
        .output()
        .unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sea-record-flag-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn an_existing_record_file_is_refused_and_kept() {
    let p = scratch("old.csv");
    std::fs::write(&p, "cycle\n1\n2\n").unwrap();
    let out = driver(&p, &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&p.display().to_string()) && err.contains("--overwrite"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&p).unwrap(), "cycle\n1\n2\n");
}

#[test]
fn overwrite_lets_the_run_start() {
    let p = scratch("replace.csv");
    std::fs::write(&p, "cycle\n1\n").unwrap();
    let out = driver(&p, &["--overwrite"]);
    let err = String::from_utf8_lossy(&out.stderr);
    // Past the input checks: it fails only on the missing CAN interface (exit 1), and
    // a run that could not start leaves the old recording in place.
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("sea-no-such-can0"), "{err}");
    assert_eq!(std::fs::read_to_string(&p).unwrap(), "cycle\n1\n");
}
