//! Bounded eigenvalue and singular-value decompositions.
//!
//! nalgebra's `complex_eigenvalues`, `symmetric_eigen` and `singular_values` iterate
//! until they converge, with no bound: a matrix with a NaN entry never converges and
//! they spin forever (a NaN in a 3x3 matrix is enough). These wrappers refuse a
//! non-finite matrix before iterating and stop after [`qr_iterations`] QR sweeps with a
//! typed error, on the same algorithms (`Schur::try_new`, `SymmetricEigen::try_new`,
//! `SVD::try_new_unordered`), so that their results are the unbounded ones' to the bit.

use nalgebra::{DMatrix, Dyn, SVD, Schur, SymmetricEigen};
use num_complex::Complex64;

/// Which decomposition failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decomposition {
    /// The real Schur form (eigenvalues of a general matrix).
    Schur,
    /// The eigen-decomposition of a symmetric matrix.
    SymmetricEigen,
    /// The singular values.
    Svd,
}

impl std::fmt::Display for Decomposition {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Decomposition::Schur => "eigenvalue (Schur) decomposition",
            Decomposition::SymmetricEigen => "symmetric eigen-decomposition",
            Decomposition::Svd => "singular-value decomposition",
        })
    }
}

/// Errors of the bounded decompositions.
#[derive(Debug, Clone, Copy, thiserror::Error, PartialEq)]
pub enum EigenError {
    /// An entry is NaN or infinite: refused before iterating (nalgebra would not return).
    #[error(
        "{what} refused: the {rows}x{cols} matrix has a NaN or infinite entry (a coefficient overflowed); check the model's coefficients and their range"
    )]
    NonFinite {
        /// The decomposition.
        what: Decomposition,
        /// Rows of the matrix.
        rows: usize,
        /// Columns of the matrix.
        cols: usize,
    },
    /// The iteration reached its bound without converging.
    #[error(
        "{what} of a {rows}x{cols} matrix did not converge in {iterations} iterations (a badly scaled matrix); check the model's coefficients, their range, or lower the order"
    )]
    NoConvergence {
        /// The decomposition.
        what: Decomposition,
        /// Rows of the matrix.
        rows: usize,
        /// Columns of the matrix.
        cols: usize,
        /// The bound reached.
        iterations: usize,
    },
}

/// Most QR sweeps a decomposition of an `n`-dimensional matrix makes: `30 max(n, 10)`,
/// LAPACK's bound (`dlahqr`'s `ITMAX`). Well-scaled matrices need about two per
/// eigenvalue.
pub fn qr_iterations(n: usize) -> usize {
    30 * n.max(10)
}

fn check_finite<T>(
    m: &DMatrix<T>,
    what: Decomposition,
    finite: impl Fn(&T) -> bool,
) -> Result<(), EigenError> {
    if m.iter().all(finite) {
        Ok(())
    } else {
        Err(EigenError::NonFinite {
            what,
            rows: m.nrows(),
            cols: m.ncols(),
        })
    }
}

/// The eigenvalues of a square matrix, bounded: at most [`qr_iterations`] sweeps of the
/// double-shift QR iteration.
pub fn eigenvalues(a: &DMatrix<f64>) -> Result<Vec<Complex64>, EigenError> {
    let what = Decomposition::Schur;
    check_finite(a, what, |v| v.is_finite())?;
    let n = a.nrows();
    if n == 0 {
        return Ok(Vec::new());
    }
    let iterations = qr_iterations(n);
    let schur =
        Schur::try_new(a.clone(), f64::EPSILON, iterations).ok_or(EigenError::NoConvergence {
            what,
            rows: n,
            cols: a.ncols(),
            iterations,
        })?;
    Ok(schur.complex_eigenvalues().iter().copied().collect())
}

