//! The typed run configuration: `configs/*.toml`, read by [`Config::load`].
//!
//! ```toml
//! base = "base.toml"          # inherit from this file (relative to this one)
//! [run]
//! task = "walker-walk"
//! [ppo]
//! minibatch = 64
//! ```
//!
//! Loading reads the file and, recursively, its `base`; tables merge key by key
//! with the child winning (a list is one value: it is replaced, not merged).
//! Overrides (`--set ppo.clip_range=0.2`) are then merged into the same tree,
//! the tree is deserialised, a missing `run.name` is derived from task and seed,
//! and [`Config::validate`] checks every range. Every struct rejects unknown
//! fields and every error is an [`InputError`] (exit 2) naming the field: a
//! file's errors name the file, the key and the line; an override's name the
//! `--set` argument.

mod rater;
mod validate;

pub use rater::{Calibration, RaterConfig};
pub use validate::{
    check, check_classes, check_labels, check_ratings_per_segment, CLASSES, MAX_LABEL_CHARS,
    RATINGS_PER_SEGMENT,
};

#[cfg(test)]
mod tests;

use crate::{input_error, InputError};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use toml::Value;

/// The six tasks, the one list of them: `mlrl_actors::TASK_NAMES` is this.
pub const TASKS: [&str; 6] = [
    "cartpole-balance",
    "ball_in_cup-catch",
    "finger-spin",
    "cheetah-run",
    "walker-walk",
    "quadruped-walk",
];

/// A training run. Sections: `[run]`, `[actors]`, `[ppo]`, `[eval]`, `[rating]`,
/// `[learner]`, `[reward]`, `[kl]`, `[simulated_rater]`; each may
/// be omitted, as may any field in it (the defaults are below and in
/// `configs/base.toml`), except `run.task`, which validation requires.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub run: RunConfig,
    pub actors: ActorsConfig,
    pub ppo: PpoConfig,
    pub eval: EvalConfig,
    pub rating: RatingConfig,
    pub learner: LearnerConfig,
    pub reward: RewardConfig,
    pub kl: KlConfig,
    /// `[simulated_rater]`: the noise models of the simulated rater that
    /// rates this run (`mlrl rater simulated --run-dir` without `--rater`),
    /// all off by default; `classes` is left out (the run's `rating.classes`).
    #[serde(skip_serializing_if = "RaterConfig::is_noiseless")]
    pub simulated_rater: RaterConfig,
}

/// `[run]`: what to train and for how long.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// One of [`TASKS`]. Empty by default, which validation rejects.
    pub task: String,
    /// What learns: RbRL, RbRL-KL, PPO on the true reward, or the random baseline.
    pub algorithm: Algorithm,
    /// The run's seed; every random draw derives from it (`seeding.rs`).
    pub seed: u64,
    /// Environment steps over all actors.
    pub total_steps: u64,
    /// The run's name (its directory); `load` fills in [`RunConfig::default_name`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub name: Option<String>,
}

/// `[actors]`: the rollout processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorsConfig {
    /// K: actor processes.
    pub processes: usize,
    /// E: environments stepped by each process.
    pub envs_per_process: usize,
}

/// `[ppo]`: the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Rollout length per environment; a rollout is K × E × this many steps.
    pub steps_per_env: usize,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Minibatch size in steps.
    pub minibatch: usize,
    pub gamma: f64,
    pub gae_lambda: f64,
    pub clip_range: f64,
    pub clip_schedule: Schedule,
    pub learning_rate: f64,
    pub lr_schedule: Schedule,
    pub entropy_coef: f64,
    pub value_coef: f64,
    pub max_grad_norm: f64,
    /// Hidden layer sizes of the policy MLP.
    pub policy_hidden: Vec<usize>,
    /// Hidden layer sizes of the (separate) value MLP.
    pub value_hidden: Vec<usize>,
    pub activation: Activation,
    /// Normalise observations with running mean and variance.
    pub normalize_obs: bool,
    /// Initial log standard deviation of the Gaussian policy.
    pub log_std_init: f64,
    /// State-dependent exploration (gSDE).
    pub gsde: bool,
    /// Resample gSDE's noise matrix every this many steps.
    pub gsde_sample_freq: usize,
}

