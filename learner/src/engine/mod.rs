//! The learner's loop: one run from its config to `policy.json`.
//!
//! Each iteration reads like the paper's Algorithm 1 (the rating steps join
//! it for RbRL and RbRL-KL):
//!
//! ```text
//! publish the policy (weights + observation normaliser, version v)
//! receive the K actors' chunks of version v      (iceoryx2, read in place)
//! cut segments; on the schedule, send queries    (ratings/rounds.rs, ratings/link.rs)
//! take ratings into the feedback; fit the reward model (ratings/feedback.rs, reward/)
//! relabel: the reward PPO trains on              (true, reward model, or PEBBLE's)
//! PPO update (+ RbRL-KL's push-away)             (tch)
//! evaluate, log a row of metrics.csv
//! ```
//!
//! [`train`] is that loop, one method of `Learner` a step; `Learner` holds
//! everything the loop changes (models, normaliser, generators, the rating
//! side, the KL term, counters), and a checkpoint is its `Learner::state`.
//!
//! Synchronous: every update uses only chunks of the current policy version,
//! so a run is deterministic for its config and seed (with one libtorch thread
//! on the CPU). The observation normaliser (`normaliser.rs`) follows SB3's
//! `VecNormalize` except that its statistics are updated once per rollout,
//! after it, rather than per step: the actors and the update see the same
//! fixed statistics.
//!
//! Checkpoints (`checkpoint.rs`) are taken at the top of the iteration after
//! each evaluation, and on SIGINT/SIGTERM while the actors collect; a run
//! with a checkpoint resumes from it and, synchronous, writes the same
//! metrics as a run never interrupted.

pub mod checkpoint;
pub mod episodes;
pub mod eval;
pub mod metrics;
pub mod normaliser;
pub mod pool;
pub mod ratings;
pub mod tensorboard;

use crate::batch::{advantages, Batch, Rollout};
use crate::gae::Discount;
use crate::kl::grad::PolicyRows;
use crate::kl::{KlPush, PolicyBatch};
use crate::ppo::{Kernel, Ppo, PpoStats};
use crate::ppo::{MinibatchCtx, RowsCtx};
use crate::reward::StateEntropy;
use anyhow::Context;
use episodes::EpisodeReturns;
use eval::{mean_se, Evaluator};
use metrics::MetricsWriter;
use mlrl_shared::config::{Algorithm, Config, CpuKernels, Device, RaterChoice, UpdateKernel};
use mlrl_shared::policy_file::{PolicyFile, BEST_POLICY_FILE, POLICY_FILE};
use mlrl_shared::run_dir::{self, EvalRow, RunDir};
use mlrl_shared::seeding::{rng, Purpose, Rng};
use mlrl_shared::wire::{ChunkLayout, WeightsHeader};
use mlrl_transport::{ChunkSource, LearnerEnd, ServiceNames, TransportError, WeightsSink};
use normaliser::ObsNormaliser;
use pool::ActorPool;
use rand::Rng as _;
use ratings::{Ratings, RoundReport};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A finished rating run's reward model in its run directory (the format
/// of [`crate::reward::RewardModel::save`], which `RewardModel::load` reads).
pub const REWARD_FILE: &str = "reward.pt";

/// How a training ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Done,
    /// A stop was requested (SIGINT, SIGTERM) before the end.
    Interrupted,
}

/// The libtorch device for `[learner] device`.
pub fn device(choice: Device) -> anyhow::Result<tch::Device> {
    match choice {
        Device::Cpu => Ok(tch::Device::Cpu),
        Device::Cuda if tch::Cuda::is_available() => Ok(tch::Device::Cuda(0)),
        Device::Cuda => {
            anyhow::bail!("learner.device = \"cuda\" but libtorch finds no CUDA device")
        }
        Device::Auto => Ok(tch::Device::cuda_if_available()),
    }
}

/// Checks that this process runs on the CPU kernels the config asks for.
/// libtorch and MKL read their pins from the environment when they first
/// dispatch, so `mlrl train` sets them when it starts this process
/// ([`CpuKernels::env`]); a learner started otherwise without them would
/// silently run other kernels, and so another trajectory.
fn cpu_kernels(kernels: CpuKernels) -> anyhow::Result<()> {
    for (key, value) in kernels.env() {
        let got = std::env::var(key).ok();
        anyhow::ensure!(
            got.as_deref() == Some(*value),
            "learner.cpu_kernels = {kernels:?} needs {key}={value} in the learner's \
             environment (mlrl train sets it), found {got:?}"
        );
    }
    if kernels != CpuKernels::Native {
        tracing::info!("mlrl-learner: CPU kernels pinned to {kernels:?} (learner.cpu_kernels)");
    }
    Ok(())
}

