//! Paired statistics for RbRL-KL against RbRL, seed by seed: the two runs
//! of one seed share everything up to the first KL update (the same
//! pre-training, the same first round; `tests/train_rbrl.rs` checks it), so
//! their difference is the term's effect plus the noise that follows it.
//!
//! For: the per-seed differences of one cell pair: their mean with a
//! percentile bootstrap confidence interval ([`bootstrap_ci`]), the
//! Wilcoxon signed-rank test ([`wilcoxon`], exact), and Holm's correction
//! across the cells of a table ([`holm`]).
//! Not for: unpaired tests (Welch's, in [`super::stats`]).
//!
//! Written here rather than taken from a crate: `statrs` (already a
//! dependency, for Student's t) has no signed-rank distribution, and the
//! exact one for up to a few dozen pairs is a short dynamic programme.

use rand::Rng;
use rand::SeedableRng;

/// The bootstrap's resamples.
pub const RESAMPLES: usize = 10_000;
/// The bootstrap generator's seed: a report is the same every time it is made.
pub const BOOTSTRAP_SEED: u64 = 0x6d6c_726c; // "mlrl"

/// The Wilcoxon signed-rank test of one set of paired differences.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wilcoxon {
    /// Non-zero differences (zeros are dropped, Wilcoxon's convention).
    pub n: usize,
    /// The sum of the ranks of |d| of the positive differences (ties get
    /// their mid-rank).
    pub w_plus: f64,
    /// Two-sided p from the exact distribution of W⁺ given those ranks.
    pub p: f64,
}

/// The exact two-sided Wilcoxon signed-rank test of `d`; `None` when no
/// difference is non-zero and finite, or above 60 non-zero differences
/// (where the exact programme grows; no table of ours has that many seeds).
/// Ties share their mid-rank, and the null distribution is that of those
/// very ranks (each sign ± with probability ½), so ties are exact too.
pub fn wilcoxon(d: &[f64]) -> Option<Wilcoxon> {
    let mut nz: Vec<f64> = d
        .iter()
        .copied()
        .filter(|x| x.is_finite() && *x != 0.0)
        .collect();
    let n = nz.len();
    if n == 0 || n > 60 {
        return None;
    }
    nz.sort_by(|a, b| a.abs().total_cmp(&b.abs()));
    // Doubled mid-ranks, integers: ties over positions i..=j get i + j + 2.
    let mut ranks2 = vec![0usize; n];
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && nz[j + 1].abs() == nz[i].abs() {
            j += 1;
        }
        for r in &mut ranks2[i..=j] {
            *r = i + j + 2;
        }
        i = j + 1;
    }
    let w2: usize = ranks2
        .iter()
        .zip(&nz)
        .filter(|(_, x)| **x > 0.0)
        .map(|(r, _)| r)
        .sum();
    let total2: usize = ranks2.iter().sum();
    // counts[s]: sign patterns whose doubled W⁺ is s.
    let mut counts = vec![0f64; total2 + 1];
    counts[0] = 1.0;
    for &r in &ranks2 {
        for s in (r..=total2).rev() {
            counts[s] += counts[s - r];
        }
    }
    let all = 2f64.powi(n as i32);
    // Two-sided: twice the smaller tail, at most 1.
    let lo: f64 = counts[..=w2].iter().sum::<f64>() / all;
    let hi: f64 = counts[w2..].iter().sum::<f64>() / all;
    Some(Wilcoxon {
        n,
        w_plus: w2 as f64 / 2.0,
        p: (2.0 * lo.min(hi)).min(1.0),
    })
}

/// The mean of `d` and its 95 % percentile bootstrap interval (`RESAMPLES`
/// resamples with replacement, the generator seeded with `seed`): `None`
/// below two values or with one that is not finite.
pub fn bootstrap_ci(d: &[f64], seed: u64) -> Option<(f64, f64, f64)> {
    if d.len() < 2 || d.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let n = d.len();
    let mean = d.iter().sum::<f64>() / n as f64;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut means: Vec<f64> = (0..RESAMPLES)
        .map(|_| (0..n).map(|_| d[rng.gen_range(0..n)]).sum::<f64>() / n as f64)
        .collect();
    means.sort_by(f64::total_cmp);
    let at = |q: f64| means[((q * (RESAMPLES - 1) as f64).round()) as usize];
    Some((mean, at(0.025), at(0.975)))
}

