//! The rounds: which segments are asked about, and when. Segments are cut
//! from every rollout into a pool ([`Segmenter`]: the newest, or with
//! `reward.query_pool = "history"` a uniform reservoir since step 0); on the
//! `[rating]` schedule a round picks its queries from the pool (uniform
//! candidates, then `reward.query_selection`) into the [`Queue`], where they
//! wait for their ratings.
//!
//! Schedule: the first round once `rating.pretrain_steps` environment steps
//! are done, then one every `rating.round_every_steps`, each of
//! `rating.round_size` queries, until `rating.budget` are spent (the
//! `calibrated` protocol sets these in `Config::load`). A round is not due
//! while queries of the last one are pending.

use super::feedback::Feedback;
use crate::batch::Rollout;
use crate::reward::{select, RewardModel};
use crate::segments::{Segment, Segmenter};
use mlrl_shared::config::{Config, QueryPool, QuerySelection};
use mlrl_shared::seeding::{rng, Purpose, Rng};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::time::Instant;

/// A query sent and not yet rated.
#[derive(Clone, Serialize, Deserialize)]
pub struct Pending {
    pub segment: Segment,
    /// Its place among all queries of the run (0, 1, …).
    pub order: usize,
    pub round: u64,
}

/// A rated query waiting for its round's end: (its order, the segment, the class).
pub type Staged = (usize, Segment, u32);

/// The queries of the current round: pending (sent, not rated) and staged
/// (rated, waiting for the round to end to enter the [`Feedback`] in query
/// order, whatever order the ratings came in).
#[derive(Default)]
pub struct Queue {
    pending: BTreeMap<String, Pending>,
    staged: Vec<Staged>,
}

impl Queue {
    pub fn pending(&self) -> impl Iterator<Item = (&String, &Pending)> {
        self.pending.iter()
    }

    pub fn pending_ids(&self) -> impl Iterator<Item = &str> {
        self.pending.keys().map(String::as_str)
    }

    pub fn pending_len(&self) -> usize {
        self.pending.len()
    }

    pub fn is_pending(&self, id: &str) -> bool {
        self.pending.contains_key(id)
    }

    /// Moves the pending query `id` to the staged ones with its `class`
    /// (false when `id` is not pending).
    pub fn rate(&mut self, id: &str, class: u32) -> bool {
        match self.pending.remove(id) {
            Some(p) => {
                self.staged.push((p.order, p.segment, class));
                true
            }
            None => false,
        }
    }

    /// Whether every query of the round has its rating.
    pub fn complete(&self) -> bool {
        self.pending.is_empty() && !self.staged.is_empty()
    }

    /// The round's rated segments in query order, leaving none staged.
    pub fn take_rated(&mut self) -> Vec<(Segment, u32)> {
        let mut staged = std::mem::take(&mut self.staged);
        staged.sort_by_key(|(order, _, _)| *order);
        staged.into_iter().map(|(_, s, c)| (s, c)).collect()
    }

    /// What a checkpoint keeps: (pending, staged).
    pub fn snapshot(&self) -> (Vec<(String, Pending)>, Vec<Staged>) {
        (
            self.pending
                .iter()
                .map(|(id, p)| (id.clone(), p.clone()))
                .collect(),
            self.staged.clone(),
        )
    }

    pub fn restore(pending: Vec<(String, Pending)>, staged: Vec<Staged>) -> Queue {
        Queue {
            pending: pending.into_iter().collect(),
            staged,
        }
    }
}

/// The round schedule, the budget, the segment pool and query selection.
pub struct Rounds {
    round_size: usize,
    budget: usize,
    every: u64,
    pub(super) next_round_at: u64,
    selection: QuerySelection,
    candidates_factor: usize,
    pub(super) segmenter: Segmenter,
    pub(super) queries_rng: Rng,
    pub(super) round: u64,
    pub(super) asked: usize,
    pub queue: Queue,
    round_started: Instant,
    /// The mean selection score of the last round's queries (NaN for uniform).
    pub(super) last_selection_score: f64,
}

impl Rounds {
    pub fn new(config: &Config) -> anyhow::Result<Rounds> {
        let r = &config.rating;
        let seed = config.run.seed;
        let steps = r.segment_steps;
        let capacity = (r.round_size * config.reward.candidates_factor).max(1000);
        Ok(Rounds {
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
            queries_rng: rng(seed, Purpose::Queries),
            round: 0,
            asked: 0,
            queue: Queue::default(),
            round_started: Instant::now(),
            last_selection_score: f64::NAN,
        })
    }

    /// Cuts this iteration's rollout into candidate segments (in actor order).
    pub fn observe(&mut self, rollout: &Rollout) -> anyhow::Result<()> {
        for (h, payload) in rollout.chunks() {
            self.segmenter
                .push(h, payload)
                .map_err(|e| anyhow::anyhow!("segments: {e}"))?;
        }
        Ok(())
    }

    /// Whether a round is due after `env_steps`.
    pub fn due(&self, env_steps: u64) -> bool {
        env_steps >= self.next_round_at && self.asked < self.budget && self.queue.pending_len() == 0
    }

    /// Rounds asked so far.
    pub fn rounds(&self) -> u64 {
        self.round
    }

    /// Seconds since the current round's queries went out.
    pub fn round_wait_s(&self) -> f64 {
        self.round_started.elapsed().as_secs_f64()
    }

    pub fn last_selection_score(&self) -> f64 {
        self.last_selection_score
    }

    /// The newest `n` segments of the pool (unrated).
    pub fn fresh(&self, n: usize) -> Vec<&Segment> {
        self.segmenter.pool().iter().rev().take(n).collect()
    }

    /// Picks the next round's queries into the queue, by `model`'s view of
    /// them where the selection needs it; false (nothing asked) when the pool
    /// is empty.
    pub fn ask(
        &mut self,
        env_steps: u64,
        model: &RewardModel,
        feedback: &Feedback,
    ) -> anyhow::Result<bool> {
        let m = self.round_size.min(self.budget - self.asked);
        let pool: Vec<&Segment> = self.segmenter.pool().iter().collect();
        if pool.is_empty() {
            return Ok(false);
        }
        let m = m.min(pool.len());
        // Candidates: uniform draws of candidates_factor × m (all if fewer).
        let n_cand = (m * self.candidates_factor).min(pool.len());
        let cand = select::uniform(pool.len(), n_cand, &mut self.queries_rng).indices;
        let chosen = match self.selection {
            QuerySelection::Uniform => (0..m).collect::<Vec<usize>>(),
            QuerySelection::Disagreement | QuerySelection::Entropy => {
                let rows = feedback.rows_of(cand.iter().map(|&i| pool[i]))?;
                let sel = if self.selection == QuerySelection::Disagreement {
                    select::disagreement(model, &rows, m)
                } else {
                    select::entropy(model, &feedback.rated, &rows, m)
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
            self.queue.pending.insert(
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
        Ok(true)
    }
}

fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        f64::NAN
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}
