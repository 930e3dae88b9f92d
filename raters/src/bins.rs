//! Bin edges and the class of a return: the deterministic core of the rater.
//!
//! Edges are n + 1 non-decreasing numbers `e_0 ≤ e_1 ≤ … ≤ e_n`; class i is
//! the bin `[e_i, e_(i+1))`, class 0 the lowest. A return on an interior edge
//! belongs to the bin above it; a return at or beyond either end of the range
//! is clamped to class 0 or n − 1. Edges can tie only when they are
//! calibrated (quantiles of a history with repeated values, e.g. the many
//! zero returns of a sparse task such as ball_in_cup-catch); the rules above
//! still give every return one class, and a return equal to the lowest edge
//! is class 0 even when interior edges tie with it.
//!
//! Not here: noise (see [`crate::noise`]) and the choice between fixed and
//! calibrated edges (see [`crate::SimulatedRater`]).

/// The n + 1 edges of n equal-width bins over `[lo, hi]`: `lo + (hi − lo)·k/n`
/// for k in 0..=n, the last exactly `hi`. Needs n ≥ 1 and `lo < hi`.
pub fn equal_width_edges(lo: f64, hi: f64, n: u32) -> Vec<f64> {
    assert!(n >= 1 && lo < hi, "equal_width_edges({lo}, {hi}, {n})");
    (0..=n)
        .map(|k| {
            if k == n {
                hi
            } else {
                lo + (hi - lo) * k as f64 / n as f64
            }
        })
        .collect()
}

/// The class in 0..n of return `x` for the n + 1 `edges` (see the module
/// doc): 0 if `x ≤ e_0`, otherwise the number of interior edges
/// `e_1..e_(n−1)` that are `≤ x`.
pub fn class_of(x: f64, edges: &[f64]) -> u32 {
    let n = edges.len() - 1;
    assert!(n >= 1, "class_of needs at least two edges");
    if x <= edges[0] {
        return 0;
    }
    edges[1..n].iter().filter(|&&e| e <= x).count() as u32
}

/// The empirical quantile of `sorted` (ascending, non-empty) at `p` in [0, 1],
/// interpolated linearly between order statistics: at position
/// `h = (m − 1)·p` of m values, `s[⌊h⌋] + (h − ⌊h⌋)(s[⌊h⌋+1] − s[⌊h⌋])`
/// (numpy's default, Hyndman and Fan's type 7).
pub fn quantile(sorted: &[f64], p: f64) -> f64 {
    assert!(!sorted.is_empty() && (0.0..=1.0).contains(&p));
    at_position(sorted, (sorted.len() - 1) as f64 * p)
}

/// The n + 1 edges at the quantiles k/n, k in 0..=n, of `values` (any order,
/// non-empty, no NaN): `e_0` is the minimum, `e_n` the maximum. The position
/// `(m − 1)·k/n` is computed from the integer product, so quantiles that fall
/// on an order statistic are exactly it.
pub fn quantile_edges(values: &[f64], n: u32) -> Vec<f64> {
    assert!(!values.is_empty() && n >= 1);
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let m = sorted.len() as u64;
    let mut edges: Vec<f64> = (0..=n as u64)
        .map(|k| at_position(&sorted, ((m - 1) * k) as f64 / n as f64))
        .collect();
    // Interpolation cannot step below the previous edge in exact arithmetic;
    // this keeps rounding from doing so either.
    for k in 1..edges.len() {
        edges[k] = edges[k].max(edges[k - 1]);
    }
    edges
}

/// Linear interpolation in `sorted` at the fractional index `h` in [0, m − 1].
fn at_position(sorted: &[f64], h: f64) -> f64 {
    let i = h.floor() as usize;
    if i + 1 >= sorted.len() {
        return sorted[sorted.len() - 1];
    }
    sorted[i] + (h - i as f64) * (sorted[i + 1] - sorted[i])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_width_edges_over_the_segment_range() {
        assert_eq!(
            equal_width_edges(0.0, 50.0, 5),
            [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]
        );
        assert_eq!(equal_width_edges(0.0, 50.0, 2), [0.0, 25.0, 50.0]);
        assert_eq!(equal_width_edges(-2.0, 6.0, 4), [-2.0, 0.0, 2.0, 4.0, 6.0]);
        // The last edge is hi itself even where lo + (hi − lo)·n/n would round.
        let e = equal_width_edges(0.1, 0.7, 3);
        assert_eq!(e.len(), 4);
        assert_eq!(e[3], 0.7);
    }

    #[test]
    fn class_of_inside_bins_at_edges_and_outside_the_range() {
        let e = equal_width_edges(0.0, 50.0, 5);
        // Inside.
        assert_eq!(class_of(5.0, &e), 0);
        assert_eq!(class_of(25.0, &e), 2);
        assert_eq!(class_of(49.9, &e), 4);
        // The ends of the range.
        assert_eq!(class_of(0.0, &e), 0);
        assert_eq!(class_of(50.0, &e), 4);
        // An interior edge belongs to the bin above; just below it, the bin below.
        assert_eq!(class_of(10.0, &e), 1);
        assert_eq!(class_of(40.0, &e), 4);
        assert_eq!(class_of(10.0 - 1e-12, &e), 0);
        // Outside the range: clamped.
        assert_eq!(class_of(-3.0, &e), 0);
        assert_eq!(class_of(1e9, &e), 4);
    }

    #[test]
    fn tied_edges_put_the_lowest_value_in_class_0() {
        // 60% zeros, as a sparse task's history gives: edges 0, 0, 0, 5, 50.
        let e = [0.0, 0.0, 0.0, 5.0, 50.0];
        assert_eq!(class_of(0.0, &e), 0);
        assert_eq!(class_of(1.0, &e), 2);
        assert_eq!(class_of(5.0, &e), 3);
        assert_eq!(class_of(50.0, &e), 3);
        // Ties at the top: the highest value is the top class.
        let e = [0.0, 10.0, 50.0, 50.0];
        assert_eq!(class_of(50.0, &e), 2);
        assert_eq!(class_of(49.0, &e), 1);
    }

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let s = [0.0, 10.0, 20.0, 40.0];
        assert_eq!(quantile(&s, 0.0), 0.0);
        assert_eq!(quantile(&s, 1.0), 40.0);
        assert_eq!(quantile(&s, 0.25), 7.5); // h = 0.75
        assert_eq!(quantile(&s, 0.5), 15.0); // h = 1.5
        assert_eq!(quantile(&s, 0.75), 25.0); // h = 2.25
        assert_eq!(quantile(&[3.0], 0.5), 3.0);
    }

    #[test]
    fn quantile_edges_are_the_k_over_n_quantiles() {
        // Unsorted input; the same values as above.
        assert_eq!(
            quantile_edges(&[20.0, 0.0, 40.0, 10.0], 4),
            [0.0, 7.5, 15.0, 25.0, 40.0]
        );
        // n = 3 over 7 values: positions 0, 2, 4, 6 fall on order statistics.
        assert_eq!(
            quantile_edges(&[6.0, 1.0, 5.0, 2.0, 4.0, 3.0, 0.0], 3),
            [0.0, 2.0, 4.0, 6.0]
        );
        // Repeated values give tied edges.
        assert_eq!(
            quantile_edges(&[0.0, 0.0, 0.0, 0.0, 8.0], 4),
            [0.0, 0.0, 0.0, 0.0, 8.0]
        );
    }
}
