//! The rating side of the learner's loop (RbRL and RbRL-KL), in three
//! pieces and the reward model they feed:
//!
//! ```text
//!  rollout chunks ──► rounds.rs   segment pool; schedule, budget, query selection
//!                        │  Queue: pending queries ──► link.rs ──► raters
//!                        │                              │ ratings.jsonl (exactly once)
//!                        │  Queue: rated ◄──────────────┘ ◄── ratings
//!                        ▼  (end of round, query order)
//!                     feedback.rs  rated set + class statistics
//!                        ├──► RewardModel::fit   (r̂ for PPO: Ratings::reward)
//!                        └──► Feedback::gaussians (RbRL-KL's push)
//! ```
//!
//! - [`link`]: the run's rating services and the learner's ledger, the
//!   mirror of a rater's store: every rating stored in `ratings.jsonl` and
//!   fsynced before it is applied and acknowledged; refusals and their rate
//!   limits; the replay of a resumed run.
//! - [`rounds`]: the segment pool cut from the rollouts, the `[rating]`
//!   schedule and budget, query selection, and the [`rounds::Queue`] of the
//!   round's pending and rated queries.
//! - [`feedback`]: the [`Feedback`] value, rated set and class statistics,
//!   that the reward model and the KL term both read.
//! - [`report`]: what a round did, for `rating_metrics.csv`.
//!
//! With `reward.wait_for_ratings` the learner waits for a round's ratings
//! before it trains on (the run is then deterministic whatever the raters'
//! timing: a round's ratings enter the feedback in query order, not arrival
//! order); otherwise ratings are taken as they come, at each iteration.
//!
//! Checkpoints ([`Ratings::snapshot`], [`Ratings::resume`]): the whole state
//! but the log, which is never rewritten; a resumed run takes the ratings
//! that `ratings.jsonl` stored after its checkpoint from the log as their
//! segments are queried again (see [`link`]).

pub mod feedback;
pub mod link;
pub mod report;
pub mod rounds;

pub use feedback::Feedback;
pub use link::{Link, ALL_REFUSALS_PER_S, RATINGS_LOG, REFUSALS_PER_S, REFUSAL_BURST};
pub use report::{mean_std, pearson, RoundLog, RoundReport, ROUND_METRICS};
pub use rounds::{Pending, Queue, Rounds, Staged};

use crate::batch::Rollout;
use crate::kl::ClassStats;
use crate::reward::{RatedSet, RewardModel};
use mlrl_shared::config::Config;
use mlrl_shared::seeding::{rng, Purpose, Rng};
use mlrl_transport::ServiceNames;
use report::{ranks, standardize};
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// The learner's rating state: the three pieces, the reward model fitted
/// on the feedback, and r̂'s standardisation for PPO.
pub struct Ratings {
    pub link: Link,
    pub rounds: Rounds,
    pub feedback: Feedback,
    pub model: RewardModel,
    fit_rng: Rng,
    /// Standardise r̂ for PPO (`reward.normalize`) with `reward_norm`.
    normalize: bool,
    /// μ and σ of r̂ over the rated steps, from the last fit; (0, 1) before.
    reward_norm: [f64; 2],
}

/// (obs_dim, action_dim, state_dim) of the run's task.
pub type Dims = (usize, usize, usize);

impl Ratings {
    pub fn new(
        config: &Config,
        names: &ServiceNames,
        run_dir: &Path,
        dims: Dims,
    ) -> anyhow::Result<Ratings> {
        let link = Link::create(
            config.rating.classes,
            &config.run.task,
            names,
            run_dir,
            query_len(config, dims),
        )?;
        Ratings::with_link(config, dims, link)
    }

    fn with_link(
        config: &Config,
        (obs_dim, action_dim, _): Dims,
        link: Link,
    ) -> anyhow::Result<Ratings> {
        let r = &config.rating;
        let mut init = rng(config.run.seed, Purpose::RewardModel(u32::MAX));
        let mut model = RewardModel::new(
            &config.reward,
            r.classes as usize,
            obs_dim,
            action_dim,
            &mut init,
        )
        .map_err(anyhow::Error::msg)?;
        let env = mlrl_actors::Env::new(&config.run.task)?;
        let (low, high) = env.action_bounds();
        model.set_action_bounds(low, high);
        Ok(Ratings {
            link,
            rounds: Rounds::new(config)?,
            feedback: Feedback::new(obs_dim, action_dim, r.segment_steps, r.classes as usize),
            model,
            fit_rng: rng(config.run.seed, Purpose::RewardModel(0)),
            normalize: config.reward.normalize,
            reward_norm: [0.0, 1.0],
        })
    }

