//! Tunable controller structures and their parameterization.
//!
//! Parameters are scaled so that the paper's controllers have entries of order one:
//! rational channels are written in the normalized variable `s~ = s / W_S` with gains in
//! units of `G_S`, so a controller with poles near 1e3 rad/s and gains near 1e3 (the
//! paper's) has coefficients near 1 rather than spanning ten decades.

use std::fmt;
use std::str::FromStr;

use num_complex::Complex64;

use crate::controller::{Channel, Controller};
use crate::lti::{Domain, TransferFunction, TransferFunctionError};

/// Frequency scale of the normalized variable, rad/s.
const W_S: f64 = 1000.0;
/// Gain scale of the rational channels' numerators.
const G_S: f64 = 1000.0;
/// Scales of the PID gains `kp`, `ki`, `kd` and of the filter time constant.
const PID_SCALE: [f64; 3] = [1000.0, 100.0, 10.0];
const TF_SCALE_S: f64 = 0.01;

/// A fixed controller structure, as named on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Structure {
    /// `order:N`: `K1` and `K2` proper transfer functions of order `N`, each with its
    /// own poles (the paper's case is `N = 3`).
    Order(usize),
    /// `ss:N`: a 1x2 system of order `N`, `K1` and `K2` sharing their poles.
    SharedPole(usize),
    /// `pid`: `K1 = 0`, `K2 = kp + ki/s + kd s` (the paper's eq. 13 form).
    Pid,
    /// `pidf`: `K1 = 0`, `K2 = kp + ki/s + kd s/(tf s + 1)` (the paper's H-infinity PID).
    Pidf,
}

impl FromStr for Structure {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let order = |n: &str| -> Result<usize, String> {
            match n.parse::<usize>() {
                Ok(n) if (1..=6).contains(&n) => Ok(n),
                _ => Err(format!("order `{n}` must be an integer 1..=6")),
            }
        };
        match s {
            "pid" => Ok(Structure::Pid),
            "pidf" => Ok(Structure::Pidf),
            _ => {
                if let Some(n) = s.strip_prefix("order:") {
                    Ok(Structure::Order(order(n)?))
                } else if let Some(n) = s.strip_prefix("ss:") {
                    Ok(Structure::SharedPole(order(n)?))
                } else {
                    Err(format!(
                        "unknown structure `{s}`: use order:N, ss:N, pid or pidf"
                    ))
                }
            }
        }
    }
}

impl fmt::Display for Structure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Structure::Order(n) => write!(f, "order:{n}"),
            Structure::SharedPole(n) => write!(f, "ss:{n}"),
            Structure::Pid => f.write_str("pid"),
            Structure::Pidf => f.write_str("pidf"),
        }
    }
}

/// Where a controller is evaluated: in continuous time at `s`, or as the discrete
/// controller the rig runs, at `z = e^{j w dt}`, whose rational parts (Tustin) equal the
/// continuous ones at the warped point `s_w = (2/dt)(z - 1)/(z + 1)` and whose ideal
/// derivative is the backward difference `(1 - 1/z)/dt`.
///
/// Both values are computed once, when the point is made: the synthesis evaluates the
/// controller at the same grid points at every iterate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    /// The point where the rational (Tustin-mapped) parts are evaluated.
    s: Complex64,
    /// The value of an ideal derivative here.
    derivative: Complex64,
}

impl Point {
    /// `s` in the complex plane.
    pub fn continuous(s: Complex64) -> Self {
        Self { s, derivative: s }
    }

    /// The unit-circle point `z = e^{j w dt}` of the controller at period `dt_s`.
    pub fn sampled(z: Complex64, dt_s: f64) -> Self {
        Self {
            s: (z - 1.0) / (z + 1.0) * (2.0 / dt_s),
            derivative: (1.0 - 1.0 / z) / dt_s,
        }
    }
}

/// `K1`, `K2` at a point, and their derivatives with respect to each parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct KEval {
    /// `[K1, K2]`.
    pub k: [Complex64; 2],
    /// `d[K1, K2]/d theta_j` for each parameter `j`.
    pub dk: Vec<[Complex64; 2]>,
}

