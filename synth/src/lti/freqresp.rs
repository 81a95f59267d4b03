//! Frequency response from a state-space realization through Hessenberg reductions.
//!
//! Each output `i` gets its own observer Hessenberg form, computed once with orthogonal
//! transforms: `Z_i^T A Z_i = H_i` upper Hessenberg with `c_i Z_i = gamma_i e_n^T`
//! (Householder reflection of `c_i` onto `e_n`, then the usual Householder Hessenberg
//! reduction that leaves that coordinate alone). Each frequency then costs, per output,
//! one `O(n^2)` Hessenberg elimination of `(x I - H_i) V = Z_i^T B` (`x = j w` or
//! `exp(j w dt)`), by Gaussian elimination with partial pivoting that respects the
//! Hessenberg structure (Laub, 1981; the method of MATLAB's and Slycot's `freqresp`).
//! Because `c_i Z_i` is a multiple of `e_n`, only the last entry of `V` is needed: it is
//! the last right-hand-side row after the elimination over the last pivot, so there is
//! no back substitution and the upper factor is never stored.
//!
//! Only orthogonal similarity transforms are used (no eigenvectors, no multiplied-out
//! polynomials), so the response is that of a system within rounding of the given one;
//! this keeps the digits a closed loop loses when its transfer functions are multiplied
//! out into high-order polynomials.
//!
//! Per frequency and output an evaluation reads only the band of `H_i` (upper triangle
//! and subdiagonal) once, with one working row and one right-hand-side row of scratch, on
//! the stack (up to 128 states and inputs; on the heap beyond, once per call). The batch
//! methods [`FrequencyResponse::siso_many`] and [`FrequencyResponse::at_many`] run
//! `LANES` frequencies through each elimination together, real and imaginary parts in
//! separate lanes, which the compiler turns into SIMD arithmetic and which spreads the
//! per-step work (pivot choice, division, indexing) over the lanes; they give the same
//! numbers as the per-point methods. When a system has more outputs than inputs the dual
//! `(A^T, C^T, B^T)` is stored instead, so the cost grows with `min(p, m)`.

use nalgebra::{DMatrix, DVector, Hessenberg};
use num_complex::Complex64;

use super::{Domain, ImproperStateSpace, StateSpace};

const ZERO: Complex64 = Complex64::new(0.0, 0.0);
const INFINITE: Complex64 = Complex64::new(f64::INFINITY, 0.0);

/// Scratch entries (each one `[f64; L]`, `L` lanes) kept on the stack: an elimination
/// needs `2 (n + k)` (working row and right-hand-side row, real and imaginary parts) for
/// `k` right-hand sides, so this tier covers `n + k <= 32`.
const STACK_SMALL: usize = 64;
/// The larger stack tier, `n + k <= 128`; beyond it the scratch is allocated.
const STACK_LARGE: usize = 256;

/// A system prepared for repeated frequency-response evaluation.
#[derive(Debug, Clone)]
pub struct FrequencyResponse {
    n: usize,
    /// Outputs and inputs of the stored realization: `(p, m)`, or `(m, p)` for the dual.
    rows: usize,
    cols: usize,
    /// `H_i` of stored output `i`, row-major `n x n` at `h[i n^2..]`; only the band
    /// (upper triangle and subdiagonal) is read.
    h: Vec<f64>,
    /// `-1 / H_i[k + 1][k]` (0 where that is 0) at `isub[i n + k]`, `k < n - 1`.
    isub: Vec<f64>,
    /// `Z_i^T B` of stored output `i`, row-major `n x cols` at `b[i n cols..]`.
    b: Vec<f64>,
    /// `gamma_i`, with `c_i Z_i = gamma_i e_n^T`.
    gamma: Vec<f64>,
    /// True when the dual (transposed) realization is stored (more outputs than inputs).
    dual: bool,
    d: DMatrix<f64>,
    /// Coefficient of `s` for an [`ImproperStateSpace`]; `None` when proper.
    e: Option<DMatrix<f64>>,
    domain: Domain,
}