/// `[eval]`: evaluation episodes with the true reward.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Evaluate every this many environment steps.
    pub every_steps: u64,
    pub episodes: usize,
    /// Act with the policy's mean instead of sampling.
    pub deterministic: bool,
}

/// `[rating]`: segments, queries and how ratings are gathered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RatingConfig {
    /// n: the number of rating classes, 2 to 10 (the paper: 3 to 6); class 0
    /// is the lowest.
    pub classes: u32,
    /// Agent steps in one rated segment.
    pub segment_steps: usize,
    /// Ratings over the whole run.
    pub budget: usize,
    /// Segments queried in one round.
    pub round_size: usize,
    /// Environment steps between two rounds of queries.
    pub round_every_steps: u64,
    /// Environment steps of exploration before the first round.
    pub pretrain_steps: u64,
    /// Individual ratings asked of people for each segment (the web rater);
    /// the learner receives one, aggregated.
    pub ratings_per_segment: u32,
    /// How several people's ratings of one segment become one.
    pub aggregate: Aggregate,
    /// The buttons' labels, lowest class first; absent: [`default_labels`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub labels: Option<Vec<String>>,
    /// Who answers the queries of `rbrl` and `rbrl-kl` runs: `"simulated"`
    /// (the learner starts `mlrl rater simulated --run-dir` beside itself) or
    /// `"external"` (people or scripts attach: `mlrl rater web|simulated
    /// --run-dir`, the Python example).
    pub rater: RaterChoice,
    /// The simulated rater's protocol ([`Protocol`]).
    pub protocol: Protocol,
}

/// `rating.protocol`: how the simulated rater bins and when it is asked.
///
/// - `"paper"`: the prior's: equal-width bins of the true segment return
///   over `[simulated_rater] range` (default [0, L]), and the schedule as
///   `[rating]` sets it (the prior's: a round every 32k steps after 32k of
///   pre-training, the whole budget spent by ~350k steps).
/// - `"calibrated"`: bins at the quantiles of the returns the rater has
///   judged so far, as a person rates against what they have seen
///   (`[simulated_rater.calibration]`, when the table is absent: `history`
///   = the budget, `min_count` = one round), and the budget spread over the
///   run: `rating.round_every_steps` is replaced by the interval that puts
///   the last round at three quarters of `run.total_steps` (at least one
///   rollout). [`Config::load`] expands it, so the run directory's
///   `config.toml` holds the values the run used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Protocol {
    Paper,
    Calibrated,
}

/// Who rates a run's queries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RaterChoice {
    Simulated,
    External,
}

/// What learns in a run: `"rbrl"`, `"rbrl-kl"` (the paper's method), `"ppo"`
/// (PPO on the true reward, the upper reference) or `"random"` (uniform random
/// actions, the lower reference; nothing is trained).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Algorithm {
    #[serde(rename = "rbrl")]
    Rbrl,
    #[serde(rename = "rbrl-kl")]
    RbrlKl,
    #[serde(rename = "ppo")]
    Ppo,
    #[serde(rename = "random")]
    Random,
}

impl Algorithm {
    pub const ALL: [Algorithm; 4] = [
        Algorithm::Rbrl,
        Algorithm::RbrlKl,
        Algorithm::Ppo,
        Algorithm::Random,
    ];

