//! The RbRL rating likelihood (White et al. 2024, eqs. 3–4) of one minibatch
//! of rated segments, in f64, with its analytic gradient with respect to the
//! predicted segment returns: the reference that a libtorch implementation is
//! checked against.
//!
//! For: the loss, accuracy and class bounds of one minibatch, given the
//! reward model's predicted segment returns p_j and the ratings c_j ∈ 0..n.
//! Not for: the reward model itself, batching or early stopping.
//!
//! The steps (`docs/paper.md` §3):
//!
//! 1. Min-max normalise within the minibatch: x_j = (p_j − min p) / D with
//!    D = max(max p − min p, ε). With a range of at least ε this is exact
//!    min-max to [0, 1]; below it the guard keeps the division finite and
//!    x_j = (p_j − min p)/ε lies in [0, 1). When all predictions are equal,
//!    every x_j is 0 and the loss is ln(number of present classes) — the
//!    minibatch carries no ordering — while the gradient, scaled by 1/ε, is
//!    finite and points the right way (up for the top present class).
//! 2. Class bounds from the label proportions ([`class_bounds`]), held
//!    constant (no gradient): sort the x; the upper bound of a present class i
//!    is the sorted value at index (number of labels ≤ i) − 1, and the highest
//!    present class ends at 1; R̄₀ = 0.
//! 3. Logits z_ji = −k (x_j − R̄_i)(x_j − R̄_{i+1}), softmax cross-entropy with
//!    the label, mean over the minibatch.
//!
//! **Absent classes.** The prior implementation indexed −1 when the lowest
//! class was missing from a minibatch and gave a missing middle class a
//! zero-width interval that still took probability mass near its edge. Here a
//! class with no label in the minibatch takes no part in it: its interval
//! collapses onto the upper edge of the nearest present class below (0 if
//! none), and it is left out of the softmax (probability 0). The minibatch's
//! loss is then exactly the RbRL loss of the same minibatch with the absent
//! classes deleted and the others renumbered; since normalisation and bounds
//! are relative to the minibatch, an absent class carries no information the
//! present ones lack. Ties among the predictions may still give a present
//! class a zero width; that is the data, not a fault.
//!
//! **Accuracy** is the fraction with argmax_i Q_j(i) = c_j, ties going to the
//! lower class: the segment at a class's upper bound has equal logits (0) for
//! that class and the next, and the bound rule counts it in the lower one. A
//! minibatch with one present class has loss 0, gradient 0 and accuracy 1.

/// RbRL's sharpness k.
pub const DEFAULT_K: f64 = 30.0;
/// The range guard ε, in units of predicted return: below f32's resolution
/// of a segment return of order 10, so it only acts on ranges that are noise.
pub const DEFAULT_EPS: f64 = 1e-6;

/// The likelihood's constants.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RatingParams {
    /// Number of rating classes n (labels are 0..n).
    pub classes: usize,
    pub k: f64,
    pub eps: f64,
}

impl RatingParams {
    /// n classes with RbRL's k and the default ε.
    pub fn new(classes: usize) -> RatingParams {
        RatingParams {
            classes,
            k: DEFAULT_K,
            eps: DEFAULT_EPS,
        }
    }
}

/// Class intervals of one minibatch: class i is [`edges[i]`, `edges[i + 1]`].
#[derive(Clone, Debug, PartialEq)]
pub struct Bounds {
    /// n + 1 non-decreasing edges, `edges[0] = 0`, `edges[n] = 1`.
    pub edges: Vec<f64>,
    /// n flags: whether the class has a label in the minibatch.
    pub present: Vec<bool>,
}

/// The named terms of one minibatch.
#[derive(Clone, Debug, PartialEq)]
pub struct RatingTerms {
    /// Mean cross-entropy −ln Q_j(c_j).
    pub loss: f64,
    /// Fraction of segments whose most probable class is their label.
    pub accuracy: f64,
    /// The normalised returns x_j, one per segment.
    pub normalised: Vec<f64>,
    pub bounds: Bounds,
}

/// The minibatch's loss, accuracy and bounds. `predicted` and `labels` have
/// one entry per rated segment, at least one.
pub fn loss(
    predicted: &[f64],
    labels: &[usize],
    params: &RatingParams,
) -> Result<RatingTerms, String> {
    loss_and_grad(predicted, labels, params).map(|(terms, _)| terms)
}

