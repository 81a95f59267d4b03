//! A dense primal-dual interior-point method for the SQP's small quadratic programs.
//!
//! The model of [`crate::tune::sqp`] has a handful of variables (the parameters, `t`
//! and `s`: 6 to 28) and a few hundred inequality rows, every row dense. A sparse
//! conic solver (Clarabel) factors the whole `(n + m)`-square KKT system at each of
//! its iterations, with its refinement, and spent a third of the synthesis time there.
//! Here the rows are eliminated first: each Newton step is one Cholesky factorization
//! of the `n`-square normal matrix `P + A' (z / s) A`, `O(m n^2)` flops (rows with a
//! single entry, the bounds, only add to its diagonal), with
//! Mehrotra's predictor-corrector (Nocedal & Wright, *Numerical Optimization*, 2nd ed.,
//! Sec. 16.6) and rows scaled to unit norm. The SQP falls back to Clarabel when this
//! does not converge, so the fast path needs no safety margin of its own.

use nalgebra::{Cholesky, DMatrix, DVector};

/// Options of [`solve`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpOptions {
    /// Iteration limit.
    pub max_iter: usize,
    /// Relative tolerance on the primal and dual residuals and the duality gap.
    pub tol: f64,
}

impl Default for QpOptions {
    fn default() -> Self {
        Self {
            max_iter: 80,
            tol: 1e-8,
        }
    }
}

/// A solution of [`solve`].
#[derive(Debug, Clone, PartialEq)]
pub struct QpSolution {
    /// The minimizer.
    pub x: DVector<f64>,
    /// The multipliers of the rows of `A x <= b` (nonnegative).
    pub z: DVector<f64>,
    /// Newton steps taken.
    pub iterations: usize,
}

/// Why [`solve`] gave no solution.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum QpError {
    /// An input entry is NaN or infinite, or the shapes disagree.
    #[error("the QP has a NaN or infinite entry, or inconsistent shapes")]
    BadInput,
    /// The normal matrix could not be factored even regularized.
    #[error("the QP's normal matrix is singular (the problem may be unbounded)")]
    Singular,
    /// The iteration limit was reached first.
    #[error("the QP did not converge in {0} interior-point iterations")]
    NotConverged(usize),
}

