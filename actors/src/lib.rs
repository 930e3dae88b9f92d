//! Rollout actors for mlrl.
//!
//! - [`mujoco`]: a small safe binding to MuJoCo 3.17's C API (libmujoco from the
//!   `mujoco==3.17.0` wheel), with dm_control's step and reset semantics.
//! - [`tasks`]: the six DeepMind Control tasks of the paper, faithful to
//!   dm_control 1.0.50, behind [`tasks::Env`].
//! - [`rewards`]: dm_control's `tolerance` reward shaping.
//!
//! Not here: the learner, the reward model, raters.

pub mod actor;
pub mod mujoco;
pub mod policy;
pub mod record;
pub mod render;
pub mod rewards;
pub mod tasks;

pub use tasks::{Env, EnvError, TaskRng, TASK_NAMES};