/// Horner evaluation of a polynomial given lowest power first, and of its basis.
fn poly_lo(c: &[f64], x: Complex64) -> Complex64 {
    c.iter()
        .rev()
        .fold(Complex64::new(0.0, 0.0), |acc, &v| acc * x + v)
}

impl Structure {
    /// Number of tunable parameters.
    pub fn dim(&self) -> usize {
        match *self {
            Structure::Order(n) => 2 * (2 * n + 1),
            Structure::SharedPole(n) => n + 2 * (n + 1),
            Structure::Pid => 3,
            Structure::Pidf => 4,
        }
    }

    /// Evaluates the controller and its parameter derivatives.
    ///
    /// Layout of `theta` for `order:N`, per channel: `N + 1` numerator coefficients
    /// (lowest power of `s~` first, times `G_S`) then `N` denominator coefficients of
    /// the monic denominator (lowest first). For `ss:N`: the shared denominator, then
    /// the two numerators. For PIDs: `kp, ki, kd` (scaled) and `ln(tf / TF_SCALE_S)`.
    pub fn eval(&self, theta: &[f64], at: Point) -> KEval {
        self.eval_with(theta, at, true)
    }

    /// `[K1, K2]` at `at`, without derivatives: [`Self::eval_with`]'s value, by Horner
    /// evaluation of each monic denominator (no powers), for the grid scans that
    /// evaluate the controller a few thousand times per iterate.
    pub fn k_at(&self, theta: &[f64], at: Point) -> [Complex64; 2] {
        let x = at.s / W_S;
        let monic = |den: &[f64]| {
            den.iter()
                .rev()
                .fold(Complex64::new(1.0, 0.0), |acc, &v| acc * x + v)
        };
        match *self {
            Structure::Order(n) => {
                let m = 2 * n + 1;
                let k = |off: usize| {
                    poly_lo(&theta[off..off + n + 1], x) * G_S / monic(&theta[off + n + 1..off + m])
                };
                [k(0), k(m)]
            }
            Structure::SharedPole(n) => {
                let dv = monic(&theta[0..n]);
                let k = |off: usize| poly_lo(&theta[off..off + n + 1], x) * G_S / dv;
                [k(n), k(2 * n + 1)]
            }
            Structure::Pid | Structure::Pidf => self.eval_with(theta, at, false).k,
        }
    }

    /// [`Self::eval`], with the derivatives only when `grad` (else `dk` is empty).
    pub fn eval_with(&self, theta: &[f64], at: Point, grad: bool) -> KEval {
        let s = at.s;
        let x = s / W_S;
        let p = if grad { self.dim() } else { 0 };
        let mut dk = vec![[Complex64::new(0.0, 0.0); 2]; p];
        let mut pows = [Complex64::new(1.0, 0.0); 7];
        for i in 1..7 {
            pows[i] = pows[i - 1] * x;
        }
        // num/den with monic den of order n, from lowest-first coefficients.
        let rational = |num: &[f64], den: &[f64], n: usize| -> (Complex64, Complex64, Complex64) {
            let nv = poly_lo(num, x) * G_S;
            let dv = poly_lo(den, x) + pows[n];
            (nv / dv, nv, dv)
        };
        match *self {
            Structure::Order(n) => {
                let mut k = [Complex64::new(0.0, 0.0); 2];
                for ch in 0..2 {
                    let off = ch * (2 * n + 1);
                    let num = &theta[off..off + n + 1];
                    let den = &theta[off + n + 1..off + 2 * n + 1];
                    let (kv, _, dv) = rational(num, den, n);
                    k[ch] = kv;
                    if grad {
                        for i in 0..=n {
                            dk[off + i][ch] = pows[i] * G_S / dv;
                        }
                        for i in 0..n {
                            dk[off + n + 1 + i][ch] = -kv * pows[i] / dv;
                        }
                    }
                }
                KEval { k, dk }
            }
            Structure::SharedPole(n) => {
                let den = &theta[0..n];
                let dv = poly_lo(den, x) + pows[n];
                let mut k = [Complex64::new(0.0, 0.0); 2];
                for ch in 0..2 {
                    let off = n + ch * (n + 1);
                    let nv = poly_lo(&theta[off..off + n + 1], x) * G_S;
                    k[ch] = nv / dv;
                    if grad {
                        for i in 0..=n {
                            dk[off + i][ch] = pows[i] * G_S / dv;
                        }
                    }
                }
                if grad {
                    for i in 0..n {
                        for ch in 0..2 {
                            dk[i][ch] = -k[ch] * pows[i] / dv;
                        }
                    }
                }
                KEval { k, dk }
            }
            Structure::Pid | Structure::Pidf => {
                let (kp, ki, kd) = (
                    theta[0] * PID_SCALE[0],
                    theta[1] * PID_SCALE[1],
                    theta[2] * PID_SCALE[2],
                );
                let deriv = at.derivative;
                let zero = Complex64::new(0.0, 0.0);
                let mut k2 = kp + ki / s;
                let mut dkd = PID_SCALE[2] * deriv;
                let mut dtf = zero;
                if *self == Structure::Pid {
                    k2 += kd * deriv;
                } else {
                    let tf = TF_SCALE_S * theta[3].exp();
                    let den = tf * s + 1.0;
                    k2 += kd * s / den;
                    dkd = PID_SCALE[2] * s / den;
                    // d/dtheta3 of kd s/(tf s + 1) with tf = c e^theta3: -kd s^2 tf/(den^2).
                    dtf = -kd * s * s * tf / (den * den);
                }
                if grad {
                    dk[0] = [zero, Complex64::new(PID_SCALE[0], 0.0)];
                    dk[1] = [zero, PID_SCALE[1] / s];
                    dk[2] = [zero, dkd];
                    if *self == Structure::Pidf {
                        dk[3] = [zero, dtf];
                    }
                }
                KEval { k: [zero, k2], dk }
            }
        }
    }

