//! Systems with a derivative feedthrough, `G(s) = C (sI - A)^-1 B + D + s E`.
//!
//! A loop closed by the paper's PID with an ideal derivative (eq. 13) is not proper: the
//! derivative acts on the exogenous motion and noise. It is proper once the derivatives
//! of those inputs are treated as inputs of their own, which is how it is built
//! ([`ImproperStateSpace::from_input_derivatives`]); this type then folds them back into
//! a proper part plus `s E`, so that gains, peaks and responses stay exact.

use nalgebra::DMatrix;

use super::{Domain, InterconnectError, StateSpace};

/// `G(s) = proper(s) + s E` in continuous time.
#[derive(Debug, Clone, PartialEq)]
pub struct ImproperStateSpace {
    /// The proper part.
    pub proper: StateSpace,
    /// Coefficient of `s` (outputs x inputs); zero for a proper system.
    pub e: DMatrix<f64>,
}

impl From<StateSpace> for ImproperStateSpace {
    fn from(proper: StateSpace) -> Self {
        let e = DMatrix::zeros(proper.outputs(), proper.inputs());
        Self { proper, e }
    }
}

impl ImproperStateSpace {
    /// From a proper system whose inputs are `[u; du/dt]` (`m` of each), the map
    /// `u -> y`: `H1 + s H2 = (A, B1 + A B2, C, D1 + C B2) + s D2`, since
    /// `s C (sI - A)^-1 B2 = C B2 + C A (sI - A)^-1 B2`.
    pub fn from_input_derivatives(aug: &StateSpace, m: usize) -> Result<Self, InterconnectError> {
        if aug.inputs() != 2 * m {
            return Err(InterconnectError::Size(format!(
                "{} inputs is not [u; du/dt] with {m} each",
                aug.inputs()
            )));
        }
        if aug.domain != Domain::Continuous {
            return Err(InterconnectError::Domain(aug.domain, Domain::Continuous));
        }
        let b1 = aug.b.columns(0, m);
        let b2 = aug.b.columns(m, m);
        let d1 = aug.d.columns(0, m);
        let d2 = aug.d.columns(m, m);
        let proper = StateSpace {
            a: aug.a.clone(),
            b: b1 + &aug.a * b2,
            c: aug.c.clone(),
            d: d1 + &aug.c * b2,
            domain: Domain::Continuous,
        };
        Ok(Self {
            proper,
            e: d2.into_owned(),
        })
    }

    /// True when `E = 0`.
    pub fn is_proper(&self) -> bool {
        self.e.iter().all(|&v| v == 0.0)
    }

    /// Number of inputs.
    pub fn inputs(&self) -> usize {
        self.proper.inputs()
    }

    /// Number of outputs.
    pub fn outputs(&self) -> usize {
        self.proper.outputs()
    }

    /// The subsystem from the listed inputs to the listed outputs.
    pub fn subsystem(&self, outputs: &[usize], inputs: &[usize]) -> Self {
        Self {
            proper: self.proper.subsystem(outputs, inputs),
            e: self.e.select_rows(outputs).select_columns(inputs),
        }
    }

    /// The same system with the output signs flipped.
    pub fn negate(&self) -> Self {
        Self {
            proper: self.proper.negate(),
            e: -&self.e,
        }
    }

    /// `w * self`: the outputs of `self` filtered by the proper system `w`.
    pub fn then(&self, w: &StateSpace) -> Result<Self, InterconnectError> {
        let m = self.inputs();
        let e_gain = StateSpace::gain(self.e.clone(), Domain::Continuous);
        let aug = self.proper.stack_inputs(&e_gain)?.series(w)?;
        Self::from_input_derivatives(&aug, m)
    }

    /// `self / s` as a proper system, when `self` has no feedthrough (`G(0)` finite):
    /// `(P + s E) / s = P / s + E`. Used for the paper's `Zbar = Z / s` (eq. 5).
    pub fn divided_by_s(&self) -> Result<StateSpace, InterconnectError> {
        let p = self.outputs();
        let integrators = StateSpace {
            a: DMatrix::zeros(p, p),
            b: DMatrix::identity(p, p),
            c: DMatrix::identity(p, p),
            d: DMatrix::zeros(p, p),
            domain: Domain::Continuous,
        };
        let over_s = self.proper.series(&integrators)?;
        over_s.parallel(&StateSpace::gain(self.e.clone(), Domain::Continuous))
    }

