//! Dense symmetric positive-definite linear algebra in f64 on faer: the
//! Cholesky factor of a k×k matrix and what the Gaussian KL needs from it
//! (log-determinant, triangular solves, `A⁻¹B`, `tr(A⁻¹B)`, `dᵀA⁻¹d`).
//!
//! For: k up to a few hundred (the state-action dimension reaches 90), run
//! sequentially (`Par::Seq`: the learner's threads belong to libtorch). Not
//! for: large or sparse systems, or anything that needs gradients.
//!
//! Matrices are k×k row-major `&[f64]`; the factor `L` is lower triangular
//! with `A = LLᵀ`, kept row-major and viewed by faer without copying.

use super::{check_finite, check_len, StatsError};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::{cholesky_in_place, cholesky_in_place_scratch};
use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Mat, MatMut, MatRef, Par};

/// The Cholesky factor `L` (lower triangular, row-major, zeros above the
/// diagonal) of a symmetric positive-definite matrix `A = LLᵀ`.
#[derive(Clone, Debug, PartialEq)]
pub struct Cholesky {
    k: usize,
    l: Vec<f64>,
}

impl Cholesky {
    /// Factors `a` (k×k row-major; only its lower triangle is read).
    ///
    /// Fails with `NotPositiveDefinite` when a pivot `a_jj − Σ_p l_jp²` is not
    /// above `k · f64::EPSILON · max_i a_ii` (the matrix is not positive
    /// definite, or so near singular that its factor would be noise), with
    /// `NonFinite` on a NaN or infinity, and `Dimension` if `a.len() != k²`.
    pub fn new(a: &[f64], k: usize) -> Result<Self, StatsError> {
        check_len("matrix", k * k, a.len())?;
        check_finite("matrix", a)?;
        let max_diag = (0..k).map(|i| a[i * k + i]).fold(0.0f64, f64::max);
        let tol = k as f64 * f64::EPSILON * max_diag;
        let mut m = Mat::<f64>::from_fn(k, k, |i, j| if i >= j { a[i * k + j] } else { 0.0 });
        let mut mem = MemBuffer::new(cholesky_in_place_scratch::<f64>(
            k,
            Par::Seq,
            Default::default(),
        ));
        let factored = cholesky_in_place(
            m.as_mut(),
            Default::default(),
            Par::Seq,
            MemStack::new(&mut mem),
            Default::default(),
        );
        if let Err(faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index }) =
            factored
        {
            return Err(StatsError::NotPositiveDefinite {
                pivot: index,
                value: pivot_value(a, k, index),
            });
        }
        // faer only rejects pivots ≤ 0; the tolerance above also rejects the
        // ones that are rounding noise. The pivot of column j is L_jj².
        for j in 0..k {
            let pivot = m[(j, j)] * m[(j, j)];
            if !pivot.is_finite() || pivot <= tol {
                return Err(StatsError::NotPositiveDefinite {
                    pivot: j,
                    value: pivot,
                });
            }
        }
        let mut l = vec![0.0; k * k];
        for i in 0..k {
            for j in 0..=i {
                l[i * k + j] = m[(i, j)];
            }
        }
        Ok(Cholesky { k, l })
    }

    /// The dimension k.
    pub fn dim(&self) -> usize {
        self.k
    }

    /// The factor `L`, k×k row-major.
    pub fn factor(&self) -> &[f64] {
        &self.l
    }

    /// `L` as a faer view.
    fn view(&self) -> MatRef<'_, f64> {
        MatRef::from_row_major_slice(&self.l, self.k, self.k)
    }

    /// `ln det A = 2 Σ ln L_jj`.
    pub fn log_det(&self) -> f64 {
        2.0 * (0..self.k)
            .map(|j| self.l[j * self.k + j].ln())
            .sum::<f64>()
    }

    /// Solves `L y = b` in place (forward substitution); `b` has length k.
    pub fn solve_lower_in_place(&self, b: &mut [f64]) {
        assert_eq!(b.len(), self.k, "solve_lower_in_place: length");
        let rhs = MatMut::from_column_major_slice_mut(b, self.k, 1);
        solve_lower_triangular_in_place(self.view(), rhs, Par::Seq);
    }

    /// Solves `Lᵀ x = y` in place (back substitution); `y` has length k.
    pub fn solve_upper_in_place(&self, y: &mut [f64]) {
        assert_eq!(y.len(), self.k, "solve_upper_in_place: length");
        let rhs = MatMut::from_column_major_slice_mut(y, self.k, 1);
        solve_upper_triangular_in_place(self.view().transpose(), rhs, Par::Seq);
    }

    /// `A⁻¹ b` for a vector `b` of length k.
    pub fn solve(&self, b: &[f64]) -> Vec<f64> {
        let mut x = b.to_vec();
        self.solve_lower_in_place(&mut x);
        self.solve_upper_in_place(&mut x);
        x
    }

    /// `A⁻¹ B` for `B` k×m row-major; the result is k×m row-major.
    pub fn solve_mat(&self, b: &[f64], m: usize) -> Vec<f64> {
        let k = self.k;
        assert_eq!(b.len(), k * m, "solve_mat: B must be k×m");
        let mut out = b.to_vec();
        let mut x = MatMut::from_row_major_slice_mut(&mut out, k, m);
        solve_lower_triangular_in_place(self.view(), x.as_mut(), Par::Seq);
        solve_upper_triangular_in_place(self.view().transpose(), x, Par::Seq);
        out
    }

    /// `tr(A⁻¹ B)` for `B` k×k row-major, through [`Cholesky::solve_mat`].
    pub fn trace_inv_times(&self, b: &[f64]) -> f64 {
        let x = self.solve_mat(b, self.k);
        (0..self.k).map(|i| x[i * self.k + i]).sum()
    }

    /// `tr(A⁻¹ B)` where `B = MMᵀ` is given by its factor: `‖L⁻¹ M‖²_F`.
    /// Never negative.
    pub fn trace_inv_times_factored(&self, b: &Cholesky) -> f64 {
        let k = self.k;
        assert_eq!(b.k, k, "trace_inv_times_factored: dimensions differ");
        let mut x = b.l.clone();
        solve_lower_triangular_in_place(
            self.view(),
            MatMut::from_row_major_slice_mut(&mut x, k, k),
            Par::Seq,
        );
        dot(&x, &x)
    }

    /// `dᵀ A⁻¹ d = ‖L⁻¹ d‖²` for `d` of length k.
    pub fn mahalanobis_sq(&self, d: &[f64]) -> f64 {
        let mut y = d.to_vec();
        self.solve_lower_in_place(&mut y);
        dot(&y, &y)
    }
}

