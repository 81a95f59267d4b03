//! SISO transfer functions as coefficient vectors in descending powers of `s` (or `z`).

use nalgebra::DMatrix;
use num_complex::Complex64;

use super::{Domain, StateSpace};

/// Errors building or realizing a transfer function.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TransferFunctionError {
    /// The denominator is empty or all zeros.
    #[error("denominator is empty or zero")]
    ZeroDenominator,
    /// More zeros than poles: no state-space realization exists.
    #[error("improper transfer function: numerator degree {num} > denominator degree {den}")]
    Improper {
        /// Degree of the numerator.
        num: usize,
        /// Degree of the denominator.
        den: usize,
    },
    /// A coefficient is NaN or infinite.
    #[error("coefficient {0} is not finite")]
    NonFinite(f64),
}

/// A SISO rational transfer function `num(s) / den(s)`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransferFunction {
    /// Numerator coefficients, highest power first.
    pub num: Vec<f64>,
    /// Denominator coefficients, highest power first.
    pub den: Vec<f64>,
    /// Continuous (`s`) or discrete (`z`).
    pub domain: Domain,
}

fn strip_leading_zeros(p: &[f64]) -> Vec<f64> {
    let first = p.iter().position(|&c| c != 0.0).unwrap_or(p.len());
    p[first..].to_vec()
}

/// Evaluates a polynomial (highest power first) at a complex point by Horner's rule.
pub(crate) fn polyval(p: &[f64], x: Complex64) -> Complex64 {
    p.iter()
        .fold(Complex64::new(0.0, 0.0), |acc, &c| acc * x + c)
}

/// Product of two polynomials (highest power first).
pub fn poly_mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    if a.is_empty() || b.is_empty() {
        return Vec::new();
    }
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

/// Sum of two polynomials (highest power first), aligned at the constant term.
pub(crate) fn poly_add(a: &[f64], b: &[f64]) -> Vec<f64> {
    let n = a.len().max(b.len());
    let mut out = vec![0.0; n];
    for (k, v) in a.iter().rev().enumerate() {
        out[n - 1 - k] += v;
    }
    for (k, v) in b.iter().rev().enumerate() {
        out[n - 1 - k] += v;
    }
    out
}

impl TransferFunction {
    /// Builds `num/den`, removing leading zero coefficients and checking finiteness.
    pub fn new(num: &[f64], den: &[f64], domain: Domain) -> Result<Self, TransferFunctionError> {
        if let Some(&bad) = num.iter().chain(den).find(|c| !c.is_finite()) {
            return Err(TransferFunctionError::NonFinite(bad));
        }
        let den = strip_leading_zeros(den);
        if den.is_empty() {
            return Err(TransferFunctionError::ZeroDenominator);
        }
        let mut num = strip_leading_zeros(num);
        if num.is_empty() {
            num.push(0.0);
        }
        Ok(Self { num, den, domain })
    }

    /// The zero transfer function `0/1`.
    pub fn zero(domain: Domain) -> Self {
        Self {
            num: vec![0.0],
            den: vec![1.0],
            domain,
        }
    }

    /// Degree of the denominator (the order of a minimal realization at most).
    pub fn order(&self) -> usize {
        self.den.len() - 1
    }

    /// True when the numerator degree does not exceed the denominator degree.
    pub fn is_proper(&self) -> bool {
        self.num.len() <= self.den.len()
    }

    /// Sign of the DC gain (`G(0)` continuous, `G(1)` discrete): +1, -1, or +1 when it
    /// is zero or infinite.
    pub fn dc_sign(&self) -> f64 {
        let x = match self.domain {
            Domain::Continuous => Complex64::new(0.0, 0.0),
            Domain::Discrete { .. } => Complex64::new(1.0, 0.0),
        };
        let g = self.eval(x).re;
        if g.is_finite() && g < 0.0 { -1.0 } else { 1.0 }
    }

    /// Value at a point of the complex plane (for tests and spot checks; frequency
    /// responses of interconnections go through [`super::FrequencyResponse`]).
    pub fn eval(&self, x: Complex64) -> Complex64 {
        polyval(&self.num, x) / polyval(&self.den, x)
    }