    /// The name in files and on the command line: `rbrl`, `rbrl-kl`, `ppo`, `random`.
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Rbrl => "rbrl",
            Algorithm::RbrlKl => "rbrl-kl",
            Algorithm::Ppo => "ppo",
            Algorithm::Random => "random",
        }
    }

    /// The name as the paper prints it: `RbRL`, `RbRL-KL`, `PPO`, `Random`.
    pub fn label(self) -> &'static str {
        match self {
            Algorithm::Rbrl => "RbRL",
            Algorithm::RbrlKl => "RbRL-KL",
            Algorithm::Ppo => "PPO",
            Algorithm::Random => "Random",
        }
    }

    /// Whether the run learns from ratings (and so has rating classes).
    pub fn uses_ratings(self) -> bool {
        matches!(self, Algorithm::Rbrl | Algorithm::RbrlKl)
    }
}

impl std::fmt::Display for Algorithm {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Algorithm {
    type Err = String;

    /// One of the four names; the error says which were expected.
    fn from_str(s: &str) -> Result<Self, String> {
        Algorithm::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| {
                format!("unknown algorithm `{s}` (expected `rbrl`, `rbrl-kl`, `ppo` or `random`)")
            })
    }
}

/// How the ratings of one segment by several people become the one rating
/// the learner receives: `"median"` (the lower median: for an even count,
/// the lower of the two middle classes) or `"mean"` (the mean rounded to the
/// nearest class, halves down).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Aggregate {
    Median,
    Mean,
}

/// The buttons' labels for `n` classes, lowest first: plain words a person
/// who has never seen RL understands (n from 2 to 6), else `"1 (worst)"` …
/// `"n (best)"`.
pub fn default_labels(n: u32) -> Vec<String> {
    let words: &[&str] = match n {
        2 => &["bad", "good"],
        3 => &["bad", "okay", "good"],
        4 => &["very bad", "bad", "good", "very good"],
        5 => &["very bad", "bad", "okay", "good", "very good"],
        6 => &[
            "terrible",
            "very bad",
            "bad",
            "good",
            "very good",
            "excellent",
        ],
        _ => &[],
    };
    if !words.is_empty() {
        return words.iter().map(|w| w.to_string()).collect();
    }
    (1..=n)
        .map(|i| match i {
            1 => "1 (worst)".to_string(),
            i if i == n => format!("{i} (best)"),
            i => i.to_string(),
        })
        .collect()
}

impl RatingConfig {
    /// The configured labels, or [`default_labels`] for `classes`.
    pub fn labels(&self) -> Vec<String> {
        self.labels
            .clone()
            .unwrap_or_else(|| default_labels(self.classes))
    }
}

/// `[learner]`: where and how the learner process computes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// `"cpu"`, `"cuda"` or `"auto"` (CUDA when present).
    pub device: Device,
    /// The CPU cores the learner computes on: libtorch's intra-op threads,
    /// and from 2 on the PPO update runs the value network's half of each
    /// minibatch on a thread of its own (`threads / 2` libtorch threads per
    /// half); 0 = libtorch's own choice (one per core).
    pub threads: usize,
    /// Which CPU kernels libtorch and MKL use ([`CpuKernels`]).
    pub cpu_kernels: CpuKernels,
    /// What computes the PPO update ([`UpdateKernel`]).
    pub update: UpdateKernel,
}

/// What computes the PPO update. `Faer`: the loss and its gradient written
/// out by hand over faer's matrix products (`mlrl_learner::ppo`'s `native`
/// module), about 2× libtorch's autograd at the paper's sizes on the CPU,
/// equal to it to float rounding; faer picks AVX-512 where the CPU has it,
/// so it cannot be pinned to AVX2. `Libtorch`: autograd, the reference, the
/// path on CUDA and under `cpu_kernels = "avx2"`. `Auto` (the default):
/// `Faer` on the CPU with `cpu_kernels = "native"`, else `Libtorch`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UpdateKernel {
    Auto,
    Faer,
    Libtorch,
}

