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