/// Trains the run in `run` until `run.total_steps` or until `stop` is set:
/// the loop of the module doc, one named step of `Learner` a line.
pub fn train(run: &RunDir, config: &Config, stop: &AtomicBool) -> anyhow::Result<Outcome> {
    let (mut learner, mut procs, mut logs) = Learner::start(run, config)?;
    match iterate(&mut learner, &mut procs, &mut logs, stop) {
        Ok(outcome) => {
            learner.finish(procs, outcome)?;
            Ok(outcome)
        }
        Err(e) => {
            // Down in the order they came up: the rater and the actors, the
            // rating side's services, then the run's shared memory.
            let Processes {
                actors,
                rater,
                transport,
                ..
            } = procs;
            drop(logs);
            drop(rater);
            drop(actors);
            drop(learner);
            drop(transport);
            Err(e)
        }
    }
}

/// The iterations until the run is done or stopped.
fn iterate(
    learner: &mut Learner,
    procs: &mut Processes,
    logs: &mut Logs,
    stop: &AtomicBool,
) -> anyhow::Result<Outcome> {
    loop {
        learner.publish(procs)?;
        if learner.env_steps >= learner.config.run.total_steps {
            return Ok(Outcome::Done);
        }
        let Some(collected) = learner.collect(procs, stop)? else {
            return Ok(Outcome::Interrupted);
        };
        let Some(mut rating_row) = learner.rate(procs, logs, stop)? else {
            return Ok(Outcome::Interrupted);
        };
        let Collected {
            mut batch,
            raw_obs,
            collect_s,
        } = collected;
        let rewards = learner.relabel(&batch, &raw_obs, &mut rating_row);
        advantages(&mut batch, &rewards, learner.discount);
        let (stats, update_s) = learner.update(&batch)?;
        let (eval_return, eval_s) = learner.evaluate_if_due()?;
        let mut row = stats_row(&stats);
        row.extend(rating_row);
        learner.log(logs, row, [collect_s, update_s, eval_s], eval_return)?;
    }
}

/// Everything the loop changes from one iteration to the next: the models,
/// the observation normaliser, every generator, the rating side and the KL
/// term, and the counters. A checkpoint is [`Learner::state`] (with the
/// PPO and reward models' tensors beside it), and a resumed run is this
/// struct rebuilt from it in [`Learner::start`].
struct Learner<'a> {
    run: &'a RunDir,
    config: &'a Config,
    /// The run's `config.toml` as read at the start (a checkpoint holds it).
    config_text: String,
    ppo: Ppo,
    obs: ObsNormaliser,
    minibatch_rng: Rng,
    evaluator: Evaluator,
    discount: Discount,
    /// RbRL and RbRL-KL: the link to the rater, the rounds, the feedback and
    /// the reward model.
    ratings: Option<Ratings>,
    /// RbRL-KL: the push-away term.
    kl: Option<KlPush>,
    /// PEBBLE's pre-training reward, until the reward model has learned.
    pretrain: Option<StateEntropy>,
    returns: EpisodeReturns,
    /// The policy version about to be published (the iteration).
    version: u64,
    env_steps: u64,
    last_train_return: f64,
    /// The best mean evaluation return after step 0 so far (`policy_best.json`'s).
    best_eval: f64,
    /// The run's wall time before this attempt (resumed runs), and its start.
    wall_before: f64,
    started: Instant,
    /// A checkpoint is due at the top of the next iteration.
    checkpoint_due: bool,
    /// The last checkpoint's write time, for the next row of metrics.csv.
    checkpoint_s: f64,
    /// The checkpoint of this iteration's top, written once the actors'
    /// snapshots of it are in.
    pending_checkpoint: Option<checkpoint::Pending>,
}

/// The processes and shared memory of a run.
struct Processes {
    actors: ActorPool,
    /// The simulated rater (`rating.rater = "simulated"`).
    rater: Option<std::process::Child>,
    transport: LearnerEnd,
    k: usize,
    policy_len: usize,
    value_len: usize,
}

/// `metrics.csv` (with TensorBoard) and `rating_metrics.csv`.
struct Logs {
    metrics: MetricsWriter,
    rounds: Option<ratings::RoundLog>,
}

