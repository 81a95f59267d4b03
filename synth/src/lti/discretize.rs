//! Discretization of continuous-time systems: zero-order hold, Tustin (bilinear, with
//! optional prewarping), and an exact first-order-hold stepper for time simulation.

use nalgebra::{DMatrix, DVector};

use super::{Domain, StateSpace};

/// How a continuous system is mapped to discrete time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Discretization {
    /// Zero-order hold on the input: exact for piecewise-constant inputs, the model of a
    /// plant driven by a sampled command.
    Zoh,
    /// Tustin's bilinear map `s = a (z - 1) / (z + 1)` with `a = 2/dt`, or, with
    /// prewarping at `prewarp_rad_s`, `a = w / tan(w dt / 2)` so that the response at
    /// that frequency is kept exactly.
    Tustin {
        /// Frequency (rad/s) whose response is preserved, `None` for plain Tustin.
        prewarp_rad_s: Option<f64>,
    },
}

/// Errors discretizing a system.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DiscretizeError {
    /// The system is already discrete.
    #[error("system is already discrete")]
    AlreadyDiscrete,
    /// The sample period or prewarp frequency is not usable.
    #[error("bad sample period or prewarp frequency: {0}")]
    BadPeriod(String),
    /// `I - A dt/2` (Tustin) or `A + I` (inverse bilinear) is singular.
    #[error("bilinear map is singular: a pole sits at the map's pole")]
    Singular,
    /// The system has a NaN or infinite entry.
    #[error(
        "cannot discretize: the system has a NaN or infinite entry; check the model's coefficients"
    )]
    NonFinite,
    /// `||A dt||_1` (with the input block) exceeds [`EXP_NORM_MAX`]: nalgebra's matrix
    /// exponential overflows its Pade test there and squares without end.
    #[error(
        "cannot discretize: |A dt| = {0:.3e} exceeds {max:.0e} (poles far beyond the sample rate, or coefficients out of range); check the model's coefficients or the period",
        max = EXP_NORM_MAX
    )]
    TooFast(f64),
    /// The exponential overflowed (an unstable system much faster than the period).
    #[error(
        "cannot discretize: the transition matrix overflows (an unstable pole far beyond the sample rate); check the model's coefficients or the period"
    )]
    Overflow,
}

/// Largest 1-norm of the matrix whose exponential [`StateSpace::discretize`] and
/// [`FohStepper::new`] take. nalgebra's `exp` chooses its number of squarings from
/// powers up to the tenth of the matrix: from about 1e40 they overflow, the count
/// becomes `u64::MAX` and it never returns; up to 1e35 it returns in microseconds.
pub const EXP_NORM_MAX: f64 = 1e30;

/// `exp(e)`, refused for a non-finite `e`, one of 1-norm above [`EXP_NORM_MAX`], or a
/// non-finite result.
fn bounded_exp(e: &DMatrix<f64>) -> Result<DMatrix<f64>, DiscretizeError> {
    if !e.iter().all(|v| v.is_finite()) {
        return Err(DiscretizeError::NonFinite);
    }
    let norm = e
        .column_iter()
        .map(|c| c.iter().map(|v| v.abs()).sum::<f64>())
        .fold(0.0, f64::max);
    if !(norm.is_finite() && norm <= EXP_NORM_MAX) {
        return Err(DiscretizeError::TooFast(norm));
    }
    let ex = e.exp();
    if ex.iter().all(|v| v.is_finite()) {
        Ok(ex)
    } else {
        Err(DiscretizeError::Overflow)
    }
}

impl StateSpace {
    /// Discretizes at sample period `dt_s` by `method`.
    pub fn discretize(
        &self,
        dt_s: f64,
        method: Discretization,
    ) -> Result<StateSpace, DiscretizeError> {
        if self.domain != Domain::Continuous {
            return Err(DiscretizeError::AlreadyDiscrete);
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(DiscretizeError::BadPeriod(format!("dt = {dt_s} s")));
        }
        if !self.is_finite() {
            return Err(DiscretizeError::NonFinite);
        }
        let (n, m) = (self.order(), self.inputs());
        let domain = Domain::Discrete { dt_s };
        match method {
            Discretization::Zoh => {
                let mut e = DMatrix::zeros(n + m, n + m);
                e.view_mut((0, 0), (n, n)).copy_from(&(&self.a * dt_s));
                e.view_mut((0, n), (n, m)).copy_from(&(&self.b * dt_s));
                let ex = bounded_exp(&e)?;
                Ok(StateSpace {
                    a: ex.view((0, 0), (n, n)).into_owned(),
                    b: ex.view((0, n), (n, m)).into_owned(),
                    c: self.c.clone(),
                    d: self.d.clone(),
                    domain,
                })
            }
            Discretization::Tustin { prewarp_rad_s } => {
                // Effective step h = 2/a: plain Tustin has h = dt.
                let h = match prewarp_rad_s {
                    None => dt_s,
                    Some(w) => {
                        if !(w > 0.0 && w * dt_s < std::f64::consts::PI) {
                            return Err(DiscretizeError::BadPeriod(format!(
                                "prewarp {w} rad/s must lie in (0, pi/dt)"
                            )));
                        }
                        2.0 * (w * dt_s / 2.0).tan() / w
                    }
                };
                let ima = DMatrix::identity(n, n) - &self.a * (h / 2.0);
                let inv = ima.try_inverse().ok_or(DiscretizeError::Singular)?;
                let a = &inv * (DMatrix::identity(n, n) + &self.a * (h / 2.0));
                let b = &inv * &self.b * h;
                let c = &self.c * &inv;
                let d = &self.d + &self.c * &b * 0.5;
                Ok(StateSpace { a, b, c, d, domain })
            }
        }
    }

