//! Eigenvalues with a bounded iteration.
//!
//! nalgebra's `complex_eigenvalues` runs its Schur iteration without a bound
//! (`max_niter = 0`): a matrix with entries near the overflow limit never converges and
//! the call never returns (`zd_ratio = 1e160` hung `sea-synth analyze` in the
//! Hamiltonian peak search). Every eigenvalue in the crate comes from here instead.

use nalgebra::{Complex, DMatrix, Schur};

/// Schur iterations allowed per row of the matrix (LAPACK's `hseqr` allows 30 per
/// eigenvalue; the extra margin costs nothing on the matrices that converge).
const SCHUR_SWEEPS_PER_ROW: usize = 100;

/// The eigenvalues of the square matrix `a`, or `None` when an entry is not finite or
/// the Schur iteration has not converged within its bound.
pub fn try_eigenvalues(a: &DMatrix<f64>) -> Option<Vec<Complex<f64>>> {
    let n = a.nrows();
    if n == 0 {
        return Some(Vec::new());
    }
    if !a.iter().all(|x| x.is_finite()) {
        return None;
    }
    let schur = Schur::try_new(a.clone(), f64::EPSILON, SCHUR_SWEEPS_PER_ROW * n + 100)?;
    let eig: Vec<Complex<f64>> = schur.complex_eigenvalues().iter().copied().collect();
    eig.iter()
        .all(|l| l.re.is_finite() && l.im.is_finite())
        .then_some(eig)
}

/// The eigenvalues of `a`; where they cannot be computed ([`try_eigenvalues`] is
/// `None`), `n` eigenvalues at `+inf`, so that any stability test reads the matrix as
/// unstable, never as stable.
pub fn eigenvalues(a: &DMatrix<f64>) -> Vec<Complex<f64>> {
    try_eigenvalues(a).unwrap_or_else(|| vec![Complex::new(f64::INFINITY, 0.0); a.nrows()])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agrees_with_the_unbounded_routine_on_a_plain_matrix() {
        let a = DMatrix::from_row_slice(3, 3, &[0.0, 1.0, 0.0, 0.0, 0.0, 1.0, -6.0, -11.0, -6.0]);
        let mut got: Vec<f64> = eigenvalues(&a).iter().map(|l| l.re).collect();
        got.sort_by(f64::total_cmp);
        for (g, w) in got.iter().zip([-3.0, -2.0, -1.0]) {
            assert!((g - w).abs() < 1e-9, "{got:?}");
        }
    }

    #[test]
    fn a_matrix_that_cannot_be_solved_reads_as_unstable_and_returns() {
        let a = DMatrix::from_row_slice(2, 2, &[f64::NAN, 1.0, 0.0, 1.0]);
        assert_eq!(try_eigenvalues(&a), None);
        assert!(eigenvalues(&a).iter().all(|l| l.re == f64::INFINITY));
    }
}