/// One iteration's rollout, taken.
struct Collected {
    batch: Batch,
    /// The raw observations (the reward model's input).
    raw_obs: Vec<f32>,
    collect_s: f64,
}

impl<'a> Learner<'a> {
    /// Sets the run up, from its newest checkpoint if it has one: the
    /// learner's state, the shared-memory services, the actor (and simulated
    /// rater) processes and the logs; a fresh run is evaluated at 0 steps.
    fn start(run: &'a RunDir, config: &'a Config) -> anyhow::Result<(Self, Processes, Logs)> {
        let started = Instant::now();
        let seed = config.run.seed;
        let config_text = std::fs::read_to_string(run.file(run_dir::CONFIG))
            .with_context(|| format!("reading {}", run.file(run_dir::CONFIG).display()))?;
        let resume = checkpoint::latest(run, &config_text)?;
        if resume.is_none() {
            checkpoint::clear(run)?; // actor snapshots of an attempt that never checkpointed
        }
        let dev = device(config.learner.device)?;
        cpu_kernels(config.learner.cpu_kernels)?;
        if config.learner.threads > 0 {
            tch::set_num_threads(config.learner.threads as i32);
        }
        tch::manual_seed(rng(seed, Purpose::Torch).gen::<i64>());
        let mut minibatch_rng = rng(seed, Purpose::Minibatches);

        let probe = mlrl_actors::Env::new(&config.run.task)?;
        let (obs_dim, action_dim) = (probe.obs_dim(), probe.action_dim());
        let layout = ChunkLayout {
            envs: config.actors.envs_per_process,
            steps: config.ppo.steps_per_env,
            obs_dim,
            action_dim,
            state_dim: probe.physics().state_size(),
        };
        drop(probe);
        let dims = (obs_dim, action_dim, layout.state_dim);
        let k = config.actors.processes;
        let mut ppo = Ppo::new(obs_dim, action_dim, &config.ppo, dev);
        ppo.set_threads(match config.learner.threads {
            0 => tch::get_num_threads().max(1) as usize,
            n => n,
        });
        ppo.set_kernel(
            match config.learner.update_kernel(dev == tch::Device::Cpu) {
                UpdateKernel::Faer => Kernel::Faer,
                _ => Kernel::Libtorch,
            },
        );
        tracing::info!(
            "mlrl-learner: PPO update on {:?} (learner.update)",
            ppo.kernel()
        );
        let mut obs = ObsNormaliser::new(obs_dim, config.ppo.normalize_obs);
        let mut evaluator = Evaluator::new(config)?;
        let actor_files: Option<Vec<_>> = resume
            .as_ref()
            .map(|f| (0..k).map(|i| f.actor_file(i)).collect());
        let (resumed, mut state) = match resume {
            Some(found) => {
                ppo.load(found.ppo_file())?;
                obs.restore(found.state.normaliser.clone());
                minibatch_rng = found.state.minibatch_rng.clone();
                evaluator.set_rngs(found.state.eval_rngs.clone());
                (
                    Some((found.dir.clone(), found.reward_file())),
                    Some(found.state),
                )
            }
            None => (None, None),
        };
        let discount = Discount {
            gamma: config.ppo.gamma as f32,
            lambda: config.ppo.gae_lambda as f32,
        };

        let names = ServiceNames::for_run(&run.path)?;
        let (policy_len, value_len) = {
            let (m, v) = obs.published();
            (ppo.policy_flat(&m, &v).len(), ppo.value_flat().len())
        };
        let transport = LearnerEnd::create(&names, k, layout.len(), policy_len + value_len)
            .context("creating the run's shared-memory services")?;
        let algorithm = config.run.algorithm;
        let ratings = match (algorithm.uses_ratings(), &resumed, state.as_mut()) {
            (false, _, _) => None,
            (true, Some((dir, reward_file)), Some(s)) => {
                let saved = s
                    .ratings
                    .take()
                    .context("a rating run's checkpoint without its rating state")?;
                let mut r = Ratings::resume(config, &names, &run.path, dims, saved)?;
                r.model.load(reward_file).map_err(anyhow::Error::msg)?;
                tracing::info!(
                    "mlrl-learner: resuming from {} ({} ratings stored after it to take again)",
                    dir.display(),
                    r.link.replay_left()
                );
                Some(r)
            }
            (true, _, _) => Some(Ratings::new(config, &names, &run.path, dims)?),
        };
        let kl = (algorithm == Algorithm::RbrlKl)
            .then(|| KlPush::new(&config.kl, config.rating.classes, obs_dim + action_dim));
        let mut pretrain = (ratings.is_some() && config.reward.pretrain_entropy)
            .then(|| StateEntropy::new(config.reward.pretrain_knn));
        if let (Some(p), Some(saved)) = (
            pretrain.as_mut(),
            state.as_mut().and_then(|s| s.pretrain.take()),
        ) {
            *p = saved;
        }
        let actors = ActorPool::spawn_from(&pool::actor_binary()?, &run.path, k, |i| {
            actor_files.as_ref().map(|files| files[i].clone())
        })?;
        let rater = match (&ratings, config.rating.rater) {
            (Some(_), RaterChoice::Simulated) => Some(pool::spawn_rater(&run.path)?),
            _ => None,
        };
        let procs = Processes {
            actors,
            rater,
            transport,
            k,
            policy_len,
            value_len,
        };
        let logs = Logs::open(run, config, state.as_ref(), ratings.is_some(), kl.as_ref())?;

        let mut learner = Learner {
            run,
            config,
            config_text,
            ppo,
            obs,
            minibatch_rng,
            evaluator,
            discount,
            ratings,
            kl,
            pretrain,
            returns: EpisodeReturns::default(),
            version: 0,
            env_steps: 0,
            last_train_return: f64::NAN,
            best_eval: f64::NEG_INFINITY,
            wall_before: 0.0,
            started,
            checkpoint_due: false,
            checkpoint_s: f64::NAN,
            pending_checkpoint: None,
        };
        match (state, resumed) {
            (Some(s), Some((dir, _))) => {
                learner.env_steps = s.env_steps;
                learner.version = s.version;
                learner.wall_before = s.wall_s;
                learner.returns = s.returns;
                learner.last_train_return = s.last_train_return;
                // eval.csv is cut back to the checkpoint (Logs::open).
                learner.best_eval = run
                    .eval_rows()?
                    .iter()
                    .filter(|r| r.env_steps > 0)
                    .map(|r| r.return_mean)
                    .fold(f64::NEG_INFINITY, f64::max);
                tracing::info!(
                    "mlrl-learner: resuming at {} steps (iteration {}) from {}",
                    s.env_steps,
                    s.version,
                    dir.display()
                );
            }
            _ => {
                // Evaluation at 0 steps, as every baseline has one.
                let eval0 = learner.evaluate()?;
                tracing::info!("mlrl-learner: 0 steps: eval return {eval0:.1}");
            }
        }
        Ok((learner, procs, logs))
    }

