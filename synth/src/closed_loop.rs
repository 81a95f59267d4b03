//! The generalized plant of the paper's Fig. 3/5 and the loop it forms with `K = [K1, K2]`.
//!
//! Signal conventions (they reproduce the paper's simulated numbers):
//! - `tau_h = -Ks phi_h + G1 (u + d)`: torque on the hand, Nm; `phi_h` handle angle, rad;
//!   `u = omega_d` the commanded winch velocity, rad/s; `d` an input disturbance, rad/s.
//! - The measured torque is `y = tau_h + n` (`n` sensor noise, Nm).
//! - `tau_d = -Zd phi_h` (desired torque), `e = tau_d - tau_h` (true error); the
//!   controller sees the measured error `tau_d - y`.
//! - `u = K1 y + K2 (tau_d - y)`.
//! - `Z = tau_h / (-phi_h)` is the rendered impedance (eq. 3), `Zbar = Z / s` (eq. 5).

use nalgebra::DMatrix;

use crate::controller::Controller;
use crate::lti::{Domain, ImproperStateSpace, InterconnectError, StateSpace};
use crate::plant::SeaPlant;
use crate::requirements::ErrorWeight;

/// Exogenous inputs `w` of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// Handle angle `phi_h`, rad.
    PhiH = 0,
    /// Input disturbance `d`, rad/s.
    D = 1,
    /// Torque sensor noise `n`, Nm.
    N = 2,
}

/// Outputs of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Output {
    /// True interaction torque `tau_h`, Nm.
    TauH = 0,
    /// True error `e = tau_d - tau_h`, Nm.
    E = 1,
    /// Control `u = omega_d`, rad/s.
    U = 2,
}

/// The generalized plant `P`: inputs `[phi_h, d, n, u]`, outputs `[tau_h, e, u, y, e_m]`
/// where `y = tau_h + n` and `e_m = tau_d - y` are what the controller measures.
pub fn generalized_plant(plant: &SeaPlant, zd_ratio: f64) -> StateSpace {
    generalized_plant_with(&plant.g1_state_space(), plant.ks_nm_per_rad, zd_ratio)
}

/// [`generalized_plant`] around a given realization of the path `u -> tau_h` (continuous
/// `G1`, or a sampled `G1` with its delay), `Ks` in Nm/rad.
pub fn generalized_plant_with(g1: &StateSpace, ks: f64, zd_ratio: f64) -> StateSpace {
    let zd = zd_ratio * ks;
    let n = g1.order();
    let (bg, cg, dg) = (g1.b.column(0), g1.c.row(0), g1.d[(0, 0)]);
    let mut b = DMatrix::zeros(n, 4);
    b.set_column(1, &bg);
    b.set_column(3, &bg);
    // Output rows as (C sign, D row over [phi_h, d, n, u]).
    let rows: [(f64, [f64; 4]); 5] = [
        (1.0, [-ks, dg, 0.0, dg]),         // tau_h
        (-1.0, [ks - zd, -dg, 0.0, -dg]),  // e = -Zd phi_h - tau_h
        (0.0, [0.0, 0.0, 0.0, 1.0]),       // u
        (1.0, [-ks, dg, 1.0, dg]),         // y = tau_h + n
        (-1.0, [ks - zd, -dg, -1.0, -dg]), // e_m = tau_d - y
    ];
    let mut c = DMatrix::zeros(5, n);
    let mut d = DMatrix::zeros(5, 4);
    for (i, (sign, drow)) in rows.iter().enumerate() {
        c.set_row(i, &(cg * *sign));
        for (j, v) in drow.iter().enumerate() {
            d[(i, j)] = *v;
        }
    }
    StateSpace {
        a: g1.a.clone(),
        b,
        c,
        d,
        domain: g1.domain,
    }
}

/// The closed loop `[phi_h, d, n] -> [tau_h, e, u]`.
#[derive(Debug, Clone)]
pub struct ClosedLoop {
    /// The loop, possibly with a derivative term (ideal PID).
    pub sys: ImproperStateSpace,
    /// `Ks`, Nm/rad.
    pub ks_nm_per_rad: f64,
    /// Desired stiffness ratio `Zd / Ks`.
    pub zd_ratio: f64,
}

impl ClosedLoop {
    /// Closes the paper's plant with `controller` at its own `zd_ratio`.
    pub fn new(plant: &SeaPlant, controller: &Controller) -> Result<Self, InterconnectError> {
        Self::with_zd(plant, controller, controller.zd_ratio)
    }

    /// Closes the loop for a desired stiffness other than the controller's own.
    pub fn with_zd(
        plant: &SeaPlant,
        controller: &Controller,
        zd_ratio: f64,
    ) -> Result<Self, InterconnectError> {
        let p = generalized_plant(plant, zd_ratio);
        let k = controller.realize()?;
        let sys = p.lft_lower_improper(&k, 2, 1)?;
        Ok(Self {
            sys,
            ks_nm_per_rad: plant.ks_nm_per_rad,
            zd_ratio,
        })
    }

    /// The SISO transfer from `input` to `output`.
    pub fn transfer(&self, input: Input, output: Output) -> ImproperStateSpace {
        self.sys.subsystem(&[output as usize], &[input as usize])
    }

