//! The rating side of the learner's loop (RbRL and RbRL-KL): segments cut
//! from the rollouts, rating rounds on the `[rating]` schedule, queries out
//! and ratings in over the run's rating services, every rating stored in
//! `ratings.jsonl` before it is acknowledged, the rated set that the reward
//! model trains on, and the class statistics of RbRL-KL.
//!
//! Schedule: the first round once `rating.pretrain_steps` environment steps
//! are done, then one every `rating.round_every_steps`, each of
//! `rating.round_size` queries, until `rating.budget` are spent. With
//! `reward.wait_for_ratings` the learner waits for a round's ratings before
//! it trains on (the run is then deterministic whatever the raters' timing:
//! a round's ratings enter the rated set in query order, not arrival order);
//! otherwise ratings are taken as they come, at each iteration.
//!
//! Exactly once (`mlrl_shared::rating_wire`): per source, ratings are taken
//! in seq order without gaps (the next is `last + 1`; a later one waits for
//! the rater to send the missing one again); each is appended to
//! `ratings.jsonl` and fsynced, then applied, then acknowledged. A rating
//! for a segment that was never queried (or was already rated) or with a
//! class outside 0..n is refused with the reason in its ack, and the run
//! goes on. While no query is pending, ratings are left unread (not acked):
//! after a resume, a rater resends those the learner had not stored, and
//! they can only be judged once their round is asked again.
//!
//! Hostile or broken raters: a rater's refused ratings are stored (a line
//! and an fsync each) at most [`REFUSALS_PER_S`] a second per source
//! (bursts of [`REFUSAL_BURST`]) and [`ALL_REFUSALS_PER_S`] in all,
//! whatever the number of sources a flood makes up; past that a source's
//! ratings are left unjudged and unstored, its ack says "rate limited" and
//! keeps `upto` where it was, so a well-behaved rater sends them again
//! later and nothing is lost. Applied ratings are never limited (each needs
//! a pending query). A flood costs the learner a read of the ratings queue
//! per poll (at most its buffer, the rest overflowing), not a disk write a
//! message.
//!
//! Checkpoints ([`Ratings::snapshot`], [`Ratings::resume`]): the whole state
//! but the log, which is never rewritten. A resumed run takes the ratings
//! that `ratings.jsonl` stored after its checkpoint from the log as their
//! segments are queried again (the same ids, the run being deterministic),
//! without asking anyone: none is asked for twice, lost, or applied twice.

use crate::kl::ClassStats;
use crate::reward::{select, FitStats, RatedSet, RewardModel, SegmentRows};
use crate::segments::{Segment, Segmenter};
use anyhow::Context;
use mlrl_shared::config::{Config, QueryPool, QuerySelection};
use mlrl_shared::rating_wire::{to_fixed, AckMsg, QueryHeader};
use mlrl_shared::seeding::{rng, Purpose, Rng};
use mlrl_shared::wire::ChunkHeader;
use mlrl_transport::rating::QueryEnd;
use mlrl_transport::ServiceNames;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

/// `ratings.jsonl` in the run directory: one line per rating received.
pub const RATINGS_LOG: &str = "ratings.jsonl";

/// Refused ratings stored per second from one source, after a burst.
pub const REFUSALS_PER_S: u32 = 20;
/// Refused ratings one source may have stored at once before the rate holds.
pub const REFUSAL_BURST: u32 = 50;
/// Refused ratings stored per second from all sources together.
pub const ALL_REFUSALS_PER_S: u32 = 100;
/// Rate-limited sources told so in one poll (the rest next time).
const LIMITED_ACKS_PER_POLL: usize = 64;

/// The rate limits of [`REFUSALS_PER_S`] and [`ALL_REFUSALS_PER_S`]
/// (`governor`'s GCRA, kept per source in a map shrunk at each poll).
struct RefusalLimits {
    per_source: governor::DefaultKeyedRateLimiter<u64>,
    all: governor::DefaultDirectRateLimiter,
    /// Ratings left unjudged for a limit so far.
    limited: u64,
    /// When the last "rate limited" line went to stderr (one a second).
    told: Option<Instant>,
}