impl LearnerConfig {
    /// The update's kernel for a learner on the CPU (`on_cpu`) or not:
    /// [`UpdateKernel::Faer`] or [`UpdateKernel::Libtorch`], never `Auto`.
    pub fn update_kernel(&self, on_cpu: bool) -> UpdateKernel {
        match self.update {
            UpdateKernel::Auto if on_cpu && self.cpu_kernels == CpuKernels::Native => {
                UpdateKernel::Faer
            }
            UpdateKernel::Auto => UpdateKernel::Libtorch,
            UpdateKernel::Faer if on_cpu => UpdateKernel::Faer,
            _ => UpdateKernel::Libtorch,
        }
    }
}

/// The CPU kernels of the learner's libtorch. A seed's run is the same run
/// only on the same kernels: libtorch and MKL pick AVX2 or AVX-512 code by
/// the CPU, the two round differently, and PPO turns an ulp into another
/// trajectory. `Avx2` pins both to their AVX2 paths (the learner gets
/// `ATEN_CPU_CAPABILITY=avx2`, `MKL_CBWR=AVX2`, `ONEDNN_MAX_CPU_ISA=AVX2`), so
/// that runs of one seed agree across x86-64 machines that have AVX2 (a
/// cluster of mixed nodes, CI): MKL's conditional numerical reproducibility
/// at a fixed thread count. `Native` leaves the choice to them (fastest).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CpuKernels {
    Native,
    Avx2,
}

impl CpuKernels {
    /// The environment of a learner process that uses these kernels.
    pub fn env(self) -> &'static [(&'static str, &'static str)] {
        match self {
            CpuKernels::Native => &[],
            CpuKernels::Avx2 => &[
                ("ATEN_CPU_CAPABILITY", "avx2"),
                ("MKL_CBWR", "AVX2"),
                ("ONEDNN_MAX_CPU_ISA", "AVX2"),
            ],
        }
    }
}

/// The learner's device.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Device {
    Cpu,
    Cuda,
    Auto,
}

/// `[reward]`: the reward model learned from ratings (RbRL), query selection
/// and the unsupervised pre-training before the first query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RewardConfig {
    /// Members of the ensemble.
    pub ensemble: usize,
    /// Hidden layer sizes of each member (LeakyReLU, tanh output).
    pub hidden: Vec<usize>,
    pub learning_rate: f64,
    /// Segments per minibatch.
    pub batch: usize,
    /// Epochs per round at most.
    pub max_epochs: usize,
    /// Epochs per round at least, whatever the accuracy.
    pub min_epochs: usize,
    /// Stop a round's training once the training accuracy reaches this.
    pub stop_accuracy: f64,
    /// Which training accuracy `stop_accuracy` is checked against.
    pub stop_metric: StopMetric,
    /// The likelihood's sharpness k (RbRL: 30).
    pub sharpness: f64,
    /// How queries are chosen from the candidate segments.
    pub query_selection: QuerySelection,
    /// Disagreement and entropy selection score this many times the round's
    /// size of candidates.
    pub candidates_factor: usize,
    /// Which unrated segments are candidates ([`QueryPool`]).
    pub query_pool: QueryPool,
    /// PEBBLE's state-entropy reward during `rating.pretrain_steps`; off: the
    /// (untrained) reward model's reward.
    pub pretrain_entropy: bool,
    /// k of the k-nearest-neighbour state entropy.
    pub pretrain_knn: usize,
    /// Wait for every query of a round to be rated before training on
    /// (deterministic whatever the rater's timing); false: train on with the
    /// current reward model while ratings trickle in.
    pub wait_for_ratings: bool,
    /// PPO's reward is r̂ standardised, `(r̂ − μ) / σ`, with μ and σ of r̂
    /// over every step of the rated segments, refreshed after each fit
    /// (the rating likelihood fixes r̂ only up to an offset and a scale, and
    /// PPO is not indifferent to the offset); false: the raw ensemble mean
    /// r̂, as the prior.
    pub normalize: bool,
    /// What r̂ is a function of: the step's observation and action, or the
    /// observation only.
    pub inputs: RewardInputs,
    /// Observations enter r̂ standardised with the learner's observation
    /// statistics as they were at the last fit (clipped to ±10, as PPO's);
    /// false: raw observations.
    pub standardize_obs: bool,
    /// Actions enter r̂ clipped to the task's bounds (what the environment
    /// stepped with); false: the policy's raw Gaussian sample.
    pub clip_actions: bool,
}

