//! Design against a baseline: the caps come from the baseline's own analysis.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::PathBuf;

use sea_synth::analysis::{AnalysisOptions, analyze};
use sea_synth::baseline::{apply, load};
use sea_synth::plant::SeaPlant;
use sea_synth::requirements::{
    BASELINE_COMMAND_PEAK_SHARE, BASELINE_NOISE_SHARE, Requirements, SpecKind,
};

fn controllers() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../controllers")
}

#[test]
fn the_caps_are_the_baselines_own_figures_and_follow_the_baseline() {
    let plant = SeaPlant::default();
    let zd = 0.6;
    // The rig profile's default: the paper's PID, built in.
    let mut pid_req = Requirements::rig(zd);
    let pid = apply(&plant, &mut pid_req, zd, 1000.0).unwrap().unwrap();
    // Its figures, from the PID's own analysis (the same file, read from disk).
    let k = load(Some(&controllers().join("paper-pid.toml"))).unwrap();
    let mut plain = Requirements::rig(zd);
    plain.baseline = None;
    let opts = AnalysisOptions {
        rate_hz: Some(1000.0),
        ..AnalysisOptions::default()
    };
    let a = analyze(&plant, &k, zd, &plain, &opts).unwrap();
    let u = a.specs.iter().find(|s| s.name == SpecKind::U).unwrap().peak;
    let du = a.command_noise.unwrap().noise.unwrap().du_rms_rad_s;
    assert!((pid.command_peak - u).abs() < 1e-9 * u);
    assert!((pid.du_rms_rad_s - du).abs() < 1e-9 * du);
    assert!((pid_req.gamma_2 - BASELINE_COMMAND_PEAK_SHARE * u).abs() < 1e-9 * u);
    let cap = pid_req.command_noise.unwrap().max_du_rms_rad_s;
    assert!((cap - BASELINE_NOISE_SHARE * du).abs() < 1e-9 * du);
    // The PID at 0.6 Ks: 11.8 rad/s per rad at 6 Hz, 0.175 rad/s per cycle.
    assert!((u - 11.82).abs() < 0.05, "{u}");
    assert!((du - 0.175).abs() < 0.002, "{du}");
    // Another baseline, another set of caps.
    let mut other = Requirements::rig(zd);
    other.set_baseline(&controllers().join("tuned-pidf-0.6.toml"));
    let f = apply(&plant, &mut other, zd, 1000.0).unwrap().unwrap();
    assert!((f.command_peak - pid.command_peak).abs() > 0.1);
    assert!((f.du_rms_rad_s - pid.du_rms_rad_s).abs() > 1e-3);
    assert!(other.gamma_2 != pid_req.gamma_2);
    assert!(other.baseline.as_ref().unwrap().name.as_deref() != Some(pid.name.as_str()));
    // No baseline: the profile's own bounds.
    let mut none = Requirements::rig(zd);
    none.set_baseline(std::path::Path::new("none"));
    assert!(apply(&plant, &mut none, zd, 1000.0).unwrap().is_none());
    assert_eq!(none.gamma_2, Requirements::rig(zd).gamma_2);
}

#[test]
fn a_requirements_file_names_its_baseline_relative_to_itself() {
    let dir = std::env::temp_dir().join(format!("sea-baseline-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(
        controllers().join("paper-hinf-0.6.toml"),
        dir.join("k.toml"),
    )
    .unwrap();
    let f = dir.join("req.toml");
    std::fs::write(&f, "[baseline]\nfile = \"k.toml\"\nnoise_share = 0.5\n").unwrap();
    let mut req = Requirements::rig(0.6);
    req.apply_file(&f).unwrap();
    let b = req.baseline.clone().unwrap();
    assert_eq!(b.file.as_deref(), Some(dir.join("k.toml").as_path()));
    assert_eq!(b.noise_share, 0.5);
    let fig = apply(&SeaPlant::default(), &mut req, 0.6, 1000.0)
        .unwrap()
        .unwrap();
    assert!((req.command_noise.unwrap().max_du_rms_rad_s - 0.5 * fig.du_rms_rad_s).abs() < 1e-12);
    std::fs::write(&f, "[baseline]\nfile = \"none\"\n").unwrap();
    let mut req = Requirements::rig(0.6);
    req.apply_file(&f).unwrap();
    assert!(req.baseline.is_none());
}