impl RefusalLimits {
    fn new() -> RefusalLimits {
        use governor::{Quota, RateLimiter};
        use std::num::NonZeroU32;
        let nz = |n: u32| NonZeroU32::new(n).expect("a positive constant");
        RefusalLimits {
            per_source: RateLimiter::hashmap(
                Quota::per_second(nz(REFUSALS_PER_S)).allow_burst(nz(REFUSAL_BURST)),
            ),
            all: RateLimiter::direct(
                Quota::per_second(nz(ALL_REFUSALS_PER_S)).allow_burst(nz(2 * REFUSAL_BURST)),
            ),
            limited: 0,
            told: None,
        }
    }

    /// Whether one more refusal of `source` may be stored now (takes it).
    fn allow(&self, source: u64) -> bool {
        self.per_source.check_key(&source).is_ok() && self.all.check().is_ok()
    }
}

/// A query sent and not yet rated.
#[derive(Serialize, Deserialize)]
struct Pending {
    segment: Segment,
    /// Its place among all queries of the run (0, 1, …).
    order: usize,
    round: u64,
}

/// What one finished round did, for `rating_metrics.csv`.
#[derive(Debug, Clone)]
pub struct RoundReport {
    pub round: u64,
    pub ratings: usize,
    pub class_counts: Vec<usize>,
    pub fit: FitStats,
    pub fit_s: f64,
    pub wait_s: f64,
    pub pearson: f64,
    pub spearman: f64,
    pub selection_score: f64,
    /// Whether the model has been fitted on two classes or more.
    pub learned: bool,
}

/// The learner's rating state.
pub struct Ratings {
    classes: u32,
    task: String,
    round_size: usize,
    budget: usize,
    every: u64,
    next_round_at: u64,
    selection: QuerySelection,
    candidates_factor: usize,
    segmenter: Segmenter,
    end: QueryEnd,
    queries_rng: Rng,
    fit_rng: Rng,
    round: u64,
    asked: usize,
    pending: BTreeMap<String, Pending>,
    /// Rated in the current round, waiting to enter the rated set in order.
    staged: Vec<(usize, Segment, u32)>,
    last_applied: HashMap<u64, u64>,
    log: std::fs::File,
    /// Lines in `ratings.jsonl`.
    log_lines: u64,
    /// Resumed runs: ratings stored after the checkpoint, by segment id,
    /// taken when their segment is queried again.
    replay: HashMap<String, u32>,
    last_publish: Instant,
    round_started: Instant,
    last_selection_score: f64,
    pub rated: RatedSet,
    pub class_stats: ClassStats,
    pub model: RewardModel,
    /// Standardise r̂ for PPO (`reward.normalize`) with `reward_norm`.
    normalize: bool,
    /// μ and σ of r̂ over the rated steps, from the last fit; (0, 1) before.
    reward_norm: [f64; 2],
    refused: u64,
    limits: RefusalLimits,
}

impl Ratings {
    pub fn new(
        config: &Config,
        names: &ServiceNames,
        run_dir: &Path,
        obs_dim: usize,
        action_dim: usize,
        state_dim: usize,
    ) -> anyhow::Result<Ratings> {
        Ratings::open(
            config,
            names,
            run_dir,
            (obs_dim, action_dim, state_dim),
            false,
        )
    }

