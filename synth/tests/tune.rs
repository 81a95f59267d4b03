//! The synthesis, checked independently of the optimizer's own numbers.

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::PathBuf;

use num_complex::Complex64;
use sea_synth::closed_loop::{ClosedLoop, Input, Output};
use sea_synth::controller::Controller;
use sea_synth::lti::FrequencyResponse;
use sea_synth::plant::SeaPlant;
use sea_synth::requirements::Requirements;
use sea_synth::sampled::{DAMPING_TOL_N_S_PER_M, analyze_sampled};
use sea_synth::tune::{TuneOptions, tune};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sea-tune-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Dense logarithmic grid in rad/s, `n` points from `lo` to `hi` Hz.
fn grid(lo_hz: f64, hi_hz: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|k| {
            2.0 * std::f64::consts::PI * lo_hz * (hi_hz / lo_hz).powf(k as f64 / (n - 1) as f64)
        })
        .collect()
}

/// Checks a controller on its own, from its file: stability from the closed-loop poles,
/// each bound on 20,000 frequencies of the loop's realization, passivity by the
/// scattering transform, and the sampled loop at its `[discrete]` rate. Returns the
/// unweighted error peak over [0, 6 Hz].
fn verify_independently(k: &Controller, zd: f64) -> f64 {
    verify_with_gamma_5(k, zd, 0.3)
}

/// [`verify_independently`] with another bound on `n -> tau_h` above 20 Hz (the
/// `rig-relaxed` profile's 0.35).
fn verify_with_gamma_5(k: &Controller, zd: f64, gamma_5: f64) -> f64 {
    let plant = SeaPlant::default();
    let cl = ClosedLoop::with_zd(&plant, k, zd).unwrap();
    assert!(cl.poles().iter().all(|p| p.re < 0.0));
    let scan = |i: Input, o: Output, lo: f64, hi: f64| {
        let fr = FrequencyResponse::improper(&cl.transfer(i, o));
        grid(lo, hi, 20_000)
            .iter()
            .map(|&w| fr.siso(w).norm())
            .fold(0.0, f64::max)
    };
    assert!(scan(Input::PhiH, Output::U, 1e-4, 6.0) <= 44.0);
    assert!(scan(Input::D, Output::TauH, 1e-4, 1e5) <= 0.03);
    assert!(scan(Input::N, Output::TauH, 20.0, 1e5) <= gamma_5);
    // Passivity: the scattering |(Zbar - 1)/(Zbar + 1)| <= 1 + passivity_tol (eq. 6),
    // i.e. Re Zbar >= 0 up to the documented numerical tolerance at the handle.
    let z = FrequencyResponse::improper(&cl.impedance());
    let r2 = plant.winch_radius_m * plant.winch_radius_m;
    for w in grid(1e-4, 1e5, 20_000) {
        let zbar = z.siso(w) / Complex64::new(0.0, w);
        let hz = w / std::f64::consts::TAU;
        assert!(
            ((zbar - 1.0) / (zbar + 1.0)).norm() <= 1.0 + 1e-6,
            "|S| at {hz} Hz"
        );
        assert!(
            zbar.re / r2 >= -DAMPING_TOL_N_S_PER_M,
            "Re Zbar {} N s/m at {hz} Hz",
            zbar.re / r2
        );
    }
    let d = k
        .discrete
        .as_ref()
        .expect("a tuned controller has a [discrete] table");
    let s = analyze_sampled(&plant, d, zd, 1.0, 20_000).unwrap();
    assert!(
        s.stable && s.b_def_n_s_per_m <= 1.0 + DAMPING_TOL_N_S_PER_M,
        "{s:?}"
    );
    scan(Input::PhiH, Output::E, 1e-4, 6.0)
}

