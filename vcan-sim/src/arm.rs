//! The hand as an impedance: the handle coupled to a passive arm (mass, damping,
//! stiffness to a moving reference), integrated at the physics step together with the
//! SEA, and the energy the actuator delivers to it.
//!
//! In handle coordinates (`x = r phi_h`, m; README, Conventions), with the reference
//! `x_ref(t) = r phi_ref(t)` following the scenario's motion (`--motion`):
//!
//! ```text
//! m x'' = -b x' - k (x - x_ref) + F,    F = tau_h / r,    tau_h = Ks (phi_m - x / r)
//! ```
//!
//! `F` (N) is the force the cable exerts on the handle: `tau_h` is the torque on the
//! hand, positive in the direction of positive `phi_h` (the spring pulls the handle
//! towards the winch angle `phi_m`). The drive's velocity loop is not loaded by the
//! hand (the paper's plant, eq. 1: `tau_h = -Ks phi_h + G1 (u + d)`, `G1` identified
//! with the hand still), so the arm is driven by the winch angle and the reference and
//! does not act back on the motor except through the controller.
//!
//! With `Ks_x = Ks / r^2` (N/m) the arm is the linear system
//! `z' = A z + B f`, `z = [x, x']`, `A = [[0, 1], [-(k + Ks_x)/m, -b/m]]`, `B = [0, 1/m]`,
//! driven by `f(t) = k x_ref(t) + (Ks / r) phi_m(t)` (N). Between two samples `f` is taken
//! linear (a first-order hold on the winch angle and the reference, both known at both
//! ends of the period when the arm steps), and the step is the exact discretization of
//! that: `z[k+1] = Phi z[k] + (G0 - G1) f[k] + G1 f[k+1]` with `Phi = e^{A h}`,
//! `G0 = int_0^h e^{A s} ds B` and `G1 = int_0^h e^{A s} (h - s)/h ds B`, read off the
//! exponential of the augmented matrix `[[A h, B h, 0], [0, 0, 1], [0, 0, 0]]`. A step
//! does not allocate.
//!
//! The energy the actuator delivers to the hand is `E(t) = int_0^t F x' dt` (J; positive:
//! the actuator did work on the hand), by the trapezoidal rule on the samples. A passive
//! actuator (`Z` of eq. 3 positive real) delivers at most what it has stored: `E` stays
//! bounded however long the run. An actuator whose sampled loop needs more damping
//! than the arm has (`b_def > b`, `sea_synth::sampled`) can feed an oscillation of the
//! coupled system, and `E` and the handle velocity grow.

use std::fmt;
use std::str::FromStr;

use nalgebra::{DMatrix, Matrix2, Vector2};
use serde::Serialize;

use crate::motion::MotionError;

const ARM_FORMS: &str = "MASS_KG:DAMPING_N_S_PER_M:STIFFNESS_N_PER_M, e.g. 1.0:1.0:200";

/// A passive arm at the handle: `m x'' = -b x' - k (x - x_ref) + F`.
///
/// Human ranges (what a hand and forearm holding a handle present; see README,
/// `vcan-sim`): mass 0.5-2 kg, damping 2-20 N s/m, stiffness 50-500 N/m; the rig file's
/// `min_env_damping` (1.0 N s/m) is the least damping the rig relies on, below the
/// human range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Arm {
    /// Mass `m`, kg (> 0).
    pub mass_kg: f64,
    /// Damping `b`, N s/m (>= 0).
    pub damping_n_s_per_m: f64,
    /// Stiffness `k` to the reference, N/m (>= 0).
    pub stiffness_n_per_m: f64,
}

impl Arm {
    /// Checks the parameters: a positive finite mass, finite non-negative damping and
    /// stiffness. The message names the parameter.
    pub fn check(&self) -> Result<(), String> {
        if !(self.mass_kg.is_finite() && self.mass_kg > 0.0) {
            return Err(format!(
                "the arm's mass must be a number > 0 kg, got {}",
                self.mass_kg
            ));
        }
        for (what, unit, v) in [
            ("damping", "N s/m", self.damping_n_s_per_m),
            ("stiffness", "N/m", self.stiffness_n_per_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!(
                    "the arm's {what} must be a number >= 0 {unit}, got {v}"
                ));
            }
        }
        Ok(())
    }
}

