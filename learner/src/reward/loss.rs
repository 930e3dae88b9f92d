//! The RbRL rating likelihood in libtorch: the port of [`crate::likelihood`]
//! (its module doc is the definition) that the reward model trains with.
//!
//! For: the differentiable loss of one minibatch of predicted segment returns
//! and the class distribution of segments under given bounds (entropy query
//! selection). Not for: the network, batching or early stopping.
//!
//! The minimum and maximum of the normalisation are taken at the first index
//! of the extreme value (as the reference does), so their gradient goes to
//! that one segment; the bounds are computed from the tensor's own normalised
//! values with [`likelihood::class_bounds`] and carry no gradient. Absent
//! classes are left out of the softmax. Works in the kind of its input
//! (`Float` when training, `Double` for the reference test).

use crate::likelihood::{self, Bounds};
use tch::{Kind, Tensor};

/// The loss of one minibatch with its accuracy and bounds.
#[derive(Debug)]
pub struct RatingLoss {
    /// Mean cross-entropy, a scalar with the graph of `pred_returns`.
    pub loss: Tensor,
    /// Fraction whose most probable class (ties to the lower) is the label.
    pub accuracy: f64,
    /// Per segment: whether its most probable class is its label.
    pub correct: Vec<bool>,
    pub bounds: Bounds,
}

/// The minibatch's mean cross-entropy (scalar tensor) of the predicted
/// segment returns `pred_returns` (shape `[B]`, B ≥ 1) against `classes`
/// (B labels in 0..n), with sharpness `k` and [`likelihood::DEFAULT_EPS`].
pub fn rating_loss(pred_returns: &Tensor, classes: &[u32], n: usize, k: f64) -> Tensor {
    rating_terms(pred_returns, classes, n, k).loss
}

/// [`rating_loss`] with the accuracy and the bounds.
///
/// Panics on an empty minibatch, a length mismatch or a label ≥ n (the
/// caller's [`super::RatedSet`] refuses those on entry).
pub fn rating_terms(pred_returns: &Tensor, classes: &[u32], n: usize, k: f64) -> RatingLoss {
    let b = classes.len();
    assert!(b > 0, "rating loss of an empty minibatch");
    assert_eq!(pred_returns.size(), [b as i64], "one prediction per label");
    let labels: Vec<usize> = classes.iter().map(|&c| c as usize).collect();
    assert!(labels.iter().all(|&c| c < n), "labels below n = {n}");

    let x = normalise(pred_returns, likelihood::DEFAULT_EPS);
    let xs = to_f64(&x);
    let bounds = likelihood::class_bounds(&xs, &labels, n);
    let present: Vec<usize> = (0..n).filter(|&i| bounds.present[i]).collect();
    let z = logits(&x, &bounds, &present, k);
    let slot_of = |c: usize| present.iter().position(|&i| i == c).unwrap() as i64;
    let slots: Vec<i64> = labels.iter().map(|&c| slot_of(c)).collect();
    let slots_t = Tensor::from_slice(&slots).view([b as i64, 1]);
    let loss = -z
        .log_softmax(-1, z.kind())
        .gather(1, &slots_t, false)
        .mean(z.kind());

    let zs = to_f64(&z.detach());
    let width = present.len();
    let correct: Vec<bool> = zs
        .chunks(width)
        .zip(&slots)
        .map(|(row, &slot)| {
            let best = (0..width).fold(0, |b, s| if row[s] > row[b] { s } else { b });
            best as i64 == slot
        })
        .collect();
    RatingLoss {
        loss,
        accuracy: correct.iter().filter(|&&c| c).count() as f64 / b as f64,
        correct,
        bounds,
    }
}

