//! The recent samples the charts draw, and their decimation for display: each screen
//! column gets the minimum and the maximum of the samples that fall in it (in the order
//! they happened), so a one-sample peak is never hidden, whatever the window.

use std::collections::VecDeque;

use crate::wire::Sample;

/// The signals the charts draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// Spring torque `tau_h`, Nm.
    TauH,
    /// Desired torque `tau_d`, Nm.
    TauD,
    /// Error `e`, Nm.
    E,
    /// Command `omega_d`, rad/s.
    OmegaD,
    /// Handle angle `phi_h`, rad.
    PhiH,
}

impl Signal {
    fn index(self) -> usize {
        self as usize
    }

    fn of(s: &Sample) -> [f64; 5] {
        [s.tau_h, s.tau_d, s.e, s.omega_d, s.phi_h]
    }
}

/// The longest window the charts offer, s; the history keeps this much.
pub const MAX_WINDOW_S: f64 = 60.0;

/// The windows `+` and `-` step through, s.
pub const WINDOWS_S: [f64; 7] = [1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0];

/// Samples of the last [`MAX_WINDOW_S`] of loop time.
#[derive(Debug, Clone, Default)]
pub struct History {
    t: VecDeque<f64>,
    v: VecDeque<[f64; 5]>,
}

impl History {
    /// Adds a sample. A loop time that goes backwards (a new driver run) starts over.
    pub fn push(&mut self, s: &Sample) {
        if !s.t_s.is_finite() {
            return;
        }
        if let Some(&last) = self.t.back()
            && s.t_s < last
        {
            self.clear();
        }
        self.t.push_back(s.t_s);
        self.v.push_back(Signal::of(s));
        let keep_from = s.t_s - MAX_WINDOW_S - 1.0;
        while self.t.front().is_some_and(|&t| t < keep_from) {
            self.t.pop_front();
            self.v.pop_front();
        }
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.t.clear();
        self.v.clear();
    }

    /// Samples held.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// Nothing held.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// Loop time of the newest sample.
    pub fn last_t(&self) -> Option<f64> {
        self.t.back().copied()
    }

    /// The newest value of `sig`.
    pub fn last(&self, sig: Signal) -> Option<f64> {
        self.v.back().map(|v| v[sig.index()])
    }

    /// `sig` over `[t0, t1]` decimated to `columns` columns of equal time: per column
    /// its minimum and maximum, in time order (one point when they coincide). Columns
    /// are aligned to multiples of their width in absolute loop time, so the picture
    /// does not shimmer as the window scrolls. Non-finite values are skipped.
    pub fn decimate(
        &self,
        sig: Signal,
        t0: f64,
        t1: f64,
        columns: usize,
        out: &mut Vec<(f64, f64)>,
    ) {
        out.clear();
        if columns == 0 || t1 <= t0 {
            return;
        }
        let w = (t1 - t0) / columns as f64;
        let i = sig.index();
        let start = self.t.partition_point(|&t| t < t0);
        let mut bucket: Option<i64> = None;
        // (t, v) of the column's min and max.
        let (mut lo, mut hi) = ((0.0, f64::INFINITY), (0.0, f64::NEG_INFINITY));
        let flush = |out: &mut Vec<(f64, f64)>, lo: (f64, f64), hi: (f64, f64)| {
            if lo.1 > hi.1 {
                return; // empty
            }
            if lo.0 == hi.0 {
                out.push(lo);
            } else if lo.0 < hi.0 {
                out.push(lo);
                out.push(hi);
            } else {
                out.push(hi);
                out.push(lo);
            }
        };
        for (t, v) in self.t.range(start..).zip(self.v.range(start..)) {
            if *t > t1 {
                break;
            }
            let x = v[i];
            if !x.is_finite() {
                continue;
            }
            let b = (t / w).floor() as i64;
            if bucket != Some(b) {
                flush(out, lo, hi);
                bucket = Some(b);
                lo = (*t, f64::INFINITY);
                hi = (*t, f64::NEG_INFINITY);
            }
            if x < lo.1 {
                lo = (*t, x);
            }
            if x > hi.1 {
                hi = (*t, x);
            }
        }
        flush(out, lo, hi);
    }
}