    /// The nonzero second derivatives `d^2 [K1, K2] / d theta_j d theta_k` at `at`, each
    /// pair once with `j < k` or `j = k` (the Hessian is symmetric): for the exact
    /// curvature of the synthesis' samples. A rational channel is linear in its
    /// numerator, so only numerator-denominator and denominator-denominator pairs
    /// appear; a PID is linear in its gains, a filtered PID also curves in its filter.
    pub fn second_derivatives(
        &self,
        theta: &[f64],
        at: Point,
    ) -> Vec<(usize, usize, [Complex64; 2])> {
        let s = at.s;
        let x = s / W_S;
        let zero = Complex64::new(0.0, 0.0);
        let mut pows = [Complex64::new(1.0, 0.0); 7];
        for i in 1..7 {
            pows[i] = pows[i - 1] * x;
        }
        let in_channel = |ch: usize, v: Complex64| {
            let mut k = [zero; 2];
            k[ch] = v;
            k
        };
        let mut out = Vec::new();
        match *self {
            Structure::Order(n) => {
                for ch in 0..2 {
                    let off = ch * (2 * n + 1);
                    let (num, den) = (
                        &theta[off..off + n + 1],
                        &theta[off + n + 1..off + 2 * n + 1],
                    );
                    let dv = poly_lo(den, x) + pows[n];
                    let kv = poly_lo(num, x) * G_S / dv;
                    let dv2 = dv * dv;
                    // K = G N / D: d2K/dN_i dD_l = -G x^i x^l / D^2, d2K/dD_i dD_l = 2 K x^i x^l / D^2.
                    for i in 0..=n {
                        for l in 0..n {
                            out.push((
                                off + i,
                                off + n + 1 + l,
                                in_channel(ch, -pows[i] * pows[l] * G_S / dv2),
                            ));
                        }
                    }
                    for i in 0..n {
                        for l in i..n {
                            let v = 2.0 * kv * pows[i] * pows[l] / dv2;
                            out.push((off + n + 1 + i, off + n + 1 + l, in_channel(ch, v)));
                        }
                    }
                }
            }
            Structure::SharedPole(n) => {
                let dv = poly_lo(&theta[0..n], x) + pows[n];
                let dv2 = dv * dv;
                let mut k = [zero; 2];
                for (ch, k) in k.iter_mut().enumerate() {
                    let off = n + ch * (n + 1);
                    *k = poly_lo(&theta[off..off + n + 1], x) * G_S / dv;
                    for l in 0..n {
                        for i in 0..=n {
                            out.push((l, off + i, in_channel(ch, -pows[i] * pows[l] * G_S / dv2)));
                        }
                    }
                }
                for i in 0..n {
                    for l in i..n {
                        let w = 2.0 * pows[i] * pows[l] / dv2;
                        out.push((i, l, [k[0] * w, k[1] * w]));
                    }
                }
            }
            Structure::Pid => {}
            Structure::Pidf => {
                // kd s / (tf s + 1), tf = c e^theta3.
                let kd = theta[2] * PID_SCALE[2];
                let tf = TF_SCALE_S * theta[3].exp();
                let den = tf * s + 1.0;
                let d23 = -PID_SCALE[2] * s * s * tf / (den * den);
                let d33 = -kd * s * s * tf * (1.0 - s * tf) / (den * den * den);
                out.push((2, 3, [zero, d23]));
                out.push((3, 3, [zero, d33]));
            }
        }
        out
    }

