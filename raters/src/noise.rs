//! The noise models of the simulated rater, adapted from B-Pref (Lee et al.
//! 2021) to ratings: myopic discounting, the stochastic (Boltzmann-rational)
//! class, and mistakes. Pure functions; the uniforms they consume are drawn by
//! [`crate::SimulatedRater`].
//!
//! Not here: binning itself (see [`crate::bins`]) and skipping, which is one
//! comparison done by the rater.

/// The true return of a segment: the sum of its per-step rewards, in order.
pub fn segment_return(rewards: &[f64]) -> f64 {
    rewards.iter().sum()
}

/// The myopic return `Σ_t γ^(L−1−t) r_t` of a segment of L steps: the last
/// step has weight 1, the first γ^(L−1). Computed by Horner's rule, so with
/// γ = 1 it is exactly [`segment_return`].
pub fn myopic_return(rewards: &[f64], gamma: f64) -> f64 {
    rewards.iter().fold(0.0, |acc, &r| acc * gamma + r)
}

/// The largest myopic return of `len` steps with rewards in [0, 1]:
/// `Σ_{k<len} γ^k` (exactly `len` for γ = 1, and exactly
/// [`myopic_return`] of `len` ones).
pub fn discount_mass(len: usize, gamma: f64) -> f64 {
    (0..len).fold(0.0, |acc, _| acc * gamma + 1.0)
}

/// The probability of each class for return `x` under the stochastic rater
/// with rationality `beta` (> 0, finite) and the n + 1 `edges` of
/// [`crate::bins`]: `p_i ∝ exp(−β·d_i)`, with `d_i` the distance from `x` to
/// bin i (0 inside it, else to its nearest edge). Bins are taken closed, so a
/// return exactly on an edge is at distance 0 from both bins that share it.
/// The outer bins extend to −∞ and +∞, as the deterministic rater clamps, so
/// a return beyond the range is nearest the outer class. Interior bins of
/// zero width (tied calibrated edges) are classes no return is put in; they
/// get probability 0. As β → ∞ the probabilities tend to 1 on
/// [`crate::bins::class_of`]'s class, except on an edge, where they split
/// evenly between the bins sharing it.
pub fn class_probabilities(x: f64, edges: &[f64], beta: f64) -> Vec<f64> {
    let n = edges.len() - 1;
    assert!(n >= 2, "class_probabilities needs at least two classes");
    let distance = |i: usize| -> Option<f64> {
        let lo = if i == 0 { f64::NEG_INFINITY } else { edges[i] };
        let hi = if i == n - 1 {
            f64::INFINITY
        } else {
            edges[i + 1]
        };
        let empty = i > 0 && i < n - 1 && edges[i] >= edges[i + 1];
        (!empty).then(|| (lo - x).max(x - hi).max(0.0))
    };
    let d: Vec<Option<f64>> = (0..n).map(distance).collect();
    // Subtract the smallest distance so the largest weight is exp(0) = 1.
    let nearest = d.iter().flatten().fold(f64::INFINITY, |a, &b| a.min(b));
    let w: Vec<f64> = d
        .iter()
        .map(|di| di.map_or(0.0, |di| (-beta * (di - nearest)).exp()))
        .collect();
    let total: f64 = w.iter().sum();
    w.iter().map(|wi| wi / total).collect()
}

/// The class drawn from `probs` by the uniform `u` in [0, 1): the first class
/// whose cumulative probability exceeds `u` (inverse CDF). If rounding leaves
/// the total just below `u`, the last class with positive probability.
pub fn sample_class(probs: &[f64], u: f64) -> u32 {
    let mut cumulative = 0.0;
    for (i, &p) in probs.iter().enumerate() {
        cumulative += p;
        if u < cumulative {
            return i as u32;
        }
    }
    probs
        .iter()
        .rposition(|&p| p > 0.0)
        .expect("some class has positive probability") as u32
}