#[test]
fn tuned_controller_at_0_6_meets_every_requirement_on_a_dense_grid() {
    let r = tune(
        &SeaPlant::default(),
        &Requirements::paper(0.6),
        &TuneOptions::default(),
        &|_| {},
    )
    .unwrap();
    assert!(r.feasible, "{:?}", r.failures);
    // Through the file, as the driver will read it.
    let f = scratch("dense").join("k.toml");
    std::fs::write(&f, r.controller.to_toml()).unwrap();
    let e = verify_independently(&Controller::from_file(&f).unwrap(), 0.6);
    assert!((e - r.analysis.error_peak_unweighted).abs() <= 1e-6 * e);
}

#[test]
fn committed_controllers_meet_the_requirements_and_beat_the_printed_ones() {
    // controllers/tuned-order3-*.toml are written by docs/generate. Unweighted error
    // peaks of the paper's controllers (tests/paper.rs, analyze): 3rd-order H-infinity
    // 0.00721 at 0.6 Ks; passivity-based PID of eq. (13) 0.02361, 0.01652, 0.00944,
    // 0.00236 at 0, 0.3, 0.6, 0.9 Ks.
    for (zd, pid) in [
        (0.0, 0.02361),
        (0.3, 0.01652),
        (0.6, 0.00944),
        (0.9, 0.00236),
    ] {
        let f = repo().join(format!("controllers/tuned-order3-{zd}.toml"));
        let k = Controller::from_file(&f).unwrap();
        // At 0 Ks the shipped design is tuned under `--profile rig-relaxed`
        // (gamma_5 = 0.35, README, Requirement profiles).
        let gamma_5 = if zd == 0.0 {
            sea_synth::requirements::RELAXED_GAMMA_5
        } else {
            0.3
        };
        let e = verify_with_gamma_5(&k, zd, gamma_5);
        if zd == 0.0 {
            // The PID at 0 Ks is passive (Z(0) = 0 exactly) but fails the rig profile
            // (its command noise and gamma_5).
            let p = Controller::from_file(&repo().join("controllers/paper-pid.toml")).unwrap();
            let a = sea_synth::analysis::analyze(
                &SeaPlant::default(),
                &p,
                0.0,
                &Requirements::rig(0.0),
                &sea_synth::analysis::AnalysisOptions {
                    rate_hz: Some(1000.0),
                    ..Default::default()
                },
            )
            .unwrap();
            assert!(!a.ok && a.passive, "the PID at 0 Ks");
        }
        assert!(e < pid, "Zd = {zd}: {e} >= PID {pid}");
        if zd == 0.6 {
            assert!(e < 0.00721, "{e}");
        }
    }
}

#[test]
fn same_seed_same_file() {
    let plant = SeaPlant::default();
    let req = Requirements::paper(0.3);
    let opts = TuneOptions {
        zd_ratio: 0.3,
        starts: 3,
        seed: 42,
        ..TuneOptions::default()
    };
    let a = tune(&plant, &req, &opts, &|_| {})
        .unwrap()
        .controller
        .to_toml();
    let b = tune(&plant, &req, &TuneOptions { threads: 1, ..opts }, &|_| {})
        .unwrap()
        .controller
        .to_toml();
    assert_eq!(a, b);
}

