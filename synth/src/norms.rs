//! Peak gains over frequency bands, and the H-infinity norm.
//!
//! For proper continuous systems the peak of the largest singular value over a band
//! `[w_lo, w_hi]` is found by the Hamiltonian level-set iteration of Boyd-Balakrishnan
//! and Bruinsma-Steinbuch (1990), restricted to the band: at a level `gamma` the
//! imaginary eigenvalues `j w` of the Hamiltonian `H(gamma)` are exactly the frequencies
//! where a singular value of `G(j w)` equals `gamma`, so the intervals above `gamma` are
//! known without a grid and the level converges quadratically. The peak frequency is
//! then polished by a golden-section search in the last interval. Discrete systems are
//! mapped to continuous time by the inverse bilinear transform, which preserves the
//! response on a warped frequency axis. Improper systems (an ideal derivative) are
//! handled on a dense logarithmic grid with local refinement.

use nalgebra::DMatrix;
use num_complex::Complex64;

use crate::lti::{Domain, EigenError, FrequencyResponse, ImproperStateSpace, StateSpace};

/// A frequency band `[lo_rad_s, hi_rad_s]` in rad/s; `hi_rad_s` may be infinite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Band {
    /// Lower edge, rad/s (>= 0).
    pub lo_rad_s: f64,
    /// Upper edge, rad/s (may be `f64::INFINITY`).
    pub hi_rad_s: f64,
}

impl Band {
    /// The whole frequency axis `[0, inf)`.
    pub const ALL: Band = Band {
        lo_rad_s: 0.0,
        hi_rad_s: f64::INFINITY,
    };

    /// `[0, hi]`.
    pub fn up_to(hi_rad_s: f64) -> Self {
        Band {
            lo_rad_s: 0.0,
            hi_rad_s,
        }
    }

    /// `[lo, inf)`.
    pub fn from(lo_rad_s: f64) -> Self {
        Band {
            lo_rad_s,
            hi_rad_s: f64::INFINITY,
        }
    }

    fn contains(&self, w: f64) -> bool {
        w >= self.lo_rad_s && w <= self.hi_rad_s
    }
}

/// The largest gain over a band and where it occurs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    /// Largest singular value (modulus for SISO); infinite for a pole on the axis.
    pub gain: f64,
    /// Frequency of the peak in rad/s (infinite when the peak is at `w -> inf`).
    pub w_rad_s: f64,
}

/// Options of the peak-gain computation.
#[derive(Debug, Clone, PartialEq)]
pub struct PeakOptions {
    /// Relative accuracy of the level iteration.
    pub rel_tol: f64,
    /// Most level iterations; reaching it is [`NormError::NotConverged`]. The level
    /// converges quadratically: the paper's loops take 2 to 6.
    pub max_iter: usize,
    /// Points of the logarithmic starting grid (and of the grid for improper systems,
    /// times 16).
    pub grid_points: usize,
}

impl Default for PeakOptions {
    fn default() -> Self {
        Self {
            rel_tol: 1e-10,
            max_iter: 60,
            grid_points: 48,
        }
    }
}

/// Errors of norm computations.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum NormError {
    /// The H-infinity norm is only defined for stable systems.
    #[error("system is unstable (spectral abscissa {0:.3e}): its H-infinity norm is infinite")]
    Unstable(f64),
    /// The band is empty or not within `[0, inf)` (discrete: `[0, pi/dt]`).
    #[error("bad frequency band [{0}, {1}] rad/s")]
    BadBand(f64, f64),
    /// The discrete system has a pole at z = -1, where the bilinear map is singular.
    #[error("discrete system has a pole at z = -1")]
    PoleAtNyquist,
    /// The system has a NaN or infinite entry: refused before iterating.
    #[error(
        "the system has a NaN or infinite entry (a coefficient overflowed); check the model's coefficients and their range"
    )]
    NonFinite,
    /// The poles or the Hamiltonian's eigenvalues could not be computed.
    #[error("{0}")]
    Eigen(#[from] EigenError),
    /// The Hamiltonian level iteration reached [`PeakOptions::max_iter`] still rising.
    #[error(
        "the peak-gain level iteration did not converge in {0} iterations (a badly scaled system); check the model's coefficients or raise PeakOptions::max_iter"
    )]
    NotConverged(usize),
}

