//! A FIFO given as the controller or the rig file used to hang `sea-driver` (opening a
//! FIFO waits for a writer): it is refused at once, before it is opened, naming the
//! file and what it is (exit 2). Not in `docs/bad-input.md`: its cases are files the
//! table writes, and a FIFO is made here.

#![cfg(unix)]
#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A scratch directory with a FIFO `name` in it.
fn fifo(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sea-fifo-input-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    let _ = std::fs::remove_file(&p);
    assert!(
        Command::new("mkfifo").arg(&p).status().unwrap().success(),
        "mkfifo {}",
        p.display()
    );
    p
}

/// `sea-driver ARGS`: exit code and stderr, or a panic if it has not exited in 20 s.
fn driver(args: &[&Path]) -> (Option<i32>, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_sea-driver"))
        .args(["--can", "sea-no-such-can0", "--no-socket"])
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(20) {
            let _ = child.kill();
            let _ = child.wait();
            panic!("sea-driver {args:?} hangs on a FIFO");
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    (status.code(), err)
}

#[test]
fn a_fifo_as_the_rig_or_the_controller_is_refused_at_once() {
    let controller =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../controllers/paper-hinf-0.6.toml");
    let rig = fifo("rig.toml");
    let k = fifo("k.toml");
    for args in [
        [
            Path::new("--controller"),
            &controller,
            Path::new("--rig"),
            &rig,
        ],
        [Path::new("--controller"), &k, Path::new("--rig"), &rig],
    ] {
        let (code, err) = driver(&args);
        let first = err.lines().next().unwrap_or("");
        assert_eq!(code, Some(2), "{err}");
        assert!(
            first.starts_with(&format!(
                "sea-driver: error: {}: not a regular file (a FIFO)",
                rig.display()
            )),
            "{err}"
        );
    }
    let (code, err) = driver(&[Path::new("--controller"), &k]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.lines().next().unwrap_or("").starts_with(&format!(
            "sea-driver: error: {}: not a regular file (a FIFO)",
            k.display()
        )),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(rig.parent().unwrap());
}