/// `reward.inputs`: `"obs_action"` (r̂(s, a), the paper's and the prior's) or
/// `"obs"` (r̂(s)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardInputs {
    ObsAction,
    Obs,
}

/// `reward.stop_metric`: `"plain"` (the fraction of rated segments whose most
/// probable class is their rating, the prior's) or `"balanced"` (that
/// fraction per class present, averaged over the classes, so that a dominant
/// class cannot pass the stop alone).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopMetric {
    Plain,
    Balanced,
}

/// `reward.query_pool`: the unrated segments that queries are drawn from, at
/// most max(1000, round size × candidates factor) of them: `"recent"` (the
/// newest, what the current policy does) or `"history"` (a uniform sample of
/// every segment since step 0, pre-training included, kept by reservoir
/// sampling: the prior draws its candidates from every stored trajectory).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QueryPool {
    Recent,
    History,
}

/// Query selection: `"uniform"`, `"disagreement"` (largest ensemble std of
/// the predicted segment return) or `"entropy"` (largest entropy of the
/// predicted rating class).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum QuerySelection {
    Uniform,
    Disagreement,
    Entropy,
}

/// `[kl]`: RbRL-KL's push-away from the Gaussians of the non-top rating classes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KlConfig {
    /// ω for classes 0 .. n−2, lowest first; absent: the paper's
    /// 1, 0.5, 0.25, 0.125, 0.06 (first n − 1, halving on beyond five).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weights: Option<Vec<f64>>,
    /// Scale of the whole term in the policy loss.
    pub coef: f64,
    /// How each KL is bounded: `"hinge"`, `"clip"`, `"tanh"` or `"none"`.
    pub bound: KlBound,
    /// The divergence at which the bound saturates, in `target_unit`s.
    pub target: f64,
    /// `"nats"`: `target` is the divergence; `"nats_per_dim"`: the
    /// divergence is `target` × the dimension of the (observation, action)
    /// rows, so that one setting bounds a 6- and a 90-dimensional task alike.
    pub target_unit: KlTargetUnit,
    /// `"push"` (the paper's stated intent) or `"pull"` (its printed sign).
    pub direction: KlDirection,
    /// Ridge added to every covariance's diagonal (in normalised units).
    pub ridge: f64,
}

/// The bound B(KL) of each class term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KlBound {
    Hinge,
    Clip,
    Tanh,
    None,
}

/// What [`KlConfig::target`] counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KlTargetUnit {
    Nats,
    NatsPerDim,
}

/// The sign of the KL term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KlDirection {
    Push,
    Pull,
}

/// The paper's ω for classes 0 .. n−2 (lowest first).
pub fn default_kl_weights(classes: u32) -> Vec<f64> {
    let paper = [1.0, 0.5, 0.25, 0.125, 0.06];
    (0..classes.saturating_sub(1) as usize)
        .map(|i| {
            paper
                .get(i)
                .copied()
                .unwrap_or(0.06 * 0.5f64.powi(i as i32 - 4))
        })
        .collect()
}

impl KlConfig {
    /// The configured weights, or the paper's for `classes`.
    pub fn weights(&self, classes: u32) -> Vec<f64> {
        self.weights
            .clone()
            .unwrap_or_else(|| default_kl_weights(classes))
    }
}

/// How a value changes over training: `"linear"` (from its value to 0 at
/// `run.total_steps`) or `"constant"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Schedule {
    Linear,
    Constant,
}