impl FromStr for Arm {
    type Err = MotionError;

    /// `MASS_KG:DAMPING_N_S_PER_M:STIFFNESS_N_PER_M`.
    fn from_str(s: &str) -> Result<Self, MotionError> {
        let syntax = |reason: String| MotionError::Syntax {
            what: "arm",
            text: s.to_string(),
            reason,
            expected: ARM_FORMS,
        };
        let v = s
            .split(':')
            .map(|p| {
                p.trim()
                    .parse::<f64>()
                    .map_err(|_| syntax(format!("`{p}` is not a number")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let [m, b, k] = v[..] else {
            return Err(syntax(format!("{} number(s) instead of 3", v.len())));
        };
        let arm = Arm {
            mass_kg: m,
            damping_n_s_per_m: b,
            stiffness_n_per_m: k,
        };
        arm.check().map_err(syntax)?;
        Ok(arm)
    }
}

impl fmt::Display for Arm {
    /// The form [`Arm::from_str`] reads.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}:{}:{}",
            self.mass_kg, self.damping_n_s_per_m, self.stiffness_n_per_m
        )
    }
}

/// One second of motion time of a run with the arm (the last one may be shorter).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HandSecond {
    /// Motion time at its start, s.
    pub start_s: f64,
    /// Its length, s (1 but for the last).
    pub duration_s: f64,
    /// Energy the actuator delivered to the hand in it, J.
    pub energy_j: f64,
    /// RMS handle velocity `x'` over it, m/s.
    pub rms_velocity_m_s: f64,
}

/// The hand's side of a run with the arm (motion time, from the first step in
/// Operation enabled to the end).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HandReport {
    /// The arm.
    pub arm: Arm,
    /// `E = int F x' dt` at the end, J (positive: the actuator did work on the hand).
    pub energy_j: f64,
    /// Largest `E(t)`, J.
    pub max_energy_j: f64,
    /// When it was reached, s of motion time.
    pub max_energy_at_s: f64,
    /// Smallest `E(t)`, J (negative: the hand did work on the actuator).
    pub min_energy_j: f64,
    /// Largest `|x - x_ref|`, m.
    pub max_abs_deviation_m: f64,
    /// Largest `|x'|`, m/s.
    pub max_abs_velocity_m_s: f64,
    /// Each second of motion time.
    pub seconds: Vec<HandSecond>,
}

impl HandReport {
    /// The run's first second and its last second of `duration_s` (the second that ends
    /// at `duration_s`, or the last one simulated when the run ended sooner, as after a
    /// fault): the two figures a growth criterion compares.
    pub fn first_and_last(&self, duration_s: f64) -> Option<(HandSecond, HandSecond)> {
        let first = *self.seconds.first()?;
        let want = (duration_s.floor() as usize).max(1) - 1;
        let whole: Vec<&HandSecond> = self
            .seconds
            .iter()
            .filter(|s| s.duration_s >= 0.999)
            .collect();
        let last = self
            .seconds
            .get(want)
            .filter(|s| s.duration_s >= 0.999)
            .or_else(|| whole.last().copied())
            .copied()
            .unwrap_or(first);
        Some((first, last))
    }

    /// RMS handle velocity in the last second over that in the first (see
    /// [`HandReport::first_and_last`]): above 1, the motion grew.
    pub fn velocity_growth(&self, duration_s: f64) -> Option<f64> {
        let (a, b) = self.first_and_last(duration_s)?;
        Some(b.rms_velocity_m_s / a.rms_velocity_m_s)
    }
}

