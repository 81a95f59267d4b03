//! `sea-tui`'s section of `docs/bad-input.md`: bad controller files and flags through
//! the real binary (see `synth/tests/support/bad_input.rs`).

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

#[path = "../../synth/tests/support/bad_input.rs"]
mod bad_input;

use bad_input::{Case, repo, with};

#[test]
fn bad_input_table() {
    let pid = std::fs::read_to_string(repo().join("controllers/paper-pid.toml")).unwrap();
    let cases = [
        Case::args(
            &["--demo", "--headless", "--controller", "k.toml"],
            "controller `[k2] kp = 1e308`",
            "kp",
        )
        .file("k.toml", with(&pid, Some("k2"), "kp", "1e308")),
        Case::args(
            &["--demo", "--headless", "--controller", "missing.toml"],
            "no controller file",
            "missing.toml",
        ),
        Case::args(
            &["--demo", "--headless", "--motion", "spin:3"],
            "`--motion spin:3`",
            "spin:3",
        ),
        Case::args(&["--fps", "0"], "`--fps 0`", "--fps"),
        Case::args(
            &["--stats", "no-dir/s.json"],
            "`--stats` in no directory",
            "no-dir",
        ),
    ];
    bad_input::table("sea-tui", env!("CARGO_BIN_EXE_sea-tui").as_ref(), &cases);
}