/// Min-max normalisation with the ε guard, differentiable:
/// (p − p[argmin]) / (p[argmax] − p[argmin]) when that range reaches `eps`,
/// else (p − p[argmin]) / eps. Arg-extremes are first indices.
pub fn normalise(p: &Tensor, eps: f64) -> Tensor {
    let v = to_f64(&p.detach());
    let (mut lo, mut hi) = (0, 0);
    for (j, &x) in v.iter().enumerate() {
        if x < v[lo] {
            lo = j;
        }
        if x > v[hi] {
            hi = j;
        }
    }
    let min = p.get(lo as i64);
    let shifted = p - &min;
    if v[hi] - v[lo] >= eps {
        shifted / (p.get(hi as i64) - &min)
    } else {
        shifted / eps
    }
}

/// Logits `[B, present]`: −k (x − R̄ᵢ)(x − R̄ᵢ₊₁) for the present classes.
fn logits(x: &Tensor, bounds: &Bounds, present: &[usize], k: f64) -> Tensor {
    let lo: Vec<f64> = present.iter().map(|&i| bounds.edges[i]).collect();
    let hi: Vec<f64> = present.iter().map(|&i| bounds.edges[i + 1]).collect();
    let kind = x.kind();
    let lo = Tensor::from_slice(&lo).to_kind(kind).view([1, -1]);
    let hi = Tensor::from_slice(&hi).to_kind(kind).view([1, -1]);
    let xc = x.view([-1, 1]);
    // The reference's order of operations, so that logits match bit for bit.
    (&xc - lo) * (-k) * (&xc - hi)
}

/// Class probabilities `[B, n]` of normalised returns `x` (shape `[B]`)
/// under `bounds` (from [`likelihood::class_bounds`] of some rated set):
/// the softmax of the logits over the present classes, 0 for absent ones.
pub fn class_probs(x: &Tensor, bounds: &Bounds, k: f64) -> Tensor {
    let n = bounds.present.len();
    let present: Vec<usize> = (0..n).filter(|&i| bounds.present[i]).collect();
    let q = logits(x, bounds, &present, k).softmax(-1, x.kind());
    let rows = x.size()[0];
    let out = Tensor::zeros([rows, n as i64], (x.kind(), x.device()));
    let idx: Vec<i64> = present.iter().map(|&i| i as i64).collect();
    out.index_copy(1, &Tensor::from_slice(&idx), &q)
}