/// A y range `[lo, hi]` for `points` (several series), widened by 10 % and to at least
/// `min_span`, rounded out to a 1-2-5 step so it changes only when the data does.
pub fn y_range<'a>(series: impl IntoIterator<Item = &'a [(f64, f64)]>, min_span: f64) -> [f64; 2] {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in series {
        for &(_, y) in s {
            lo = lo.min(y);
            hi = hi.max(y);
        }
    }
    if !lo.is_finite() || !hi.is_finite() {
        return [-min_span / 2.0, min_span / 2.0];
    }
    let mid = (lo + hi) / 2.0;
    let half = ((hi - lo) * 1.1 / 2.0).max(min_span / 2.0);
    let step = nice_step(half / 2.0);
    [
        ((mid - half) / step).floor() * step,
        ((mid + half) / step).ceil() * step,
    ]
}

/// The 1-2-5 number at or above `x` (> 0).
fn nice_step(x: f64) -> f64 {
    let e = x.log10().floor();
    let base = 10f64.powf(e);
    let m = x / base;
    let n = if m <= 1.0 {
        1.0
    } else if m <= 2.0 {
        2.0
    } else if m <= 5.0 {
        5.0
    } else {
        10.0
    };
    n * base
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, e: f64) -> Sample {
        Sample {
            t_s: t,
            e,
            ..Sample::default()
        }
    }

    #[test]
    fn a_one_sample_peak_survives_decimation() {
        let mut h = History::default();
        for k in 0..10_000 {
            let t = k as f64 / 1000.0;
            let e = if k == 4321 {
                5.0
            } else if k == 8765 {
                -3.0
            } else {
                (t * 7.0).sin() * 0.01
            };
            h.push(&sample(t, e));
        }
        let mut out = Vec::new();
        h.decimate(Signal::E, 0.0, 10.0, 60, &mut out);
        assert!(out.len() <= 2 * 61, "{}", out.len());
        let max = out.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
        let min = out.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        assert_eq!((max, min), (5.0, -3.0));
        let peak = out.iter().find(|p| p.1 == 5.0).unwrap();
        assert!((peak.0 - 4.321).abs() < 1e-12, "the peak keeps its time");
        assert!(out.windows(2).all(|w| w[0].0 <= w[1].0), "in time order");
    }

    #[test]
    fn keeps_the_longest_window_and_restarts_when_time_goes_back() {
        let mut h = History::default();
        for k in 0..70_000 {
            h.push(&sample(k as f64 / 1000.0, 0.0));
        }
        assert!(h.len() <= 62_000 && h.len() >= 60_000, "{}", h.len());
        h.push(&sample(f64::NAN, 0.0));
        assert_eq!(h.last_t(), Some(69.999));
        h.push(&sample(0.5, 1.0));
        assert_eq!((h.len(), h.last(Signal::E)), (1, Some(1.0)));
    }

    #[test]
    fn decimation_skips_nan_and_empty_columns() {
        let mut h = History::default();
        h.push(&sample(0.1, 1.0));
        h.push(&sample(0.2, f64::NAN));
        h.push(&sample(0.9, 2.0));
        let mut out = Vec::new();
        h.decimate(Signal::E, 0.0, 1.0, 10, &mut out);
        assert_eq!(out, vec![(0.1, 1.0), (0.9, 2.0)]);
        h.decimate(Signal::E, 0.0, 1.0, 0, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn y_ranges_are_rounded_and_never_empty() {
        let a = [(0.0, -0.013), (1.0, 0.021)];
        let [lo, hi] = y_range([&a[..]], 1e-4);
        assert!(lo <= -0.013 && hi >= 0.021 && hi - lo < 0.06, "{lo} {hi}");
        let flat = [(0.0, 1.0), (1.0, 1.0)];
        let [lo, hi] = y_range([&flat[..]], 0.1);
        assert!(lo < 1.0 && hi > 1.0 && hi - lo >= 0.1, "{lo} {hi}");
        assert_eq!(
            y_range(std::iter::empty::<&[(f64, f64)]>(), 2.0),
            [-1.0, 1.0]
        );
    }
}
