//! `sea-synth`'s section of `docs/bad-input.md`: bad controller, plant and requirements
//! files and bad flags through the real binary (see `support/bad_input.rs`).

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

#[path = "support/bad_input.rs"]
mod bad_input;

use bad_input::{Case, repo, with};

fn shipped(name: &str) -> String {
    std::fs::read_to_string(repo().join("controllers").join(name)).unwrap()
}

#[test]
fn bad_input_table() {
    let pid = shipped("paper-pid.toml");
    let hinf = shipped("paper-hinf-0.6.toml");
    let tuned = shipped("tuned-order3-0.6.toml");
    let order_100 = format!(
        "name = \"order 100\"\nzd_ratio = 0.6\n[k2]\nnum = [1.0]\nden = [{}]\n",
        vec!["1.0"; 101].join(", ")
    );
    let cases = [
        Case::args(&["analyze", "k.toml"], "`[k2] kp = 1e308`", "kp")
            .file("k.toml", with(&pid, Some("k2"), "kp", "1e308")),
        Case::args(&["analyze", "k.toml"], "`[k2] kd = 1e200`", "kd")
            .file("k.toml", with(&pid, Some("k2"), "kd", "1e200")),
        Case::args(&["analyze", "k.toml"], "`[k2] ki = nan`", "ki")
            .file("k.toml", with(&pid, Some("k2"), "ki", "nan")),
        Case::args(&["analyze", "k.toml"], "`[k2]` of order 100", "den").file("k.toml", order_100),
        Case::args(
            &["analyze", "k.toml"],
            "`[discrete] delay_samples = 4000000000`",
            "delay_samples",
        )
        .file(
            "k.toml",
            with(&tuned, Some("discrete"), "delay_samples", "4000000000"),
        ),
        Case::args(
            &["analyze", "k.toml"],
            "`[discrete] delay_samples = 100000`",
            "delay_samples",
        )
        .file(
            "k.toml",
            with(&tuned, Some("discrete"), "delay_samples", "100000"),
        ),
        Case::args(&["analyze", "k.toml"], "`zd_ratio = nan`", "zd_ratio")
            .file("k.toml", with(&hinf, None, "zd_ratio", "nan")),
        Case::args(
            &["analyze", "k.toml"],
            "`zd_ratio = \"0.6\"` (a string)",
            "zd_ratio",
        )
        .file("k.toml", with(&hinf, None, "zd_ratio", "\"0.6\"")),
        Case::args(&["analyze", "missing.toml"], "no such file", "missing.toml"),
        Case::args(&["analyze", "/dev/zero"], "an endless file", "/dev/zero"),
        Case::args(
            &["analyze", "k.toml", "--plant", "p.toml"],
            "plant `gear_ratio = -14.0`",
            "gear_ratio",
        )
        .file("k.toml", hinf.clone())
        .file("p.toml", "gear_ratio = -14.0\n"),
        Case::args(
            &["analyze", "k.toml", "--plant", "p.toml"],
            "plant `[g1] den = [0.0]`",
            "g1",
        )
        .file("k.toml", hinf.clone())
        .file("p.toml", "[g1]\nnum = [1.0]\nden = [0.0]\n"),
        Case::args(
            &["analyze", "k.toml", "--requirements", "r.toml"],
            "requirements `gamma_3 = 0`",
            "gamma_3",
        )
        .file("k.toml", hinf.clone())
        .file("r.toml", "gamma_3 = 0\n"),
        Case::args(
            &["analyze", "k.toml", "--requirements", "r.toml"],
            "requirements `gamma_7 = 1.0` (unknown key)",
            "gamma_7",
        )
        .file("k.toml", hinf.clone())
        .file("r.toml", "gamma_7 = 1.0\n"),
        Case::args(
            &["analyze", "k.toml", "--rate", "nan"],
            "`--rate nan`",
            "--rate",
        )
        .file("k.toml", hinf.clone()),
        Case::args(&["analyze", "k.toml", "--zd=-1"], "`--zd=-1`", "--zd")
            .file("k.toml", hinf.clone()),
        Case::args(
            &["sweep", "--zd", "0:0.05:1"],
            "END and STEP swapped",
            "--zd",
        ),
        Case::args(
            &[
                "tune",
                "--zd",
                "0.6",
                "--structure",
                "order:100",
                "-o",
                "out.toml",
            ],
            "`--structure order:100`",
            "order:100",
        ),
        Case::args(
            &["plot", "/dev/zero", "-o", "out.svg"],
            "an endless recording",
            "/dev/zero",
        ),
        Case::args(
            &["plot", "r.csv", "-o", "out.svg"],
            "a CSV without the recording's columns",
            "t_s",
        )
        .file("r.csv", "a,b\n1,2\n".to_string()),
    ];
    bad_input::table(
        "sea-synth",
        env!("CARGO_BIN_EXE_sea-synth").as_ref(),
        &cases,
    );
}
