//! The rig's mechanics: the drive's velocity loop, an optional gear backlash and the
//! springs, in the paper's conventions (README, Conventions).
//!
//! The paper identifies `G1(s) = tau_h / omega_d` with the hand held still (eq. 15):
//! `tau_h = Ks phi_m` then, so the winch angle is `phi_m = G1/Ks omega_d`. Its
//! denominator has one slow real pole `-p` (p = 0.2394 for the paper's rig), which is
//! the identified drive's integrator smeared by the fit; the simulator models the drive
//! as a true position integrator, `phi_m(s) = V(s)/s (omega_d + d)` with
//! `V(s) = G1(s) (s + p) / Ks` (`V(0) = -0.995`), so a constant command turns the winch
//! at a constant rate, as a velocity-controlled motor does. `p` is found from `G1`'s
//! denominator and deflated from it exactly, leaving `V` with the remaining poles.
//!
//! The command is piecewise constant between SYNCs, so `V(s)/s` is stepped by its exact
//! zero-order-hold discretization: with the hand still, the sampled torque is the ZOH
//! discretization of `G1(s) (s + p)/s`, the model `sea_synth::sampled` analyses with
//! `(s + p)/s` in place of 1 (within `p/w` above a few rad/s).
//!
//! Backlash (`--backlash`, the gap between the motor output shaft and the winch of the
//! paper's Section 5) is a dead band on the integrated angle: the winch follows the
//! motor only once the gap is taken up. The drive reports its position 0x6064 from the
//! winch side (`phi_m` after the gap: a load-side encoder, as the paper's "detected by
//! the position encoder"), so the driver's `Ks (phi_m - phi_h)` is the spring torque and
//! its controller sees the gap as short oscillations of the command at each reversal;
//! its velocity 0x606C is the motor's own (the velocity loop's feedback, before the
//! gap), so a motor that still turns while the winch rests in the gap is not at
//! standstill.
//!
//! With the power stage off (CiA 402 Switch on disabled, Ready to switch on, Switched
//! on, Fault) nothing drives the motor: it coasts on the plant's own friction
//! ([`Mechanics::coast`]), a first-order decay of the winch rate with the time
//! constant of [`DriveModel::coast_time_constant_s`], instead of following `V(s)` to a
//! zero command.

use nalgebra::{DMatrix, DVector};
use sea_synth::lti::{Discretization, Domain, StateSpace, TransferFunction, poly_mul};
use sea_synth::plant::SeaPlant;

/// Why the plant cannot be simulated.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PhysicsError {
    /// `G1` has no real pole to read as the drive's integrator.
    #[error(
        "G1's denominator {den:?} has no real root, so the drive cannot be split into V(s)/s; give a plant file whose G1 has a slow real pole (the paper's: -0.2394)"
    )]
    NoRealPole {
        /// Denominator coefficients.
        den: Vec<f64>,
    },
    /// `G1` is not strictly proper, or `Ks` or the period is unusable.
    #[error("cannot discretize the drive model: {0}")]
    Model(String),
    /// The roots of `G1`'s denominator could not be computed (a NaN or infinite
    /// coefficient, or the bounded eigenvalue iteration did not converge).
    #[error("cannot find the poles of G1 (denominator {den:?}): {error}")]
    Roots {
        /// Denominator coefficients (monic).
        den: Vec<f64>,
        /// Why.
        error: sea_synth::lti::EigenError,
    },
}

/// Pieces of the drive model derived from `G1`.
#[derive(Debug, Clone, PartialEq)]
pub struct DriveModel {
    /// `p`: minus the real pole of `G1` nearest zero, 1/s.
    pub p: f64,
    /// `V(s) = G1(s) (s + p) / Ks`, the velocity loop from command to winch rate.
    pub v: TransferFunction,
}