/// The arm's state and its exact step (see the module docs).
#[derive(Debug, Clone)]
pub struct ArmDynamics {
    arm: Arm,
    /// `Ks`, Nm/rad, and the winch radius `r`, m.
    ks: f64,
    r: f64,
    dt_s: f64,
    phi: Matrix2<f64>,
    g0_minus_g1: Vector2<f64>,
    g1: Vector2<f64>,
    /// `[x, x']` at the last sample.
    z: Vector2<f64>,
    /// `f = k x_ref + (Ks / r) phi_m` at the last sample, N.
    f_last: f64,
    /// `F x'` at the last sample, W.
    power_last: f64,
    energy_j: f64,
    max_energy_j: f64,
    max_energy_at_s: f64,
    min_energy_j: f64,
    max_abs_deviation_m: f64,
    max_abs_velocity_m_s: f64,
    seconds: Vec<HandSecond>,
    /// The second being accumulated: its index, energy at its start, sum of `x'^2`,
    /// samples.
    current: Option<(u64, f64, f64, u64)>,
}

impl ArmDynamics {
    /// The arm at rest at equilibrium with the winch at `phi_m_rad` and the reference
    /// at `phi_ref_rad`, for the plant's `Ks` and winch radius `r`, stepped at `dt_s`.
    pub fn new(
        arm: Arm,
        ks_nm_per_rad: f64,
        winch_radius_m: f64,
        dt_s: f64,
        phi_m_rad: f64,
        phi_ref_rad: f64,
    ) -> Result<Self, String> {
        arm.check()?;
        let (m, b, k) = (arm.mass_kg, arm.damping_n_s_per_m, arm.stiffness_n_per_m);
        let (ks, r, h) = (ks_nm_per_rad, winch_radius_m, dt_s);
        let ks_x = ks / (r * r);
        // The augmented matrix [[A h, B h, 0], [0, 0, 1], [0, 0, 0]].
        let mut aug = DMatrix::<f64>::zeros(4, 4);
        aug[(0, 1)] = h;
        aug[(1, 0)] = -(k + ks_x) / m * h;
        aug[(1, 1)] = -b / m * h;
        aug[(1, 2)] = h / m;
        aug[(2, 3)] = 1.0;
        let e = aug.exp();
        if e.iter().any(|v| !v.is_finite()) {
            return Err(format!("cannot discretize the arm {arm} at {dt_s} s"));
        }
        let phi = Matrix2::new(e[(0, 0)], e[(0, 1)], e[(1, 0)], e[(1, 1)]);
        let g0 = Vector2::new(e[(0, 2)], e[(1, 2)]);
        let g1 = Vector2::new(e[(0, 3)], e[(1, 3)]);
        let f = k * r * phi_ref_rad + ks / r * phi_m_rad;
        let x0 = f / (k + ks_x);
        Ok(Self {
            arm,
            ks,
            r,
            dt_s,
            phi,
            g0_minus_g1: g0 - g1,
            g1,
            z: Vector2::new(x0, 0.0),
            f_last: f,
            power_last: 0.0,
            energy_j: 0.0,
            max_energy_j: 0.0,
            max_energy_at_s: 0.0,
            min_energy_j: 0.0,
            max_abs_deviation_m: 0.0,
            max_abs_velocity_m_s: 0.0,
            // An hour of seconds: no allocation in the steps of a run up to that long.
            seconds: Vec::with_capacity(3600),
            current: None,
        })
    }

    /// The handle angle `phi_h = x / r` at the last sample, rad.
    pub fn phi_h_rad(&self) -> f64 {
        self.z[0] / self.r
    }

    /// The handle velocity `x'` at the last sample, m/s.
    pub fn velocity_m_s(&self) -> f64 {
        self.z[1]
    }

    /// The force on the handle `F = tau_h / r = Ks (phi_m - x/r) / r` for the winch at
    /// `phi_m_rad`, N.
    pub fn force_n(&self, phi_m_rad: f64) -> f64 {
        self.ks * (phi_m_rad - self.phi_h_rad()) / self.r
    }