    /// The controller these parameters describe, for parameters known to give one: the
    /// synthesis' iterates, whose loops were evaluated ([`Self::try_controller`] for
    /// others).
    pub fn controller(&self, theta: &[f64], name: &str, zd_ratio: f64) -> Controller {
        self.try_controller(theta, name, zd_ratio)
            .expect("parameters whose loop was evaluated are finite and give finite coefficients")
    }

    /// The controller these parameters describe; an error where a parameter or a
    /// coefficient it gives (`theta W^n`, `e^theta`) is not finite.
    pub fn try_controller(
        &self,
        theta: &[f64],
        name: &str,
        zd_ratio: f64,
    ) -> Result<Controller, TransferFunctionError> {
        if let Some(&bad) = theta.iter().find(|t| !t.is_finite()) {
            return Err(TransferFunctionError::NonFinite(bad));
        }
        let c = Domain::Continuous;
        // Lowest-first normalized coefficients to a transfer function in s.
        let rational = |num: &[f64], den: &[f64], n: usize| {
            // sum b_i (s/W)^i / ((s/W)^n + sum a_i (s/W)^i), times W^n over W^n.
            let mut nn: Vec<f64> = (0..=n)
                .rev()
                .map(|i| num[i] * G_S * W_S.powi((n - i) as i32))
                .collect();
            let mut dd: Vec<f64> = (0..n)
                .rev()
                .map(|i| den[i] * W_S.powi((n - i) as i32))
                .collect();
            dd.insert(0, 1.0);
            if nn.is_empty() {
                nn.push(0.0);
            }
            TransferFunction::new(&nn, &dd, c).map(Channel::Rational)
        };
        let (k1, k2) = match *self {
            Structure::Order(n) => {
                let m = 2 * n + 1;
                (
                    rational(&theta[0..=n], &theta[n + 1..m], n)?,
                    rational(&theta[m..m + n + 1], &theta[m + n + 1..2 * m], n)?,
                )
            }
            Structure::SharedPole(n) => (
                rational(&theta[n..2 * n + 1], &theta[0..n], n)?,
                rational(&theta[2 * n + 1..3 * n + 2], &theta[0..n], n)?,
            ),
            Structure::Pid => (
                Channel::Zero,
                Channel::Pid {
                    kp: theta[0] * PID_SCALE[0],
                    ki: theta[1] * PID_SCALE[1],
                    kd: theta[2] * PID_SCALE[2],
                    tf_s: 0.0,
                },
            ),
            Structure::Pidf => (
                Channel::Zero,
                Channel::Pid {
                    kp: theta[0] * PID_SCALE[0],
                    ki: theta[1] * PID_SCALE[1],
                    kd: theta[2] * PID_SCALE[2],
                    tf_s: TF_SCALE_S * theta[3].exp(),
                },
            ),
        };
        if let Channel::Pid { kp, ki, kd, tf_s } = &k2
            && let Some(&bad) = [kp, ki, kd, tf_s].into_iter().find(|v| !v.is_finite())
        {
            return Err(TransferFunctionError::NonFinite(bad));
        }
        Ok(Controller::new(name, zd_ratio, k1, k2))
    }