impl FrequencyResponse {
    /// Balances `sys` and reduces it to one observer Hessenberg form per output.
    pub fn new(sys: &StateSpace) -> Self {
        let bal = sys.balanced();
        let n = bal.order();
        let (p, m) = bal.d.shape();
        let dual = p > m;
        let (rows, cols) = if dual { (m, p) } else { (p, m) };
        let mut fr = Self {
            n,
            rows,
            cols,
            h: Vec::new(),
            isub: Vec::new(),
            b: Vec::new(),
            gamma: Vec::new(),
            dual,
            d: bal.d.clone(),
            e: None,
            domain: bal.domain,
        };
        if n == 0 || rows == 0 {
            return fr;
        }
        // The stored realization: (A, B, C), or its dual (A^T, C^T, B^T).
        let (a, b, c) = if dual {
            (bal.a.transpose(), bal.c.transpose(), bal.b.transpose())
        } else {
            (bal.a, bal.b, bal.c)
        };
        fr.h = vec![0.0; rows * n * n];
        fr.isub = vec![0.0; rows * n];
        fr.b = Vec::with_capacity(rows * n * cols);
        fr.gamma = Vec::with_capacity(rows);
        for i in 0..rows {
            let ci: Vec<f64> = c.row(i).iter().copied().collect();
            let (hm, z) = observer_form(&a, &ci);
            let hi = &mut fr.h[i * n * n..(i + 1) * n * n];
            for r in 0..n {
                for col in r.saturating_sub(1)..n {
                    hi[r * n + col] = hm[(r, col)];
                }
            }
            for k in 0..n - 1 {
                let sub = hm[(k + 1, k)];
                fr.isub[i * n + k] = if sub == 0.0 { 0.0 } else { -1.0 / sub };
            }
            // Row-major, so that an elimination step reads one contiguous row.
            fr.b.extend_from_slice((&b.transpose() * &z).as_slice());
            // c_i Z_i: its first n - 1 entries are zero to rounding and are dropped.
            let cz = DMatrix::from_row_slice(1, n, &ci) * &z;
            fr.gamma.push(cz[(0, n - 1)]);
        }
        fr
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
        let mut g = DMatrix::from_element(self.outputs(), self.inputs(), ZERO);
        self.at_point_into(x, g.as_mut_slice());
        g
    }

    /// [`Self::at_point`] into `out` (`p x m`, column-major as [`DMatrix::as_slice`]).
    /// Allocates nothing unless the system is large (more than 128 states and inputs).
    ///
    /// # Panics
    /// If `out.len() != p * m`.
    pub fn at_point_into(&self, x: Complex64, out: &mut [Complex64]) {
        assert_eq!(out.len(), self.outputs() * self.inputs(), "output length");
        self.direct_part(x, out);
        if self.n == 0 || out.is_empty() {
            return;
        }
        with_scratch(self.lane_len(self.cols), [0.0; 1], |ws| {
            for i in 0..self.rows {
                let gamma = self.eliminate(i, self.cols, [x], ws);
                let (yr, yi) = self.lane_results(self.cols, ws);
                self.add_row(
                    out,
                    i,
                    yr.iter()
                        .zip(yi)
                        .map(|(r, im)| gamma * Complex64::new(r[0], im[0])),
                );
            }
        });
        check_finite(out);
    }

    /// `G(j w)` (continuous) or `G(exp(j w dt))` (discrete); `w = inf` gives `D` in
    /// continuous time.
    pub fn at(&self, w_rad_s: f64) -> DMatrix<Complex64> {
        if self.is_infinity(w_rad_s) {
            return self.at_infinity();
        }
        self.at_point(self.point(w_rad_s))
    }

    /// [`Self::at`] at every frequency of `w_rad_s`: `out[i * p * m..(i + 1) * p * m]`
    /// receives `G` at `w_rad_s[i]`, column-major. Equal to calling [`Self::at`] at each
    /// frequency, but `LANES` frequencies are eliminated together, in SIMD-friendly
    /// lanes, and it allocates at most once per call.
    ///
    /// # Panics
    /// If `out.len() != w_rad_s.len() * p * m`.
    pub fn at_many(&self, w_rad_s: &[f64], out: &mut [Complex64]) {
        let (p, pm) = (self.outputs(), self.outputs() * self.inputs());
        assert_eq!(out.len(), w_rad_s.len() * pm, "output length");
        if pm == 0 {
            return;
        }
        with_scratch(self.lane_len(self.cols), [0.0; LANES], |ws| {
            for (wg, og) in w_rad_s.chunks(LANES).zip(out.chunks_mut(LANES * pm)) {
                let (finite, count) = self.group_points(wg);
                let finite = &finite[..count];
                for (&w, g) in wg.iter().zip(og.chunks_exact_mut(pm)) {
                    if self.is_infinity(w) {
                        for (i, v) in g.iter_mut().enumerate() {
                            *v = self.infinity_entry(i % p, i / p);
                        }
                    }
                }
                for &(f, x) in finite {
                    self.direct_part(x, &mut og[f * pm..(f + 1) * pm]);
                }
                if self.n == 0 || count == 0 {
                    continue;
                }
                let x = lane_points(finite);
                for i in 0..self.rows {
                    let gamma = self.eliminate(i, self.cols, x, ws);
                    let (yr, yi) = self.lane_results(self.cols, ws);
                    for (l, &(f, _)) in finite.iter().enumerate() {
                        let vals = yr
                            .iter()
                            .zip(yi)
                            .map(|(r, im)| gamma * Complex64::new(r[l], im[l]));
                        self.add_row(&mut og[f * pm..(f + 1) * pm], i, vals);
                    }
                }
                for &(f, _) in finite {
                    check_finite(&mut og[f * pm..(f + 1) * pm]);
                }
            }
        });
    }

    /// The (0, 0) entry of [`Self::at`]: the response of a SISO system.
    pub fn siso(&self, w_rad_s: f64) -> Complex64 {
        if self.is_infinity(w_rad_s) {
            return self.infinity_entry(0, 0);
        }
        let x = self.point(w_rad_s);
        let mut g = self.direct_entry(x);
        if self.n > 0 {
            with_scratch(self.lane_len(1), [0.0; 1], |ws| {
                let gamma = self.eliminate(0, 1, [x], ws);
                let (yr, yi) = self.lane_results(1, ws);
                g += gamma * Complex64::new(yr[0][0], yi[0][0]);
            });
        }
        if is_finite(g) { g } else { INFINITE }
    }

