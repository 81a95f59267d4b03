//! `sea-tui`'s exit status: 2 and one line on stderr naming the input it cannot use,
//! 1 for a run that failed, 0 otherwise.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::process::{Command, Output, Stdio};

fn sea_tui(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sea-tui"))
        .args(args)
        .stdin(Stdio::null())
        .output()
        .unwrap()
}

/// The exit code and stderr's lines.
fn outcome(args: &[&str]) -> (Option<i32>, Vec<String>) {
    let o = sea_tui(args);
    let err = String::from_utf8_lossy(&o.stderr);
    (o.status.code(), err.lines().map(str::to_owned).collect())
}

#[test]
fn an_unusable_input_exits_2_with_one_line_naming_it() {
    let dir = std::env::temp_dir().join(format!("sea-tui-exit-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let missing = dir.join("missing.toml");
    let missing = missing.to_str().unwrap();
    let no_dir = dir.join("no/such/dir/stats.json");
    let no_dir = no_dir.to_str().unwrap();
    for (args, names) in [
        (vec!["--bogus"], "--bogus"),
        (vec!["--fps", "0"], "--fps"),
        (vec!["--demo", "--motion", "spin:3"], "spin:3"),
        (vec!["--headless"], "--demo"),
        (
            vec!["--demo", "--headless", "--controller", missing],
            missing,
        ),
        (vec!["--stats", no_dir], no_dir),
    ] {
        let (code, err) = outcome(&args);
        assert_eq!(code, Some(2), "{args:?}: {err:?}");
        assert_eq!(err.len(), 1, "{args:?}: {err:?}");
        assert!(
            err[0].starts_with("sea-tui: ") && err[0].contains(names),
            "{args:?}: {err:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_failed_run_exits_1_and_help_exits_0() {
    // No terminal to draw on (stdin is /dev/null): the run fails.
    let (code, err) = outcome(&["--socket", "/nonexistent/sea-driver.sock"]);
    assert_eq!(code, Some(1), "{err:?}");
    assert!(err[0].contains("terminal"), "{err:?}");
    let o = sea_tui(&["--help"]);
    assert_eq!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stdout).contains("--view"));
}

/// `--record FILE` on an existing FILE is refused at start (before the demo runs), as
/// `sea-driver --record` is; `--overwrite` replaces it once the demo runs.
#[test]
fn an_existing_record_file_is_refused_at_start_unless_overwrite() {
    let dir = std::env::temp_dir().join(format!("sea-tui-record-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let old = dir.join("old.csv");
    std::fs::write(&old, "cycle\n1\n").unwrap();
    let sock = dir.join("demo.sock");
    let (old_s, sock_s) = (old.to_str().unwrap(), sock.to_str().unwrap());
    let demo = |extra: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_sea-tui"))
            .args([
                "--demo",
                "--headless",
                "--socket",
                sock_s,
                "--record",
                old_s,
            ])
            .args(extra)
            .stdin(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    // Bounded: a sea-tui that did not check would serve the demo until killed.
    let mut child = demo(&[]);
    let t = std::time::Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t.elapsed() > std::time::Duration::from_secs(30) {
            let _ = child.kill();
            panic!("not refused: still running after 30 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let o = child.wait_with_output().unwrap();
    let code = o.status.code();
    let err: Vec<String> = String::from_utf8_lossy(&o.stderr)
        .lines()
        .map(str::to_owned)
        .collect();
    assert_eq!(code, Some(2), "{err:?}");
    assert_eq!(err.len(), 1, "{err:?}");
    assert!(
        err[0].starts_with("sea-tui: ") && err[0].contains(old_s) && err[0].contains("--overwrite"),
        "{err:?}"
    );
    assert!(!sock.exists(), "refused before the demo served");
    assert_eq!(std::fs::read_to_string(&old).unwrap(), "cycle\n1\n", "kept");

    // With --overwrite the demo starts and the old file goes; SIGTERM ends it with 0.
    let mut child = demo(&["--overwrite"]);
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stderr.as_mut().unwrap()),
        &mut line,
    )
    .unwrap();
    assert!(line.contains("demo driver serving"), "{line}");
    assert!(!old.exists(), "--overwrite removed the old recording");
    assert!(
        Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .status()
            .unwrap()
            .success()
    );
    assert_eq!(child.wait().unwrap().code(), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
}
