//! Inter-rater agreement: Krippendorff's α (Krippendorff 2011, "Computing
//! Krippendorff's Alpha-Reliability"), for ordinal data — the classes are
//! ordered, so two people one class apart agree more than two people three
//! classes apart.
//!
//! A unit is one segment; its values are the classes its raters gave, in any
//! order. Units with fewer than two values cannot be paired and are dropped.
//! From the rest:
//!
//! - coincidence matrix `o_ck = Σ_u (number of ordered pairs (c, k) of
//!   distinct raters' values in u) / (m_u − 1)`, `n_c = Σ_k o_ck`,
//!   `n = Σ_c n_c` (the pairable values);
//! - ordinal metric `δ²(c, k) = (Σ_{g=c}^{k} n_g − (n_c + n_k)/2)²` for
//!   `c ≤ k` (symmetric), over the values that occur;
//! - `α = 1 − D_o / D_e` with `D_o = Σ_ck o_ck δ²_ck` and
//!   `D_e = Σ_ck n_c n_k δ²_ck / (n − 1)` (the paper's common `1/n` cancels).
//!
//! α is 1 for perfect agreement, 0 for agreement at chance, below 0 for
//! systematic disagreement. Pure; [`crate::store::Store::alpha`] applies it
//! to the stored ratings.

/// A difference function δ² for [`krippendorff_alpha`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    /// Any two different values differ by 1.
    Nominal,
    /// Ranks: the difference counts how many values lie between (see the
    /// module doc).
    Ordinal,
    /// The squared difference of the values as numbers.
    Interval,
}

/// Krippendorff's α for ordinal data over `units` (one `Vec` of classes per
/// segment). `None` when fewer than two values are pairable, or when every
/// pairable value is the same (`D_e = 0`: agreement is undefined).
pub fn krippendorff_alpha_ordinal(units: &[Vec<u32>]) -> Option<f64> {
    krippendorff_alpha(units, Metric::Ordinal)
}

