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

use serde::{Deserialize, Serialize};

/// Cut-off between the command's signal and its noise for the SNR, Hz: the lower edge
/// of the noise band of eq. (11).
pub const SNR_CUTOFF_HZ: f64 = 20.0;

/// Table 2 metrics of one run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Table2 {
    /// Samples the metrics cover (cycles rendering the stiffness).
    pub samples: usize,
    /// `max |e|`, Nm.
    #[serde(deserialize_with = "crate::protocol::field::f64")]
    pub max_abs_e_nm: f64,
    /// `sum e^2`, (Nm)^2.
    #[serde(deserialize_with = "crate::protocol::field::f64")]
    pub sse_nm2: f64,
    /// `max |omega_d|`, rad/s.
    #[serde(deserialize_with = "crate::protocol::field::f64")]
    pub max_abs_omega_d_rad_s: f64,
    /// SNR of `omega_d`, dB (see the module documentation).
    #[serde(deserialize_with = "crate::protocol::field::f64")]
    pub snr_omega_d_db: f64,
    /// RMS of the command's change from one cycle to the next, rad/s: what shakes the
    /// drive (not in the paper's table; issue 13 bounds it at 0.5 rad/s on the chirp).
    #[serde(deserialize_with = "crate::protocol::field::f64")]
    pub du_rms_rad_s: f64,
}

/// Seconds of `omega_d` filtered at a time for the SNR; memory stays bounded however
/// long the run.
const SNR_BLOCK_S: f64 = 10.0;
/// Context kept on each side of a block, s: hundreds of time constants of the 20 Hz
/// filter, so the blocks add up to the whole-run result.
const SNR_OVERLAP_S: f64 = 1.0;

/// Accumulates the run's error and command in bounded memory.
#[derive(Debug, Clone)]
pub struct Table2Accumulator {
    rate_hz: f64,
    samples: usize,
    max_abs_e: f64,
    sse: f64,
    max_abs_omega: f64,
    last_omega: Option<f64>,
    sum_du2: f64,
    /// Samples not yet accounted in the SNR sums, after `lead` samples of context.
    pending: Vec<f64>,
    lead: usize,
    signal_power: f64,
    noise_power: f64,
}

impl Table2Accumulator {
    /// An empty accumulator for samples at `rate_hz`.
    pub fn new(rate_hz: f64) -> Self {
        Self {
            rate_hz,
            samples: 0,
            max_abs_e: 0.0,
            sse: 0.0,
            max_abs_omega: 0.0,
            last_omega: None,
            sum_du2: 0.0,
            pending: Vec::new(),
            lead: 0,
            signal_power: 0.0,
            noise_power: 0.0,
        }
    }

    /// Adds one sample.
    pub fn push(&mut self, e: f64, omega_d: f64) {
        self.samples += 1;
        self.max_abs_e = self.max_abs_e.max(e.abs());
        self.sse += e * e;
        self.max_abs_omega = self.max_abs_omega.max(omega_d.abs());
        if let Some(last) = self.last_omega {
            self.sum_du2 += (omega_d - last) * (omega_d - last);
        }
        self.last_omega = Some(omega_d);
        self.pending.push(omega_d);
        let block = (SNR_BLOCK_S * self.rate_hz) as usize;
        let overlap = (SNR_OVERLAP_S * self.rate_hz) as usize;
        if self.pending.len() >= self.lead + block + overlap {
            self.account(self.lead, self.lead + block);
            // Keep `overlap` samples of context before the next unaccounted one.
            self.pending.drain(..block + self.lead - overlap);
            self.lead = overlap;
        }
    }

    /// Adds the signal and noise power of `pending[from..to]`, filtered with its context.
    fn account(&mut self, from: usize, to: usize) {
        if to <= from || SNR_CUTOFF_HZ >= self.rate_hz / 2.0 {
            return;
        }
        let s = lowpass_zero_phase(&self.pending, self.rate_hz, SNR_CUTOFF_HZ);
        for (x, y) in self.pending[from..to].iter().zip(&s[from..to]) {
            self.signal_power += y * y;
            self.noise_power += (x - y) * (x - y);
        }
    }

    /// The metrics of the whole run, at sample rate `rate_hz`.
    pub fn finish(&self) -> Table2 {
        let mut last = self.clone();
        let end = last.pending.len();
        last.account(last.lead, end);
        Table2 {
            snr_omega_d_db: 10.0 * (last.signal_power / last.noise_power).log10(),
            ..self.running()
        }
    }