/// The eigen-decomposition of a symmetric matrix (its lower triangle is read), bounded
/// as [`eigenvalues`].
pub fn symmetric_eigen(a: DMatrix<f64>) -> Result<SymmetricEigen<f64, Dyn>, EigenError> {
    let what = Decomposition::SymmetricEigen;
    check_finite(&a, what, |v| v.is_finite())?;
    let (rows, cols) = a.shape();
    let iterations = qr_iterations(rows);
    SymmetricEigen::try_new(a, f64::EPSILON, iterations).ok_or(EigenError::NoConvergence {
        what,
        rows,
        cols,
        iterations,
    })
}

/// The largest singular value of a complex matrix (0 for an empty one), bounded as
/// [`eigenvalues`].
pub fn sigma_max(g: &DMatrix<Complex64>) -> Result<f64, EigenError> {
    let what = Decomposition::Svd;
    check_finite(g, what, |v| v.re.is_finite() && v.im.is_finite())?;
    let (rows, cols) = g.shape();
    if g.is_empty() {
        return Ok(0.0);
    }
    let iterations = qr_iterations(rows.max(cols));
    // nalgebra's own tolerance for `singular_values` (5 machine epsilons).
    let svd = SVD::try_new_unordered(g.clone(), false, false, 5.0 * f64::EPSILON, iterations)
        .ok_or(EigenError::NoConvergence {
            what,
            rows,
            cols,
            iterations,
        })?;
    Ok(svd.singular_values.iter().copied().fold(0.0, f64::max))
}

/// Runs `f` on a thread and fails if it does not return within 20 s (a hang detector for
/// the tests of bounded iterations: the unbounded calls they replace never returned).
#[cfg(test)]
pub(crate) fn within_20_s<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(std::time::Duration::from_secs(20))
        .expect("did not return within 20 s (hangs)")
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::dmatrix;

    #[test]
    fn a_nan_entry_is_refused_not_iterated() {
        // nalgebra's `complex_eigenvalues` and `singular_values` spin forever on it.
        let a = dmatrix![1.0, f64::NAN, 0.0; 1.0, 0.0, 0.0; 0.0, 1.0, 0.0];
        let e = within_20_s({
            let a = a.clone();
            move || eigenvalues(&a)
        });
        assert!(matches!(
            e,
            Err(EigenError::NonFinite {
                what: Decomposition::Schur,
                rows: 3,
                ..
            })
        ));
        let g = a.map(|v| Complex64::new(v, 0.0));
        let s = within_20_s(move || sigma_max(&g));
        assert!(matches!(
            s,
            Err(EigenError::NonFinite {
                what: Decomposition::Svd,
                ..
            })
        ));
        // An imaginary part alone NaN (nalgebra panics "Singular value was NaN").
        let g = dmatrix![Complex64::new(1.0, f64::NAN), Complex64::new(1.0, 0.0);
                         Complex64::new(0.0, 0.0), Complex64::new(1.0, 0.0)];
        assert!(matches!(sigma_max(&g), Err(EigenError::NonFinite { .. })));
        let inf = dmatrix![1.0, f64::INFINITY; f64::INFINITY, 0.0];
        assert!(matches!(
            symmetric_eigen(inf),
            Err(EigenError::NonFinite {
                what: Decomposition::SymmetricEigen,
                ..
            })
        ));
    }

    #[test]
    fn bounded_results_are_nalgebras() {
        let a = dmatrix![-1.0, 2.0, 0.5; -3.0, -0.2, 1.0; 0.0, 4.0, -2.0];
        let got = eigenvalues(&a).unwrap();
        let want: Vec<Complex64> = a.complex_eigenvalues().iter().copied().collect();
        assert_eq!(got, want);
        let g = a.map(|v| Complex64::new(v, 0.5 * v));
        assert_eq!(sigma_max(&g).unwrap(), g.singular_values().max());
        let s = &a + a.transpose();
        assert_eq!(
            symmetric_eigen(s.clone()).unwrap().eigenvalues,
            s.symmetric_eigen().eigenvalues
        );
        assert_eq!(eigenvalues(&DMatrix::zeros(0, 0)).unwrap(), vec![]);
        assert_eq!(sigma_max(&DMatrix::zeros(0, 0)).unwrap(), 0.0);
    }
}
