//! The `sea-synth` commands as a user runs them: analyze, the refusals of tune and sweep,
//! and the exit status (0 met, 1 a check failed, 2 an input it cannot use).

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sea-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sea_synth(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sea-synth"))
        .current_dir(repo())
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn json_output_has_the_documented_keys() {
    // Without a baseline: against the paper's PID (the rig profile's default) the
    // printed controller's 16.7 rad/s per rad of command is above the cap.
    let out = sea_synth(&[
        "analyze",
        "controllers/paper-hinf-0.6.toml",
        "--json",
        "--baseline",
        "none",
    ]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["stable"], true);
    assert_eq!(v["passive"], true);
    assert!(v["dc_stiffness_ratio"].as_f64().unwrap() > 0.59);
    assert_eq!(v["dc_stiffness_ok"], true);
    assert!(v["error_peak_unweighted"].as_f64().unwrap() > 0.0);
    let specs = v["specs"].as_array().unwrap();
    let names: Vec<&str> = specs.iter().map(|s| s["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["passivity", "e", "u", "d", "du", "n", "nu"]);
    for s in specs {
        for key in ["band_hz", "bound", "peak", "peak_hz", "ok"] {
            assert!(s.get(key).is_some(), "spec {} lacks {key}", s["name"]);
        }
    }
    // The noise band is [20 Hz, inf): infinity is null.
    assert_eq!(specs[5]["band_hz"][0].as_f64().unwrap(), 20.0);
    assert!(specs[5]["band_hz"][1].is_null());
    assert!((v["chirp"]["max_abs_e"].as_f64().unwrap() - 0.0072).abs() < 5e-5);
    assert!((v["chirp"]["max_abs_u"].as_f64().unwrap() - 16.7).abs() < 0.05);
}

#[test]
fn table_says_where_and_by_how_much_a_requirement_fails() {
    let out = sea_synth(&["analyze", "controllers/paper-hinf-pid-0.6.toml"]);
    assert_eq!(out.status.code(), Some(1));
    let text = String::from_utf8(out.stdout).unwrap();
    let line = text.lines().find(|l| l.starts_with("passivity")).unwrap();
    assert!(
        line.contains("FAIL") && line.contains("exceeds by") && line.contains("Hz"),
        "{line}"
    );
    assert!(text.contains("verdict: FAILS"));
}

#[test]
fn bad_input_is_one_line_and_exit_2() {
    let dir = scratch("typo");
    let f = dir.join("typo.toml");
    std::fs::write(
        &f,
        "name = \"x\"\nzd_ratio = 0.6\n[k2]\nkp = -1000.0\nkdd = -20.0\n",
    )
    .unwrap();
    let out = sea_synth(&["analyze", f.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("typo.toml:5") && err.contains("kdd"), "{err}");
    for args in [
        &["analyze", "controllers/does-not-exist.toml"][..],
        &["analyze", "controllers/paper-pid.toml", "--zd", "-1"][..],
        &[
            "analyze",
            "controllers/paper-pid.toml",
            "--requirements",
            f.to_str().unwrap(),
        ][..],
    ] {
        let out = sea_synth(args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!out.stderr.is_empty());
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unreachable_error_bound_is_refused_without_output() {
    let dir = scratch("refuse");
    let out = dir.join("k.toml");
    let o = sea_synth(&[
        "tune",
        "--zd",
        "0",
        "--gamma-e",
        "1e-6",
        "--starts",
        "2",
        "--quiet",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8(o.stderr).unwrap();
    assert!(
        err.contains("gamma-e") && err.contains("not writing"),
        "{err}"
    );
    assert!(!out.exists());
}

#[test]
fn bad_requirements_and_options_are_one_line_and_exit_2() {
    let dir = scratch("bad");
    let bad = dir.join("req.toml");
    std::fs::write(&bad, "gamma_2 = 44.0\ngama_3 = 0.03\n").unwrap();
    let out = dir.join("k.toml");
    let o = sea_synth(&[
        "tune",
        "--zd",
        "0.6",
        "--requirements",
        bad.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8(o.stderr).unwrap();
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.contains("req.toml:2") && err.contains("gama_3"),
        "{err}"
    );
    for args in [
        &["tune", "--zd", "-0.5", "-o", "x.toml"][..],
        &["tune", "--zd", "0.6", "--rate", "0", "-o", "x.toml"][..],
        &[
            "tune",
            "--zd",
            "0.6",
            "--structure",
            "order:9",
            "-o",
            "x.toml",
        ][..],
        &["sweep", "--zd", "1:0:0.1"][..],
    ] {
        let o = sea_synth(args);
        assert_eq!(
            o.status.code(),
            Some(2),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    assert!(!out.exists());
}

/// Exit status 2 and exactly one line on stderr containing every one of `want`.
fn assert_refused(args: &[&str], want: &[&str]) {
    let o = sea_synth(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
    for w in want {
        assert!(err.contains(w), "{args:?}: `{w}` not in: {err}");
    }
    assert!(o.stdout.is_empty(), "{args:?}");
}

#[test]
fn usage_errors_are_clap_exit_2_and_help_is_0() {
    // clap's own refusals: its message is several lines (usage, hint), the status is 2.
    for (args, want) in [
        (
            &["analyze", "controllers/paper-pid.toml", "--no-such-flag"][..],
            "--no-such-flag",
        ),
        (&["tune", "--zd", "0.6"][..], "--output"),
        (
            &["analyze", "controllers/paper-pid.toml", "--rate", "fast"][..],
            "fast",
        ),
        (&["frobnicate"][..], "frobnicate"),
    ] {
        let o = sea_synth(args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
    }
    let o = sea_synth(&["--help"]);
    assert_eq!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stdout).contains("Exit status"));
}

#[test]
fn missing_files_are_named_with_exit_2() {
    let missing = "controllers/does-not-exist.toml";
    assert_refused(&["analyze", missing], &[missing]);
    assert_refused(
        &["analyze", "controllers/paper-pid.toml", "--plant", missing],
        &[missing],
    );
    assert_refused(
        &[
            "analyze",
            "controllers/paper-pid.toml",
            "--requirements",
            missing,
        ],
        &[missing],
    );
    assert_refused(
        &["tune", "--zd", "0.6", "--start", missing, "-o", "x.toml"],
        &[missing],
    );
    assert_refused(
        &["sweep", "--zd", "0:1:0.5", "--plant", missing],
        &[missing],
    );
    assert!(!repo().join("x.toml").exists());
}

#[test]
fn bad_values_name_the_flag_with_exit_2() {
    // `--rate=-1000`: as `--rate -1000`, clap would take `-1000` for a flag.
    // 1e300 overflowed Tustin's powers (a panic) and 1e-300 squared its matrix
    // exponential without end: the rate is checked against 1 Hz..1 MHz.
    for rate in [
        "--rate=0",
        "--rate=-1000",
        "--rate=nan",
        "--rate=inf",
        "--rate=1e300",
        "--rate=1e-300",
    ] {
        assert_refused(
            &["analyze", "controllers/paper-pid.toml", rate],
            &["--rate", "give a positive number"],
        );
        assert_refused(
            &["tune", "--zd", "0.6", rate, "-o", "x.toml"],
            &["--rate", "give a positive number"],
        );
    }
    assert_refused(
        &["analyze", "controllers/paper-pid.toml", "--zd", "nan"],
        &["--zd NaN", ">= 0"],
    );
    assert_refused(
        &["tune", "--zd", "0.6", "--starts", "0", "-o", "x.toml"],
        &["--starts 0"],
    );
    assert_refused(
        &["tune", "--zd", "0.6", "--gamma-e", "0", "-o", "x.toml"],
        &["--gamma-e 0", "positive"],
    );
    assert!(!repo().join("x.toml").exists());
}

#[test]
fn sweep_refuses_a_range_it_cannot_use_before_tuning() {
    let dir = scratch("sweep-range");
    let out = dir.join("out");
    for (range, want) in [
        // END and STEP swapped: one stiffness where 21 were meant.
        ("0:0.05:1", "STEP 1 is larger than the range 0..0.05"),
        ("0:1:2", "STEP 2 is larger than the range 0..1"),
        ("1:0:0.1", "END 0 is below START 1"),
        ("0:1:0", "STEP 0 is not positive"),
        ("0:inf:0.1", "END `inf` is not finite"),
        ("0:nan:0.1", "END `nan` is not finite"),
        ("0:1", "expected three values"),
    ] {
        assert_refused(
            &[
                "sweep",
                "--zd",
                range,
                "--quiet",
                "--out-dir",
                out.to_str().unwrap(),
            ],
            &[
                &format!("--zd {range}: "),
                want,
                "give START:END:STEP",
                "e.g. 0:1:0.05",
            ],
        );
    }
    // Refused before anything is written.
    assert!(!out.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn failing_requirements_exit_1_in_json_too() {
    let out = sea_synth(&["analyze", "controllers/paper-hinf-pid-0.6.toml", "--json"]);
    assert_eq!(out.status.code(), Some(1));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["ok"], false);
    assert_eq!(v["passive"], false);
}

/// Runs `sea-synth` and kills it after 60 s: a hang fails the test instead of stalling it.
fn sea_synth_bounded(args: &[&str]) -> std::process::Output {
    use std::io::Read;
    let mut child = Command::new(env!("CARGO_BIN_EXE_sea-synth"))
        .current_dir(repo())
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > Duration::from_secs(60) {
            child.kill().unwrap();
            child.wait().unwrap();
            panic!("sea-synth {args:?} did not return within 60 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let (mut stdout, mut stderr) = (Vec::new(), Vec::new());
    child
        .stdout
        .take()
        .unwrap()
        .read_to_end(&mut stdout)
        .unwrap();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_end(&mut stderr)
        .unwrap();
    std::process::Output {
        status,
        stdout,
        stderr,
    }
}

#[test]
fn a_huge_gain_is_refused_naming_the_key_not_hung_on() {
    let d = scratch("huge-gain");
    for (key, text) in [
        (
            "[k2] kp",
            "name = \"x\"\nzd_ratio = 0.6\n[k2]\nkp = 1e308\n",
        ),
        (
            "[k2] kd",
            "name = \"x\"\nzd_ratio = 0.6\n[k2]\nkp = -1000.0\nkd = 1e200\n",
        ),
        (
            "[k1] num[2]",
            "name = \"x\"\nzd_ratio = 0.6\n[k1]\nnum = [1.0, 2.0, 1e300]\nden = [1.0, 3.0, 2.0]\n",
        ),
    ] {
        let p = d.join("k.toml");
        std::fs::write(&p, text).unwrap();
        let o = sea_synth_bounded(&["analyze", p.to_str().unwrap()]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{key}: {err}");
        assert!(err.contains(key), "{key}: {err}");
    }
}

#[path = "support/signals.rs"]
mod signals;

use signals::sigterm_while_computing;

/// sea-synth installs no signal handler: SIGTERM's default action ends it at once, even
/// in the middle of a long synthesis (a thousand starts). Nothing to restore: no file is
/// written before the end.
#[test]
fn sigterm_ends_a_long_tune_at_once() {
    use std::os::unix::process::ExitStatusExt;
    let dir = std::env::temp_dir().join(format!("sea-synth-signals-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("k.toml");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sea-synth"));
    cmd.args(["tune", "--zd", "0.6", "--starts", "1000", "--quiet", "-o"])
        .arg(&out);
    let (status, err) = sigterm_while_computing(cmd, &dir);
    let status = status.unwrap_or_else(|| panic!("still running 30 s after SIGTERM: {err}"));
    assert_eq!(status.signal(), Some(15), "{status:?}: {err}");
    assert!(!out.exists(), "no controller file from an interrupted tune");
    let _ = std::fs::remove_dir_all(&dir);
}
