//! Returns of the training episodes, followed across chunks: each
//! environment's running sum of the true reward, closed where the chunk's end
//! code says the episode ended (the `train_return` of `metrics.csv`).

use crate::batch::Rollout;
use mlrl_shared::wire::{ChunkLayout, END_CONTINUE};

/// Per-environment running returns, in the batch's actor → env order.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeReturns {
    running: Vec<f64>,
    finished: Vec<f64>,
}

impl EpisodeReturns {
    /// Adds one iteration's chunks (sorted by actor index).
    pub fn add(&mut self, rollout: &Rollout) {
        let mut env_index = 0;
        for (h, payload) in rollout.chunks() {
            let l = ChunkLayout::from_header(h);
            for env in 0..l.envs {
                if self.running.len() <= env_index {
                    self.running.resize(env_index + 1, 0.0);
                }
                for t in 0..l.steps {
                    let at = l.at(env, t);
                    self.running[env_index] += payload[l.rewards().start + at];
                    if payload[l.ends().start + at] != END_CONTINUE {
                        self.finished.push(self.running[env_index]);
                        self.running[env_index] = 0.0;
                    }
                }
                env_index += 1;
            }
        }
    }

    /// The returns of the episodes finished since the last call.
    pub fn take_finished(&mut self) -> Vec<f64> {
        std::mem::take(&mut self.finished)
    }
}
