//! One PPO iteration's batch, assembled from the K actors' chunks in a fixed
//! order — actor, then environment, then step — whatever order the chunks
//! arrived in, so that a run with a fixed seed is deterministic.
//!
//! [`Rollout`] checks the chunks once and puts them in that order;
//! [`gather`] copies their columns (observations, actions,
//! log-probabilities, values, true rewards, episode ends) in f32, what the
//! network trains on; [`advantages`] then runs [`crate::gae`] per
//! environment on whichever reward PPO trains on — the true one (`ppo`) or
//! the reward model's (`rbrl`, `rbrl-kl`). [`assemble`] is both, on the true
//! reward.

use crate::gae::{gae, Discount, StepEnd};
use mlrl_shared::wire::{ChunkHeader, ChunkLayout, ChunkView, EpisodeEnd, CHUNK_VERSION};

/// Rows of one iteration, row-major (`obs` is rows × obs_dim, ...).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    pub rows: usize,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
    pub advantages: Vec<f32>,
    pub returns: Vec<f32>,
    /// The true reward of each row (for logging; PPO trains on `returns`).
    pub rewards: Vec<f32>,
    /// Steps per environment rollout (T): rows come in runs of T per env.
    pub steps: usize,
    /// How each row's step ended.
    pub ends: Vec<StepEnd>,
    /// V(s_T) of each environment rollout, after its last step.
    pub bootstrap_values: Vec<f32>,
}

/// [`Rollout::new`], [`gather`], then [`advantages`] on the true reward.
pub fn assemble(chunks: &[(ChunkHeader, &[f64])], discount: Discount) -> Result<Batch, String> {
    let mut batch = gather(&Rollout::new(chunks)?)?;
    let rewards = batch.rewards.clone();
    advantages(&mut batch, &rewards, discount);
    Ok(batch)
}

/// GAE per environment rollout on `rewards` (one per row): fills
/// `advantages` and `returns`.
pub fn advantages(batch: &mut Batch, rewards: &[f32], discount: Discount) {
    assert_eq!(rewards.len(), batch.rows, "one reward per row");
    let t_len = batch.steps;
    for (env, &bootstrap) in batch.bootstrap_values.iter().enumerate() {
        let rows = env * t_len..(env + 1) * t_len;
        gae(
            &rewards[rows.clone()],
            &batch.values[rows.clone()],
            &batch.ends[rows.clone()],
            bootstrap,
            discount,
            &mut batch.advantages[rows.clone()],
            &mut batch.returns[rows],
        );
    }
}

/// One iteration's K chunks, read in place, checked once and put in actor
/// order: what every consumer of a rollout takes (the batch, the episode
/// returns, the rating side's segments, the observation normaliser), so
/// that none sorts or checks them again.
pub struct Rollout<'a> {
    layout: ChunkLayout,
    /// In actor order, 0..K.
    chunks: Vec<(ChunkHeader, &'a [f64])>,
}

