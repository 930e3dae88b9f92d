//! The feedback: everything the ratings have told the run, in one value
//! that both of its readers take. The reward model fits on the rated set
//! ([`RatedSet`]: each rated segment's rows and class); RbRL-KL's push
//! reads the class statistics ([`ClassStats`]: per class, the running
//! moments of the rated (observation, action) rows, turned into the class
//! Gaussians by [`Feedback::gaussians`]). Ratings enter both together, in
//! query order, at the end of their round.

use crate::kl::{ClassGaussians, ClassStats};
use crate::reward::{RatedSet, SegmentRows};
use crate::segments::Segment;

pub struct Feedback {
    pub rated: RatedSet,
    pub class_stats: ClassStats,
}

impl Feedback {
    pub fn new(obs_dim: usize, action_dim: usize, steps: usize, classes: usize) -> Feedback {
        Feedback {
            rated: RatedSet::new(obs_dim, action_dim, steps, classes),
            class_stats: ClassStats::new(classes, obs_dim, action_dim),
        }
    }

    /// Takes in one rated segment.
    pub fn add(&mut self, segment: &Segment, class: u32) -> anyhow::Result<()> {
        let obs: Vec<f32> = segment.obs.iter().map(|&x| x as f32).collect();
        let act: Vec<f32> = segment.actions.iter().map(|&x| x as f32).collect();
        self.rated
            .push(&obs, &act, class)
            .map_err(anyhow::Error::msg)?;
        self.class_stats
            .add_obs_actions(class as usize, &segment.obs, &segment.actions)?;
        Ok(())
    }

    /// Ratings taken in.
    pub fn len(&self) -> usize {
        self.rated.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rated.len() == 0
    }

    pub fn class_counts(&self) -> &[usize] {
        self.rated.class_counts()
    }

    /// The Gaussians of the present classes among `0 .. upto` (the non-top
    /// ones: `upto = classes − 1`) in the policy's normalised observation
    /// space (`obs_mean`, `obs_var`), with `ridge` on their covariances:
    /// what RbRL-KL pushes the policy away from ([`ClassStats::gaussians`]
    /// rebuilds only the classes that changed).
    pub fn gaussians(
        &mut self,
        obs_mean: &[f64],
        obs_var: &[f64],
        ridge: f64,
        upto: usize,
    ) -> anyhow::Result<ClassGaussians> {
        self.class_stats.gaussians(obs_mean, obs_var, ridge, upto)
    }

    /// `segs` as reward-model rows (for predictions on unrated segments).
    pub fn rows_of<'a>(
        &self,
        segs: impl Iterator<Item = &'a Segment>,
    ) -> anyhow::Result<SegmentRows> {
        let rows = self.rated.rows();
        let mut out = SegmentRows::new(rows.obs_dim(), rows.act_dim(), rows.steps());
        for s in segs {
            out.push_f64(&s.obs, &s.actions)
                .map_err(anyhow::Error::msg)?;
        }
        Ok(out)
    }
}