    /// `self / s` like [`Self::divided_by_s`], but without the pole at `s = 0` when
    /// `G(0) = 0` (to `rel_tol` of the two terms that cancel in it, `D` and
    /// `C A^-1 B`). With `A` invertible, `(sI - A)^-1 = -A^-1 + s A^-1 (sI - A)^-1`,
    /// so `G(s) = G(0) + s C A^-1 (sI - A)^-1 B` and
    /// `G(s)/s = G(0)/s + C A^-1 (sI - A)^-1 B + E`. When `G(0) = 0` the integrator
    /// of [`Self::divided_by_s`] is uncontrollable, and a response evaluated at
    /// `w = 0` through it is `0/0`: the paper's PID at `Zd = 0` renders `Z(0) = 0`
    /// exactly (integral action), and its scattering (eq. 6) evaluated at DC read 3.0
    /// although `Zbar(0) = Z'(0)` is finite and `|S(0)| < 1`. Falls back to
    /// [`Self::divided_by_s`] when `G(0) != 0` or `A` is singular.
    pub fn divided_by_s_deflated(&self, rel_tol: f64) -> Result<StateSpace, InterconnectError> {
        let a = &self.proper.a;
        let n = a.nrows();
        if n == 0 || self.proper.domain != Domain::Continuous {
            return self.divided_by_s();
        }
        let Some(a_inv) = a.clone().try_inverse() else {
            return self.divided_by_s();
        };
        let c_ainv = &self.proper.c * &a_inv;
        let cab = &c_ainv * &self.proper.b;
        let g0 = &self.proper.d - &cab;
        let scale = self.proper.d.norm() + cab.norm();
        let small = g0.norm() <= rel_tol * scale;
        if !small || !c_ainv.iter().all(|v| v.is_finite()) {
            return self.divided_by_s();
        }
        Ok(StateSpace {
            a: a.clone(),
            b: self.proper.b.clone(),
            c: c_ainv,
            d: self.e.clone(),
            domain: Domain::Continuous,
        })
    }
}