/// [`loss`] and d loss / d p_j for each segment, through the normalisation
/// (including its min and max), with the bounds held constant.
pub fn loss_and_grad(
    predicted: &[f64],
    labels: &[usize],
    params: &RatingParams,
) -> Result<(RatingTerms, Vec<f64>), String> {
    validate(predicted, labels, params)?;
    let x = normalise(predicted, params.eps).values;
    let bounds = class_bounds(&x, labels, params.classes);
    let (loss, accuracy, grad) = with_bounds(predicted, labels, &bounds, params);
    let terms = RatingTerms {
        loss,
        accuracy,
        normalised: x,
        bounds,
    };
    Ok((terms, grad))
}

fn validate(predicted: &[f64], labels: &[usize], params: &RatingParams) -> Result<(), String> {
    let RatingParams { classes, k, eps } = *params;
    if classes == 0 {
        return Err("rating classes: got 0, expected at least 1".into());
    }
    if !(k.is_finite() && k > 0.0) {
        return Err(format!("rating k: got {k}, expected a finite k > 0"));
    }
    if !(eps.is_finite() && eps > 0.0) {
        return Err(format!("rating eps: got {eps}, expected a finite eps > 0"));
    }
    if predicted.is_empty() || predicted.len() != labels.len() {
        return Err(format!(
            "rating minibatch: {} predictions and {} labels, expected as many, at least one",
            predicted.len(),
            labels.len()
        ));
    }
    if let Some(j) = predicted.iter().position(|p| !p.is_finite()) {
        return Err(format!("predicted return {j} is {}", predicted[j]));
    }
    if let Some(j) = labels.iter().position(|&c| c >= classes) {
        return Err(format!("label {j} is {}, expected 0..{classes}", labels[j]));
    }
    Ok(())
}

/// Min-max normalisation with the ε guard, and what its derivative needs.
#[derive(Clone, Debug, PartialEq)]
pub struct Normalised {
    pub values: Vec<f64>,
    /// First index of the minimum and of the maximum.
    pub argmin: usize,
    pub argmax: usize,
    /// max(range, ε).
    pub denominator: f64,
    /// Whether the range reached ε (then the denominator is the range and
    /// depends on the max and min).
    pub full_range: bool,
}

/// x_j = (p_j − min p) / max(max p − min p, ε); `p` non-empty.
pub fn normalise(p: &[f64], eps: f64) -> Normalised {
    let (mut argmin, mut argmax) = (0, 0);
    for (j, &v) in p.iter().enumerate() {
        if v < p[argmin] {
            argmin = j;
        }
        if v > p[argmax] {
            argmax = j;
        }
    }
    let range = p[argmax] - p[argmin];
    let full_range = range >= eps;
    let denominator = if full_range { range } else { eps };
    Normalised {
        values: p.iter().map(|v| (v - p[argmin]) / denominator).collect(),
        argmin,
        argmax,
        denominator,
        full_range,
    }
}

/// The class intervals from the normalised returns `x` and the labels (see
/// the module doc); `labels` non-empty and below `classes`.
pub fn class_bounds(x: &[f64], labels: &[usize], classes: usize) -> Bounds {
    let mut sorted = x.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mut counts = vec![0usize; classes];
    for &c in labels {
        counts[c] += 1;
    }
    let present: Vec<bool> = counts.iter().map(|&m| m > 0).collect();
    let top = present.iter().rposition(|&p| p).expect("labels non-empty");
    let mut edges = vec![0.0; classes + 1];
    let mut at_or_below = 0;
    for i in 0..classes {
        at_or_below += counts[i];
        edges[i + 1] = if i >= top {
            1.0
        } else if present[i] {
            sorted[at_or_below - 1]
        } else {
            edges[i]
        };
    }
    Bounds { edges, present }
}