/// H-infinity norm of a stable system: the peak gain over all frequencies.
pub fn hinf_norm(sys: &StateSpace) -> Result<Peak, NormError> {
    if !sys.is_finite() {
        return Err(NormError::NonFinite);
    }
    let poles = poles(sys)?;
    let (abscissa, stable) = match sys.domain {
        Domain::Continuous => {
            let a = poles.iter().map(|p| p.re).fold(f64::NEG_INFINITY, f64::max);
            (a, a < 0.0)
        }
        Domain::Discrete { .. } => {
            let r = poles.iter().map(|p| p.norm()).fold(0.0, f64::max);
            (r, r < 1.0)
        }
    };
    if !stable {
        return Err(NormError::Unstable(abscissa));
    }
    band_peak(sys, Band::ALL, &PeakOptions::default())
}

/// Peak gain of `sys` over `band` (frequency-domain bound; stability is not required,
/// but a pole on the imaginary axis (unit circle) inside the band gives an infinite peak).
pub fn band_peak(sys: &StateSpace, band: Band, opts: &PeakOptions) -> Result<Peak, NormError> {
    if !(band.lo_rad_s >= 0.0 && band.hi_rad_s >= band.lo_rad_s) {
        return Err(NormError::BadBand(band.lo_rad_s, band.hi_rad_s));
    }
    if !sys.is_finite() {
        return Err(NormError::NonFinite);
    }
    match sys.domain {
        Domain::Continuous => peak_continuous(&sys.balanced(), band, opts),
        Domain::Discrete { dt_s } => {
            let nyquist = std::f64::consts::PI / dt_s;
            if band.lo_rad_s > nyquist {
                return Err(NormError::BadBand(band.lo_rad_s, band.hi_rad_s));
            }
            let warp = |w: f64| {
                if w >= nyquist {
                    f64::INFINITY
                } else {
                    2.0 / dt_s * (w * dt_s / 2.0).tan()
                }
            };
            let unwarp = |wc: f64| 2.0 / dt_s * (wc * dt_s / 2.0).atan();
            let cont = sys
                .bilinear_to_continuous()
                .map_err(|_| NormError::PoleAtNyquist)?;
            let cband = Band {
                lo_rad_s: warp(band.lo_rad_s),
                hi_rad_s: warp(band.hi_rad_s.min(nyquist)),
            };
            if !cont.is_finite() {
                return Err(NormError::NonFinite);
            }
            let p = peak_continuous(&cont.balanced(), cband, opts)?;
            Ok(Peak {
                gain: p.gain,
                w_rad_s: unwarp(p.w_rad_s),
            })
        }
    }
}

/// Peak gain over `band` of a system that may carry a derivative term `s E`.
pub fn band_peak_improper(
    sys: &ImproperStateSpace,
    band: Band,
    opts: &PeakOptions,
) -> Result<Peak, NormError> {
    if sys.is_proper() {
        return band_peak(&sys.proper, band, opts);
    }
    if !(band.lo_rad_s >= 0.0 && band.hi_rad_s >= band.lo_rad_s) {
        return Err(NormError::BadBand(band.lo_rad_s, band.hi_rad_s));
    }
    if !(sys.proper.is_finite() && sys.e.iter().all(|v| v.is_finite())) {
        return Err(NormError::NonFinite);
    }
    if band.hi_rad_s.is_infinite() {
        // |G| grows like |E| w: unbounded over an unbounded band.
        return Ok(Peak {
            gain: f64::INFINITY,
            w_rad_s: f64::INFINITY,
        });
    }
    let fr = FrequencyResponse::improper(sys);
    let poles = poles(&sys.proper)?;
    if let Some(p) = axis_pole_in_band(&poles, band, &|w| fr.sigma_max(w)) {
        return Ok(p);
    }
    let grid = log_grid(band, &poles, opts.grid_points * 16);
    let sigma = |w: f64| fr.sigma_max(w);
    let (mut best, mut w_best) = (f64::NEG_INFINITY, band.lo_rad_s);
    for &w in &grid {
        let g = sigma(w);
        if g > best {
            best = g;
            w_best = w;
        }
    }
    // Refine between the grid neighbours of the best point.
    let i = grid.iter().position(|&w| w == w_best).unwrap_or(0);
    let lo = grid[i.saturating_sub(1)];
    let hi = grid[(i + 1).min(grid.len() - 1)];
    let (w_ref, g_ref) = golden_max(&sigma, lo, hi, 100);
    Ok(if g_ref > best {
        Peak {
            gain: g_ref,
            w_rad_s: w_ref,
        }
    } else {
        Peak {
            gain: best,
            w_rad_s: w_best,
        }
    })
}

