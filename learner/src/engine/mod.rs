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
//! Synchronous: every update uses only chunks of the current policy version,
//! so a run is deterministic for its config and seed (with one libtorch thread
//! on the CPU). The observation normaliser follows SB3's `VecNormalize` except
//! that its statistics are updated once per rollout, after it, rather than per
//! step: the actors and the update see the same fixed statistics.
//!
//! Checkpoints (`checkpoint.rs`) are taken at the top of the iteration after
//! each evaluation, and on SIGINT/SIGTERM while the actors collect; a run
//! with a checkpoint resumes from it and, synchronous, writes the same
//! metrics as a run never interrupted.

pub mod checkpoint;
pub mod episodes;
pub mod eval;
pub mod metrics;
pub mod pool;
pub mod ratings;
pub mod tensorboard;

use crate::batch::{advantages, gather, Batch, Rollout};
use crate::gae::Discount;
use crate::kl::{KlPush, PolicyBatch};
use crate::ppo::MinibatchCtx;
use crate::ppo::{Ppo, PpoStats};
use crate::reward::StateEntropy;
use crate::stats::running::RunningMeanVar;
use anyhow::Context;
use episodes::EpisodeReturns;
use eval::{mean_se, Evaluator};
use metrics::MetricsWriter;
use mlrl_actors::policy::{OBS_CLIP, OBS_EPS};
use mlrl_shared::config::{Algorithm, Config, CpuKernels, Device, RaterChoice};
use mlrl_shared::policy_file::{PolicyFile, POLICY_FILE};
use mlrl_shared::run_dir::{self, EvalRow, RunDir};
use mlrl_shared::seeding::{rng, Purpose};
use mlrl_shared::wire::{ChunkLayout, WeightsHeader};
use mlrl_transport::{ChunkSource, LearnerEnd, ServiceNames, TransportError, WeightsSink};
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
        eprintln!("mlrl-learner: CPU kernels pinned to {kernels:?} (learner.cpu_kernels)");
    }
    Ok(())
}

