//! Every random draw in mlrl comes from a generator derived from the run's seed
//! and a fixed purpose, so that adding a consumer never shifts another's draws.

use rand::SeedableRng;

/// The generator type used everywhere.
pub type Rng = rand_chacha::ChaCha8Rng;

/// What a generator is for; each purpose gets its own ChaCha stream.
#[derive(Clone, Copy, Debug)]
pub enum Purpose {
    /// Episode initial states of the environment with this index.
    EnvInit(u32),
    /// Exploration noise / action sampling of the environment with this index.
    Actions(u32),
    /// The noise draws of the simulated rater with this id (`mlrl-raters`).
    Rater(u32),
    /// Initial states of the evaluation episodes of evaluation environment i.
    EvalInit(u32),
    /// Action draws of evaluation environment i (a stochastic or random policy).
    EvalActions(u32),
    /// The learner's minibatch shuffles (PPO epochs).
    Minibatches,
    /// libtorch's generator in the learner (network initialisation, the
    /// reparameterised actions of the KL term): `torch::manual_seed` of a draw.
    Torch,
    /// Member i of the reward-model ensemble (its minibatch shuffles).
    RewardModel(u32),
    /// Query selection: which candidate segments are sent for rating.
    Queries,
}

impl Purpose {
    fn stream(self) -> u64 {
        match self {
            Purpose::EnvInit(i) => (1 << 32) | i as u64,
            Purpose::Actions(i) => (2 << 32) | i as u64,
            Purpose::Rater(i) => (3 << 32) | i as u64,
            Purpose::EvalInit(i) => (4 << 32) | i as u64,
            Purpose::EvalActions(i) => (5 << 32) | i as u64,
            Purpose::Minibatches => 6 << 32,
            Purpose::Torch => 7 << 32,
            Purpose::RewardModel(i) => (8 << 32) | i as u64,
            Purpose::Queries => 9 << 32,
        }
    }
}

/// The generator for `purpose` in the run seeded with `seed`.
pub fn rng(seed: u64, purpose: Purpose) -> Rng {
    let mut r = Rng::seed_from_u64(seed);
    r.set_stream(purpose.stream());
    r
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng as _;

    #[test]
    fn purposes_and_seeds_give_different_reproducible_streams() {
        let draw = |seed, p| rng(seed, p).gen::<u64>();
        assert_eq!(draw(1, Purpose::EnvInit(0)), draw(1, Purpose::EnvInit(0)));
        assert_ne!(draw(1, Purpose::EnvInit(0)), draw(1, Purpose::EnvInit(1)));
        assert_ne!(draw(1, Purpose::EnvInit(0)), draw(1, Purpose::Actions(0)));
        assert_ne!(draw(1, Purpose::EnvInit(0)), draw(2, Purpose::EnvInit(0)));
        assert_eq!(draw(1, Purpose::Rater(0)), draw(1, Purpose::Rater(0)));
        assert_ne!(draw(1, Purpose::Rater(0)), draw(1, Purpose::Rater(1)));
        assert_ne!(draw(1, Purpose::Rater(0)), draw(1, Purpose::EnvInit(0)));
        assert_ne!(draw(1, Purpose::Rater(0)), draw(1, Purpose::Actions(0)));
        assert_ne!(draw(1, Purpose::Rater(0)), draw(2, Purpose::Rater(0)));
    }

    #[test]
    fn stream_ids_are_fixed() {
        // Changing one would change every earlier run's draws for that purpose.
        assert_eq!(Purpose::EnvInit(5).stream(), (1 << 32) | 5);
        assert_eq!(Purpose::Actions(5).stream(), (2 << 32) | 5);
        assert_eq!(Purpose::Rater(5).stream(), (3 << 32) | 5);
        assert_eq!(Purpose::EvalInit(5).stream(), (4 << 32) | 5);
        assert_eq!(Purpose::EvalActions(5).stream(), (5 << 32) | 5);
    }
}