    /// The learner's state as a checkpoint holds it (consistent at the top
    /// of an iteration, before the weights of `version` go out).
    fn state(&self) -> anyhow::Result<checkpoint::LearnerState> {
        Ok(checkpoint::LearnerState {
            format: checkpoint::FORMAT,
            config: self.config_text.clone(),
            version: self.version,
            env_steps: self.env_steps,
            wall_s: self.wall_s(),
            last_train_return: self.last_train_return,
            normaliser: self.obs.stats().clone(),
            minibatch_rng: self.minibatch_rng.clone(),
            eval_rngs: self.evaluator.rngs(),
            returns: self.returns.clone(),
            pretrain: self.pretrain.clone(),
            ratings: self.ratings.as_ref().map(|r| r.snapshot()).transpose()?,
        })
    }

    fn wall_s(&self) -> f64 {
        self.wall_before + self.started.elapsed().as_secs_f64()
    }

    /// 1. Publishes the policy of version `version` (weights and the
    ///    normaliser's statistics); takes this iteration's checkpoint state
    ///    when one is due.
    fn publish(&mut self, procs: &mut Processes) -> anyhow::Result<()> {
        let (m, v) = self.obs.published();
        let weights = [self.ppo.policy_flat(&m, &v), self.ppo.value_flat()].concat();
        procs.transport.publish_weights(
            WeightsHeader {
                version: self.version,
                policy_len: procs.policy_len as u32,
                value_len: procs.value_len as u32,
                stop: 0,
                _pad: 0,
            },
            &weights,
        )?;
        if self.checkpoint_due && self.env_steps < self.config.run.total_steps {
            self.checkpoint_due = false;
            self.pending_checkpoint = Some(checkpoint::Pending::new(&self.state()?)?);
        }
        Ok(())
    }

