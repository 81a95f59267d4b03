//! A passivity test for the person at the handle: the hand as a passive arm (vcan-sim's
//! `--arm`, a scenario's `[arm]`), driver and simulator in lockstep on the in-memory bus.
//!
//! The same light, barely damped arm (0.5 kg, the rig's `min_env_damping` of 1 N s/m,
//! 100 N/m) follows a 1 Hz sine of 0.3 rad, once against a controller whose sampled loop
//! needs far more damping than the arm has (a PI with a large negative gain, generated
//! here, run with `allow_nonpassive` as `sea-driver --allow-nonpassive` would), once
//! against the paper's printed 0.6 Ks controller, whose `b_def` is below the arm's
//! damping. One computed criterion, [`grows`], tells the two apart: the fragile one
//! keeps feeding energy into the hand and the handle's motion grows; the shipped one
//! delivers none and the motion stays as it started.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::{Path, PathBuf};

use sea_acceptance::runner::{self, Outcome, RunOptions, Target};
use sea_acceptance::scenario::Scenario;
use sea_driver::controller_check::{Allow, load_checked};
use sea_synth::controller::Controller;
use sea_synth::sampled::analyze_sampled;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("sea-hand-impedance-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The arm's damping, N s/m: the rig's `min_env_damping`, the least a hand is relied on
/// to add.
const ARM_DAMPING: f64 = 1.0;

/// A PI at 0.6 Ks with a large negative proportional gain: the sampled loop (1 kHz, one
/// sample of delay) is stable with the hand as a motion source, but renders negative
/// damping near 12 Hz that takes ~9.5 N s/m of hand damping to cover.
fn fragile_controller() -> PathBuf {
    let p = dir().join("fragile-pi-0.6.toml");
    std::fs::write(
        &p,
        "name = \"fragile PI, Zd = 0.6 Ks (kp = -1400)\"\nzd_ratio = 0.6\n[k2]\nkp = -1400.0\nki = -10.0\n",
    )
    .unwrap();
    p
}

/// A scenario of `controller` against the arm, 10 s of the 1 Hz sine.
fn scenario(name: &str, controller: &Path, allow_nonpassive: bool) -> Scenario {
    let p = dir().join(format!("{name}.toml"));
    std::fs::write(
        &p,
        format!(
            "description = \"{name}\"\ncontroller = \"{}\"\nmotion = \"sine:1:0.3\"\nduration_s = 10.0\nallow_nonpassive = {allow_nonpassive}\nallow_nonrobust = true\n[arm]\nmass_kg = 0.5\ndamping_n_s_per_m = {ARM_DAMPING}\nstiffness_n_per_m = 100.0\n",
            controller.display()
        ),
    )
    .unwrap();
    Scenario::from_file(&p).unwrap()
}

/// Growth, computed: the RMS handle velocity of the last second is more than 3 times
/// the first's, and the actuator delivered energy to the hand over the last second
/// (more than 1 mJ). A passive actuator started at rest can deliver no net energy at
/// all (`E(t) <= 0`).
fn grows(o: &Outcome) -> bool {
    let h = o.hand.as_ref().expect("a run with an arm reports the hand");
    let (_, last) = h.first_and_last(10.0).expect("seconds");
    o.hand_growth.expect("growth") > 3.0 && last.energy_j > 1e-3
}

fn run(s: &Scenario) -> Outcome {
    let o = runner::run(s, &root(), &Target::Memory, &RunOptions::default()).unwrap();
    let h = o.hand.as_ref().unwrap();
    eprintln!(
        "{}: E end {:.4e} J, max {:.4e} J at {:.3} s, min {:.4e} J; growth {:.3}; max |x'| {:.4} m/s; faults {}",
        o.scenario,
        h.energy_j,
        h.max_energy_j,
        h.max_energy_at_s,
        h.min_energy_j,
        o.hand_growth.unwrap(),
        h.max_abs_velocity_m_s,
        o.report.faults.len()
    );
    for s in &h.seconds {
        eprintln!(
            "  [{:4.1}, {:4.1}) s: E {:+.4e} J, RMS x' {:.4e} m/s",
            s.start_s,
            s.start_s + s.duration_s,
            s.energy_j,
            s.rms_velocity_m_s
        );
    }
    o
}

#[test]
fn a_controller_needing_more_damping_than_the_arm_has_grows_and_a_shipped_one_does_not() {
    let rig = vcan_sim::rig();
    // The premise, computed as the driver computes it: the fragile controller's sampled
    // loop is stable but needs more damping than the arm has, and the driver refuses it
    // without --allow-nonpassive; the shipped one needs less than the arm has.
    let fragile = fragile_controller();
    let shipped = root().join("controllers/paper-hinf-0.6.toml");
    let b_def = |p: &Path| {
        let k = Controller::from_file(p).unwrap();
        let r = analyze_sampled(
            &rig.plant,
            &k.discrete_at(rig.rate_hz),
            k.zd_ratio,
            rig.min_env_damping,
            20_000,
        )
        .unwrap();
        assert!(r.stable, "{}: {r:?}", p.display());
        r.b_def_n_s_per_m
    };
    let (b_fragile, b_shipped) = (b_def(&fragile), b_def(&shipped));
    assert!(b_fragile > 5.0 * ARM_DAMPING, "b_def {b_fragile}");
    assert!(b_shipped < ARM_DAMPING, "b_def {b_shipped}");
    let refused = load_checked(&fragile, &rig, Allow::default())
        .unwrap_err()
        .to_string();
    assert!(refused.contains("N s/m"), "{refused}");

    let nonpassive = run(&scenario("fragile-on-the-arm", &fragile, true));
    let passive = run(&scenario("shipped-on-the-arm", &shipped, false));

    // (a) The fragile controller feeds the arm: the handle's motion grows by far more
    // than the criterion's factor, the energy delivered grows second by second.
    assert!(grows(&nonpassive), "no growth: {:?}", nonpassive.hand);
    let h = nonpassive.hand.as_ref().unwrap();
    assert!(nonpassive.hand_growth.unwrap() > 20.0, "{h:?}");
    assert!(h.max_energy_j > 0.01, "{h:?}");
    // (b) The shipped one on the same arm: no growth, and never a net joule into the
    // hand (E <= 0 up to the encoder noise and backlash, far below (a)'s).
    assert!(!grows(&passive), "growth: {:?}", passive.hand);
    let h = passive.hand.as_ref().unwrap();
    assert!(passive.hand_growth.unwrap() < 1.2, "{h:?}");
    assert!(h.max_energy_j < 1e-4, "{h:?}");
    assert!(
        passive.report.faults.is_empty(),
        "{:?}",
        passive.report.faults
    );
}
