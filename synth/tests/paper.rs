//! Reproduction of the paper's Section 4.2 for its printed controllers.
//!
//! Independent reference values: numpy evaluation of the printed transfer functions
//! (`np.polyval` of G1, K1, K2 on 20,000 frequencies in [0, 6 Hz], loop formulas written
//! out by hand, `T_{phi e} = -Zd + (Ks + G1 K2 Zd)/(1 - G1 (K1 - K2))`), run once while
//! writing this test: max |T_{phi e}| = 0.0072060290 and max |T_{phi u}| = 16.6995160, both
//! at 6 Hz; the same scan of Zbar gives min phase -90.012 deg for the 3rd-order controller
//! and -114.14 deg for the H-infinity PID of eq. (14).

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::PathBuf;

use sea_synth::analysis::{Analysis, AnalysisOptions, SpecResult, analyze};
use sea_synth::controller::Controller;
use sea_synth::plant::SeaPlant;
use sea_synth::requirements::{Requirements, SpecKind};

fn controller(file: &str) -> Controller {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../controllers")
        .join(file);
    Controller::from_file(&p).unwrap()
}

fn run_at(k: &Controller, zd: f64) -> Analysis {
    analyze(
        &SeaPlant::default(),
        k,
        zd,
        &Requirements::paper(zd),
        &AnalysisOptions::default(),
    )
    .unwrap()
}

fn run(file: &str) -> Analysis {
    let k = controller(file);
    run_at(&k, k.zd_ratio)
}

fn spec(a: &Analysis, kind: SpecKind) -> &SpecResult {
    a.specs.iter().find(|s| s.name == kind).unwrap()
}

#[test]
fn hinf_3rd_order_reproduces_section_4_2() {
    let a = run("paper-hinf-0.6.toml");
    assert!(a.stable, "closed loop must be stable");
    assert!(
        a.passive,
        "passive up to the printed rounding: {:?}",
        a.passivity
    );
    assert!(a.ok, "every bound met:\n{a}");
    // Phase of Zbar within [-90, 90] deg up to the rounding of the printed coefficients.
    assert!(a.passivity.phase_min_deg > -90.05 && a.passivity.phase_max_deg < 90.0);
    assert!((a.passivity.phase_min_deg - -90.012).abs() < 1e-3);
    // The chirp numbers the paper prints: 0.0072 Nm and 16.7 rad/s.
    let c = a.chirp.as_ref().unwrap();
    assert!(
        (c.max_abs_e - 0.0072).abs() < 0.00005,
        "max |e| = {}",
        c.max_abs_e
    );
    assert!(
        (c.max_abs_u - 16.7).abs() < 0.05,
        "max |omega_d| = {}",
        c.max_abs_u
    );
    // Exact peaks against the independent scan (a grid max is a lower bound).
    assert!((a.error_peak_unweighted - 0.007_206_029_0).abs() < 1e-6 * 0.0072);
    assert!(a.error_peak_unweighted >= 0.007_206_029_0);
    let u = spec(&a, SpecKind::U);
    assert!((u.peak - 16.699_516_0).abs() < 1e-6 * 16.7);
    assert!(u.peak >= 16.699_516_0);
    // The rendered DC stiffness is the desired one.
    assert!((a.dc_stiffness_ratio.unwrap() - 0.6).abs() < 0.005);
    // The weighted error stays within gamma_1 = 0.016 with the documented W_e.
    assert!(spec(&a, SpecKind::E).peak < 0.016);
}

#[test]
fn passivity_based_pid_is_passive_and_stable() {
    let a = run("paper-pid.toml");
    assert!(a.stable && a.passive, "{a}");
    assert!((a.dc_stiffness_ratio.unwrap() - 0.6).abs() < 1e-3);
    // An ideal derivative passes sensor noise to omega_d without bound.
    assert!(spec(&a, SpecKind::Nu).peak.is_infinite());
    // Table 2 order: the PID's error exceeds the 3rd-order H-infinity controller's.
    let h = run("paper-hinf-0.6.toml");
    assert!(a.error_peak_unweighted > h.error_peak_unweighted);
}

#[test]
fn passivity_based_pid_at_zero_stiffness_is_passive() {
    // At Zd = 0 the PID's integral action renders Z(0) = 0 exactly, and Zbar = Z/s has
    // no pole at s = 0 (Zbar(0) = Z'(0), about 0.024 Nm s/rad): its scattering at DC is
    // (Zbar(0) - 1)/(Zbar(0) + 1), about -0.953, not the 0/0 that once read 3.0 there.
    let k = controller("paper-pid.toml");
    let a = run_at(&k, 0.0);
    assert!(a.stable && a.passive, "{a}");
    assert!(a.dc_stiffness_ratio.unwrap().abs() < 1e-9);
    let s = spec(&a, SpecKind::Passivity);
    assert!(s.ok && s.peak <= 1.0 + 1e-6, "scattering peak {}", s.peak);
    assert!(a.passivity.phase_max_deg < -8.0 && a.passivity.phase_min_deg > -90.01);
    let cl = sea_synth::closed_loop::ClosedLoop::with_zd(&SeaPlant::default(), &k, 0.0).unwrap();
    let s0 = sea_synth::lti::FrequencyResponse::new(&cl.scattering().unwrap()).siso(0.0);
    assert!((s0.norm() - 0.953).abs() < 2e-3, "|S(0)| = {}", s0.norm());
}

#[test]
fn printed_hinf_pid_is_not_passive_in_this_model() {
    // A finding, not a choice: eq. (14) as printed, on eq. (15)'s plant, renders
    // negative damping near 13 Hz (phase of Zbar down to -114 deg).
    let a = run("paper-hinf-pid-0.6.toml");
    assert!(a.stable);
    assert!(!a.passive);
    assert!(
        (a.passivity.phase_min_deg - -114.14).abs() < 0.05,
        "{}",
        a.passivity.phase_min_deg
    );
    let p = spec(&a, SpecKind::Passivity);
    assert!(!p.ok && p.peak > 1.0);
    // Its error lies between the PID's and the 3rd-order controller's (Table 2 order).
    let pid = run("paper-pid.toml");
    let h = run("paper-hinf-0.6.toml");
    assert!(h.error_peak_unweighted < a.error_peak_unweighted);
    assert!(a.error_peak_unweighted < pid.error_peak_unweighted);
}

#[test]
fn analysing_at_another_stiffness_moves_the_dc_stiffness() {
    // The same K at Zd = 0.3 Ks: tau_d changes and the DC stiffness follows closely,
    // because the loop gain at DC is large (|L(0)| ~ 318).
    let a = run_at(&controller("paper-hinf-0.6.toml"), 0.3);
    assert!((a.dc_stiffness_ratio.unwrap() - 0.3).abs() < 0.01);
    assert_eq!(a.requirements.gamma_1, 0.029);
}