    /// `T_{phi_h e~} = W_e T_{phi_h e}`: the weighted error (eq. 7).
    pub fn weighted_error(&self, w: &ErrorWeight) -> Result<ImproperStateSpace, InterconnectError> {
        self.transfer(Input::PhiH, Output::E).then(&w.state_space())
    }

    /// The rendered impedance `Z = tau_h / (-phi_h)` (eq. 3).
    pub fn impedance(&self) -> ImproperStateSpace {
        self.transfer(Input::PhiH, Output::TauH).negate()
    }

    /// `Zbar = Z / s`, from hand velocity to torque (eq. 5); proper even for an ideal
    /// derivative, with a pole at `s = 0` (the rendered spring), except when the loop
    /// renders `Z(0) = 0` (to 1e-9 of the terms that cancel in it): then that pole is
    /// uncontrollable and is left out, so `Zbar(0) = Z'(0)` stays finite at the DC
    /// grid point ([`ImproperStateSpace::divided_by_s_deflated`]).
    pub fn zbar(&self) -> Result<StateSpace, InterconnectError> {
        self.impedance().divided_by_s_deflated(1e-9)
    }

    /// The scattering transform `S = (Zbar - 1)/(Zbar + 1)` (eq. 6, Anderson 1972):
    /// `|S(j w)| <= 1` exactly where `Re Zbar(j w) >= 0`. Realized on one copy of
    /// `Zbar`'s states (a copy per use would leave its pole at `s = 0` uncontrollable in
    /// `S`): with `v = w~ - Zbar v`, `S w~ = Zbar v - v`, i.e. the plant
    /// `[w~; v] -> [Zbar v - v; w~ - Zbar v]` closed by `v = y`.
    pub fn scattering(&self) -> Result<StateSpace, InterconnectError> {
        let zbar = self.zbar()?;
        let n = zbar.order();
        let (c, d) = (zbar.c.row(0), zbar.d[(0, 0)]);
        let mut b = DMatrix::zeros(n, 2);
        b.set_column(1, &zbar.b.column(0));
        let mut cc = DMatrix::zeros(2, n);
        cc.set_row(0, &c);
        cc.set_row(1, &(-c));
        let dd = DMatrix::from_row_slice(2, 2, &[0.0, d - 1.0, 1.0, -d]);
        let plant = StateSpace {
            a: zbar.a.clone(),
            b,
            c: cc,
            d: dd,
            domain: Domain::Continuous,
        };
        let unity = StateSpace::gain(DMatrix::from_element(1, 1, 1.0), Domain::Continuous);
        plant.lft_lower(&unity, 1, 1)
    }

    /// Poles of the loop (without the error weight).
    pub fn poles(&self) -> Vec<num_complex::Complex64> {
        self.sys.proper.poles()
    }

    /// Rendered DC stiffness as a fraction of `Ks`: `Z(0) / Ks`.
    pub fn dc_stiffness_ratio(&self) -> Option<f64> {
        let z = self.impedance();
        z.proper.dc_gain().map(|g| g[(0, 0)] / self.ks_nm_per_rad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::controller::Channel;
    use crate::lti::{FrequencyResponse, TransferFunction};
    use num_complex::Complex64;

    /// The loop's transfers written out by hand from the conventions above, with
    /// L = G1 (K1 - K2): T_{phi tau} = -(Ks + G1 K2 Zd)/(1 - L), T_{n tau} = L/(1 - L),
    /// T_{d tau} = G1/(1 - L).
    #[test]
    fn transfers_match_the_loop_algebra() {
        let plant = SeaPlant::default();
        let k1 = TransferFunction::new(
            &[4953.0, 2.925e7, 4.346e10, -8.294e9],
            &[1.0, 3208.0, 8.408e6, 8.026e9],
            Domain::Continuous,
        )
        .unwrap();
        let pid = Channel::Pid {
            kp: -1000.0,
            ki: -10.0,
            kd: -20.0,
            tf_s: 0.0,
        };
        let c = Controller::new("t", 0.6, Channel::Rational(k1), pid);
        let cl = ClosedLoop::new(&plant, &c).unwrap();
        let ks = plant.ks_nm_per_rad;
        let zd = 0.6 * ks;
        for w in [0.5, 6.0, 37.7, 300.0] {
            let s = Complex64::new(0.0, w);
            let g = plant.g1.eval(s);
            let (k1v, k2v) = (c.k1.eval(s), c.k2.eval(s));
            let l = g * (k1v - k2v);
            let checks = [
                (Input::PhiH, Output::TauH, -(ks + g * k2v * zd) / (1.0 - l)),
                (Input::N, Output::TauH, l / (1.0 - l)),
                (Input::D, Output::TauH, g / (1.0 - l)),
            ];
            for (i, o, want) in checks {
                let got = FrequencyResponse::improper(&cl.transfer(i, o)).siso(w);
                assert!(
                    (got - want).norm() < 1e-9 * want.norm(),
                    "{i:?}->{o:?} at {w}: {got} vs {want}"
                );
            }
        }
    }
}
