//! Summary statistics and Welch's t-test for `mlrl report`, in f64.
//!
//! For: the mean and standard error of one cell's per-seed final returns
//! ([`Summary`], from [`mean_se`], the formula of every `eval.csv` row);
//! Welch's unequal-variance t-test between two cells (from the samples or
//! from printed mean ± SE, as in the paper's Table 2); Student's t
//! distribution from `statrs`.
//! Not for: anything that needs other distributions, or streaming moments
//! (`mlrl_learner::stats` has those).
//!
//! Degenerate inputs give `None`, never NaN and never a panic: fewer than two
//! values have no standard error, a t-test needs two values per group. The one degenerate case that still has an
//! answer — both groups with zero variance — is documented at [`welch`].

use mlrl_shared::run_dir::mean_se;
use statrs::distribution::{ContinuousCDF, StudentsT};

/// What a t-test needs to know of one group: size, mean and standard error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Summary {
    pub count: usize,
    pub mean: f64,
    pub se: f64,
}

impl Summary {
    /// The summary of a sample ([`mean_se`]); `None` below two values.
    pub fn of(xs: &[f64]) -> Option<Summary> {
        if xs.len() < 2 {
            return None;
        }
        let (mean, se) = mean_se(xs);
        Some(Summary {
            count: xs.len(),
            mean,
            se,
        })
    }
}

/// Welch's t-test between groups `a` and `b`: `t = (mean_a − mean_b) / √(se_a² + se_b²)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Welch {
    pub t: f64,
    /// Welch–Satterthwaite degrees of freedom.
    pub df: f64,
    /// Two-sided p-value from Student's t distribution with `df` degrees of freedom.
    pub p: f64,
}

impl Welch {
    /// One-sided p-value of "mean_a > mean_b", `P(T ≥ t)`: half the
    /// two-sided p for t > 0, one less that half otherwise (`t = +∞` gives
    /// 0, `t = −∞` 1, `t = 0` ½).
    pub fn p_greater(&self) -> f64 {
        if self.t > 0.0 {
            self.p / 2.0
        } else {
            1.0 - self.p / 2.0
        }
    }
}

/// Welch's test from two summaries (each `se` is `sd/√count`, so `se²` is
/// `s²/n`). `None` if a group has fewer than two values, or a mean or
/// standard error is not finite, or a standard error is negative.
///
/// Both standard errors zero (no variance in either group): `df` is
/// `count_a + count_b − 2` (the pooled test's), and `t = 0, p = 1` for equal
/// means, `t = ±∞, p = 0` otherwise — the limits as the variances shrink.
pub fn welch(a: &Summary, b: &Summary) -> Option<Welch> {
    let ok = |s: &Summary| s.count >= 2 && s.mean.is_finite() && s.se.is_finite() && s.se >= 0.0;
    if !ok(a) || !ok(b) {
        return None;
    }
    let (va, vb) = (a.se * a.se, b.se * b.se);
    let diff = a.mean - b.mean;
    if va + vb == 0.0 {
        let df = (a.count + b.count - 2) as f64;
        return Some(if diff == 0.0 {
            Welch { t: 0.0, df, p: 1.0 }
        } else {
            Welch {
                t: diff.signum() * f64::INFINITY,
                df,
                p: 0.0,
            }
        });
    }
    let t = diff / (va + vb).sqrt();
    let df = (va + vb).powi(2) / (va * va / (a.count - 1) as f64 + vb * vb / (b.count - 1) as f64);
    Some(Welch {
        t,
        df,
        p: t_two_sided_p(t, df)?,
    })
}

/// Welch's test on two samples; `None` if either has fewer than two values
/// (see [`welch`] for zero variances).
#[cfg_attr(not(test), allow(dead_code))] // the tests use it; kept as API
pub fn welch_samples(a: &[f64], b: &[f64]) -> Option<Welch> {
    welch(&Summary::of(a)?, &Summary::of(b)?)
}

/// Two-sided p-value `P(|T| ≥ |t|)` of Student's t with `df` degrees of
/// freedom, `2 F(−|t|)` (statrs' [`StudentsT`]; the lower tail keeps the
/// digits of tiny p). `t = ±∞` gives 0. `None` for NaN `t` or `df` not
/// finite and positive.
pub fn t_two_sided_p(t: f64, df: f64) -> Option<f64> {
    if t.is_nan() || !(df.is_finite() && df > 0.0) {
        return None;
    }
    if t.is_infinite() {
        return Some(0.0);
    }
    let dist = StudentsT::new(0.0, 1.0, df).ok()?;
    Some((2.0 * dist.cdf(-t.abs())).clamp(0.0, 1.0))
}

