//! `sea-driver`'s section of `docs/bad-input.md`: bad controller and rig files and bad
//! flags through the real binary, all refused before the bus is opened (see
//! `synth/tests/support/bad_input.rs`).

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
    let hinf = std::fs::read_to_string(repo().join("controllers/paper-hinf-0.6.toml")).unwrap();
    const RUN: [&str; 5] = [
        "--can",
        "sea-no-such-can0",
        "--no-socket",
        "--controller",
        "k.toml",
    ];
    macro_rules! run {
        ($($a:expr),*) => { &[RUN[0], RUN[1], RUN[2], RUN[3], RUN[4] $(, $a)*] };
    }
    let cases = [
        Case::args(run!(), "controller `[k2] kp = 1e308`", "kp")
            .file("k.toml", with(&pid, Some("k2"), "kp", "1e308")),
        Case::args(run!(), "controller `zd_ratio = -1`", "zd_ratio")
            .file("k.toml", with(&hinf, None, "zd_ratio", "-1.0")),
        Case::args(run!(), "no controller file", "k.toml"),
        Case::args(run!("--rig", "rig.toml"), "rig `rate_hz = nan`", "rate_hz")
            .file("k.toml", hinf.clone())
            .file("rig.toml", "rate_hz = nan\n"),
        Case::args(
            run!("--rig", "rig.toml"),
            "rig `[bus] sync_cob_id = 0x181` (the drive's TPDO1)",
            "sync_cob_id",
        )
        .file("k.toml", hinf.clone())
        .file("rig.toml", "[bus]\nsync_cob_id = 0x181\n"),
        Case::args(
            run!("--rig", "rig.toml"),
            "rig `[drive] node_id = 0`",
            "node_id",
        )
        .file("k.toml", hinf.clone())
        .file("rig.toml", "[drive]\nnode_id = 0\n"),
        Case::args(
            run!("--rig", "rig.toml"),
            "rig `plant` names no file",
            "plant.toml",
        )
        .file("k.toml", hinf.clone())
        .file("rig.toml", "plant = \"plant.toml\"\n"),
        Case::args(run!("--rig", "missing.toml"), "no rig file", "missing.toml")
            .file("k.toml", hinf.clone()),
        Case::args(run!("--rate", "0"), "`--rate 0`", "rate").file("k.toml", hinf.clone()),
        Case::args(
            run!("--record", "run.csv"),
            "`--record` names an existing file",
            "run.csv",
        )
        .file("k.toml", hinf.clone())
        .file("run.csv", "cycle\n"),
    ];
    bad_input::table(
        "sea-driver",
        env!("CARGO_BIN_EXE_sea-driver").as_ref(),
        &cases,
    );
}
