//! RbRL-KL's push-away term: the bounded KL between each low-rated class's
//! state-action Gaussian `Dᵢ` and the current policy's `Dπ`, as a
//! differentiable loss term for the PPO update (the paper's contribution).
//!
//! ```text
//! push (default): loss = −coef · Σᵢ ωᵢ · B(KL(Dᵢ ‖ Dπ))      i over present non-top classes
//! pull (ablation): loss = +coef · Σᵢ ωᵢ · B(KL(Dᵢ ‖ Dπ))     (the paper's printed sign)
//! ```
//!
//! The PPO loss is minimised, so `push` raises each KL up to the bound: `docs/paper.md`
//! §1.2 (the printed sign pulls towards the low classes; the text says push),
//! §1.1 (the corrected closed form, [`divergence::kl`]), §1.3 (the push must
//! be bounded: shrinking Σπ sends the KL to infinity), §1.4 (the Gaussians
//! are over per-step concat(s, a) rows; the policy's actions are drawn from
//! πθ so the gradient reaches θ).
//!
//! **The bound B, default `hinge` at 2 nats per dimension of the rows**
//! (`[kl] bound`, `target`, `target_unit`; tuned in `docs/results/kl/`):
//! `min(KL, target)`. Below the target it passes the paper's gradient
//! unchanged; at and above it, none — a class the policy is already past
//! the target from exerts no force, and the term can never be lowered below
//! `−coef·Σω·target` however narrow Σπ gets. `tanh` would damp the gradient
//! everywhere (to 42% at the target) and never stop pushing, so it still
//! rewards shrinking Σπ without end, only slowly; `clip` is the hinge with a
//! floor at 0; `none` is the unbounded ablation. Note that the cheapest way
//! for πθ to raise `KL(Dᵢ‖Dπ)` is to narrow its action distribution where
//! `Dᵢ` has mass; the target is what limits that, so keep it moderate.
//! A KL between Gaussians grows with their dimension (quadruped-walk's
//! 90-dimensional rows sit at 98–152 nats, past a 10-nat hinge: `kl_active`
//! 0.00), so `target_unit = "nats_per_dim"` (the default) scales the target
//! with it.
//!
//! Parts: [`classes`] (the class moments as ratings arrive, and the class
//! Gaussians), [`policy`] (`Dπ` from a minibatch), [`divergence`] (KL in
//! libtorch, the bounds), [`grad`] (the term and its gradient by hand, for
//! the faer update). Not here: the PPO loss itself, the reward model.

pub mod classes;
pub mod divergence;
pub mod grad;
pub mod policy;

#[cfg(test)]
mod tests;

pub use classes::{ClassGaussians, ClassStats};
pub use divergence::TorchGaussian;
pub use policy::PolicyBatch;

use anyhow::{ensure, Result};
use mlrl_shared::config::{KlBound, KlConfig, KlDirection, KlTargetUnit};
use tch::{Kind, Tensor};

/// The term's settings, from `[kl]` and the number of rating classes.
#[derive(Clone, Debug, PartialEq)]
pub struct KlPush {
    /// ω for classes 0 .. n−2, lowest first.
    pub weights: Vec<f64>,
    pub coef: f64,
    pub bound: KlBound,
    /// In nats (`[kl] target_unit` applied).
    pub target: f64,
    pub direction: KlDirection,
    /// Ridge on both sides' covariances, in the standardised space.
    pub ridge: f64,
}

/// One minibatch's KL term: the loss to add to the PPO loss, and what to log.
#[derive(Debug)]
pub struct KlTerms {
    /// `∓coef·Σ ωᵢ B(KLᵢ)`, a scalar in the kind of the policy mean, with grad.
    pub loss: Tensor,
    /// `KL(Dᵢ‖Dπ)` (unbounded, nats) for each non-top class; None: absent.
    pub per_class: Vec<Option<f64>>,
    /// The value of `loss`.
    pub term: f64,
    /// The share of present classes whose bound is not saturated (0 if none present).
    pub active_fraction: f64,
}