    /// The metrics so far; the SNR covers the blocks filtered so far (NaN before the
    /// first `SNR_BLOCK_S` seconds).
    pub fn running(&self) -> Table2 {
        Table2 {
            samples: self.samples,
            max_abs_e_nm: self.max_abs_e,
            sse_nm2: self.sse,
            max_abs_omega_d_rad_s: self.max_abs_omega,
            snr_omega_d_db: 10.0 * (self.signal_power / self.noise_power).log10(),
            du_rms_rad_s: (self.sum_du2 / self.samples.saturating_sub(1).max(1) as f64).sqrt(),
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

/// `x` low-passed without phase shift: 2nd-order Butterworth at `cutoff_hz`, forward
/// and backward, with odd reflection at both ends (as scipy's filtfilt), several time
/// constants long, so the edges add no transient that would count as noise.
fn lowpass_zero_phase(x: &[f64], rate_hz: f64, cutoff_hz: f64) -> Vec<f64> {
    let f = Biquad::butterworth_lowpass(cutoff_hz, rate_hz);
    let pad = ((6.0 * rate_hz / cutoff_hz) as usize).min(x.len().saturating_sub(1));
    let (first, last) = (x[0], x[x.len() - 1]);
    let mut s: Vec<f64> = (1..=pad).rev().map(|i| 2.0 * first - x[i]).collect();
    s.extend_from_slice(x);
    s.extend((1..=pad).map(|i| 2.0 * last - x[x.len() - 1 - i]));
    f.run(&mut s);
    s.reverse();
    f.run(&mut s);
    s.reverse();
    s.drain(..pad);
    s.truncate(x.len());
    s
}

/// SNR of `x` in dB: low band (zero-phase low-pass at `cutoff_hz`) against the rest.
/// Infinite for a signal with nothing above the cut-off; NaN for an empty or zero one.
pub fn snr_db(x: &[f64], rate_hz: f64, cutoff_hz: f64) -> f64 {
    if x.is_empty() || cutoff_hz >= rate_hz / 2.0 {
        return f64::NAN;
    }
    let s = lowpass_zero_phase(x, rate_hz, cutoff_hz);
    let ps: f64 = s.iter().map(|v| v * v).sum();
    let pn: f64 = x.iter().zip(&s).map(|(a, b)| (a - b) * (a - b)).sum();
    10.0 * (ps / pn).log10()
}

/// A log-bucketed histogram of non-negative values (1 % wide buckets from 0.01 to 1e8):
/// percentiles of an arbitrarily long run in fixed memory, to 1 % resolution.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: Vec<u64>,
    count: u64,
    max: f64,
}

const HIST_MIN: f64 = 0.01;
const HIST_RATIO: f64 = 1.01;
const HIST_BUCKETS: usize = 2316; // ln(1e10) / ln(1.01), rounded up

impl Default for Histogram {
    fn default() -> Self {
        Self {
            counts: vec![0; HIST_BUCKETS + 1],
            count: 0,
            max: f64::NAN,
        }
    }
}

impl Histogram {
    /// Adds a value.
    pub fn push(&mut self, v: f64) {
        let i = if v <= HIST_MIN {
            0
        } else {
            (((v / HIST_MIN).ln() / HIST_RATIO.ln()).ceil() as usize).min(HIST_BUCKETS)
        };
        self.counts[i] += 1;
        self.count += 1;
        self.max = if self.max.is_nan() {
            v
        } else {
            self.max.max(v)
        };
    }

    /// Nearest-rank percentiles, each the upper edge of its bucket (the maximum exact).
    pub fn percentiles(&self) -> Percentiles {
        let at = |p: f64| {
            if self.count == 0 {
                return f64::NAN;
            }
            let rank = ((p * self.count as f64).ceil() as u64).clamp(1, self.count);
            let mut seen = 0;
            for (i, c) in self.counts.iter().enumerate() {
                seen += c;
                if seen >= rank {
                    return (HIST_MIN * HIST_RATIO.powi(i as i32)).min(self.max);
                }
            }
            self.max
        };
        Percentiles {
            count: self.count as usize,
            p50: at(0.50),
            p99: at(0.99),
            p999: at(0.999),
            max: self.max,
        }
    }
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
        let mut acc = Table2Accumulator::new(1000.0);
        for (e, w) in [(0.01, 1.0), (-0.02, -3.0), (0.005, 2.0)] {
            acc.push(e, w);
        }
        let t = acc.running();
        assert_eq!(t.samples, 3);
        assert_eq!(t.max_abs_e_nm, 0.02);
        assert!((t.sse_nm2 - (1e-4 + 4e-4 + 0.25e-4)).abs() < 1e-15);
        assert_eq!(t.max_abs_omega_d_rad_s, 3.0);
        // Changes -4 and 5: RMS sqrt((16 + 25) / 2).
        assert!((t.du_rms_rad_s - (41.0f64 / 2.0).sqrt()).abs() < 1e-12);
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

    /// The block-wise SNR in bounded memory matches the whole-run computation.
    #[test]
    fn streaming_snr_matches_the_whole_run() {
        let fs = 1000.0;
        let mut rng = 12345u64;
        let x: Vec<f64> = (0..37_345)
            .map(|k| {
                rng = rng
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let noise = (rng >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
                let t = k as f64 / fs;
                (TAU * 0.7 * t).sin() * 3.0 + (TAU * 4.0 * t).cos() + 0.3 * noise
            })
            .collect();
        let mut acc = Table2Accumulator::new(fs);
        for &v in &x {
            acc.push(0.0, v);
        }
        let whole = snr_db(&x, fs, SNR_CUTOFF_HZ);
        let streamed = acc.finish().snr_omega_d_db;
        assert!((whole - streamed).abs() < 1e-3, "{whole} vs {streamed}");
        assert!(acc.pending.len() < 13_000, "memory stays bounded");
        assert!(acc.running().snr_omega_d_db.is_finite());
    }

    #[test]
    fn histogram_percentiles_within_one_percent() {
        let mut h = Histogram::default();
        let mut v: Vec<f64> = (1..=10_000).map(|i| f64::from(i) * 0.37).collect();
        for x in &v {
            h.push(*x);
        }
        let exact = Percentiles::of(&mut v);
        let p = h.percentiles();
        for (a, b) in [(p.p50, exact.p50), (p.p99, exact.p99), (p.p999, exact.p999)] {
            assert!(a >= b && a <= b * 1.0101, "{a} vs {b}");
        }
        assert_eq!(p.max, exact.max);
        assert_eq!(p.count, 10_000);
        assert!(Histogram::default().percentiles().p50.is_nan());
    }

    #[test]
    fn nearest_rank_percentiles() {
        let mut v: Vec<f64> = (1..=1000).map(f64::from).collect();
        let p = Percentiles::of(&mut v);
        assert_eq!((p.p50, p.p99, p.p999, p.max), (500.0, 990.0, 999.0, 1000.0));
        assert!(Percentiles::of(&mut []).p50.is_nan());
    }
}
