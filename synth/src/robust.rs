//! The loop as the rig will run it, not only as identified: a family of plants around
//! the nominal model (model error and delay), and the command noise the rig's sensors
//! cause through the sampled loop. Both bound what the paper left open and an optimizer
//! would otherwise exploit (issue 13): a controller that is best at the nominal point
//! but unstable at 1.25x the loop gain, or that turns 0.5 um of encoder noise into a
//! shaking motor command, is not deployable.
//!
//! **Plant family.** The driver measures the torque as `Ks (phi_m - phi_h)` with the
//! rig file's `Ks`, from the two encoders. So the loop sees only the drive: a variant
//! scales `G1` by a gain `g` and its dynamics by a speed `a`, `G1'(s) = g G1(s / a)`
//! (a velocity loop with another gain, faster or slower than eq. (15)). A spring
//! stiffer or softer than `Ks` by a factor `k_s` (a cable's stiffness moves with
//! pretension) is invisible to the loop, but the hand feels `k_s` times the measured
//! torque: the impedance it feels is `k_s Z`, and the damping it must add `k_s b_def`.
//! That is linear in `k_s`, so the top of its range is the one to check. Each variant
//! is taken with one or more command delays: the drive applies the command at the next
//! SYNC (1 sample), and the real-time SocketCAN path can add one more.
//!
//! **Command noise.** The handle encoder's noise and resolution and the motor
//! encoder's increments enter the loop as measurement errors of `phi_h` and `phi_m`,
//! white from sample to sample. Through the sampled loop (ZOH plant, the discrete
//! controller, the command delay) they make the command `omega_d` noisy; its RMS, and
//! the RMS of its change from one cycle to the next, are discrete H2 norms of the
//! loop from the two noises (eq. 12's `n -> u` as the rig feels it, up to Nyquist),
//! computed exactly from the discrete Lyapunov equation.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use crate::closed_loop::generalized_plant_with;
use crate::controller::DiscreteController;
use crate::lti::{Domain, InterconnectError, StateSpace};
use crate::plant::SeaPlant;
use crate::sampled::{DAMPING_TOL_N_S_PER_M, SampledReport, analyze_sampled, sampled_path};

/// One plant of the family: drive gain and speed, spring factor and command delay
/// (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PlantVariant {
    /// `g`: `G1'(s) = g G1(s / a)`.
    pub gain: f64,
    /// `a`; above 1 a faster velocity loop.
    pub speed: f64,
    /// `k_s`: the true spring over the rig file's `Ks`.
    pub spring: f64,
    /// Command delay, samples.
    pub delay_samples: u32,
}

impl PlantVariant {
    /// The nominal plant with the drive's one-sample delay.
    pub const NOMINAL: Self = Self {
        gain: 1.0,
        speed: 1.0,
        spring: 1.0,
        delay_samples: 1,
    };

    /// The plant the loop sees: `plant` with the variant's `G1` (the spring factor is
    /// not in it, see [`Self::felt_damping_limit`]).
    pub fn apply(&self, plant: &SeaPlant) -> SeaPlant {
        plant.drive_variant(self.gain, self.speed)
    }

    /// The bound on the loop's `b_def` for which the hand needs at most
    /// `min_env_damping`: the hand feels `k_s` times the loop's impedance.
    pub fn felt_damping_limit(&self, min_env_damping: f64) -> f64 {
        min_env_damping / self.spring
    }

    /// `k` with this variant's command delay.
    pub fn controller(&self, k: &DiscreteController) -> DiscreteController {
        DiscreteController {
            delay_samples: self.delay_samples,
            ..k.clone()
        }
    }
}

impl std::fmt::Display for PlantVariant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "drive gain x{:.3}, speed x{:.3}, spring x{:.3}, {} sample{} of delay",
            self.gain,
            self.speed,
            self.spring,
            self.delay_samples,
            if self.delay_samples == 1 { "" } else { "s" }
        )
    }
}