    /// Sum `self + other` (same domain).
    pub fn add(&self, other: &TransferFunction) -> Result<TransferFunction, TransferFunctionError> {
        let num = poly_add(
            &poly_mul(&self.num, &other.den),
            &poly_mul(&other.num, &self.den),
        );
        let den = poly_mul(&self.den, &other.den);
        TransferFunction::new(&num, &den, self.domain)
    }

    /// Tustin's map `s = (2/dt)(z - 1)/(z + 1)` applied to the coefficients: the
    /// discrete transfer function whose response at `w` is this one's at the warped
    /// frequency `(2/dt) tan(w dt / 2)`. The result is normalized to a monic denominator.
    pub fn tustin(&self, dt_s: f64) -> Result<TransferFunction, TransferFunctionError> {
        let n = self.order().max(self.num.len() - 1);
        let c = 2.0 / dt_s;
        // sum_i p_i s^i (z+1)^n  ->  sum_i p_i c^i (z-1)^i (z+1)^(n-i)
        let map = |p: &[f64]| {
            let deg = p.len() - 1;
            let mut out = vec![0.0];
            for (k, coef) in p.iter().enumerate() {
                let i = deg - k;
                let mut term = vec![coef * c.powi(i as i32)];
                for _ in 0..i {
                    term = poly_mul(&term, &[1.0, -1.0]);
                }
                for _ in 0..(n - i) {
                    term = poly_mul(&term, &[1.0, 1.0]);
                }
                out = poly_add(&out, &term);
            }
            out
        };
        // Monic first: the loaders bound coefficients in monic form, and a large leading
        // coefficient times c^n would overflow (`tf = 1e308` in a PID's filter).
        let lead_s = self
            .den
            .iter()
            .copied()
            .find(|v| *v != 0.0)
            .ok_or(TransferFunctionError::ZeroDenominator)?;
        let monic = |p: &[f64]| p.iter().map(|v| v / lead_s).collect::<Vec<_>>();
        let num = map(&monic(&self.num));
        let den = map(&monic(&self.den));
        let lead = den
            .iter()
            .copied()
            .find(|v| *v != 0.0)
            .ok_or(TransferFunctionError::ZeroDenominator)?;
        let norm = |p: Vec<f64>| p.into_iter().map(|v| v / lead).collect::<Vec<_>>();
        TransferFunction::new(&norm(num), &norm(den), Domain::Discrete { dt_s })
    }

