//! The learner: everything that turns rollouts and ratings into policy updates.
//!
//! A crate of its own because it will link libtorch (through tch), which the
//! actor and rater processes must not load (a CUDA build of torch and Mesa's
//! renderer have been seen to crash one process together).
//!
//! - [`gae`]: generalised advantage estimation, with time-limit truncation
//!   bootstrapped from the final observation's value.
//!
//! To come (issues 3–5): PPO in tch, the rating reward model, per-class
//! Gaussian statistics and the bounded KL push-away.

pub mod batch;
pub mod gae;