    /// The continuous system with the same frequency response on the warped axis
    /// `w_c = (2/dt) tan(w dt / 2)`: the inverse Tustin map. Norms and peaks of a discrete
    /// system are computed on this image, where the Hamiltonian test applies.
    pub(crate) fn bilinear_to_continuous(&self) -> Result<StateSpace, DiscretizeError> {
        let dt = self.domain.dt_s().ok_or(DiscretizeError::BadPeriod(
            "system is continuous".to_string(),
        ))?;
        if !self.is_finite() {
            return Err(DiscretizeError::NonFinite);
        }
        let n = self.order();
        let alpha = 2.0 / dt;
        let inv = (&self.a + DMatrix::identity(n, n))
            .try_inverse()
            .ok_or(DiscretizeError::Singular)?;
        let k = (2.0 * alpha).sqrt();
        Ok(StateSpace {
            a: (&inv * (&self.a - DMatrix::identity(n, n))) * alpha,
            b: &inv * &self.b * k,
            c: &self.c * &inv * k,
            d: &self.d - &self.c * &inv * &self.b,
            domain: Domain::Continuous,
        })
    }
}

/// Exact time stepping of a continuous system under a piecewise-linear input
/// (first-order hold): `x[k+1] = Phi x[k] + G1 u[k] + G2 (u[k+1] - u[k]) / dt`.
#[derive(Debug, Clone)]
pub struct FohStepper {
    phi: DMatrix<f64>,
    g1: DMatrix<f64>,
    g2: DMatrix<f64>,
    c: DMatrix<f64>,
    d: DMatrix<f64>,
    dt_s: f64,
}

