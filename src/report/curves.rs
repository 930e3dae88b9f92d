//! Learning curves averaged over seeds: Figure 2's lines and bands.
//!
//! For: one cell's per-seed `eval.csv` rows → mean evaluation return and its
//! standard error over seeds at each evaluation step. Pure.
//! Not for: drawing ([`super::plot`]).
//!
//! Seeds are aligned by `env_steps`: the runs of one config evaluate at the
//! same steps (every `eval.every_steps`). Where seeds differ in length or
//! steps (another total, a different schedule), a step is kept if at least
//! half of the seeds (rounded up) have it, and its mean and SE are over
//! those seeds only — [`CurvePoint::seeds`] says how many; steps that fewer
//! seeds reach are dropped, so that a lone long seed does not draw the
//! tail. The SE needs two seeds; with one it is `None` (no band there). A
//! seed with two rows at one step counts the last.

use mlrl_shared::run_dir::{mean_se, EvalRow};
use std::collections::BTreeMap;

/// One point of a mean curve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurvePoint {
    pub env_steps: u64,
    /// Seeds evaluated at this step.
    pub seeds: usize,
    /// Mean over those seeds of each one's `return_mean`.
    pub mean: f64,
    /// Standard error of that mean over seeds; `None` for one seed.
    pub se: Option<f64>,
}

/// The mean curve of `seeds` (one slice of `eval.csv` rows per seed), by
/// ascending `env_steps`, as the module docs say.
pub fn mean_curve(seeds: &[&[EvalRow]]) -> Vec<CurvePoint> {
    let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for rows in seeds {
        let mut last: BTreeMap<u64, f64> = BTreeMap::new();
        for r in rows.iter() {
            last.insert(r.env_steps, r.return_mean);
        }
        for (step, ret) in last {
            at.entry(step).or_default().push(ret);
        }
    }
    let quorum = (seeds.len() / 2 + seeds.len() % 2).max(1);
    at.into_iter()
        .filter(|(_, xs)| xs.len() >= quorum)
        .map(|(env_steps, xs)| {
            let (mean, se) = mean_se(&xs);
            CurvePoint {
                env_steps,
                seeds: xs.len(),
                mean,
                se: (xs.len() >= 2).then_some(se),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(points: &[(u64, f64)]) -> Vec<EvalRow> {
        points
            .iter()
            .map(|&(env_steps, return_mean)| EvalRow {
                env_steps,
                episodes: 10,
                return_mean,
                return_se: 1.0,
            })
            .collect()
    }

    #[test]
    fn aligned_seeds_by_hand() {
        let a = rows(&[(0, 10.0), (100, 100.0)]);
        let b = rows(&[(0, 20.0), (100, 200.0)]);
        let c = rows(&[(0, 30.0), (100, 300.0)]);
        let curve = mean_curve(&[&a, &b, &c]);
        assert_eq!(curve.len(), 2);
        assert_eq!(
            (curve[0].env_steps, curve[0].seeds, curve[0].mean),
            (0, 3, 20.0)
        );
        // Deviations −100, 0, 100: s² = 10⁴, SE = 100/√3.
        assert_eq!((curve[1].env_steps, curve[1].mean), (100, 200.0));
        assert!((curve[1].se.unwrap() - 100.0 / 3f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn ragged_seeds_keep_steps_that_half_reach() {
        let a = rows(&[(0, 1.0), (100, 2.0), (200, 3.0), (300, 4.0)]);
        let b = rows(&[(0, 3.0), (100, 4.0), (200, 5.0)]);
        let c = rows(&[(0, 5.0), (100, 6.0)]);
        // Quorum 2 of 3: step 200 over a and b, step 300 (a only) dropped.
        let curve = mean_curve(&[&a, &b, &c]);
        let got: Vec<(u64, usize, f64)> = curve
            .iter()
            .map(|p| (p.env_steps, p.seeds, p.mean))
            .collect();
        assert_eq!(got, [(0, 3, 3.0), (100, 3, 4.0), (200, 2, 4.0)]);
        assert!((curve[2].se.unwrap() - 1.0).abs() < 1e-12); // s² = 2, SE = √(2/2)
                                                             // One seed: every step, no SE; a repeated step counts its last row.
        let d = rows(&[(0, 1.0), (0, 9.0), (50, 2.0)]);
        let one = mean_curve(&[&d]);
        assert_eq!(one.len(), 2);
        assert_eq!((one[0].mean, one[0].se), (9.0, None));
        assert!(mean_curve(&[]).is_empty());
    }
}