impl<'a> Rollout<'a> {
    /// `chunks` may come in any order; they must be one per actor index
    /// 0..K, with one layout and one policy version.
    pub fn new(chunks: &[(ChunkHeader, &'a [f64])]) -> Result<Rollout<'a>, String> {
        let Some((first, _)) = chunks.first() else {
            return Err("no chunks".into());
        };
        let layout = ChunkLayout::from_header(first);
        let mut by_actor: Vec<Option<(ChunkHeader, &'a [f64])>> = vec![None; chunks.len()];
        for &(h, payload) in chunks {
            if h.version != CHUNK_VERSION {
                return Err(format!(
                    "chunk of actor {} has layout version {}, expected {CHUNK_VERSION}",
                    h.actor, h.version
                ));
            }
            if ChunkLayout::from_header(&h) != layout {
                return Err(format!(
                    "chunk of actor {} has layout {:?}, expected {layout:?}",
                    h.actor,
                    ChunkLayout::from_header(&h)
                ));
            }
            if h.policy_version != first.policy_version {
                return Err(format!(
                    "chunk of actor {} comes from policy version {}, the others from {}",
                    h.actor, h.policy_version, first.policy_version
                ));
            }
            if payload.len() != layout.len() {
                return Err(format!(
                    "chunk of actor {} has {} values, its layout needs {}",
                    h.actor,
                    payload.len(),
                    layout.len()
                ));
            }
            match by_actor.get_mut(h.actor as usize) {
                Some(slot @ None) => *slot = Some((h, payload)),
                Some(Some(_)) => return Err(format!("two chunks from actor {}", h.actor)),
                None => {
                    return Err(format!(
                        "chunk from actor {} but only {} chunks",
                        h.actor,
                        chunks.len()
                    ))
                }
            }
        }
        let chunks = by_actor
            .into_iter()
            .map(|c| c.expect("every slot was filled: K chunks, K distinct indices below K"))
            .collect();
        Ok(Rollout { layout, chunks })
    }

    /// The chunks in actor order.
    pub fn chunks(&self) -> &[(ChunkHeader, &'a [f64])] {
        &self.chunks
    }

    /// The one layout of every chunk.
    pub fn layout(&self) -> ChunkLayout {
        self.layout
    }
}

/// The batch's columns from a rollout, advantages not yet computed; an error
/// for an `ends` code that is not one.
pub fn gather(rollout: &Rollout) -> Result<Batch, String> {
    let layout = rollout.layout;
    let chunks = &rollout.chunks;
    let (o, a, t_len) = (layout.obs_dim, layout.action_dim, layout.steps);
    let rows = chunks.len() * layout.envs * t_len;
    let mut batch = Batch {
        rows,
        obs_dim: o,
        action_dim: a,
        obs: Vec::with_capacity(rows * o),
        actions: Vec::with_capacity(rows * a),
        log_probs: Vec::with_capacity(rows),
        values: Vec::with_capacity(rows),
        advantages: vec![0.0; rows],
        returns: vec![0.0; rows],
        rewards: Vec::with_capacity(rows),
        steps: t_len,
        ends: Vec::with_capacity(rows),
        bootstrap_values: Vec::with_capacity(chunks.len() * layout.envs),
    };
    let to_f32 = |xs: &[f64]| xs.iter().map(|&x| x as f32).collect::<Vec<f32>>();
    let mut ends = vec![StepEnd::Continue; t_len];
    for (actor, (_, payload)) in chunks.iter().enumerate() {
        let c = ChunkView::new(layout, payload).expect("lengths checked by Rollout::new");
        for env in 0..layout.envs {
            let row0 = batch.log_probs.len();
            batch.obs.extend(to_f32(c.obs_of(env)));
            batch.actions.extend(to_f32(c.actions_of(env)));
            batch.log_probs.extend(to_f32(c.log_probs_of(env)));
            batch.values.extend(to_f32(c.values_of(env)));
            batch.rewards.extend(to_f32(c.rewards_of(env)));
            for (t, end) in ends.iter_mut().enumerate() {
                *end = match c.end(env, t) {
                    Ok(EpisodeEnd::Continue) => StepEnd::Continue,
                    Ok(EpisodeEnd::Truncated { final_value }) => StepEnd::Truncated {
                        final_value: final_value as f32,
                    },
                    Ok(EpisodeEnd::Terminated) => StepEnd::Terminated,
                    Err(e) => return Err(format!("actor {actor} env {env} step {t}: {e}")),
                };
            }
            debug_assert_eq!(row0, batch.ends.len());
            batch.ends.extend_from_slice(&ends);
            batch.bootstrap_values.push(c.bootstrap_value(env) as f32);
        }
    }
    Ok(batch)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chunk whose every value encodes (actor, env, step, column) so that the
    /// assembled order can be read back.
    fn chunk(actor: u32, envs: usize, steps: usize) -> (ChunkHeader, Vec<f64>) {
        let h = ChunkHeader {
            version: CHUNK_VERSION,
            actor,
            envs: envs as u32,
            steps: steps as u32,
            obs_dim: 2,
            action_dim: 1,
            state_dim: 1,
            ..Default::default()
        };
        let l = ChunkLayout::from_header(&h);
        let mut p = vec![0.0; l.len()];
        for e in 0..envs {
            for t in 0..steps {
                let tag = (actor * 100 + e as u32 * 10 + t as u32) as f64;
                let at = l.at(e, t);
                p[l.obs().start + 2 * at] = tag;
                p[l.obs().start + 2 * at + 1] = -tag;
                p[l.actions().start + at] = tag;
                p[l.rewards().start + at] = 1.0;
            }
        }
        (h, p)
    }

    #[test]
    fn rows_come_in_actor_env_step_order_whatever_the_arrival_order() {
        let chunks: Vec<_> = [1, 0, 2].iter().map(|&k| chunk(k, 2, 3)).collect();
        let refs: Vec<(ChunkHeader, &[f64])> =
            chunks.iter().map(|(h, p)| (*h, p.as_slice())).collect();
        let b = assemble(
            &refs,
            Discount {
                gamma: 0.9,
                lambda: 0.95,
            },
        )
        .unwrap();
        assert_eq!(b.rows, 18);
        let expected: Vec<f32> = (0..3)
            .flat_map(|k| {
                (0..2).flat_map(move |e| (0..3).map(move |t| (k * 100 + e * 10 + t) as f32))
            })
            .collect();
        assert_eq!(b.actions, expected);
        assert_eq!(
            b.obs.iter().step_by(2).copied().collect::<Vec<_>>(),
            expected
        );
        // Values 0, bootstrap 0, rewards 1: δ = 1 everywhere, A_t = 1 + γλ·A_{t+1}
        // within each env's 3 steps (γλ = 0.855): 2.586025, 1.855, 1.
        for env_rows in b.returns.chunks(3) {
            for (x, y) in env_rows.iter().zip([2.586025f32, 1.855, 1.0]) {
                assert!((x - y).abs() < 1e-5, "{env_rows:?}");
            }
        }
    }

    #[test]
    fn inconsistent_chunks_are_refused_with_a_reason() {
        let (h0, p0) = chunk(0, 2, 3);
        let (h1, p1) = chunk(0, 2, 3);
        let d = Discount {
            gamma: 0.9,
            lambda: 0.95,
        };
        let err = assemble(&[(h0, &p0), (h1, &p1)], d).unwrap_err();
        assert!(err.contains("two chunks from actor 0"), "{err}");
        let (h2, p2) = chunk(1, 3, 3);
        let err = assemble(&[(h0, &p0), (h2, &p2)], d).unwrap_err();
        assert!(err.contains("layout"), "{err}");
        let (mut h3, p3) = chunk(1, 2, 3);
        h3.policy_version = 5;
        assert!(assemble(&[(h0, &p0), (h3, &p3)], d)
            .unwrap_err()
            .contains("policy version"));
        let (h4, p4) = chunk(3, 2, 3);
        assert!(assemble(&[(h0, &p0), (h4, &p4)], d)
            .unwrap_err()
            .contains("only 2 chunks"));
        let mut bad = p0.clone();
        bad[ChunkLayout::from_header(&h0).ends().start] = 7.0;
        assert!(assemble(&[(h0, &bad)], d)
            .unwrap_err()
            .contains("unknown end code 7"));
        assert!(assemble(&[], d).is_err());
    }
}