impl DriveModel {
    /// Splits `G1` of `plant` into `V(s)/s`.
    pub fn new(plant: &SeaPlant) -> Result<Self, PhysicsError> {
        let den = &plant.g1.den;
        let lead = den[0];
        let den: Vec<f64> = den.iter().map(|c| c / lead).collect();
        let num: Vec<f64> = plant.g1.num.iter().map(|c| c / lead).collect();
        let root = real_roots(&den)?
            .into_iter()
            .min_by(|a, b| a.abs().total_cmp(&b.abs()))
            .ok_or_else(|| PhysicsError::NoRealPole { den: den.clone() })?;
        // Synthetic division by (s - root); the remainder is the root's residual, ~0.
        let mut q = Vec::with_capacity(den.len() - 1);
        let mut acc = 0.0;
        for &c in &den[..den.len() - 1] {
            acc = acc * root + c;
            q.push(acc);
        }
        let ks = plant.ks_nm_per_rad;
        let num_v: Vec<f64> = num.iter().map(|c| c / ks).collect();
        let v = TransferFunction::new(&num_v, &q, Domain::Continuous)
            .map_err(|e| PhysicsError::Model(e.to_string()))?;
        Ok(Self { p: -root, v })
    }

    /// `V(0)`, winch rad/s per rad/s of command at steady state.
    pub fn dc_gain(&self) -> f64 {
        self.v.num.last().copied().unwrap_or(0.0) / self.v.den.last().copied().unwrap_or(1.0)
    }

    /// The time constant with which the unpowered motor coasts down, s: `J / b` of the
    /// mechanics inside the paper's velocity loop.
    ///
    /// Assumption (the paper identifies only the closed loop): `V(s)` is a PI velocity
    /// controller `Kp + Ki/s` around a torque-driven motor `1/(J s + b)`, read through a
    /// sensor gain `k`: `V(s) = k (Kp s + Ki) / (J s^2 + (b + Kp) s + Ki)`. With `V`
    /// written `(n1 s + n0) / (s^2 + a1 s + a0)`, `k = V(0) = n0/a0`, `Kp/J = n1/k` and
    /// `b/J = a1 - n1/k`. For the paper's `G1`: `a1 = 81.40`, `n1/k = 2.21`, so
    /// `b/J = 79.2 /s` and the motor coasts with `J/b = 12.6 ms`. The viscous term `b`
    /// the fit gives may include back-EMF damping (a voltage-driven inner loop), which
    /// open windings do not have: a real motor coasts at least this long. A `V` of
    /// another shape falls back to the slowest time constant of its poles (an error
    /// where they cannot be computed).
    pub fn coast_time_constant_s(&self) -> Result<f64, PhysicsError> {
        let (num, den) = (&self.v.num, &self.v.den);
        if den.len() == 3 && num.len() <= 2 {
            let (lead, a1, a0) = (den[0], den[1] / den[0], den[2] / den[0]);
            let n0 = num[num.len() - 1] / lead;
            let n1 = if num.len() == 2 { num[0] / lead } else { 0.0 };
            let k = n0 / a0;
            let b_over_j = a1 - n1 / k;
            if k.is_finite() && b_over_j.is_finite() && b_over_j > 0.0 {
                return Ok(1.0 / b_over_j);
            }
        }
        let monic: Vec<f64> = den.iter().map(|c| c / den[0]).collect();
        Ok(roots(&monic)?
            .iter()
            .filter(|z| z.re < 0.0)
            .map(|z| -1.0 / z.re)
            .fold(0.0, f64::max))
    }

    /// `V(s)/s` as a continuous state space with outputs `[phi_m, d phi_m/dt]`.
    pub fn state_space(&self) -> Result<StateSpace, PhysicsError> {
        let model = |e: String| PhysicsError::Model(e);
        let integ = TransferFunction::new(
            &self.v.num,
            &poly_mul(&self.v.den, &[1.0, 0.0]),
            Domain::Continuous,
        )
        .map_err(|e| model(e.to_string()))?;
        let ss = integ.to_state_space().map_err(|e| model(e.to_string()))?;
        // phi_m = C x (V/s is strictly proper), so its rate is C A x + C B u.
        let mut c = DMatrix::zeros(2, ss.order());
        c.row_mut(0).copy_from(&ss.c.row(0));
        c.row_mut(1).copy_from(&(&ss.c * &ss.a).row(0));
        let mut d = DMatrix::zeros(2, 1);
        d[(1, 0)] = (&ss.c * &ss.b)[(0, 0)];
        StateSpace::new(ss.a, ss.b, c, d, Domain::Continuous).map_err(|e| model(e.to_string()))
    }
}

