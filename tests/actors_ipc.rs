//! K = 2 actor processes (`mlrl-actor`) deliver, through the run's iceoryx2
//! services, chunks that are bytewise the chunks of the in-process actors with
//! the same weights, and so assemble into the same batch.

mod common;

use common::scratch;
use mlrl_actors::actor::{Actor, ActorSpec};
use mlrl_learner::batch::assemble;
use mlrl_learner::engine::pool::ActorPool;
use mlrl_learner::gae::Discount;
use mlrl_shared::config::Config;
use mlrl_shared::run_dir;
use mlrl_shared::seeding::{rng, Purpose};
use mlrl_shared::wire::{ChunkHeader, WeightsHeader};
use mlrl_transport::{ChunkSource, LearnerEnd, ServiceNames, TransportError, WeightsSink};
use rand::Rng;
use std::time::{Duration, Instant};

#[test]
fn two_actor_processes_deliver_the_in_process_chunks() {
    let dir = scratch("actors-ipc");
    let config_text = "[run]\ntask = \"walker-walk\"\nalgorithm = \"ppo\"\ntotal_steps = 400\n\
        [actors]\nprocesses = 2\nenvs_per_process = 2\n[ppo]\nsteps_per_env = 50\nminibatch = 50\n\
        policy_hidden = [16, 16]\nvalue_hidden = [16]\n";
    std::fs::write(dir.join(run_dir::CONFIG), config_text).unwrap();
    let config = Config::load(dir.join(run_dir::CONFIG), &[]).unwrap();

    // In process: the two actors with one set of random weights, two chunks each.
    let mut actors: Vec<Actor> = (0..2)
        .map(|k| Actor::new(ActorSpec::from_config(&config, k)).unwrap())
        .collect();
    let (p, v) = actors[0].num_params();
    let o = actors[0].layout().obs_dim;
    let mut r = rng(7, Purpose::Actions(99));
    let mut policy: Vec<f32> = (0..p).map(|_| r.gen_range(-0.2..0.2)).collect();
    for (i, x) in policy[p - 2 * o..].iter_mut().enumerate() {
        *x = if i < o { 0.1 } else { 2.0 }; // normaliser mean and var
    }
    let value: Vec<f32> = (0..v).map(|_| r.gen_range(-0.2..0.2)).collect();
    let weights = [policy.clone(), value.clone()].concat();
    let len = actors[0].layout().len();
    let mut expected: Vec<Vec<(ChunkHeader, Vec<f64>)>> = vec![Vec::new(), Vec::new()];
    for version in [5u64, 6] {
        for actor in actors.iter_mut() {
            actor.load_weights(version, &policy, &value).unwrap();
            let mut h = ChunkHeader::default();
            let mut payload = vec![0.0; len];
            actor.collect(&mut h, &mut payload);
            expected[(version - 5) as usize].push((h, payload));
        }
    }

    // Across processes.
    let names = ServiceNames::for_run(&dir).unwrap();
    let mut end = LearnerEnd::create(&names, 2, len, p + v).unwrap();
    let bin = mlrl_learner::engine::pool::actor_binary().unwrap();
    let mut pool = ActorPool::spawn(&bin, &dir, 2).unwrap();
    let discount = Discount {
        gamma: 0.99,
        lambda: 0.95,
    };
    for version in [5u64, 6] {
        let header = WeightsHeader {
            version,
            policy_len: p as u32,
            value_len: v as u32,
            stop: 0,
            _pad: 0,
        };
        end.publish_weights(header, &weights).unwrap();
        let started = Instant::now();
        let (chunks, batch) = loop {
            match end.receive_chunks(2, version, Duration::from_millis(200), |chunks| {
                let copies: Vec<(ChunkHeader, Vec<f64>)> =
                    chunks.iter().map(|(h, p)| (*h, p.to_vec())).collect();
                (copies, assemble(chunks, discount).unwrap())
            }) {
                Ok(x) => break x,
                Err(TransportError::Timeout) => {
                    pool.check().unwrap();
                    assert!(
                        started.elapsed() < Duration::from_secs(60),
                        "no chunks in 60 s"
                    );
                }
                Err(e) => panic!("{e}"),
            }
        };
        let mut chunks = chunks;
        chunks.sort_by_key(|(h, _)| h.actor);
        let want = &expected[(version - 5) as usize];
        for k in 0..2 {
            assert_eq!(
                chunks[k].0, want[k].0,
                "header of actor {k}, version {version}"
            );
            assert!(
                chunks[k].1 == want[k].1,
                "payload of actor {k}, version {version} differs"
            );
        }
        let refs: Vec<(ChunkHeader, &[f64])> =
            want.iter().map(|(h, p)| (*h, p.as_slice())).collect();
        assert_eq!(batch, assemble(&refs, discount).unwrap());
    }
    end.publish_weights(
        WeightsHeader {
            version: 7,
            policy_len: 0,
            value_len: 0,
            stop: 1,
            _pad: 0,
        },
        &[],
    )
    .unwrap();
    pool.stop(Duration::from_secs(10));
    drop(end);
    assert!(names.leftover_files().is_empty());
}