/// The plants a controller must hold up on: every combination of a drive gain and speed
/// in their ranges, the stiffest spring, and each delay (the `[family]` table of a
/// requirements file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantFamily {
    /// Range of the drive gain `g`, `[lo, hi]`.
    pub gain: [f64; 2],
    /// Range of the drive speed `a`, `[lo, hi]`.
    pub speed: [f64; 2],
    /// Range of the spring factor `k_s`, `[lo, hi]`; only `hi` needs checking.
    pub spring: [f64; 2],
    /// Command delays, samples (each >= 1: the drive applies a command at the next SYNC).
    pub delays_samples: Vec<u32>,
    /// Points per range of the dense check after tuning (geometric spacing, ends
    /// included): `check_points^2 x delays` plants.
    pub check_points: usize,
}

impl Default for PlantFamily {
    /// Drive gain, drive speed and spring x[0.8, 1.25] (a 25 % error either way,
    /// symmetric in ratio), one or two samples of delay, checked on 7 x 7 points.
    fn default() -> Self {
        Self {
            gain: [0.8, 1.25],
            speed: [0.8, 1.25],
            spring: [0.8, 1.25],
            delays_samples: vec![1, 2],
            check_points: 7,
        }
    }
}

/// The most points per range of a family check: 50 x 50 x delays sampled-loop analyses
/// already take seconds.
pub const MAX_CHECK_POINTS: usize = 50;

/// The longest delay a family may ask for, samples (as for a controller file's
/// `delay_samples`).
pub const MAX_FAMILY_DELAY_SAMPLES: u32 = 10;

impl PlantFamily {
    /// Why the family cannot be used, naming the key; `None` when it can.
    pub fn problem(&self) -> Option<String> {
        for (key, [lo, hi]) in [
            ("gain", self.gain),
            ("speed", self.speed),
            ("spring", self.spring),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
                return Some(format!(
                    "[family] {key} = [{lo}, {hi}] must be two positive numbers, the smaller first"
                ));
            }
        }
        if self.delays_samples.is_empty()
            || self
                .delays_samples
                .iter()
                .any(|&d| d == 0 || d > MAX_FAMILY_DELAY_SAMPLES)
        {
            return Some(format!(
                "[family] delays_samples = {:?} must list delays of 1 to {MAX_FAMILY_DELAY_SAMPLES} samples (the drive applies a command at the next SYNC at the earliest)",
                self.delays_samples
            ));
        }
        if !(2..=MAX_CHECK_POINTS).contains(&self.check_points) {
            return Some(format!(
                "[family] check_points = {} must be 2 to {MAX_CHECK_POINTS}",
                self.check_points
            ));
        }
        None
    }

    /// The corners and the centre of the gain-speed box, with each delay: the plants
    /// the synthesis constrains.
    pub fn vertices(&self) -> Vec<PlantVariant> {
        let mid = |[lo, hi]: [f64; 2]| (lo * hi).sqrt();
        let mut points = vec![(mid(self.gain), mid(self.speed))];
        for g in self.gain {
            for a in self.speed {
                points.push((g, a));
            }
        }
        points.dedup();
        self.with_delays(&points)
    }

    /// A geometric `check_points x check_points` grid of the box with each delay.
    pub fn dense(&self) -> Vec<PlantVariant> {
        let n = self.check_points.max(2);
        let axis = |[lo, hi]: [f64; 2]| -> Vec<f64> {
            (0..n)
                .map(|i| lo * (hi / lo).powf(i as f64 / (n - 1) as f64))
                .collect()
        };
        let mut points = Vec::with_capacity(n * n);
        for &g in &axis(self.gain) {
            for &a in &axis(self.speed) {
                points.push((g, a));
            }
        }
        self.with_delays(&points)
    }

    fn with_delays(&self, points: &[(f64, f64)]) -> Vec<PlantVariant> {
        let mut v = Vec::with_capacity(points.len() * self.delays_samples.len());
        for &delay_samples in &self.delays_samples {
            for &(gain, speed) in points {
                v.push(PlantVariant {
                    gain,
                    speed,
                    spring: self.spring[1],
                    delay_samples,
                });
            }
        }
        v
    }
}

