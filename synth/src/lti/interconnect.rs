//! Interconnections of state-space blocks: series, parallel, stacking, feedback and the
//! lower linear fractional transformation (LFT) that closes a generalized plant with a
//! controller. Everything is done on realizations, never on polynomial products.

use nalgebra::DMatrix;

use super::{Domain, StateSpace};

/// Errors combining systems.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InterconnectError {
    /// The two systems are in different time domains or sample periods.
    #[error("systems are in different domains: {0:?} and {1:?}")]
    Domain(Domain, Domain),
    /// Signal counts do not fit together.
    #[error("signal sizes do not fit: {0}")]
    Size(String),
    /// The interconnection has an algebraic loop `I - D22 Dk` that cannot be inverted.
    #[error("ill-posed interconnection: I - D22*Dk is singular")]
    IllPosed,
    /// A block could not be realized (a non-finite or improper transfer function).
    #[error("cannot realize a block: {0}")]
    Realization(#[from] super::TransferFunctionError),
}

fn same_domain(a: &StateSpace, b: &StateSpace) -> Result<Domain, InterconnectError> {
    if a.domain == b.domain {
        Ok(a.domain)
    } else {
        Err(InterconnectError::Domain(a.domain, b.domain))
    }
}

fn block_diag(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(a.nrows() + b.nrows(), a.ncols() + b.ncols());
    m.view_mut((0, 0), a.shape()).copy_from(a);
    m.view_mut((a.nrows(), a.ncols()), b.shape()).copy_from(b);
    m
}

fn vstack(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    assert_eq!(a.ncols(), b.ncols());
    let mut m = DMatrix::zeros(a.nrows() + b.nrows(), a.ncols());
    m.view_mut((0, 0), a.shape()).copy_from(a);
    m.view_mut((a.nrows(), 0), b.shape()).copy_from(b);
    m
}

fn hstack(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    assert_eq!(a.nrows(), b.nrows());
    let mut m = DMatrix::zeros(a.nrows(), a.ncols() + b.ncols());
    m.view_mut((0, 0), a.shape()).copy_from(a);
    m.view_mut((0, a.ncols()), b.shape()).copy_from(b);
    m
}

impl StateSpace {
    /// `then(self)`: the output of `self` drives `then` (transfer `then * self`).
    pub fn series(&self, then: &StateSpace) -> Result<StateSpace, InterconnectError> {
        let domain = same_domain(self, then)?;
        if self.outputs() != then.inputs() {
            return Err(InterconnectError::Size(format!(
                "series: {} outputs into {} inputs",
                self.outputs(),
                then.inputs()
            )));
        }
        let (n1, n2) = (self.order(), then.order());
        let mut a = block_diag(&self.a, &then.a);
        a.view_mut((n1, 0), (n2, n1))
            .copy_from(&(&then.b * &self.c));
        let b = vstack(&self.b, &(&then.b * &self.d));
        let c = hstack(&(&then.d * &self.c), &then.c);
        let d = &then.d * &self.d;
        Ok(StateSpace { a, b, c, d, domain })
    }

    /// `self + other` with shared inputs and summed outputs.
    pub fn parallel(&self, other: &StateSpace) -> Result<StateSpace, InterconnectError> {
        let domain = same_domain(self, other)?;
        if self.inputs() != other.inputs() || self.outputs() != other.outputs() {
            return Err(InterconnectError::Size(format!(
                "parallel: {}x{} and {}x{}",
                self.outputs(),
                self.inputs(),
                other.outputs(),
                other.inputs()
            )));
        }
        Ok(StateSpace {
            a: block_diag(&self.a, &other.a),
            b: vstack(&self.b, &other.b),
            c: hstack(&self.c, &other.c),
            d: &self.d + &other.d,
            domain,
        })
    }

    /// `[self; other]`: shared inputs, outputs stacked.
    pub fn stack_outputs(&self, other: &StateSpace) -> Result<StateSpace, InterconnectError> {
        let domain = same_domain(self, other)?;
        if self.inputs() != other.inputs() {
            return Err(InterconnectError::Size(format!(
                "stack: {} and {} inputs",
                self.inputs(),
                other.inputs()
            )));
        }
        Ok(StateSpace {
            a: block_diag(&self.a, &other.a),
            b: vstack(&self.b, &other.b),
            c: block_diag(&self.c, &other.c),
            d: vstack(&self.d, &other.d),
            domain,
        })
    }