impl StateSpace {
    /// Lower LFT with a controller that may differentiate its inputs (`k = Kp + s E`).
    ///
    /// A proper `k` is closed directly by [`StateSpace::lft_lower`]. Otherwise the plant
    /// is augmented with the derivatives of its measurements,
    /// `y' = C_y (A x + B_w w + B_u u) + D_yw w'`, which needs `D_yu = 0` (no `u'` in `y'`),
    /// and its exogenous inputs with `w'`; the controller `[Kp, E]` on `[y; y']` is then
    /// proper, and the resulting map `[w; w'] -> z` is folded into `proper + s E_cl`.
    pub fn lft_lower_improper(
        &self,
        k: &ImproperStateSpace,
        ny: usize,
        nu: usize,
    ) -> Result<ImproperStateSpace, InterconnectError> {
        if k.is_proper() {
            return Ok(self.lft_lower(&k.proper, ny, nu)?.into());
        }
        if self.domain != Domain::Continuous {
            return Err(InterconnectError::Domain(self.domain, Domain::Continuous));
        }
        self.check_lft_sizes(k.outputs(), k.inputs(), ny, nu)?;
        let (n, nz, nw) = (self.order(), self.outputs() - ny, self.inputs() - nu);
        let c_y = self.c.rows(nz, ny);
        let d_yw = self.d.view((nz, 0), (ny, nw));
        let d_yu = self.d.view((nz, nw), (ny, nu));
        if d_yu.iter().any(|&v| v != 0.0) {
            return Err(InterconnectError::Size(
                "an ideal derivative in the controller needs a plant without feedthrough \
                 from u to y; give the derivative a filter time constant"
                    .to_string(),
            ));
        }
        // Augmented plant: inputs [w; w'; u], outputs [z; y; y'].
        let mut b = DMatrix::zeros(n, 2 * nw + nu);
        b.view_mut((0, 0), (n, nw))
            .copy_from(&self.b.columns(0, nw));
        b.view_mut((0, 2 * nw), (n, nu))
            .copy_from(&self.b.columns(nw, nu));
        let mut c = DMatrix::zeros(nz + 2 * ny, n);
        c.view_mut((0, 0), (nz + ny, n)).copy_from(&self.c);
        c.view_mut((nz + ny, 0), (ny, n))
            .copy_from(&(c_y * &self.a));
        let mut d = DMatrix::zeros(nz + 2 * ny, 2 * nw + nu);
        d.view_mut((0, 0), (nz + ny, nw))
            .copy_from(&self.d.columns(0, nw));
        d.view_mut((0, 2 * nw), (nz + ny, nu))
            .copy_from(&self.d.columns(nw, nu));
        d.view_mut((nz + ny, 0), (ny, nw))
            .copy_from(&(c_y * self.b.columns(0, nw)));
        d.view_mut((nz + ny, nw), (ny, nw)).copy_from(&d_yw);
        d.view_mut((nz + ny, 2 * nw), (ny, nu))
            .copy_from(&(c_y * self.b.columns(nw, nu)));
        let plant = StateSpace {
            a: self.a.clone(),
            b,
            c,
            d,
            domain: Domain::Continuous,
        };
        let k_aug = k
            .proper
            .stack_inputs(&StateSpace::gain(k.e.clone(), Domain::Continuous))?;
        let cl = plant.lft_lower(&k_aug, 2 * ny, nu)?;
        ImproperStateSpace::from_input_derivatives(&cl, nw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::{FrequencyResponse, TransferFunction};
    use num_complex::Complex64;

    #[test]
    fn derivative_inputs_fold_into_proper_part_plus_s() {
        // y = H1 u + H2 du/dt with H1 = 1/(s+1), H2 = (s+3)/(s+2):
        // G(s) = 1/(s+1) + s (s+3)/(s+2) has E = 1.
        let h1 = TransferFunction::new(&[1.0], &[1.0, 1.0], Domain::Continuous).unwrap();
        let h2 = TransferFunction::new(&[1.0, 3.0], &[1.0, 2.0], Domain::Continuous).unwrap();
        let aug = h1
            .to_state_space()
            .unwrap()
            .stack_inputs(&h2.to_state_space().unwrap())
            .unwrap();
        let g = ImproperStateSpace::from_input_derivatives(&aug, 1).unwrap();
        assert!((g.e[(0, 0)] - 1.0).abs() < 1e-14);
        let fr = FrequencyResponse::improper(&g);
        for w in [0.0, 0.5, 10.0, 300.0] {
            let s = Complex64::new(0.0, w);
            let want = h1.eval(s) + s * h2.eval(s);
            assert!(
                (fr.siso(w) - want).norm() < 1e-10 * (1.0 + want.norm()),
                "w={w}"
            );
        }
        assert!(fr.siso(f64::INFINITY).norm().is_infinite());
    }

    #[test]
    fn loop_closed_by_ideal_pd_matches_rational_algebra() {
        // Plant y = G (w + u) with G = 1/(s^2 + s + 1), z = y; controller u = -(2 + 0.5 s) y.
        // Then T_wz = G / (1 + G (2 + 0.5 s)).
        let g = TransferFunction::new(&[1.0], &[1.0, 1.0, 1.0], Domain::Continuous).unwrap();
        let gs = g.to_state_space().unwrap();
        let plant = StateSpace {
            a: gs.a.clone(),
            // Inputs [w, u] enter alike; outputs [z, y] are both y.
            b: DMatrix::from_fn(2, 2, |i, _| gs.b[(i, 0)]),
            c: DMatrix::from_fn(2, 2, |_, j| gs.c[(0, j)]),
            d: DMatrix::zeros(2, 2),
            domain: Domain::Continuous,
        };
        let k = ImproperStateSpace {
            proper: StateSpace::gain(DMatrix::from_element(1, 1, -2.0), Domain::Continuous),
            e: DMatrix::from_element(1, 1, -0.5),
        };
        let cl = plant.lft_lower_improper(&k, 1, 1).unwrap();
        let fr = FrequencyResponse::improper(&cl);
        for w in [0.0, 0.7, 3.0, 50.0] {
            let s = Complex64::new(0.0, w);
            let gv = g.eval(s);
            let want = gv / (1.0 + gv * (2.0 + 0.5 * s));
            assert!(
                (fr.siso(w) - want).norm() < 1e-10 * (1.0 + want.norm()),
                "w={w}"
            );
        }
    }

    #[test]
    fn division_by_s_without_its_pole_when_the_dc_gain_is_zero() {
        // G = 3 s/(s+2) + 0.5 s: G(0) = 0, G/s = 3/(s+2) + 0.5, finite at DC.
        let p = TransferFunction::new(&[3.0, 0.0], &[1.0, 2.0], Domain::Continuous)
            .unwrap()
            .to_state_space()
            .unwrap();
        let g = ImproperStateSpace {
            e: DMatrix::from_element(1, 1, 0.5),
            proper: p,
        };
        let d = g.divided_by_s_deflated(1e-9).unwrap();
        assert_eq!(d.order(), g.proper.order());
        let fr = FrequencyResponse::new(&d);
        for om in [0.0, 0.1, 2.0, 50.0] {
            let s = Complex64::new(0.0, om);
            let want = 3.0 / (s + 2.0) + 0.5;
            assert!((fr.siso(om) - want).norm() < 1e-12, "w={om}");
        }
        // A nonzero DC gain keeps the integrator.
        let q = TransferFunction::new(&[1.0], &[1.0, 2.0], Domain::Continuous)
            .unwrap()
            .to_state_space()
            .unwrap();
        let h = ImproperStateSpace::from(q);
        assert_eq!(h.divided_by_s_deflated(1e-9).unwrap().order(), 2);
    }

    #[test]
    fn division_by_s_and_output_filter() {
        // G = 2/(s+1) + 0.5 s; G/s = 2/(s(s+1)) + 0.5; W G with W = 10/(s+10).
        let p = TransferFunction::new(&[2.0], &[1.0, 1.0], Domain::Continuous)
            .unwrap()
            .to_state_space()
            .unwrap();
        let g = ImproperStateSpace {
            e: DMatrix::from_element(1, 1, 0.5),
            proper: p,
        };
        let w = TransferFunction::new(&[10.0], &[1.0, 10.0], Domain::Continuous).unwrap();
        let over_s = FrequencyResponse::new(&g.divided_by_s().unwrap());
        let filtered = FrequencyResponse::improper(&g.then(&w.to_state_space().unwrap()).unwrap());
        for om in [0.1, 2.0, 50.0] {
            let s = Complex64::new(0.0, om);
            let gv = 2.0 / (s + 1.0) + 0.5 * s;
            assert!((over_s.siso(om) - gv / s).norm() < 1e-10 * (gv / s).norm());
            assert!((filtered.siso(om) - w.eval(s) * gv).norm() < 1e-10 * gv.norm());
        }
    }
}