    /// `append`: keep `ratings.jsonl` and write after it (a resume);
    /// otherwise start it empty.
    fn open(
        config: &Config,
        names: &ServiceNames,
        run_dir: &Path,
        (obs_dim, action_dim, state_dim): (usize, usize, usize),
        append: bool,
    ) -> anyhow::Result<Ratings> {
        let r = &config.rating;
        let seed = config.run.seed;
        let steps = r.segment_steps;
        let capacity = (r.round_size * config.reward.candidates_factor).max(1000);
        let end = QueryEnd::create(names, steps * (state_dim + action_dim + 1))
            .context("creating the run's rating services")?;
        let mut init = rng(seed, Purpose::RewardModel(u32::MAX));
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
        let log_path = run_dir.join(RATINGS_LOG);
        let log = if append {
            std::fs::OpenOptions::new()
                .append(true)
                .create(true)
                .open(&log_path)
        } else {
            std::fs::File::create(&log_path)
        }
        .with_context(|| format!("opening {}", log_path.display()))?;
        mlrl_shared::run_dir::sync_dir(run_dir)?;
        Ok(Ratings {
            classes: r.classes,
            task: config.run.task.clone(),
            round_size: r.round_size,
            budget: r.budget,
            every: r.round_every_steps,
            next_round_at: r.pretrain_steps,
            selection: config.reward.query_selection,
            candidates_factor: config.reward.candidates_factor,
            segmenter: match config.reward.query_pool {
                QueryPool::Recent => Segmenter::new(steps, capacity, steps)?,
                QueryPool::History => Segmenter::new(steps, capacity, steps)?
                    .with_reservoir(rng(seed, Purpose::QueryPool)),
            },
            end,
            queries_rng: rng(seed, Purpose::Queries),
            fit_rng: rng(seed, Purpose::RewardModel(0)),
            round: 0,
            asked: 0,
            pending: BTreeMap::new(),
            staged: Vec::new(),
            last_applied: HashMap::new(),
            log,
            log_lines: 0,
            replay: HashMap::new(),
            last_publish: Instant::now(),
            round_started: Instant::now(),
            last_selection_score: f64::NAN,
            rated: RatedSet::new(obs_dim, action_dim, steps, r.classes as usize),
            class_stats: ClassStats::new(r.classes as usize, obs_dim, action_dim),
            model,
            normalize: config.reward.normalize,
            reward_norm: [0.0, 1.0],
            refused: 0,
            limits: RefusalLimits::new(),
        })
    }

    /// The state a checkpoint keeps (everything but the services and the
    /// log file itself).
    pub fn snapshot(&self) -> anyhow::Result<RatingsState> {
        Ok(RatingsState {
            next_round_at: self.next_round_at,
            round: self.round,
            asked: self.asked,
            queries_rng: self.queries_rng.clone(),
            fit_rng: self.fit_rng.clone(),
            pending: self
                .pending
                .iter()
                .map(|(id, p)| {
                    (
                        id.clone(),
                        Pending {
                            segment: p.segment.clone(),
                            order: p.order,
                            round: p.round,
                        },
                    )
                })
                .collect(),
            staged: self.staged.clone(),
            segmenter: bincode::serialize(&self.segmenter).expect("the segmenter serialises"),
            rated: self.rated.clone(),
            class_stats: self.class_stats.to_bytes()?,
            last_selection_score: self.last_selection_score,
            reward_norm: self.reward_norm,
            refused: self.refused,
            log_lines: self.log_lines,
        })
    }