/// Hidden-layer activation: `"tanh"`, `"relu"` or `"leaky_relu"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Tanh,
    Relu,
    LeakyRelu,
}

// The defaults; configs/base.toml writes them out with their sources.

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig {
            task: String::new(),
            algorithm: Algorithm::RbrlKl,
            seed: 0,
            total_steps: 4_000_000,
            name: None,
        }
    }
}

impl Default for RatingConfig {
    fn default() -> Self {
        RatingConfig {
            classes: 4,
            segment_steps: 50,
            budget: 1000,
            round_size: 100,
            round_every_steps: 32_000,
            pretrain_steps: 32_000,
            ratings_per_segment: 1,
            aggregate: Aggregate::Median,
            labels: None,
            rater: RaterChoice::Simulated,
            protocol: Protocol::Paper,
        }
    }
}

impl Default for ActorsConfig {
    fn default() -> Self {
        ActorsConfig {
            processes: 2,
            envs_per_process: 16,
        }
    }
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            steps_per_env: 500,
            epochs: 20,
            minibatch: 128,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_range: 0.4,
            clip_schedule: Schedule::Linear,
            learning_rate: 5e-5,
            lr_schedule: Schedule::Linear,
            entropy_coef: 0.0,
            value_coef: 0.5,
            max_grad_norm: 0.5,
            policy_hidden: vec![256, 256, 256],
            value_hidden: vec![256, 256, 256],
            activation: Activation::Tanh,
            normalize_obs: true,
            log_std_init: 0.0,
            gsde: false,
            gsde_sample_freq: 4,
        }
    }
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            device: Device::Cpu,
            threads: 0,
            cpu_kernels: CpuKernels::Native,
            update: UpdateKernel::Auto,
        }
    }
}

impl Default for RewardConfig {
    fn default() -> Self {
        RewardConfig {
            ensemble: 3,
            hidden: vec![256, 256, 256],
            learning_rate: 3e-4,
            batch: 128,
            max_epochs: 100,
            min_epochs: 1,
            stop_accuracy: 0.97,
            stop_metric: StopMetric::Plain,
            sharpness: 30.0,
            query_selection: QuerySelection::Disagreement,
            candidates_factor: 10,
            query_pool: QueryPool::Recent,
            pretrain_entropy: true,
            pretrain_knn: 5,
            wait_for_ratings: true,
            normalize: false,
            inputs: RewardInputs::ObsAction,
            standardize_obs: false,
            clip_actions: false,
        }
    }
}

impl Default for KlConfig {
    fn default() -> Self {
        KlConfig {
            weights: None,
            coef: 0.01,
            bound: KlBound::Hinge,
            target: 2.0,
            target_unit: KlTargetUnit::NatsPerDim,
            direction: KlDirection::Push,
            ridge: 1e-3,
        }
    }
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            every_steps: 100_000,
            episodes: 10,
            deterministic: true,
        }
    }
}

impl RunConfig {
    /// The name a run gets when the config gives none:
    /// `<task>-<algorithm>-seed<seed>`, e.g. `walker-walk-rbrl-kl-seed3`.
    pub fn default_name(&self) -> String {
        format!("{}-{}-seed{}", self.task, self.algorithm.name(), self.seed)
    }
}

impl Config {
    /// Reads `path` with its chain of `base` files, applies `overrides`
    /// (`key.path=value`, in order), fills in the default run name and validates.
    pub fn load(path: impl AsRef<Path>, overrides: &[String]) -> Result<Config, InputError> {
        let path = path.as_ref();
        let mut tree = load_tree(path, None, &mut Vec::new())?;
        for raw in overrides {
            merge(&mut tree, parse_override(raw)?);
        }
        // Every layer and override was checked against the schema on its own,
        // so this only fails if merging broke something; name the file anyway.
        let mut config =
            Config::deserialize(tree).map_err(|e| input_error!("{}: {e}", path.display()))?;
        if config.run.name.is_none() {
            config.run.name = Some(config.run.default_name());
        }
        config.expand_protocol();
        let with = if overrides.is_empty() {
            ""
        } else {
            " with the --set overrides"
        };
        config
            .validate()
            .map_err(|e| input_error!("{}{with}: {e}", path.display()))?;
        Ok(config)
    }

