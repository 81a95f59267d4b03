//! The `vcan-sim` binary's exit codes: 2 for an input it cannot use, with a line on
//! stderr naming it, 1 for a run that failed. Every input is checked before the bus is
//! opened, so none of these needs a CAN interface.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// Runs `vcan-sim` with `args`.
fn vcan_sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vcan-sim"))
        .args(args)
        .output()
        .expect("running vcan-sim")
}

/// The exit code and stderr of a run that must have ended by itself.
fn refused(args: &[&str]) -> (i32, String) {
    let out = vcan_sim(args);
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    (out.status.code().expect("exited, not killed"), stderr)
}

/// A file of this test process with `text` in it.
fn file(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vcan-sim-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// An interface name that no host has, so that opening it fails.
const NO_IFACE: &str = "vcansim-none";

#[test]
fn a_bad_fault_spec_is_refused_with_2() {
    let (code, stderr) = refused(&[
        "--can", NO_IFACE, "--fault", "burst:5", "--fault", "explode",
    ]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr
            .lines()
            .next()
            .unwrap_or_default()
            .contains("unknown fault `explode`"),
        "{stderr}"
    );
}

#[test]
fn a_missing_rig_file_is_refused_with_2() {
    let rig = std::env::temp_dir().join("vcan-sim-cli-no-such-rig.toml");
    let rig = rig.to_str().unwrap();
    let (code, stderr) = refused(&["--can", NO_IFACE, "--rig", rig]);
    assert_eq!(code, 2, "{stderr}");
    assert_eq!(stderr.lines().count(), 1, "{stderr}");
    assert!(
        stderr.starts_with("vcan-sim: ") && stderr.contains(rig),
        "{stderr}"
    );
}

#[test]
fn a_bad_motion_is_refused_with_2() {
    let missing = std::env::temp_dir().join("vcan-sim-cli-no-such-motion.csv");
    let missing = format!("file:{}", missing.display());
    let (code, stderr) = refused(&["--can", NO_IFACE, "--motion", &missing]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("vcan-sim-cli-no-such-motion.csv"),
        "{stderr}"
    );

    let p = file("no-angle.csv", "t_s,phi_m_rad\n0,0\n");
    let motion = format!("file:{}", p.display());
    let (code, stderr) = refused(&["--can", NO_IFACE, "--motion", &motion]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("no-angle.csv") && stderr.contains("`phi_h_rad`"),
        "{stderr}"
    );

    let (code, stderr) = refused(&["--can", NO_IFACE, "--motion", "sine:1"]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("sine:1"), "{stderr}");
}

#[test]
fn a_bad_option_value_is_refused_with_2_before_the_bus() {
    for (args, says) in [
        (&["--noise=-1"][..], "--noise"),
        (&["--duration", "0"][..], "--duration"),
    ] {
        let (code, stderr) = refused(&[&["--can", NO_IFACE][..], args].concat());
        assert_eq!(code, 2, "{args:?}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
    }
}

#[test]
fn a_bad_arm_is_refused_with_2_naming_the_form() {
    for (arm, says) in [
        ("1:1", "2 number(s) instead of 3"),
        ("0:1:100", "mass must be a number > 0 kg"),
    ] {
        let (code, stderr) = refused(&["--can", NO_IFACE, "--arm", arm]);
        assert_eq!(code, 2, "{arm}: {stderr}");
        assert!(
            stderr.contains(says) && stderr.contains("MASS_KG:DAMPING_N_S_PER_M"),
            "{arm}: {stderr}"
        );
    }
}

#[test]
fn a_rig_files_bad_sensor_is_refused_with_2_naming_the_line() {
    let rig = file("bad-sensor.toml", "[encoder]\nnoise_um = -0.5\n");
    let (code, stderr) = refused(&["--can", NO_IFACE, "--rig", rig.to_str().unwrap()]);
    assert_eq!(code, 2, "{stderr}");
    assert!(
        stderr.contains("bad-sensor.toml:2") && stderr.contains("`[encoder] noise_um`"),
        "{stderr}"
    );
}

#[test]
fn a_bus_that_cannot_be_opened_fails_the_run_with_1() {
    let (code, stderr) = refused(&["--can", NO_IFACE]);
    assert_eq!(code, 1, "{stderr}");
    assert!(stderr.contains(NO_IFACE), "{stderr}");
}