    /// The state a checkpoint keeps (everything but the services and the
    /// log file itself).
    pub fn snapshot(&self) -> anyhow::Result<RatingsState> {
        let r = &self.rounds;
        let (pending, staged) = r.queue.snapshot();
        Ok(RatingsState {
            next_round_at: r.next_round_at,
            round: r.round,
            asked: r.asked,
            queries_rng: r.queries_rng.clone(),
            fit_rng: self.fit_rng.clone(),
            pending,
            staged,
            segmenter: postcard::to_stdvec(&r.segmenter).expect("the segmenter serialises"),
            rated: self.feedback.rated.clone(),
            class_stats: self.feedback.class_stats.to_bytes()?,
            last_selection_score: r.last_selection_score,
            reward_norm: self.reward_norm,
            refused: self.link.refused(),
            log_lines: self.link.log_lines(),
        })
    }

    /// The rating side of a run resumed from `state` (its reward model is
    /// loaded separately): see [`Link::resume`] for `ratings.jsonl`.
    pub fn resume(
        config: &Config,
        names: &ServiceNames,
        run_dir: &Path,
        dims: Dims,
        state: RatingsState,
    ) -> anyhow::Result<Ratings> {
        let link = Link::resume(
            config.rating.classes,
            &config.run.task,
            names,
            run_dir,
            query_len(config, dims),
            (state.log_lines, state.refused),
        )?;
        let mut r = Ratings::with_link(config, dims, link)?;
        let rounds = &mut r.rounds;
        rounds.next_round_at = state.next_round_at;
        rounds.round = state.round;
        rounds.asked = state.asked;
        rounds.queries_rng = state.queries_rng;
        rounds.queue = Queue::restore(state.pending, state.staged);
        rounds.segmenter = postcard::from_bytes(&state.segmenter)
            .map_err(|e| anyhow::anyhow!("the checkpoint's segment pool: {e}"))?;
        rounds.last_selection_score = state.last_selection_score;
        r.fit_rng = state.fit_rng;
        r.feedback.rated = state.rated;
        r.feedback.class_stats = ClassStats::from_bytes(&state.class_stats)?;
        r.reward_norm = state.reward_norm;
        r.link.take_replayed(&mut r.rounds.queue);
        Ok(r)
    }

    /// Cuts this iteration's rollout into candidate segments.
    pub fn observe(&mut self, rollout: &Rollout) -> anyhow::Result<()> {
        self.rounds.observe(rollout)
    }

    /// Whether a round is due after `env_steps`.
    pub fn due(&self, env_steps: u64) -> bool {
        self.rounds.due(env_steps)
    }

    /// Queries outstanding.
    pub fn pending(&self) -> usize {
        self.rounds.queue.pending_len()
    }

    pub fn rounds(&self) -> u64 {
        self.rounds.rounds()
    }

    /// Selects and sends the next round's queries (those a resumed run's
    /// log already rated are taken from it).
    pub fn ask(&mut self, env_steps: u64) -> anyhow::Result<()> {
        if self.rounds.ask(env_steps, &self.model, &self.feedback)? {
            self.link.take_replayed(&mut self.rounds.queue);
            self.link.publish(&self.rounds.queue)?;
        }
        Ok(())
    }

    /// Takes the ratings that arrived (see [`Link::poll`]).
    pub fn poll(&mut self) -> anyhow::Result<usize> {
        self.link.poll(&mut self.rounds.queue)
    }

    /// Whether every query of the current round has its rating.
    pub fn round_complete(&self) -> bool {
        self.rounds.queue.complete()
    }

    /// Moves the round's ratings (in query order) into the feedback and
    /// fits the reward model on all ratings so far, with the learner's
    /// observation statistics `obs_mean`, `obs_var` (used with
    /// `reward.standardize_obs`).
    pub fn finish_round(
        &mut self,
        obs_mean: &[f64],
        obs_var: &[f64],
    ) -> anyhow::Result<RoundReport> {
        let wait_s = self.rounds.round_wait_s();
        let rated = self.rounds.queue.take_rated();
        for (s, class) in &rated {
            self.feedback.add(s, *class)?;
        }
        let started = Instant::now();
        self.model.set_obs_stats(obs_mean, obs_var);
        let fit = self.model.fit(&self.feedback.rated, &mut self.fit_rng);
        if self.normalize {
            self.reward_norm = self.rated_reward_moments();
        }
        let fit_s = started.elapsed().as_secs_f64();
        let (pearson, spearman) = self.correlation()?;
        Ok(RoundReport {
            round: self.rounds.rounds(),
            ratings: rated.len(),
            class_counts: self.feedback.class_counts().to_vec(),
            fit,
            fit_s,
            wait_s,
            pearson,
            spearman,
            selection_score: self.rounds.last_selection_score(),
            learned: self.model.learned(),
        })
    }