    /// The rating side of a run resumed from `state` (its reward model is
    /// loaded separately): `ratings.jsonl` is kept and appended to; its lines
    /// after the checkpoint's become the replay (their segments' ratings,
    /// applied when the segments are queried again), and every source's
    /// last sequence is the log's, so that raters go on where they were.
    #[allow(clippy::too_many_arguments)]
    pub fn resume(
        config: &Config,
        names: &ServiceNames,
        run_dir: &Path,
        obs_dim: usize,
        action_dim: usize,
        state_dim: usize,
        state: RatingsState,
    ) -> anyhow::Result<Ratings> {
        let log_path = run_dir.join(RATINGS_LOG);
        let lines = read_log(&log_path)?;
        anyhow::ensure!(
            lines.len() as u64 >= state.log_lines,
            "{} has {} lines but the checkpoint counted {}: it was changed or cut",
            log_path.display(),
            lines.len(),
            state.log_lines
        );
        let complete: usize = lines.iter().map(|l| l.text.len() + 1).sum();
        if std::fs::metadata(&log_path)
            .map(|m| m.len() as usize)
            .unwrap_or(0)
            > complete
        {
            // A last line cut short (never acked): cut it off before appending.
            let f = std::fs::OpenOptions::new().write(true).open(&log_path)?;
            f.set_len(complete as u64)?;
            f.sync_all()?;
        }
        let mut r = Ratings::open(
            config,
            names,
            run_dir,
            (obs_dim, action_dim, state_dim),
            true,
        )?;
        r.log_lines = lines.len() as u64;
        for l in &lines {
            let last = r.last_applied.entry(l.source).or_insert(0);
            *last = (*last).max(l.seq);
        }
        r.replay = lines[state.log_lines as usize..]
            .iter()
            .filter(|l| l.applied)
            .map(|l| (l.id.clone(), l.class))
            .collect();
        r.next_round_at = state.next_round_at;
        r.round = state.round;
        r.asked = state.asked;
        r.queries_rng = state.queries_rng;
        r.fit_rng = state.fit_rng;
        r.pending = state.pending.into_iter().collect();
        r.staged = state.staged;
        r.segmenter = bincode::deserialize(&state.segmenter)
            .map_err(|e| anyhow::anyhow!("the checkpoint's segment pool: {e}"))?;
        r.rated = state.rated;
        r.class_stats = ClassStats::from_bytes(&state.class_stats)?;
        r.last_selection_score = state.last_selection_score;
        r.reward_norm = state.reward_norm;
        r.refused = state.refused;
        r.take_replayed();
        Ok(r)
    }

    /// Ratings stored after the checkpoint and not yet taken again.
    pub fn replay_left(&self) -> usize {
        self.replay.len()
    }

    /// Cuts this iteration's chunks into candidate segments.
    pub fn observe(&mut self, chunks: &[(ChunkHeader, &[f64])]) -> anyhow::Result<()> {
        let mut sorted: Vec<&(ChunkHeader, &[f64])> = chunks.iter().collect();
        sorted.sort_by_key(|(h, _)| h.actor);
        for (h, payload) in sorted {
            self.segmenter
                .push(h, payload)
                .map_err(|e| anyhow::anyhow!("segments: {e}"))?;
        }
        Ok(())
    }

    /// Whether a round is due after `env_steps`.
    pub fn due(&self, env_steps: u64) -> bool {
        env_steps >= self.next_round_at && self.asked < self.budget && self.pending.is_empty()
    }

    /// Queries outstanding.
    pub fn pending(&self) -> usize {
        self.pending.len()
    }

    pub fn rounds(&self) -> u64 {
        self.round
    }

    /// Ratings refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Selects and sends the next round's queries.
    pub fn ask(&mut self, env_steps: u64) -> anyhow::Result<()> {
        let m = self.round_size.min(self.budget - self.asked);
        let pool: Vec<&Segment> = self.segmenter.pool().iter().collect();
        if pool.is_empty() {
            return Ok(());
        }
        let m = m.min(pool.len());
        // Candidates: uniform draws of candidates_factor × m (all if fewer).
        let n_cand = (m * self.candidates_factor).min(pool.len());
        let cand = select::uniform(pool.len(), n_cand, &mut self.queries_rng).indices;
        let chosen = match self.selection {
            QuerySelection::Uniform => (0..m).collect::<Vec<usize>>(),
            QuerySelection::Disagreement | QuerySelection::Entropy => {
                let rows = self.rows_of(cand.iter().map(|&i| pool[i]))?;
                let sel = if self.selection == QuerySelection::Disagreement {
                    select::disagreement(&self.model, &rows, m)
                } else {
                    select::entropy(&self.model, &self.rated, &rows, m)
                };
                self.last_selection_score = mean(&sel.scores);
                sel.indices
            }
        };
        let ids: Vec<_> = chosen.iter().map(|&c| pool[cand[c]].id).collect();
        self.round += 1;
        for id in ids {
            let segment = self.segmenter.take(id).expect("a pool segment");
            let order = self.asked;
            self.asked += 1;
            self.pending.insert(
                id.to_string(),
                Pending {
                    segment,
                    order,
                    round: self.round,
                },
            );
        }
        self.next_round_at = env_steps + self.every;
        self.round_started = Instant::now();
        self.take_replayed();
        self.publish()
    }