    /// [`Self::siso`] at every frequency of `w_rad_s`, into `out`. Equal to calling
    /// [`Self::siso`] at each frequency, but `LANES` frequencies are eliminated together,
    /// in SIMD-friendly lanes, and it allocates at most once per call.
    ///
    /// # Panics
    /// If `out.len() != w_rad_s.len()`.
    pub fn siso_many(&self, w_rad_s: &[f64], out: &mut [Complex64]) {
        assert_eq!(out.len(), w_rad_s.len(), "output length");
        with_scratch(self.lane_len(1), [0.0; LANES], |ws| {
            for (wg, og) in w_rad_s.chunks(LANES).zip(out.chunks_mut(LANES)) {
                let (finite, count) = self.group_points(wg);
                let finite = &finite[..count];
                for (&w, g) in wg.iter().zip(og.iter_mut()) {
                    if self.is_infinity(w) {
                        *g = self.infinity_entry(0, 0);
                    }
                }
                for &(f, x) in finite {
                    og[f] = self.direct_entry(x);
                }
                if self.n == 0 || count == 0 {
                    continue;
                }
                let gamma = self.eliminate(0, 1, lane_points(finite), ws);
                let (yr, yi) = self.lane_results(1, ws);
                for (l, &(f, _)) in finite.iter().enumerate() {
                    let g = og[f] + gamma * Complex64::new(yr[0][l], yi[0][l]);
                    og[f] = if is_finite(g) { g } else { INFINITE };
                }
            }
        });
    }

    /// Largest singular value of `G` at `w_rad_s` (the modulus for a SISO system).
    /// Infinite where the response is (a pole on the axis), and where the bounded SVD
    /// ([`super::eigen::sigma_max`]) does not converge: no gain bound is shown there.
    pub fn sigma_max(&self, w_rad_s: f64) -> f64 {
        if self.d.shape() == (1, 1) {
            return self.siso(w_rad_s).norm();
        }
        let g = self.at(w_rad_s);
        if g.iter().any(|v| !(v.re.is_finite() && v.im.is_finite())) {
            return f64::INFINITY;
        }
        super::eigen::sigma_max(&g).unwrap_or(f64::INFINITY)
    }

    /// True when `w_rad_s` is the continuous-time limit `w -> inf`.
    fn is_infinity(&self, w_rad_s: f64) -> bool {
        w_rad_s.is_infinite() && self.domain == Domain::Continuous
    }

    /// The limit as `w -> inf` in continuous time: `D`, or infinite where `E != 0`.
    fn at_infinity(&self) -> DMatrix<Complex64> {
        DMatrix::from_fn(self.outputs(), self.inputs(), |r, c| {
            self.infinity_entry(r, c)
        })
    }

    /// Entry `(r, c)` of [`Self::at_infinity`].
    fn infinity_entry(&self, r: usize, c: usize) -> Complex64 {
        match &self.e {
            Some(e) if e[(r, c)] != 0.0 => INFINITE,
            _ => Complex64::new(self.d[(r, c)], 0.0),
        }
    }

    /// `D + x E` into `out` (`p x m`, column-major).
    fn direct_part(&self, x: Complex64, out: &mut [Complex64]) {
        for (v, &d) in out.iter_mut().zip(self.d.iter()) {
            *v = Complex64::new(d, 0.0);
        }
        if let Some(e) = &self.e {
            for (v, &ev) in out.iter_mut().zip(e.iter()) {
                *v += x * ev;
            }
        }
    }

    /// Entry (0, 0) of `D + x E`.
    fn direct_entry(&self, x: Complex64) -> Complex64 {
        let mut g = Complex64::new(self.d[(0, 0)], 0.0);
        if let Some(e) = &self.e {
            g += x * e[(0, 0)];
        }
        g
    }

    /// Adds `y` as row `i` of the stored realization to `out` (`p x m`, column-major):
    /// row `i` of `G`, or column `i` for the dual.
    fn add_row(&self, out: &mut [Complex64], i: usize, y: impl Iterator<Item = Complex64>) {
        let p = self.outputs();
        if self.dual {
            for (o, v) in out[i * p..(i + 1) * p].iter_mut().zip(y) {
                *o += v;
            }
        } else {
            for (o, v) in out.iter_mut().skip(i).step_by(p).zip(y) {
                *o += v;
            }
        }
    }

    /// Lane scratch entries for `mm` right-hand sides: the working row and the
    /// right-hand-side row, real and imaginary parts apart.
    fn lane_len(&self, mm: usize) -> usize {
        2 * (self.n + mm)
    }

