//! Several people's ratings of one segment become the one rating the learner
//! receives ([`aggregate`]). Pure; the store calls it when a segment has all
//! the ratings it asked for.

use mlrl_shared::config::Aggregate;

/// The one class that `ratings` (classes, any order) aggregate to, or `None`
/// when there are none.
///
/// - [`Aggregate::Median`]: the lower median — for an even count, the lower of
///   the two middle classes (so the result is always a class someone gave).
/// - [`Aggregate::Mean`]: the mean rounded to the nearest class, halves down
///   (a mean of 1.5 is class 1).
pub fn aggregate(ratings: &[u32], how: Aggregate) -> Option<u32> {
    if ratings.is_empty() {
        return None;
    }
    match how {
        Aggregate::Median => {
            let mut sorted = ratings.to_vec();
            sorted.sort_unstable();
            Some(sorted[(sorted.len() - 1) / 2])
        }
        Aggregate::Mean => {
            // Exact integer arithmetic: mean = q + r/n with 0 <= r < n; round
            // up only when r/n > 1/2.
            let n = ratings.len() as u64;
            let sum: u64 = ratings.iter().map(|&c| u64::from(c)).sum();
            let (q, r) = (sum / n, sum % n);
            Some((q + u64::from(2 * r > n)) as u32)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Aggregate::{Mean, Median};

    #[test]
    fn empty_is_none() {
        assert_eq!(aggregate(&[], Median), None);
        assert_eq!(aggregate(&[], Mean), None);
    }

    #[test]
    fn lower_median() {
        assert_eq!(aggregate(&[3], Median), Some(3));
        // Sorted 0 2 4: the middle one.
        assert_eq!(aggregate(&[4, 0, 2], Median), Some(2));
        // Sorted 1 2 | 3 4: the lower of the two middle classes.
        assert_eq!(aggregate(&[4, 1, 3, 2], Median), Some(2));
        // Sorted 0 | 4.
        assert_eq!(aggregate(&[4, 0], Median), Some(0));
        // Sorted 1 1 2 2 2: the third.
        assert_eq!(aggregate(&[2, 1, 2, 1, 2], Median), Some(2));
    }

    #[test]
    fn mean_rounds_to_nearest_halves_down() {
        // (0 + 1) / 2 = 0.5 -> 0 (half down).
        assert_eq!(aggregate(&[0, 1], Mean), Some(0));
        // (1 + 2) / 2 = 1.5 -> 1.
        assert_eq!(aggregate(&[1, 2], Mean), Some(1));
        // (1 + 2 + 2) / 3 = 1.667 -> 2.
        assert_eq!(aggregate(&[1, 2, 2], Mean), Some(2));
        // (0 + 0 + 1) / 3 = 0.333 -> 0.
        assert_eq!(aggregate(&[0, 0, 1], Mean), Some(0));
        // (0 + 4 + 4) / 3 = 2.667 -> 3: a class nobody gave.
        assert_eq!(aggregate(&[0, 4, 4], Mean), Some(3));
        // (0 + 1 + 2 + 3) / 4 = 1.5 -> 1.
        assert_eq!(aggregate(&[3, 2, 1, 0], Mean), Some(1));
        // (1 + 1 + 1 + 2) / 4 = 1.25 -> 1; (1 + 2 + 2 + 2) / 4 = 1.75 -> 2.
        assert_eq!(aggregate(&[1, 1, 1, 2], Mean), Some(1));
        assert_eq!(aggregate(&[1, 2, 2, 2], Mean), Some(2));
        assert_eq!(aggregate(&[5], Mean), Some(5));
    }

    #[test]
    fn order_does_not_matter() {
        let a = [3, 0, 4, 4, 1, 2];
        let mut b = a;
        b.reverse();
        for how in [Median, Mean] {
            assert_eq!(aggregate(&a, how), aggregate(&b, how));
        }
    }
}