    /// Stages the pending queries whose rating the log already holds (a
    /// resumed run asking again what it asked before its interruption).
    fn take_replayed(&mut self) {
        if self.replay.is_empty() {
            return;
        }
        let ids: Vec<String> = self
            .pending
            .keys()
            .filter(|id| self.replay.contains_key(*id))
            .cloned()
            .collect();
        for id in ids {
            let class = self.replay.remove(&id).expect("filtered above");
            let p = self.pending.remove(&id).expect("a pending id");
            self.staged.push((p.order, p.segment, class));
        }
    }

    /// (Re)publishes every pending query.
    pub fn publish(&mut self) -> anyhow::Result<()> {
        for (id, p) in &self.pending {
            let s = &p.segment;
            let steps = s.steps();
            let state_dim = s.states.len() / steps;
            let action_dim = s.actions.len() / steps;
            let header = QueryHeader {
                classes: self.classes,
                steps: steps as u32,
                state_dim: state_dim as u32,
                action_dim: action_dim as u32,
                round: p.round,
                id: to_fixed(id).map_err(anyhow::Error::msg)?,
                task: to_fixed(&self.task).map_err(anyhow::Error::msg)?,
                ..Default::default()
            };
            let sa = [s.states.as_slice(), s.actions.as_slice()].concat();
            self.end.publish_query(&header, &sa, &s.rewards)?;
        }
        self.last_publish = Instant::now();
        Ok(())
    }