/// The roots of a monic polynomial (highest power first): the eigenvalues of its
/// companion matrix, by sea-synth's bounded decomposition (a NaN or infinite
/// coefficient is refused before iterating; nalgebra's own iteration never returned).
fn roots(monic: &[f64]) -> Result<Vec<nalgebra::Complex<f64>>, PhysicsError> {
    let n = monic.len().saturating_sub(1);
    if n == 0 {
        return Ok(Vec::new());
    }
    let mut a = DMatrix::zeros(n, n);
    for j in 0..n {
        a[(0, j)] = -monic[j + 1];
    }
    for i in 1..n {
        a[(i, i - 1)] = 1.0;
    }
    sea_synth::lti::eigen::eigenvalues(&a).map_err(|error| PhysicsError::Roots {
        den: monic.to_vec(),
        error,
    })
}

/// The real roots of a monic polynomial (highest power first), from [`roots`], each
/// polished by at most 8 Newton steps on the polynomial.
fn real_roots(monic: &[f64]) -> Result<Vec<f64>, PhysicsError> {
    let scale = monic.iter().map(|c| c.abs()).fold(1.0, f64::max);
    Ok(roots(monic)?
        .iter()
        .filter(|z| z.im.abs() <= 1e-9 * z.norm().max(1.0))
        .map(|z| {
            let mut x = z.re;
            for _ in 0..8 {
                let (mut p, mut dp) = (0.0, 0.0);
                for &c in monic {
                    dp = dp * x + p;
                    p = p * x + c;
                }
                if dp == 0.0 || p.abs() <= f64::EPSILON * scale {
                    break;
                }
                x -= p / dp;
            }
            x
        })
        .collect())
}

/// The mechanics stepped once per period: velocity loop, backlash, springs.
#[derive(Debug, Clone)]
pub struct Mechanics {
    phi: DMatrix<f64>,
    gamma: DVector<f64>,
    c: DMatrix<f64>,
    d: DVector<f64>,
    x: DVector<f64>,
    /// Room for the next state, so that a step does not allocate.
    scratch: DVector<f64>,
    /// The command held over the last step, rad/s.
    u_last: f64,
    /// Width of the dead band between the motor shaft and the winch, rad.
    backlash_rad: f64,
    /// Winch angle (the load side of the dead band), rad.
    winch_rad: f64,
    dt_s: f64,
    /// The time constant of the unpowered motor's coasting, s.
    coast_tau_s: f64,
    /// Set while the power stage is off: the motor's angle and rate, coasting.
    coasting: Option<Coast>,
}

/// The motor coasting with the power stage off.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Coast {
    angle_rad: f64,
    rate_rad_s: f64,
}

/// The mechanics at one sample instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Winch angle `phi_m`, rad (the load side of the backlash).
    pub phi_m_rad: f64,
    /// Motor-side angle (before the backlash), rad.
    pub motor_rad: f64,
    /// Motor-side rate, rad/s at the winch: what the drive's velocity 0x606C reports.
    pub motor_rate_rad_s: f64,
}

impl Mechanics {
    /// At rest at zero, stepping at `dt_s`, with a dead band of `backlash_rad`.
    pub fn new(model: &DriveModel, dt_s: f64, backlash_rad: f64) -> Result<Self, PhysicsError> {
        let sys = model
            .state_space()?
            .discretize(dt_s, Discretization::Zoh)
            .map_err(|e| PhysicsError::Model(e.to_string()))?;
        let n = sys.order();
        Ok(Self {
            gamma: sys.b.column(0).into_owned(),
            d: sys.d.column(0).into_owned(),
            phi: sys.a,
            c: sys.c,
            x: DVector::zeros(n),
            scratch: DVector::zeros(n),
            u_last: 0.0,
            backlash_rad,
            winch_rad: 0.0,
            dt_s,
            coast_tau_s: model.coast_time_constant_s()?,
            coasting: None,
        })
    }

    /// Advances one period with the command `u` (rad/s, `omega_d + d`) held over it by
    /// the powered velocity loop, `x[k+1] = Phi x[k] + Gamma u`, without allocating.
    /// After coasting, the loop takes over the motor as it is: the state is the
    /// least-norm one with the coasting angle and rate as outputs.
    pub fn step(&mut self, u: f64) {
        if let Some(c) = self.coasting.take() {
            self.x = self.state_with(c.angle_rad, c.rate_rad_s);
        }
        self.scratch.gemv(1.0, &self.phi, &self.x, 0.0);
        self.scratch.axpy(u, &self.gamma, 1.0);
        std::mem::swap(&mut self.x, &mut self.scratch);
        self.u_last = u;
        self.follow_winch();
    }

