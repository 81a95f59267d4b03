//! `vcan-sim`'s section of `docs/bad-input.md`: bad rig files, motions and flags
//! through the real binary, refused before the bus is opened (see
//! `synth/tests/support/bad_input.rs`).

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

#[path = "../../synth/tests/support/bad_input.rs"]
mod bad_input;

use bad_input::Case;

#[test]
fn bad_input_table() {
    const CAN: [&str; 2] = ["--can", "sea-no-such-can0"];
    let cases = [
        Case::args(
            &[CAN[0], CAN[1], "--rig", "rig.toml"],
            "rig `rate_hz = nan`",
            "rate_hz",
        )
        .file("rig.toml", "rate_hz = nan\n"),
        Case::args(
            &[CAN[0], CAN[1], "--rig", "rig.toml"],
            "rig `[bus] sync_cob_id = 0x181`",
            "sync_cob_id",
        )
        .file("rig.toml", "[bus]\nsync_cob_id = 0x181\n"),
        Case::args(
            &[CAN[0], CAN[1], "--rig", "missing.toml"],
            "no rig file",
            "missing.toml",
        ),
        Case::args(
            &[CAN[0], CAN[1], "--motion", "chirp:0:6"],
            "a chirp without its amplitude",
            "chirp:0:6",
        ),
        Case::args(
            &[CAN[0], CAN[1], "--motion", "file:missing.csv"],
            "no motion file",
            "missing.csv",
        ),
        Case::args(
            &[CAN[0], CAN[1], "--motion", "file:m.csv"],
            "a motion file without its columns",
            "m.csv",
        )
        .file("m.csv", "a,b\n1,2\n"),
        Case::args(&[CAN[0], CAN[1], "--noise=-1"], "`--noise=-1`", "--noise"),
        Case::args(
            &[CAN[0], CAN[1], "--duration", "nan"],
            "`--duration nan`",
            "--duration",
        ),
    ];
    bad_input::table("vcan-sim", env!("CARGO_BIN_EXE_vcan-sim").as_ref(), &cases);
}