    /// 2. Receives the K chunks of this version, read in place: the rating
    ///    side cuts its segments from them, the normaliser takes the batch.
    ///    `None`: stopped (SIGINT, SIGTERM), with a checkpoint of this
    ///    iteration where the actors' snapshots allow.
    fn collect(
        &mut self,
        procs: &mut Processes,
        stop: &AtomicBool,
    ) -> anyhow::Result<Option<Collected>> {
        let collect_start = Instant::now();
        let (k, version) = (procs.k, self.version);
        let taken = loop {
            if stop.load(Ordering::Relaxed) {
                // Nothing has changed since the weights went out: a
                // checkpoint of this iteration, from the actors' snapshots.
                let p = match self.pending_checkpoint.take() {
                    Some(p) => p,
                    None => checkpoint::Pending::new(&self.state()?)?,
                };
                let reward = self.ratings.as_ref().map(|r| &r.model);
                let wait = Duration::from_secs(10);
                match checkpoint::write(self.run, &p, &self.ppo, reward, k, wait) {
                    Ok(_) => tracing::info!(
                        "mlrl-learner: stopped; checkpoint at {} steps",
                        self.env_steps
                    ),
                    Err(e) => {
                        tracing::warn!("mlrl-learner: stopped without a new checkpoint: {e:#}")
                    }
                }
                return Ok(None);
            }
            let (ratings, obs, returns) = (&mut self.ratings, &mut self.obs, &mut self.returns);
            let timeout = Duration::from_millis(200);
            match procs
                .transport
                .receive_chunks(k, version, timeout, |chunks| {
                    let rollout = Rollout::new(chunks).map_err(anyhow::Error::msg)?;
                    if let Some(r) = ratings.as_mut() {
                        r.observe(&rollout)?;
                    }
                    let taken = obs.take(&rollout)?;
                    returns.add(&rollout);
                    Ok::<_, anyhow::Error>(taken)
                }) {
                Ok(r) => break r?,
                Err(TransportError::Timeout) => {
                    procs.actors.check()?;
                    pool::check_rater(&mut procs.rater)?;
                }
                Err(e) => return Err(e.into()),
            }
        };
        let (batch, raw_obs) = taken;
        let collect_s = collect_start.elapsed().as_secs_f64();
        if let Some(p) = self.pending_checkpoint.take() {
            let t = Instant::now();
            let reward = self.ratings.as_ref().map(|r| &r.model);
            let size =
                checkpoint::write(self.run, &p, &self.ppo, reward, k, Duration::from_secs(60))?;
            self.checkpoint_s = t.elapsed().as_secs_f64();
            tracing::info!(
                "mlrl-learner: checkpoint at {} steps: {:.1} MB in {:.2} s",
                p.env_steps,
                size as f64 / 1e6,
                self.checkpoint_s
            );
        }
        self.env_steps += self.config.rollout_steps() as u64;
        let finished = self.returns.take_finished();
        if !finished.is_empty() {
            self.last_train_return = mean_se(&finished).0;
        }
        Ok(Some(Collected {
            batch,
            raw_obs,
            collect_s,
        }))
    }

    /// 3. Ratings: a round's queries when due; its ratings (waiting for them
    ///    with `reward.wait_for_ratings`); the reward model fitted when the
    ///    round is complete. Returns the iteration's rating columns (empty
    ///    for PPO), `None` when stopped while waiting.
    fn rate(
        &mut self,
        procs: &mut Processes,
        logs: &mut Logs,
        stop: &AtomicBool,
    ) -> anyhow::Result<Option<BTreeMap<String, f64>>> {
        let mut row = BTreeMap::new();
        let (run, config, env_steps) = (self.run, self.config, self.env_steps);
        let Some(r) = self.ratings.as_mut() else {
            return Ok(Some(row));
        };
        if r.due(env_steps) {
            r.ask(env_steps)?;
            if config.reward.wait_for_ratings {
                let mut last_note = Instant::now();
                while !r.round_complete() && r.pending() > 0 {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    r.poll()?;
                    procs.actors.check()?;
                    pool::check_rater(&mut procs.rater)?;
                    if last_note.elapsed() > Duration::from_secs(30) {
                        tracing::info!(
                            "mlrl-learner: waiting for {} ratings of round {} (mlrl rater ... --run-dir {})",
                            r.pending(),
                            r.rounds(),
                            run.path.display()
                        );
                        last_note = Instant::now();
                    }
                    std::thread::sleep(Duration::from_millis(20));
                }
                if stop.load(Ordering::Relaxed) {
                    tracing::info!(
                        "mlrl-learner: stopped during rating round {}: a resume starts from the last checkpoint",
                        r.rounds()
                    );
                    return Ok(None);
                }
            }
        }
        r.poll()?;
        if r.round_complete() {
            let stats = self.obs.stats();
            let report: RoundReport = r.finish_round(stats.mean(), stats.var())?;
            tracing::info!(
                "mlrl-learner: round {}: {} ratings (classes {:?}), reward model fitted in {:.1} s, r = {:.3} on fresh segments",
                report.round, r.feedback.len(), report.class_counts, report.fit_s, report.pearson
            );
            if let Some(only) = one_class(&report.class_counts) {
                tracing::warn!(
                    "mlrl-learner: every rating so far is class {only}: the reward model \
                     has nothing to tell apart and is not fitted; PPO {} (with the simulated \
                     rater, [simulated_rater] range or calibration bins the returns this policy \
                     reaches)",
                    if self.pretrain.is_some() {
                        "keeps the pre-training reward"
                    } else {
                        "trains on the untrained model's r̂"
                    }
                );
            }
            if let Some(log) = logs.rounds.as_mut() {
                log.write(env_steps, &report).with_context(|| {
                    format!("writing {}", run.file(ratings::ROUND_METRICS).display())
                })?;
            }
        }
        row.insert("ratings".into(), r.feedback.len() as f64);
        row.insert("rounds".into(), r.rounds() as f64);
        Ok(Some(row))
    }

