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
    /// libtorch's generator for the update of iteration i (the KL term's
    /// reparameterised actions), seeded afresh each iteration: tch cannot read
    /// libtorch's generator state, so a checkpoint could not hold it.
    TorchUpdate(u32),
    /// The query pool's reservoir (which segments of the run's history stay
    /// candidates, `reward.query_pool = "history"`).
    QueryPool,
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
            Purpose::TorchUpdate(i) => (10 << 32) | i as u64,
            Purpose::QueryPool => 11 << 32,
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
        // Every purpose, at two indices, under two seeds: the first draws all
        // differ, and drawing again gives the same.
        let purposes = |i| {
            [
                Purpose::EnvInit(i),
                Purpose::Actions(i),
                Purpose::Rater(i),
                Purpose::EvalInit(i),
                Purpose::EvalActions(i),
                Purpose::Minibatches,
                Purpose::Torch,
                Purpose::RewardModel(i),
                Purpose::Queries,
                Purpose::TorchUpdate(i),
                Purpose::QueryPool,
            ]
        };
        let mut seen = std::collections::HashMap::new();
        for seed in [1, 2] {
            for p in purposes(0).into_iter().chain(purposes(1)) {
                let first = rng(seed, p).gen::<u64>();
                assert_eq!(first, rng(seed, p).gen::<u64>(), "{p:?}");
                if let Some(other) = seen.insert(first, (seed, p)) {
                    // Purposes without an index are listed twice.
                    assert_eq!(format!("{other:?}"), format!("{:?}", (seed, p)));
                }
            }
        }
        assert_eq!(seen.len(), 2 * (2 * 11 - 4));
    }

    #[test]
    fn first_draws_are_fixed() {
        // The first u64 of each purpose's generator for seeds 0 and 7,
        // computed once (rand_chacha 0.3's ChaCha8) and written down: a change
        // of the seeding rule, a stream id or the generator changes every
        // earlier run's draws, and fails here.
        let golden = [
            (
                Purpose::EnvInit(5),
                1459037631373208169,
                7660329830006440348,
            ),
            (
                Purpose::Actions(5),
                1320215740528404883,
                8816859567092501244,
            ),
            (Purpose::Rater(5), 8902039599714039974, 7754061376780622791),
            (
                Purpose::EvalInit(5),
                12582044326506953107,
                16132474388551853441,
            ),
            (
                Purpose::EvalActions(5),
                7537403566681687286,
                13549375674926383936,
            ),
            (
                Purpose::Minibatches,
                8985926664785029038,
                9324831512725875733,
            ),
            (Purpose::Torch, 17015177628446847883, 12258181630949273770),
            (
                Purpose::RewardModel(5),
                4239329541884028114,
                15845053298512879699,
            ),
            (Purpose::Queries, 5955032456197333358, 622503618820216557),
            (
                Purpose::TorchUpdate(5),
                2488313922732344022,
                12745983073062492667,
            ),
        ];
        for (purpose, seed0, seed7) in golden {
            assert_eq!(rng(0, purpose).gen::<u64>(), seed0, "{purpose:?} seed 0");
            assert_eq!(rng(7, purpose).gen::<u64>(), seed7, "{purpose:?} seed 7");
        }
    }
}