/// The poles, with the typed error of the bounded decomposition.
fn poles(sys: &StateSpace) -> Result<Vec<Complex64>, NormError> {
    sys.try_poles().map_err(|e| match e {
        crate::lti::StateSpaceError::Eigen(e) => NormError::Eigen(e),
        _ => NormError::NonFinite,
    })
}

/// A pole on the imaginary axis within the band where the gain is unbounded. A pole
/// that the realization carries but the transfer does not (uncontrollable or
/// unobservable: a pole-zero cancellation, such as `Zbar = Z/s` when `Z(0) = 0`) leaves
/// the gain bounded near it and is skipped: the gain is sampled at two distances from
/// the pole and must grow like `1/distance` for the pole to count.
fn axis_pole_in_band(poles: &[Complex64], band: Band, sigma: &dyn Fn(f64) -> f64) -> Option<Peak> {
    poles
        .iter()
        .filter(|p| p.re.abs() <= 1e-12 * (1.0 + p.norm()) && band.contains(p.im.abs()))
        .find(|p| {
            let w = p.im.abs();
            let d = 1e-7 * (1.0 + w);
            let (near, far) = (sigma(w + d), sigma(w + 100.0 * d));
            !(near.is_finite() && far.is_finite()) || near > 10.0 * far
        })
        .map(|p| Peak {
            gain: f64::INFINITY,
            w_rad_s: p.im.abs(),
        })
}

/// Logarithmic frequency grid, rad/s, `points` from `lo_hz` to `hi_hz`.
pub fn log_grid_rad_s(lo_hz: f64, hi_hz: f64, points: usize) -> Vec<f64> {
    let (l0, l1) = (lo_hz.ln(), hi_hz.ln());
    (0..points)
        .map(|k| {
            2.0 * std::f64::consts::PI
                * (l0 + (l1 - l0) * k as f64 / (points - 1).max(1) as f64).exp()
        })
        .collect()
}

/// Logarithmic grid over the band, spanning the poles' frequencies, with the band edges
/// and the poles' natural frequencies and damped frequencies added.
fn log_grid(band: Band, poles: &[Complex64], points: usize) -> Vec<f64> {
    let mags: Vec<f64> = poles
        .iter()
        .map(|p| p.norm())
        .filter(|m| *m > 0.0)
        .collect();
    let pmin = mags.iter().copied().fold(f64::INFINITY, f64::min);
    let pmax = mags.iter().copied().fold(0.0, f64::max);
    let (pmin, pmax) = if mags.is_empty() {
        (1.0, 1.0)
    } else {
        (pmin, pmax)
    };
    let lo = if band.lo_rad_s > 0.0 {
        band.lo_rad_s
    } else {
        (pmin * 1e-3).min(band.hi_rad_s)
    };
    let hi = if band.hi_rad_s.is_finite() {
        band.hi_rad_s
    } else {
        (pmax * 1e3).max(lo * 10.0)
    };
    let mut grid = vec![band.lo_rad_s];
    if hi > lo && lo > 0.0 {
        let (l0, l1) = (lo.ln(), hi.ln());
        for k in 0..points {
            grid.push((l0 + (l1 - l0) * k as f64 / (points - 1).max(1) as f64).exp());
        }
    }
    for p in poles {
        for w in [p.norm(), p.im.abs()] {
            if band.contains(w) {
                grid.push(w);
            }
        }
    }
    if band.hi_rad_s.is_finite() {
        grid.push(band.hi_rad_s);
    }
    grid.retain(|w| band.contains(*w));
    grid.sort_by(f64::total_cmp);
    grid.dedup();
    grid
}

/// Golden-section search for a maximum of `f` on `[a, b]` (interior local maximum), at
/// most `max_iter` steps: returns `(w, f(w))`. Bounded by design: each step shrinks the
/// bracket by 0.618 and the count is the caller's choice of precision, so reaching it
/// is not an error. An empty or non-finite bracket is not searched: `(a, f(a))`.
pub(crate) fn golden_max(
    f: &dyn Fn(f64) -> f64,
    mut a: f64,
    mut b: f64,
    max_iter: usize,
) -> (f64, f64) {
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    if !(a.is_finite() && b.is_finite() && b > a) {
        return (a, f(a));
    }
    let mut c = b - INV_PHI * (b - a);
    let mut d = a + INV_PHI * (b - a);
    let (mut fc, mut fd) = (f(c), f(d));
    for _ in 0..max_iter {
        if (b - a) <= 1e-13 * b.abs().max(1e-300) {
            break;
        }
        if fc > fd {
            b = d;
            d = c;
            fd = fc;
            c = b - INV_PHI * (b - a);
            fc = f(c);
        } else {
            a = c;
            c = d;
            fc = fd;
            d = a + INV_PHI * (b - a);
            fd = f(d);
        }
    }
    if fc > fd { (c, fc) } else { (d, fd) }
}