    /// The points of a group of frequencies that are not the continuous-time infinity,
    /// with their slots in the group, and how many there are.
    fn group_points(&self, wg: &[f64]) -> ([(usize, Complex64); LANES], usize) {
        let mut finite = [(0, ZERO); LANES];
        let mut count = 0;
        for (f, &w) in wg.iter().enumerate() {
            if !self.is_infinity(w) {
                finite[count] = (f, self.point(w));
                count += 1;
            }
        }
        (finite, count)
    }

    /// Eliminates stored output `i` with its first `mm` stored inputs at the `L` points
    /// `x` (one per lane), leaving `e_n^T (x I - H_i)^{-1} Z_i^T B[:, ..mm]` in the
    /// right-hand-side rows of `ws` (see [`Self::lane_results`]); returns `gamma_i`.
    #[inline(always)]
    fn eliminate<const L: usize>(
        &self,
        i: usize,
        mm: usize,
        x: [Complex64; L],
        ws: &mut [[f64; L]],
    ) -> f64 {
        let n = self.n;
        let form = Form {
            n,
            h: &self.h[i * n * n..(i + 1) * n * n],
            isub: &self.isub[i * n..(i + 1) * n],
            b: &self.b[i * n * self.cols..(i + 1) * n * self.cols],
            b_cols: self.cols,
        };
        hessenberg_last(form, mm, x, &mut ws[..self.lane_len(mm)]);
        self.gamma[i]
    }

    /// The real and imaginary parts of the `mm` results left in `ws` by
    /// [`Self::eliminate`].
    fn lane_results<'a, const L: usize>(
        &self,
        mm: usize,
        ws: &'a [[f64; L]],
    ) -> (&'a [[f64; L]], &'a [[f64; L]]) {
        let y = &ws[2 * self.n..2 * (self.n + mm)];
        y.split_at(mm)
    }
}

/// Frequencies eliminated together by the batch methods.
const LANES: usize = 8;

/// One point per lane; lanes past `finite.len()` repeat the last point (their results
/// are dropped).
fn lane_points<const L: usize>(finite: &[(usize, Complex64)]) -> [Complex64; L] {
    std::array::from_fn(|l| finite[l.min(finite.len() - 1)].1)
}

/// Replaces `g` by all-infinite entries when any entry is not finite (an elimination hit
/// an eigenvalue or overflowed).
fn check_finite(g: &mut [Complex64]) {
    if !g.iter().all(|v| is_finite(*v)) {
        g.fill(INFINITE);
    }
}

/// The observer Hessenberg form of `(a, c)`: `(H, Z)` with `Z` orthogonal,
/// `H = Z^T a Z` upper Hessenberg (zero below the subdiagonal) and `c Z` a multiple of
/// `e_n^T` (to rounding).
///
/// With `J` the reversal permutation, a Householder reflection `P` maps `J c^T` onto
/// `e_1`, and the Householder Hessenberg reduction `Q^T (P J a^T J P) Q` leaves the first
/// coordinate alone (`Q e_1 = e_1`); then `Z = J P Q J`.
fn observer_form(a: &DMatrix<f64>, c: &[f64]) -> (DMatrix<f64>, DMatrix<f64>) {
    let n = a.nrows();
    let m = DMatrix::from_fn(n, n, |i, j| a[(n - 1 - j, n - 1 - i)]);
    let u = DVector::from_fn(n, |i, _| c[n - 1 - i]);
    let p = householder_to_e1(&u);
    let (q, hc) = Hessenberg::new(&p * m * &p).unpack();
    let w = p * q;
    let z = DMatrix::from_fn(n, n, |i, j| w[(n - 1 - i, n - 1 - j)]);
    let h = DMatrix::from_fn(n, n, |i, j| {
        if j + 1 >= i {
            hc[(n - 1 - j, n - 1 - i)]
        } else {
            0.0
        }
    });
    (h, z)
}

/// The symmetric orthogonal `P = I - 2 v v^T / (v^T v)` with `P u` a multiple of `e_1`
/// (the identity when `u` is zero or already along `e_1`).
fn householder_to_e1(u: &DVector<f64>) -> DMatrix<f64> {
    let n = u.len();
    let sigma = u.norm();
    let tail = u.rows_range(1..).norm();
    if sigma == 0.0 || tail == 0.0 {
        return DMatrix::identity(n, n);
    }
    let mut v = u.clone();
    v[0] += if u[0] >= 0.0 { sigma } else { -sigma };
    let vv = v.norm_squared();
    DMatrix::identity(n, n) - (&v * v.transpose()) * (2.0 / vv)
}

/// Runs `f` on `len` scratch entries set to `zero`: on the stack when they fit in
/// `STACK_LARGE`, else on the heap.
fn with_scratch<T: Copy, R>(len: usize, zero: T, f: impl FnOnce(&mut [T]) -> R) -> R {
    if len <= STACK_SMALL {
        let mut buf = [zero; STACK_SMALL];
        f(&mut buf[..len])
    } else if len <= STACK_LARGE {
        let mut buf = [zero; STACK_LARGE];
        f(&mut buf[..len])
    } else {
        f(&mut vec![zero; len])
    }
}

fn is_finite(v: Complex64) -> bool {
    v.re.is_finite() && v.im.is_finite()
}