    /// Advances one period to the sample where the winch is at `phi_m_rad` and the
    /// reference at `phi_ref_rad`; returns the new handle angle, rad. The energy
    /// `E += h/2 (F x'[k] + F x'[k+1])` is counted when `motion_t_s` is `Some` (the
    /// motion time of the new sample, > 0), and so are the statistics.
    pub fn step(&mut self, phi_m_rad: f64, phi_ref_rad: f64, motion_t_s: Option<f64>) -> f64 {
        let k = self.arm.stiffness_n_per_m;
        let f = k * self.r * phi_ref_rad + self.ks / self.r * phi_m_rad;
        self.z = self.phi * self.z + self.g0_minus_g1 * self.f_last + self.g1 * f;
        self.f_last = f;
        let v = self.z[1];
        let power = self.force_n(phi_m_rad) * v;
        if let Some(t) = motion_t_s {
            // The interval ending at the sample at t belongs to the second [n, n + 1)
            // with n = ceil(t) - 1: the sample at t = 1 s closes the first second.
            let n = ((t - 0.5 * self.dt_s).max(0.0)).floor() as u64;
            if self.current.is_some_and(|(i, ..)| i != n) {
                self.close_second();
            }
            if self.current.is_none() {
                self.current = Some((n, self.energy_j, 0.0, 0));
            }
            self.energy_j += 0.5 * self.dt_s * (self.power_last + power);
            if self.energy_j > self.max_energy_j {
                self.max_energy_j = self.energy_j;
                self.max_energy_at_s = t;
            }
            self.min_energy_j = self.min_energy_j.min(self.energy_j);
            let dev = (self.z[0] - self.r * phi_ref_rad).abs();
            self.max_abs_deviation_m = self.max_abs_deviation_m.max(dev);
            self.max_abs_velocity_m_s = self.max_abs_velocity_m_s.max(v.abs());
            if let Some((_, _, sum_v2, samples)) = &mut self.current {
                *sum_v2 += v * v;
                *samples += 1;
            }
        }
        self.power_last = power;
        self.phi_h_rad()
    }

    /// Ends the second being accumulated (its energy up to the last sample).
    fn close_second(&mut self) {
        if let Some((i, e0, sum_v2, samples)) = self.current.take()
            && samples > 0
        {
            self.seconds.push(HandSecond {
                start_s: i as f64,
                duration_s: samples as f64 * self.dt_s,
                energy_j: self.energy_j - e0,
                rms_velocity_m_s: (sum_v2 / samples as f64).sqrt(),
            });
        }
    }