    /// Advances one period with the power stage off: the motor coasts on its own
    /// friction, `d omega/dt = -omega / tau` (`tau` of
    /// [`DriveModel::coast_time_constant_s`]), integrated exactly over the period.
    pub fn coast(&mut self) {
        let c = self.coasting.unwrap_or(Coast {
            angle_rad: self.motor_angle(),
            rate_rad_s: self.motor_rate(),
        });
        let decay = (-self.dt_s / self.coast_tau_s).exp();
        self.coasting = Some(Coast {
            angle_rad: c.angle_rad + c.rate_rad_s * self.coast_tau_s * (1.0 - decay),
            rate_rad_s: c.rate_rad_s * decay,
        });
        self.u_last = 0.0;
        self.follow_winch();
    }

    /// The least-norm state whose outputs are `[angle, rate]` (with no input).
    fn state_with(&self, angle_rad: f64, rate_rad_s: f64) -> DVector<f64> {
        let y = DVector::from_column_slice(&[angle_rad, rate_rad_s]);
        let cct = &self.c * self.c.transpose();
        match cct.try_inverse() {
            Some(inv) => self.c.transpose() * (inv * y),
            None => DVector::zeros(self.x.len()),
        }
    }

    /// Whether the motor is coasting (the last step was unpowered).
    pub fn coasting(&self) -> bool {
        self.coasting.is_some()
    }

    /// The coasting time constant, s.
    pub fn coast_time_constant_s(&self) -> f64 {
        self.coast_tau_s
    }

    /// The winch after the motor has moved: through the backlash's dead band.
    fn follow_winch(&mut self) {
        let motor = self.motor_angle();
        let half = self.backlash_rad / 2.0;
        if motor - self.winch_rad > half {
            self.winch_rad = motor - half;
        } else if self.winch_rad - motor > half {
            self.winch_rad = motor + half;
        }
    }

    fn motor_angle(&self) -> f64 {
        match self.coasting {
            Some(c) => c.angle_rad,
            None => self.c.row(0).tr_dot(&self.x),
        }
    }

    fn motor_rate(&self) -> f64 {
        match self.coasting {
            Some(c) => c.rate_rad_s,
            None => self.c.row(1).tr_dot(&self.x) + self.d[1] * self.u_last,
        }
    }

    /// The state at the current sample instant.
    pub fn sample(&self) -> Sample {
        Sample {
            phi_m_rad: if self.backlash_rad == 0.0 {
                self.motor_angle()
            } else {
                self.winch_rad
            },
            motor_rad: self.motor_angle(),
            motor_rate_rad_s: self.motor_rate(),
        }
    }

    /// The period, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sea_synth::lti::StateSpace;

    /// Steps a single-output discrete system `y[k] = C x[k]` (before the k-th input).
    fn run(sys: &StateSpace, u: &[f64]) -> Vec<f64> {
        let mut x = DVector::zeros(sys.order());
        u.iter()
            .map(|&uk| {
                x = &sys.a * &x + &sys.b * uk;
                (&sys.c * &x)[(0, 0)] + sys.d[(0, 0)] * uk
            })
            .collect()
    }

    fn commands(n: usize, dt: f64) -> Vec<f64> {
        // A 3 Hz sine and a step: rich enough to excite the whole loop.
        (0..n)
            .map(|k| {
                let t = k as f64 * dt;
                10.0 * (std::f64::consts::TAU * 3.0 * t).sin() + if t > 0.3 { 5.0 } else { 0.0 }
            })
            .collect()
    }

    #[test]
    fn the_slow_pole_is_deflated_exactly() {
        let plant = SeaPlant::default();
        let m = DriveModel::new(&plant).unwrap();
        assert!((m.p - 0.2394).abs() < 5e-5, "p = {}", m.p);
        assert!((m.dc_gain() + 0.995).abs() < 5e-4, "V(0) = {}", m.dc_gain());
        // (s + p) times the deflated denominator is G1's denominator again.
        let back = poly_mul(&m.v.den, &[1.0, m.p]);
        for (a, b) in back.iter().zip(&plant.g1.den) {
            assert!(
                (a - b).abs() <= 1e-9 * b.abs(),
                "{back:?} vs {:?}",
                plant.g1.den
            );
        }
    }