impl FohStepper {
    /// Prepares stepping of `sys` (continuous) at period `dt_s`.
    pub fn new(sys: &StateSpace, dt_s: f64) -> Result<Self, DiscretizeError> {
        if sys.domain != Domain::Continuous {
            return Err(DiscretizeError::AlreadyDiscrete);
        }
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(DiscretizeError::BadPeriod(format!("dt = {dt_s} s")));
        }
        if !sys.is_finite() {
            return Err(DiscretizeError::NonFinite);
        }
        let sys = sys.balanced();
        let (n, m) = (sys.order(), sys.inputs());
        // d/dt [x; u; v] = [A x + B u; v; 0] over one step with v the input slope.
        let mut e = DMatrix::zeros(n + 2 * m, n + 2 * m);
        e.view_mut((0, 0), (n, n)).copy_from(&(&sys.a * dt_s));
        e.view_mut((0, n), (n, m)).copy_from(&(&sys.b * dt_s));
        e.view_mut((n, n + m), (m, m))
            .copy_from(&(DMatrix::<f64>::identity(m, m) * dt_s));
        let ex = bounded_exp(&e)?;
        Ok(Self {
            phi: ex.view((0, 0), (n, n)).into_owned(),
            g1: ex.view((0, n), (n, m)).into_owned(),
            g2: ex.view((0, n + m), (n, m)).into_owned(),
            c: sys.c,
            d: sys.d,
            dt_s,
        })
    }

    /// Simulates from rest: `inputs[k]` is the input at `t = k dt`; returns the outputs at
    /// the same instants, one row per output.
    pub fn simulate(&self, inputs: &[DVector<f64>]) -> Vec<DVector<f64>> {
        let mut x = DVector::zeros(self.phi.nrows());
        let mut out = Vec::with_capacity(inputs.len());
        for (k, u) in inputs.iter().enumerate() {
            out.push(&self.c * &x + &self.d * u);
            if let Some(next) = inputs.get(k + 1) {
                let slope = (next - u) / self.dt_s;
                x = &self.phi * &x + &self.g1 * u + &self.g2 * slope;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::{FrequencyResponse, TransferFunction};
    use num_complex::Complex64;

    fn first_order() -> StateSpace {
        TransferFunction::new(&[2.0], &[1.0, 3.0], Domain::Continuous)
            .unwrap()
            .to_state_space()
            .unwrap()
    }

    #[test]
    fn zoh_of_first_order_lag_is_closed_form() {
        // 2/(s+3) under ZOH: pole exp(-3 dt), gain (2/3)(1 - exp(-3 dt)).
        let dt = 0.01;
        let d = first_order().discretize(dt, Discretization::Zoh).unwrap();
        let p = (-3.0 * dt).exp();
        let fr = FrequencyResponse::new(&d);
        let z = Complex64::from_polar(1.0, 0.7);
        let want = (2.0 / 3.0) * (1.0 - p) / (z - p);
        assert!((fr.at_point(z)[(0, 0)] - want).norm() < 1e-12);
    }

    #[test]
    fn tustin_preserves_response_on_warped_axis_and_at_prewarp() {
        let dt = 0.001;
        let g = first_order();
        let tf = TransferFunction::new(&[2.0], &[1.0, 3.0], Domain::Continuous).unwrap();
        let d = g
            .discretize(
                dt,
                Discretization::Tustin {
                    prewarp_rad_s: None,
                },
            )
            .unwrap();
        let fr = FrequencyResponse::new(&d);
        let w = 500.0;
        let wc = 2.0 / dt * (w * dt / 2.0).tan();
        assert!((fr.siso(w) - tf.eval(Complex64::new(0.0, wc))).norm() < 1e-12);
        let wp = 1000.0;
        let dp = g
            .discretize(
                dt,
                Discretization::Tustin {
                    prewarp_rad_s: Some(wp),
                },
            )
            .unwrap();
        let frp = FrequencyResponse::new(&dp);
        assert!((frp.siso(wp) - tf.eval(Complex64::new(0.0, wp))).norm() < 1e-12);
        // And back: the inverse map reproduces the continuous system.
        let back = FrequencyResponse::new(&d.bilinear_to_continuous().unwrap());
        assert!((back.siso(7.0) - tf.eval(Complex64::new(0.0, 7.0))).norm() < 1e-12);
    }

    #[test]
    fn foh_is_exact_for_a_ramp() {
        // 1/s integrates a ramp u = t exactly into t^2/2.
        let integ = TransferFunction::new(&[1.0], &[1.0, 0.0], Domain::Continuous)
            .unwrap()
            .to_state_space()
            .unwrap();
        let dt = 0.1;
        let step = FohStepper::new(&integ, dt).unwrap();
        let u: Vec<_> = (0..11)
            .map(|k| DVector::from_element(1, k as f64 * dt))
            .collect();
        let y = step.simulate(&u);
        assert!((y[10][0] - 0.5).abs() < 1e-12);
    }

    #[test]
    fn huge_or_non_finite_matrices_are_refused_not_exponentiated() {
        // nalgebra's exp of [[-1e40, 1], [0, -1]] never returned (its squaring count
        // overflowed to u64::MAX); an infinite entry gave NaNs.
        let sys = |a00: f64| StateSpace {
            a: nalgebra::dmatrix![a00, 1.0; 0.0, -1.0],
            b: nalgebra::dmatrix![1.0; 1.0],
            c: nalgebra::dmatrix![1.0, 0.0],
            d: nalgebra::dmatrix![0.0],
            domain: Domain::Continuous,
        };
        let r = crate::lti::eigen::within_20_s(move || {
            sys(-1e43).discretize(1e-3, Discretization::Zoh)
        });
        assert!(
            matches!(r, Err(DiscretizeError::TooFast(n)) if n > EXP_NORM_MAX),
            "{r:?}"
        );
        let r = crate::lti::eigen::within_20_s(move || FohStepper::new(&sys(-1e43), 1e-3));
        assert!(matches!(r, Err(DiscretizeError::TooFast(_))), "{r:?}");
        assert_eq!(
            sys(f64::INFINITY).discretize(1e-3, Discretization::Zoh),
            Err(DiscretizeError::NonFinite)
        );
        assert!(matches!(
            FohStepper::new(&sys(f64::NAN), 1e-3),
            Err(DiscretizeError::NonFinite)
        ));
        // Unstable and far faster than the period: the exponential overflows.
        assert_eq!(
            sys(1e6).discretize(1e-2, Discretization::Zoh),
            Err(DiscretizeError::Overflow)
        );
    }
}
