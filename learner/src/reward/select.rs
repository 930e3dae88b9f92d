//! Query selection: which candidate segments are sent for rating.
//!
//! Pure and seeded: the same model, candidates and generator give the same
//! choice. Each returns the chosen candidate indices, best first, with their
//! scores (for metrics).
//!
//! - [`uniform`]: m distinct candidates uniformly at random (scores 0). Also
//!   what draws the `candidates_factor · m` candidates the other two score.
//! - [`disagreement`] (the prior implementation's): the m largest ensemble
//!   standard deviations of the predicted segment return.
//! - [`entropy`]: the m largest entropies of the ensemble's predicted rating
//!   class. An unrated segment has no minibatch of its own, so each member
//!   places it on the scale of the rated set: its predicted return is
//!   normalised with the min and max of that member's predictions over all
//!   rated segments, and the class bounds are [`likelihood::class_bounds`] of
//!   those normalised predictions and the ratings (absent classes get no
//!   mass). The class distribution is the members' mean of the likelihood's
//!   softmax; its entropy is highest near a class bound and where members
//!   disagree. With no rated segment yet, the candidates' own min-max and n
//!   equal-width classes stand in.
//!
//! Ties in score go to the lower candidate index.

use super::data::{RatedSet, SegmentRows};
use super::loss::{class_probs, to_f64};
use super::model::RewardModel;
use crate::likelihood::{self, Bounds};
use mlrl_shared::seeding::Rng;
use tch::{Device, Kind, Tensor};

/// Chosen candidates, best first, and their scores.
#[derive(Clone, Debug, PartialEq)]
pub struct Selection {
    pub indices: Vec<usize>,
    pub scores: Vec<f64>,
}

/// min(m, candidates) distinct indices of 0..candidates, uniformly.
pub fn uniform(candidates: usize, m: usize, rng: &mut Rng) -> Selection {
    let m = m.min(candidates);
    let indices = rand::seq::index::sample(rng, candidates, m).into_vec();
    Selection {
        scores: vec![0.0; m],
        indices,
    }
}

/// The min(m, len) candidates with the largest ensemble std of the
/// predicted segment return.
pub fn disagreement(model: &RewardModel, candidates: &SegmentRows, m: usize) -> Selection {
    top(&disagreement_scores(&model.member_returns(candidates)), m)
}

/// The min(m, len) candidates with the largest entropy of the predicted
/// rating class (see the module doc for the bounds).
pub fn entropy(
    model: &RewardModel,
    rated: &RatedSet,
    candidates: &SegmentRows,
    m: usize,
) -> Selection {
    let cand = model.member_returns(candidates);
    let rated_returns = model.member_returns(rated.rows());
    let scores = entropy_scores(
        &cand,
        &rated_returns,
        rated.classes(),
        model.classes(),
        model.sharpness(),
    );
    top(&scores, m)
}

/// Population std over members of each segment's return, from
/// `member_returns[member][segment]`.
pub fn disagreement_scores(member_returns: &[Vec<f64>]) -> Vec<f64> {
    let e = member_returns.len() as f64;
    let len = member_returns.first().map_or(0, Vec::len);
    (0..len)
        .map(|j| {
            let mean = member_returns.iter().map(|r| r[j]).sum::<f64>() / e;
            let var = member_returns
                .iter()
                .map(|r| (r[j] - mean).powi(2))
                .sum::<f64>()
                / e;
            var.sqrt()
        })
        .collect()
}

/// Entropy (nats) of each candidate's class distribution, the members' mean
/// of the likelihood's softmax: `candidates[member][segment]` and
/// `rated[member][segment]` are predicted returns, `labels` the rated
/// segments' classes (n classes, sharpness k). `rated` empty (no member has
/// a rated segment): the candidates' own scale and equal-width classes.
pub fn entropy_scores(
    candidates: &[Vec<f64>],
    rated: &[Vec<f64>],
    labels: &[u32],
    n: usize,
    k: f64,
) -> Vec<f64> {
    let len = candidates.first().map_or(0, Vec::len);
    if len == 0 {
        return Vec::new();
    }
    let labels: Vec<usize> = labels.iter().map(|&c| c as usize).collect();
    let mut mean = Tensor::zeros([len as i64, n as i64], (Kind::Double, Device::Cpu));
    for (member, returns) in candidates.iter().enumerate() {
        let have_rated = rated.get(member).is_some_and(|r| !r.is_empty());
        let (scale_from, bounds) = if have_rated {
            let r = &rated[member];
            let x = likelihood::normalise(r, likelihood::DEFAULT_EPS).values;
            (r, likelihood::class_bounds(&x, &labels, n))
        } else {
            (returns, equal_width(n))
        };
        let norm = likelihood::normalise(scale_from, likelihood::DEFAULT_EPS);
        let min = scale_from[norm.argmin];
        let x: Vec<f64> = returns
            .iter()
            .map(|p| (p - min) / norm.denominator)
            .collect();
        mean += class_probs(&Tensor::from_slice(&x), &bounds, k);
    }
    let q = mean / candidates.len() as f64;
    let h = -(&q * q.clamp_min(1e-300).log()).sum_dim_intlist(1i64, false, Kind::Double);
    to_f64(&h)
}

fn equal_width(n: usize) -> Bounds {
    Bounds {
        edges: (0..=n).map(|i| i as f64 / n as f64).collect(),
        present: vec![true; n],
    }
}

/// The min(m, len) largest scores, descending, ties to the lower index.
pub fn top(scores: &[f64], m: usize) -> Selection {
    let mut order: Vec<usize> = (0..scores.len()).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    order.truncate(m);
    Selection {
        scores: order.iter().map(|&j| scores[j]).collect(),
        indices: order,
    }
}
