//! Diagonal running mean and variance with Stable-Baselines3's
//! `RunningMeanStd` semantics, for the observation normaliser (`VecNormalize`).
//!
//! For: the learner's statistics of the raw observations it trains on; it
//! publishes `mean` and `var` with each policy, and the actors normalise with
//! `clip((obs − mean) / √(var + 1e-8), ±10)` (`mlrl_actors::policy`).
//! Not for: full covariances ([`super::moments`]).
//!
//! As in SB3: the state starts at mean 0, var 1 and a pseudo-count of 1e-4
//! (so the first batch all but replaces the prior); a batch contributes its
//! mean, population variance (ddof 0) and row count through the parallel
//! update, evaluated in SB3's order of operations: from the same batch
//! moments it gives numpy's numbers bit for bit (the batch sums themselves
//! may differ from numpy's pairwise sums by rounding).

use super::{check_finite, check_len, moments::check_rows, StatsError};
use serde::{Deserialize, Serialize};

/// SB3's initial pseudo-count (`RunningMeanStd(epsilon=1e-4)`).
pub const INITIAL_COUNT: f64 = 1e-4;

/// Per-dimension running mean and (population) variance, and the count.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunningMeanVar {
    mean: Vec<f64>,
    var: Vec<f64>,
    count: f64,
}

impl RunningMeanVar {
    /// Mean 0, var 1, count [`INITIAL_COUNT`], for `dim` dimensions.
    pub fn new(dim: usize) -> Self {
        RunningMeanVar {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: INITIAL_COUNT,
        }
    }

    /// The dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// The running mean.
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// The running (population) variance.
    pub fn var(&self) -> &[f64] {
        &self.var
    }

    /// The count, pseudo-count included.
    pub fn count(&self) -> f64 {
        self.count
    }

