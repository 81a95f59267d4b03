//! `sea-scenario`'s section of `docs/bad-input.md`: bad scenario files through the real
//! binary, refused before any run (see `synth/tests/support/bad_input.rs`).

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

#[path = "../../synth/tests/support/bad_input.rs"]
mod bad_input;

use bad_input::{Case, repo, with};

#[test]
fn bad_input_table() {
    let s = std::fs::read_to_string(repo().join("tests/scenarios/pid-0.6.toml")).unwrap();
    let pid = std::fs::read_to_string(repo().join("controllers/paper-pid.toml")).unwrap();
    // The scenario's controller beside it (the run's working directory is the root).
    let s = with(&s, None, "controller", "\"k.toml\"");
    let cases = [
        Case::args(&["s.toml"], "`rate_hz = nan`", "rate_hz")
            .file("s.toml", format!("rate_hz = nan\n{s}"))
            .file("k.toml", pid.clone()),
        Case::args(&["s.toml"], "`rate_hz = 1e9`", "rate_hz")
            .file("s.toml", format!("rate_hz = 1e9\n{s}"))
            .file("k.toml", pid.clone()),
        Case::args(&["s.toml"], "`zd_ratio = nan`", "zd_ratio")
            .file("s.toml", with(&s, None, "zd_ratio", "nan"))
            .file("k.toml", pid.clone()),
        Case::args(&["s.toml"], "`duration_s = 0`", "duration_s")
            .file("s.toml", with(&s, None, "duration_s", "0.0"))
            .file("k.toml", pid.clone()),
        Case::args(&["s.toml"], "`motion = \"spin:3\"`", "spin:3")
            .file("s.toml", with(&s, None, "motion", "\"spin:3\""))
            .file("k.toml", pid.clone()),
        Case::args(&["s.toml"], "`controller` names no file", "nope.toml")
            .file("s.toml", with(&s, None, "controller", "\"nope.toml\"")),
        Case::args(&["s.toml"], "its controller has `[k2] kp = 1e308`", "kp")
            .file("s.toml", s.clone())
            .file("k.toml", with(&pid, Some("k2"), "kp", "1e308")),
        Case::args(&["missing.toml"], "no scenario file", "missing.toml"),
    ];
    bad_input::table(
        "sea-scenario",
        env!("CARGO_BIN_EXE_sea-scenario").as_ref(),
        &cases,
    );
}