/// Loss, accuracy and gradient of `p` with `bounds` given (frozen).
fn with_bounds(
    p: &[f64],
    labels: &[usize],
    bounds: &Bounds,
    params: &RatingParams,
) -> (f64, f64, Vec<f64>) {
    let n_seg = p.len() as f64;
    let norm = normalise(p, params.eps);
    let present: Vec<usize> = (0..params.classes).filter(|&i| bounds.present[i]).collect();
    let (mut total, mut correct) = (0.0, 0usize);
    let mut z = vec![0.0; present.len()];
    let mut dz = vec![0.0; present.len()];
    // g_j = d loss / d x_j.
    let mut g = vec![0.0; p.len()];
    for (j, (&x, &label)) in norm.values.iter().zip(labels).enumerate() {
        for (slot, &i) in present.iter().enumerate() {
            let (lo, hi) = (bounds.edges[i], bounds.edges[i + 1]);
            z[slot] = -params.k * (x - lo) * (x - hi);
            dz[slot] = -params.k * (2.0 * x - lo - hi);
        }
        let label_slot = present
            .iter()
            .position(|&i| i == label)
            .expect("labels are present");
        // First slot of the largest logit: ties go to the lower class.
        let best = (0..z.len()).fold(0, |b, s| if z[s] > z[b] { s } else { b });
        correct += usize::from(best == label_slot);
        let max = z[best];
        let sum: f64 = z.iter().map(|zi| (zi - max).exp()).sum();
        let log_sum_exp = max + sum.ln();
        total += log_sum_exp - z[label_slot];
        let expected_dz: f64 = z
            .iter()
            .zip(&dz)
            .map(|(zi, dzi)| (zi - log_sum_exp).exp() * dzi)
            .sum();
        g[j] = (expected_dz - dz[label_slot]) / n_seg;
    }
    // x_j = (p_j − p_a)/D with D = p_b − p_a on the full range, else ε:
    // d loss/d p_m = (g_m − [m = a](G − H) − [m = b] H)/D with G = Σ g_j and
    // H = Σ g_j x_j (H only where D depends on p).
    let big_g: f64 = g.iter().sum();
    let h = if norm.full_range {
        g.iter().zip(&norm.values).map(|(gj, xj)| gj * xj).sum()
    } else {
        0.0
    };
    let mut grad: Vec<f64> = g.iter().map(|gj| gj / norm.denominator).collect();
    grad[norm.argmin] -= (big_g - h) / norm.denominator;
    grad[norm.argmax] -= h / norm.denominator;
    (total / n_seg, correct as f64 / n_seg, grad)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    /// SplitMix64: the tests' own small generator (this crate does not
    /// depend on rand).
    struct Mix(u64);
    impl Mix {
        fn unit(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
        fn below(&mut self, n: usize) -> usize {
            (self.unit() * n as f64) as usize
        }
    }

    #[test]
    fn four_segments_three_classes_by_hand() {
        // p = [5, 1, 9, 3]: min 1, range 8, x = [0.5, 0, 1, 0.25].
        // labels [0, 1, 2, 0]: 2 labels ≤ 0, 3 ≤ 1; sorted x = [0, .25, .5, 1],
        // so R̄ = [0, sorted[1], sorted[2], 1] = [0, 0.25, 0.5, 1].
        // z_i = −30 (x − R̄_i)(x − R̄_{i+1}) for classes 0, 1, 2:
        //   x = 0.5  (label 0): (−3.75, 0, 0)      → predicts 1 (tie → lower), wrong
        //   x = 0    (label 1): (0, −3.75, −15)    → predicts 0, wrong
        //   x = 1    (label 2): (−22.5, −11.25, 0) → predicts 2, right
        //   x = 0.25 (label 0): (0, 0, −5.625)     → predicts 0 (tie → lower), right
        // −ln Q(label) = ln Σ e^z − z_label:
        let e = f64::exp;
        let want = [
            (e(-3.75) + 2.0).ln() + 3.75,
            (1.0 + e(-3.75) + e(-15.0)).ln() + 3.75,
            (e(-22.5) + e(-11.25) + 1.0).ln(),
            (2.0 + e(-5.625)).ln(),
        ];
        let t = loss(&[5.0, 1.0, 9.0, 3.0], &[0, 1, 2, 0], &RatingParams::new(3)).unwrap();
        assert_eq!(t.normalised, [0.5, 0.0, 1.0, 0.25]);
        assert_eq!(t.bounds.edges, [0.0, 0.25, 0.5, 1.0]);
        assert_eq!(t.bounds.present, [true; 3]);
        assert!(
            close(t.loss, want.iter().sum::<f64>() / 4.0, 1e-14),
            "{}",
            t.loss
        );
        assert_eq!(t.accuracy, 0.5);
    }

    /// Central differences of the loss with the bounds of `p` frozen.
    fn check_gradient(p: &[f64], labels: &[usize], params: &RatingParams, h: f64, tol: f64) {
        let (terms, grad) = loss_and_grad(p, labels, params).unwrap();
        let frozen = |q: &[f64]| with_bounds(q, labels, &terms.bounds, params).0;
        for m in 0..p.len() {
            let (mut up, mut down) = (p.to_vec(), p.to_vec());
            up[m] += h;
            down[m] -= h;
            let fd = (frozen(&up) - frozen(&down)) / (2.0 * h);
            assert!(
                (fd - grad[m]).abs() <= tol * (1.0 + grad[m].abs()),
                "d/dp_{m}: analytic {} vs central difference {fd}; p {p:?} labels {labels:?}",
                grad[m]
            );
        }
    }

    #[test]
    fn gradient_matches_central_differences_with_bounds_frozen() {
        let mut rng = Mix(7);
        for _ in 0..200 {
            let classes = 2 + rng.below(5);
            let len = 2 + rng.below(23);
            let p: Vec<f64> = (0..len).map(|_| 20.0 * rng.unit() - 10.0).collect();
            let labels: Vec<usize> = (0..len).map(|_| rng.below(classes)).collect();
            let params = RatingParams::new(classes);
            check_gradient(&p, &labels, &params, 1e-5, 1e-6);
            // Normalisation makes the loss shift-invariant: Σ_j d/dp_j = 0.
            let (_, grad) = loss_and_grad(&p, &labels, &params).unwrap();
            let scale: f64 = grad.iter().map(|g| g.abs()).sum();
            assert!(grad.iter().sum::<f64>().abs() <= 1e-12 * (1.0 + scale));
        }
        // Ranges below ε: the denominator is ε and does not depend on p.
        for _ in 0..50 {
            let p: Vec<f64> = (0..6).map(|_| 5e-7 * rng.unit()).collect();
            let labels: Vec<usize> = (0..6).map(|_| rng.below(3)).collect();
            let params = RatingParams::new(3);
            assert!(!normalise(&p, params.eps).full_range);
            check_gradient(&p, &labels, &params, 1e-11, 1e-5);
        }
    }

    /// The loss and gradient of `labels` over `classes` equal those of
    /// `renumbered` over `fewer` classes (absent classes deleted).
    fn same_as_without_absent(
        labels: &[usize],
        classes: usize,
        renumbered: &[usize],
        fewer: usize,
    ) {
        let p = [5.0, 1.0, 9.0, 3.0];
        let (a, ga) = loss_and_grad(&p, labels, &RatingParams::new(classes)).unwrap();
        let (b, gb) = loss_and_grad(&p, renumbered, &RatingParams::new(fewer)).unwrap();
        assert!(
            a.loss.is_finite() && close(a.loss, b.loss, 1e-14),
            "{a:?} {b:?}"
        );
        assert_eq!(a.accuracy, b.accuracy);
        for (x, y) in ga.iter().zip(&gb) {
            assert!(x.is_finite() && close(*x, *y, 1e-14), "{ga:?} {gb:?}");
        }
    }

    #[test]
    fn absent_classes_collapse_onto_a_neighbours_edge_and_get_no_mass() {
        // x = [0.5, 0, 1, 0.25], sorted [0, .25, .5, 1].
        let bounds = |labels: &[usize], classes| {
            let t = loss(&[5.0, 1.0, 9.0, 3.0], labels, &RatingParams::new(classes)).unwrap();
            (t.bounds.edges, t.bounds.present)
        };
        // Lowest class absent: [0, 0] (the prior indexed −1 and got 1 here).
        let (edges, present) = bounds(&[1, 1, 2, 2], 3);
        assert_eq!(edges, [0.0, 0.0, 0.25, 1.0]);
        assert_eq!(present, [false, true, true]);
        same_as_without_absent(&[1, 1, 2, 2], 3, &[0, 0, 1, 1], 2);
        // Middle class absent: collapsed onto class 0's upper edge.
        let (edges, present) = bounds(&[0, 0, 2, 2], 3);
        assert_eq!(edges, [0.0, 0.25, 0.25, 1.0]);
        assert_eq!(present, [true, false, true]);
        same_as_without_absent(&[0, 0, 2, 2], 3, &[0, 0, 1, 1], 2);
        // Top class absent: the highest present class ends at 1.
        assert_eq!(bounds(&[0, 1, 1, 0], 3).0, [0.0, 0.25, 1.0, 1.0]);
        same_as_without_absent(&[0, 1, 1, 0], 3, &[0, 1, 1, 0], 2);
        // Two of five absent, labels unsorted.
        same_as_without_absent(&[3, 0, 3, 1], 5, &[2, 0, 2, 1], 3);
    }

    #[test]
    fn a_single_class_is_certain_and_all_equal_predictions_are_uniform() {
        let (t, grad) = loss_and_grad(&[5.0, 1.0, 9.0], &[1, 1, 1], &RatingParams::new(3)).unwrap();
        assert_eq!((t.loss, t.accuracy), (0.0, 1.0));
        assert_eq!(grad, [0.0; 3]);
        assert_eq!(t.bounds.edges, [0.0, 0.0, 1.0, 1.0]);

        // All x = 0; R̄ = [0, 0, 0, 1]; every logit is 0: Q uniform over 3.
        let params = RatingParams::new(3);
        let (t, grad) = loss_and_grad(&[2.0; 4], &[0, 1, 2, 2], &params).unwrap();
        assert_eq!(t.normalised, [0.0; 4]);
        assert_eq!(t.bounds.edges, [0.0, 0.0, 0.0, 1.0]);
        assert!(close(t.loss, 3f64.ln(), 1e-15));
        assert_eq!(t.accuracy, 0.25); // ties go to class 0
                                      // dz_i/dx = k (R̄_i + R̄_{i+1}) = (0, 0, k), so g_j = (k/3 − k[c_j = 2])/4
                                      // and d/dp_m = (g_m − [m = 0] Σ g)/ε with Σ g = −k/6: the top class is
                                      // pushed up, the others down, finitely.
        let (k, eps) = (params.k, params.eps);
        let want = [
            k / 4.0 / eps,
            k / 12.0 / eps,
            -k / 6.0 / eps,
            -k / 6.0 / eps,
        ];
        for (g, w) in grad.iter().zip(want) {
            assert!(close(*g, w, 1e-12), "{grad:?} vs {want:?}");
        }
    }

    #[test]
    fn accuracy_counts_the_most_probable_class_with_boundary_ties_going_down() {
        let p: Vec<f64> = (1..=8).map(f64::from).collect();
        let params = RatingParams::new(3);
        // Ranked as labelled; x = 2/7 and 4/7 sit on bounds and count as right.
        let t = loss(&p, &[0, 0, 0, 1, 1, 2, 2, 2], &params).unwrap();
        assert_eq!(t.accuracy, 1.0);
        // Reversed: only x = 3/7 and 4/7 (label 1, bounds 2/7 and 4/7) right.
        let r = loss(&p, &[2, 2, 2, 1, 1, 0, 0, 0], &params).unwrap();
        assert_eq!(r.accuracy, 0.25);
        assert!(r.loss > t.loss);
    }

    #[test]
    fn bad_inputs_are_refused_with_the_field() {
        let p = RatingParams::new(3);
        let err = |x: &[f64], c: &[usize], p: &RatingParams| loss(x, c, p).unwrap_err();
        assert!(err(&[1.0], &[3], &p).contains("label 0 is 3"));
        assert!(err(&[1.0, 2.0], &[0], &p).contains("2 predictions and 1 labels"));
        assert!(err(&[], &[], &p).contains("at least one"));
        assert!(err(&[f64::NAN], &[0], &p).contains("predicted return 0 is NaN"));
        assert!(err(&[1.0], &[0], &RatingParams { k: 0.0, ..p }).contains("rating k"));
        assert!(err(&[1.0], &[0], &RatingParams { eps: 0.0, ..p }).contains("eps"));
        assert!(err(&[1.0], &[0], &RatingParams::new(0)).contains("classes"));
    }
}