/// `1 / v`, with one real division when `|v|^2` is a normal number and a scaled
/// computation otherwise (no spurious overflow or underflow).
#[inline(always)]
fn recip(v: Complex64) -> Complex64 {
    let n2 = v.norm_sqr();
    if n2.is_normal() {
        let s = 1.0 / n2;
        Complex64::new(v.re * s, -v.im * s)
    } else {
        let scale = v.re.abs().max(v.im.abs());
        let (re, im) = (v.re / scale, v.im / scale);
        let s = 1.0 / (scale * (re * re + im * im));
        Complex64::new(re * s, -im * s)
    }
}

/// One stored output's observer Hessenberg form, as [`hessenberg_last`] reads it.
#[derive(Debug, Clone, Copy)]
struct Form<'a> {
    n: usize,
    /// `H`, row-major `n x n`; only the band is read.
    h: &'a [f64],
    /// `-1 / H[k + 1][k]`.
    isub: &'a [f64],
    /// `Z^T B`, row-major `n x b_cols`.
    b: &'a [f64],
    b_cols: usize,
}

/// For `L` lanes (points `x_l`) at once: `y_l = e_n^T (x_l I - H)^{-1} B[:, ..mm]` for the
/// upper Hessenberg `H` and `B = Z^T B` of `form`. `ws` holds, as `[f64; L]` lanes, the
/// working row (real parts, then imaginary parts, `n` each) and the right-hand-side row
/// (real, then imaginary, `mm` each), where the result is left.
///
/// Gaussian elimination with partial pivoting that respects the Hessenberg structure:
/// step `k` keeps the larger (in modulus) of the working row `k` and row `k + 1` of
/// `x I - H` as row `k` of `U` and eliminates the other with it, on the right-hand sides
/// too. Only the last row of the triangular system is needed, so each row of `U` is
/// dropped as soon as it is made: the working row and the current right-hand-side row are
/// all the state, and the result is the last right-hand-side row over the last pivot.
/// Row `k + 1` of `x I - H` is real apart from its diagonal, which the swapped step uses
/// (complex-by-real products).
///
/// Each lane does exactly the arithmetic of a single-lane call (the pivot choice is made
/// per lane), so batch and single-point results agree. When all lanes make the same
/// choice, which is the rule for neighbouring frequencies, the step runs lane-parallel
/// with no per-lane branches.
///
/// A pivot that is exactly zero (`x` numerically an eigenvalue) makes the lane's result
/// NaN, through [`recip`]; callers check for non-finite results.
#[inline(always)]
fn hessenberg_last<const L: usize>(form: Form, mm: usize, x: [Complex64; L], ws: &mut [[f64; L]]) {
    let Form {
        n,
        h,
        isub,
        b,
        b_cols,
    } = form;
    let (wr, rest) = ws.split_at_mut(n);
    let (wi, rest) = rest.split_at_mut(n);
    let (yr, yi) = rest.split_at_mut(mm);
    let yi = &mut yi[..mm];
    let b = &b[..n * b_cols];
    let xr = x.map(|v| v.re);
    let xi = x.map(|v| v.im);
    for ((r, i), &hj) in wr.iter_mut().zip(wi.iter_mut()).zip(&h[..n]) {
        *r = [-hj; L];
        *i = [0.0; L];
    }
    wr[0] = lanes(|l| wr[0][l] + xr[l]);
    wi[0] = xi;
    for ((r, i), &bj) in yr.iter_mut().zip(yi.iter_mut()).zip(&b[..mm]) {
        *r = [bj; L];
        *i = [0.0; L];
    }
    for k in 0..n - 1 {
        // Row k + 1 of H from column k: [subdiagonal, diagonal, tail...].
        let row = &h[(k + 1) * n + k..(k + 2) * n];
        let (sub, tail) = (row[0], &row[2..]);
        // The diagonal entry x - h of row k + 1 of x I - H.
        let dr: [_; L] = lanes(|l| xr[l] - row[1]);
        let di = xi;
        let (ar, ai) = (wr[k], wi[k]);
        let swap: [_; L] = lanes(|l| sub * sub > ar[l] * ar[l] + ai[l] * ai[l]);
        let (wr, wi) = (&mut wr[k + 1..], &mut wi[k + 1..]);
        let bk = &b[(k + 1) * b_cols..(k + 1) * b_cols + mm];
        if swap.iter().all(|&s| s) {
            // Row k + 1 of x I - H, [-sub, x - h, -tail...], is the pivot row:
            // w -= lk r with lk = w_k / (-sub).
            let lr: [_; L] = lanes(|l| ar[l] * isub[k]);
            let li: [_; L] = lanes(|l| ai[l] * isub[k]);
            let (r0, i0) = (wr[0], wi[0]);
            wr[0] = lanes(|l| r0[l] - (lr[l] * dr[l] - li[l] * di[l]));
            wi[0] = lanes(|l| i0[l] - (lr[l] * di[l] + li[l] * dr[l]));
            for ((r, i), &hj) in wr[1..].iter_mut().zip(wi[1..].iter_mut()).zip(tail) {
                *r = lanes(|l| r[l] + lr[l] * hj);
                *i = lanes(|l| i[l] + li[l] * hj);
            }
            for ((r, i), &bj) in yr.iter_mut().zip(yi.iter_mut()).zip(bk) {
                *r = lanes(|l| r[l] - lr[l] * bj);
                *i = lanes(|l| i[l] - li[l] * bj);
            }
        } else if swap.iter().all(|&s| !s) {
            // The working row is the pivot row and row k + 1 becomes the new working row:
            // w <- r - lk w with lk = -sub / w_k, computed as r + nl w with nl = -lk.
            let (rr, ri) = recip_lanes(ar, ai);
            let nr: [_; L] = lanes(|l| rr[l] * sub);
            let ni: [_; L] = lanes(|l| ri[l] * sub);
            let (r0, i0) = (wr[0], wi[0]);
            wr[0] = lanes(|l| dr[l] + (nr[l] * r0[l] - ni[l] * i0[l]));
            wi[0] = lanes(|l| di[l] + (nr[l] * i0[l] + ni[l] * r0[l]));
            for ((r, i), &hj) in wr[1..].iter_mut().zip(wi[1..].iter_mut()).zip(tail) {
                let (r0, i0) = (*r, *i);
                *r = lanes(|l| (nr[l] * r0[l] - ni[l] * i0[l]) - hj);
                *i = lanes(|l| nr[l] * i0[l] + ni[l] * r0[l]);
            }
            for ((r, i), &bj) in yr.iter_mut().zip(yi.iter_mut()).zip(bk) {
                let (r0, i0) = (*r, *i);
                *r = lanes(|l| bj + (nr[l] * r0[l] - ni[l] * i0[l]));
                *i = lanes(|l| nr[l] * i0[l] + ni[l] * r0[l]);
            }
        } else {
            // Lanes disagree: w <- alpha w + beta r per lane, with (alpha, beta) = (1, -lk)
            // for a swap and (-lk, 1) otherwise; this rounds exactly as the branches above.
            let mut alpha = [Complex64::new(1.0, 0.0); L];
            let mut beta = [Complex64::new(1.0, 0.0); L];
            for l in 0..L {
                let wk = Complex64::new(ar[l], ai[l]);
                if swap[l] {
                    beta[l] = -(wk * isub[k]);
                } else {
                    alpha[l] = recip(wk) * sub;
                }
            }
            let upd = |r: &mut [f64; L], i: &mut [f64; L], rhs: Complex64, l: usize| {
                let v = alpha[l] * Complex64::new(r[l], i[l]) + beta[l] * rhs;
                (r[l], i[l]) = (v.re, v.im);
            };
            for l in 0..L {
                upd(&mut wr[0], &mut wi[0], Complex64::new(dr[l], di[l]), l);
                for ((r, i), &hj) in wr[1..].iter_mut().zip(wi[1..].iter_mut()).zip(tail) {
                    upd(r, i, Complex64::new(-hj, 0.0), l);
                }
                for ((r, i), &bj) in yr.iter_mut().zip(yi.iter_mut()).zip(bk) {
                    upd(r, i, Complex64::new(bj, 0.0), l);
                }
            }
        }
    }
    let (rr, ri) = recip_lanes(wr[n - 1], wi[n - 1]);
    for (r, i) in yr.iter_mut().zip(yi.iter_mut()) {
        let (r0, i0) = (*r, *i);
        *r = lanes(|l| r0[l] * rr[l] - i0[l] * ri[l]);
        *i = lanes(|l| r0[l] * ri[l] + i0[l] * rr[l]);
    }
}