    /// 4. Relabels: the reward PPO trains on — the true one (PPO), the
    ///    reward model's r̂, or, until the model has learned from two classes
    ///    of ratings, PEBBLE's pre-training reward where there is one. Adds
    ///    the reward's diagnostics to the rating columns.
    fn relabel(
        &mut self,
        batch: &Batch,
        raw_obs: &[f32],
        row: &mut BTreeMap<String, f64>,
    ) -> Vec<f32> {
        let rewards: Vec<f32> = match (&self.ratings, self.pretrain.as_mut()) {
            (None, _) => batch.rewards.clone(),
            (Some(r), Some(entropy)) if !r.learned() => {
                entropy.reward(raw_obs, batch.rows, batch.obs_dim)
            }
            (Some(r), _) => r.reward(raw_obs, &batch.actions, batch.rows),
        };
        if let Some(r) = &self.ratings {
            let learned: Vec<f64> = rewards.iter().map(|&x| x as f64).collect();
            let truth: Vec<f64> = batch.rewards.iter().map(|&x| x as f64).collect();
            let (mean, std) = ratings::mean_std(&learned);
            row.insert("reward_mean".into(), mean);
            row.insert("reward_std".into(), std);
            // Diagnostics only: the true reward never reaches the update.
            row.insert("reward_corr".into(), ratings::pearson(&learned, &truth));
            row.insert("reward_learned".into(), r.learned() as u8 as f64);
            row.insert(
                "reward_action_std".into(),
                r.action_std(raw_obs, &batch.actions, batch.rows),
            );
        }
        rewards
    }

    /// 5. The PPO update (SB3's progress: after the rollout is counted),
    ///    with RbRL-KL's push-away from the non-top classes' Gaussians.
    ///    Returns its statistics and its time.
    fn update(&mut self, batch: &Batch) -> anyhow::Result<(PpoStats, f64)> {
        let update_start = Instant::now();
        let (seed, total) = (self.config.run.seed, self.config.run.total_steps);
        tch::manual_seed(rng(seed, Purpose::TorchUpdate(self.version as u32)).gen::<i64>());
        let progress = (1.0 - self.env_steps as f64 / total as f64).max(0.0);
        let stats = match (&self.kl, self.ratings.as_mut()) {
            (Some(push), Some(r)) => {
                let (m, v) = self.obs.published_f64();
                let gaussians = r
                    .feedback
                    .gaussians(&m, &v, push.ridge, push.weights.len())?;
                if self.ppo.kernel() == Kernel::Faer {
                    let mut term = |ctx: &RowsCtx, d_mean: &mut [f32], d_log_std: &mut [f32]| {
                        let rows = PolicyRows {
                            obs: ctx.obs,
                            mean: ctx.mean,
                            log_std: ctx.log_std,
                            obs_dim: ctx.obs_dim,
                            action_dim: ctx.action_dim,
                        };
                        let t = push
                            .terms_by_hand(&gaussians, &rows, d_mean, d_log_std)
                            .ok()?;
                        Some((t.term, t.scalars()))
                    };
                    self.ppo
                        .update_by_hand(batch, progress, &mut self.minibatch_rng, &mut term)
                } else {
                    let mut term = |ctx: &MinibatchCtx| {
                        let policy = PolicyBatch {
                            obs: ctx.obs,
                            mean: ctx.mean,
                            log_std: ctx.log_std,
                        };
                        let t = push.terms(&gaussians, &policy).ok()?;
                        let scalars = t.scalars();
                        Some((t.loss, scalars))
                    };
                    self.ppo
                        .update_with(batch, progress, &mut self.minibatch_rng, &mut term)
                }
            }
            _ => self.ppo.update(batch, progress, &mut self.minibatch_rng),
        };
        self.version += 1;
        Ok((stats, update_start.elapsed().as_secs_f64()))
    }

