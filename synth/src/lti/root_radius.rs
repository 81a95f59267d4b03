//! Where a polynomial's roots lie relative to a circle, without computing them.
//!
//! The synthesis checks the sampled loop on every plant of a family at every iterate;
//! most of those loops are far from the stability margin, where only "all closed-loop
//! poles inside radius `r`" matters. The Schur–Cohn recursion (Jury's table) answers
//! that from the characteristic polynomial in `O(n^2)` flops, against the `O(10 n^3)`
//! of the Schur decomposition that locates the poles.

use num_complex::Complex64;

/// True when every root of `p` (coefficients highest power first; leading zeros are
/// dropped, as a product of polynomials can leave them) lies strictly inside the
/// circle `|z| < radius`: the Schur–Cohn recursion on `p(radius z)`. A nonzero
/// constant has no roots (true). False for the zero polynomial, non-finite
/// coefficients or radius, and where the recursion meets a root on the circle, so that
/// "true" is never the answer of a degenerate case.
///
/// Each step maps `q(z) = a_n z^n + ... + a_0` (lowest power first below) to
/// `(a_n q(z) - a_0 q*(z)) / z`, `q*` the reversed polynomial: degree `n - 1`, with
/// the same number of roots inside the unit circle as `q` less one, provided
/// `|a_0| < |a_n|` (Jury 1964; Åström & Wittenmark, *Computer-Controlled Systems*,
/// Sec. 3.3). All roots are inside iff that holds at every step.
pub fn roots_within(p: &[f64], radius: f64) -> bool {
    if !(radius.is_finite() && radius > 0.0) || p.iter().any(|c| !c.is_finite()) {
        return false;
    }
    let Some(first) = p.iter().position(|&c| c != 0.0) else {
        return false;
    };
    let p = &p[first..];
    let n = p.len() - 1;
    // Lowest power first, of p(radius z): coefficient of z^k times radius^k.
    let mut a: Vec<f64> = p
        .iter()
        .rev()
        .enumerate()
        .map(|(k, c)| c * radius.powi(k as i32))
        .collect();
    if a.last().is_none_or(|&lead| lead == 0.0) {
        // radius^n underflowed.
        return false;
    }
    for deg in (1..=n).rev() {
        let (a0, an) = (a[0], a[deg]);
        if a0.abs() >= an.abs() {
            return false;
        }
        let next: Vec<f64> = (0..deg)
            .map(|j| an * a[j + 1] - a0 * a[deg - 1 - j])
            .collect();
        // Rescaled to its largest coefficient: the products square the magnitudes
        // at each step, and a dozen steps would overflow.
        let scale = next.iter().fold(0.0f64, |m, c| m.max(c.abs()));
        if !(scale.is_finite() && scale > 0.0) {
            return false;
        }
        a = next.into_iter().map(|c| c / scale).collect();
    }
    true
}

/// The monic real polynomial with the given roots (highest power first): complex
/// roots must come with their conjugates, and the imaginary parts that rounding leaves
/// are dropped.
pub fn poly_from_roots(roots: &[Complex64]) -> Vec<f64> {
    let mut c = vec![Complex64::new(1.0, 0.0)];
    for r in roots {
        let mut next = vec![Complex64::new(0.0, 0.0); c.len() + 1];
        for (i, v) in c.iter().enumerate() {
            next[i] += v;
            next[i + 1] -= v * r;
        }
        c = next;
    }
    c.into_iter().map(|v| v.re).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    #[test]
    fn agrees_with_the_roots_it_was_built_from() {
        // Random real and complex-pair roots; the verdict must match the largest
        // modulus wherever it is not within 1e-6 of the radius.
        let mut r = SplitMix64::new(7);
        for case in 0..2000 {
            let mut roots = Vec::new();
            for _ in 0..(1 + case % 6) {
                let m = 1.2 * r.next_f64();
                let ang = std::f64::consts::PI * r.next_f64();
                if r.next_f64() < 0.3 {
                    roots.push(Complex64::new(m * ang.cos().signum(), 0.0));
                } else {
                    let z = Complex64::from_polar(m, ang);
                    roots.push(z);
                    roots.push(z.conj());
                }
            }
            let radius = 0.5 + 0.6 * r.next_f64();
            let top = roots.iter().map(|z| z.norm()).fold(0.0, f64::max);
            if (top - radius).abs() < 1e-6 {
                continue;
            }
            let p: Vec<f64> = poly_from_roots(&roots).iter().map(|c| 3.0 * c).collect();
            assert_eq!(
                roots_within(&p, radius),
                top < radius,
                "case {case}: roots {roots:?}, radius {radius}"
            );
        }
    }

    #[test]
    fn clustered_roots_near_one_are_told_apart_at_a_small_margin() {
        // The sampled loop's shape at 1 kHz: slow poles crowd z = 1.
        let roots: Vec<Complex64> = [0.9999, 0.9995, 0.998, 0.99, 0.6, 0.3, 0.0, 0.0]
            .iter()
            .map(|&x| Complex64::new(x, 0.0))
            .collect();
        let p = poly_from_roots(&roots);
        assert!(roots_within(&p, 0.99995));
        assert!(!roots_within(&p, 0.99985));
    }

    #[test]
    fn degenerate_input_is_never_called_inside() {
        assert!(roots_within(&[2.0], 0.5));
        // Leading zeros are not roots: 0 z^2 + z - 0.5 has its one root at 0.5.
        assert!(roots_within(&[0.0, 1.0, -0.5], 0.6));
        assert!(!roots_within(&[0.0, 1.0, -0.5], 0.4));
        assert!(!roots_within(&[0.0, 0.0], 1.0));
        assert!(!roots_within(&[1.0, f64::NAN], 1.0));
        assert!(!roots_within(&[1.0, 0.5], f64::INFINITY));
        // A root on the circle itself.
        assert!(!roots_within(&[1.0, -1.0], 1.0));
    }
}