/// A controller checked on every plant of a family.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FamilyReport {
    /// Plants checked.
    pub plants: usize,
    /// Plants on which the sampled loop is unstable or needs more damping than allowed.
    pub failing: usize,
    /// The plant that needs the most damping (an unstable one first), and its check.
    pub worst: PlantVariant,
    /// The worst plant's sampled-loop check.
    pub worst_report: SampledReport,
    /// The largest spectral radius over the family.
    pub max_spectral_radius: f64,
    /// Stable with `b_def <= min_env_damping` on every plant.
    pub ok: bool,
}

/// Checks `k` on each of `variants` of `plant` (sampled loop at `k`'s rate; each
/// variant's own delay) against `min_env_damping`, N s/m.
pub fn check_family(
    plant: &SeaPlant,
    k: &DiscreteController,
    zd_ratio: f64,
    variants: &[PlantVariant],
    min_env_damping: f64,
    grid_points: usize,
) -> Result<FamilyReport, InterconnectError> {
    let mut worst: Option<(PlantVariant, SampledReport)> = None;
    let (mut failing, mut max_rho) = (0, 0.0_f64);
    // Worse: unstable before stable, then the larger deficit (or spectral radius).
    let badness = |r: &SampledReport| {
        if r.stable {
            r.b_def_n_s_per_m
        } else {
            f64::INFINITY
        }
    };
    for v in variants {
        let mut r = analyze_sampled(
            &v.apply(plant),
            &v.controller(k),
            zd_ratio,
            min_env_damping,
            grid_points,
        )?;
        // What the hand feels.
        r.b_def_n_s_per_m *= v.spring;
        r.ok = r.stable && r.b_def_n_s_per_m <= min_env_damping + DAMPING_TOL_N_S_PER_M;
        failing += usize::from(!r.ok);
        max_rho = max_rho.max(r.spectral_radius);
        let replace = worst.as_ref().is_none_or(|(_, w)| {
            let (a, b) = (badness(&r), badness(w));
            a > b || (a == b && r.spectral_radius > w.spectral_radius)
        });
        if replace {
            worst = Some((*v, r));
        }
    }
    let (worst, worst_report) = worst
        .ok_or_else(|| InterconnectError::Size("the plant family has no member to check".into()))?;
    Ok(FamilyReport {
        plants: variants.len(),
        failing,
        worst,
        worst_report,
        max_spectral_radius: max_rho,
        ok: failing == 0,
    })
}

/// The rig's measurement chain, for the command-noise requirement (the `[sensors]`
/// table of a requirements file's `[command_noise]`). Defaults: the simulated rig's (vcan-sim), a 1 um
/// handle encoder with 0.5 um RMS of noise and a 2000-increment motor encoder.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sensors {
    /// Handle encoder resolution, um of handle travel.
    pub handle_resolution_um: f64,
    /// Handle encoder noise, um RMS.
    pub handle_noise_um: f64,
    /// Motor encoder increments per motor revolution.
    pub motor_increments_per_rev: f64,
}

impl Default for Sensors {
    fn default() -> Self {
        Self {
            handle_resolution_um: 1.0,
            handle_noise_um: 0.5,
            motor_increments_per_rev: 2000.0,
        }
    }
}

impl Sensors {
    /// RMS error of the measured `phi_h`, rad: noise and the resolution's uniform
    /// rounding error (`q / sqrt 12`), over the winch radius.
    pub fn handle_rms_rad(&self, plant: &SeaPlant) -> f64 {
        let q = self.handle_resolution_um;
        (self.handle_noise_um.powi(2) + q * q / 12.0).sqrt() * 1e-6 / plant.winch_radius_m
    }

    /// RMS error of the measured winch angle `phi_m`, rad: one increment's rounding
    /// error through the gear.
    pub fn motor_rms_rad(&self, plant: &SeaPlant) -> f64 {
        let q = 2.0 * std::f64::consts::PI / (self.motor_increments_per_rev * plant.gear_ratio);
        q / 12f64.sqrt()
    }