    /// Evaluates the current policy (`eval.episodes` deterministic
    /// episodes) and appends the row to `eval.csv`.
    fn evaluate(&mut self) -> anyhow::Result<f64> {
        let (m, v) = self.obs.published();
        let flat = self.ppo.policy_flat(&m, &v);
        let returns = self.evaluator.run(&flat)?;
        let (mean, se) = mean_se(&returns);
        self.run
            .append_eval(&EvalRow {
                env_steps: self.env_steps,
                episodes: returns.len(),
                return_mean: mean,
                return_se: se,
            })
            .with_context(|| format!("writing {}", self.run.file(run_dir::EVAL).display()))?;
        Ok(mean)
    }

    /// 6. Evaluates at every multiple of `eval.every_steps` crossed, and at
    ///    the end; saves `policy.json` then (and `policy_best.json` at a new
    ///    best), and a checkpoint is due.
    ///    Returns the evaluation's mean return (NaN where none) and its time.
    fn evaluate_if_due(&mut self) -> anyhow::Result<(f64, f64)> {
        let eval_start = Instant::now();
        let (every, total) = (self.config.eval.every_steps, self.config.run.total_steps);
        let rollout = self.config.rollout_steps() as u64;
        let crossed = self.env_steps / every > (self.env_steps - rollout) / every;
        let mut eval_return = f64::NAN;
        if crossed || self.env_steps >= total {
            eval_return = self.evaluate()?;
            self.save_policy(POLICY_FILE)?;
            if eval_return > self.best_eval {
                self.best_eval = eval_return;
                self.save_policy(BEST_POLICY_FILE)?;
            }
            self.checkpoint_due = self.env_steps < total;
        }
        Ok((eval_return, eval_start.elapsed().as_secs_f64()))
    }

    /// 7. Logs a row of `metrics.csv` (and TensorBoard): the update's and
    ///    the rating columns in `row`, the counters and the step timings.
    fn log(
        &mut self,
        logs: &mut Logs,
        mut row: BTreeMap<String, f64>,
        [collect_s, update_s, eval_s]: [f64; 3],
        eval_return: f64,
    ) -> anyhow::Result<()> {
        let wall_s = self.wall_s();
        for (name, value) in [
            ("iteration", self.version as f64),
            ("env_steps", self.env_steps as f64),
            ("wall_s", wall_s),
            ("sps", self.env_steps as f64 / wall_s),
            ("collect_s", collect_s),
            ("update_s", update_s),
            ("eval_s", eval_s),
            (
                "checkpoint_s",
                std::mem::replace(&mut self.checkpoint_s, f64::NAN),
            ),
            ("train_return", self.last_train_return),
            ("eval_return", eval_return),
        ] {
            row.insert(name.to_string(), value);
        }
        logs.metrics
            .write(&row)
            .with_context(|| format!("writing {}", self.run.file(run_dir::METRICS).display()))?;
        logs.metrics.progress(self.config.run.total_steps, &row);
        Ok(())
    }

    /// Stops the actors and the simulated rater; a finished run keeps its
    /// policy and reward model, and drops its checkpoints.
    fn finish(self, mut procs: Processes, outcome: Outcome) -> anyhow::Result<()> {
        // The stop flag first, then a grace period.
        let _ = procs.transport.publish_weights(
            WeightsHeader {
                version: self.version + 1,
                policy_len: 0,
                value_len: 0,
                stop: 1,
                _pad: 0,
            },
            &[],
        );
        procs.actors.stop(Duration::from_secs(10));
        pool::stop_rater(&mut procs.rater);
        if outcome == Outcome::Done {
            self.save_policy(POLICY_FILE)?;
            if let Some(r) = &self.ratings {
                // The reward model stays with the finished run (its checkpoints go).
                let path = self.run.file(REWARD_FILE);
                r.model
                    .save(&path)
                    .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
            }
        }
        let run = self.run;
        drop(self);
        drop(procs);
        if outcome == Outcome::Done {
            // A finished run needs no checkpoint (a grid's would fill a disk).
            checkpoint::clear(run)?;
        }
        Ok(())
    }