/// A 1-D tensor's values as f64 (exact for Float and Double).
pub(crate) fn to_f64(t: &Tensor) -> Vec<f64> {
    Vec::<f64>::try_from(t.to_kind(Kind::Double).contiguous().view([-1])).expect("1-D tensor")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::likelihood::RatingParams;
    use mlrl_shared::seeding::{rng, Purpose};
    use rand::Rng as _;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() <= 1e-9 * a.abs().max(b.abs()).max(1e-300) || a == b
    }

    /// tch loss, accuracy, bounds and gradient against the f64 reference.
    fn check(p: &[f64], labels: &[u32], n: usize, k: f64) {
        let pt = Tensor::from_slice(p).set_requires_grad(true);
        let terms = rating_terms(&pt, labels, n, k);
        terms.loss.backward();
        let grad = to_f64(&pt.grad());
        let loss = terms.loss.double_value(&[]);
        let ls: Vec<usize> = labels.iter().map(|&c| c as usize).collect();
        let params = RatingParams {
            k,
            ..RatingParams::new(n)
        };
        let (want, want_grad) = likelihood::loss_and_grad(p, &ls, &params).unwrap();
        assert!(
            close(loss, want.loss),
            "loss {loss} vs {} for {p:?} {labels:?}",
            want.loss
        );
        assert_eq!(terms.accuracy, want.accuracy, "{p:?} {labels:?}");
        assert_eq!(terms.bounds, want.bounds);
        // Gradients may cancel to ~0; compare relative to the largest entry.
        let scale = want_grad.iter().fold(0f64, |m, g| m.max(g.abs()));
        for (g, w) in grad.iter().zip(&want_grad) {
            assert!(
                (g - w).abs() <= 1e-9 * scale.max(1e-300),
                "grad {grad:?} vs {want_grad:?} for {p:?} {labels:?}"
            );
        }
    }

    #[test]
    fn tch_loss_and_gradient_equal_the_f64_reference() {
        let mut r = rng(11, Purpose::Queries);
        for case in 0..300 {
            let n = 2 + r.gen_range(0..5);
            let b = 1 + r.gen_range(0..40);
            let scale = [1e-3, 1.0, 50.0][case % 3];
            let p: Vec<f64> = (0..b).map(|_| scale * r.gen_range(-1.0..1.0)).collect();
            // Every fourth case lacks one class (lowest, a middle one, top).
            let skip = if case % 4 == 0 {
                Some(case / 4 % n)
            } else {
                None
            };
            let labels: Vec<u32> = (0..b)
                .map(|_| loop {
                    let c = r.gen_range(0..n);
                    if Some(c) != skip || n == 1 {
                        break c as u32;
                    }
                })
                .collect();
            check(&p, &labels, n, [30.0, 5.0][case % 2]);
        }
    }

    #[test]
    fn tch_port_handles_absent_classes_ties_and_equal_predictions() {
        let p = [5.0, 1.0, 9.0, 3.0];
        check(&p, &[1, 1, 2, 2], 3, 30.0); // lowest absent
        check(&p, &[0, 0, 2, 2], 3, 30.0); // middle absent
        check(&p, &[0, 1, 1, 0], 3, 30.0); // top absent
        check(&p, &[3, 0, 3, 1], 5, 30.0); // two of five absent
        check(&p, &[1, 1, 1, 1], 3, 30.0); // one class: loss 0
        check(&[2.0; 4], &[0, 1, 2, 2], 3, 30.0); // all equal: range below ε
        check(&[2.0, 2.0 + 4e-7, 2.0, 2.0], &[0, 1, 2, 2], 3, 30.0);
        check(&[1.0, 3.0, 3.0, 1.0, 2.0], &[0, 2, 2, 0, 1], 3, 30.0); // tied extremes
        check(&[7.0], &[2], 4, 30.0); // a single segment
        let t = rating_terms(&Tensor::from_slice(&p), &[0, 1, 2, 0], 3, 30.0);
        assert_eq!(t.accuracy, 0.5); // the reference's hand-worked case
    }

    #[test]
    fn float_loss_agrees_with_double() {
        let p = [0.3f32, -1.2, 4.0, 2.5, 0.0, 3.3];
        let labels = [1, 0, 3, 2, 0, 3];
        let f = rating_loss(&Tensor::from_slice(&p), &labels, 4, 30.0).double_value(&[]);
        let pd: Vec<f64> = p.iter().map(|&v| v as f64).collect();
        let d = rating_loss(&Tensor::from_slice(&pd), &labels, 4, 30.0).double_value(&[]);
        assert!((f - d).abs() < 1e-5 * d.abs(), "{f} vs {d}");
    }

    #[test]
    fn class_probs_sum_to_one_split_at_a_bound_and_skip_absent_classes() {
        let bounds = Bounds {
            edges: vec![0.0, 0.25, 0.25, 0.6, 1.0],
            present: vec![true, false, true, true],
        };
        let x = Tensor::from_slice(&[0.25f64, 0.1, 0.8, 0.6]);
        let q = class_probs(&x, &bounds, 30.0);
        let rows: Vec<Vec<f64>> = (0..4).map(|j| to_f64(&q.get(j))).collect();
        for row in &rows {
            assert!((row.iter().sum::<f64>() - 1.0).abs() < 1e-12);
            assert_eq!(row[1], 0.0);
        }
        // On the bound 0.25 between classes 0 and 2 both logits are 0, the
        // last −30·0.35·0.75: q = (1, 0, 1, e^z) / (2 + e^z).
        let z: f64 = -30.0 * (0.25 - 0.6) * (0.25 - 1.0);
        let want = 1.0 / (2.0 + z.exp());
        assert!((rows[0][0] - want).abs() < 1e-12 && (rows[0][2] - want).abs() < 1e-12);
        assert!(rows[1][0] > 0.5 && rows[2][3] > 0.5);
    }
}
