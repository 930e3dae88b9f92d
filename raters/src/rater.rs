//! [`SimulatedRater`]: the composition of the steps in [`crate::bins`] and
//! [`crate::noise`], in the order the crate doc gives, with its own seeded
//! generator and the calibration history.

use crate::bins::{class_of, equal_width_edges, quantile_edges};
use crate::noise::{
    apply_mistake, class_probabilities, discount_mass, myopic_return, sample_class, segment_return,
};
use crate::RaterConfig;
use mlrl_shared::seeding::{self, Purpose, Rng};
use mlrl_shared::InputError;
use rand::Rng as _;
use std::collections::VecDeque;

/// A simulated rater: rates segments from their per-step true rewards.
///
/// Each call of [`rate`](Self::rate) draws exactly two uniforms from the
/// generator `seeding::rng(seed, Purpose::Rater(id))`, one for the stochastic
/// class and one for the mistake, whether or not they are used and whether or
/// not the segment is skipped. So the k-th segment meets the same draws under
/// every noise setting, and turning one model on does not reshuffle another.
#[derive(Debug, Clone)]
pub struct SimulatedRater {
    config: RaterConfig,
    rng: Rng,
    /// Judged returns of the most recently rated segments, oldest first; only
    /// kept with calibration.
    history: VecDeque<f64>,
}

impl SimulatedRater {
    /// The rater `id` of the run seeded with `seed`; fails if `config` does
    /// not validate.
    pub fn new(config: RaterConfig, seed: u64, id: u32) -> Result<SimulatedRater, InputError> {
        config.validate()?;
        Ok(SimulatedRater {
            config,
            rng: seeding::rng(seed, Purpose::Rater(id)),
            history: VecDeque::new(),
        })
    }

    pub fn config(&self) -> &RaterConfig {
        &self.config
    }

    /// The class in 0..n of the segment with these per-step true rewards (in
    /// step order), or `None` when it is skipped. With calibration, the
    /// segment is rated against the edges of the segments before it and its
    /// judged return then joins the history (skipped segments do not).
    ///
    /// Panics if `rewards` is empty or holds a non-finite value: segments come
    /// from the training, not from the user, so either is a bug there.
    pub fn rate(&mut self, rewards: &[f64]) -> Option<u32> {
        assert!(!rewards.is_empty(), "a segment has at least one step");
        assert!(
            rewards.iter().all(|r| r.is_finite()),
            "segment rewards must be finite: {rewards:?}"
        );
        let u_class: f64 = self.rng.gen();
        let u_mistake: f64 = self.rng.gen();
        let c = &self.config;

        // 0. The floor's rater: a uniform class, whatever the segment.
        if c.random_classes {
            return Some(((u_class * c.classes as f64) as u32).min(c.classes - 1));
        }
        // 1. Skip, on the true return.
        if let Some(threshold) = c.skip_below {
            if segment_return(rewards) < threshold {
                return None;
            }
        }
        // 2. The return the rater judges.
        let judged = myopic_return(rewards, c.myopic_gamma);
        // 3. Bins, from the segments before this one.
        let edges = self.edges(rewards.len());
        // 4. The class.
        let class = match c.rationality {
            None => class_of(judged, &edges),
            Some(beta) => sample_class(&class_probabilities(judged, &edges, beta), u_class),
        };
        // 5. A mistake.
        let class = apply_mistake(class, c.classes, c.mistake, u_mistake);

        if let Some(cal) = &c.calibration {
            if self.history.len() == cal.history {
                self.history.pop_front();
            }
            self.history.push_back(judged);
        }
        Some(class)
    }

    /// The n + 1 edges the next segment of `len` steps will be rated against:
    /// the quantile edges of the history when calibration is on and the
    /// history holds at least `min_count` returns that are not all equal,
    /// otherwise [`fixed_edges`](Self::fixed_edges).
    pub fn edges(&self, len: usize) -> Vec<f64> {
        if let Some(cal) = &self.config.calibration {
            if self.history.len() >= cal.min_count {
                let values: Vec<f64> = self.history.iter().copied().collect();
                let edges = quantile_edges(&values, self.config.classes);
                if edges[0] < edges[edges.len() - 1] {
                    return edges;
                }
            }
        }
        self.fixed_edges(len)
    }

    /// Equal-width edges over the fixed range (`range`, or [0, `len`]) scaled
    /// by `discount_mass(len, γ) / len` for the myopic return, so that a
    /// segment of all-ones rewards is at the top either way.
    pub fn fixed_edges(&self, len: usize) -> Vec<f64> {
        assert!(len >= 1);
        let [lo, hi] = self.config.range.unwrap_or([0.0, len as f64]);
        let scale = discount_mass(len, self.config.myopic_gamma) / len as f64;
        equal_width_edges(lo * scale, hi * scale, self.config.classes)
    }

    /// The judged returns calibration keeps, oldest first (empty without it).
    pub fn history(&self) -> impl ExactSizeIterator<Item = f64> + '_ {
        self.history.iter().copied()
    }
}