    /// Writes the current policy with the normaliser's statistics into the
    /// run directory's `name` (`policy.json`, `policy_best.json`).
    fn save_policy(&self, name: &str) -> anyhow::Result<()> {
        let config = self.config;
        let (m, v) = self.obs.published();
        let file = PolicyFile {
            task: config.run.task.clone(),
            obs_dim: m.len(),
            action_dim: self.ppo.action_dim(),
            policy_hidden: config.ppo.policy_hidden.clone(),
            value_hidden: config.ppo.value_hidden.clone(),
            activation: config.ppo.activation,
            version: self.version,
            env_steps: self.env_steps,
            gsde_sample_freq: config.ppo.gsde.then_some(config.ppo.gsde_sample_freq),
            policy: self.ppo.policy_flat(&m, &v),
            value: self.ppo.value_flat(),
        };
        let path = self.run.file(name);
        file.write(&path)
            .with_context(|| format!("writing {}", path.display()))
    }
}

impl Logs {
    /// `metrics.csv` with its columns (the rating and KL ones for the
    /// algorithms that have them), and `rating_metrics.csv`: new, or cut back
    /// to the checkpoint `resumed` was taken at.
    fn open(
        run: &RunDir,
        config: &Config,
        resumed: Option<&checkpoint::LearnerState>,
        rates: bool,
        kl: Option<&KlPush>,
    ) -> anyhow::Result<Logs> {
        let mut extra: Vec<String> = Vec::new();
        if rates {
            extra.extend(
                [
                    "ratings",
                    "rounds",
                    "reward_mean",
                    "reward_std",
                    "reward_corr",
                    "reward_learned",
                    "reward_action_std",
                ]
                .map(String::from),
            );
        }
        if let Some(push) = kl {
            extra.extend((0..push.weights.len()).map(|i| format!("kl_class_{i}")));
            extra.extend(["kl_term", "kl_active"].map(String::from));
        }
        let classes = config.rating.classes as usize;
        let round_file = run.file(ratings::ROUND_METRICS);
        Ok(match resumed {
            None => Logs {
                metrics: MetricsWriter::create(&run.file(run_dir::METRICS), &extra)?,
                rounds: match rates {
                    true => Some(ratings::RoundLog::create(&round_file, classes)?),
                    false => None,
                },
            },
            Some(s) => {
                run_dir::keep_rows_upto(&run.file(run_dir::EVAL), "env_steps", s.env_steps as f64)?;
                Logs {
                    metrics: MetricsWriter::resume(&run.file(run_dir::METRICS), &extra, s.version)?,
                    rounds: match rates {
                        true => Some(ratings::RoundLog::resume(
                            &round_file,
                            classes,
                            s.env_steps,
                        )?),
                        false => None,
                    },
                }
            }
        })
    }
}

/// The update's figures under their metrics.csv names.
fn stats_row(s: &PpoStats) -> BTreeMap<String, f64> {
    let mut row: BTreeMap<String, f64> = [
        ("policy_loss", s.policy_loss),
        ("value_loss", s.value_loss),
        ("entropy", s.entropy),
        ("approx_kl", s.approx_kl),
        ("clip_fraction", s.clip_fraction),
        ("explained_variance", s.explained_variance),
        ("learning_rate", s.learning_rate),
        ("clip_range", s.clip_range),
        ("std", s.std),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    row.extend(s.extra.iter().cloned());
    row
}

/// The one class every rating so far fell in, if they all did.
fn one_class(counts: &[usize]) -> Option<usize> {
    let mut present = counts.iter().enumerate().filter(|(_, &c)| c > 0);
    match (present.next(), present.next()) {
        (Some((class, _)), None) => Some(class),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn one_class_is_the_only_class_with_ratings() {
        assert_eq!(super::one_class(&[500, 0, 0]), Some(0));
        assert_eq!(super::one_class(&[0, 0, 7, 0]), Some(2));
        assert_eq!(super::one_class(&[471, 29, 0, 0]), None);
        assert_eq!(super::one_class(&[0, 0]), None);
    }
}
