//! `policy.json` in a run directory: the trained policy as the actors run it
//! (the flat parameter layout of `mlrl_actors::policy`: mean MLP, log-std,
//! observation mean and variance), with the value MLP and what built them.
//! The learner writes it at every evaluation and at the end, and
//! `policy_best.json` at each new best evaluation; `mlrl rollout --policy
//! RUN_DIR` reads either. JSON, so that any language can load it; f32
//! values round-trip exactly.

use crate::config::Activation;
use crate::{input_error, InputError};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The file name in a run directory: the policy of the last evaluation.
pub const POLICY_FILE: &str = "policy.json";
/// The policy of the evaluation with the highest mean return (after step
/// 0), as SB3's `EvalCallback` keeps its `best_model`.
pub const BEST_POLICY_FILE: &str = "policy_best.json";

/// A saved policy.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyFile {
    pub task: String,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub policy_hidden: Vec<usize>,
    pub value_hidden: Vec<usize>,
    pub activation: Activation,
    /// The learner's policy version (PPO iterations done).
    pub version: u64,
    /// Environment steps trained on.
    pub env_steps: u64,
    /// gSDE's resampling period when the policy explores with gSDE (its
    /// log-std is then a `[latent, A]` matrix); absent: the plain Gaussian.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gsde_sample_freq: Option<usize>,
    /// `GaussianPolicy::load_flat`'s layout.
    pub policy: Vec<f32>,
    /// `Mlp::load_flat`'s layout for the value MLP.
    pub value: Vec<f32>,
}

impl PolicyFile {
    /// Reads `path`; a missing or malformed file is an input error naming it.
    pub fn read(path: &Path) -> Result<PolicyFile, InputError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| input_error!("cannot read policy {}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| input_error!("policy {}: {e}", path.display()))
    }

    /// Writes it atomically (temporary file, fsync, rename).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string(self).expect("a policy serialises to JSON");
        crate::run_dir::write_atomic(path, text.as_bytes())
    }
}
