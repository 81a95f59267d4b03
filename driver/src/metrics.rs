//! The paper's Table 2 metrics over a run, and loop timing statistics.
//!
//! Table 2 reports, per controller and stiffness: the largest torque error `max |e|`
//! (Nm), the sum of squared error `SSE = sum_k e[k]^2` over the samples ((Nm)^2), the
//! largest desired velocity `max |omega_d|` (rad/s) and the signal-to-noise ratio of
//! `omega_d` (dB). The paper does not define its SNR; here it is
//! `10 log10(sum s^2 / sum r^2)` where `s` is `omega_d` low-passed without phase shift
//! (2nd-order Butterworth at [`SNR_CUTOFF_HZ`], run forward and backward) and
//! `r = omega_d - s`: the share of the command above the band where the requirements
//! treat content as noise (eq. 11, 20 Hz and up) against the share that tracks the hand.

use serde::Serialize;

/// Cut-off between the command's signal and its noise for the SNR, Hz: the lower edge
/// of the noise band of eq. (11).
pub const SNR_CUTOFF_HZ: f64 = 20.0;

/// Table 2 metrics of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Table2 {
    /// Samples the metrics cover (cycles rendering the stiffness).
    pub samples: usize,
    /// `max |e|`, Nm.
    pub max_abs_e_nm: f64,
    /// `sum e^2`, (Nm)^2.
    pub sse_nm2: f64,
    /// `max |omega_d|`, rad/s.
    pub max_abs_omega_d_rad_s: f64,
    /// SNR of `omega_d`, dB (see the module documentation).
    pub snr_omega_d_db: f64,
}

/// Accumulates the run's error and command.
#[derive(Debug, Clone, Default)]
pub struct Table2Accumulator {
    max_abs_e: f64,
    sse: f64,
    max_abs_omega: f64,
    omega_d: Vec<f64>,
}

impl Table2Accumulator {
    /// Adds one sample.
    pub fn push(&mut self, e: f64, omega_d: f64) {
        self.max_abs_e = self.max_abs_e.max(e.abs());
        self.sse += e * e;
        self.max_abs_omega = self.max_abs_omega.max(omega_d.abs());
        self.omega_d.push(omega_d);
    }

    /// The metrics so far, at sample rate `rate_hz`.
    pub fn finish(&self, rate_hz: f64) -> Table2 {
        Table2 {
            samples: self.omega_d.len(),
            max_abs_e_nm: self.max_abs_e,
            sse_nm2: self.sse,
            max_abs_omega_d_rad_s: self.max_abs_omega,
            snr_omega_d_db: snr_db(&self.omega_d, rate_hz, SNR_CUTOFF_HZ),
        }
    }

    /// The metrics without the SNR (cheap: for the live display).
    pub fn running(&self) -> Table2 {
        Table2 {
            samples: self.omega_d.len(),
            max_abs_e_nm: self.max_abs_e,
            sse_nm2: self.sse,
            max_abs_omega_d_rad_s: self.max_abs_omega,
            snr_omega_d_db: f64::NAN,
        }
    }
}

/// A biquad section `y = (b0 + b1 z^-1 + b2 z^-2)/(1 + a1 z^-1 + a2 z^-2) x`.
#[derive(Debug, Clone, Copy)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    /// 2nd-order Butterworth low-pass at `fc` by the bilinear transform with prewarping.
    fn butterworth_lowpass(fc_hz: f64, fs_hz: f64) -> Self {
        let k = (std::f64::consts::PI * fc_hz / fs_hz).tan();
        let q = std::f64::consts::FRAC_1_SQRT_2;
        let norm = 1.0 / (1.0 + k / q + k * k);
        let b0 = k * k * norm;
        Self {
            b: [b0, 2.0 * b0, b0],
            a: [2.0 * (k * k - 1.0) * norm, (1.0 - k / q + k * k) * norm],
        }
    }

    /// Filters `x` in place (direct form II transposed), starting from rest at `x[0]`.
    fn run(&self, x: &mut [f64]) {
        let Some(&x0) = x.first() else { return };
        // Start in the steady state of a constant x0, so the edge adds no transient.
        let (mut z1, mut z2) = (x0 * (1.0 - self.b[0]), x0 * (self.b[2] - self.a[1]));
        for v in x.iter_mut() {
            let y = self.b[0] * *v + z1;
            z1 = self.b[1] * *v - self.a[0] * y + z2;
            z2 = self.b[2] * *v - self.a[1] * y;
            *v = y;
        }
    }
}

