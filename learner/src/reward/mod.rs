//! RbRL's reward model: what turns ratings into the per-step reward PPO
//! trains on, with query selection and PEBBLE's pre-training reward.
//!
//! - [`data`]: segments as f32 rows; [`RatedSet`], every rated segment so far.
//! - [`model`]: [`RewardModel`], an ensemble of MLPs r̂(s, a) ∈ [−1, 1]
//!   fitted to all ratings with the RbRL likelihood; PPO's reward is the
//!   ensemble mean ([`RewardModel::predict`]).
//! - [`loss`]: the likelihood in libtorch, a port of [`crate::likelihood`]
//!   (the specification), and the class distribution under given bounds.
//! - [`select`]: which candidates to query (uniform, ensemble disagreement,
//!   class entropy).
//! - [`pretrain`]: PEBBLE's k-NN state-entropy reward before the first query.
//!
//! Not here: cutting rollouts into segments ([`crate::segments`]), the rater,
//! or when rounds happen (the learner's loop).

pub mod data;
pub mod loss;
pub mod model;
pub mod pretrain;
pub mod select;

pub use data::{RatedSet, SegmentRows};
pub use loss::{class_probs, rating_loss, rating_terms};
pub use model::{FitStats, MemberFit, RewardModel};
pub use pretrain::StateEntropy;
pub use select::Selection;

#[cfg(test)]
mod tests;