    /// Writes out what `rating.protocol = "calibrated"` implies ([`Protocol`]);
    /// a config already expanded is left as it is.
    pub fn expand_protocol(&mut self) {
        if self.rating.protocol != Protocol::Calibrated {
            return;
        }
        let rollout = self.rollout_steps().min(u64::MAX as u128) as u64;
        let r = &mut self.rating;
        if self.simulated_rater.calibration.is_none() {
            self.simulated_rater.calibration = Some(rater::Calibration {
                history: r.budget.max(2),
                min_count: r.round_size.clamp(2, r.budget.max(2)),
            });
        }
        let rounds = r.budget.div_ceil(r.round_size.max(1)) as u64;
        let last = self.run.total_steps / 4 * 3 + self.run.total_steps % 4 * 3 / 4;
        r.round_every_steps = match rounds {
            0 | 1 => r.round_every_steps,
            _ => (last.saturating_sub(r.pretrain_steps) / (rounds - 1)).max(rollout.max(1)),
        };
    }

    /// Checks every value's range (and the few that depend on each other).
    /// Errors read `section.field = value: expected ...`.
    pub fn validate(&self) -> Result<(), InputError> {
        validate::config(self)
    }

    /// The config as a TOML document (for the run directory and `mlrl config`);
    /// [`Config::load`] reads it back equal for every config that `load` returns.
    pub fn to_toml_string(&self) -> String {
        // Plain structs of numbers, strings, lists and enums, tables last:
        // nothing here that the TOML serialiser can refuse.
        toml::to_string(self).expect("a Config always serialises to TOML")
    }

    /// Environment steps in one rollout: K × E × `ppo.steps_per_env`.
    pub fn rollout_steps(&self) -> u128 {
        self.actors.processes as u128
            * self.actors.envs_per_process as u128
            * self.ppo.steps_per_env as u128
    }
}

/// A config file as written: a [`Config`] layer plus its optional `base`.
/// Deserialising the file's text into this checks its keys and types with
/// toml's own messages (key path, line and column) before the layers merge.
/// Keep its sections in step with [`Config`]'s.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)] // read only for the check
struct Layer {
    #[serde(default)]
    base: Option<String>,
    #[serde(default)]
    run: RunConfig,
    #[serde(default)]
    actors: ActorsConfig,
    #[serde(default)]
    ppo: PpoConfig,
    #[serde(default)]
    eval: EvalConfig,
    #[serde(default)]
    rating: RatingConfig,
    #[serde(default)]
    learner: LearnerConfig,
    #[serde(default)]
    reward: RewardConfig,
    #[serde(default)]
    kl: KlConfig,
    #[serde(default)]
    simulated_rater: RaterConfig,
}

/// A file read so far while following `base`: as canonicalised (to detect
/// cycles) and as named (for messages).
struct Visited {
    canonical: PathBuf,
    shown: PathBuf,
}