/// Brent's method for the maximum of `f` on `[a, b]` from an interior point `x` no
/// lower than either end (a grid's local maximum between its neighbours, all three with
/// their values): parabolic interpolation through the three best points, safeguarded by
/// golden sections (Brent 1973, ch. 5), until the maximum is located within about `tol`
/// (absolute, in `x`'s unit) or after `max_eval` evaluations of `f`. Returns the best
/// point and its value. A smooth peak takes 5-10 evaluations where [`golden_max`] takes
/// 22 for the same bracket.
#[cfg_attr(not(feature = "tune"), allow(dead_code))]
pub(crate) fn brent_max(
    f: &dyn Fn(f64) -> f64,
    (mut a, fa): (f64, f64),
    (mut x, fx): (f64, f64),
    (mut b, fb): (f64, f64),
    tol: f64,
    max_eval: usize,
) -> (f64, f64) {
    const CGOLD: f64 = 0.381_966_011_250_105_1;
    // Minimize -f; w and v are the second and third best points so far.
    let mut fx = -fx;
    let (mut w, mut fw, mut v, mut fv) = if fa >= fb {
        (a, -fa, b, -fb)
    } else {
        (b, -fb, a, -fa)
    };
    // The step before last (the bracket, so that the first parabola is tried) and the
    // last step.
    let mut e = b - a;
    let mut d: f64 = 0.0;
    for _ in 0..max_eval {
        let xm = 0.5 * (a + b);
        if (x - xm).abs() <= 2.0 * tol - 0.5 * (b - a) {
            break;
        }
        let mut golden = true;
        if e.abs() > tol {
            let r = (x - w) * (fx - fv);
            let q = (x - v) * (fx - fw);
            let mut p = (x - v) * q - (x - w) * r;
            let mut q = 2.0 * (q - r);
            if q > 0.0 {
                p = -p;
            }
            q = q.abs();
            let before_last = e;
            e = d;
            // The parabola's vertex, if it lies in the bracket and the step shrinks.
            if p.abs() < (0.5 * q * before_last).abs() && p > q * (a - x) && p < q * (b - x) {
                d = p / q;
                let u = x + d;
                if u - a < 2.0 * tol || b - u < 2.0 * tol {
                    d = tol.copysign(xm - x);
                }
                golden = false;
            }
        }
        if golden {
            e = if x >= xm { a - x } else { b - x };
            d = CGOLD * e;
        }
        let u = if d.abs() >= tol {
            x + d
        } else {
            x + tol.copysign(d)
        };
        let fu = -f(u);
        if fu <= fx {
            if u >= x {
                a = x;
            } else {
                b = x;
            }
            (v, fv, w, fw, x, fx) = (w, fw, x, fx, u, fu);
        } else {
            if u < x {
                a = u;
            } else {
                b = u;
            }
            if fu <= fw || w == x {
                (v, fv, w, fw) = (w, fw, u, fu);
            } else if fu <= fv || v == x || v == w {
                (v, fv) = (u, fu);
            }
        }
    }
    (x, -fx)
}

/// Golden-section search for a minimum of `f` on `[a, b]`: returns `(w, f(w))`.
pub(crate) fn golden_min(f: &dyn Fn(f64) -> f64, a: f64, b: f64, max_iter: usize) -> (f64, f64) {
    let (w, v) = golden_max(&|x| -f(x), a, b, max_iter);
    (w, -v)
}

