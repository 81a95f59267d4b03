//! The recent samples the charts draw, and their decimation for display: each screen
//! column gets the minimum and the maximum of the samples that fall in it (in the order
//! they happened), so a one-sample peak is never hidden, whatever the window.

use std::cell::RefCell;
use std::collections::VecDeque;

use sea_driver::telemetry::Sample;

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
    /// Index of the signal in [`History::decimate`]'s output.
    pub fn index(self) -> usize {
        self as usize
    }

    fn of(s: &Sample) -> [f64; SIGNALS] {
        [s.tau_h, s.tau_d, s.e, s.omega_d, s.phi_h]
    }
}

/// The longest window the charts offer, s; the history keeps this much.
pub const MAX_WINDOW_S: f64 = 60.0;

/// The windows `+` and `-` step through, s.
pub const WINDOWS_S: [f64; 7] = [1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0];

/// Number of signals.
pub const SIGNALS: usize = 5;

/// One screen column's extremes: per signal `(t, v)` of its minimum and maximum.
#[derive(Debug, Clone, Copy)]
struct Column {
    index: i64,
    lo: [(f64, f64); SIGNALS],
    hi: [(f64, f64); SIGNALS],
}

impl Column {
    fn new(index: i64) -> Self {
        Self {
            index,
            lo: [(0.0, f64::INFINITY); SIGNALS],
            hi: [(0.0, f64::NEG_INFINITY); SIGNALS],
        }
    }

    fn add(&mut self, t: f64, v: &[f64; SIGNALS]) {
        for (i, &x) in v.iter().enumerate() {
            // NaN compares false: skipped.
            if x < self.lo[i].1 {
                self.lo[i] = (t, x);
            }
            if x > self.hi[i].1 {
                self.hi[i] = (t, x);
            }
        }
    }
}

/// The columns computed so far, kept from frame to frame: each frame adds only the
/// samples that arrived since the last one (the window scrolls by whole columns).
#[derive(Debug, Default)]
struct Decimation {
    width: f64,
    generation: u64,
    next_seq: u64,
    columns: VecDeque<Column>,
}

/// Samples of the last [`MAX_WINDOW_S`] of loop time.
#[derive(Debug, Default)]
pub struct History {
    t: VecDeque<f64>,
    v: VecDeque<[f64; SIGNALS]>,
    /// Sequence number of the oldest sample held.
    first_seq: u64,
    /// Changes when the history starts over.
    generation: u64,
    cache: RefCell<Decimation>,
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
            self.first_seq += 1;
        }
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.first_seq += self.t.len() as u64;
        self.t.clear();
        self.v.clear();
        self.generation += 1;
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

    /// Every signal over `[t0, t1]` decimated to `columns` columns of equal time, into
    /// `out` (indexed by [`Signal`]): per column its minimum and maximum, in time order
    /// (one point when they coincide). Columns are aligned to multiples of their width in
    /// absolute loop time, so the picture does not shimmer as the window scrolls, and
    /// they are kept between calls, so a frame costs the new samples and the columns,
    /// not the window. Non-finite values are skipped.
    pub fn decimate(&self, t0: f64, t1: f64, columns: usize, out: &mut [Vec<(f64, f64)>; SIGNALS]) {
        for o in out.iter_mut() {
            o.clear();
        }
        if columns == 0 || t1 <= t0 || !(t0.is_finite() && t1.is_finite()) {
            return;
        }
        let w = (t1 - t0) / columns as f64;
        let col = |t: f64| (t / w).floor() as i64;
        let first_col = col(t0);
        let last_col = col(t1);
        let mut c = self.cache.borrow_mut();
        if c.width != w || c.generation != self.generation {
            // New geometry or a new run: start from the window's first column.
            let start = self.t.partition_point(|&t| col(t) < first_col);
            *c = Decimation {
                width: w,
                generation: self.generation,
                next_seq: self.first_seq + start as u64,
                columns: VecDeque::new(),
            };
        }
        let end = self.first_seq + self.t.len() as u64;
        let from = c.next_seq.max(self.first_seq);
        for seq in from..end {
            let i = (seq - self.first_seq) as usize;
            let t = self.t[i];
            let b = col(t);
            if c.columns.back().is_none_or(|k| k.index != b) {
                c.columns.push_back(Column::new(b));
            }
            if let Some(k) = c.columns.back_mut() {
                k.add(t, &self.v[i]);
            }
        }
        c.next_seq = end;
        while c.columns.front().is_some_and(|k| k.index < first_col) {
            c.columns.pop_front();
        }
        for k in c.columns.iter().take_while(|k| k.index <= last_col) {
            for (i, o) in out.iter_mut().enumerate() {
                let (lo, hi) = (k.lo[i], k.hi[i]);
                if lo.1 > hi.1 {
                    continue; // no finite value in this column
                }
                if lo.0 == hi.0 {
                    o.push(lo);
                } else if lo.0 < hi.0 {
                    o.push(lo);
                    o.push(hi);
                } else {
                    o.push(hi);
                    o.push(lo);
                }
            }
        }
    }
}

impl Clone for History {
    fn clone(&self) -> Self {
        Self {
            t: self.t.clone(),
            v: self.v.clone(),
            first_seq: self.first_seq,
            generation: self.generation,
            cache: RefCell::default(),
        }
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
            e,
            ..crate::fixtures::sample(t, sea_driver::telemetry::LoopState::Running, 0x0237)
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
        let mut all = Default::default();
        h.decimate(0.0, 10.0, 60, &mut all);
        let out = &all[Signal::E.index()];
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
        let mut out = Default::default();
        h.decimate(0.0, 1.0, 10, &mut out);
        assert_eq!(out[Signal::E.index()], vec![(0.1, 1.0), (0.9, 2.0)]);
        h.decimate(0.0, 1.0, 0, &mut out);
        assert!(out[Signal::E.index()].is_empty());
    }

    /// Frame after frame, the kept columns give what a fresh decimation of the same
    /// window gives.
    #[test]
    fn incremental_decimation_matches_a_fresh_one() {
        let mut h = History::default();
        let (mut kept, mut fresh) = (Default::default(), Default::default());
        let columns = 150;
        for frame in 0..400 {
            for k in 0..33 {
                let i = frame * 33 + k;
                let t = i as f64 / 1000.0;
                let e = if i % 977 == 0 {
                    f64::NAN
                } else {
                    (t * 13.0).sin() + (i % 7) as f64 * 0.01
                };
                h.push(&sample(t, e));
            }
            let t1 = h.last_t().unwrap();
            h.decimate(t1 - 5.0, t1, columns, &mut kept);
            let copy = h.clone();
            copy.decimate(t1 - 5.0, t1, columns, &mut fresh);
            assert_eq!(kept, fresh, "frame {frame}");
        }
        // The history starting over resets the columns.
        h.push(&sample(0.0, 1.0));
        h.decimate(-5.0, 0.0, columns, &mut kept);
        assert_eq!(kept[Signal::E.index()], vec![(0.0, 1.0)]);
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
