//! Rollout through iceoryx2: agent steps per second that K `mlrl-actor`
//! processes with E environments each deliver to a learner end (weights
//! out, chunks in, zero copy, no PPO update), as a fraction of the 2-core
//! physics floor measured in the same run: `Env::step` alone on as many
//! threads over the same states with the same actions as the timed
//! iterations, resets included (a replay of their chunks,
//! [`mlrl_bench::replay_floor`]). The
//! older floor, random actions from a reset ([`mlrl_bench::env_floor`]), is
//! printed beside it: its states are not the policy's and cost other
//! physics time (quadruped's rollout came out above it).
//!
//!     cargo build --release -p mlrl-actors --bins
//!     cargo run --release -p mlrl-bench --bin ipc [-- --tasks walker-walk,quadruped-walk --iterations 6]
//!
//! Policy and value nets 3×256 tanh (the defaults), 500 steps per env per
//! chunk. Each figure times the iterations after the first (actor start-up
//! excluded). Prints a table, then one JSON line with the figures.

use mlrl_bench::{arg, env_floor, list_arg, replay_floor, Trajectory};
use mlrl_learner::engine::pool::{actor_binary, ActorPool};
use mlrl_shared::config::Config;
use mlrl_shared::wire::{ChunkLayout, ChunkView, WeightsHeader};
use mlrl_transport::{ChunkSource, LearnerEnd, ServiceNames, TransportError, WeightsSink};
use std::time::{Duration, Instant};

const LAYOUTS: [(usize, usize); 4] = [(1, 16), (2, 8), (2, 16), (4, 8)];

fn main() {
    let tasks = list_arg("--tasks", "walker-walk,quadruped-walk,cheetah-run");
    let iterations: usize = arg("--iterations").map_or(6, |s| s.parse().expect("--iterations N"));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let root = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let layouts: Vec<(usize, usize)> = match arg("--layouts") {
        None => LAYOUTS.to_vec(),
        Some(list) => list
            .split(',')
            .map(|l| {
                let (k, e) = l.split_once('x').expect("--layouts KxE,...");
                (k.parse().expect("K"), e.parse().expect("E"))
            })
            .collect(),
    };
    println!(
        "{:<16} {:>6} {:>10} {:>13} {:>9} {:>13}",
        "task", "K×E", "steps/s", "replay floor", "of floor", "random floor"
    );
    let mut figures = serde_json::Map::new();
    for task in &tasks {
        let random = env_floor(task, cores, Duration::from_secs(2));
        for &(k, e) in &layouts {
            let (sps, trajectories) = ipc_rollout(&root, task, k, e, iterations);
            let floor = replay_floor(task, &trajectories, cores, Duration::from_secs(2));
            let ratio = sps / floor;
            println!(
                "{task:<16} {:>6} {sps:>10.0} {floor:>13.0} {:>8.0}% {random:>13.0}",
                format!("{k}×{e}"),
                100.0 * ratio
            );
            figures.insert(
                format!("{task}/{k}x{e}"),
                serde_json::json!({"steps_per_s": sps.round(), "floor_steps_per_s": floor.round(),
                                   "fraction_of_floor": (ratio * 1000.0).round() / 1000.0,
                                   "random_action_floor_steps_per_s": random.round()}),
            );
        }
    }
    println!(
        "{}",
        serde_json::json!({"bench": "ipc", "cores": cores, "figures": figures})
    );
}

/// Steps/s of the rollout over the iterations after the first, and those
/// iterations' trajectories (for the replay floor).
fn ipc_rollout(
    root: &std::path::Path,
    task: &str,
    k: usize,
    e: usize,
    iterations: usize,
) -> (f64, Vec<Trajectory>) {
    let dir = root.join(format!("target/bench-ipc/{task}-{k}x{e}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let text = format!(
        "[run]\ntask = \"{task}\"\nalgorithm = \"ppo\"\n[actors]\nprocesses = {k}\nenvs_per_process = {e}\n"
    );
    std::fs::write(dir.join("config.toml"), text).unwrap();
    let config = Config::load(dir.join("config.toml"), &[]).unwrap();
    let actor =
        mlrl_actors::actor::Actor::new(mlrl_actors::actor::ActorSpec::from_config(&config, 0))
            .unwrap();
    let (p, v) = actor.num_params();
    let mut weights = vec![0.0f32; p + v];
    let o = actor.layout().obs_dim;
    for w in &mut weights[p - o..p] {
        *w = 1.0; // normaliser variance
    }
    let len = actor.layout().len();
    drop(actor);
    let names = ServiceNames::for_run(&dir).unwrap();
    let mut end = LearnerEnd::create(&names, k, len, p + v).unwrap();
    let mut pool = ActorPool::spawn(&actor_binary().unwrap(), &dir, k).unwrap();
    let mut started = None;
    let mut kept = Vec::new();
    for version in 0..=iterations as u64 {
        let header = WeightsHeader {
            version,
            policy_len: p as u32,
            value_len: v as u32,
            stop: 0,
            _pad: 0,
        };
        end.publish_weights(header, &weights).unwrap();
        loop {
            let keep = version > 0;
            let received = end.receive_chunks(k, version, Duration::from_millis(200), |chunks| {
                if keep {
                    // A copy only: the trajectories are read after the timing.
                    kept.extend(chunks.iter().map(|(h, p)| (*h, p.to_vec())));
                }
            });
            match received {
                Ok(()) => break,
                Err(TransportError::Timeout) => pool.check().unwrap(),
                Err(e) => panic!("{e}"),
            }
        }
        if version == 0 {
            started = Some(Instant::now());
        }
    }
    let secs = started.unwrap().elapsed().as_secs_f64();
    let stop = WeightsHeader {
        version: iterations as u64 + 1,
        policy_len: 0,
        value_len: 0,
        stop: 1,
        _pad: 0,
    };
    end.publish_weights(stop, &[]).unwrap();
    pool.stop(Duration::from_secs(10));
    let sps = (iterations * k * e * config.ppo.steps_per_env) as f64 / secs;
    let trajectories = kept
        .iter()
        .flat_map(|(header, payload)| {
            let view = ChunkView::new(ChunkLayout::from_header(header), payload)
                .expect("a chunk of its header's length");
            Trajectory::of_chunk(&view)
        })
        .collect();
    (sps, trajectories)
}