/// Holm's step-down adjustment of `ps` (family-wise error), in their order;
/// `None`s are not part of the family and stay `None`.
pub fn holm(ps: &[Option<f64>]) -> Vec<Option<f64>> {
    let mut idx: Vec<usize> = (0..ps.len()).filter(|&i| ps[i].is_some()).collect();
    idx.sort_by(|&a, &b| ps[a].unwrap().total_cmp(&ps[b].unwrap()));
    let m = idx.len();
    let mut out = vec![None; ps.len()];
    let mut running: f64 = 0.0;
    for (k, &i) in idx.iter().enumerate() {
        let adj = ((m - k) as f64 * ps[i].unwrap()).min(1.0);
        running = running.max(adj);
        out[i] = Some(running);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilcoxon_matches_the_exact_tables() {
        // Five positive differences: W⁺ = 15 of 15, p = 2 · 1/32.
        let w = wilcoxon(&[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap();
        assert_eq!((w.n, w.w_plus), (5, 15.0));
        assert!((w.p - 0.0625).abs() < 1e-12, "{}", w.p);
        // 1, −2, 3, 4, 5, 6: W⁺ = 19 of 21; W⁺ ≥ 19 means W⁻ ≤ 2, the sign
        // patterns {}, {1}, {2}: p = 2 · 3/64.
        let w = wilcoxon(&[1.0, -2.0, 3.0, 4.0, 5.0, 6.0]).unwrap();
        assert_eq!(w.w_plus, 19.0);
        assert!((w.p - 0.09375).abs() < 1e-12, "{}", w.p);
        // Symmetric: the sign of every difference flipped gives the same p.
        let v = wilcoxon(&[-1.0, 2.0, -3.0, -4.0, -5.0, -6.0]).unwrap();
        assert_eq!(v.p, w.p);
        assert_eq!(v.w_plus, 21.0 - 19.0);
        // Zeros are dropped; nothing left is no test.
        assert_eq!(wilcoxon(&[0.0, 1.0, 2.0]).unwrap().n, 2);
        assert_eq!(wilcoxon(&[0.0, 0.0]), None);
        assert_eq!(wilcoxon(&[]), None);
    }

    #[test]
    fn wilcoxon_with_ties_uses_mid_ranks_and_their_exact_distribution() {
        // |d| = 1, 1, 2: ranks 1.5, 1.5, 3. Signs +, −, +: W⁺ = 4.5. The 8
        // patterns give W⁺ ∈ {0, 1.5, 1.5, 3, 3, 4.5, 4.5, 6}: P(W⁺ ≥ 4.5) = 3/8,
        // P(W⁺ ≤ 4.5) = 7/8, so p = 2 · 3/8.
        let w = wilcoxon(&[1.0, -1.0, 2.0]).unwrap();
        assert_eq!(w.w_plus, 4.5);
        assert!((w.p - 0.75).abs() < 1e-12, "{}", w.p);
        // One difference: p = 1 whatever its sign.
        assert_eq!(wilcoxon(&[3.0]).unwrap().p, 1.0);
    }

    #[test]
    fn the_bootstrap_interval_holds_the_mean_and_is_reproducible() {
        let d = [10.0, -5.0, 30.0, 2.0, 8.0];
        let (m, lo, hi) = bootstrap_ci(&d, 7).unwrap();
        assert_eq!(m, 9.0);
        assert!(lo < m && m < hi, "{lo} {m} {hi}");
        assert!(lo >= -5.0 && hi <= 30.0);
        assert_eq!(bootstrap_ci(&d, 7), Some((m, lo, hi)));
        // The resample means of 5 values take few values: the 2.5 % and
        // 97.5 % points are 0.2 and 20.4 (10⁴ resamples make them stable).
        assert_eq!((lo, hi), (0.2, 20.4));
        // A constant difference has a zero-width interval.
        assert_eq!(bootstrap_ci(&[4.0, 4.0, 4.0], 1), Some((4.0, 4.0, 4.0)));
        assert_eq!(bootstrap_ci(&[4.0], 1), None);
        assert_eq!(bootstrap_ci(&[4.0, f64::NAN], 1), None);
    }

    #[test]
    fn holm_steps_down_and_stays_monotone() {
        let adj = holm(&[Some(0.01), Some(0.04), None, Some(0.03)]);
        assert_eq!(adj[2], None);
        let close = |a: Option<f64>, b: f64| (a.unwrap() - b).abs() < 1e-12;
        assert!(close(adj[0], 0.03)); // 3 × 0.01
        assert!(close(adj[3], 0.06)); // 2 × 0.03
        assert!(close(adj[1], 0.06)); // max(1 × 0.04, 0.06)
        assert_eq!(holm(&[Some(0.6), Some(0.9)]), vec![Some(1.0), Some(1.0)]);
        assert!(holm(&[]).is_empty());
    }
}
