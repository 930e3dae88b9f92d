//! The rollout chunk: what an actor publishes to the learner for each rollout.
//!
//! Plain data, fixed layout, so that it can live in shared memory as one
//! zero-copy message: a `#[repr(C)]` [`ChunkHeader`] and one `f64` payload
//! whose regions [`ChunkLayout`] computes from the header's sizes. Every region
//! is ordered environment-major, then step (`[env][step][...]`), so a learner
//! that concatenates chunks by actor index gets the batch in the fixed order
//! actor → environment → step, whatever order they arrived in.
//!
//! Regions (E environments, T steps, O observation, A action, S state sizes):
//!
//! | region | shape | meaning |
//! |---|---|---|
//! | `obs` | E×T×O | observation before step t (raw, not normalised) |
//! | `actions` | E×T×A | the sampled action (unclipped; the env got it clipped) |
//! | `log_probs` | E×T | log π(a_t \| s_t) under the chunk's policy version |
//! | `values` | E×T | V(s_t) |
//! | `rewards` | E×T | the task's true reward for step t |
//! | `ends` | E×T | 0 episode goes on, 1 time limit after step t, 2 terminal |
//! | `final_values` | E×T | V(final observation) where `ends` is 1, else 0 |
//! | `bootstrap_values` | E | V(s_T), the state after the chunk's last step |
//! | `states` | E×T×S | MuJoCo `mjSTATE_INTEGRATION` before step t (for raters) |

/// Layout version; bump when the header or the regions change.
pub const CHUNK_VERSION: u32 = 1;

/// The fixed-size header of a chunk.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ChunkHeader {
    pub version: u32,
    /// Index of the publishing actor process (0..K).
    pub actor: u32,
    /// Chunks this actor has published before this one.
    pub sequence: u64,
    /// Version of the policy weights that produced the actions.
    pub policy_version: u64,
    pub envs: u32,
    pub steps: u32,
    pub obs_dim: u32,
    pub action_dim: u32,
    pub state_dim: u32,
    pub _pad: u32,
}

/// `ends` codes.
pub const END_CONTINUE: f64 = 0.0;
pub const END_TRUNCATED: f64 = 1.0;
pub const END_TERMINATED: f64 = 2.0;

/// Offsets of the regions in a chunk's `f64` payload.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ChunkLayout {
    pub envs: usize,
    pub steps: usize,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub state_dim: usize,
}

/// A region's place in the payload.
pub type Span = std::ops::Range<usize>;

impl ChunkLayout {
    pub fn from_header(h: &ChunkHeader) -> ChunkLayout {
        ChunkLayout {
            envs: h.envs as usize,
            steps: h.steps as usize,
            obs_dim: h.obs_dim as usize,
            action_dim: h.action_dim as usize,
            state_dim: h.state_dim as usize,
        }
    }

    /// Region lengths in payload order.
    fn lengths(&self) -> [usize; 9] {
        let et = self.envs * self.steps;
        [
            et * self.obs_dim,
            et * self.action_dim,
            et,
            et,
            et,
            et,
            et,
            self.envs,
            et * self.state_dim,
        ]
    }

    fn span(&self, index: usize) -> Span {
        let lengths = self.lengths();
        let start: usize = lengths[..index].iter().sum();
        start..start + lengths[index]
    }

    /// Total payload length in `f64`s.
    pub fn len(&self) -> usize {
        self.lengths().iter().sum()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    pub fn obs(&self) -> Span {
        self.span(0)
    }
    pub fn actions(&self) -> Span {
        self.span(1)
    }
    pub fn log_probs(&self) -> Span {
        self.span(2)
    }
    pub fn values(&self) -> Span {
        self.span(3)
    }
    pub fn rewards(&self) -> Span {
        self.span(4)
    }
    pub fn ends(&self) -> Span {
        self.span(5)
    }
    pub fn final_values(&self) -> Span {
        self.span(6)
    }
    pub fn bootstrap_values(&self) -> Span {
        self.span(7)
    }
    pub fn states(&self) -> Span {
        self.span(8)
    }
    /// Index of (env, step) in the E×T regions.
    pub fn at(&self, env: usize, step: usize) -> usize {
        debug_assert!(env < self.envs && step < self.steps);
        env * self.steps + step
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_tile_the_payload_in_order() {
        let l = ChunkLayout {
            envs: 3,
            steps: 5,
            obs_dim: 4,
            action_dim: 2,
            state_dim: 7,
        };
        let spans = [
            l.obs(),
            l.actions(),
            l.log_probs(),
            l.values(),
            l.rewards(),
            l.ends(),
            l.final_values(),
            l.bootstrap_values(),
            l.states(),
        ];
        assert_eq!(spans[0].start, 0);
        for w in spans.windows(2) {
            assert_eq!(w[0].end, w[1].start);
        }
        assert_eq!(spans[8].end, l.len());
        assert_eq!(l.obs().len(), 3 * 5 * 4);
        assert_eq!(l.states().len(), 3 * 5 * 7);
        assert_eq!(l.bootstrap_values().len(), 3);
        assert_eq!(l.at(2, 4), 14);
    }

    #[test]
    fn header_is_plain_fixed_size_data() {
        assert_eq!(std::mem::size_of::<ChunkHeader>(), 48);
        let h = ChunkHeader {
            envs: 2,
            steps: 3,
            obs_dim: 1,
            action_dim: 1,
            state_dim: 1,
            ..Default::default()
        };
        assert_eq!(ChunkLayout::from_header(&h).len(), 2 * 3 * 8 + 2);
    }
}