/// Trains the run in `run` until `run.total_steps` or until `stop` is set.
pub fn train(run: &RunDir, config: &Config, stop: &AtomicBool) -> anyhow::Result<Outcome> {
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
    let k = config.actors.processes;
    let mut ppo = Ppo::new(obs_dim, action_dim, &config.ppo, dev);
    ppo.set_threads(match config.learner.threads {
        0 => tch::get_num_threads().max(1) as usize,
        n => n,
    });
    let mut normaliser = RunningMeanVar::new(obs_dim);
    let mut evaluator = Evaluator::new(config)?;
    if let Some(found) = &resume {
        ppo.load(found.ppo_file())?;
        normaliser = found.state.normaliser.clone();
        minibatch_rng = found.state.minibatch_rng.clone();
        evaluator.set_rngs(found.state.eval_rngs.clone());
    }
    let discount = Discount {
        gamma: config.ppo.gamma as f32,
        lambda: config.ppo.gae_lambda as f32,
    };

    let names = ServiceNames::for_run(&run.path)?;
    let (policy_len, value_len) = {
        let (m, v) = obs_stats(&normaliser, config);
        (ppo.policy_flat(&m, &v).len(), ppo.value_flat().len())
    };
    let mut transport = LearnerEnd::create(&names, k, layout.len(), policy_len + value_len)
        .context("creating the run's shared-memory services")?;
    let algorithm = config.run.algorithm;
    let resumed_ratings = resume.as_ref().and_then(|f| {
        f.state
            .ratings
            .as_ref()
            .map(|_| (f.reward_file(), bincode::serialize(&f.state.ratings)))
    });
    let mut ratings = match (algorithm.uses_ratings(), resume.as_ref()) {
        (false, _) => None,
        (true, None) => Some(Ratings::new(
            config,
            &names,
            &run.path,
            (obs_dim, action_dim, layout.state_dim),
        )?),
        (true, Some(found)) => {
            let (reward_file, bytes) =
                resumed_ratings.context("a rating run's checkpoint without its rating state")?;
            let state: Option<ratings::RatingsState> = bincode::deserialize(&bytes?)?;
            let mut r = Ratings::resume(
                config,
                &names,
                &run.path,
                (obs_dim, action_dim, layout.state_dim),
                state.context("a rating run's checkpoint without its rating state")?,
            )?;
            r.model.load(&reward_file).map_err(anyhow::Error::msg)?;
            eprintln!(
                "mlrl-learner: resuming from {} ({} ratings stored after it to take again)",
                found.dir.display(),
                r.link.replay_left()
            );
            Some(r)
        }
    };
    let kl = (algorithm == Algorithm::RbrlKl)
        .then(|| KlPush::new(&config.kl, config.rating.classes, obs_dim + action_dim));
    let mut pretrain = (ratings.is_some() && config.reward.pretrain_entropy)
        .then(|| StateEntropy::new(config.reward.pretrain_knn));
    if let Some(found) = &resume {
        if let (Some(p), Some(saved)) = (pretrain.as_mut(), &found.state.pretrain) {
            *p = saved.clone();
        }
    }
    let mut actors = ActorPool::spawn_from(&pool::actor_binary()?, &run.path, k, |i| {
        resume.as_ref().map(|f| f.actor_file(i))
    })?;
    let mut rater = match (&ratings, config.rating.rater) {
        (Some(_), RaterChoice::Simulated) => Some(pool::spawn_rater(&run.path)?),
        _ => None,
    };

    let mut extra_columns: Vec<String> = Vec::new();
    if ratings.is_some() {
        extra_columns.extend(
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
    if let Some(push) = &kl {
        extra_columns.extend((0..push.weights.len()).map(|i| format!("kl_class_{i}")));
        extra_columns.extend(["kl_term", "kl_active"].map(String::from));
    }
    let classes = config.rating.classes as usize;
    let (mut metrics, mut round_log) = match &resume {
        None => (
            MetricsWriter::create(&run.file(run_dir::METRICS), &extra_columns)?,
            match &ratings {
                Some(_) => Some(ratings::RoundLog::create(
                    &run.file(ratings::ROUND_METRICS),
                    classes,
                )?),
                None => None,
            },
        ),
        Some(found) => {
            let s = &found.state;
            run_dir::keep_rows_upto(&run.file(run_dir::EVAL), "env_steps", s.env_steps as f64)?;
            (
                MetricsWriter::resume(&run.file(run_dir::METRICS), &extra_columns, s.version)?,
                match &ratings {
                    Some(_) => Some(ratings::RoundLog::resume(
                        &run.file(ratings::ROUND_METRICS),
                        classes,
                        s.env_steps,
                    )?),
                    None => None,
                },
            )
        }
    };
    let total = config.run.total_steps;
    let rollout = config.rollout_steps() as u64;
    let every = config.eval.every_steps;
    let mut env_steps = 0u64;
    let mut version = 0u64;
    let mut returns = EpisodeReturns::default();
    let mut last_train_return = f64::NAN;
    let mut wall_before = 0.0;
    if let Some(found) = &resume {
        let s = &found.state;
        (env_steps, version, wall_before) = (s.env_steps, s.version, s.wall_s);
        returns = s.returns.clone();
        last_train_return = s.last_train_return;
        eprintln!(
            "mlrl-learner: resuming at {env_steps} steps (iteration {version}) from {}",
            found.dir.display()
        );
    } else {
        // Evaluation at 0 steps, as every baseline has one.
        let (m, v) = obs_stats(&normaliser, config);
        let flat = ppo.policy_flat(&m, &v);
        let eval0 = evaluate(&mut evaluator, &flat, run, 0)?;
        eprintln!("mlrl-learner: 0 steps: eval return {eval0:.1}");
    }
    drop(resume);
    let mut checkpoint_due = false;
    let mut checkpoint_s = f64::NAN;
    // The learner's state as a checkpoint holds it (consistent at the top of
    // an iteration, before the weights of `version` go out).
    macro_rules! learner_state {
        () => {
            checkpoint::LearnerState {
                format: checkpoint::FORMAT,
                config: config_text.clone(),
                version,
                env_steps,
                wall_s: wall_before + started.elapsed().as_secs_f64(),
                last_train_return,
                normaliser: normaliser.clone(),
                minibatch_rng: minibatch_rng.clone(),
                eval_rngs: evaluator.rngs(),
                returns: returns.clone(),
                pretrain: pretrain.clone(),
                ratings: ratings.as_ref().map(|r| r.snapshot()).transpose()?,
            }
        };
    }

    let outcome = loop {
        // 1. Publish the policy of version `version`.
        let (m, v) = obs_stats(&normaliser, config);
        let weights = [ppo.policy_flat(&m, &v), ppo.value_flat()].concat();
        transport.publish_weights(
            WeightsHeader {
                version,
                policy_len: policy_len as u32,
                value_len: value_len as u32,
                stop: 0,
                _pad: 0,
            },
            &weights,
        )?;
        if env_steps >= total {
            break Outcome::Done;
        }
        let mut pending_checkpoint = if checkpoint_due {
            checkpoint_due = false;
            Some(checkpoint::Pending::new(&learner_state!())?)
        } else {
            None
        };

        // 2. Receive the K chunks of this version, read in place.
        let collect_start = Instant::now();
        let received = loop {
            if stop.load(Ordering::Relaxed) {
                // Nothing has changed since the weights went out: a
                // checkpoint of this iteration, from the actors' snapshots.
                let p = match pending_checkpoint.take() {
                    Some(p) => p,
                    None => checkpoint::Pending::new(&learner_state!())?,
                };
                let reward = ratings.as_ref().map(|r| &r.model);
                match checkpoint::write(run, &p, &ppo, reward, k, Duration::from_secs(10)) {
                    Ok(_) => eprintln!("mlrl-learner: stopped; checkpoint at {env_steps} steps"),
                    Err(e) => eprintln!("mlrl-learner: stopped without a new checkpoint: {e:#}"),
                }
                break None;
            }
            match transport.receive_chunks(k, version, Duration::from_millis(200), |chunks| {
                let rollout = Rollout::new(chunks).map_err(anyhow::Error::msg)?;
                if let Some(r) = ratings.as_mut() {
                    r.observe(&rollout)?;
                }
                take_rollout(&rollout, &mut normaliser, config, &mut returns)
            }) {
                Ok(r) => break Some(r?),
                Err(TransportError::Timeout) => {
                    actors.check()?;
                    pool::check_rater(&mut rater)?;
                }
                Err(e) => return Err(e.into()),
            }
        };
        let Some((mut batch, raw_obs)) = received else {
            break Outcome::Interrupted;
        };
        let collect_s = collect_start.elapsed().as_secs_f64();
        if let Some(p) = pending_checkpoint.take() {
            let t = Instant::now();
            let reward = ratings.as_ref().map(|r| &r.model);
            let size = checkpoint::write(run, &p, &ppo, reward, k, Duration::from_secs(60))?;
            checkpoint_s = t.elapsed().as_secs_f64();
            eprintln!(
                "mlrl-learner: checkpoint at {} steps: {:.1} MB in {checkpoint_s:.2} s",
                p.env_steps,
                size as f64 / 1e6
            );
        }
        env_steps += rollout;
        let finished = returns.take_finished();
        if !finished.is_empty() {
            last_train_return = mean_se(&finished).0;
        }

        // 3. Ratings: a round's queries when due; its ratings (waiting for
        //    them with reward.wait_for_ratings); the reward model fitted.
        let mut rating_row: BTreeMap<String, f64> = BTreeMap::new();
        if let Some(r) = ratings.as_mut() {
            if r.due(env_steps) {
                r.ask(env_steps)?;
                if config.reward.wait_for_ratings {
                    let mut last_note = Instant::now();
                    while !r.round_complete() && r.pending() > 0 {
                        if stop.load(Ordering::Relaxed) {
                            break;
                        }
                        r.poll()?;
                        actors.check()?;
                        pool::check_rater(&mut rater)?;
                        if last_note.elapsed() > Duration::from_secs(30) {
                            eprintln!(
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
                        eprintln!(
                            "mlrl-learner: stopped during rating round {}: a resume starts from the last checkpoint",
                            r.rounds()
                        );
                        break Outcome::Interrupted;
                    }
                }
            }
            r.poll()?;
            if r.round_complete() {
                let report: RoundReport = r.finish_round(normaliser.mean(), normaliser.var())?;
                eprintln!(
                    "mlrl-learner: round {}: {} ratings (classes {:?}), reward model fitted in {:.1} s, r = {:.3} on fresh segments",
                    report.round, r.feedback.len(), report.class_counts, report.fit_s, report.pearson
                );
                if let Some(only) = one_class(&report.class_counts) {
                    eprintln!(
                        "mlrl-learner: warning: every rating so far is class {only}: the reward model \
                         has nothing to tell apart and is not fitted; PPO {} (with the simulated \
                         rater, [simulated_rater] range or calibration bins the returns this policy \
                         reaches)",
                        if pretrain.is_some() {
                            "keeps the pre-training reward"
                        } else {
                            "trains on the untrained model's r̂"
                        }
                    );
                }
                if let Some(log) = round_log.as_mut() {
                    log.write(env_steps, &report).with_context(|| {
                        format!("writing {}", run.file(ratings::ROUND_METRICS).display())
                    })?;
                }
            }
            rating_row.insert("ratings".into(), r.feedback.len() as f64);
            rating_row.insert("rounds".into(), r.rounds() as f64);
        }

        // 4. Relabel: the reward PPO trains on, then GAE on it.
        //    Until the reward model has learned from two classes of ratings,
        //    PPO keeps the pre-training reward (where there is one).
        let rewards: Vec<f32> = match (&ratings, pretrain.as_mut()) {
            (None, _) => batch.rewards.clone(),
            (Some(r), Some(entropy)) if !r.learned() => {
                entropy.reward(&raw_obs, batch.rows, batch.obs_dim)
            }
            (Some(r), _) => r.reward(&raw_obs, &batch.actions, batch.rows),
        };
        if let Some(r) = &ratings {
            let learned: Vec<f64> = rewards.iter().map(|&x| x as f64).collect();
            let truth: Vec<f64> = batch.rewards.iter().map(|&x| x as f64).collect();
            let (mean, std) = ratings::mean_std(&learned);
            rating_row.insert("reward_mean".into(), mean);
            rating_row.insert("reward_std".into(), std);
            // Diagnostics only: the true reward never reaches the update.
            rating_row.insert("reward_corr".into(), ratings::pearson(&learned, &truth));
            rating_row.insert("reward_learned".into(), r.learned() as u8 as f64);
            rating_row.insert(
                "reward_action_std".into(),
                r.action_std(&raw_obs, &batch.actions, batch.rows),
            );
        }
        advantages(&mut batch, &rewards, discount);

        // 5. PPO update (SB3's progress: after the rollout is counted), with
        //    RbRL-KL's push-away from the non-top classes' Gaussians.
        let update_start = Instant::now();
        tch::manual_seed(rng(seed, Purpose::TorchUpdate(version as u32)).gen::<i64>());
        let progress = (1.0 - env_steps as f64 / total as f64).max(0.0);
        let stats = match (&kl, ratings.as_mut()) {
            (Some(push), Some(r)) => {
                let m: Vec<f64> = normaliser.mean().to_vec();
                let v: Vec<f64> = normaliser.var().to_vec();
                let (m, v) = if config.ppo.normalize_obs {
                    (m, v)
                } else {
                    (vec![0.0; m.len()], vec![1.0 - OBS_EPS; v.len()])
                };
                let gaussians = r
                    .feedback
                    .gaussians(&m, &v, push.ridge, push.weights.len())?;
                let mut term = |ctx: &MinibatchCtx| {
                    let t = push
                        .terms(
                            &gaussians,
                            &PolicyBatch {
                                obs: ctx.obs,
                                mean: ctx.mean,
                                log_std: ctx.log_std,
                            },
                        )
                        .ok()?;
                    let scalars = t.scalars();
                    Some((t.loss, scalars))
                };
                ppo.update_with(&batch, progress, &mut minibatch_rng, &mut term)
            }
            _ => ppo.update(&batch, progress, &mut minibatch_rng),
        };
        let update_s = update_start.elapsed().as_secs_f64();
        version += 1;

        // 6. Evaluate at every multiple of eval.every_steps crossed, and at the end.
        let eval_start = Instant::now();
        let crossed = env_steps / every > (env_steps - rollout) / every;
        let mut eval_return = f64::NAN;
        if crossed || env_steps >= total {
            let (m, v) = obs_stats(&normaliser, config);
            let flat = ppo.policy_flat(&m, &v);
            eval_return = evaluate(&mut evaluator, &flat, run, env_steps)?;
            save_policy(run, config, &ppo, &normaliser, version, env_steps)?;
            checkpoint_due = env_steps < total;
        }
        let eval_s = eval_start.elapsed().as_secs_f64();

        // 7. Log.
        let wall_s = wall_before + started.elapsed().as_secs_f64();
        let sps = env_steps as f64 / wall_s;
        let mut row = stats_row(&stats);
        row.extend(rating_row);
        for (name, value) in [
            ("iteration", version as f64),
            ("env_steps", env_steps as f64),
            ("wall_s", wall_s),
            ("sps", sps),
            ("collect_s", collect_s),
            ("update_s", update_s),
            ("eval_s", eval_s),
            (
                "checkpoint_s",
                std::mem::replace(&mut checkpoint_s, f64::NAN),
            ),
            ("train_return", last_train_return),
            ("eval_return", eval_return),
        ] {
            row.insert(name.to_string(), value);
        }
        metrics
            .write(&row)
            .with_context(|| format!("writing {}", run.file(run_dir::METRICS).display()))?;
        metrics.progress(total, &row);
    };

    // Stop the actors: the stop flag first, then a grace period.
    let _ = transport.publish_weights(
        WeightsHeader {
            version: version + 1,
            policy_len: 0,
            value_len: 0,
            stop: 1,
            _pad: 0,
        },
        &[],
    );
    actors.stop(Duration::from_secs(10));
    pool::stop_rater(&mut rater);
    if outcome == Outcome::Done {
        save_policy(run, config, &ppo, &normaliser, version, env_steps)?;
        if let Some(r) = &ratings {
            // The reward model stays with the finished run (its checkpoints go).
            let path = run.file(REWARD_FILE);
            r.model
                .save(&path)
                .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
        }
    }
    drop(ratings);
    drop(transport);
    if outcome == Outcome::Done {
        // A finished run needs no checkpoint (a grid's would fill a disk).
        checkpoint::clear(run)?;
    }
    Ok(outcome)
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

/// The normaliser's mean and variance as the actors receive them (f32), or
/// mean 0 and variance 1 − 1e-8 (the identity) when `ppo.normalize_obs` is off.
fn obs_stats(normaliser: &RunningMeanVar, config: &Config) -> (Vec<f32>, Vec<f32>) {
    if config.ppo.normalize_obs {
        (
            normaliser.mean().iter().map(|&x| x as f32).collect(),
            normaliser.var().iter().map(|&x| x as f32).collect(),
        )
    } else {
        let d = normaliser.dim();
        (vec![0.0; d], vec![(1.0 - OBS_EPS) as f32; d])
    }
}

/// One iteration's batch from the rollout (borrowed in place), and its raw
/// observations (f32, for the reward model): gathered in actor → env → step
/// order (advantages still to compute), observations
/// normalised with the statistics the actors used (as they computed it, in
/// f64 from the raw observation), then the normaliser updated with the raw
/// observations and the episode returns followed.
fn take_rollout(
    rollout: &Rollout,
    normaliser: &mut RunningMeanVar,
    config: &Config,
    returns: &mut EpisodeReturns,
) -> anyhow::Result<(Batch, Vec<f32>)> {
    let mut batch = gather(rollout).map_err(anyhow::Error::msg)?;
    let raw_obs = batch.obs.clone();
    let (mean, var) = obs_stats(normaliser, config);
    let std: Vec<f64> = var.iter().map(|&v| (v as f64 + OBS_EPS).sqrt()).collect();
    let o = batch.obs_dim;
    let mut row = 0;
    for (h, payload) in rollout.chunks() {
        let l = ChunkLayout::from_header(h);
        // The obs region is [env][step][obs]: the batch's row order.
        let raw = &payload[l.obs()];
        for (i, &x) in raw.iter().enumerate() {
            let j = i % o;
            batch.obs[row * o + i] =
                ((x - mean[j] as f64) / std[j]).clamp(-OBS_CLIP, OBS_CLIP) as f32;
        }
        row += l.envs * l.steps;
        if config.ppo.normalize_obs {
            normaliser
                .update(raw)
                .map_err(|e| anyhow::anyhow!("observation statistics: {e:?}"))?;
        }
    }
    returns.add(rollout);
    Ok((batch, raw_obs))
}

fn evaluate(
    evaluator: &mut Evaluator,
    flat: &[f32],
    run: &RunDir,
    env_steps: u64,
) -> anyhow::Result<f64> {
    let returns = evaluator.run(flat)?;
    let (mean, se) = mean_se(&returns);
    run.append_eval(&EvalRow {
        env_steps,
        episodes: returns.len(),
        return_mean: mean,
        return_se: se,
    })
    .with_context(|| format!("writing {}", run.file(run_dir::EVAL).display()))?;
    Ok(mean)
}

/// The one class every rating so far fell in, if they all did.
fn one_class(counts: &[usize]) -> Option<usize> {
    let mut present = counts.iter().enumerate().filter(|(_, &c)| c > 0);
    match (present.next(), present.next()) {
        (Some((class, _)), None) => Some(class),
        _ => None,
    }
}

fn save_policy(
    run: &RunDir,
    config: &Config,
    ppo: &Ppo,
    normaliser: &RunningMeanVar,
    version: u64,
    env_steps: u64,
) -> anyhow::Result<()> {
    let (m, v) = obs_stats(normaliser, config);
    let file = PolicyFile {
        task: config.run.task.clone(),
        obs_dim: normaliser.dim(),
        action_dim: ppo.action_dim(),
        policy_hidden: config.ppo.policy_hidden.clone(),
        value_hidden: config.ppo.value_hidden.clone(),
        activation: config.ppo.activation,
        version,
        env_steps,
        gsde_sample_freq: config.ppo.gsde.then_some(config.ppo.gsde_sample_freq),
        policy: ppo.policy_flat(&m, &v),
        value: ppo.value_flat(),
    };
    let path = run.file(POLICY_FILE);
    file.write(&path)
        .with_context(|| format!("writing {}", path.display()))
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