/// `[f(0), .., f(L - 1)]`.
#[inline(always)]
fn lanes<T, const L: usize>(f: impl FnMut(usize) -> T) -> [T; L] {
    std::array::from_fn(f)
}

/// [`recip`] of `L` lanes `(re, im)`: lane-parallel when every `|v|^2` is normal.
#[inline(always)]
fn recip_lanes<const L: usize>(re: [f64; L], im: [f64; L]) -> ([f64; L], [f64; L]) {
    let n2: [_; L] = lanes(|l| re[l] * re[l] + im[l] * im[l]);
    if n2.iter().all(|v| v.is_normal()) {
        let s: [_; L] = lanes(|l| 1.0 / n2[l]);
        (lanes(|l| re[l] * s[l]), lanes(|l| -im[l] * s[l]))
    } else {
        let r: [_; L] = lanes(|l| recip(Complex64::new(re[l], im[l])));
        (r.map(|v| v.re), r.map(|v| v.im))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::lti::TransferFunction;
    use nalgebra::dmatrix;

    /// `C (x I - A)^{-1} B + D` by a dense complex LU of the unbalanced realization: an
    /// independent reference.
    fn dense_reference(sys: &StateSpace, x: Complex64) -> DMatrix<Complex64> {
        let n = sys.order();
        let cplx = |m: &DMatrix<f64>| m.map(|v| Complex64::new(v, 0.0));
        let m = DMatrix::<Complex64>::identity(n, n) * x - cplx(&sys.a);
        let v = m.lu().solve(&cplx(&sys.b)).expect("x is not an eigenvalue");
        cplx(&sys.c) * v + cplx(&sys.d)
    }

    fn rel_err(got: &DMatrix<Complex64>, want: &DMatrix<Complex64>) -> f64 {
        (got - want).norm() / want.norm()
    }

    /// A deterministic random stable-ish system with graded scaling (so that balancing
    /// has work to do).
    fn random_system(n: usize, p: usize, m: usize, seed: u64, domain: Domain) -> StateSpace {
        let mut s = seed;
        let mut rnd = move || {
            s = s
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        };
        let grade: Vec<f64> = (0..n)
            .map(|i| 10f64.powf(2.0 * i as f64 / n as f64))
            .collect();
        let mut a = DMatrix::from_fn(n, n, |i, j| 10.0 * rnd() * grade[i] / grade[j]);
        let b = DMatrix::from_fn(n, m, |i, _| rnd() * grade[i]);
        let c = DMatrix::from_fn(p, n, |_, j| rnd() / grade[j]);
        // D = 0 for odd seeds, so that it does not dominate at high frequencies.
        let d_scale = if seed.is_multiple_of(2) { 1.0 } else { 0.0 };
        let d = DMatrix::from_fn(p, m, |_, _| d_scale * rnd());
        match domain {
            Domain::Continuous => {
                for i in 0..n {
                    a[(i, i)] -= 5.0 * (n as f64).sqrt();
                }
            }
            Domain::Discrete { .. } => {
                let norm = a.norm();
                a /= 1.5 * norm;
            }
        }
        StateSpace::new(a, b, c, d, domain).unwrap()
    }

    /// Log-spaced frequencies, not a multiple of `LANES` long.
    fn test_grid(lo: f64, hi: f64, points: usize) -> Vec<f64> {
        (0..points)
            .map(|k| lo * (hi / lo).powf(k as f64 / (points - 1) as f64))
            .collect()
    }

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
        // And the whole curve against the closed form.
        for w in test_grid(0.1, 1e4, 61) {
            let s = Complex64::new(0.0, w);
            let want = wn * wn / (s * s + 2.0 * zeta * wn * s + wn * wn);
            assert!((fr.siso(w) - want).norm() <= 1e-13 * want.norm(), "w = {w}");
        }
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
        let g = fr.at(3.0);
        let s = Complex64::new(0.0, 3.0);
        assert!((g[(0, 0)] - 1.0 / (s + 1.0)).norm() < 1e-15);
        assert!((g[(1, 1)] - 2.0 / (s + 2.0)).norm() < 1e-15);
        assert_eq!(g[(0, 1)], ZERO);
        assert_eq!(g[(1, 0)], ZERO);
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

    #[test]
    fn improper_term_and_infinity() {
        // G = 1/(s + 1) + 0.5 s.
        let proper = StateSpace::new(
            dmatrix![-1.0],
            dmatrix![1.0],
            dmatrix![1.0],
            dmatrix![0.0],
            Domain::Continuous,
        )
        .unwrap();
        let sys = ImproperStateSpace {
            proper,
            e: dmatrix![0.5],
        };
        let fr = FrequencyResponse::improper(&sys);
        assert!(fr.is_improper());
        for w in [0.0, 0.3, 1.0, 7.0, 1e3] {
            let s = Complex64::new(0.0, w);
            let want = 1.0 / (s + 1.0) + 0.5 * s;
            assert!((fr.siso(w) - want).norm() <= 1e-15 * want.norm().max(1.0));
            assert!((fr.at(w)[(0, 0)] - want).norm() <= 1e-15 * want.norm().max(1.0));
        }
        assert_eq!(fr.siso(f64::INFINITY), INFINITE);
        assert_eq!(fr.at(f64::INFINITY)[(0, 0)], INFINITE);
        let mut out = [ZERO; 3];
        fr.siso_many(&[1.0, f64::INFINITY, 2.0], &mut out);
        assert_eq!(out[0], fr.siso(1.0));
        assert_eq!(out[1], INFINITE);
        assert_eq!(out[2], fr.siso(2.0));
    }

    #[test]
    fn an_eigenvalue_gives_infinity() {
        // An integrator at s = 0: the pivot is exactly zero.
        let sys = StateSpace::new(
            dmatrix![0.0, 1.0; 0.0, -3.0],
            dmatrix![0.0, 1.0; 1.0, 0.0],
            dmatrix![1.0, 0.0; 1.0, 1.0],
            dmatrix![0.0, 0.0; 0.0, 1.0],
            Domain::Continuous,
        )
        .unwrap();
        let fr = FrequencyResponse::new(&sys);
        assert_eq!(fr.siso(0.0), INFINITE);
        assert!(fr.at(0.0).iter().all(|v| *v == INFINITE));
        assert_eq!(fr.sigma_max(0.0), f64::INFINITY);
        let mut out = vec![ZERO; 4 * 3];
        fr.at_many(&[1.0, 0.0, 2.0], &mut out);
        assert!(out[4..8].iter().all(|v| *v == INFINITE));
        assert!(out[..4].iter().chain(&out[8..]).all(|v| is_finite(*v)));
        assert!(
            rel_err(
                &fr.at(1.0),
                &dense_reference(&sys, Complex64::new(0.0, 1.0))
            ) < 1e-14
        );
    }

    #[test]
    fn batch_equals_per_point() {
        // SISO, square MIMO, more outputs than inputs (the dual), more inputs than
        // outputs; continuous (with w = inf in the grid) and discrete; 21 frequencies, so
        // the last lane group is partial.
        let cases = [
            (random_system(9, 1, 1, 1, Domain::Continuous), true),
            (random_system(9, 3, 3, 2, Domain::Continuous), true),
            (random_system(7, 3, 1, 3, Domain::Continuous), true),
            (random_system(6, 1, 2, 4, Domain::Continuous), true),
            (
                random_system(8, 2, 2, 5, Domain::Discrete { dt_s: 1e-3 }),
                false,
            ),
        ];
        for (sys, continuous) in &cases {
            let mut grid = test_grid(0.1, 3e3, 20);
            grid.insert(13, if *continuous { f64::INFINITY } else { 0.0 });
            let fr = FrequencyResponse::improper(&ImproperStateSpace {
                proper: sys.clone(),
                e: DMatrix::from_fn(sys.d.nrows(), sys.d.ncols(), |r, c| {
                    if (r + c) % 2 == 0 { 0.25 } else { 0.0 }
                }),
            });
            let (p, m) = (fr.outputs(), fr.inputs());
            let mut many = vec![ZERO; grid.len() * p * m];
            fr.at_many(&grid, &mut many);
            let mut siso = vec![ZERO; grid.len()];
            fr.siso_many(&grid, &mut siso);
            for (k, &w) in grid.iter().enumerate() {
                let g = fr.at(w);
                assert_eq!(&many[k * p * m..(k + 1) * p * m], g.as_slice(), "w = {w}");
                assert_eq!(siso[k], fr.siso(w), "w = {w}");
                assert_eq!(siso[k], g[(0, 0)], "w = {w}");
                let mut into = vec![ZERO; p * m];
                if w.is_finite() {
                    fr.at_point_into(fr.point(w), &mut into);
                    assert_eq!(into.as_slice(), g.as_slice());
                }
            }
        }
    }

    #[test]
    fn random_systems_match_a_dense_solve() {
        // Every shape and both domains against the dense complex LU.
        let cases = [
            random_system(1, 1, 1, 11, Domain::Continuous),
            random_system(2, 2, 1, 12, Domain::Continuous),
            random_system(9, 3, 3, 13, Domain::Continuous),
            random_system(12, 4, 2, 14, Domain::Continuous),
            random_system(10, 2, 5, 15, Domain::Continuous),
            random_system(15, 2, 2, 16, Domain::Discrete { dt_s: 0.01 }),
        ];
        for sys in &cases {
            let fr = FrequencyResponse::new(sys);
            for w in test_grid(0.01, 1e4, 17) {
                let x = fr.point(w);
                let err = rel_err(&fr.at(w), &dense_reference(sys, x));
                assert!(err < 1e-13, "n = {}, w = {w}: {err:e}", sys.order());
            }
        }
    }

    #[test]
    fn large_systems_beyond_the_stack_scratch() {
        // n = 40: the larger stack tier; n = 150: heap scratch.
        for (n, p, m) in [(40, 1, 1), (40, 2, 3), (150, 1, 1), (150, 2, 2)] {
            let sys = random_system(n, p, m, n as u64, Domain::Continuous);
            let fr = FrequencyResponse::new(&sys);
            let grid = test_grid(0.1, 1e4, 11);
            let mut many = vec![ZERO; grid.len() * p * m];
            fr.at_many(&grid, &mut many);
            for (k, &w) in grid.iter().enumerate() {
                let want = dense_reference(&sys, fr.point(w));
                let g = fr.at(w);
                assert!(rel_err(&g, &want) < 1e-12, "n = {n}, w = {w}");
                assert_eq!(&many[k * p * m..(k + 1) * p * m], g.as_slice());
            }
        }
    }

    #[test]
    fn observer_forms_are_orthogonal_reductions() {
        let sys = random_system(9, 1, 1, 21, Domain::Continuous);
        let c: Vec<f64> = sys.c.iter().copied().collect();
        let (h, z) = observer_form(&sys.a, &c);
        let n = 9;
        assert!((z.transpose() * &z - DMatrix::<f64>::identity(n, n)).norm() < 1e-14);
        assert!((z.transpose() * &sys.a * &z - &h).norm() < 1e-13 * sys.a.norm());
        for i in 2..n {
            for j in 0..i - 1 {
                assert_eq!(h[(i, j)], 0.0);
            }
        }
        let cz = DMatrix::from_row_slice(1, n, &c) * &z;
        let c_norm = DMatrix::from_row_slice(1, n, &c).norm();
        assert!((cz[(0, n - 1)].abs() - c_norm).abs() < 1e-14 * c_norm);
        assert!(cz.columns(0, n - 1).norm() < 1e-14 * c_norm);
    }
}