/// The Bruinsma-Steinbuch Hamiltonian at level `gamma` (`gamma` not a singular value of
/// `D`): its imaginary eigenvalues are the frequencies where `sigma(G(j w)) = gamma`.
fn hamiltonian(sys: &StateSpace, gamma: f64) -> Option<DMatrix<f64>> {
    let (n, m, p) = (sys.order(), sys.inputs(), sys.outputs());
    let (a, b, c, d) = (&sys.a, &sys.b, &sys.c, &sys.d);
    let g2 = gamma * gamma;
    let r = d.transpose() * d - DMatrix::identity(m, m) * g2;
    let s = d * d.transpose() - DMatrix::identity(p, p) * g2;
    let ri = r.try_inverse()?;
    let si = s.try_inverse()?;
    let h11 = a - b * &ri * d.transpose() * c;
    let h12 = -(b * &ri * b.transpose()) * gamma;
    let h21 = (c.transpose() * &si * c) * gamma;
    let h22 = -a.transpose() + c.transpose() * d * &ri * b.transpose();
    let mut h = DMatrix::zeros(2 * n, 2 * n);
    h.view_mut((0, 0), (n, n)).copy_from(&h11);
    h.view_mut((0, n), (n, n)).copy_from(&h12);
    h.view_mut((n, 0), (n, n)).copy_from(&h21);
    h.view_mut((n, n), (n, n)).copy_from(&h22);
    Some(h)
}

/// Frequencies in the band where a singular value may cross `gamma`: the imaginary
/// parts of the Hamiltonian's eigenvalues on or near the imaginary axis.
///
/// "Near" is loose on purpose (a real part up to 0.1 of the modulus): where `gamma` is
/// just below a flat peak, the two crossings around it are a nearly double pair, which
/// rounding moves off the axis far more than simple eigenvalues (a 0 Ks loop's pair at
/// 13.1 and 13.9 rad/s, around a peak 1.6e-4 above its band-edge value, came out with
/// real parts of 0.42 and was dropped by a 1e-7 filter). A candidate that is not a
/// crossing costs only evaluations: the caller keeps a level only where the gain
/// itself exceeds it.
fn crossings(sys: &StateSpace, gamma: f64, band: Band) -> Result<Vec<f64>, NormError> {
    // gamma exactly a singular value of D makes R singular: nudge it.
    let h = hamiltonian(sys, gamma).or_else(|| hamiltonian(sys, gamma * (1.0 + 1e-12)));
    let Some(h) = h else { return Ok(Vec::new()) };
    // Balanced as a matrix of its own: balancing the system's A leaves B and C, and
    // with them the Hamiltonian's off-diagonal blocks, many decades apart; unbalanced,
    // a 0 Ks loop's eigenvalues came out O(1) rad/s from their mirror images, and the
    // crossings around its error peak were lost.
    let n2 = h.nrows();
    let hb = StateSpace {
        a: h,
        b: DMatrix::zeros(n2, 0),
        c: DMatrix::zeros(0, n2),
        d: DMatrix::zeros(0, 0),
        domain: sys.domain,
    }
    .balanced()
    .a;
    let eig = crate::lti::eigen::eigenvalues(&hb)?;
    let mut ws: Vec<f64> = eig
        .iter()
        .filter(|l| l.im >= 0.0 && l.re.abs() <= 0.1 * l.norm())
        .map(|l| l.im)
        .filter(|w| band.contains(*w))
        .collect();
    ws.sort_by(f64::total_cmp);
    ws.dedup();
    Ok(ws)
}

