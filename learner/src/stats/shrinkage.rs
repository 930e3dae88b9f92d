//! Covariance regularisation: a class's sample covariance shrunk towards a
//! scaled identity, so that its Gaussian is symmetric positive definite and
//! finite whatever rows it saw (NOTES §1.4: the dimension reaches 90, a
//! minibatch has 128 rows, a rating class may hold one segment of constant
//! vectors).
//!
//! The rule, for n rows of dimension k with sample covariance `S = M2/(n−1)`:
//!
//! ```text
//! τ     = tr(S)/k                                   (n ≥ 2)
//! α_eff = max(α, 1 − (n−1)/k)   if n − 1 < k        (rank-deficient S)
//!       = α                     otherwise
//! Σ'    = (1 − α_eff)·S + (α_eff·τ + ε)·I
//! Σ'    = (σ₀² + ε)·I                               (n < 2: the prior)
//! ```
//!
//! `1 − (n−1)/k` is the share of directions in which `S` (rank ≤ n−1) has no
//! variance at all, so a class with few rows leans on the isotropic target
//! that much at least; the rule is continuous at `n − 1 = k`. The eigenvalues
//! of `Σ'` are at least `α_eff·τ + ε`, and its condition number at most
//! `k/α_eff` plus the jitter's share, so Cholesky always succeeds in f64 for
//! `α ≥ MIN_SHRINKAGE`. Rows that are all equal give `S = 0` and `Σ' = εI`.
//!
//! For: the f64 class statistics; the policy side should use the same formula.
//! Not for: estimating an optimal coefficient (Ledoit–Wolf's needs the rows,
//! not just their moments): α is fixed by the config.

use super::{moments::Moments, StatsError};
use mlrl_shared::{input_error, InputError};
use serde::{Deserialize, Serialize};

/// Default α: mild shrinkage. The KL term compares whole distributions, and
/// `Σq⁻¹` would otherwise amplify the directions in which a class barely varies.
pub const DEFAULT_SHRINKAGE: f64 = 0.1;
/// Default ε: observations are normalised to unit scale, actions lie in [-1, 1].
pub const DEFAULT_JITTER: f64 = 1e-6;
/// Default σ₀²: the variance of a normalised observation.
pub const DEFAULT_PRIOR_VARIANCE: f64 = 1.0;
/// The smallest α accepted: it bounds the condition number by about `k/α`.
pub const MIN_SHRINKAGE: f64 = 1e-4;

/// The coefficients of the rule in the module docs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Regularisation {
    /// α ∈ [1e-4, 1]: the weight of the scaled identity `τ·I`.
    pub shrinkage: f64,
    /// ε > 0: added to the diagonal always (keeps all-equal rows definite).
    pub jitter: f64,
    /// σ₀² > 0: the prior variance of a class with fewer than two rows.
    pub prior_variance: f64,
}

impl Default for Regularisation {
    fn default() -> Self {
        Regularisation {
            shrinkage: DEFAULT_SHRINKAGE,
            jitter: DEFAULT_JITTER,
            prior_variance: DEFAULT_PRIOR_VARIANCE,
        }
    }
}

impl Regularisation {
    /// Checks the ranges; the message names the field, value and range.
    pub fn validate(&self) -> Result<(), InputError> {
        let Regularisation {
            shrinkage,
            jitter,
            prior_variance,
        } = *self;
        if !(MIN_SHRINKAGE..=1.0).contains(&shrinkage) {
            return Err(input_error!(
                "shrinkage = {shrinkage}: expected a number in [{MIN_SHRINKAGE}, 1]"
            ));
        }
        if !(jitter > 0.0 && jitter.is_finite()) {
            return Err(input_error!(
                "jitter = {jitter}: expected a finite number > 0"
            ));
        }
        if !(prior_variance > 0.0 && prior_variance.is_finite()) {
            return Err(input_error!(
                "prior_variance = {prior_variance}: expected a finite number > 0"
            ));
        }
        Ok(())
    }

    /// `α_eff` for `count` rows of dimension `k` (1 below two rows).
    pub fn effective_shrinkage(&self, count: u64, k: usize) -> f64 {
        if count < 2 {
            1.0
        } else if count - 1 < k as u64 {
            self.shrinkage.max(1.0 - (count - 1) as f64 / k as f64)
        } else {
            self.shrinkage
        }
    }
}