/// Minimizes `x' P x / 2 + q' x` subject to `A x <= b`, `P` symmetric positive
/// semidefinite (only its values are used, both triangles), starting from `x0` (any
/// point; its infeasible rows are given slack).
pub fn solve(
    p: &DMatrix<f64>,
    q: &DVector<f64>,
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    x0: &DVector<f64>,
    opts: &QpOptions,
) -> Result<QpSolution, QpError> {
    let (m, n) = a.shape();
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if p.shape() != (n, n)
        || q.len() != n
        || b.len() != m
        || x0.len() != n
        || !(finite(p.as_slice())
            && finite(q.as_slice())
            && finite(a.as_slice())
            && finite(b.as_slice())
            && finite(x0.as_slice()))
    {
        return Err(QpError::BadInput);
    }
    // Rows scaled to unit norm: the rows' gradients span many decades, and the scaled
    // problem has the same solution with multipliers z_i / c_i.
    let c: Vec<f64> = a
        .row_iter()
        .map(|r| {
            let norm = r.norm();
            if norm > 0.0 { 1.0 / norm } else { 1.0 }
        })
        .collect();
    let rows = Rows::new(a, &c);
    // The rows in `rows`' order (dense first), and their scaled right-hand sides.
    let b = DVector::from_iterator(m, rows.order.iter().map(|&i| b[i] * c[i]));
    let mut x = x0.clone();
    // Mehrotra's starting point (Nocedal & Wright, Sec. 16.6, with z = 1 for the least
    // squares multipliers): slacks shifted positive, then both shifted to balance s'z.
    let mut s = &b - rows.mul(&x);
    let shift = (-1.5 * s.min()).max(0.0);
    s.add_scalar_mut(shift);
    let mut z = DVector::from_element(m, 1.0);
    let sz = s.dot(&z).max(1e-12);
    s.add_scalar_mut(0.5 * sz / z.sum());
    z.add_scalar_mut(0.5 * sz / s.sum().max(1e-12));
    let bnorm = 1.0 + b.amax();
    let diag_scale = 1.0 + p.diagonal().amax();
    for it in 0..opts.max_iter {
        let px = p * &x;
        let atz = rows.tr_mul(&z);
        let r_d = &px + q + &atz;
        let r_p = rows.mul(&x) + &s - &b;
        let gap = s.dot(&z);
        let objective = 0.5 * x.dot(&px) + q.dot(&x);
        // Residuals relative to the terms they are made of, as Clarabel measures them.
        let qnorm = 1.0 + q.amax().max(px.amax()).max(atz.amax());
        if r_p.amax() <= opts.tol * bnorm
            && r_d.amax() <= opts.tol * qnorm
            && gap <= opts.tol * (1.0 + objective.abs())
        {
            let mut z_rows = DVector::zeros(m);
            for (k, &i) in rows.order.iter().enumerate() {
                z_rows[i] = z[k] * c[i];
            }
            return Ok(QpSolution {
                x,
                z: z_rows,
                iterations: it,
            });
        }
        let mu = gap / m.max(1) as f64;
        let d = z.component_div(&s);
        let mut normal = p.clone();
        rows.add_normal(&d, &mut normal);
        let chol = factor(normal, diag_scale).ok_or(QpError::Singular)?;
        // The Newton system for residuals (r1, r2, r3) of the blocks
        // P dx + A' dz = -r1, A dx + ds = -r2, Z ds + S dz = -r3, by elimination:
        // (P + A' D A) dx = -r1 - A' ((z r2 - r3) / s), ds = -r2 - A dx,
        // dz = (z r2 - r3 + z A dx) / s.
        let eliminate = |r1: &DVector<f64>, r2: &DVector<f64>, r3: &DVector<f64>| {
            let w = (z.component_mul(r2) - r3).component_div(&s);
            let dx = chol.solve(&(-r1 - rows.tr_mul(&w)));
            let adx = rows.mul(&dx);
            let ds = -r2 - &adx;
            let dz = (z.component_mul(r2) - r3 + z.component_mul(&adx)).component_div(&s);
            (dx, ds, dz)
        };
        // Near the end D spans many decades and the elimination loses digits in dz:
        // a round of refinement on the unreduced system's residuals recovers them.
        let direction = |r_c: &DVector<f64>| {
            let (dx, ds, dz) = eliminate(&r_d, &r_p, r_c);
            let e1 = &r_d + p * &dx + rows.tr_mul(&dz);
            let e2 = &r_p + rows.mul(&dx) + &ds;
            let e3 = r_c + z.component_mul(&ds) + s.component_mul(&dz);
            let (cx, cs, cz) = eliminate(&e1, &e2, &e3);
            (dx + cx, ds + cs, dz + cz)
        };
        let (_, ds_aff, dz_aff) = direction(&s.component_mul(&z));
        let alpha_aff = step_to_boundary(&s, &ds_aff).min(step_to_boundary(&z, &dz_aff));
        let mu_aff = (&s + &ds_aff * alpha_aff).dot(&(&z + &dz_aff * alpha_aff)) / m.max(1) as f64;
        let sigma = (mu_aff / mu).clamp(0.0, 1.0).powi(3);
        let r_c = s.component_mul(&z) + ds_aff.component_mul(&dz_aff)
            - DVector::from_element(m, sigma * mu);
        let (dx, ds, dz) = direction(&r_c);
        let alpha = (0.99 * step_to_boundary(&s, &ds).min(step_to_boundary(&z, &dz))).min(1.0);
        x += &dx * alpha;
        s += &ds * alpha;
        z += &dz * alpha;
        if !(finite(x.as_slice()) && finite(s.as_slice()) && finite(z.as_slice())) {
            return Err(QpError::Singular);
        }
    }
    Err(QpError::NotConverged(opts.max_iter))
}

/// The scaled constraint rows, reordered: the dense rows (the SQP's samples) as a
/// matrix, then the rows with a single nonzero entry (the trust region's bounds and
/// `s >= 0`, a third of the rows) as a column and sign, which add to the normal
/// matrix's diagonal only instead of `n^2` products each.
struct Rows {
    dense: DMatrix<f64>,
    /// `(column, coefficient)` of each single-entry row.
    single: Vec<(usize, f64)>,
    /// The original index of each row, dense rows first.
    order: Vec<usize>,
}