    /// A start point: zero numerators (K = 0, stabilizing for a stable plant) with
    /// denominators from `poles_norm`, real poles in units of `W_S`, scaled by `gain`
    /// draws in `num_draws`.
    pub fn start(&self, poles_norm: &[f64], num_draws: &[f64], gain: f64) -> Vec<f64> {
        let mut theta = vec![0.0; self.dim()];
        let monic = |poles: &[f64]| {
            // Lowest-first coefficients of prod (x + p), without the leading 1.
            let mut c = vec![1.0];
            for &p in poles {
                let mut next = vec![0.0; c.len() + 1];
                for (i, v) in c.iter().enumerate() {
                    next[i] += v * p;
                    next[i + 1] += v;
                }
                c = next;
            }
            c.pop();
            c
        };
        let mut draws = num_draws.iter().cycle();
        match *self {
            Structure::Order(n) => {
                for ch in 0..2 {
                    let off = ch * (2 * n + 1);
                    let den = monic(&poles_norm[ch * n..ch * n + n]);
                    theta[off + n + 1..off + 2 * n + 1].copy_from_slice(&den);
                    // Numerator ~ gain * den so that K starts near a static gain.
                    for i in 0..=n {
                        let d = if i < n { den[i] } else { 1.0 };
                        theta[off + i] = gain * d * draws.next().copied().unwrap_or(0.0);
                    }
                }
            }
            Structure::SharedPole(n) => {
                let den = monic(&poles_norm[0..n]);
                theta[0..n].copy_from_slice(&den);
                for ch in 0..2 {
                    let off = n + ch * (n + 1);
                    for i in 0..=n {
                        let d = if i < n { den[i] } else { 1.0 };
                        theta[off + i] = gain * d * draws.next().copied().unwrap_or(0.0);
                    }
                }
            }
            Structure::Pid | Structure::Pidf => {
                for t in theta.iter_mut().take(3) {
                    *t = gain * draws.next().copied().unwrap_or(0.0);
                }
            }
        }
        theta
    }

    /// The parameters of this structure that describe `k` (the inverse of
    /// [`Self::controller`]), for warm starts: rational channels of order up to `N`
    /// (padded with cancelling pole-zero pairs at `W_S`, which the optimizer is then free
    /// to move), a filtered PID inside `order:N` (N >= 2) or a PID of the PID
    /// structures. `None` when `k` does not fit.
    pub fn theta_of(&self, k: &Controller) -> Option<Vec<f64>> {
        let theta = match *self {
            Structure::Order(n) => {
                let mut theta = Vec::with_capacity(self.dim());
                for ch in [&k.k1, &k.k2] {
                    let (num, den) = rational_of(ch)?;
                    let (b, a) = normalized(&num, &den, n)?;
                    theta.extend(b);
                    theta.extend(a);
                }
                theta
            }
            Structure::SharedPole(_) => return None,
            Structure::Pid | Structure::Pidf => {
                if k.k1 != Channel::Zero {
                    return None;
                }
                let Channel::Pid { kp, ki, kd, tf_s } = k.k2 else {
                    return None;
                };
                let mut t = vec![kp / PID_SCALE[0], ki / PID_SCALE[1], kd / PID_SCALE[2]];
                if *self == Structure::Pidf {
                    if !(tf_s.is_finite() && tf_s > 0.0) {
                        return None;
                    }
                    t.push((tf_s / TF_SCALE_S).ln());
                } else if tf_s != 0.0 {
                    return None;
                }
                t
            }
        };
        theta.iter().all(|v| v.is_finite()).then_some(theta)
    }

    /// Number of poles [`Self::start`] expects.
    pub fn start_poles(&self) -> usize {
        match *self {
            Structure::Order(n) => 2 * n,
            Structure::SharedPole(n) => n,
            Structure::Pid | Structure::Pidf => 0,
        }
    }
}

/// A channel as `num/den` (descending powers of `s`): a zero channel is `0/1`, a
/// filtered PID is `[kp s (tf s + 1) + ki (tf s + 1) + kd s^2] / [s (tf s + 1)]`.
fn rational_of(ch: &Channel) -> Option<(Vec<f64>, Vec<f64>)> {
    match ch {
        Channel::Zero => Some((vec![0.0], vec![1.0])),
        Channel::Rational(t) => Some((t.num.clone(), t.den.clone())),
        Channel::Pid { kp, ki, kd, tf_s } if *tf_s > 0.0 => Some((
            vec![kp * tf_s + kd, kp + ki * tf_s, *ki],
            vec![*tf_s, 1.0, 0.0],
        )),
        Channel::Pid { .. } => None,
    }
}