/// Reads `path` and its bases into one merged tree, without `base` keys.
/// `referrer` is the file whose `base` named this one.
fn load_tree(
    path: &Path,
    referrer: Option<&Path>,
    chain: &mut Vec<Visited>,
) -> Result<Value, InputError> {
    let via = referrer
        .map(|r| format!(" (the base of {})", r.display()))
        .unwrap_or_default();
    let text = std::fs::read_to_string(path)
        .map_err(|e| input_error!("cannot read config {}{via}: {e}", path.display()))?;
    let canonical = path
        .canonicalize()
        .map_err(|e| input_error!("cannot read config {}{via}: {e}", path.display()))?;
    if let Some(i) = chain.iter().position(|v| v.canonical == canonical) {
        let cycle: Vec<String> = chain[i..]
            .iter()
            .map(|v| v.shown.display().to_string())
            .chain([path.display().to_string()])
            .collect();
        return Err(input_error!(
            "config files inherit in a cycle through `base`: {}",
            cycle.join(" -> ")
        ));
    }
    chain.push(Visited {
        canonical,
        shown: path.to_path_buf(),
    });

    let layer: Layer = from_toml(&text).map_err(|e| input_error!("{}: {e}", path.display()))?;
    let mut tree = Value::Table(
        toml::from_str::<toml::Table>(&text)
            .map_err(|e| input_error!("{}: {e}", path.display()))?,
    );
    if let Some(table) = tree.as_table_mut() {
        table.remove("base");
    }
    let Some(base) = layer.base else {
        return Ok(tree);
    };
    let base_path = path.parent().unwrap_or(Path::new("")).join(base);
    let mut merged = load_tree(&base_path, Some(path), chain)?;
    merge(&mut merged, tree);
    Ok(merged)
}

/// Merges `top` into `bottom`: tables key by key (recursively), anything else
/// replaced by `top`'s value.
fn merge(bottom: &mut Value, top: Value) {
    match (bottom, top) {
        (Value::Table(bottom), Value::Table(top)) => {
            for (key, value) in top {
                match bottom.get_mut(&key) {
                    Some(existing) => merge(existing, value),
                    None => {
                        bottom.insert(key, value);
                    }
                }
            }
        }
        (bottom, top) => *bottom = top,
    }
}

/// Parses `key.path=value` into a tree holding just that value
/// ([`override_tree`]), with the argument named in errors.
fn parse_override(raw: &str) -> Result<Value, InputError> {
    let Some((key, value)) = raw.split_once('=') else {
        return Err(input_error!(
            "--set {raw:?}: expected KEY=VALUE, e.g. ppo.clip_range=0.2"
        ));
    };
    override_tree(key.trim(), parse_value(value.trim()))
        .map_err(|e| input_error!("--set {raw:?}: {e}"))
}

/// The tree `{a = {b = value}}` of the dotted key `a.b` and `value`, checked
/// against the schema (an unknown key, a wrong type): the one reading of an
/// override, for `--set` and a sweep's `[set]` and axes. Parts are trimmed;
/// the error says what is wrong and leaves naming the argument to the caller.
pub fn override_tree(key: &str, value: Value) -> Result<Value, String> {
    let parts: Vec<&str> = key.split('.').map(str::trim).collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!(
            "the key {key:?} is empty or has an empty part; expected a dotted path such as ppo.clip_range"
        ));
    }
    let mut tree = value;
    for part in parts.iter().rev() {
        let mut table = toml::map::Map::new();
        table.insert(part.to_string(), tree);
        tree = Value::Table(table);
    }
    Config::deserialize(tree.clone()).map_err(|e| e.to_string())?;
    Ok(tree)
}

/// Deserialises a TOML document; an error names the key path of the value
/// at fault (`ppo.epochs: TOML parse error at line 4, ...`), which toml's own
/// message (its line, with a caret under the value) leaves out.
pub fn from_toml<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    let de = toml::Deserializer::parse(text).map_err(|e| e.to_string())?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let path = e.path().to_string();
        match path.as_str() {
            "." => e.into_inner().to_string(),
            _ => format!("{path}: {}", e.into_inner()),
        }
    })
}

/// A TOML value (`0.2`, `[64, 64]`, `true`, `"walker-walk"`), or else the text
/// itself as a string (`walker-walk`).
fn parse_value(text: &str) -> Value {
    match toml::from_str::<toml::Table>(&format!("v = {text}")) {
        Ok(mut table) if table.len() == 1 => table.remove("v").expect("the one key is v"),
        _ => Value::String(text.to_string()),
    }
}