    /// `[self, other]`: separate inputs side by side, outputs summed.
    pub fn stack_inputs(&self, other: &StateSpace) -> Result<StateSpace, InterconnectError> {
        let domain = same_domain(self, other)?;
        if self.outputs() != other.outputs() {
            return Err(InterconnectError::Size(format!(
                "stack inputs: {} and {} outputs",
                self.outputs(),
                other.outputs()
            )));
        }
        Ok(StateSpace {
            a: block_diag(&self.a, &other.a),
            b: block_diag(&self.b, &other.b),
            c: hstack(&self.c, &other.c),
            d: hstack(&self.d, &other.d),
            domain,
        })
    }

    /// Block-diagonal append: inputs and outputs of both, side by side.
    pub fn append(&self, other: &StateSpace) -> Result<StateSpace, InterconnectError> {
        let domain = same_domain(self, other)?;
        Ok(StateSpace {
            a: block_diag(&self.a, &other.a),
            b: block_diag(&self.b, &other.b),
            c: block_diag(&self.c, &other.c),
            d: block_diag(&self.d, &other.d),
            domain,
        })
    }

    /// Feedback loop `y = self(r + sign * h(y))`; `sign = -1.0` is negative feedback.
    pub fn feedback(&self, h: &StateSpace, sign: f64) -> Result<StateSpace, InterconnectError> {
        let (p, m) = (self.outputs(), self.inputs());
        // Generalized plant with inputs [r; v] and outputs [y; y], closed by v = h(y).
        let plant = StateSpace {
            a: self.a.clone(),
            b: hstack(&self.b, &(&self.b * sign)),
            c: vstack(&self.c, &self.c),
            d: vstack(
                &hstack(&self.d, &(&self.d * sign)),
                &hstack(&self.d, &(&self.d * sign)),
            ),
            domain: self.domain,
        };
        if h.inputs() != p || h.outputs() != m {
            return Err(InterconnectError::Size(format!(
                "feedback: {p}x{m} plant with {}x{} return path",
                h.outputs(),
                h.inputs()
            )));
        }
        plant.lft_lower(h, p, m)
    }

    /// Checks that a controller with `k_outputs` x `k_inputs` closes this generalized
    /// plant's last `ny` outputs onto its last `nu` inputs.
    pub(super) fn check_lft_sizes(
        &self,
        k_outputs: usize,
        k_inputs: usize,
        ny: usize,
        nu: usize,
    ) -> Result<(), InterconnectError> {
        if ny > self.outputs() || nu > self.inputs() || k_inputs != ny || k_outputs != nu {
            return Err(InterconnectError::Size(format!(
                "LFT: plant {}x{} with ny={ny}, nu={nu}; controller {k_outputs}x{k_inputs}",
                self.outputs(),
                self.inputs(),
            )));
        }
        Ok(())
    }

