//! The discrete stiffness controller `u = K1 y + K2 e` as the loop runs it: one
//! state-space update per cycle on preallocated storage (no allocation, no lock).

use sea_synth::controller::{Controller, DiscreteController};
use sea_synth::lti::InterconnectError;

/// `x[k+1] = A x[k] + B [y; e]`, `u[k] = C x[k] + D [y; e]`: the `[discrete]` table of a
/// controller file (or its discretization at the loop rate) realized once at load.
#[derive(Debug, Clone)]
pub struct ControlLaw {
    n: usize,
    /// Row-major `n x n`.
    a: Vec<f64>,
    /// Row-major `n x 2`.
    b: Vec<f64>,
    c: Vec<f64>,
    d: [f64; 2],
    x: Vec<f64>,
    next: Vec<f64>,
}

impl ControlLaw {
    /// Realizes a discrete controller (balanced companion form of each channel).
    pub fn new(k: &DiscreteController) -> Result<Self, InterconnectError> {
        let ss = k.realize()?;
        let n = ss.order();
        let mut a = Vec::with_capacity(n * n);
        let mut b = Vec::with_capacity(n * 2);
        for i in 0..n {
            for j in 0..n {
                a.push(ss.a[(i, j)]);
            }
            b.push(ss.b[(i, 0)]);
            b.push(ss.b[(i, 1)]);
        }
        Ok(Self {
            n,
            a,
            b,
            c: (0..n).map(|j| ss.c[(0, j)]).collect(),
            d: [ss.d[(0, 0)], ss.d[(0, 1)]],
            x: vec![0.0; n],
            next: vec![0.0; n],
        })
    }

    /// The law of `controller` at `rate_hz` (its `[discrete]` table when it is at that
    /// rate, otherwise its discretization with a one-sample delay).
    pub fn of(controller: &Controller, rate_hz: f64) -> Result<Self, InterconnectError> {
        Self::new(&controller.discrete_at(rate_hz))
    }

    /// Number of states.
    pub fn order(&self) -> usize {
        self.n
    }

    /// One cycle: the command for measurement `y` and error `e`, then the state update.
    pub fn step(&mut self, y: f64, e: f64) -> f64 {
        let n = self.n;
        let mut u = self.d[0] * y + self.d[1] * e;
        for i in 0..n {
            u += self.c[i] * self.x[i];
            let row = &self.a[i * n..(i + 1) * n];
            let mut acc = self.b[2 * i] * y + self.b[2 * i + 1] * e;
            for (aij, xj) in row.iter().zip(&self.x) {
                acc += aij * xj;
            }
            self.next[i] = acc;
        }
        std::mem::swap(&mut self.x, &mut self.next);
        u
    }

    /// Clears the state (before the loop starts tracking).
    pub fn reset(&mut self) {
        self.x.fill(0.0);
    }

    /// Whether every state is finite (a non-finite state is a fault).
    pub fn is_finite(&self) -> bool {
        self.x.iter().all(|v| v.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sea_synth::lti::{Domain, TransferFunction};

    /// Against the difference equations of the transfer functions themselves: for
    /// `K2 = (b0 z + b1)/(z + a1)`, `u[k] = -a1 u[k-1] + b0 e[k] + b1 e[k-1]`.
    #[test]
    fn steps_like_the_difference_equation() {
        let d = Domain::Discrete { dt_s: 1e-3 };
        let k = DiscreteController::new(
            1000.0,
            1,
            TransferFunction::new(&[0.5], &[1.0], d).unwrap(),
            TransferFunction::new(&[2.0, -1.5], &[1.0, -0.9], d).unwrap(),
        )
        .unwrap();
        let mut law = ControlLaw::new(&k).unwrap();
        let (mut u1, mut e1) = (0.0, 0.0);
        for i in 0..50 {
            let (y, e) = ((i as f64 * 0.3).sin(), (i as f64 * 0.17).cos());
            let want_k2 = 0.9 * u1 + 2.0 * e - 1.5 * e1;
            let got = law.step(y, e);
            assert!((got - (0.5 * y + want_k2)).abs() < 1e-12, "step {i}");
            (u1, e1) = (want_k2, e);
        }
        law.reset();
        assert!(law.is_finite());
        assert!((law.step(0.0, 1.0) - 2.0).abs() < 1e-12);
    }
}