    /// Takes the ratings that arrived: stores, stages (or applies) and
    /// acknowledges them. Republishes pending queries every 2 s so that
    /// raters that attach late see them.
    pub fn poll(&mut self) -> anyhow::Result<usize> {
        if !self.pending.is_empty() && self.last_publish.elapsed() > Duration::from_secs(2) {
            self.publish()?;
        }
        let mut msgs = self.end.receive_ratings()?;
        if self.pending.is_empty() {
            return Ok(0); // nothing can be judged now: the raters send again
        }
        msgs.sort_by_key(|m| (m.source, m.seq));
        let mut taken = 0;
        let mut acks: BTreeMap<u64, AckMsg> = BTreeMap::new();
        let mut limited: BTreeMap<u64, u64> = BTreeMap::new();
        self.limits.per_source.retain_recent();
        for m in msgs {
            // Not `entry()`: a flood of made-up sources must not grow the map.
            let last = self.last_applied.get(&m.source).copied().unwrap_or(0);
            if m.seq <= last {
                acks.insert(m.source, AckMsg::new(m.source, last, None));
                continue; // sent again before our ack arrived
            }
            if m.seq > last + 1 || limited.contains_key(&m.source) {
                continue; // one before it is missing (a full queue, a limit): it comes again
            }
            let id = m.id();
            let verdict = if m.class >= self.classes {
                Err(format!(
                    "class {} is out of range: this run has {} classes, 0..{}",
                    m.class,
                    self.classes,
                    self.classes - 1
                ))
            } else if !self.pending.contains_key(&id) {
                Err(format!(
                    "segment {id:?} is not a pending query of this run (unknown or already rated)"
                ))
            } else {
                Ok(())
            };
            if verdict.is_err() && !self.limits.allow(m.source) {
                self.limits.limited += 1;
                limited.insert(m.source, m.seq);
                acks.remove(&m.source);
                continue;
            }
            let line = serde_json::json!({
                "source": m.source, "seq": m.seq, "id": id, "class": m.class,
                "applied": verdict.is_ok(), "reason": verdict.as_ref().err(),
            });
            writeln!(self.log, "{line}")
                .and_then(|()| self.log.sync_data())
                .with_context(|| format!("storing a rating in {RATINGS_LOG}"))?;
            self.log_lines += 1;
            self.last_applied.insert(m.source, m.seq);
            match verdict {
                Ok(()) => {
                    let p = self.pending.remove(&id).expect("checked above");
                    self.staged.push((p.order, p.segment, m.class));
                    acks.insert(m.source, AckMsg::new(m.source, m.seq, None));
                    taken += 1;
                }
                Err(reason) => {
                    self.refused += 1;
                    eprintln!(
                        "mlrl-learner: refused rating {} of source {:x}: {reason}",
                        m.seq, m.source
                    );
                    let ack = AckMsg::new(m.source, m.seq, Some((m.seq, &reason)));
                    self.end.publish_ack(&ack)?;
                    acks.remove(&m.source);
                }
            }
        }
        for ack in acks.values() {
            self.end.publish_ack(ack)?;
        }
        if !limited.is_empty() && self.limits.told.is_none_or(|t| t.elapsed().as_secs() >= 1) {
            self.limits.told = Some(Instant::now());
            eprintln!(
                "mlrl-learner: rate limited {} source(s) sending refused ratings ({} left unjudged so far)",
                limited.len(),
                self.limits.limited
            );
        }
        for (&source, &seq) in limited.iter().take(LIMITED_ACKS_PER_POLL) {
            let last = self.last_applied.get(&source).copied().unwrap_or(0);
            let reason = format!(
                "rate limited: more than {REFUSALS_PER_S} refused ratings a second; \
                 not stored, send it again later"
            );
            self.end
                .publish_ack(&AckMsg::new(source, last, Some((seq, &reason))))?;
        }
        Ok(taken)
    }

    /// Ratings left unjudged by the refusal rate limits so far.
    pub fn rate_limited(&self) -> u64 {
        self.limits.limited
    }

    /// Whether every query of the current round has its rating.
    pub fn round_complete(&self) -> bool {
        self.pending.is_empty() && !self.staged.is_empty()
    }