    /// Lower LFT `F_l(P, K)`: `self` is the generalized plant with inputs `[w; u]` and
    /// outputs `[z; y]`, where `y` are its last `ny` outputs and `u` its last `nu` inputs;
    /// the controller `k` maps `y` to `u`. The result maps `w` to `z`; its states are the
    /// plant's followed by the controller's.
    pub fn lft_lower(
        &self,
        k: &StateSpace,
        ny: usize,
        nu: usize,
    ) -> Result<StateSpace, InterconnectError> {
        let domain = same_domain(self, k)?;
        self.check_lft_sizes(k.outputs(), k.inputs(), ny, nu)?;
        let (n, nk) = (self.order(), k.order());
        let nz = self.outputs() - ny;
        let nw = self.inputs() - nu;
        let a = &self.a;
        let b1 = self.b.columns(0, nw);
        let b2 = self.b.columns(nw, nu);
        let c1 = self.c.rows(0, nz);
        let c2 = self.c.rows(nz, ny);
        let d11 = self.d.view((0, 0), (nz, nw));
        let d12 = self.d.view((0, nw), (nz, nu));
        let d21 = self.d.view((nz, 0), (ny, nw));
        let d22 = self.d.view((nz, nw), (ny, nu));

        // y = M (C2 x + D22 Ck xk + D21 w), M = (I - D22 Dk)^-1; u = Dk y + Ck xk.
        let m = (DMatrix::identity(ny, ny) - d22 * &k.d)
            .try_inverse()
            .ok_or(InterconnectError::IllPosed)?;
        let nt = n + nk + nw;
        let mut y_of = DMatrix::zeros(ny, nt);
        y_of.view_mut((0, 0), (ny, n)).copy_from(&c2);
        y_of.view_mut((0, n), (ny, nk)).copy_from(&(d22 * &k.c));
        y_of.view_mut((0, n + nk), (ny, nw)).copy_from(&d21);
        let y_of = &m * y_of;
        let mut u_of = &k.d * &y_of;
        {
            let mut uk = u_of.view_mut((0, n), (nu, nk));
            uk += &k.c;
        }

        // Rows of [x' ; xk' ; z] as functions of [x, xk, w].
        let mut xdot = DMatrix::zeros(n, nt);
        xdot.view_mut((0, 0), (n, n)).copy_from(a);
        xdot.view_mut((0, n + nk), (n, nw)).copy_from(&b1);
        xdot += b2 * &u_of;
        let mut xkdot = DMatrix::zeros(nk, nt);
        xkdot.view_mut((0, n), (nk, nk)).copy_from(&k.a);
        xkdot += &k.b * &y_of;
        let mut z = DMatrix::zeros(nz, nt);
        z.view_mut((0, 0), (nz, n)).copy_from(&c1);
        z.view_mut((0, n + nk), (nz, nw)).copy_from(&d11);
        z += d12 * &u_of;

        let states = vstack(&xdot, &xkdot);
        Ok(StateSpace {
            a: states.columns(0, n + nk).into_owned(),
            b: states.columns(n + nk, nw).into_owned(),
            c: z.columns(0, n + nk).into_owned(),
            d: z.columns(n + nk, nw).into_owned(),
            domain,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::{FrequencyResponse, TransferFunction};
    use num_complex::Complex64;

    fn tf(num: &[f64], den: &[f64]) -> TransferFunction {
        TransferFunction::new(num, den, Domain::Continuous).unwrap()
    }

    fn close(a: Complex64, b: Complex64) -> bool {
        (a - b).norm() <= 1e-10 * (1.0 + b.norm())
    }

    #[test]
    fn series_parallel_feedback_match_rational_algebra() {
        let g = tf(&[1.0, 2.0], &[1.0, 3.0, 5.0]);
        let h = tf(&[4.0], &[1.0, 7.0]);
        let (gs, hs) = (g.to_state_space().unwrap(), h.to_state_space().unwrap());
        let ser = FrequencyResponse::new(&gs.series(&hs).unwrap());
        let par = FrequencyResponse::new(&gs.parallel(&hs).unwrap());
        let fb = FrequencyResponse::new(&gs.feedback(&hs, -1.0).unwrap());
        for w in [0.0, 0.3, 2.0, 40.0] {
            let s = Complex64::new(0.0, w);
            let (gv, hv) = (g.eval(s), h.eval(s));
            assert!(close(ser.siso(w), gv * hv));
            assert!(close(par.siso(w), gv + hv));
            assert!(close(fb.siso(w), gv / (1.0 + gv * hv)));
        }
    }

    #[test]
    fn lft_with_feedthrough_controller() {
        // P = [[P11, P12],[P21, P22]] with scalar blocks realized on one state each,
        // closed by a static gain: F_l = P11 + P12 K (1 - P22 K)^-1 P21.
        let p11 = tf(&[1.0], &[1.0, 1.0]).to_state_space().unwrap();
        let p12 = tf(&[2.0], &[1.0, 2.0]).to_state_space().unwrap();
        let p21 = tf(&[1.0, 0.5], &[1.0, 3.0]).to_state_space().unwrap();
        let p22 = tf(&[0.5], &[1.0, 4.0]).to_state_space().unwrap();
        let top = p11.stack_inputs(&p12).unwrap();
        let bottom = p21.stack_inputs(&p22).unwrap();
        let p = top.stack_outputs(&bottom).unwrap();
        let k = tf(&[3.0, 1.0], &[1.0, 5.0]).to_state_space().unwrap();
        let cl = FrequencyResponse::new(&p.lft_lower(&k, 1, 1).unwrap());
        let kt = tf(&[3.0, 1.0], &[1.0, 5.0]);
        for w in [0.0, 1.0, 10.0] {
            let s = Complex64::new(0.0, w);
            let e = |n: &[f64], d: &[f64]| tf(n, d).eval(s);
            let (a, b, c, dd) = (
                e(&[1.0], &[1.0, 1.0]),
                e(&[2.0], &[1.0, 2.0]),
                e(&[1.0, 0.5], &[1.0, 3.0]),
                e(&[0.5], &[1.0, 4.0]),
            );
            let kv = kt.eval(s);
            let want = a + b * kv / (1.0 - dd * kv) * c;
            assert!(close(cl.siso(w), want), "w={w}");
        }
    }

    #[test]
    fn mismatched_domains_are_refused() {
        let g = tf(&[1.0], &[1.0, 1.0]).to_state_space().unwrap();
        let h = StateSpace {
            domain: Domain::Discrete { dt_s: 0.001 },
            ..g.clone()
        };
        assert!(matches!(g.series(&h), Err(InterconnectError::Domain(..))));
    }
}
