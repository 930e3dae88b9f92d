//! Multivariate Gaussians with a cached Cholesky factor, and their closed-form
//! KL divergence in f64 — the corrected form of the paper's Definition 3.1
//! (`docs/paper.md` §1.1):
//!
//! ```text
//! KL(P‖Q) = ½ [ tr(Σq⁻¹Σp) + (μq−μp)ᵀ Σq⁻¹ (μq−μp) − k + ln(det Σq / det Σp) ]
//! ```
//!
//! computed from `Σp = LpLpᵀ`, `Σq = LqLqᵀ` as
//! `½ [ ‖Lq⁻¹Lp‖²_F + ‖Lq⁻¹(μq−μp)‖² − k + 2 Σⱼ ln(Lq,jj / Lp,jj) ]`.
//!
//! For: the class Gaussians `Dᵢ` built from [`Moments`] in the policy's
//! standardised space with a ridge on the diagonal ([`Gaussian::from_moments`],
//! what `kl::classes` uses), so every KL between them is finite. Not for:
//! the policy-side KL that carries gradients, nor its bound (`kl/`).

use super::{check_finite, check_len, linalg::Cholesky, moments::Moments, StatsError};

/// ln √(2π).
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// `N(mean, cov)` of dimension k: `mean` length k, `cov` k×k row-major,
/// symmetric positive definite (checked), with its Cholesky factor.
#[derive(Clone, Debug, PartialEq)]
pub struct Gaussian {
    mean: Vec<f64>,
    cov: Vec<f64>,
    chol: Cholesky,
}

impl Gaussian {
    /// Checks and factors `cov`. Entries `(i, j)` and `(j, i)` may differ by
    /// rounding (`1e-12·√(|Σii Σjj|)`); the stored matrix is their average.
    pub fn new(mean: Vec<f64>, mut cov: Vec<f64>) -> Result<Self, StatsError> {
        let k = mean.len();
        check_len("covariance", k * k, cov.len())?;
        check_finite("mean", &mean)?;
        check_finite("covariance", &cov)?;
        for i in 0..k {
            for j in 0..i {
                let (a, b) = (cov[i * k + j], cov[j * k + i]);
                let scale = (cov[i * k + i] * cov[j * k + j]).abs().sqrt();
                if (a - b).abs() > 1e-12 * scale {
                    return Err(StatsError::NotSymmetric { row: i, col: j });
                }
                let avg = 0.5 * (a + b);
                cov[i * k + j] = avg;
                cov[j * k + i] = avg;
            }
        }
        let chol = Cholesky::new(&cov, k)?;
        Ok(Gaussian { mean, cov, chol })
    }

    /// The class Gaussian of the rows behind `m` after `x ↦ (x − shift)/scale`
    /// (per coordinate): their mean, and the sample covariance `M2/(n − 1)`
    /// with `ridge·I` added, positive definite however degenerate the rows
    /// (`ridge > 0`); `None` with fewer than k + 1 rows, where a sample
    /// covariance says too little.
    pub fn from_moments(
        m: &Moments,
        shift: &[f64],
        scale: &[f64],
        ridge: f64,
    ) -> Result<Option<Self>, StatsError> {
        let k = m.dim();
        check_len("shift", k, shift.len())?;
        check_len("scale", k, scale.len())?;
        if m.count() < k as u64 + 1 {
            return Ok(None);
        }
        let mean: Vec<f64> = (0..k)
            .map(|i| (m.mean()[i] - shift[i]) / scale[i])
            .collect();
        let denom = (m.count() - 1) as f64;
        let m2 = m.m2();
        let mut cov = vec![0.0; k * k];
        for i in 0..k {
            for j in 0..k {
                cov[i * k + j] = m2[i * k + j] / (scale[i] * scale[j]) / denom;
            }
            cov[i * k + i] += ridge;
        }
        Ok(Some(Gaussian::new(mean, cov)?))
    }

    /// The dimension k.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The mean, length k.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// The covariance, k×k row-major.
    pub fn cov(&self) -> &[f64] {
        &self.cov
    }

    /// The covariance's Cholesky factor.
    pub fn cholesky(&self) -> &Cholesky {
        &self.chol
    }

    /// `ln det Σ`.
    pub fn log_det(&self) -> f64 {
        self.chol.log_det()
    }

    /// `ln p(x) = −½ [k ln 2π + ln det Σ + (x−μ)ᵀΣ⁻¹(x−μ)]` for `x` of length k.
    pub fn log_density(&self, x: &[f64]) -> f64 {
        assert_eq!(x.len(), self.dim(), "log_density: length");
        let d: Vec<f64> = x.iter().zip(&self.mean).map(|(x, m)| x - m).collect();
        -(self.dim() as f64) * HALF_LN_2PI - 0.5 * (self.log_det() + self.chol.mahalanobis_sq(&d))
    }

    /// `μ + L z`: a draw from this Gaussian given k standard normals `z`.
    pub fn transform(&self, z: &[f64]) -> Vec<f64> {
        let k = self.dim();
        assert_eq!(z.len(), k, "transform: length");
        let l = self.chol.factor();
        (0..k)
            .map(|i| self.mean[i] + (0..=i).map(|j| l[i * k + j] * z[j]).sum::<f64>())
            .collect()
    }
}