/// Krippendorff's α under `metric`; see [`krippendorff_alpha_ordinal`].
pub fn krippendorff_alpha(units: &[Vec<u32>], metric: Metric) -> Option<f64> {
    let pairable = || units.iter().filter(|u| u.len() >= 2);
    let mut values: Vec<u32> = pairable().flatten().copied().collect();
    values.sort_unstable();
    values.dedup();
    let v = values.len();
    let index = |x: u32| values.binary_search(&x).expect("value collected above");

    // Coincidence matrix, row-major v × v.
    let mut o = vec![0.0f64; v * v];
    let mut counts = vec![0usize; v];
    for unit in pairable() {
        counts.iter_mut().for_each(|c| *c = 0);
        for &x in unit {
            counts[index(x)] += 1;
        }
        let weight = 1.0 / (unit.len() - 1) as f64;
        for c in 0..v {
            if counts[c] == 0 {
                continue;
            }
            for k in 0..v {
                // Ordered pairs of distinct raters: c ≠ k: n_c n_k; c = k: n_c (n_c − 1).
                let pairs = counts[c] * (counts[k] - usize::from(c == k));
                o[c * v + k] += pairs as f64 * weight;
            }
        }
    }
    let n_c: Vec<f64> = (0..v).map(|c| o[c * v..(c + 1) * v].iter().sum()).collect();
    let n: f64 = n_c.iter().sum();
    if n < 2.0 {
        return None;
    }

    let delta2 = |c: usize, k: usize| -> f64 {
        if c == k {
            return 0.0;
        }
        let (lo, hi) = (c.min(k), c.max(k));
        match metric {
            Metric::Nominal => 1.0,
            Metric::Ordinal => {
                let between: f64 = n_c[lo..=hi].iter().sum();
                (between - (n_c[lo] + n_c[hi]) / 2.0).powi(2)
            }
            Metric::Interval => (f64::from(values[hi]) - f64::from(values[lo])).powi(2),
        }
    };
    let (mut d_o, mut d_e) = (0.0, 0.0);
    for c in 0..v {
        for k in 0..v {
            let d = delta2(c, k);
            d_o += o[c * v + k] * d;
            d_e += n_c[c] * n_c[k] * d;
        }
    }
    d_e /= n - 1.0;
    if d_e <= 0.0 {
        return None;
    }
    Some(1.0 - d_o / d_e)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    /// Krippendorff (2011), section C: 4 observers, 12 units, values 1..5,
    /// missing data (`.` below). Units as columns:
    ///
    /// ```text
    /// unit  1 2 3 4 5 6 7 8 9 10 11 12
    /// A     1 2 3 3 2 1 4 1 2 .  .  .
    /// B     1 2 3 3 2 2 4 1 2 5  .  3
    /// C     . 3 3 3 2 3 4 2 2 5  1  .
    /// D     1 2 3 3 2 4 4 1 2 5  1  .
    /// ```
    ///
    /// Unit 12 has one value and drops. Coincidences (each unit adds
    /// 1/(m_u−1) per ordered pair), rows/columns 1..5:
    ///
    /// ```text
    ///        1    2    3    4   5 | n_c
    /// 1      7  4/3  1/3  1/3   0 |  9
    /// 2    4/3   10  4/3  1/3   0 | 13
    /// 3    1/3  4/3    8  1/3   0 | 10
    /// 4    1/3  1/3  1/3    4   0 |  5
    /// 5      0    0    0    0   3 |  3     n = 40
    /// ```
    ///
    /// e.g. o_12 = 4/3: unit 8 (1,1,2,1) gives 3 ordered (1,2) pairs / 3 = 1,
    /// unit 6 (1,2,3,4) gives 1 / 3. Ordinal δ² (upper triangle):
    /// δ²(1,2) = (9+13 − 11)² = 121, δ²(1,3) = (32 − 9.5)² = 2025/4,
    /// δ²(1,4) = (37 − 7)² = 900, δ²(1,5) = (40 − 6)² = 1156,
    /// δ²(2,3) = (23 − 11.5)² = 529/4, δ²(2,4) = (28 − 9)² = 361,
    /// δ²(2,5) = (31 − 8)² = 529, δ²(3,4) = (15 − 7.5)² = 225/4,
    /// δ²(3,5) = (18 − 6.5)² = 529/4, δ²(4,5) = (8 − 4)² = 16.
    /// D_o = 2 (4/3·121 + 1/3·2025/4 + 1/3·900 + 4/3·529/4 + 1/3·361
    ///        + 1/3·225/4) = 2 (458 + 187.5 + 300) = 1891 (column 5 is 0).
    /// D_e = Σ n_c n_k δ² / 39 = 2 (117·121 + 90·2025/4 + 45·900 + 27·1156
    ///        + 130·529/4 + 65·361 + 39·529 + 50·225/4 + 30·529/4 + 15·16) / 39
    ///     = 2 · 199740 / 39 = 133160/13 ≈ 10243.08.
    /// α = 1 − 1891 · 13 / 133160 = 0.81539, the paper's 0.815. The paper's
    /// nominal 0.743 and interval 0.849 come out of the same matrix.
    fn krippendorff_2011() -> Vec<Vec<u32>> {
        let none = u32::MAX;
        let rows = [
            [1, 2, 3, 3, 2, 1, 4, 1, 2, none, none, none],
            [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, none, 3],
            [none, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, none],
            [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, none],
        ];
        (0..12)
            .map(|u| rows.iter().map(|r| r[u]).filter(|&x| x != none).collect())
            .collect()
    }

    #[test]
    fn krippendorff_2011_worked_example() {
        let units = krippendorff_2011();
        let ordinal = krippendorff_alpha_ordinal(&units).unwrap();
        assert!(close(ordinal, 1.0 - 1891.0 * 13.0 / 133160.0), "{ordinal}");
        assert_eq!(format!("{ordinal:.3}"), "0.815");
        let nominal = krippendorff_alpha(&units, Metric::Nominal).unwrap();
        assert_eq!(format!("{nominal:.3}"), "0.743");
        let interval = krippendorff_alpha(&units, Metric::Interval).unwrap();
        assert_eq!(format!("{interval:.3}"), "0.849");
    }

    #[test]
    fn perfect_agreement_is_one() {
        // o_00 = 2, o_11 = 2: D_o = 0, D_e = 2·2·2·δ²(0,1)/3 > 0.
        assert_eq!(
            krippendorff_alpha_ordinal(&[vec![0, 0], vec![1, 1]]),
            Some(1.0)
        );
        let units = vec![vec![2, 2, 2], vec![0, 0], vec![4, 4, 4, 4], vec![1]];
        assert_eq!(krippendorff_alpha_ordinal(&units), Some(1.0));
    }

    #[test]
    fn undefined_cases_are_none() {
        assert_eq!(krippendorff_alpha_ordinal(&[]), None);
        // Single ratings are not pairable.
        assert_eq!(krippendorff_alpha_ordinal(&[vec![0], vec![3]]), None);
        // One value only: D_e = 0.
        assert_eq!(
            krippendorff_alpha_ordinal(&[vec![2, 2], vec![2, 2, 2]]),
            None
        );
    }

    /// Units [0,0] [1,1] [2,2] [3,3] plus one disagreeing unit, [0,1] (one
    /// class apart) or [0,3] (three apart). Both give n = 10 and the same
    /// nominal α; ordinal α must punish [0,3] more.
    ///
    /// With [0,1]: n = (3, 3, 2, 2), o_01 = o_10 = 1. Ordinal δ²:
    /// (0,1) = (6 − 3)² = 9, (0,2) = (8 − 2.5)² = 30.25, (0,3) = (10 − 2.5)²
    /// = 56.25, (1,2) = (5 − 2.5)² = 6.25, (1,3) = (7 − 2.5)² = 20.25,
    /// (2,3) = (4 − 2)² = 4. D_o = 2·9 = 18; Σ n_c n_k δ² = 2 (9·9 +
    /// 6·30.25 + 6·56.25 + 6·6.25 + 6·20.25 + 4·4) = 1550; α = 1 − 9·18/1550
    /// = 694/775 ≈ 0.8955.
    ///
    /// With [0,3]: n = (3, 2, 2, 3), o_03 = o_30 = 1. δ²: (0,1) = (5 − 2.5)²
    /// = 6.25, (0,2) = (7 − 2.5)² = 20.25, (0,3) = (10 − 3)² = 49, (1,2) =
    /// (4 − 2)² = 4, (1,3) = 20.25, (2,3) = 6.25. D_o = 2·49 = 98; Σ n n δ²
    /// = 2 (6·6.25 + 6·20.25 + 9·49 + 4·4 + 6·20.25 + 6·6.25) = 1550;
    /// α = 1 − 9·98/1550 = 334/775 ≈ 0.4310.
    ///
    /// Nominal, either case: D_o = 2, Σ_{c≠k} n_c n_k = 100 − 26 = 74,
    /// α = 1 − 9·2/74 = 28/37 ≈ 0.7568.
    #[test]
    fn ordinal_charges_distance_nominal_does_not() {
        let base = vec![vec![0, 0], vec![1, 1], vec![2, 2], vec![3, 3]];
        let mut near = base.clone();
        near.push(vec![0, 1]);
        let mut far = base;
        far.push(vec![0, 3]);
        let near_ord = krippendorff_alpha_ordinal(&near).unwrap();
        let far_ord = krippendorff_alpha_ordinal(&far).unwrap();
        assert!(close(near_ord, 694.0 / 775.0), "{near_ord}");
        assert!(close(far_ord, 334.0 / 775.0), "{far_ord}");
        for units in [&near, &far] {
            let nominal = krippendorff_alpha(units, Metric::Nominal).unwrap();
            assert!(close(nominal, 28.0 / 37.0), "{nominal}");
        }
    }

    /// Chance-level: [0,1,1] [1,1] [2] → unit [2] drops; values (0,1,1,1,1):
    /// o_01 = o_10 = 2·1/2 = 1, o_11 = 2/2 + 2/1 = 3, n = (1, 4), n = 5.
    /// δ²(0,1) = (5 − 2.5)² = 6.25; D_o = 2·6.25 = 12.5;
    /// D_e = 2·1·4·6.25 / 4 = 12.5; α = 0.
    #[test]
    fn chance_agreement_is_zero() {
        let alpha = krippendorff_alpha_ordinal(&[vec![0, 1, 1], vec![1, 1], vec![2]]).unwrap();
        assert!(close(alpha, 0.0), "{alpha}");
    }

    #[test]
    fn only_order_matters_for_ordinal() {
        // Relabelling classes monotonically (1..5 → 0, 3, 4, 10, 11) keeps
        // ordinal α.
        let map = |x: u32| [0, 0, 3, 4, 10, 11][x as usize];
        let units = krippendorff_2011();
        let relabelled: Vec<Vec<u32>> = units
            .iter()
            .map(|u| u.iter().map(|&x| map(x)).collect())
            .collect();
        let a = krippendorff_alpha_ordinal(&units).unwrap();
        let b = krippendorff_alpha_ordinal(&relabelled).unwrap();
        assert!(close(a, b));
    }
}