/// SNR of `x` in dB: low band (zero-phase low-pass at `cutoff_hz`) against the rest.
/// Infinite for a signal with nothing above the cut-off; NaN for an empty or zero one.
pub fn snr_db(x: &[f64], rate_hz: f64, cutoff_hz: f64) -> f64 {
    if x.is_empty() || cutoff_hz >= rate_hz / 2.0 {
        return f64::NAN;
    }
    let f = Biquad::butterworth_lowpass(cutoff_hz, rate_hz);
    // Odd reflection at both ends (as scipy's filtfilt), several time constants long,
    // so the edges add no transient that would count as noise.
    let pad = ((6.0 * rate_hz / cutoff_hz) as usize).min(x.len() - 1);
    let (first, last) = (x[0], x[x.len() - 1]);
    let mut s: Vec<f64> = (1..=pad).rev().map(|i| 2.0 * first - x[i]).collect();
    s.extend_from_slice(x);
    s.extend((1..=pad).map(|i| 2.0 * last - x[x.len() - 1 - i]));
    f.run(&mut s);
    s.reverse();
    f.run(&mut s);
    s.reverse();
    let s = &s[pad..pad + x.len()];
    let ps: f64 = s.iter().map(|v| v * v).sum();
    let pn: f64 = x.iter().zip(s).map(|(a, b)| (a - b) * (a - b)).sum();
    10.0 * (ps / pn).log10()
}

/// Percentiles of a timing series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    /// Number of values.
    pub count: usize,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
}

impl Percentiles {
    /// Nearest-rank percentiles of `values` (sorted here).
    pub fn of(values: &mut [f64]) -> Self {
        values.sort_by(f64::total_cmp);
        let at = |p: f64| {
            if values.is_empty() {
                return f64::NAN;
            }
            let rank = ((p * values.len() as f64).ceil() as usize).clamp(1, values.len());
            values[rank - 1]
        };
        Self {
            count: values.len(),
            p50: at(0.50),
            p99: at(0.99),
            p999: at(0.999),
            max: values.last().copied().unwrap_or(f64::NAN),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::TAU;

    #[test]
    fn table2_sums_and_maxima() {
        let mut acc = Table2Accumulator::default();
        for (e, w) in [(0.01, 1.0), (-0.02, -3.0), (0.005, 2.0)] {
            acc.push(e, w);
        }
        let t = acc.running();
        assert_eq!(t.samples, 3);
        assert_eq!(t.max_abs_e_nm, 0.02);
        assert!((t.sse_nm2 - (1e-4 + 4e-4 + 0.25e-4)).abs() < 1e-15);
        assert_eq!(t.max_abs_omega_d_rad_s, 3.0);
    }

    /// A 2 Hz sine plus a 200 Hz sine of a tenth the amplitude: the powers are 1/2 and
    /// 1/200, SNR = 10 log10(100) = 20 dB; the Butterworth run twice attenuates 200 Hz by
    /// (1/(1+(200/20)^4)) = 1e-4 in power and passes 2 Hz untouched, so the estimate is
    /// within a few hundredths of a dB.
    #[test]
    fn snr_of_two_tones_matches_their_power_ratio() {
        let fs = 1000.0;
        let x: Vec<f64> = (0..20_000)
            .map(|k| {
                let t = k as f64 / fs;
                (TAU * 2.0 * t).sin() + 0.1 * (TAU * 200.0 * t).sin()
            })
            .collect();
        let snr = snr_db(&x, fs, 20.0);
        assert!((snr - 20.0).abs() < 0.05, "{snr}");
        let clean: Vec<f64> = (0..5000)
            .map(|k| (TAU * 1.0 * k as f64 / fs).sin())
            .collect();
        assert!(snr_db(&clean, fs, 20.0) > 60.0);
    }

    #[test]
    fn nearest_rank_percentiles() {
        let mut v: Vec<f64> = (1..=1000).map(f64::from).collect();
        let p = Percentiles::of(&mut v);
        assert_eq!((p.p50, p.p99, p.p999, p.max), (500.0, 990.0, 999.0, 1000.0));
        assert!(Percentiles::of(&mut []).p50.is_nan());
    }
}
