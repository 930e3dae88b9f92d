//! The parts of the pipeline that exist, end to end in one process: two actors
//! fill chunks, the learner assembles them into a batch in the fixed order.

use mlrl_actors::actor::{Actor, ActorSpec};
use mlrl_actors::policy::Activation;
use mlrl_learner::batch::assemble;
use mlrl_learner::gae::Discount;
use mlrl_shared::wire::ChunkHeader;

#[test]
fn two_actors_chunks_make_one_deterministic_batch() {
    let run = || {
        let mut chunks = Vec::new();
        for index in [1u32, 0] {
            let mut actor = Actor::new(ActorSpec {
                task: "cartpole-balance".into(),
                index,
                envs: 3,
                steps: 20,
                seed: 11,
                policy_hidden: vec![8],
                value_hidden: vec![8],
                activation: Activation::Tanh,
                gsde_sample_freq: None,
            })
            .unwrap();
            let mut h = ChunkHeader::default();
            let mut p = vec![0.0; actor.layout().len()];
            actor.collect(&mut h, &mut p);
            chunks.push((h, p));
        }
        let refs: Vec<(ChunkHeader, &[f64])> =
            chunks.iter().map(|(h, p)| (*h, p.as_slice())).collect();
        assemble(
            &refs,
            Discount {
                gamma: 0.99,
                lambda: 0.95,
            },
        )
        .unwrap()
    };
    let b = run();
    assert_eq!(b.rows, 2 * 3 * 20);
    assert_eq!((b.obs.len(), b.actions.len()), (120 * 5, 120));
    for r in 0..b.rows {
        assert!(b.advantages[r].is_finite());
        assert!((b.returns[r] - b.values[r] - b.advantages[r]).abs() < 1e-5);
        assert!((0.0..=1.0).contains(&b.rewards[r]));
    }
    assert_eq!(b, run(), "same seed, same batch");
}