fn peak_continuous(sys: &StateSpace, band: Band, opts: &PeakOptions) -> Result<Peak, NormError> {
    let fr = FrequencyResponse::new(sys);
    let poles = poles(sys)?;
    if let Some(p) = axis_pole_in_band(&poles, band, &|w| fr.sigma_max(w)) {
        return Ok(p);
    }
    let sigma = |w: f64| fr.sigma_max(w);
    // Lower bound from the band edges, the pole frequencies and a coarse grid.
    let mut best = Peak {
        gain: f64::NEG_INFINITY,
        w_rad_s: band.lo_rad_s,
    };
    let mut grid = log_grid(band, &poles, opts.grid_points);
    if band.hi_rad_s.is_infinite() {
        grid.push(f64::INFINITY);
    }
    for &w in &grid {
        let g = sigma(w);
        if g > best.gain {
            best = Peak {
                gain: g,
                w_rad_s: w,
            };
        }
    }
    if sys.order() == 0 || best.gain <= 0.0 || !best.gain.is_finite() {
        return Ok(best);
    }
    let mut bracket: Option<(f64, f64)> = None;
    let mut converged = false;
    for _ in 0..opts.max_iter {
        let gamma = best.gain * (1.0 + 2.0 * opts.rel_tol);
        let ws = crossings(sys, gamma, band)?;
        let mut improved = false;
        // The gain between consecutive crossings, and at each candidate itself (the
        // centre of a nearly double pair that rounding moved off the axis).
        let mids = ws.windows(2).map(|p| (0.5 * (p[0] + p[1]), (p[0], p[1])));
        let at = ws.iter().enumerate().map(|(i, &w)| {
            let lo = if i > 0 { ws[i - 1] } else { w / 1.01 };
            let hi = ws.get(i + 1).copied().unwrap_or(w * 1.01);
            (w, (lo.max(band.lo_rad_s), hi.min(band.hi_rad_s)))
        });
        for (w, around) in mids.chain(at) {
            let g = sigma(w);
            if g > best.gain * (1.0 + opts.rel_tol) {
                best = Peak {
                    gain: g,
                    w_rad_s: w,
                };
                bracket = Some(around);
                improved = true;
            }
        }
        if !improved {
            converged = true;
            break;
        }
    }
    if !converged {
        return Err(NormError::NotConverged(opts.max_iter));
    }
    // Polish the location (and value) inside the last interval found above a level,
    // or between the grid neighbours of the best grid point.
    let (a, b) = bracket.unwrap_or_else(|| {
        let i = grid.iter().position(|&w| w == best.w_rad_s).unwrap_or(0);
        (grid[i.saturating_sub(1)], grid[(i + 1).min(grid.len() - 1)])
    });
    if a.is_finite() && b.is_finite() && b > a {
        let (w, g) = golden_max(&sigma, a, b, 100);
        if g > best.gain {
            best = Peak {
                gain: g,
                w_rad_s: w,
            };
        }
    }
    Ok(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::TransferFunction;

    fn tf(num: &[f64], den: &[f64]) -> StateSpace {
        TransferFunction::new(num, den, Domain::Continuous)
            .unwrap()
            .to_state_space()
            .unwrap()
    }

    /// The resonance peak of `1 / (1 - w^2 + 2 j zeta w)` is at `w = sqrt(1 - 2 zeta^2)`
    /// with the value `1 / (2 zeta sqrt(1 - zeta^2))` (the textbook resonant peak):
    /// Brent's method from a coarse log grid's local maximum finds both, in far fewer
    /// evaluations than the golden section needs for the same bracket.
    #[test]
    fn brent_finds_a_resonance_peak_from_a_grid_bracket() {
        use std::cell::Cell;
        for zeta in [0.3, 0.05, 0.01] {
            let calls = Cell::new(0);
            let gain = |u: f64| {
                calls.set(calls.get() + 1);
                let w = u.exp();
                1.0 / Complex64::new(1.0 - w * w, 2.0 * zeta * w).norm()
            };
            let grid: Vec<f64> = (0..60).map(|i| -3.0 + 6.0 * i as f64 / 59.0).collect();
            let i = (1..59)
                .find(|&i| gain(grid[i]) >= gain(grid[i - 1]) && gain(grid[i]) >= gain(grid[i + 1]))
                .unwrap();
            let at = |i: usize| (grid[i], gain(grid[i]));
            calls.set(0);
            let (u, v) = brent_max(&gain, at(i - 1), at(i), at(i + 1), 1e-6, 40);
            let w_peak = (1.0 - 2.0 * zeta * zeta).sqrt();
            let v_peak = 1.0 / (2.0 * zeta * (1.0 - zeta * zeta).sqrt());
            assert!(
                (u.exp() - w_peak).abs() <= 1e-5,
                "zeta {zeta}: w {} vs {w_peak}",
                u.exp()
            );
            assert!(
                (v - v_peak).abs() <= 1e-9 * v_peak,
                "zeta {zeta}: {v} vs {v_peak}"
            );
            assert!(
                calls.get() <= 15,
                "zeta {zeta}: {} evaluations",
                calls.get()
            );
            let brent_calls = calls.get();
            calls.set(0);
            let (_, vg) = golden_max(&gain, grid[i - 1], grid[i + 1], 20);
            assert!(
                calls.get() > brent_calls,
                "golden {} vs Brent {brent_calls}",
                calls.get()
            );
            assert!((vg - v_peak).abs() <= 1e-6 * v_peak);
        }
    }

    #[test]
    fn log_grid_spans_the_band_in_equal_ratios() {
        let g = log_grid_rad_s(0.1, 1000.0, 5);
        let two_pi = 2.0 * std::f64::consts::PI;
        for (w, f) in g.iter().zip([0.1, 1.0, 10.0, 100.0, 1000.0]) {
            assert!((w / (two_pi * f) - 1.0).abs() < 1e-12, "{w} vs {f} Hz");
        }
        assert_eq!(log_grid_rad_s(5.0, 50.0, 1).len(), 1);
        assert!((log_grid_rad_s(5.0, 50.0, 1)[0] - two_pi * 5.0).abs() < 1e-12);
    }

    #[test]
    fn second_order_resonance_peak_is_closed_form() {
        // |wn^2/(s^2 + 2 zeta wn s + wn^2)| peaks at w = wn sqrt(1 - 2 zeta^2) with value
        // 1 / (2 zeta sqrt(1 - zeta^2)) (any control text, e.g. Ogata 5th ed. eq. 7-12).
        for (wn, zeta) in [(1.0, 0.1), (76.3, 0.08), (2500.0, 0.3), (10.0, 0.005)] {
            let g = tf(&[wn * wn], &[1.0, 2.0 * zeta * wn, wn * wn]);
            let p = hinf_norm(&g).unwrap();
            let want = 1.0 / (2.0 * zeta * (1.0 - zeta * zeta).sqrt());
            let w_want = wn * (1.0 - 2.0 * zeta * zeta).sqrt();
            assert!((p.gain - want).abs() < 1e-9 * want, "{} vs {want}", p.gain);
            assert!(
                (p.w_rad_s - w_want).abs() < 1e-5 * w_want,
                "{} vs {w_want}",
                p.w_rad_s
            );
        }
    }

    #[test]
    fn band_restricted_peaks() {
        let (wn, zeta) = (10.0, 0.05);
        let g = tf(&[wn * wn], &[1.0, 2.0 * zeta * wn, wn * wn]);
        let opts = PeakOptions::default();
        // Below the resonance the gain rises monotonically: the peak is at the band edge,
        // |G(j w)| = wn^2 / |wn^2 - w^2 + 2 j zeta wn w|.
        let w1 = 5.0;
        let want = wn * wn / ((wn * wn - w1 * w1).powi(2) + (2.0 * zeta * wn * w1).powi(2)).sqrt();
        let p = band_peak(&g, Band::up_to(w1), &opts).unwrap();
        assert!((p.gain - want).abs() < 1e-12 * want);
        assert_eq!(p.w_rad_s, w1);
        // Above 20 rad/s the gain falls: the peak is at 20.
        let w2 = 20.0;
        let want2 = wn * wn / ((wn * wn - w2 * w2).powi(2) + (2.0 * zeta * wn * w2).powi(2)).sqrt();
        let p2 = band_peak(&g, Band::from(w2), &opts).unwrap();
        assert!((p2.gain - want2).abs() < 1e-12 * want2);
    }

    #[test]
    fn feedthrough_and_peak_at_infinity() {
        // (s + 1)/(s + 10): gain rises from 0.1 to 1 at infinity.
        let g = tf(&[1.0, 1.0], &[1.0, 10.0]);
        let p = hinf_norm(&g).unwrap();
        assert!((p.gain - 1.0).abs() < 1e-12);
        assert!(p.w_rad_s.is_infinite());
        // Two resonances side by side (zeta 0.1 at 1 rad/s, zeta 0.05 at 10 rad/s): the
        // norm of the block-diagonal system is the larger closed-form peak, the second's.
        let g1 = tf(&[1.0], &[1.0, 0.2, 1.0]);
        let g2 = tf(&[100.0], &[1.0, 1.0, 100.0]);
        let mimo = g1.append(&g2).unwrap();
        let p = hinf_norm(&mimo).unwrap();
        let want = 1.0 / (2.0 * 0.05 * (1.0f64 - 0.0025).sqrt());
        assert!((p.gain - want).abs() < 1e-9 * want, "{p:?} vs {want}");
    }

    #[test]
    fn unstable_has_no_hinf_norm_and_axis_pole_is_infinite() {
        let g = tf(&[1.0], &[1.0, -1.0]);
        assert!(matches!(hinf_norm(&g), Err(NormError::Unstable(_))));
        let integ = tf(&[1.0], &[1.0, 0.0]);
        let p = band_peak(&integ, Band::ALL, &PeakOptions::default()).unwrap();
        assert!(p.gain.is_infinite());
    }

    #[test]
    fn discrete_peak_matches_closed_form() {
        // y[k+1] = a y[k] + (1 - a) u[k]: |G| peaks at w = 0 (gain 1), and at Nyquist
        // it is (1 - a)/(1 + a).
        let a = 0.9;
        let dt = 0.001;
        let g = StateSpace::new(
            DMatrix::from_element(1, 1, a),
            DMatrix::from_element(1, 1, 1.0 - a),
            DMatrix::from_element(1, 1, 1.0),
            DMatrix::from_element(1, 1, 0.0),
            Domain::Discrete { dt_s: dt },
        )
        .unwrap();
        let p = hinf_norm(&g).unwrap();
        assert!((p.gain - 1.0).abs() < 1e-10);
        let nyq = std::f64::consts::PI / dt;
        let hi = band_peak(&g, Band::from(nyq * 0.999_999), &PeakOptions::default()).unwrap();
        assert!((hi.gain - (1.0 - a) / (1.0 + a)).abs() < 1e-6);
    }

    #[test]
    fn improper_derivative_channel() {
        // G = 1/(s+1) + 0.01 s on [0, 100]: |G(j w)|^2 = 1/(1+w^2) + ... evaluated exactly
        // against a brute-force dense scan.
        let g = ImproperStateSpace {
            proper: tf(&[1.0], &[1.0, 1.0]),
            e: DMatrix::from_element(1, 1, 0.01),
        };
        let p = band_peak_improper(&g, Band::up_to(100.0), &PeakOptions::default()).unwrap();
        let f = |w: f64| {
            let s = Complex64::new(0.0, w);
            (1.0 / (s + 1.0) + 0.01 * s).norm()
        };
        let brute = (0..=200_000)
            .map(|k| f(k as f64 * 100.0 / 200_000.0))
            .fold(0.0, f64::max);
        assert!(p.gain >= brute * (1.0 - 1e-9), "{} < {brute}", p.gain);
        assert!((p.gain - brute).abs() < 1e-6 * brute);
        let all = band_peak_improper(&g, Band::ALL, &PeakOptions::default()).unwrap();
        assert!(all.gain.is_infinite());
    }

    #[test]
    fn a_non_finite_system_is_refused_before_iterating() {
        // A struct literal (`StateSpace::new` refuses it, an overflowing product does
        // not): the unbounded eigenvalue iteration of its poles never returned.
        let nan = StateSpace {
            a: DMatrix::from_row_slice(3, 3, &[-1.0, f64::NAN, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
            b: DMatrix::from_row_slice(3, 1, &[1.0, 0.0, 0.0]),
            c: DMatrix::from_row_slice(1, 3, &[0.0, 0.0, 1.0]),
            d: DMatrix::zeros(1, 1),
            domain: Domain::Continuous,
        };
        let r = crate::lti::eigen::within_20_s({
            let nan = nan.clone();
            move || band_peak(&nan, Band::ALL, &PeakOptions::default())
        });
        assert_eq!(r, Err(NormError::NonFinite));
        let r = crate::lti::eigen::within_20_s({
            let nan = nan.clone();
            move || hinf_norm(&nan)
        });
        assert_eq!(r, Err(NormError::NonFinite));
        let improper = ImproperStateSpace {
            proper: nan.clone(),
            e: DMatrix::from_element(1, 1, 0.01),
        };
        let r = crate::lti::eigen::within_20_s(move || {
            band_peak_improper(&improper, Band::up_to(10.0), &PeakOptions::default())
        });
        assert_eq!(r, Err(NormError::NonFinite));
        // Discrete: the bilinear image is checked too.
        let d = StateSpace {
            domain: Domain::Discrete { dt_s: 1e-3 },
            ..nan
        };
        assert_eq!(
            band_peak(&d, Band::ALL, &PeakOptions::default()),
            Err(NormError::NonFinite)
        );
    }

    #[test]
    fn the_level_iteration_is_bounded() {
        // zeta 0.005: the coarse grid misses the resonance, so one level step rises and
        // a bound of one step is reached still rising.
        let g = tf(&[100.0], &[1.0, 0.1, 100.0]);
        let opts = PeakOptions {
            max_iter: 1,
            grid_points: 8,
            ..PeakOptions::default()
        };
        assert_eq!(
            band_peak(&g, Band::ALL, &opts),
            Err(NormError::NotConverged(1))
        );
        assert!(band_peak(&g, Band::ALL, &PeakOptions::default()).is_ok());
    }
}