    /// SB3's `update(arr)`: the batch's mean and population variance over
    /// `rows` (n×dim row-major), then [`Self::update_from_moments`]. An empty
    /// batch changes nothing (SB3 would turn the state into NaN).
    pub fn update(&mut self, rows: &[f64]) -> Result<(), StatsError> {
        let dim = self.dim();
        let n = check_rows(rows, dim)?;
        if n == 0 {
            return Ok(());
        }
        let mut mean = vec![0.0; dim];
        for row in rows.chunks_exact(dim) {
            for (m, x) in mean.iter_mut().zip(row) {
                *m += x;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut var = vec![0.0; dim];
        for row in rows.chunks_exact(dim) {
            for j in 0..dim {
                let d = row[j] - mean[j];
                var[j] += d * d;
            }
        }
        var.iter_mut().for_each(|v| *v /= n as f64);
        self.update_from_moments(&mean, &var, n as f64)
    }

    /// SB3's `update_from_moments(batch_mean, batch_var, batch_count)`:
    ///
    /// ```text
    /// δ = batch_mean − mean,   n = count + batch_count
    /// mean ← mean + δ·batch_count/n
    /// var  ← (var·count + batch_var·batch_count + δ²·count·batch_count/n) / n
    /// count ← batch_count + count
    /// ```
    ///
    /// Rejects NaN or infinity, negative variances and a negative count
    /// without changing anything; a zero count changes nothing.
    pub fn update_from_moments(
        &mut self,
        batch_mean: &[f64],
        batch_var: &[f64],
        batch_count: f64,
    ) -> Result<(), StatsError> {
        let dim = self.dim();
        check_len("batch mean", dim, batch_mean.len())?;
        check_len("batch var", dim, batch_var.len())?;
        check_finite("batch mean", batch_mean)?;
        check_finite("batch var", batch_var)?;
        check_finite("batch count", &[batch_count])?;
        if let Some(index) = batch_var.iter().position(|&v| v < 0.0) {
            return Err(StatsError::Negative {
                what: "batch var",
                index,
            });
        }
        if batch_count < 0.0 {
            return Err(StatsError::Negative {
                what: "batch count",
                index: 0,
            });
        }
        if batch_count == 0.0 {
            return Ok(());
        }
        let count = self.count;
        let tot_count = count + batch_count;
        for j in 0..dim {
            let delta = batch_mean[j] - self.mean[j];
            let m_a = self.var[j] * count;
            let m_b = batch_var[j] * batch_count;
            let m_2 = m_a + m_b + delta * delta * count * batch_count / tot_count;
            self.mean[j] += delta * batch_count / tot_count;
            self.var[j] = m_2 / tot_count;
        }
        self.count = batch_count + count;
        Ok(())
    }

    /// SB3's `combine(other)`: merges another normaliser's statistics in.
    pub fn combine(&mut self, other: &RunningMeanVar) -> Result<(), StatsError> {
        self.update_from_moments(&other.mean, &other.var, other.count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stats::testdata;

    #[test]
    fn sb3_hand_example() {
        // RunningMeanStd(shape=()) updated with [1, 2, 3, 4]: batch mean 2.5,
        // var 1.25, count 4. Python floats (numpy's float64) give, in SB3's order:
        //   tot = 1e-4 + 4;  mean = 0 + 2.5 * 4 / tot
        //   var = (1 * 1e-4 + 1.25 * 4 + 2.5**2 * 1e-4 * 4 / tot) / tot
        // (checked against SB3's update code run with numpy 2.4).
        let mut r = RunningMeanVar::new(1);
        r.update(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(r.mean(), &[2.499_937_501_562_461]);
        assert_eq!(r.var(), &[1.250_149_992_344_039]);
        assert_eq!(r.count(), 4.0001);
        // A second batch [10, 20] through update_from_moments directly.
        r.update_from_moments(&[15.0], &[25.0], 2.0).unwrap();
        assert_eq!(r.mean(), &[6.666_555_557_407_377]);
        assert_eq!(r.var(), &[43.888_914_802_037_455]);
        assert_eq!(r.count(), 6.0001);
    }

    #[test]
    fn batches_agree_with_the_statistics_of_all_rows() {
        let (n, d) = (1000, 4);
        let mut g = testdata::gen(7);
        let rows = testdata::rows(&mut g, n, d, 0.3);
        let mut r = RunningMeanVar::new(d);
        for chunk in rows.chunks(37 * d) {
            r.update(chunk).unwrap();
        }
        // All rows at once, merged with the prior (mean 0, var 1, count c):
        // mean = m·n/(n+c), var = (c + v·n + m²·c·n/(n+c)) / (n+c).
        let mut all = RunningMeanVar::new(d);
        all.update(&rows).unwrap();
        let c = INITIAL_COUNT;
        let nf = n as f64;
        for j in 0..d {
            let col: Vec<f64> = rows.iter().skip(j).step_by(d).copied().collect();
            let m = col.iter().sum::<f64>() / nf;
            let v = col.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / nf;
            let want_mean = m * nf / (nf + c);
            let want_var = (c + v * nf + m * m * c * nf / (nf + c)) / (nf + c);
            for s in [&r, &all] {
                assert!((s.mean()[j] - want_mean).abs() < 1e-12 * (1.0 + want_mean.abs()));
                assert!((s.var()[j] - want_var).abs() < 1e-12 * want_var);
            }
            // The pseudo-count's pull is visible: the prior is not ignored.
            assert!((want_mean - m).abs() > 1e-9 * m.abs());
        }
        assert!((r.count() - (nf + c)).abs() < 1e-9);
    }

    #[test]
    fn combine_is_the_parallel_update() {
        let mut g = testdata::gen(13);
        let (a_rows, b_rows) = (
            testdata::rows(&mut g, 60, 3, 0.1),
            testdata::rows(&mut g, 40, 3, 0.1),
        );
        let mut a = RunningMeanVar::new(3);
        a.update(&a_rows).unwrap();
        let mut b = RunningMeanVar::new(3);
        b.update(&b_rows).unwrap();
        let mut combined = a.clone();
        combined.combine(&b).unwrap();
        let mut seq = a.clone();
        seq.update(&b_rows).unwrap();
        // `combine` also merges b's prior pseudo-count (as SB3's does).
        assert!((combined.count() - (seq.count() + INITIAL_COUNT)).abs() < 1e-12);
        // The parallel update is symmetric in its two sides.
        let mut other_way = b.clone();
        other_way.combine(&a).unwrap();
        for j in 0..3 {
            assert!((combined.mean()[j] - other_way.mean()[j]).abs() < 1e-13);
            assert!((combined.var()[j] - other_way.var()[j]).abs() < 1e-13 * seq.var()[j]);
        }
        for j in 0..3 {
            assert!((combined.mean()[j] - seq.mean()[j]).abs() < 1e-5);
            assert!((combined.var()[j] - seq.var()[j]).abs() < 1e-4 * seq.var()[j]);
        }
    }

    #[test]
    fn bad_input_is_rejected_and_changes_nothing() {
        let mut r = RunningMeanVar::new(2);
        r.update(&[1.0, 2.0, 3.0, 5.0]).unwrap();
        let before = r.clone();
        assert!(matches!(
            r.update(&[1.0, f64::NAN]),
            Err(StatsError::NonFinite { .. })
        ));
        assert_eq!(
            r.update(&[1.0, 2.0, 3.0]),
            Err(StatsError::RaggedBatch { dim: 2, len: 3 })
        );
        assert!(matches!(
            r.update_from_moments(&[0.0, 0.0], &[-1.0, 1.0], 3.0),
            Err(StatsError::Negative { .. })
        ));
        assert!(matches!(
            r.update_from_moments(&[0.0, 0.0], &[1.0, 1.0], -3.0),
            Err(StatsError::Negative { .. })
        ));
        assert!(matches!(
            r.update_from_moments(&[0.0], &[1.0, 1.0], 3.0),
            Err(StatsError::Dimension { .. })
        ));
        r.update(&[]).unwrap();
        r.update_from_moments(&[9.0, 9.0], &[9.0, 9.0], 0.0)
            .unwrap();
        assert_eq!(r, before);
        let json = serde_json::to_string(&r).unwrap();
        assert_eq!(serde_json::from_str::<RunningMeanVar>(&json).unwrap(), r);
    }
}