/// The class after a possible mistake, decided by the uniform `u` in [0, 1):
/// a mistake when `u < epsilon`; it moves the class one down when
/// `u < epsilon / 2` and one up otherwise, except in class 0 (always up) and
/// class n − 1 (always down). One uniform decides both, so raising ε only
/// adds mistakes to those a smaller ε made with the same draws.
pub fn apply_mistake(class: u32, n: u32, epsilon: f64, u: f64) -> u32 {
    assert!(n >= 2 && class < n);
    if u >= epsilon {
        class
    } else if class == 0 {
        1
    } else if class == n - 1 || u < epsilon / 2.0 {
        class - 1
    } else {
        class + 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bins::{class_of, equal_width_edges};

    fn assert_close(a: &[f64], b: &[f64]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-12, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn myopic_return_weights_the_end_most() {
        assert_eq!(myopic_return(&[1.0, 0.0, 0.0], 0.5), 0.25);
        assert_eq!(myopic_return(&[0.0, 1.0, 0.0], 0.5), 0.5);
        assert_eq!(myopic_return(&[0.0, 0.0, 1.0], 0.5), 1.0);
        assert_eq!(myopic_return(&[0.2, 0.4, 0.8], 0.5), 0.05 + 0.2 + 0.8);
        assert_eq!(discount_mass(3, 0.5), 1.75);
        assert_eq!(discount_mass(3, 0.5), myopic_return(&[1.0; 3], 0.5));
        // γ = 1: the plain sum, and the mass is the length.
        let r: Vec<f64> = (0..50).map(|t| (t as f64 * 0.37).sin().abs()).collect();
        assert_eq!(myopic_return(&r, 1.0), segment_return(&r));
        assert_eq!(discount_mass(50, 1.0), 50.0);
    }

    #[test]
    fn softmax_probabilities_match_hand_computed_values() {
        // Bins (−∞, 1], [1, 2], [2, ∞); x = 0.5 is in bin 0, 0.5 from bin 1
        // and 1.5 from bin 2. With β = 2: weights 1, e^−1, e^−3.
        let e = [0.0, 1.0, 2.0, 3.0];
        let z = 1.0 + (-1.0f64).exp() + (-3.0f64).exp();
        assert_close(
            &class_probabilities(0.5, &e, 2.0),
            &[1.0 / z, (-1.0f64).exp() / z, (-3.0f64).exp() / z],
        );
        // x = 1.25 is in bin 1, 0.25 from bin 0 and 0.75 from bin 2; β = 4.
        let z = (-1.0f64).exp() + 1.0 + (-3.0f64).exp();
        assert_close(
            &class_probabilities(1.25, &e, 4.0),
            &[(-1.0f64).exp() / z, 1.0 / z, (-3.0f64).exp() / z],
        );
        // On the edge at 1: bins 0 and 1 tie.
        let z = 2.0 + (-1.0f64).exp();
        assert_close(
            &class_probabilities(1.0, &e, 1.0),
            &[1.0 / z, 1.0 / z, (-1.0f64).exp() / z],
        );
    }

    #[test]
    fn outer_bins_are_open_ended() {
        // x = 10, far above the range [0, 3]: distances 9, 8, 0 from bins
        // (−∞, 1], [1, 2], [2, ∞). β = 0.5: weights e^−4.5, e^−4, 1.
        let e = [0.0, 1.0, 2.0, 3.0];
        let w = [(-4.5f64).exp(), (-4.0f64).exp(), 1.0];
        let z: f64 = w.iter().sum();
        assert_close(
            &class_probabilities(10.0, &e, 0.5),
            &[w[0] / z, w[1] / z, w[2] / z],
        );
    }

    #[test]
    fn zero_width_bins_get_no_probability() {
        // Tied calibrated edges 0, 0, 0, 5, 50: bins 1 and 2 are empty.
        let e = [0.0, 0.0, 0.0, 0.0, 5.0, 50.0];
        let p = class_probabilities(3.0, &e, 1.0);
        assert_eq!((p[1], p[2]), (0.0, 0.0));
        // Left: bin 0 at distance 3, bin 3 (holding 3) at 0, bin 4 at 2.
        let w = [(-3.0f64).exp(), 1.0, (-2.0f64).exp()];
        let z: f64 = w.iter().sum();
        assert_close(&p, &[w[0] / z, 0.0, 0.0, w[1] / z, w[2] / z]);
    }

    #[test]
    fn large_rationality_recovers_the_deterministic_class() {
        let e = equal_width_edges(0.0, 50.0, 5);
        for x in [0.0, 3.0, 17.5, 29.9, 30.1, 50.0, 70.0, -5.0] {
            let p = class_probabilities(x, &e, 1e3);
            let c = class_of(x, &e) as usize;
            assert!(p[c] > 1.0 - 1e-12, "x = {x}: {p:?}");
        }
    }

    #[test]
    fn sampling_inverts_the_cumulative_distribution() {
        let p = [0.2, 0.5, 0.3];
        assert_eq!(sample_class(&p, 0.0), 0);
        assert_eq!(sample_class(&p, 0.19), 0);
        assert_eq!(sample_class(&p, 0.2), 1);
        assert_eq!(sample_class(&p, 0.69), 1);
        assert_eq!(sample_class(&p, 0.71), 2);
        // A total rounded below u; a zero-probability last class is skipped.
        assert_eq!(
            sample_class(&[0.5, 0.5 - 1e-15, 0.0], 0.999_999_999_999_999_9),
            1
        );
    }

    #[test]
    fn mistakes_move_to_a_neighbour_inside_the_classes() {
        // No mistake at or above ε.
        assert_eq!(apply_mistake(2, 5, 0.1, 0.1), 2);
        assert_eq!(apply_mistake(2, 5, 0.0, 0.0), 2);
        // Interior: down below ε/2, up from ε/2 to ε.
        assert_eq!(apply_mistake(2, 5, 0.1, 0.04), 1);
        assert_eq!(apply_mistake(2, 5, 0.1, 0.06), 3);
        // Edges: the only neighbour, whatever u.
        assert_eq!(apply_mistake(0, 5, 0.1, 0.01), 1);
        assert_eq!(apply_mistake(0, 5, 0.1, 0.09), 1);
        assert_eq!(apply_mistake(4, 5, 0.1, 0.01), 3);
        assert_eq!(apply_mistake(4, 5, 0.1, 0.09), 3);
        // Two classes: a mistake swaps them.
        assert_eq!(apply_mistake(0, 2, 1.0, 0.7), 1);
        assert_eq!(apply_mistake(1, 2, 1.0, 0.7), 0);
    }
}