    /// Why these values cannot be used, naming the key; `None` when they can.
    pub fn problem(&self) -> Option<String> {
        for (key, v, min) in [
            ("handle_resolution_um", self.handle_resolution_um, 0.0),
            ("handle_noise_um", self.handle_noise_um, 0.0),
            (
                "motor_increments_per_rev",
                self.motor_increments_per_rev,
                1.0,
            ),
        ] {
            if !(v.is_finite() && v >= min) {
                return Some(format!(
                    "[command_noise.sensors] {key} must be a number >= {min}, got {v}"
                ));
            }
        }
        None
    }
}

/// What the sensors do to the command through the sampled loop.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CommandNoise {
    /// RMS of `omega_d` from the sensors, rad/s.
    pub u_rms_rad_s: f64,
    /// RMS of the change of `omega_d` from one cycle to the next, rad/s.
    pub du_rms_rad_s: f64,
    /// Of which the handle encoder alone, rad/s.
    pub du_rms_handle_rad_s: f64,
}

/// The sampled loop with the two measurement errors as inputs: inputs
/// `[e_phi_h, e_phi_m]` (rad), output `omega_d` (rad/s).
fn noise_loop(
    plant: &SeaPlant,
    k: &DiscreteController,
    zd_ratio: f64,
) -> Result<StateSpace, InterconnectError> {
    let path = sampled_path(plant, k.dt_s(), k.delay_samples)?;
    let p = generalized_plant_with(&path, plant.ks_nm_per_rad, zd_ratio);
    // Insert the two noise inputs before u (the LFT closes the last input). They enter
    // only the measurements: phi_h read as phi_h + e_h gives tau_h_meas = tau_h - Ks e_h
    // and tau_d_meas = tau_d - Zd e_h; phi_m read as phi_m + e_m gives Ks e_m on tau_h.
    let (ks, zd) = (plant.ks_nm_per_rad, zd_ratio * plant.ks_nm_per_rad);
    let n = p.order();
    let mut b = DMatrix::zeros(n, 6);
    let mut d = DMatrix::zeros(5, 6);
    for j in 0..3 {
        b.set_column(j, &p.b.column(j));
        d.set_column(j, &p.d.column(j));
    }
    b.set_column(5, &p.b.column(3));
    d.set_column(5, &p.d.column(3));
    // Rows: tau_h, e, u (true signals: untouched), y = tau_h_meas, e_m = tau_d_meas - y.
    d[(3, 3)] = -ks;
    d[(4, 3)] = ks - zd;
    d[(3, 4)] = ks;
    d[(4, 4)] = -ks;
    let p = StateSpace {
        a: p.a.clone(),
        b,
        c: p.c.clone(),
        d,
        domain: p.domain,
    };
    let cl = p.lft_lower(&k.realize()?, 2, 1)?;
    Ok(cl.subsystem(&[2], &[3, 4]))
}

/// The sensors' effect on the command of `k` on `plant` at `zd_ratio`: discrete H2
/// norms of the loop from the two measurement errors, each white with the RMS of
/// [`Sensors`]. `None` when the sampled loop is unstable (the noise then grows).
pub fn command_noise(
    plant: &SeaPlant,
    k: &DiscreteController,
    zd_ratio: f64,
    sensors: &Sensors,
) -> Result<Option<CommandNoise>, InterconnectError> {
    let sys = noise_loop(plant, k, zd_ratio)?;
    if sys.spectral_abscissa() >= 1.0 {
        return Ok(None);
    }
    let sigma = [sensors.handle_rms_rad(plant), sensors.motor_rms_rad(plant)];
    let mut scaled = sys.clone();
    for (j, s) in sigma.iter().enumerate() {
        scaled.b.column_mut(j).scale_mut(*s);
        scaled.d.column_mut(j).scale_mut(*s);
    }
    let change = difference(k.dt_s());
    let du = scaled.series(&change)?;
    let du_handle = scaled.subsystem(&[0], &[0]).series(&change)?;
    let u_rms = h2_norm_discrete(&scaled);
    let du_rms = h2_norm_discrete(&du);
    let du_h = h2_norm_discrete(&du_handle);
    Ok(match (u_rms, du_rms, du_h) {
        (Some(u_rms_rad_s), Some(du_rms_rad_s), Some(du_rms_handle_rad_s)) => Some(CommandNoise {
            u_rms_rad_s,
            du_rms_rad_s,
            du_rms_handle_rad_s,
        }),
        _ => None,
    })
}