/// `Σ'` of the module docs for the rows behind `m` (k×k row-major, exactly
/// symmetric). `reg` must pass [`Regularisation::validate`].
///
/// Fails with `NonFinite` only when the statistics overflowed f64 (rows of
/// magnitude beyond about 1e150); `Moments` itself never holds NaN.
pub fn regularised_covariance(m: &Moments, reg: &Regularisation) -> Result<Vec<f64>, StatsError> {
    debug_assert!(reg.validate().is_ok(), "invalid regularisation {reg:?}");
    let k = m.dim();
    let alpha = reg.effective_shrinkage(m.count(), k);
    let (mut out, tau) = if m.count() < 2 {
        (vec![0.0; k * k], reg.prior_variance)
    } else {
        let s = m.covariance(1)?;
        let tau = (0..k).map(|i| s[i * k + i]).sum::<f64>() / k as f64;
        (s.into_iter().map(|v| (1.0 - alpha) * v).collect(), tau)
    };
    let diag = alpha * tau + reg.jitter;
    for i in 0..k {
        out[i * k + i] += diag;
    }
    super::check_finite("regularised covariance", &out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::{linalg::Cholesky, testdata};

    fn reg(shrinkage: f64) -> Regularisation {
        Regularisation {
            shrinkage,
            ..Regularisation::default()
        }
    }

    /// Symmetric, finite and factorable.
    fn assert_spd(cov: &[f64], k: usize) {
        for i in 0..k {
            for j in 0..k {
                assert_eq!(cov[i * k + j], cov[j * k + i], "({i},{j})");
            }
        }
        assert!(cov.iter().all(|v| v.is_finite()));
        Cholesky::new(cov, k).expect("regularised covariance must be positive definite");
    }

    #[test]
    fn a_hand_example_with_enough_rows() {
        // S = [[4, 2], [2, 4]] from three rows; τ = 4; α = 0.1.
        let m = Moments::from_rows(&[1.0, 2.0, 3.0, 6.0, 5.0, 4.0], 2).unwrap();
        let cov = regularised_covariance(&m, &reg(0.1)).unwrap();
        let d = 0.9 * 4.0 + 0.1 * 4.0 + 1e-6;
        assert_eq!(cov, vec![d, 0.9 * 2.0, 0.9 * 2.0, d]);
    }

    #[test]
    fn fewer_rows_than_dimensions_shrink_harder() {
        let r = reg(0.1);
        assert_eq!(r.effective_shrinkage(0, 10), 1.0);
        assert_eq!(r.effective_shrinkage(1, 10), 1.0);
        assert!((r.effective_shrinkage(3, 10) - 0.8).abs() < 1e-15);
        assert!((r.effective_shrinkage(10, 10) - 0.1).abs() < 1e-15);
        assert_eq!(r.effective_shrinkage(11, 10), 0.1);
        assert_eq!(r.effective_shrinkage(1000, 10), 0.1);
        assert_eq!(reg(0.5).effective_shrinkage(10, 10), 0.5);
        // Three rows of dimension 10: Σ' = 0.2·S + (0.8·τ + ε)·I.
        let k = 10;
        let mut g = testdata::gen(1);
        let m = Moments::from_rows(&testdata::rows(&mut g, 3, k, 0.5), k).unwrap();
        let s = m.covariance(1).unwrap();
        let tau = (0..k).map(|i| s[i * k + i]).sum::<f64>() / k as f64;
        let cov = regularised_covariance(&m, &r).unwrap();
        for i in 0..k {
            for j in 0..k {
                let want = 0.2 * s[i * k + j] + if i == j { 0.8 * tau + 1e-6 } else { 0.0 };
                assert!((cov[i * k + j] - want).abs() <= 1e-14 * tau, "({i},{j})");
            }
        }
        assert_spd(&cov, k);
    }

    #[test]
    fn under_two_rows_the_prior_is_used() {
        let r = Regularisation {
            prior_variance: 2.5,
            ..Regularisation::default()
        };
        let one = Moments::from_rows(&[3.0, -1.0, 7.0], 3).unwrap();
        for m in [Moments::new(3), one] {
            let cov = regularised_covariance(&m, &r).unwrap();
            let d = 2.5 + 1e-6;
            assert_eq!(cov, vec![d, 0.0, 0.0, 0.0, d, 0.0, 0.0, 0.0, d]);
        }
    }

    #[test]
    fn degenerate_and_extreme_data_stay_positive_definite() {
        let k = 6;
        let mut g = testdata::gen(9);
        let base = testdata::rows(&mut g, 200, k, 0.4);
        let scaled = |s: f64| base.iter().map(|v| v * s).collect::<Vec<f64>>();
        // All rows equal: S = 0, Σ' = εI exactly.
        let equal: Vec<f64> = (0..50)
            .flat_map(|_| [1.0, -2.0, 3.0, 0.5, 1e6, 0.0])
            .collect();
        let m = Moments::from_rows(&equal, k).unwrap();
        let cov = regularised_covariance(&m, &reg(0.1)).unwrap();
        for i in 0..k {
            for j in 0..k {
                assert_eq!(cov[i * k + j], if i == j { 1e-6 } else { 0.0 });
            }
        }
        // Rank one (every column a multiple of one variable), at large and
        // small scales, with the smallest shrinkage allowed.
        let z: Vec<f64> = (0..300).map(|_| testdata::normal(&mut g)).collect();
        let rank_one: Vec<f64> = z
            .iter()
            .flat_map(|&x| (0..k).map(move |j| x * (j + 1) as f64))
            .collect();
        let cases = [
            ("plain", scaled(1.0)),
            ("huge", scaled(1e100)),
            ("tiny", scaled(1e-100)),
            ("rank one", rank_one.clone()),
            (
                "rank one huge",
                rank_one.iter().map(|v| v * 1e120).collect(),
            ),
            ("two rows", scaled(1.0)[..2 * k].to_vec()),
            (
                "constant column",
                base.chunks(k)
                    .flat_map(|r| [r[0], r[1], 4.0, r[3], r[4], r[5]])
                    .collect(),
            ),
        ];
        for (name, rows) in &cases {
            let m = Moments::from_rows(rows, k).unwrap();
            for alpha in [MIN_SHRINKAGE, 0.1, 1.0] {
                let cov = regularised_covariance(&m, &reg(alpha)).unwrap();
                assert_spd(&cov, k);
                assert!(cov[0] > 0.0, "{name}");
            }
        }
    }

    #[test]
    fn dimension_90_from_128_rows() {
        let k = 90;
        let mut g = testdata::gen(5);
        let m = Moments::from_rows(&testdata::rows(&mut g, 128, k, 0.9), k).unwrap();
        assert_spd(
            &regularised_covariance(&m, &Regularisation::default()).unwrap(),
            k,
        );
        assert_spd(&regularised_covariance(&m, &reg(MIN_SHRINKAGE)).unwrap(), k);
    }

    #[test]
    fn overflowing_statistics_are_an_error() {
        let m = Moments::from_rows(&[1e200, -1e200], 1).unwrap();
        let err = regularised_covariance(&m, &Regularisation::default()).unwrap_err();
        assert!(matches!(err, StatsError::NonFinite { .. }), "{err:?}");
    }

    #[test]
    fn validation_names_the_field() {
        assert!(Regularisation::default().validate().is_ok());
        let bad = [
            (reg(0.0), "shrinkage"),
            (reg(1.5), "shrinkage"),
            (reg(f64::NAN), "shrinkage"),
            (
                Regularisation {
                    jitter: 0.0,
                    ..Default::default()
                },
                "jitter",
            ),
            (
                Regularisation {
                    jitter: f64::INFINITY,
                    ..Default::default()
                },
                "jitter",
            ),
            (
                Regularisation {
                    prior_variance: -1.0,
                    ..Default::default()
                },
                "prior_variance",
            ),
        ];
        for (r, field) in bad {
            let msg = r.validate().unwrap_err().0;
            assert!(msg.starts_with(field), "{msg}");
        }
        let r: Regularisation = serde_json::from_str(r#"{"shrinkage": 0.3}"#).unwrap();
        assert_eq!(r, reg(0.3));
        assert!(serde_json::from_str::<Regularisation>(r#"{"shrinkge": 0.3}"#).is_err());
    }
}