    /// The report so far (the second being accumulated included as a shorter last one).
    pub fn report(&self) -> HandReport {
        let mut done = self.clone();
        done.close_second();
        HandReport {
            arm: self.arm,
            energy_j: self.energy_j,
            max_energy_j: self.max_energy_j,
            max_energy_at_s: self.max_energy_at_s,
            min_energy_j: self.min_energy_j,
            max_abs_deviation_m: self.max_abs_deviation_m,
            max_abs_velocity_m_s: self.max_abs_velocity_m_s,
            seconds: done.seconds,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const KS: f64 = 0.0484;
    const R: f64 = 0.00725;

    #[test]
    fn parses_and_refuses_arms() {
        let a: Arm = "1.0:2.5:200".parse().unwrap();
        assert_eq!(
            a,
            Arm {
                mass_kg: 1.0,
                damping_n_s_per_m: 2.5,
                stiffness_n_per_m: 200.0
            }
        );
        assert_eq!(a.to_string().parse::<Arm>().unwrap(), a);
        for (text, want) in [
            ("1:2", "2 number(s) instead of 3"),
            ("0:1:1", "mass must be a number > 0 kg"),
            ("1:-1:1", "damping must be a number >= 0 N s/m"),
            ("1:1:x", "`x` is not a number"),
            ("1:1:inf", "stiffness must be a number >= 0 N/m"),
        ] {
            let e = text.parse::<Arm>().unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("MASS_KG"), "{text}: {e}");
        }
    }

    /// With the winch held still and no reference the arm is a damped oscillator on
    /// `k + Ks/r^2`: the exact step matches the closed form, and the energy the winch
    /// delivers is minus the work of the spring's deflection, `-(Ks_x/2)(x^2 - x0^2)`.
    #[test]
    fn the_step_is_exact_for_a_free_oscillation_and_counts_the_springs_work() {
        let arm = Arm {
            mass_kg: 1.0,
            damping_n_s_per_m: 2.0,
            stiffness_n_per_m: 100.0,
        };
        let dt = 1e-3;
        // The winch at 0.01 rad, the reference at 0: released from x = 0 (not at rest).
        let mut a = ArmDynamics::new(arm, KS, R, dt, 0.0, 0.0).unwrap();
        let ks_x = KS / (R * R);
        let (m, b, k) = (1.0, 2.0, 100.0);
        let wn = ((k + ks_x) / m).sqrt();
        let zeta = b / (2.0 * (m * (k + ks_x)).sqrt());
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let phi_m = 0.01;
        let x_eq = KS / R * phi_m / (k + ks_x);
        // The first step ramps the winch from 0 to 0.01 rad (first-order hold): start
        // the comparison from the state after it.
        a.step(phi_m, 0.0, Some(dt));
        let (x1, v1) = (a.z[0] - x_eq, a.z[1]);
        let (e0, x0) = (a.energy_j, a.z[0]);
        for n in 1..=500 {
            a.step(phi_m, 0.0, Some(dt * (n + 1) as f64));
            let t = n as f64 * dt;
            let decay = (-zeta * wn * t).exp();
            let want =
                x_eq + decay * (x1 * (wd * t).cos() + (v1 + zeta * wn * x1) / wd * (wd * t).sin());
            assert!((a.z[0] - want).abs() < 1e-12, "n={n}: {} vs {want}", a.z[0]);
        }
        // F = Ks (phi_m - x/r)/r: its work is the spring's potential energy released.
        let spring = |x: f64| 0.5 * ks_x * (x - KS / R * phi_m / ks_x).powi(2);
        let want = spring(x0) - spring(a.z[0]);
        let got = a.energy_j - e0;
        assert!(
            (got - want).abs() < 1e-3 * want.abs().max(1e-9),
            "{got} vs {want}"
        );
    }

    #[test]
    fn the_report_splits_the_run_into_seconds() {
        let arm = Arm {
            mass_kg: 1.0,
            damping_n_s_per_m: 5.0,
            stiffness_n_per_m: 200.0,
        };
        let dt = 1e-3;
        let mut a = ArmDynamics::new(arm, KS, R, dt, 0.0, 0.0).unwrap();
        for n in 1..=2500 {
            let t = n as f64 * dt;
            a.step(0.0, 0.3 * (std::f64::consts::TAU * t).sin(), Some(t));
        }
        let r = a.report();
        assert_eq!(r.seconds.len(), 3);
        assert_eq!(
            r.seconds.iter().map(|s| s.start_s).collect::<Vec<_>>(),
            [0.0, 1.0, 2.0]
        );
        assert!((r.seconds[0].duration_s - 1.0).abs() < 1e-9);
        assert!((r.seconds[2].duration_s - 0.5).abs() < 1e-9);
        let sum: f64 = r.seconds.iter().map(|s| s.energy_j).sum();
        assert!((sum - r.energy_j).abs() < 1e-12, "{sum} vs {}", r.energy_j);
        assert!(r.min_energy_j <= r.energy_j && r.energy_j <= r.max_energy_j);
        // A still winch against a hand driven by its reference: the cable spring is a
        // passive element; it returns what it stored, no more.
        assert!(r.max_energy_j < 0.5 * KS * (0.3f64).powi(2), "{r:?}");
        let (first, last) = r.first_and_last(2.0).unwrap();
        assert_eq!((first.start_s, last.start_s), (0.0, 1.0));
        let (_, last) = r.first_and_last(10.0).unwrap();
        assert_eq!(last.start_s, 1.0, "the last whole second simulated");
    }
}