    /// Whether the reward model has learned from ratings of two classes or
    /// more (until then PPO keeps the pre-training reward, where there is one).
    pub fn learned(&self) -> bool {
        self.model.learned()
    }

    /// The reward PPO trains on for `rows` (observation, action) rows: the
    /// ensemble mean r̂, standardised with the rated steps' μ and σ when
    /// `reward.normalize` is on.
    pub fn reward(&self, obs: &[f32], actions: &[f32], rows: usize) -> Vec<f32> {
        let mut r = self.model.predict(obs, actions, rows);
        if self.normalize {
            standardize(&mut r, self.reward_norm);
        }
        r
    }

    /// How much r̂ moves with the action alone, as PPO's advantage sees it:
    /// the std of r̂(s, a) − r̂(s, a′) over up to 2048 rows of the batch
    /// (every `rows / 2048`-th), a′ the action of the row half the batch
    /// away (another env's, so one the policy takes elsewhere), divided by
    /// √2 and by the std of r̂(s, a) over the same rows: 0 when r̂ ignores the
    /// action, about 1 when the action explains as much of r̂ as the state.
    /// NaN for a model of the observation only or before it has learned.
    pub fn action_std(&self, obs: &[f32], actions: &[f32], rows: usize) -> f64 {
        if !self.model.uses_actions() || !self.model.learned() || rows < 2 {
            return f64::NAN;
        }
        let (o, a) = (obs.len() / rows, actions.len() / rows);
        let stride = rows.div_ceil(2048);
        let picked: Vec<usize> = (0..rows).step_by(stride).collect();
        let (mut so, mut sa, mut sb) = (Vec::new(), Vec::new(), Vec::new());
        for &i in &picked {
            let j = (i + rows / 2) % rows;
            so.extend_from_slice(&obs[i * o..(i + 1) * o]);
            sa.extend_from_slice(&actions[i * a..(i + 1) * a]);
            sb.extend_from_slice(&actions[j * a..(j + 1) * a]);
        }
        let n = picked.len();
        let here: Vec<f64> = self
            .model
            .predict(&so, &sa, n)
            .iter()
            .map(|&x| x as f64)
            .collect();
        let other = self.model.predict(&so, &sb, n);
        let diff: Vec<f64> = here
            .iter()
            .zip(&other)
            .map(|(&x, &y)| x - y as f64)
            .collect();
        mean_std(&diff).1 / std::f64::consts::SQRT_2 / mean_std(&here).1
    }

    /// μ and σ (population, floored at 1e-6 so that a constant r̂ is not
    /// divided by zero) of r̂ over every step of the rated segments.
    fn rated_reward_moments(&self) -> [f64; 2] {
        let rows = self.feedback.rated.rows();
        let r = self
            .model
            .predict(rows.obs(), rows.actions(), rows.len() * rows.steps());
        let (mu, sigma) = mean_std(&r.iter().map(|&x| x as f64).collect::<Vec<_>>());
        [mu, sigma.max(1e-6)]
    }

    /// Pearson and Spearman correlation of predicted with true segment
    /// return on up to 200 fresh (unrated) segments of the pool.
    fn correlation(&self) -> anyhow::Result<(f64, f64)> {
        let fresh = self.rounds.fresh(200);
        if fresh.len() < 3 {
            return Ok((f64::NAN, f64::NAN));
        }
        let rows = self.feedback.rows_of(fresh.iter().copied())?;
        let (pred, _) = self.model.segment_returns(&rows);
        let pred: Vec<f64> = pred.iter().map(|&x| x as f64).collect();
        let truth: Vec<f64> = fresh.iter().map(|s| s.true_return()).collect();
        Ok((
            pearson(&pred, &truth),
            pearson(&ranks(&pred), &ranks(&truth)),
        ))
    }
}

/// A query's length in f64s: a segment's states, actions and rewards.
fn query_len(config: &Config, (_, action_dim, state_dim): Dims) -> usize {
    config.rating.segment_steps * (state_dim + action_dim + 1)
}

/// What a checkpoint keeps of [`Ratings`]. Its fields, in this order, are
/// the checkpoint format's (postcard): a change is a new `checkpoint::FORMAT`.
#[derive(Serialize, Deserialize)]
pub struct RatingsState {
    next_round_at: u64,
    round: u64,
    asked: usize,
    queries_rng: Rng,
    fit_rng: Rng,
    pending: Vec<(String, Pending)>,
    staged: Vec<Staged>,
    /// The [`crate::segments::Segmenter`], postcard.
    segmenter: Vec<u8>,
    rated: RatedSet,
    /// [`ClassStats::to_bytes`].
    class_stats: Vec<u8>,
    last_selection_score: f64,
    reward_norm: [f64; 2],
    refused: u64,
    /// Lines of `ratings.jsonl` that this state has taken in.
    log_lines: u64,
}