#[test]
fn a_sweep_on_two_chains_writes_every_stiffness_in_order() {
    // Four stiffnesses on two workers: two chains (0, 0.1 | 0.2, 0.3), each started
    // cold and continued warm; the rows come back in the order asked, every file is a
    // controller for its own stiffness that meets the requirements on its own.
    use sea_synth::sweep::{chains, sweep};
    use sea_synth::tune::structure::Structure;
    let dir = scratch("sweep-chains");
    let plant = SeaPlant::default();
    let zds = [0.0, 0.1, 0.2, 0.3];
    assert_eq!(chains(zds.len(), 2), vec![vec![0, 1], vec![2, 3]]);
    let cases: Vec<(f64, Requirements)> = zds.iter().map(|&z| (z, Requirements::rig(z))).collect();
    let base = TuneOptions {
        structure: Structure::Pidf,
        starts: 2,
        hops: 1,
        threads: 2,
        ..TuneOptions::default()
    };
    let reported = std::sync::Mutex::new(Vec::new());
    let rows = sweep(&plant, &cases, &base, &dir, &|row| {
        reported.lock().unwrap().push(row.zd_ratio);
    })
    .unwrap();
    assert_eq!(rows.iter().map(|r| r.zd_ratio).collect::<Vec<_>>(), zds);
    let mut seen = reported.into_inner().unwrap();
    seen.sort_by(f64::total_cmp);
    assert_eq!(seen, zds, "each stiffness reported once");
    for row in &rows {
        let k = Controller::from_file(&row.file).unwrap();
        assert_eq!(k.zd_ratio, row.zd_ratio, "{}", row.file.display());
        let a = sea_synth::analysis::analyze(
            &plant,
            &k,
            row.zd_ratio,
            // The requirements the file records (the error bound it reached).
            &k.design.as_ref().unwrap().requirements,
            &sea_synth::analysis::AnalysisOptions {
                rate_hz: Some(1000.0),
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(
            row.feasible, a.ok,
            "Zd = {}: the row and the analysis",
            row.zd_ratio
        );
    }
    let csv = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + zds.len());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_dc_stiffness_requirement_is_enforced() {
    // Without `dc_stiffness_tol` the optimizer spreads the weighted error over 0-6 Hz
    // and W_e(0) = 10 leaves the DC stiffness off by up to gamma_1 / 10; with it the
    // same problem renders Zd within max(1 % of Zd, 0.005 Ks).
    let zd = 0.3;
    let mut free = Requirements::rig(zd);
    let tol = free.dc_stiffness_tol.unwrap();
    assert!((tol - 0.005).abs() < 1e-12);
    free.dc_stiffness_tol = None;
    let opts = TuneOptions {
        zd_ratio: zd,
        starts: 2,
        ..TuneOptions::default()
    };
    let without = tune(&SeaPlant::default(), &free, &opts, &|_| {}).unwrap();
    let dc_without = without.analysis.dc_stiffness_ratio.unwrap();
    assert!(without.feasible, "{:?}", without.failures);
    assert!((dc_without - zd).abs() > tol, "DC {dc_without}");
    let with = tune(&SeaPlant::default(), &Requirements::rig(zd), &opts, &|_| {}).unwrap();
    assert!(with.feasible, "{:?}", with.failures);
    let dc_with = with.analysis.dc_stiffness_ratio.unwrap();
    assert!((dc_with - zd).abs() <= tol, "DC {dc_with}");
    assert!(with.analysis.dc_stiffness_ok);
}

#[test]
fn the_front_on_one_stiffness_writes_valid_svg() {
    use sea_synth::front::{FrontOptions, front, front_svg};
    let zd = 0.9;
    let shipped = Controller::from_file(&repo().join("controllers/tuned-order3-0.9.toml")).unwrap();
    let opts = TuneOptions {
        zd_ratio: zd,
        starts: 1,
        hops: 0,
        warm_starts: vec![
            sea_synth::tune::structure::Structure::Order(3)
                .theta_of(&shipped)
                .unwrap(),
        ],
        ..TuneOptions::default()
    };
    let fo = FrontOptions {
        noise_shares: vec![0.8, 1.0],
        command_peak_shares: vec![0.93],
    };
    let (designs, base) = front(&SeaPlant::default(), &Requirements::rig(zd), &opts, &fo).unwrap();
    assert_eq!(designs.len(), 2);
    // More noise allowed, no more error (the second starts from the first).
    assert!(designs[1].0.error_peak <= designs[0].0.error_peak * 1.001);
    assert!(
        (base.du_rms_rad_s - 0.1586).abs() < 1e-3,
        "{}",
        base.du_rms_rad_s
    );
    let pts: Vec<_> = designs.iter().map(|(p, _)| p.clone()).collect();
    let svg = front_svg("Zd = 0.9 Ks", &pts, &[base]);
    let doc = roxmltree::Document::parse(&svg).unwrap();
    assert_eq!(doc.root_element().tag_name().name(), "svg");
    let circles = doc
        .descendants()
        .filter(|n| n.tag_name().name() == "circle")
        .count();
    assert_eq!(circles, 3, "two designs and the legend's");
}