/// The Cholesky pivot `a_jj − ‖L₁₁⁻¹ a_{0..j, j}‖²` of column `j`, given that
/// the leading j×j block factors (faer stopped at `j`): for the error message.
fn pivot_value(a: &[f64], k: usize, j: usize) -> f64 {
    let lead: Vec<f64> = (0..j * j).map(|p| a[(p / j) * k + p % j]).collect();
    match Cholesky::new(&lead, j) {
        Ok(c) => {
            let col: Vec<f64> = (0..j).map(|p| a[j * k + p]).collect();
            a[j * k + j] - c.mahalanobis_sq(&col)
        }
        Err(_) => f64::NAN,
    }
}

/// `Σ a_i b_i` over equal-length slices.
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `A B` for `A` k×m and `B` m×n, row-major; the result is k×n.
pub fn mat_mul(a: &[f64], b: &[f64], k: usize, m: usize, n: usize) -> Vec<f64> {
    assert!(a.len() == k * m && b.len() == m * n, "mat_mul: shapes");
    let (a, b) = (
        MatRef::from_row_major_slice(a, k, m),
        MatRef::from_row_major_slice(b, m, n),
    );
    let c = a * b;
    let mut out = vec![0.0; k * n];
    for i in 0..k {
        for j in 0..n {
            out[i * n + j] = c[(i, j)];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::testdata;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    /// A random SPD matrix `G Gᵀ + I` of dimension k.
    fn random_spd(k: usize, seed: u64) -> Vec<f64> {
        let mut r = testdata::gen(seed);
        let g: Vec<f64> = (0..k * k).map(|_| testdata::normal(&mut r)).collect();
        let gt: Vec<f64> = (0..k * k).map(|i| g[(i % k) * k + i / k]).collect();
        let mut a = mat_mul(&g, &gt, k, k, k);
        for i in 0..k {
            a[i * k + i] += 1.0;
        }
        a
    }

    #[test]
    fn factor_of_a_hand_example() {
        // [[4, 2], [2, 3]] = L Lᵀ with L = [[2, 0], [1, √2]]; det = 8.
        let c = Cholesky::new(&[4.0, 2.0, 2.0, 3.0], 2).unwrap();
        let l = c.factor();
        assert_eq!(&l[..3], &[2.0, 0.0, 1.0]);
        assert!(close(l[3], 2f64.sqrt(), 1e-15));
        assert!(close(c.log_det(), 8f64.ln(), 1e-15));
        // A⁻¹ = [[3, -2], [-2, 4]] / 8.
        let x = c.solve(&[1.0, 0.0]);
        assert!(close(x[0], 3.0 / 8.0, 1e-15) && close(x[1], -2.0 / 8.0, 1e-15));
        assert!(close(c.mahalanobis_sq(&[1.0, 1.0]), 3.0 / 8.0, 1e-15));
    }

    #[test]
    fn factor_reproduces_the_matrix_and_solves_invert_it() {
        let k = 12;
        let a = random_spd(k, 3);
        let c = Cholesky::new(&a, k).unwrap();
        let l = c.factor();
        let lt: Vec<f64> = (0..k * k).map(|i| l[(i % k) * k + i / k]).collect();
        let llt = mat_mul(l, &lt, k, k, k);
        for (x, y) in llt.iter().zip(&a) {
            assert!(close(*x, *y, 1e-13), "{x} vs {y}");
        }
        // A⁻¹ A = I, and tr(A⁻¹ A) = k by both trace routes.
        let id = c.solve_mat(&a, k);
        for i in 0..k {
            for j in 0..k {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!(
                    (id[i * k + j] - want).abs() < 1e-12,
                    "({i},{j}) {}",
                    id[i * k + j]
                );
            }
        }
        assert!(close(c.trace_inv_times(&a), k as f64, 1e-12));
        assert!(close(c.trace_inv_times_factored(&c), k as f64, 1e-12));
    }

    #[test]
    fn the_two_trace_routes_agree_on_different_matrices() {
        let k = 9;
        let (a, b) = (random_spd(k, 1), random_spd(k, 2));
        let (ca, cb) = (Cholesky::new(&a, k).unwrap(), Cholesky::new(&b, k).unwrap());
        let direct = ca.trace_inv_times(&b);
        assert!(close(ca.trace_inv_times_factored(&cb), direct, 1e-12));
        // And the non-symmetric product A⁻¹B really is what solve_mat returns.
        let x = ca.solve_mat(&b, k);
        let ax = mat_mul(&a, &x, k, k, k);
        for (p, q) in ax.iter().zip(&b) {
            assert!(close(*p, *q, 1e-11), "{p} vs {q}");
        }
    }

    #[test]
    fn triangular_solves_invert_l_and_lt() {
        let k = 7;
        let c = Cholesky::new(&random_spd(k, 5), k).unwrap();
        let b: Vec<f64> = (0..k).map(|i| i as f64 - 3.0).collect();
        let mut y = b.clone();
        c.solve_lower_in_place(&mut y);
        let ly = mat_mul(c.factor(), &y, k, k, 1);
        let mut x = b.clone();
        c.solve_upper_in_place(&mut x);
        let lt: Vec<f64> = (0..k * k)
            .map(|i| c.factor()[(i % k) * k + i / k])
            .collect();
        let ltx = mat_mul(&lt, &x, k, k, 1);
        for i in 0..k {
            assert!(close(ly[i], b[i], 1e-13) && close(ltx[i], b[i], 1e-13));
        }
    }

    #[test]
    fn not_positive_definite_is_an_error_not_a_panic() {
        // Singular (rank 1), indefinite, zero, and negative diagonal.
        let singular = Cholesky::new(&[1.0, 1.0, 1.0, 1.0], 2);
        assert!(matches!(
            singular,
            Err(StatsError::NotPositiveDefinite { pivot: 1, .. })
        ));
        let indefinite = Cholesky::new(&[1.0, 2.0, 2.0, 1.0], 2);
        assert!(matches!(
            indefinite,
            Err(StatsError::NotPositiveDefinite { pivot: 1, .. })
        ));
        let zero = Cholesky::new(&[0.0; 9], 3);
        assert!(matches!(
            zero,
            Err(StatsError::NotPositiveDefinite { pivot: 0, .. })
        ));
        let negative = Cholesky::new(&[-1.0], 1);
        assert!(matches!(
            negative,
            Err(StatsError::NotPositiveDefinite { pivot: 0, .. })
        ));
        let nan = Cholesky::new(&[1.0, f64::NAN, f64::NAN, 1.0], 2);
        assert_eq!(
            nan,
            Err(StatsError::NonFinite {
                what: "matrix",
                index: 1
            })
        );
        let short = Cholesky::new(&[1.0; 3], 2);
        assert!(matches!(
            short,
            Err(StatsError::Dimension {
                expected: 4,
                got: 3,
                ..
            })
        ));
        let msg = singular.unwrap_err().to_string();
        assert!(msg.contains("not positive definite"), "{msg}");
    }

    #[test]
    fn near_singular_within_rounding_is_rejected() {
        // Positive definite in exact arithmetic (determinant 2⁻⁵²), but with a
        // condition number of ~1e16 its factor would be noise: rejected.
        let a = [1.0, 1.0, 1.0, 1.0 + f64::EPSILON];
        assert!(matches!(
            Cholesky::new(&a, 2),
            Err(StatsError::NotPositiveDefinite { pivot: 1, .. })
        ));
        // A thousand times further from singular is accepted.
        assert!(Cholesky::new(&[1.0, 1.0, 1.0, 1.0 + 1e3 * f64::EPSILON], 2).is_ok());
    }
}
