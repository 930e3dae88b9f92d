//! The learner: everything that turns rollouts and ratings into policy updates.
//!
//! A crate of its own because it will link libtorch (through tch), which the
//! actor and rater processes must not load (a CUDA build of torch and Mesa's
//! renderer have been seen to crash one process together).
//!
//! - [`batch`]: one PPO iteration's batch from the actors' chunks, in the fixed
//!   order actor → environment → step.
//! - [`gae`]: generalised advantage estimation, with time-limit truncation
//!   bootstrapped from the final observation's value.
//! - [`segments`]: cutting rollout chunks into fixed-length segments that stay
//!   inside one episode, and the bounded pool of unrated candidates.
//! - [`likelihood`]: the RbRL rating likelihood of one minibatch (reference,
//!   f64) with its analytic gradient.
//! - [`stats`]: f64 statistics — per-class moments, regularised covariances,
//!   the closed-form Gaussian KL, and the observation normaliser's running
//!   mean and variance.
//!
//! - [`ppo`]: PPO in tch with Stable-Baselines3's semantics.
//! - [`reward`]: the rating reward model (an ensemble trained with the RbRL
//!   likelihood), query selection and PEBBLE's pre-training reward.
//! - [`kl`]: RbRL-KL's class statistics and the bounded push-away term.
//! - [`engine`]: the learner process's loop (actors, ratings, updates,
//!   evaluation, checkpoints), which calls all of the above.

mod adam;
pub mod batch;
pub mod engine;
pub mod gae;
pub mod kl;
pub mod likelihood;
pub mod ppo;
pub mod reward;
pub mod segments;
pub mod stats;

/// Tests that seed or draw from libtorch's one global generator hold this,
/// so that tests on other threads do not draw in between.
#[cfg(test)]
pub(crate) static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());