    /// Controllable canonical realization. The result is then balanced, since printed
    /// controllers (coefficients near 1e10) give badly scaled companion matrices.
    pub fn to_state_space(&self) -> Result<StateSpace, TransferFunctionError> {
        if !self.is_proper() {
            return Err(TransferFunctionError::Improper {
                num: self.num.len() - 1,
                den: self.order(),
            });
        }
        let n = self.order();
        let lead = self.den[0];
        let den: Vec<f64> = self.den.iter().map(|c| c / lead).collect();
        // Pad the numerator to length n+1 and normalize.
        let mut num = vec![0.0; n + 1 - self.num.len()];
        num.extend(self.num.iter().map(|c| c / lead));
        let d0 = num[0];
        // Strictly proper remainder: num - d0*den, coefficients of s^{n-1} .. s^0.
        let rem: Vec<f64> = (1..=n).map(|i| num[i] - d0 * den[i]).collect();
        let mut a = DMatrix::zeros(n, n);
        for j in 0..n {
            a[(0, j)] = -den[j + 1];
        }
        for i in 1..n {
            a[(i, i - 1)] = 1.0;
        }
        let mut b = DMatrix::zeros(n, 1);
        if n > 0 {
            b[(0, 0)] = 1.0;
        }
        let c = DMatrix::from_row_slice(1, n, &rem);
        let d = DMatrix::from_element(1, 1, d0);
        let ss = StateSpace {
            a,
            b,
            c,
            d,
            domain: self.domain,
        };
        Ok(ss.balanced())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::FrequencyResponse;

    #[test]
    fn realization_matches_direct_evaluation() {
        // The paper's K1(s), eq. in Section 4.2: coefficients spanning ten decades.
        let tf = TransferFunction::new(
            &[4953.0, 2.925e7, 4.346e10, -8.294e9],
            &[1.0, 3208.0, 8.408e6, 8.026e9],
            Domain::Continuous,
        )
        .unwrap();
        let ss = tf.to_state_space().unwrap();
        let fr = FrequencyResponse::new(&ss);
        for w in [0.0, 1.0, 37.7, 1000.0, 1e5] {
            let direct = tf.eval(Complex64::new(0.0, w));
            let via_ss = fr.siso(w);
            assert!(
                (direct - via_ss).norm() < 1e-10 * direct.norm(),
                "w={w}: {direct} vs {via_ss}"
            );
        }
    }

    #[test]
    fn improper_is_refused_and_leading_zeros_dropped() {
        let tf = TransferFunction::new(&[0.0, 1.0, 0.0], &[0.0, 1.0], Domain::Continuous).unwrap();
        assert_eq!(tf.num, vec![1.0, 0.0]);
        assert_eq!(tf.den, vec![1.0]);
        assert_eq!(
            tf.to_state_space(),
            Err(TransferFunctionError::Improper { num: 1, den: 0 })
        );
        assert_eq!(
            TransferFunction::new(&[1.0], &[0.0], Domain::Continuous),
            Err(TransferFunctionError::ZeroDenominator)
        );
    }

    #[test]
    fn tustin_of_coefficients_matches_the_warped_response() {
        let tf = TransferFunction::new(
            &[-2180.0, -7.023e6, -1.984e9, -7.179e11],
            &[1.0, 1444.0, 2.133e6, 4.533e8],
            Domain::Continuous,
        )
        .unwrap();
        let dt = 1e-3;
        let d = tf.tustin(dt).unwrap();
        assert_eq!(d.den[0], 1.0);
        for w in [1.0, 100.0, 2000.0] {
            let z = Complex64::from_polar(1.0, w * dt);
            let wc = 2.0 / dt * (w * dt / 2.0).tan();
            let want = tf.eval(Complex64::new(0.0, wc));
            assert!((d.eval(z) - want).norm() < 1e-9 * want.norm(), "w={w}");
        }
        // A PI controller: 1 + 1/s has an integrator that maps to a pole at z = 1.
        let pi = TransferFunction::new(&[1.0, 1.0], &[1.0, 0.0], Domain::Continuous).unwrap();
        let pd = pi.tustin(0.01).unwrap();
        assert!(polyval(&pd.den, Complex64::new(1.0, 0.0)).norm() < 1e-14);
        // A leading coefficient near f64::MAX (a PID filter kd s/(tf s + 1) with
        // tf = 1e308): made monic before the map, so 2/dt times it does not overflow.
        let big = TransferFunction::new(&[-50.0, 0.0], &[1e308, 1.0], Domain::Continuous)
            .unwrap()
            .tustin(dt)
            .unwrap();
        assert!(
            big.num.iter().chain(&big.den).all(|v| v.is_finite()),
            "{big:?}"
        );
        let w = 100.0;
        let wc = 2.0 / dt * (w * dt / 2.0_f64).tan();
        // The reference in monic form too (1e308 j wc itself would overflow).
        let jw = Complex64::new(0.0, wc);
        let want = (-50.0 / 1e308) * jw / (jw + 1e-308);
        let got = big.eval(Complex64::from_polar(1.0, w * dt));
        assert!((got - want).norm() <= 1e-9 * want.norm(), "{got} vs {want}");
    }

    #[test]
    fn sum_of_fractions() {
        let a = TransferFunction::new(&[1.0], &[1.0, 1.0], Domain::Continuous).unwrap();
        let b = TransferFunction::new(&[2.0, 0.0], &[1.0, 3.0], Domain::Continuous).unwrap();
        let s = Complex64::new(0.3, 2.0);
        assert!((a.add(&b).unwrap().eval(s) - (a.eval(s) + b.eval(s))).norm() < 1e-14);
    }

    #[test]
    fn static_gain_realizes_without_states() {
        let tf = TransferFunction::new(&[3.0], &[2.0], Domain::Continuous).unwrap();
        let ss = tf.to_state_space().unwrap();
        assert_eq!(ss.order(), 0);
        assert_eq!(ss.d[(0, 0)], 1.5);
    }
}