impl KlTerms {
    /// `kl_class_{i}` (NaN when class i is absent), `kl_term`, `kl_active`.
    pub fn scalars(&self) -> Vec<(String, f64)> {
        let mut out: Vec<(String, f64)> = self
            .per_class
            .iter()
            .enumerate()
            .map(|(i, v)| (format!("kl_class_{i}"), v.unwrap_or(f64::NAN)))
            .collect();
        out.push(("kl_term".into(), self.term));
        out.push(("kl_active".into(), self.active_fraction));
        out
    }
}

impl KlPush {
    /// From the config: ω = `cfg.weights(classes)` (the paper's by default);
    /// the target in nats for rows of dimension `dim` (observation + action).
    pub fn new(cfg: &KlConfig, classes: u32, dim: usize) -> Self {
        KlPush {
            weights: cfg.weights(classes),
            coef: cfg.coef,
            bound: cfg.bound,
            target: match cfg.target_unit {
                KlTargetUnit::Nats => cfg.target,
                KlTargetUnit::NatsPerDim => cfg.target * dim as f64,
            },
            direction: cfg.direction,
            ridge: cfg.ridge,
        }
    }

    /// The term for one minibatch: draws the policy's actions (ε from
    /// libtorch's generator), builds `Dπ` ([`policy`]) and compares it with
    /// `classes` (from [`ClassStats::gaussians`] with the same normaliser and
    /// `upto = weights.len()`).
    pub fn terms(&self, classes: &ClassGaussians, batch: &PolicyBatch) -> Result<KlTerms> {
        let x = policy::policy_rows(batch);
        let k = x.size()[1];
        if let Some(g) = classes.gaussians.first() {
            ensure!(
                g.dim() as i64 == k,
                "policy rows have dimension {k}, class Gaussians {}",
                g.dim()
            );
        }
        let pi = policy::rows_gaussian(&x, self.ridge);
        Ok(self.terms_against(classes, &pi, batch.mean.kind()))
    }

    /// The term against a given policy Gaussian `pi` (Double); `kind` is the
    /// kind of the returned loss.
    pub fn terms_against(
        &self,
        classes: &ClassGaussians,
        pi: &TorchGaussian,
        kind: Kind,
    ) -> KlTerms {
        let n = self.weights.len();
        let mut per_class = vec![None; n];
        let present: Vec<usize> = classes.present.iter().copied().filter(|&c| c < n).collect();
        if present.is_empty() {
            return KlTerms {
                loss: Tensor::from(0.0f64)
                    .to_kind(kind)
                    .to_device(pi.mean.device()),
                per_class,
                term: 0.0,
                active_fraction: 0.0,
            };
        }
        let rows = Tensor::from_slice(
            &present
                .iter()
                .map(|&c| classes.present.iter().position(|&p| p == c).unwrap() as i64)
                .collect::<Vec<_>>(),
        );
        let dev = pi.mean.device();
        let d = TorchGaussian {
            mean: classes.mean.index_select(0, &rows).to_device(dev),
            chol: classes.chol.index_select(0, &rows).to_device(dev),
            log_det: classes.log_det.index_select(0, &rows).to_device(dev),
        };
        let kl = divergence::kl(&d, pi); // [C]
        let values: Vec<f64> = Vec::try_from(kl.detach().to_device(tch::Device::Cpu)).unwrap();
        let w: Vec<f64> = present.iter().map(|&c| self.weights[c]).collect();
        let w = Tensor::from_slice(&w).to_device(dev);
        let sign = match self.direction {
            KlDirection::Push => -1.0,
            KlDirection::Pull => 1.0,
        };
        let bounded = divergence::bound(&kl, self.bound, self.target);
        let loss = (bounded * w).sum(Kind::Double) * (sign * self.coef);
        let mut active = 0usize;
        for (&c, &v) in present.iter().zip(&values) {
            per_class[c] = Some(v);
            if !divergence::saturated(v, self.bound, self.target) {
                active += 1;
            }
        }
        KlTerms {
            term: loss.double_value(&[]),
            loss: loss.to_kind(kind),
            per_class,
            active_fraction: active as f64 / present.len() as f64,
        }
    }
}