impl Rows {
    /// `a`'s rows scaled by `c`.
    fn new(a: &DMatrix<f64>, c: &[f64]) -> Self {
        let mut dense_rows = Vec::new();
        let mut single = Vec::new();
        let mut single_rows = Vec::new();
        for (i, row) in a.row_iter().enumerate() {
            let mut nonzero = row.iter().enumerate().filter(|(_, v)| **v != 0.0);
            match (nonzero.next(), nonzero.next()) {
                (Some((j, v)), None) => {
                    single.push((j, v * c[i]));
                    single_rows.push(i);
                }
                _ => dense_rows.push(i),
            }
        }
        let dense = DMatrix::from_fn(dense_rows.len(), a.ncols(), |k, j| {
            a[(dense_rows[k], j)] * c[dense_rows[k]]
        });
        dense_rows.extend(single_rows);
        Self {
            dense,
            single,
            order: dense_rows,
        }
    }

    /// `A x`, in the rows' order.
    fn mul(&self, x: &DVector<f64>) -> DVector<f64> {
        let md = self.dense.nrows();
        let mut y = DVector::zeros(md + self.single.len());
        y.rows_mut(0, md).copy_from(&(&self.dense * x));
        for (k, &(j, v)) in self.single.iter().enumerate() {
            y[md + k] = v * x[j];
        }
        y
    }

    /// `A' v`, `v` in the rows' order: dot products of the dense rows' (contiguous)
    /// columns.
    fn tr_mul(&self, v: &DVector<f64>) -> DVector<f64> {
        let md = self.dense.nrows();
        let mut y = self.dense.tr_mul(&v.rows(0, md));
        for (k, &(j, c)) in self.single.iter().enumerate() {
            y[j] += c * v[md + k];
        }
        y
    }

    /// `normal += A' diag(d) A`, `d` in the rows' order.
    fn add_normal(&self, d: &DVector<f64>, normal: &mut DMatrix<f64>) {
        let md = self.dense.nrows();
        let mut ad = self.dense.clone();
        for (k, mut row) in ad.row_iter_mut().enumerate() {
            row *= d[k];
        }
        // One triangle of dot products of (contiguous) columns, mirrored.
        let n = self.dense.ncols();
        for i in 0..n {
            let ai = self.dense.column(i);
            for j in i..n {
                let v = ai.dot(&ad.column(j));
                normal[(i, j)] += v;
                if i != j {
                    normal[(j, i)] += v;
                }
            }
        }
        for (k, &(j, c)) in self.single.iter().enumerate() {
            normal[(j, j)] += c * c * d[md + k];
        }
    }
}

/// The Cholesky factor of `m`, regularized on its diagonal (from 1e-14 of `scale`, the
/// objective's curvature, growing) where it is not numerically positive definite. Not
/// relative to `m`'s own diagonal: the rows at their bounds make that grow without
/// limit, and a regularization that follows it would swamp the free directions.
fn factor(m: DMatrix<f64>, scale: f64) -> Option<Cholesky<f64, nalgebra::Dyn>> {
    let mut reg = 1e-14 * scale;
    for _ in 0..6 {
        let mut r = m.clone();
        for i in 0..r.nrows() {
            r[(i, i)] += reg;
        }
        if let Some(c) = Cholesky::new(r) {
            return Some(c);
        }
        reg *= 1e3;
    }
    None
}