    /// With the hand still (`phi_h = 0`), the simulated `tau_h = Ks phi_m` sampled at
    /// each SYNC is exactly the ZOH discretization of `G1(s) (s + p)/s` fed the same
    /// command sequence.
    #[test]
    fn sampled_torque_is_the_zoh_of_g1_times_s_plus_p_over_s() {
        let plant = SeaPlant::default();
        let dt = 1e-3;
        let model = DriveModel::new(&plant).unwrap();
        let mut mech = Mechanics::new(&model, dt, 0.0).unwrap();
        let g1_int = TransferFunction::new(
            &poly_mul(&plant.g1.num, &[1.0, model.p]),
            &poly_mul(&plant.g1.den, &[1.0, 0.0]),
            Domain::Continuous,
        )
        .unwrap()
        .to_state_space()
        .unwrap()
        .discretize(dt, Discretization::Zoh)
        .unwrap();
        let u = commands(2000, dt);
        let want = run(&g1_int, &u);
        let mut peak = 0.0f64;
        for (k, &uk) in u.iter().enumerate() {
            mech.step(uk);
            let tau = plant.ks_nm_per_rad * mech.sample().phi_m_rad;
            peak = peak.max(want[k].abs());
            assert!(
                (tau - want[k]).abs() <= 1e-9 * peak.max(1e-3),
                "k={k}: {tau} vs {}",
                want[k]
            );
        }
    }

    /// Against the plain ZOH `G1` that `sea_synth::sampled` analyses, the difference is
    /// the integrator in place of the slow pole: `G1 (s+p)/s - G1 = G1 p / s`, the
    /// integral of `p G1 u`. For a zero-mean 5 Hz command it stays within a few `p/w`
    /// (0.8 %) of the torque amplitude over one second.
    #[test]
    fn differs_from_sea_synths_zoh_g1_only_by_the_slow_pole() {
        let plant = SeaPlant::default();
        let dt = 1e-3;
        let model = DriveModel::new(&plant).unwrap();
        let g1 = plant
            .g1_state_space()
            .discretize(dt, Discretization::Zoh)
            .unwrap();
        let u: Vec<f64> = (0..1000)
            .map(|k| 10.0 * (std::f64::consts::TAU * 5.0 * k as f64 * dt).cos())
            .collect();
        let want = run(&g1, &u);
        let mut mech = Mechanics::new(&model, dt, 0.0).unwrap();
        let got: Vec<f64> = u
            .iter()
            .map(|&uk| {
                mech.step(uk);
                plant.ks_nm_per_rad * mech.sample().phi_m_rad
            })
            .collect();
        let amp = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        let diff = got
            .iter()
            .zip(&want)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
        let p_over_w = model.p / (std::f64::consts::TAU * 5.0);
        assert!(diff > 0.0, "the two models are not the same");
        assert!(
            diff <= 3.0 * p_over_w * amp,
            "max diff {diff} vs amplitude {amp} (p/w = {p_over_w})"
        );
    }

    #[test]
    fn a_constant_command_turns_the_winch_at_v0_times_it() {
        let model = DriveModel::new(&SeaPlant::default()).unwrap();
        let mut mech = Mechanics::new(&model, 1e-3, 0.0).unwrap();
        for _ in 0..1000 {
            mech.step(2.0);
        }
        let s = mech.sample();
        assert!(
            (s.motor_rate_rad_s - 2.0 * model.dc_gain()).abs() < 1e-6,
            "{s:?}"
        );
    }