/// Student's t CDF `P(T ≤ t)`; `None` as for [`t_two_sided_p`].
#[cfg_attr(not(test), allow(dead_code))] // the tests use it; kept as API
pub fn t_cdf(t: f64, df: f64) -> Option<f64> {
    let tail = t_two_sided_p(t, df)? / 2.0;
    Some(if t > 0.0 { 1.0 - tail } else { tail })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(got: f64, want: f64, tol: f64) {
        assert!((got - want).abs() <= tol, "got {got:e}, want {want:e}");
    }

    #[test]
    fn mean_and_se_by_hand() {
        let s = Summary::of(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        // Σ(x − 3)² = 10, s² = 10/4, SE = √(2.5/5) = √0.5.
        assert_eq!((s.count, s.mean), (5, 3.0));
        close(s.se, 0.5f64.sqrt(), 1e-15);
        let s = Summary::of(&[10.0, 14.0]).unwrap();
        // s² = 8, SE = √(8/2) = 2.
        assert_eq!((s.count, s.mean), (2, 12.0));
        close(s.se, 2.0, 1e-15);
    }

    #[test]
    fn too_few_values_give_none() {
        assert_eq!(Summary::of(&[]), None);
        assert_eq!(Summary::of(&[7.0]), None);
        assert_eq!(welch_samples(&[1.0], &[1.0, 2.0, 3.0]), None);
        let bad = Summary {
            count: 5,
            mean: f64::NAN,
            se: 1.0,
        };
        assert_eq!(welch(&bad, &Summary::of(&[1.0, 2.0]).unwrap()), None);
    }

    #[test]
    fn welch_by_hand() {
        // a: mean 3, s² = 5/2, n 5 → se² = 1/2; b = 2a ∪ {12}: mean 7, s² = 14,
        // n 6 → se² = 7/3. t = −4/√(17/6); df = (17/6)² / ((1/2)²/4 + (7/3)²/5)
        // = 5780/829. scipy.stats.ttest_ind(a, b, equal_var=False) gives
        // statistic −2.3763541031440183, df 6.972255729794934,
        // pvalue 0.04928433820673053.
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        let b = [2.0, 4.0, 6.0, 8.0, 10.0, 12.0];
        let w = welch_samples(&a, &b).unwrap();
        close(w.t, -4.0 / (17.0f64 / 6.0).sqrt(), 1e-14);
        close(w.df, 5780.0 / 829.0, 1e-12);
        close(w.p, 0.04928433820673053, 1e-8);
        // Swapping the groups flips t only.
        let r = welch_samples(&b, &a).unwrap();
        assert_eq!((r.t, r.df, r.p), (-w.t, w.df, w.p));
    }

    #[test]
    fn welch_small_example_in_closed_form() {
        // The example of tests/report.rs: RbRL 100, 200, 300 and RbRL-KL 300,
        // 400, 500. Each: mean ± 100/√3 (s² = 10⁴), so se² = 10⁴/3 for both,
        // t = 200 / √(2·10⁴/3) = √6, and df = (2v)² / (2v²/2) = 4 exactly.
        // Student's t with 4 df has F(t) = 1/2 + (3/8) u (1 − t²/(12 (1 + t²/4)))
        // with u = t / √(1 + t²/4): at t² = 6, u = √6/√2.5, the bracket is 0.8,
        // so p = 2 (1 − F) = 1 − 0.6 √2.4. scipy.stats.ttest_ind(kl, rbrl,
        // equal_var=False): statistic 2.449489742783178, df 4.0, pvalue
        // 0.07048399691021992.
        let (rbrl, kl) = ([100.0, 200.0, 300.0], [300.0, 400.0, 500.0]);
        let s = Summary::of(&rbrl).unwrap();
        close(s.mean, 200.0, 1e-12);
        close(s.se, 100.0 / 3f64.sqrt(), 1e-12);
        close(s.se, 57.735_026_918_962_58, 1e-10);
        let w = welch_samples(&kl, &rbrl).unwrap();
        close(w.t, 6f64.sqrt(), 1e-14);
        close(w.df, 4.0, 1e-12);
        close(w.p, 1.0 - 0.6 * 2.4f64.sqrt(), 1e-12);
        close(w.p, 0.07048399691021992, 1e-12);
    }

    #[test]
    fn one_sided_p_matches_scipy() {
        // scipy.stats.ttest_ind(kl, rbrl, equal_var=False, alternative="greater"):
        // pvalue 0.03524199845510996, and 0.96475800154489 the other way round.
        let (rbrl, kl) = ([100.0, 200.0, 300.0], [300.0, 400.0, 500.0]);
        let w = welch_samples(&kl, &rbrl).unwrap();
        close(w.p_greater(), 0.03524199845510996, 1e-12);
        close(w.p_greater(), (1.0 - 0.6 * 2.4f64.sqrt()) / 2.0, 1e-15);
        let r = welch_samples(&rbrl, &kl).unwrap();
        close(r.p_greater(), 0.96475800154489, 1e-12);
        // Floor 0, 50, 100 against 100, 200, 300: statistic 2.3237900077244498,
        // df 2.9411764705882355, pvalue 0.05223944334236094.
        let w = welch_samples(&rbrl, &[0.0, 50.0, 100.0]).unwrap();
        close(w.p_greater(), 0.05223944334236094, 1e-10);
        // No variance: equal means ½, a higher mean 0, a lower one 1.
        let same = welch_samples(&[5.0, 5.0], &[5.0, 5.0]).unwrap();
        let above = welch_samples(&[6.0, 6.0], &[5.0, 5.0]).unwrap();
        let below = welch_samples(&[4.0, 4.0], &[5.0, 5.0]).unwrap();
        assert_eq!(
            (same.p_greater(), above.p_greater(), below.p_greater()),
            (0.5, 0.0, 1.0)
        );
    }

    #[test]
    fn welch_with_no_variance() {
        let w = welch_samples(&[5.0, 5.0, 5.0], &[5.0, 5.0]).unwrap();
        assert_eq!((w.t, w.df, w.p), (0.0, 3.0, 1.0));
        let w = welch_samples(&[5.0, 5.0, 5.0], &[4.0, 4.0]).unwrap();
        assert_eq!((w.t, w.df, w.p), (f64::INFINITY, 3.0, 0.0));
        // One group without variance: df is the other group's n − 1.
        let w = welch_samples(&[5.0, 5.0, 5.0], &[1.0, 3.0]).unwrap();
        // (5 − 2) / se_b with se_b² = 2/2; scipy.stats.ttest_ind([5, 5, 5],
        // [1, 3], equal_var=False): statistic 3, df 1, pvalue 0.20483276469913345.
        close(w.t, 3.0, 1e-15);
        close(w.df, 1.0, 1e-15);
        close(w.p, 0.20483276469913345, 1e-8);
    }

    #[test]
    fn two_sided_p_matches_scipy() {
        // Each want is 2 * scipy.stats.t.sf(abs(t), df) (scipy 1.17.1), to 1e-8;
        // they agree to 1e-13 (checked once with that tolerance).
        let cases = [
            (2.228, 10.0, 0.05001177181711132),
            (0.0, 5.0, 1.0),
            (1.0, 1.0, 0.5000000000000001),
            (1.0, 3.5, 0.3813372535634453),
            (-2.5, 7.3, 0.03965023466560043),
            (10.0, 4.0, 0.000562003622715991),
            (0.1, 100.0, 0.9205445310958512),
            (3.0, 2.0, 0.09546596626670913),
            (1e-4, 9.0, 0.9999223930183694),
        ];
        for (t, df, want) in cases {
            close(t_two_sided_p(t, df).unwrap(), want, 1e-8);
        }
        // Far tails, relative to the value: 2 * scipy.stats.t.sf(40, 18) and
        // 2 * scipy.stats.t.sf(50, 1000).
        for (t, df, want) in [
            (40.0, 18.0, 4.865261692304997e-19),
            (50.0, 1000.0, 2.758672412325172e-274),
        ] {
            let got = t_two_sided_p(t, df).unwrap();
            assert!(
                (got / want - 1.0).abs() < 1e-8,
                "t {t} df {df}: {got:e} vs {want:e}"
            );
        }
        assert_eq!(t_two_sided_p(f64::NEG_INFINITY, 3.0), Some(0.0));
    }

    #[test]
    fn cdf_matches_scipy() {
        // scipy.stats.t.cdf(t, df).
        close(t_cdf(2.228, 10.0).unwrap(), 0.9749941140914443, 1e-8);
        close(t_cdf(-2.5, 7.3).unwrap(), 0.019825117332800214, 1e-8);
        close(t_cdf(0.0, 5.0).unwrap(), 0.5, 1e-15);
    }

    #[test]
    fn bad_t_or_df_give_none() {
        assert_eq!(t_two_sided_p(f64::NAN, 3.0), None);
        for df in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(t_two_sided_p(1.0, df), None, "df {df}");
        }
    }
}