/// `num/den` padded to order `n` with factors `(s + W_S)` and mapped to the normalized,
/// lowest-first parameters of [`Structure::eval`]: `(numerator, monic denominator)`.
fn normalized(num: &[f64], den: &[f64], n: usize) -> Option<(Vec<f64>, Vec<f64>)> {
    let lead = *den.first()?;
    if lead == 0.0 || den.len() > n + 1 || num.len() > den.len() {
        return None;
    }
    let mut num: Vec<f64> = num.iter().map(|v| v / lead).collect();
    let mut den: Vec<f64> = den.iter().map(|v| v / lead).collect();
    while den.len() < n + 1 {
        num = crate::lti::poly_mul(&num, &[1.0, W_S]);
        den = crate::lti::poly_mul(&den, &[1.0, W_S]);
    }
    while num.len() < n + 1 {
        num.insert(0, 0.0);
    }
    // Descending index n - i holds the coefficient of s^i.
    let b = (0..=n)
        .map(|i| num[n - i] / (G_S * W_S.powi((n - i) as i32)))
        .collect();
    let a = (0..n)
        .map(|i| den[n - i] / W_S.powi((n - i) as i32))
        .collect();
    Some((b, a))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::FrequencyResponse;

    fn theta_for(st: Structure, seed: u64) -> Vec<f64> {
        let mut r = crate::rng::SplitMix64::new(seed);
        let poles: Vec<f64> = (0..st.start_poles())
            .map(|_| 0.1 + 3.0 * r.next_f64())
            .collect();
        let draws: Vec<f64> = (0..st.dim()).map(|_| r.next_f64() - 0.5).collect();
        let mut t = st.start(&poles, &draws, 0.5);
        if st == Structure::Pidf {
            t[3] = 0.3;
        }
        t
    }

    #[test]
    fn embedded_pidf_is_the_same_controller() {
        let pidf = Channel::Pid {
            kp: -1333.0,
            ki: -0.5,
            kd: -50.0,
            tf_s: 0.125,
        };
        let k = Controller::new("p", 0.6, Channel::Zero, pidf.clone());
        let th = Structure::Order(3).theta_of(&k).unwrap();
        for w in [0.3, 8.0, 500.0] {
            let s = Complex64::new(0.0, w);
            let e = Structure::Order(3).eval(&th, Point::continuous(s));
            assert!(e.k[0].norm() == 0.0);
            let want = pidf.eval(s);
            assert!(
                (e.k[1] - want).norm() <= 1e-9 * want.norm(),
                "w={w}: {} vs {want}",
                e.k[1]
            );
        }
    }

    #[test]
    fn parameters_of_a_controller_invert_controller() {
        for st in [
            Structure::Order(3),
            Structure::Order(2),
            Structure::Pid,
            Structure::Pidf,
        ] {
            let th = theta_for(st, 7);
            let back = st.theta_of(&st.controller(&th, "t", 0.3)).unwrap();
            for (a, b) in th.iter().zip(&back) {
                assert!((a - b).abs() <= 1e-9 * (1.0 + a.abs()), "{st}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn parsing_and_display_round_trip() {
        for s in ["order:3", "ss:2", "pid", "pidf"] {
            assert_eq!(s.parse::<Structure>().unwrap().to_string(), s);
        }
        assert!("order:0".parse::<Structure>().is_err());
        assert!("order:7".parse::<Structure>().is_err());
        assert!(
            "lqg"
                .parse::<Structure>()
                .unwrap_err()
                .contains("unknown structure")
        );
    }

    #[test]
    fn evaluation_matches_the_controller_it_describes() {
        for st in [
            Structure::Order(3),
            Structure::SharedPole(2),
            Structure::Pid,
            Structure::Pidf,
        ] {
            let th = theta_for(st, 3);
            let k = st.controller(&th, "t", 0.6);
            for w in [0.5, 40.0, 3000.0] {
                let s = Complex64::new(0.0, w);
                let e = st.eval(&th, Point::continuous(s));
                let want = [k.k1.eval(s), k.k2.eval(s)];
                for (ch, (got, want)) in e.k.iter().zip(want).enumerate() {
                    assert!(
                        (got - want).norm() <= 1e-9 * (1.0 + want.norm()),
                        "{st} w={w} ch={ch}"
                    );
                }
            }
            // Sampled: the discretized controller's response at z.
            let dt = 1e-3;
            let dk = k.discrete_at(1000.0);
            let w = 300.0;
            let z = Complex64::from_polar(1.0, w * dt);
            let e = st.eval(&th, Point::sampled(z, dt));
            let f1 = FrequencyResponse::new(&dk.k1.to_state_space().unwrap()).siso(w);
            let f2 = FrequencyResponse::new(&dk.k2.to_state_space().unwrap()).siso(w);
            assert!(
                (e.k[0] - f1).norm() <= 1e-7 * (1.0 + f1.norm()),
                "{st} sampled K1"
            );
            assert!(
                (e.k[1] - f2).norm() <= 1e-7 * (1.0 + f2.norm()),
                "{st} sampled K2"
            );
        }
    }

    #[test]
    fn the_value_alone_is_the_evaluations_value() {
        for st in [
            Structure::Order(3),
            Structure::Order(1),
            Structure::SharedPole(2),
            Structure::Pidf,
        ] {
            let th = theta_for(st, 5);
            for at in [
                Point::continuous(Complex64::new(0.0, 7.0)),
                Point::sampled(Complex64::from_polar(1.0, 2.0), 1e-3),
            ] {
                let (fast, full) = (st.k_at(&th, at), st.eval(&th, at).k);
                for ch in 0..2 {
                    assert!(
                        (fast[ch] - full[ch]).norm() <= 1e-13 * (1.0 + full[ch].norm()),
                        "{st} ch {ch}: {} vs {}",
                        fast[ch],
                        full[ch]
                    );
                }
            }
        }
    }

    #[test]
    fn second_derivatives_match_differences_of_the_first() {
        for st in [
            Structure::Order(3),
            Structure::SharedPole(3),
            Structure::Pid,
            Structure::Pidf,
        ] {
            let th = theta_for(st, 13);
            let p = st.dim();
            for at in [
                Point::continuous(Complex64::new(0.0, 120.0)),
                Point::sampled(Complex64::from_polar(1.0, 0.3), 1e-3),
            ] {
                let mut h = vec![[Complex64::new(0.0, 0.0); 2]; p * p];
                for (j, k, v) in st.second_derivatives(&th, at) {
                    assert!(j <= k, "{st}: pair ({j}, {k}) listed below the diagonal");
                    h[j * p + k] = v;
                    h[k * p + j] = v;
                }
                for j in 0..p {
                    let step = 1e-6 * (1.0 + th[j].abs());
                    let mut tp = th.clone();
                    tp[j] += step;
                    let mut tm = th.clone();
                    tm[j] -= step;
                    let (ep, em) = (st.eval(&tp, at), st.eval(&tm, at));
                    for k in 0..p {
                        for (ch, &got) in h[j * p + k].iter().enumerate() {
                            let fd = (ep.dk[k][ch] - em.dk[k][ch]) / (2.0 * step);
                            assert!(
                                (fd - got).norm() <= 1e-5 * (1.0 + fd.norm()),
                                "{st} ({j}, {k}) ch {ch}: {fd} vs {got}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn derivatives_match_finite_differences() {
        for st in [
            Structure::Order(3),
            Structure::SharedPole(3),
            Structure::Pid,
            Structure::Pidf,
        ] {
            let th = theta_for(st, 11);
            let at = Point::continuous(Complex64::new(0.0, 120.0));
            let e = st.eval(&th, at);
            for j in 0..st.dim() {
                let h = 1e-6 * (1.0 + th[j].abs());
                let mut tp = th.clone();
                tp[j] += h;
                let mut tm = th.clone();
                tm[j] -= h;
                let (ep, em) = (st.eval(&tp, at), st.eval(&tm, at));
                for ch in 0..2 {
                    let fd = (ep.k[ch] - em.k[ch]) / (2.0 * h);
                    let err = (fd - e.dk[j][ch]).norm();
                    assert!(
                        err <= 1e-5 * (1.0 + fd.norm()),
                        "{st} param {j} ch {ch}: {fd} vs {}",
                        e.dk[j][ch]
                    );
                }
            }
        }
    }
}