    #[test]
    fn backlash_holds_the_winch_until_the_gap_is_crossed() {
        let model = DriveModel::new(&SeaPlant::default()).unwrap();
        let gap = 0.01;
        let mut mech = Mechanics::new(&model, 1e-3, gap).unwrap();
        // Drive one way until engaged, then reverse: the winch stays put while the motor
        // crosses the gap, then follows it offset by the gap.
        for _ in 0..200 {
            mech.step(-1.0);
        }
        let engaged = mech.sample();
        assert!((engaged.motor_rad - engaged.phi_m_rad - gap / 2.0).abs() < 1e-12);
        let mut held = 0;
        for _ in 0..400 {
            let before = mech.sample();
            mech.step(1.0);
            let after = mech.sample();
            // In the gap the winch rests while the motor turns (and 0x606C says so).
            if after.phi_m_rad == before.phi_m_rad && after.motor_rate_rad_s.abs() > 1e-3 {
                held += 1;
            }
        }
        let s = mech.sample();
        assert!(held > 5, "the winch never waited for the gap");
        assert!(
            (s.phi_m_rad - s.motor_rad - gap / 2.0).abs() < 1e-12,
            "{s:?}"
        );
    }
    /// Runs `f` on a thread and fails if it does not return within 20 s.
    fn within_20_s<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(f());
        });
        rx.recv_timeout(std::time::Duration::from_secs(20))
            .expect("did not return within 20 s (hangs)")
    }

    #[test]
    fn a_nan_coefficient_of_g1_is_refused_not_iterated() {
        // G1's denominator with a NaN: nalgebra's eigenvalue iteration on its companion
        // matrix never returned.
        let mut plant = SeaPlant::default();
        plant.g1.den[1] = f64::NAN;
        let r = within_20_s(move || DriveModel::new(&plant));
        assert!(
            matches!(
                &r,
                Err(PhysicsError::Roots {
                    error: sea_synth::lti::EigenError::NonFinite { .. },
                    ..
                })
            ),
            "{r:?}"
        );
        let mut model = DriveModel::new(&SeaPlant::default()).unwrap();
        model.v.den = vec![1.0, f64::NAN, 2.0, 3.0];
        let r = within_20_s(move || model.coast_time_constant_s());
        assert!(matches!(r, Err(PhysicsError::Roots { .. })), "{r:?}");
    }

    #[test]
    fn the_coast_time_constant_is_the_motors_own_inside_the_velocity_loop() {
        let model = DriveModel::new(&SeaPlant::default()).unwrap();
        let tau = model.coast_time_constant_s().unwrap();
        // V(s) = (n1 s + n0)/(s^2 + a1 s + a0): b/J = a1 - n1/V(0).
        let (n1, n0) = (model.v.num[0], model.v.num[1]);
        let (a1, a0) = (model.v.den[1], model.v.den[2]);
        assert!((a1 - 81.40).abs() < 0.01, "a1 = {a1}");
        assert!((tau - 1.0 / (a1 - n1 * a0 / n0)).abs() < 1e-15);
        assert!((tau - 0.01263).abs() < 5e-5, "tau = {tau} s");
    }

    #[test]
    fn power_off_coasts_on_friction_instead_of_braking() {
        let model = DriveModel::new(&SeaPlant::default()).unwrap();
        let dt = 1e-3;
        let mut coasting = Mechanics::new(&model, dt, 0.0).unwrap();
        for _ in 0..1000 {
            coasting.step(20.0);
        }
        let mut braked = coasting.clone();
        let start = coasting.sample();
        let w0 = start.motor_rate_rad_s;
        assert!((w0 - 20.0 * model.dc_gain()).abs() < 1e-6);
        let tau = coasting.coast_time_constant_s();
        for k in 1..=40 {
            coasting.coast();
            braked.step(0.0);
            let t = k as f64 * dt;
            let s = coasting.sample();
            let want_w = w0 * (-t / tau).exp();
            let want_phi = start.phi_m_rad + w0 * tau * (1.0 - (-t / tau).exp());
            assert!((s.motor_rate_rad_s - want_w).abs() < 1e-9, "k={k}: {s:?}");
            assert!((s.phi_m_rad - want_phi).abs() < 1e-9, "k={k}: {s:?}");
        }
        assert!(coasting.coasting());
        // 40 ms after power-off the coasting motor still turns at 4 % of its speed, the
        // same direction; the powered loop commanded to zero has braked through zero
        // (V's poles are underdamped): the simulator can tell the two apart.
        let (c, b) = (coasting.sample(), braked.sample());
        assert!(c.motor_rate_rad_s * w0 > 0.0 && c.motor_rate_rad_s.abs() > 0.03 * w0.abs());
        assert!(c.motor_rate_rad_s.abs() < 0.05 * w0.abs(), "{c:?}");
        assert!(
            (c.motor_rate_rad_s - b.motor_rate_rad_s).abs() > 0.02 * w0.abs(),
            "{b:?}"
        );
        // Power on again: the loop takes the motor over where it is, without a jump.
        coasting.step(0.0);
        assert!(!coasting.coasting());
        let on = coasting.sample();
        assert!(
            (on.phi_m_rad - c.phi_m_rad).abs() < 2.0 * c.motor_rate_rad_s.abs() * dt + 1e-9,
            "{c:?} -> {on:?}"
        );
        for _ in 0..2000 {
            coasting.step(0.0);
        }
        assert!(coasting.sample().motor_rate_rad_s.abs() < 1e-9);
    }
}
