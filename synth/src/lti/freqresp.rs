//! Frequency response from a state-space realization through a Hessenberg reduction.
//!
//! `A = Q H Q^T` is computed once (orthogonal `Q`, upper Hessenberg `H`); each frequency
//! then costs one `O(n^2)` Hessenberg solve of `(sI - H) X = Q^T B` (Laub, 1981). This
//! keeps the digits a closed loop loses when its transfer functions are multiplied out
//! into high-order polynomials, and is the method of MATLAB's and Slycot's `freqresp`.

use nalgebra::{DMatrix, Hessenberg};
use num_complex::Complex64;

use super::{Domain, ImproperStateSpace, StateSpace};

/// A system prepared for repeated frequency-response evaluation.
#[derive(Debug, Clone)]
pub struct FrequencyResponse {
    n: usize,
    /// Upper Hessenberg form of the balanced `A`, row-major.
    h: Vec<f64>,
    /// `Q^T B`, column-major, n x m.
    qb: DMatrix<f64>,
    /// `C Q`, p x n.
    cq: DMatrix<f64>,
    d: DMatrix<f64>,
    /// Coefficient of `s` for an [`ImproperStateSpace`]; `None` when proper.
    e: Option<DMatrix<f64>>,
    domain: Domain,
}

impl FrequencyResponse {
    /// Balances and reduces `sys` to Hessenberg form.
    pub fn new(sys: &StateSpace) -> Self {
        let bal = sys.balanced();
        let n = bal.order();
        let (qb, cq, h) = if n == 0 {
            (bal.b.clone(), bal.c.clone(), Vec::new())
        } else {
            let (q, hm) = Hessenberg::new(bal.a.clone()).unpack();
            let mut h = vec![0.0; n * n];
            for i in 0..n {
                for j in i.saturating_sub(1)..n {
                    h[i * n + j] = hm[(i, j)];
                }
            }
            (q.transpose() * &bal.b, &bal.c * &q, h)
        };
        Self {
            n,
            h,
            qb,
            cq,
            d: bal.d,
            e: None,
            domain: bal.domain,
        }
    }

    /// Prepares `G(s) = proper(s) + s E`.
    pub fn improper(sys: &ImproperStateSpace) -> Self {
        let mut fr = Self::new(&sys.proper);
        if !sys.is_proper() {
            fr.e = Some(sys.e.clone());
        }
        fr
    }

    /// True when the response grows without bound as `w -> inf`.
    pub fn is_improper(&self) -> bool {
        self.e.is_some()
    }

    /// Number of outputs.
    pub fn outputs(&self) -> usize {
        self.d.nrows()
    }

    /// Number of inputs.
    pub fn inputs(&self) -> usize {
        self.d.ncols()
    }

    /// The complex point where a frequency `w_rad_s` lands: `j w` or `exp(j w dt)`.
    pub fn point(&self, w_rad_s: f64) -> Complex64 {
        match self.domain {
            Domain::Continuous => Complex64::new(0.0, w_rad_s),
            Domain::Discrete { dt_s } => Complex64::from_polar(1.0, w_rad_s * dt_s),
        }
    }

    /// `G` at an arbitrary complex point `x` (`s` or `z`).
    pub fn at_point(&self, x: Complex64) -> DMatrix<Complex64> {
        let (p, m) = self.d.shape();
        let mut g = self.d.map(|v| Complex64::new(v, 0.0));
        if let Some(e) = &self.e {
            g += e.map(|v| x * v);
        }
        if self.n == 0 {
            return g;
        }
        let mut work = vec![Complex64::new(0.0, 0.0); self.n * self.n];
        let mut rhs = vec![Complex64::new(0.0, 0.0); self.n];
        for col in 0..m {
            if !self.solve(x, col, &mut work, &mut rhs) {
                return DMatrix::from_element(p, m, Complex64::new(f64::INFINITY, 0.0));
            }
            for row in 0..p {
                let mut acc = Complex64::new(0.0, 0.0);
                for (k, r) in rhs.iter().enumerate() {
                    acc += *r * self.cq[(row, k)];
                }
                g[(row, col)] += acc;
            }
        }
        g
    }

    /// `G(j w)` (continuous) or `G(exp(j w dt))` (discrete); `w = inf` gives `D` in
    /// continuous time.
    pub fn at(&self, w_rad_s: f64) -> DMatrix<Complex64> {
        if w_rad_s.is_infinite() && self.domain == Domain::Continuous {
            return self.at_infinity();
        }
        self.at_point(self.point(w_rad_s))
    }

    /// The (0, 0) entry of [`Self::at`]: the response of a SISO system.
    pub fn siso(&self, w_rad_s: f64) -> Complex64 {
        if w_rad_s.is_infinite() && self.domain == Domain::Continuous {
            return self.at_infinity()[(0, 0)];
        }
        let x = self.point(w_rad_s);
        let mut acc = Complex64::new(self.d[(0, 0)], 0.0);
        if let Some(e) = &self.e {
            acc += x * e[(0, 0)];
        }
        if self.n == 0 {
            return acc;
        }
        let mut work = vec![Complex64::new(0.0, 0.0); self.n * self.n];
        let mut rhs = vec![Complex64::new(0.0, 0.0); self.n];
        if !self.solve(x, 0, &mut work, &mut rhs) {
            return Complex64::new(f64::INFINITY, 0.0);
        }
        for (k, r) in rhs.iter().enumerate() {
            acc += *r * self.cq[(0, k)];
        }
        acc
    }