/// `1 - z^-1`: the change from the previous sample.
fn difference(dt_s: f64) -> StateSpace {
    StateSpace {
        a: DMatrix::zeros(1, 1),
        b: DMatrix::from_element(1, 1, 1.0),
        c: DMatrix::from_element(1, 1, -1.0),
        d: DMatrix::from_element(1, 1, 1.0),
        domain: Domain::Discrete { dt_s },
    }
}

/// The discrete H2 norm `sqrt(trace(C P C' + D D'))`, `P = A P A' + B B'`: the RMS of
/// the output for unit white inputs, one sample each. `None` when the system is not
/// stable or the Lyapunov equation is singular. Solved as the linear system
/// `(I - A kron A) vec P = vec(B B')` (the loop's order is at most a few tens).
pub fn h2_norm_discrete(sys: &StateSpace) -> Option<f64> {
    let n = sys.order();
    let dd = (&sys.d * sys.d.transpose()).trace();
    if n == 0 {
        return Some(dd.sqrt());
    }
    if sys.spectral_abscissa() >= 1.0 {
        return None;
    }
    let a = &sys.a;
    let kron = a.kronecker(a);
    let lhs = DMatrix::<f64>::identity(n * n, n * n) - kron;
    let q = &sys.b * sys.b.transpose();
    let rhs = nalgebra::DVector::from_column_slice(q.as_slice());
    let vec_p = lhs.lu().solve(&rhs)?;
    let p = DMatrix::from_column_slice(n, n, vec_p.as_slice());
    let v = (&sys.c * p * sys.c.transpose()).trace() + dd;
    (v.is_finite() && v >= 0.0).then(|| v.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Controller;
    use crate::rng::SplitMix64;

    fn paper_controller() -> Controller {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../controllers/paper-hinf-0.6.toml"
        );
        Controller::from_file(std::path::Path::new(path)).unwrap()
    }

    #[test]
    fn h2_of_a_first_order_lag_is_its_closed_form() {
        // y[k+1] = a y[k] + u[k]: the output variance for unit white u is 1 / (1 - a^2)
        // (the geometric series of the impulse response a^k, k >= 1, squared).
        let a = 0.9;
        let sys = StateSpace {
            a: DMatrix::from_element(1, 1, a),
            b: DMatrix::from_element(1, 1, 1.0),
            c: DMatrix::from_element(1, 1, 1.0),
            d: DMatrix::zeros(1, 1),
            domain: Domain::Discrete { dt_s: 1e-3 },
        };
        let h2 = h2_norm_discrete(&sys).unwrap();
        assert!((h2 - (1.0 / (1.0 - a * a)).sqrt()).abs() < 1e-12, "{h2}");
        let unstable = StateSpace {
            a: DMatrix::from_element(1, 1, 1.01),
            ..sys
        };
        assert!(h2_norm_discrete(&unstable).is_none());
    }

    /// The command noise of the paper's controller against a time-domain simulation of
    /// the same sampled loop, driven by Gaussian noise of the sensors' RMS on each
    /// input: the two routes share only the loop's realization.
    #[test]
    fn command_noise_matches_a_simulation_of_the_loop() {
        let plant = SeaPlant::default();
        let k = paper_controller().discrete_at(1000.0);
        let sensors = Sensors::default();
        let cn = command_noise(&plant, &k, 0.6, &sensors).unwrap().unwrap();
        let sys = noise_loop(&plant, &k, 0.6).unwrap();
        let sigma = [
            sensors.handle_rms_rad(&plant),
            sensors.motor_rms_rad(&plant),
        ];
        let mut rng = SplitMix64::new(7);
        let mut x = nalgebra::DVector::zeros(sys.order());
        let (mut prev, mut sum_u2, mut sum_du2) = (0.0, 0.0, 0.0);
        let (settle, n) = (20_000, 400_000);
        for i in 0..settle + n {
            let w = nalgebra::DVector::from_vec(vec![
                sigma[0] * rng.gaussian(),
                sigma[1] * rng.gaussian(),
            ]);
            let u = (&sys.c * &x + &sys.d * &w)[0];
            x = &sys.a * &x + &sys.b * &w;
            if i >= settle {
                sum_u2 += u * u;
                sum_du2 += (u - prev) * (u - prev);
            }
            prev = u;
        }
        let (u_rms, du_rms) = ((sum_u2 / n as f64).sqrt(), (sum_du2 / n as f64).sqrt());
        // 400,000 samples: the RMS estimates are within about 1 % (the noise is
        // correlated over the loop's settling time, a few ms).
        assert!(
            (u_rms / cn.u_rms_rad_s - 1.0).abs() < 0.03,
            "{u_rms} vs {cn:?}"
        );
        assert!(
            (du_rms / cn.du_rms_rad_s - 1.0).abs() < 0.03,
            "{du_rms} vs {cn:?}"
        );
        assert!(cn.du_rms_handle_rad_s <= cn.du_rms_rad_s);
    }

    #[test]
    fn variant_scales_gain_and_speed() {
        let plant = SeaPlant::default();
        let v = PlantVariant {
            gain: 1.25,
            speed: 0.8,
            spring: 1.25,
            delay_samples: 2,
        };
        let p = v.apply(&plant);
        assert_eq!(p.ks_nm_per_rad, plant.ks_nm_per_rad);
        assert_eq!(v.felt_damping_limit(1.0), 0.8);
        // G1'(j w) = g G1(j w / a).
        let w = 37.0;
        let s = num_complex::Complex64::new(0.0, w);
        let want = plant.g1.eval(s / 0.8) * 1.25;
        assert!((p.g1.eval(s) - want).norm() < 1e-12 * want.norm());
    }

    #[test]
    fn family_grids_cover_the_box() {
        let f = PlantFamily::default();
        assert!(f.problem().is_none());
        let v = f.vertices();
        assert_eq!(v.len(), 10);
        assert!(
            v.iter()
                .any(|p| p.gain == 1.25 && p.speed == 0.8 && p.delay_samples == 2)
        );
        assert!(v.iter().all(|p| p.spring == 1.25));
        let d = f.dense();
        assert_eq!(d.len(), 7 * 7 * 2);
        assert!(d.iter().all(|p| (0.8..=1.25 + 1e-12).contains(&p.gain)));
        let bad = PlantFamily {
            delays_samples: vec![0],
            ..f
        };
        assert!(bad.problem().unwrap().contains("delays_samples"));
    }

    /// The paper's printed 0.6 Ks controller at 1 kHz: nominal deficit 0.574 N s/m (see
    /// `sampled`), more with two samples of delay; the family's worst plant is at least
    /// as bad as the nominal one.
    #[test]
    fn family_check_finds_a_plant_worse_than_nominal() {
        let plant = SeaPlant::default();
        let k = paper_controller().discrete_at(1000.0);
        let nominal = check_family(&plant, &k, 0.6, &[PlantVariant::NOMINAL], 1.0, 2000).unwrap();
        assert!((nominal.worst_report.b_def_n_s_per_m - 0.5741).abs() < 2e-3);
        let f = check_family(&plant, &k, 0.6, &PlantFamily::default().dense(), 1.0, 2000).unwrap();
        assert_eq!(f.plants, 98);
        assert!(f.worst_report.b_def_n_s_per_m > nominal.worst_report.b_def_n_s_per_m);
        assert_eq!(f.worst.delay_samples, 2);
    }
}
