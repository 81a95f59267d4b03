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
        Case::args(
            run!("--rig", "."),
            "rig `--rig .` (a directory)",
            "not a regular file",
        )
        .file("k.toml", hinf.clone()),
    ];
    // Each value of issue 21 that reached the bus open, and all of them in one file.
    let rig_cases: [(&'static str, &'static str, &'static str); 10] = [
        (
            "rig `[bus] master_id = 1` (the drive's id)",
            "master_id",
            "[bus]\nmaster_id = 1\n",
        ),
        (
            "rig `[quick_stop] standstill_rpm = 100000`",
            "standstill_rpm",
            "[quick_stop]\nstandstill_rpm = 100000\n",
        ),
        (
            "rig `[drive] increments_per_rev = 1.5`",
            "increments_per_rev",
            "[drive]\nincrements_per_rev = 1.5\n",
        ),
        (
            "rig `[bus] bitrate = 125000` at 1 kHz",
            "bitrate",
            "[bus]\nbitrate = 125000\n",
        ),
        (
            "rig `[drive] rpdo_timeout_ms = 1` at 100 Hz",
            "rpdo_timeout_ms",
            "rate_hz = 100.0\n[drive]\nrpdo_timeout_ms = 1\n[bus]\nmissing_tpdo_ms = 10\n",
        ),
        (
            "rig `[bus] missing_tpdo_ms = 100000`",
            "missing_tpdo_ms",
            "[bus]\nmissing_tpdo_ms = 100000\n",
        ),
        (
            "rig `[limits] handle_travel_m = 1e9`",
            "handle_travel_m",
            "[limits]\nhandle_travel_m = 1e9\n",
        ),
        (
            "rig `[quick_stop] timeout_margin_ms = 4000000000`",
            "timeout_margin_ms",
            "[quick_stop]\ntimeout_margin_ms = 4000000000\n",
        ),
        (
            "rig `min_env_damping = 1e9`",
            "min_env_damping",
            "min_env_damping = 1e9\n",
        ),
        (
            "rig with three problems (all listed, in file order)",
            "master_id",
            "[bus]\nmaster_id = 2\nmissing_tpdo_ms = 0\n[quick_stop]\nstandstill_rpm = 1000\n",
        ),
    ];
    let cases = cases
        .into_iter()
        .chain(rig_cases.map(|(input, names, text)| {
            Case::args(run!("--rig", "rig.toml"), input, names)
                .file("k.toml", hinf.clone())
                .file("rig.toml", text)
        }));
    let tail = [
        Case::args(run!("--rate", "0"), "`--rate 0`", "rate").file("k.toml", hinf.clone()),
        Case::args(
            run!("--record", "run.csv"),
            "`--record` names an existing file",
            "run.csv",
        )
        .file("k.toml", hinf.clone())
        .file("run.csv", "cycle\n"),
        Case::args(
            run!("--record", "no-dir/run.csv"),
            "`--record` in a directory that does not exist",
            "no-dir",
        )
        .file("k.toml", hinf.clone()),
        Case::args(
            run!("--record", "/dev/null", "--overwrite"),
            "`--record` names a device, with `--overwrite`",
            "/dev/null",
        )
        .file("k.toml", hinf.clone()),
        Case::args(
            run!("--rate", "1400"),
            "controller `[discrete]` at 1 kHz, loop at 1.4 kHz",
            "[discrete]",
        )
        .file(
            "k.toml",
            std::fs::read_to_string(repo().join("controllers/tuned-pidf-0.6.toml")).unwrap(),
        ),
    ];
    let cases: Vec<Case> = cases.chain(tail).collect();
    bad_input::table(
        "sea-driver",
        env!("CARGO_BIN_EXE_sea-driver").as_ref(),
        &cases,
    );
}