    /// Moves the staged ratings (in query order) into the rated set and the
    /// class statistics, and fits the reward model on all ratings so far,
    /// with the learner's observation statistics `obs_mean`, `obs_var` (used
    /// with `reward.standardize_obs`).
    pub fn finish_round(
        &mut self,
        obs_mean: &[f64],
        obs_var: &[f64],
    ) -> anyhow::Result<RoundReport> {
        let wait_s = self.round_started.elapsed().as_secs_f64();
        let mut staged = std::mem::take(&mut self.staged);
        staged.sort_by_key(|(order, _, _)| *order);
        let n = staged.len();
        for (_, s, class) in &staged {
            let obs: Vec<f32> = s.obs.iter().map(|&x| x as f32).collect();
            let act: Vec<f32> = s.actions.iter().map(|&x| x as f32).collect();
            self.rated
                .push(&obs, &act, *class)
                .map_err(anyhow::Error::msg)?;
            self.class_stats
                .add_obs_actions(*class as usize, &s.obs, &s.actions)?;
        }
        let started = Instant::now();
        self.model.set_obs_stats(obs_mean, obs_var);
        let fit = self.model.fit(&self.rated, &mut self.fit_rng);
        if self.normalize {
            self.reward_norm = self.rated_reward_moments();
        }
        let fit_s = started.elapsed().as_secs_f64();
        let (pearson, spearman) = self.correlation()?;
        Ok(RoundReport {
            round: self.round,
            ratings: n,
            class_counts: self.rated.class_counts().to_vec(),
            fit,
            fit_s,
            wait_s,
            pearson,
            spearman,
            selection_score: self.last_selection_score,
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
        let rows = self.rated.rows();
        let r = self
            .model
            .predict(rows.obs(), rows.actions(), rows.len() * rows.steps());
        let (mu, sigma) = mean_std(&r.iter().map(|&x| x as f64).collect::<Vec<_>>());
        [mu, sigma.max(1e-6)]
    }

    /// Pearson and Spearman correlation of predicted with true segment
    /// return on up to 200 fresh (unrated) segments of the pool.
    fn correlation(&self) -> anyhow::Result<(f64, f64)> {
        let fresh: Vec<&Segment> = self.segmenter.pool().iter().rev().take(200).collect();
        if fresh.len() < 3 {
            return Ok((f64::NAN, f64::NAN));
        }
        let rows = self.rows_of(fresh.iter().copied())?;
        let (pred, _) = self.model.segment_returns(&rows);
        let pred: Vec<f64> = pred.iter().map(|&x| x as f64).collect();
        let truth: Vec<f64> = fresh.iter().map(|s| s.true_return()).collect();
        Ok((
            pearson(&pred, &truth),
            pearson(&ranks(&pred), &ranks(&truth)),
        ))
    }

    fn rows_of<'a>(&self, segs: impl Iterator<Item = &'a Segment>) -> anyhow::Result<SegmentRows> {
        let mut rows = SegmentRows::new(
            self.rated.rows().obs_dim(),
            self.rated.rows().act_dim(),
            self.rated.rows().steps(),
        );
        for s in segs {
            rows.push_f64(&s.obs, &s.actions)
                .map_err(anyhow::Error::msg)?;
        }
        Ok(rows)
    }
}

/// What a checkpoint keeps of [`Ratings`].
#[derive(Serialize, Deserialize)]
pub struct RatingsState {
    next_round_at: u64,
    round: u64,
    asked: usize,
    queries_rng: Rng,
    fit_rng: Rng,
    pending: Vec<(String, Pending)>,
    staged: Vec<(usize, Segment, u32)>,
    /// The [`Segmenter`], bincode.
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

/// One line of `ratings.jsonl`, with its text.
struct LogLine {
    /// The line's text (without its newline).
    text: String,
    source: u64,
    seq: u64,
    id: String,
    class: u32,
    applied: bool,
}

/// Every line of `ratings.jsonl`. A last line cut short (a crash while it
/// was written, before its fsync and so before its ack) is dropped; any
/// other line that does not parse is an error naming it.
fn read_log(path: &Path) -> anyhow::Result<Vec<LogLine>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => anyhow::bail!("cannot read {}: {e}", path.display()),
    };
    let complete = text.ends_with('\n');
    let all: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(all.len());
    for (i, line) in all.iter().enumerate() {
        let parsed = (|| -> Option<LogLine> {
            let v: serde_json::Value = serde_json::from_str(line).ok()?;
            Some(LogLine {
                text: line.to_string(),
                source: v.get("source")?.as_u64()?,
                seq: v.get("seq")?.as_u64()?,
                id: v.get("id")?.as_str()?.to_string(),
                class: u32::try_from(v.get("class")?.as_u64()?).ok()?,
                applied: v.get("applied")?.as_bool()?,
            })
        })();
        match parsed {
            Some(l) => out.push(l),
            None if i + 1 == all.len() && !complete => break,
            None => anyhow::bail!(
                "{}: line {} is not a rating record: {line:?}",
                path.display(),
                i + 1
            ),
        }
    }
    Ok(out)
}

fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        f64::NAN
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}

/// `(x − μ) / σ` in place.
fn standardize(xs: &mut [f32], [mu, sigma]: [f64; 2]) {
    for x in xs {
        *x = ((*x as f64 - mu) / sigma) as f32;
    }
}

/// Mean and population standard deviation (NaN for nothing).
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    let m = mean(xs);
    (
        m,
        mean(&xs.iter().map(|x| (x - m).powi(2)).collect::<Vec<_>>()).sqrt(),
    )
}