    /// The limit as `w -> inf` in continuous time: `D`, or infinite where `E != 0`.
    fn at_infinity(&self) -> DMatrix<Complex64> {
        let mut g = self.d.map(|v| Complex64::new(v, 0.0));
        if let Some(e) = &self.e {
            for (gv, ev) in g.iter_mut().zip(e.iter()) {
                if *ev != 0.0 {
                    *gv = Complex64::new(f64::INFINITY, 0.0);
                }
            }
        }
        g
    }

    /// Largest singular value of `G` at `w_rad_s` (the modulus for a SISO system).
    pub fn sigma_max(&self, w_rad_s: f64) -> f64 {
        if self.d.shape() == (1, 1) {
            return self.siso(w_rad_s).norm();
        }
        let g = self.at(w_rad_s);
        if g.iter().any(|v| !v.re.is_finite()) {
            return f64::INFINITY;
        }
        g.singular_values().max()
    }

    /// Solves `(x I - H) v = (Q^T B)[:, col]` into `rhs` by Gaussian elimination with
    /// partial pivoting that respects the Hessenberg structure. Returns false when `x`
    /// is (numerically) an eigenvalue.
    fn solve(&self, x: Complex64, col: usize, m: &mut [Complex64], rhs: &mut [Complex64]) -> bool {
        let n = self.n;
        for i in 0..n {
            for j in 0..n {
                m[i * n + j] = Complex64::new(-self.h[i * n + j], 0.0);
            }
            m[i * n + i] += x;
            rhs[i] = Complex64::new(self.qb[(i, col)], 0.0);
        }
        for k in 0..n.saturating_sub(1) {
            if m[(k + 1) * n + k].norm_sqr() > m[k * n + k].norm_sqr() {
                for j in k..n {
                    m.swap(k * n + j, (k + 1) * n + j);
                }
                rhs.swap(k, k + 1);
            }
            let piv = m[k * n + k];
            if piv == Complex64::new(0.0, 0.0) {
                return false;
            }
            let l = m[(k + 1) * n + k] / piv;
            if l != Complex64::new(0.0, 0.0) {
                for j in (k + 1)..n {
                    let v = m[k * n + j];
                    m[(k + 1) * n + j] -= l * v;
                }
                let r = rhs[k];
                rhs[k + 1] -= l * r;
            }
        }
        for i in (0..n).rev() {
            let mut acc = rhs[i];
            for j in (i + 1)..n {
                acc -= m[i * n + j] * rhs[j];
            }
            let piv = m[i * n + i];
            if piv == Complex64::new(0.0, 0.0) {
                return false;
            }
            rhs[i] = acc / piv;
        }
        rhs.iter().all(|v| v.re.is_finite() && v.im.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::TransferFunction;
    use nalgebra::dmatrix;

    #[test]
    fn second_order_resonance_closed_form() {
        // G = wn^2 / (s^2 + 2 zeta wn s + wn^2): |G(j wn)| = 1 / (2 zeta) exactly.
        let (wn, zeta) = (50.0, 0.05);
        let g = TransferFunction::new(
            &[wn * wn],
            &[1.0, 2.0 * zeta * wn, wn * wn],
            Domain::Continuous,
        )
        .unwrap()
        .to_state_space()
        .unwrap();
        let fr = FrequencyResponse::new(&g);
        assert!((fr.siso(wn).norm() - 1.0 / (2.0 * zeta)).abs() < 1e-12);
        // Phase -90 deg at resonance.
        assert!((fr.siso(wn).arg() + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(fr.siso(f64::INFINITY).norm(), 0.0);
    }

    #[test]
    fn mimo_and_discrete_points() {
        // Diagonal MIMO system diag(1/(s+1), 2/(s+2)): sigma_max(j0) = 1.
        let sys = StateSpace::new(
            dmatrix![-1.0, 0.0; 0.0, -2.0],
            dmatrix![1.0, 0.0; 0.0, 2.0],
            dmatrix![1.0, 0.0; 0.0, 1.0],
            dmatrix![0.0, 0.0; 0.0, 0.0],
            Domain::Continuous,
        )
        .unwrap();
        let fr = FrequencyResponse::new(&sys);
        assert!((fr.sigma_max(0.0) - 1.0).abs() < 1e-12);
        // Discrete integrator-like pole z = 0.5 with dt = 0.1: G(1) = 1 / (1 - 0.5).
        let dsys = StateSpace::new(
            dmatrix![0.5],
            dmatrix![1.0],
            dmatrix![1.0],
            dmatrix![0.0],
            Domain::Discrete { dt_s: 0.1 },
        )
        .unwrap();
        let dfr = FrequencyResponse::new(&dsys);
        assert!((dfr.siso(0.0).re - 2.0).abs() < 1e-12);
        // At Nyquist z = -1: G = 1 / (-1 - 0.5).
        let nyq = std::f64::consts::PI / 0.1;
        assert!((dfr.siso(nyq) - Complex64::new(-1.0 / 1.5, 0.0)).norm() < 1e-12);
    }
}