/// The largest `alpha` in (0, 1/0.99] keeping `v + alpha dv >= 0`.
fn step_to_boundary(v: &DVector<f64>, dv: &DVector<f64>) -> f64 {
    v.iter()
        .zip(dv.iter())
        .filter(|(_, d)| **d < 0.0)
        .map(|(v, d)| -v / d)
        .fold(1.0 / 0.99, f64::min)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::rng::SplitMix64;

    /// The SQP's model in miniature: `x = [d (k), t, s]`, rows `f_j + g_j' d <= t`,
    /// `c_j + h_j' d <= s`, `s >= 0` and a box on `d`, objective `d' B d / 2 + t + rho s`.
    fn model(
        seed: u64,
        k: usize,
        rows: usize,
    ) -> (DMatrix<f64>, DVector<f64>, DMatrix<f64>, DVector<f64>) {
        let mut r = SplitMix64::new(seed);
        let mut u = || 2.0 * r.next_f64() - 1.0;
        let n = k + 2;
        let l = DMatrix::from_fn(k, k, |_, _| u());
        let mut p = DMatrix::zeros(n, n);
        p.view_mut((0, 0), (k, k))
            .copy_from(&(&l * l.transpose() + DMatrix::identity(k, k) * 1e-3));
        let mut q = DVector::zeros(n);
        q[k] = 1.0;
        q[k + 1] = 10.0;
        let m = rows + 1 + 2 * k;
        let mut a = DMatrix::zeros(m, n);
        let mut b = DVector::zeros(m);
        for i in 0..rows {
            // Gradients over several decades, as the synthesis' samples are.
            let scale = 10f64.powf(3.0 * u());
            for j in 0..k {
                a[(i, j)] = scale * u();
            }
            a[(i, if i % 3 == 0 { k + 1 } else { k })] = -1.0;
            b[i] = -u();
        }
        a[(rows, k + 1)] = -1.0;
        for j in 0..k {
            a[(rows + 1 + 2 * j, j)] = 1.0;
            a[(rows + 2 + 2 * j, j)] = -1.0;
            b[rows + 1 + 2 * j] = 0.1 + r.next_f64();
            b[rows + 2 + 2 * j] = 0.1 + r.next_f64();
        }
        (p, q, a, b)
    }

    #[test]
    fn solutions_satisfy_the_kkt_conditions() {
        for seed in 0..40 {
            let (p, q, a, b) = model(seed, 14, 120);
            let x0 = DVector::zeros(q.len());
            let sol = solve(&p, &q, &a, &b, &x0, &QpOptions::default()).unwrap();
            let slack = &b - &a * &sol.x;
            assert!(
                slack.min() >= -1e-7,
                "seed {seed}: infeasible by {}",
                -slack.min()
            );
            assert!(sol.z.min() >= 0.0, "seed {seed}: a negative multiplier");
            let stationarity = &p * &sol.x + &q + a.transpose() * &sol.z;
            assert!(
                stationarity.amax() <= 1e-6,
                "seed {seed}: stationarity {}",
                stationarity.amax()
            );
            let complementarity = slack.component_mul(&sol.z).amax();
            assert!(
                complementarity <= 1e-6,
                "seed {seed}: complementarity {complementarity}"
            );
        }
    }

    #[test]
    fn the_optimum_agrees_with_clarabel() {
        use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT};
        for seed in 100..120 {
            let (p, q, a, b) = model(seed, 8, 60);
            let x0 = DVector::zeros(q.len());
            let ours = solve(&p, &q, &a, &b, &x0, &QpOptions::default()).unwrap();
            let settings = DefaultSettingsBuilder::default()
                .verbose(false)
                .build()
                .unwrap();
            let pu = crate::tune::sqp::csc(&p, true);
            let ac = crate::tune::sqp::csc(&a, false);
            let mut solver = DefaultSolver::new(
                &pu,
                q.as_slice(),
                &ac,
                b.as_slice(),
                &[NonnegativeConeT(a.nrows())],
                settings,
            )
            .unwrap();
            solver.solve();
            let theirs = DVector::from_column_slice(&solver.solution.x);
            let f = |x: &DVector<f64>| 0.5 * x.dot(&(&p * x)) + q.dot(x);
            let (fo, ft) = (f(&ours.x), f(&theirs));
            assert!(
                (fo - ft).abs() <= 1e-6 * (1.0 + ft.abs()),
                "seed {seed}: {fo} vs Clarabel {ft}"
            );
        }
    }

    #[test]
    fn bad_input_is_refused_before_iterating() {
        let (p, q, mut a, b) = model(7, 3, 5);
        a[(0, 0)] = f64::NAN;
        let x0 = DVector::zeros(q.len());
        assert_eq!(
            solve(&p, &q, &a, &b, &x0, &QpOptions::default()),
            Err(QpError::BadInput)
        );
    }

    #[test]
    fn an_unbounded_problem_is_not_reported_as_solved() {
        // min t with no row bounding t from below.
        let p = DMatrix::zeros(1, 1);
        let q = DVector::from_element(1, 1.0);
        let a = DMatrix::from_element(1, 1, 1.0);
        let b = DVector::from_element(1, 1.0);
        let r = solve(&p, &q, &a, &b, &DVector::zeros(1), &QpOptions::default());
        assert!(r.is_err(), "{r:?}");
    }
}
