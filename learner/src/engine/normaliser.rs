//! The learner's observation normaliser: the running statistics of the raw
//! observations (SB3's `VecNormalize`, but updated once per rollout, after
//! it, so that the actors and the update see the same fixed statistics),
//! what it publishes with each policy, and each rollout normalised for PPO.
//! The arithmetic is [`mlrl_shared::obs_norm`]'s, the one copy the actors,
//! the reward model and the KL term's class Gaussians use too.

use crate::batch::{gather, Batch, Rollout};
use crate::stats::running::RunningMeanVar;
use mlrl_shared::obs_norm;
use mlrl_shared::wire::ChunkLayout;

/// The running statistics, and whether they are used (`ppo.normalize_obs`).
pub struct ObsNormaliser {
    stats: RunningMeanVar,
    enabled: bool,
}

impl ObsNormaliser {
    /// Mean 0, var 1 (SB3's start) for `dim` dimensions.
    pub fn new(dim: usize, enabled: bool) -> ObsNormaliser {
        ObsNormaliser {
            stats: RunningMeanVar::new(dim),
            enabled,
        }
    }

    /// Back to checkpointed statistics.
    pub fn restore(&mut self, stats: RunningMeanVar) {
        self.stats = stats;
    }

    /// The running statistics of the raw observations (a checkpoint holds
    /// them; the reward model standardises with them).
    pub fn stats(&self) -> &RunningMeanVar {
        &self.stats
    }

    /// The mean and variance as the actors receive them (f32), or the
    /// identity (mean 0, variance 1 − 1e-8) when normalisation is off.
    pub fn published(&self) -> (Vec<f32>, Vec<f32>) {
        let (m, v) = self.published_f64();
        (
            m.into_iter().map(|x| x as f32).collect(),
            v.into_iter().map(|x| x as f32).collect(),
        )
    }

    /// The same in f64, unrounded (RbRL-KL's class Gaussians).
    pub fn published_f64(&self) -> (Vec<f64>, Vec<f64>) {
        if self.enabled {
            (self.stats.mean().to_vec(), self.stats.var().to_vec())
        } else {
            let d = self.stats.dim();
            (vec![0.0; d], vec![obs_norm::IDENTITY_VAR; d])
        }
    }

    /// One iteration's batch from the rollout (borrowed in place), and its
    /// raw observations (f32, for the reward model): gathered in actor →
    /// env → step order (advantages still to compute), the observations
    /// normalised with the statistics the actors used (as they computed
    /// it), then the statistics updated with the raw observations.
    pub fn take(&mut self, rollout: &Rollout) -> anyhow::Result<(Batch, Vec<f32>)> {
        let mut batch = gather(rollout).map_err(anyhow::Error::msg)?;
        let raw_obs = batch.obs.clone();
        let (mean, var) = self.published();
        let std: Vec<f64> = var.iter().map(|&v| obs_norm::std(v as f64)).collect();
        let o = batch.obs_dim;
        let mut row = 0;
        for (h, payload) in rollout.chunks() {
            let l = ChunkLayout::from_header(h);
            // The obs region is [env][step][obs]: the batch's row order.
            let raw = &payload[l.obs()];
            let rows = l.envs * l.steps;
            obs_norm::normalise(&mean, &std, raw, &mut batch.obs[row * o..(row + rows) * o]);
            row += rows;
            if self.enabled {
                self.stats
                    .update(raw)
                    .map_err(|e| anyhow::anyhow!("observation statistics: {e:?}"))?;
            }
        }
        Ok((batch, raw_obs))
    }
}