/// `KL(p‖q)` in nats, by the formula in the module docs. Rounding below zero
/// (identical or nearly identical arguments) is returned as 0.
pub fn kl(p: &Gaussian, q: &Gaussian) -> Result<f64, StatsError> {
    let k = p.dim();
    check_len("kl: dimension of q", k, q.dim())?;
    let (lp, lq) = (p.chol.factor(), q.chol.factor());
    let trace = q.chol.trace_inv_times_factored(&p.chol);
    let diff: Vec<f64> = q.mean.iter().zip(&p.mean).map(|(a, b)| a - b).collect();
    let maha = q.chol.mahalanobis_sq(&diff);
    let log_det_ratio: f64 = (0..k)
        .map(|j| 2.0 * (lq[j * k + j] / lp[j * k + j]).ln())
        .sum();
    Ok((0.5 * (trace + maha - k as f64 + log_det_ratio)).max(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::testdata;

    fn g(mean: &[f64], cov: &[f64]) -> Gaussian {
        Gaussian::new(mean.to_vec(), cov.to_vec()).unwrap()
    }

    /// The class Gaussian of `rows` as a run builds it (no standardisation,
    /// the default ridge 1e-3).
    fn class(rows: &[f64], k: usize) -> Gaussian {
        let m = Moments::from_rows(rows, k).unwrap();
        Gaussian::from_moments(&m, &vec![0.0; k], &vec![1.0; k], 1e-3)
            .unwrap()
            .expect("k + 1 rows or more")
    }

    #[test]
    fn one_dimension_matches_the_textbook_form_and_is_asymmetric() {
        // KL(N(μ1,σ1²)‖N(μ2,σ2²)) = ln(σ2/σ1) + (σ1² + (μ1−μ2)²)/(2σ2²) − ½.
        let (p, q) = (g(&[1.0], &[4.0]), g(&[-1.0], &[9.0]));
        let pq = 1.5f64.ln() + 8.0 / 18.0 - 0.5;
        let qp = (2.0f64 / 3.0).ln() + 13.0 / 8.0 - 0.5;
        assert!((kl(&p, &q).unwrap() - pq).abs() < 1e-15);
        assert!((kl(&q, &p).unwrap() - qp).abs() < 1e-15);
        assert!(qp - pq > 0.3);
    }

    #[test]
    fn full_covariance_hand_examples_use_sigma_q_inverse() {
        let corr = [2.0, 1.0, 1.0, 2.0];
        let id = [1.0, 0.0, 0.0, 1.0];
        // p = N(0, [[2,1],[1,2]]), q = N((1,0), I): ½(4 + 1 − 2 − ln 3).
        let v = kl(&g(&[0.0, 0.0], &corr), &g(&[1.0, 0.0], &id)).unwrap();
        assert!((v - 0.5 * (3.0 - 3f64.ln())).abs() < 1e-15, "{v}");
        // p = N(0, I), q = N((1,0), [[2,1],[1,2]]): Σq⁻¹ = [[2,−1],[−1,2]]/3,
        // so ½(4/3 + 2/3 − 2 + ln 3) = ½ ln 3.
        let v = kl(&g(&[0.0, 0.0], &id), &g(&[1.0, 0.0], &corr)).unwrap();
        assert!((v - 0.5 * 3f64.ln()).abs() < 1e-15, "{v}");
    }

    #[test]
    fn identical_gaussians_have_zero_divergence() {
        let k = 12;
        let mut r = testdata::gen(3);
        let p = class(&testdata::rows(&mut r, 400, k, 0.8), k);
        assert!(kl(&p, &p).unwrap() < 1e-12);
        let copy = Gaussian::new(p.mean().to_vec(), p.cov().to_vec()).unwrap();
        assert!(kl(&copy, &p).unwrap() < 1e-12);
    }

    #[test]
    fn three_dimensions_against_monte_carlo() {
        let p = g(
            &[0.5, -1.0, 2.0],
            &[2.0, 0.6, -0.3, 0.6, 1.0, 0.2, -0.3, 0.2, 0.5],
        );
        let q = g(
            &[0.0, 0.0, 1.5],
            &[1.5, -0.4, 0.0, -0.4, 2.0, 0.5, 0.0, 0.5, 1.0],
        );
        let exact = kl(&p, &q).unwrap();
        let n = 200_000;
        let mut r = testdata::gen(17);
        let (mut sum, mut sum_sq) = (0.0, 0.0);
        for _ in 0..n {
            let z = [
                testdata::normal(&mut r),
                testdata::normal(&mut r),
                testdata::normal(&mut r),
            ];
            let x = p.transform(&z);
            let d = p.log_density(&x) - q.log_density(&x);
            sum += d;
            sum_sq += d * d;
        }
        let mean = sum / n as f64;
        let se = ((sum_sq / n as f64 - mean * mean) / (n - 1) as f64).sqrt();
        assert!(
            se < 0.01 * exact,
            "the estimate is too loose to test anything: {se}"
        );
        assert!(
            (exact - mean).abs() < 4.0 * se,
            "closed form {exact}, MC {mean} ± {se}"
        );
    }

    #[test]
    fn degenerate_classes_give_finite_divergences() {
        let k = 8;
        let mut r = testdata::gen(6);
        let normal = class(&testdata::rows(&mut r, 500, k, 0.5), k);
        let equal: Vec<f64> = (0..50).flat_map(|_| (0..k).map(|j| j as f64)).collect();
        // Rank one: every row on one line.
        let line: Vec<f64> = (0..50)
            .flat_map(|t| (0..k).map(move |j| 0.3 * j as f64 * t as f64))
            .collect();
        for deg in [class(&equal, k), class(&line, k)] {
            for v in [kl(&deg, &normal).unwrap(), kl(&normal, &deg).unwrap()] {
                assert!(v.is_finite() && v > 0.0, "{v}");
            }
        }
        assert!(kl(&class(&equal, k), &class(&line, k)).unwrap().is_finite());
        // Fewer than k + 1 rows: no Gaussian.
        let few = Moments::from_rows(&equal[..k * k], k).unwrap();
        let (zero, one) = (vec![0.0; k], vec![1.0; k]);
        assert_eq!(Gaussian::from_moments(&few, &zero, &one, 1e-3), Ok(None));
    }

    #[test]
    fn extreme_scales_give_finite_divergences() {
        let k = 5;
        let mut r = testdata::gen(12);
        let (a, b) = (
            testdata::rows(&mut r, 200, k, 0.5),
            testdata::rows(&mut r, 200, k, -0.5),
        );
        for s in [1e100, 1e-100] {
            let sc = |v: &[f64]| v.iter().map(|x| x * s).collect::<Vec<f64>>();
            let v = kl(&class(&sc(&a), k), &class(&sc(&b), k)).unwrap();
            // At 1e-100 both are the ridge's N(0, 1e-3·I): 0 up to rounding.
            assert!(v.is_finite() && v >= -1e-9, "scale {s}: {v}");
        }
    }

    #[test]
    fn dimension_90_from_128_rows_is_finite_and_positive() {
        let k = 90;
        let mut r = testdata::gen(21);
        let p = class(&testdata::rows(&mut r, 128, k, 0.9), k);
        let mut q_rows = testdata::rows(&mut r, 128, k, 0.2);
        q_rows.iter_mut().for_each(|v| *v = 0.7 * *v + 0.3);
        let q = class(&q_rows, k);
        for v in [kl(&p, &q).unwrap(), kl(&q, &p).unwrap()] {
            assert!(v.is_finite() && v > 1.0, "{v}");
        }
        assert!(kl(&p, &p).unwrap() < 1e-10);
    }

    #[test]
    fn nan_rows_are_rejected_before_any_gaussian() {
        let mut m = Moments::new(2);
        assert!(matches!(
            m.push(&[f64::NAN, 0.0]),
            Err(StatsError::NonFinite { .. })
        ));
        assert_eq!(
            Gaussian::from_moments(&m, &[0.0; 2], &[1.0; 2], 1e-3),
            Ok(None)
        );
    }

    #[test]
    fn invalid_gaussians_and_mismatched_dimensions_are_errors() {
        let bad =
            |mean: &[f64], cov: &[f64]| Gaussian::new(mean.to_vec(), cov.to_vec()).unwrap_err();
        assert_eq!(
            bad(&[0.0, 0.0], &[1.0, 0.5, 0.4, 1.0]),
            StatsError::NotSymmetric { row: 1, col: 0 }
        );
        assert!(matches!(
            bad(&[0.0, 0.0], &[1.0, 2.0, 2.0, 1.0]),
            StatsError::NotPositiveDefinite { .. }
        ));
        assert!(matches!(
            bad(&[f64::NAN], &[1.0]),
            StatsError::NonFinite { what: "mean", .. }
        ));
        assert!(matches!(
            bad(&[0.0], &[1.0, 0.0]),
            StatsError::Dimension { .. }
        ));
        // Rounding-level asymmetry is accepted and averaged away.
        let p = g(&[0.0, 0.0], &[1.0, 0.5, 0.5 + 1e-14, 1.0]);
        assert_eq!(p.cov()[1], p.cov()[2]);
        let one = g(&[0.0], &[1.0]);
        assert!(matches!(kl(&p, &one), Err(StatsError::Dimension { .. })));
    }

    #[test]
    fn log_density_and_transform_hand_values() {
        let p = g(&[1.0, 2.0], &[4.0, 2.0, 2.0, 3.0]); // L = [[2, 0], [1, √2]]
        assert_eq!(p.transform(&[1.0, 0.0]), vec![3.0, 3.0]);
        // At the mean: −ln 2π − ½ ln 8.
        let want = -(2.0 * std::f64::consts::PI).ln() - 0.5 * 8f64.ln();
        assert!((p.log_density(&[1.0, 2.0]) - want).abs() < 1e-15);
    }
}
