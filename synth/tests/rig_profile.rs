//! The shipped 0.6 Ks controller, tuned under the rig profile, checked by routes the
//! synthesis does not use: the plant family on random plants (not the tuner's vertices
//! nor the analysis' grid), and the command noise by a time-domain simulation written
//! out here as difference equations (not the Lyapunov solution of `robust`).

#![allow(
    clippy::unwrap_used,
    reason = "test scaffolding: a failed unwrap is a failed test"
)]

use std::path::PathBuf;

use sea_synth::controller::Controller;
use sea_synth::lti::{Discretization, TransferFunction};
use sea_synth::plant::SeaPlant;
use sea_synth::requirements::Requirements;
use sea_synth::rng::SplitMix64;
use sea_synth::robust::{PlantVariant, Sensors, command_noise};
use sea_synth::sampled::{DAMPING_TOL_N_S_PER_M, analyze_sampled};

fn shipped(name: &str) -> Controller {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../controllers")
        .join(name);
    Controller::from_file(&path).unwrap()
}

#[test]
fn shipped_controller_holds_on_random_plants_of_the_family() {
    let k = shipped("tuned-order3-0.6.toml");
    let plant = SeaPlant::default();
    let req = Requirements::rig(0.6);
    let fam = req.family.clone().unwrap();
    let kd = k.discrete_at(1000.0);
    let mut rng = SplitMix64::new(2026);
    let mut worst: f64 = 0.0;
    for i in 0..60 {
        // Log-uniform in each range; delays alternate over the family's.
        let draw = |r: &mut SplitMix64, [lo, hi]: [f64; 2]| lo * (hi / lo).powf(r.next_f64());
        let v = PlantVariant {
            gain: draw(&mut rng, fam.gain),
            speed: draw(&mut rng, fam.speed),
            spring: draw(&mut rng, fam.spring),
            delay_samples: fam.delays_samples[i % fam.delays_samples.len()],
        };
        let r = analyze_sampled(
            &v.apply(&plant),
            &v.controller(&kd),
            0.6,
            req.min_env_damping,
            6000,
        )
        .unwrap();
        assert!(
            r.stable,
            "{v}: unstable, spectral radius {}",
            r.spectral_radius
        );
        // The hand feels the spring's factor times the loop's impedance.
        let felt = v.spring * r.b_def_n_s_per_m;
        assert!(
            felt <= req.min_env_damping + DAMPING_TOL_N_S_PER_M,
            "{v}: b_def felt {felt} N s/m"
        );
        worst = worst.max(felt);
    }
    // The bound is active somewhere in the family (a design with slack everywhere would
    // have given away error performance): the worst random plant comes near it.
    assert!(worst > 0.5, "worst b_def {worst}");
}

/// A discrete transfer function `num(z)/den(z)` as a difference equation.
struct Filter {
    b: Vec<f64>,
    a: Vec<f64>,
    u: Vec<f64>,
    y: Vec<f64>,
}

impl Filter {
    fn new(tf: &TransferFunction) -> Self {
        let n = tf.den.len();
        let mut b = vec![0.0; n - tf.num.len()];
        b.extend(&tf.num);
        Self {
            b,
            a: tf.den.clone(),
            u: vec![0.0; n],
            y: vec![0.0; n],
        }
    }

    fn step(&mut self, u: f64) -> f64 {
        self.u.rotate_right(1);
        self.u[0] = u;
        self.y.rotate_right(1);
        let mut acc: f64 = self.b.iter().zip(&self.u).map(|(b, u)| b * u).sum();
        acc -= self.a[1..]
            .iter()
            .zip(&self.y[1..])
            .map(|(a, y)| a * y)
            .sum::<f64>();
        self.y[0] = acc / self.a[0];
        self.y[0]
    }
}

#[test]
fn command_noise_of_the_shipped_controller_matches_a_time_simulation() {
    let k = shipped("tuned-order3-0.6.toml");
    let plant = SeaPlant::default();
    let kd = k.discrete_at(1000.0);
    let dt = kd.dt_s();
    let sensors = Sensors::default();
    let figures = command_noise(&plant, &kd, 0.6, &sensors).unwrap().unwrap();

    // The hand held still (phi_h = 0); the drive applies each command one sample late
    // through the ZOH plant; the driver measures phi_h and phi_m with white errors.
    let g1 = plant
        .g1_state_space()
        .discretize(dt, Discretization::Zoh)
        .unwrap();
    let (ks, zd) = (plant.ks_nm_per_rad, 0.6 * plant.ks_nm_per_rad);
    let (sh, sm) = (
        sensors.handle_rms_rad(&plant),
        sensors.motor_rms_rad(&plant),
    );
    let (mut k1, mut k2) = (Filter::new(&kd.k1), Filter::new(&kd.k2));
    let mut x = nalgebra::DVector::zeros(g1.order());
    let mut rng = SplitMix64::new(99);
    let (mut u_prev, mut applied) = (0.0, 0.0);
    let (mut sum_u2, mut sum_du2) = (0.0, 0.0);
    let (settle, n) = (20_000, 300_000);
    for i in 0..settle + n {
        let tau_h = (&g1.c * &x)[0] + g1.d[(0, 0)] * applied;
        let phi_m = tau_h / ks;
        let phi_h_meas = sh * rng.gaussian();
        let phi_m_meas = phi_m + sm * rng.gaussian();
        let y = ks * (phi_m_meas - phi_h_meas);
        let e = -zd * phi_h_meas - y;
        let u = k1.step(y) + k2.step(e);
        x = &g1.a * &x + &g1.b * applied;
        applied = u;
        if i >= settle {
            sum_u2 += u * u;
            sum_du2 += (u - u_prev) * (u - u_prev);
        }
        u_prev = u;
    }
    let u_rms = (sum_u2 / n as f64).sqrt();
    let du_rms = (sum_du2 / n as f64).sqrt();
    // 300,000 samples of a loop that settles in tens of ms: a few per cent.
    assert!(
        (u_rms / figures.u_rms_rad_s - 1.0).abs() < 0.04,
        "omega_d RMS: simulated {u_rms}, H2 {}",
        figures.u_rms_rad_s
    );
    assert!(
        (du_rms / figures.du_rms_rad_s - 1.0).abs() < 0.04,
        "change per cycle RMS: simulated {du_rms}, H2 {}",
        figures.du_rms_rad_s
    );
    // And it meets the rig profile's bound.
    let bound = Requirements::rig(0.6)
        .command_noise
        .unwrap()
        .max_du_rms_rad_s;
    assert!(du_rms <= bound * 1.04, "{du_rms} > {bound}");
}