/// Pearson's r (NaN when either side is constant).
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    sxy / (sxx * syy).sqrt()
}

/// Ranks with ties averaged (for Spearman's ρ as Pearson's r of ranks).
pub fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = rank;
        }
        i = j + 1;
    }
    r
}

/// `rating_metrics.csv`: one row per finished rating round.
pub const ROUND_METRICS: &str = "rating_metrics.csv";

/// Appends rows to `rating_metrics.csv`.
pub struct RoundLog {
    file: std::fs::File,
    classes: usize,
}

impl RoundLog {
    pub fn create(path: &Path, classes: usize) -> std::io::Result<RoundLog> {
        let mut file = std::fs::File::create(path)?;
        let counts: Vec<String> = (0..classes).map(|i| format!("class_{i}")).collect();
        writeln!(
            file,
            "round,env_steps,ratings_total,ratings_round,{},fit_epochs,fit_loss,fit_accuracy,fit_balanced_accuracy,learned,fit_s,wait_s,pearson,spearman,selection_score",
            counts.join(",")
        )?;
        Ok(RoundLog { file, classes })
    }

    /// Goes on with the file of an interrupted attempt: keeps its rows up to
    /// `env_steps` (the checkpoint's) and appends.
    pub fn resume(path: &Path, classes: usize, env_steps: u64) -> anyhow::Result<RoundLog> {
        mlrl_shared::run_dir::keep_rows_upto(path, "env_steps", env_steps as f64)?;
        let file = std::fs::OpenOptions::new().append(true).open(path)?;
        Ok(RoundLog { file, classes })
    }

    pub fn write(&mut self, env_steps: u64, r: &RoundReport) -> std::io::Result<()> {
        let members = r.fit.members.len().max(1) as f64;
        let avg = |f: &dyn Fn(&crate::reward::MemberFit) -> f64| {
            r.fit.members.iter().map(f).sum::<f64>() / members
        };
        let counts: Vec<String> = (0..self.classes)
            .map(|i| r.class_counts.get(i).copied().unwrap_or(0).to_string())
            .collect();
        let total: usize = r.class_counts.iter().sum();
        let num = |x: f64| {
            if x.is_finite() {
                format!("{x}")
            } else {
                String::new()
            }
        };
        writeln!(
            self.file,
            "{},{env_steps},{total},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.round,
            r.ratings,
            counts.join(","),
            num(avg(&|m| m.epochs as f64)),
            num(avg(&|m| m.loss)),
            num(avg(&|m| m.accuracy)),
            num(avg(&|m| m.balanced_accuracy)),
            r.learned as u8,
            num(r.fit_s),
            num(r.wait_s),
            num(r.pearson),
            num(r.spearman),
            num(r.selection_score),
        )?;
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardised_by_their_own_moments_values_have_mean_0_and_std_1() {
        assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 1.0));
        let mut r = [0.5f32, -0.25, 0.125, 0.75, -0.5];
        let (mu, sigma) = mean_std(&r.map(|x| x as f64));
        standardize(&mut r, [mu, sigma]);
        let (m, s) = mean_std(&r.map(|x| x as f64));
        assert!(m.abs() < 1e-7 && (s - 1.0).abs() < 1e-6, "{m} {s}");
    }

    #[test]
    fn correlations_of_hand_made_data() {
        assert!((pearson(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]) - 1.0).abs() < 1e-12);
        assert!((pearson(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert_eq!(ranks(&[10.0, 30.0, 20.0, 20.0]), [1.0, 4.0, 2.5, 2.5]);
        // Monotone but not linear: Spearman 1, Pearson below 1.
        let x = [1.0, 2.0, 3.0, 4.0];
        let y = [1.0, 4.0, 9.0, 100.0];
        assert!((pearson(&ranks(&x), &ranks(&y)) - 1.0).abs() < 1e-12);
        assert!(pearson(&x, &y) < 0.9);
    }
}
