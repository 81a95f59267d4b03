//! MIMO state-space systems `x' = A x + B u, y = C x + D u` (continuous) or
//! `x[k+1] = A x[k] + B u[k], y[k] = C x[k] + D u[k]` (discrete).

use nalgebra::{DMatrix, DVector};
use num_complex::Complex64;

/// Whether a system lives in continuous time or is sampled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Domain {
    /// Continuous time, Laplace variable `s`.
    Continuous,
    /// Discrete time with sample period `dt_s` seconds, variable `z`.
    Discrete {
        /// Sample period in seconds.
        dt_s: f64,
    },
}

impl Domain {
    /// The sample period, or `None` in continuous time.
    pub fn dt_s(self) -> Option<f64> {
        match self {
            Domain::Continuous => None,
            Domain::Discrete { dt_s } => Some(dt_s),
        }
    }
}

/// Errors building or combining state-space systems.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum StateSpaceError {
    /// The four matrices do not have compatible sizes.
    #[error("state-space dimensions do not fit: {0}")]
    Dimensions(String),
    /// A matrix entry is NaN or infinite.
    #[error("state-space matrix {0} has a non-finite entry")]
    NonFinite(&'static str),
    /// The poles could not be computed (a non-finite `A`, or no convergence).
    #[error("poles: {0}")]
    Eigen(#[from] super::EigenError),
}

/// Most sweeps [`StateSpace::balanced`] makes.
pub const BALANCE_SWEEPS: usize = 100;

/// Most powers of two one balancing step scales by (the exponent range of `f64` is
/// about 2100 binary orders).
pub const BALANCE_STEPS: usize = 2200;

/// A MIMO state-space realization.
#[derive(Debug, Clone, PartialEq)]
pub struct StateSpace {
    /// State matrix (n x n).
    pub a: DMatrix<f64>,
    /// Input matrix (n x m).
    pub b: DMatrix<f64>,
    /// Output matrix (p x n).
    pub c: DMatrix<f64>,
    /// Feedthrough matrix (p x m).
    pub d: DMatrix<f64>,
    /// Continuous or discrete time.
    pub domain: Domain,
}

impl StateSpace {
    /// Builds a system after checking the sizes and that every entry is finite.
    pub fn new(
        a: DMatrix<f64>,
        b: DMatrix<f64>,
        c: DMatrix<f64>,
        d: DMatrix<f64>,
        domain: Domain,
    ) -> Result<Self, StateSpaceError> {
        let n = a.nrows();
        if a.ncols() != n {
            return Err(StateSpaceError::Dimensions(format!(
                "A is {}x{}, not square",
                a.nrows(),
                a.ncols()
            )));
        }
        if b.nrows() != n || c.ncols() != n || d.nrows() != c.nrows() || d.ncols() != b.ncols() {
            return Err(StateSpaceError::Dimensions(format!(
                "A {}x{}, B {}x{}, C {}x{}, D {}x{}",
                a.nrows(),
                a.ncols(),
                b.nrows(),
                b.ncols(),
                c.nrows(),
                c.ncols(),
                d.nrows(),
                d.ncols()
            )));
        }
        for (name, m) in [("A", &a), ("B", &b), ("C", &c), ("D", &d)] {
            if m.iter().any(|v| !v.is_finite()) {
                return Err(StateSpaceError::NonFinite(name));
            }
        }
        if let Domain::Discrete { dt_s } = domain
            && !(dt_s.is_finite() && dt_s > 0.0)
        {
            return Err(StateSpaceError::Dimensions(format!(
                "sample period {dt_s} s is not positive"
            )));
        }
        Ok(Self { a, b, c, d, domain })
    }

    /// A static gain `y = D u` with no states.
    pub fn gain(d: DMatrix<f64>, domain: Domain) -> Self {
        let (p, m) = d.shape();
        Self {
            a: DMatrix::zeros(0, 0),
            b: DMatrix::zeros(0, m),
            c: DMatrix::zeros(p, 0),
            d,
            domain,
        }
    }

    /// True when every entry of `A`, `B`, `C` and `D` is finite.
    pub fn is_finite(&self) -> bool {
        [&self.a, &self.b, &self.c, &self.d]
            .iter()
            .all(|m| m.iter().all(|v| v.is_finite()))
    }

    /// Number of states.
    pub fn order(&self) -> usize {
        self.a.nrows()
    }

    /// Number of inputs.
    pub fn inputs(&self) -> usize {
        self.b.ncols()
    }

    /// Number of outputs.
    pub fn outputs(&self) -> usize {
        self.c.nrows()
    }

    /// The subsystem from the listed inputs to the listed outputs (same states).
    pub fn subsystem(&self, outputs: &[usize], inputs: &[usize]) -> Self {
        let b = self.b.select_columns(inputs);
        let c = self.c.select_rows(outputs);
        let d = self.d.select_rows(outputs).select_columns(inputs);
        Self {
            a: self.a.clone(),
            b,
            c,
            d,
            domain: self.domain,
        }
    }

    /// The same system with the output signs flipped.
    pub fn negate(&self) -> Self {
        Self {
            c: -&self.c,
            d: -&self.d,
            ..self.clone()
        }
    }

    /// Poles: the eigenvalues of (the balanced) `A`, by the bounded decomposition of
    /// [`super::eigen::eigenvalues`]: an error for a non-finite `A` or no convergence.
    pub fn try_poles(&self) -> Result<Vec<Complex64>, StateSpaceError> {
        if self.order() == 0 {
            return Ok(Vec::new());
        }
        Ok(super::eigen::eigenvalues(&self.balanced().a)?)
    }

    /// Poles, as [`Self::try_poles`]; where that fails, `order()` NaN poles, which make
    /// [`Self::spectral_abscissa`] NaN and [`Self::is_stable`] false (not shown stable).
    pub fn poles(&self) -> Vec<Complex64> {
        self.try_poles()
            .unwrap_or_else(|_| vec![Complex64::new(f64::NAN, f64::NAN); self.order()])
    }

    /// Spectral abscissa (continuous: largest real part of a pole) or spectral radius
    /// (discrete: largest pole modulus). `-inf` / `0` for a static gain; NaN when the poles
    /// cannot be computed (see [`Self::poles`]).
    pub fn spectral_abscissa(&self) -> f64 {
        let poles = self.poles();
        // f64::max drops a NaN; a pole that could not be computed must not.
        let max = |m: f64, x: f64| {
            if m.is_nan() || x.is_nan() {
                f64::NAN
            } else {
                m.max(x)
            }
        };
        match self.domain {
            Domain::Continuous => poles.iter().map(|p| p.re).fold(f64::NEG_INFINITY, max),
            Domain::Discrete { .. } => poles.iter().map(|p| p.norm()).fold(0.0, max),
        }
    }

    /// Asymptotic stability: every pole in the open left half-plane (continuous) or inside
    /// the open unit disc (discrete). False when the poles cannot be computed.
    pub fn is_stable(&self) -> bool {
        let a = self.spectral_abscissa();
        match self.domain {
            Domain::Continuous => a < 0.0,
            Domain::Discrete { .. } => a < 1.0,
        }
    }

    /// A similarity transform `T^-1 A T` with `T` diagonal (powers of two), which
    /// equalizes row and column norms of `A` (Parlett-Reinsch balancing, as LAPACK's
    /// `dgebal` without permutation). Controllers printed with coefficients around 1e10
    /// give companion matrices whose eigenvalues and responses lose digits without it.
    ///
    /// Bounded: at most [`BALANCE_SWEEPS`] sweeps, and each scale factor at most
    /// [`BALANCE_STEPS`] powers of two (beyond the range of `f64`). A system with a
    /// non-finite entry (see [`StateSpace::is_finite`]) is returned unbalanced: callers
    /// that load input check finiteness first and refuse with a typed error.
    pub fn balanced(&self) -> Self {
        let n = self.order();
        if n == 0 || !self.is_finite() {
            return self.clone();
        }
        let mut a = self.a.clone();
        let mut scale = DVector::<f64>::from_element(n, 1.0);
        const RADIX: f64 = 2.0;
        let mut converged = false;
        let mut sweeps = 0;
        while !converged && sweeps < BALANCE_SWEEPS {
            converged = true;
            sweeps += 1;
            for i in 0..n {
                let mut c = 0.0;
                let mut r = 0.0;
                for j in 0..n {
                    if j != i {
                        c += a[(j, i)].abs();
                        r += a[(i, j)].abs();
                    }
                }
                if c == 0.0 || r == 0.0 {
                    continue;
                }
                let s = c + r;
                let mut f = 1.0;
                let mut cc = c;
                let mut rr = r;
                if !s.is_finite() {
                    // The row or column sum overflows: no power of two equalizes it.
                    continue;
                }
                let mut steps = 0;
                while cc < rr / RADIX && steps < BALANCE_STEPS {
                    cc *= RADIX;
                    rr /= RADIX;
                    f *= RADIX;
                    steps += 1;
                }
                while cc >= rr * RADIX && steps < BALANCE_STEPS {
                    cc /= RADIX;
                    rr *= RADIX;
                    f /= RADIX;
                    steps += 1;
                }
                if (cc + rr) < 0.95 * s && f.is_finite() && f > 0.0 {
                    converged = false;
                    scale[i] *= f;
                    for j in 0..n {
                        a[(i, j)] /= f;
                        a[(j, i)] *= f;
                    }
                }
            }
        }
        let mut b = self.b.clone();
        let mut c = self.c.clone();
        for i in 0..n {
            b.row_mut(i).scale_mut(1.0 / scale[i]);
            c.column_mut(i).scale_mut(scale[i]);
        }
        Self {
            a,
            b,
            c,
            d: self.d.clone(),
            domain: self.domain,
        }
    }

    /// The DC gain `G(0)` (continuous) or `G(1)` (discrete); `None` when a pole sits there.
    pub fn dc_gain(&self) -> Option<DMatrix<f64>> {
        let n = self.order();
        if n == 0 {
            return Some(self.d.clone());
        }
        let m = match self.domain {
            Domain::Continuous => -self.a.clone(),
            Domain::Discrete { .. } => DMatrix::identity(n, n) - &self.a,
        };
        let x = m.lu().solve(&self.b)?;
        let g = &self.c * x + &self.d;
        g.iter().all(|v| v.is_finite()).then_some(g)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::dmatrix;

    #[test]
    fn rejects_mismatched_sizes_and_nan() {
        let r = StateSpace::new(
            dmatrix![1.0, 0.0; 0.0, 1.0],
            dmatrix![1.0; 1.0; 1.0],
            dmatrix![1.0, 0.0],
            dmatrix![0.0],
            Domain::Continuous,
        );
        assert!(matches!(r, Err(StateSpaceError::Dimensions(_))));
        let r = StateSpace::new(
            dmatrix![f64::NAN],
            dmatrix![1.0],
            dmatrix![1.0],
            dmatrix![0.0],
            Domain::Continuous,
        );
        assert_eq!(r, Err(StateSpaceError::NonFinite("A")));
    }

    #[test]
    fn balancing_keeps_poles_and_dc_gain() {
        // Companion form of (s+1)(s+1e3)(s+1e6): entries spanning twelve decades.
        let a = dmatrix![-1_001_001.0, -1_001_001_000.0, -1e9; 1.0, 0.0, 0.0; 0.0, 1.0, 0.0];
        let sys = StateSpace::new(
            a,
            dmatrix![1.0; 0.0; 0.0],
            dmatrix![0.0, 0.0, 1e9],
            dmatrix![0.0],
            Domain::Continuous,
        )
        .unwrap();
        let bal = sys.balanced();
        let mut p: Vec<f64> = sys.poles().iter().map(|p| p.re).collect();
        p.sort_by(f64::total_cmp);
        for (got, want) in p.iter().zip([-1e6, -1e3, -1.0]) {
            assert!((got - want).abs() < 1e-9 * want.abs(), "{got} vs {want}");
        }
        let g0 = bal.dc_gain().unwrap()[(0, 0)];
        assert!((g0 - 1.0).abs() < 1e-12);
    }

    #[test]
    fn stability_in_both_domains() {
        let c = StateSpace::new(
            dmatrix![-1.0],
            dmatrix![1.0],
            dmatrix![1.0],
            dmatrix![0.0],
            Domain::Continuous,
        )
        .unwrap();
        assert!(c.is_stable());
        let d = StateSpace {
            domain: Domain::Discrete { dt_s: 0.001 },
            ..c.clone()
        };
        // z = -1 is on the unit circle: not asymptotically stable.
        assert!(!d.is_stable());
    }

    #[test]
    fn balancing_a_non_finite_matrix_returns() {
        // A struct literal: `new` refuses the infinite entry, but a product of finite
        // systems can overflow. The balancing loop used to spin forever on it.
        let sys = StateSpace {
            a: dmatrix![-1.0, f64::INFINITY; 1.0, 0.0],
            b: dmatrix![1.0; 0.0],
            c: dmatrix![0.0, 1.0],
            d: dmatrix![0.0],
            domain: Domain::Continuous,
        };
        assert!(!sys.is_finite());
        let bal = sys.balanced();
        assert_eq!(bal, sys, "left as it is");
        // A finite matrix whose row and column sums overflow: the bounded loop returns.
        let big = StateSpace {
            a: dmatrix![-1e308, 1e308, 1e308; 1e-300, 0.0, 1e308; 0.0, 1e-300, 0.0],
            b: dmatrix![1.0; 0.0; 0.0],
            c: dmatrix![0.0, 0.0, 1.0],
            d: dmatrix![0.0],
            domain: Domain::Continuous,
        };
        let _ = big.balanced();
    }
}
