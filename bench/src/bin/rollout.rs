//! Rollout throughput: agent steps per second that K actors with E
//! environments each collect with a 3×256 tanh policy (and value network),
//! writing chunks, on this machine's cores — as a fraction of the physics
//! floor (`Env::step` alone on as many threads).
//!
//!     cargo run --release -p mlrl-bench --bin rollout [-- --seconds S --repeats R --tasks a,b]
//!
//! Actors run as threads here, one chunk buffer each: the shared-memory
//! transport between actor processes and the learner is not part of it (see
//! actors/src/actor.rs). Each figure is the median of R repeats; the fraction
//! is the median of per-repeat ratios. Prints a table, then one JSON line with the figures.

use mlrl_actors::actor::{Actor, ActorSpec};
use mlrl_actors::policy::Activation;
use mlrl_actors::TASK_NAMES;
use mlrl_bench::{arg, env_floor, median, summed_rates};
use mlrl_shared::seeding::{rng, Purpose};
use mlrl_shared::wire::ChunkHeader;
use rand::Rng;
use std::time::{Duration, Instant};

const LAYOUTS: [(usize, usize); 5] = [(1, 1), (1, 16), (2, 1), (2, 8), (2, 16)];
const CHUNK_STEPS: usize = 100;

fn main() {
    let budget =
        Duration::from_secs_f64(arg("--seconds").map_or(2.0, |s| s.parse().expect("--seconds N")));
    let tasks: Vec<String> = arg("--tasks")
        .map_or(TASK_NAMES.iter().map(|t| t.to_string()).collect(), |t| {
            t.split(',').map(str::to_string).collect()
        });
    let repeats: usize = arg("--repeats").map_or(3, |s| s.parse().expect("--repeats N"));
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "{:<18} {:>6} {:>12} {:>12} {:>9}",
        "task", "K×E", "steps/s", "floor", "of floor"
    );
    let mut figures = serde_json::Map::new();
    for task in &tasks {
        // Each repeat measures the floor and then every layout, so that a ratio
        // compares figures taken close together on this VM's drifting clock.
        let mut samples: Vec<Vec<(f64, f64)>> = vec![Vec::new(); LAYOUTS.len()];
        for _ in 0..repeats {
            let floor = env_floor(task, cores, budget);
            for (j, &(k, e)) in LAYOUTS.iter().enumerate() {
                let floor_k = floor * k.min(cores) as f64 / cores as f64;
                samples[j].push((rollout(task, k, e, budget), floor_k));
            }
        }
        let mut rows = serde_json::Map::new();
        for (j, &(k, e)) in LAYOUTS.iter().enumerate() {
            let sps = median(samples[j].iter().map(|s| s.0).collect());
            let floor_k = median(samples[j].iter().map(|s| s.1).collect());
            let ratio = median(samples[j].iter().map(|s| s.0 / s.1).collect());
            println!(
                "{task:<18} {:>6} {sps:>12.0} {floor_k:>12.0} {:>8.0}%",
                format!("{k}×{e}"),
                100.0 * ratio
            );
            rows.insert(
                format!("{k}x{e}"),
                serde_json::json!({
                    "steps_per_s": sps.round(),
                    "floor_steps_per_s": floor_k.round(),
                    "fraction_of_floor": (ratio * 1000.0).round() / 1000.0,
                }),
            );
        }
        figures.insert(task.clone(), serde_json::Value::Object(rows));
    }
    let summary = serde_json::json!({
        "bench": "rollout",
        "cores": cores,
        "policy": "3x256 tanh + 3x256 value",
        "chunk_steps": CHUNK_STEPS,
        "seconds_per_figure": budget.as_secs_f64(),
        "repeats": repeats,
        "tasks": figures,
    });
    println!("{summary}");
}

/// K actor threads with E environments each: steps/s in all.
fn rollout(task: &str, k: usize, e: usize, budget: Duration) -> f64 {
    summed_rates(k, |index| {
        let spec = ActorSpec {
            task: task.to_string(),
            index: index as u32,
            envs: e,
            steps: CHUNK_STEPS,
            seed: 0,
            policy_hidden: vec![256; 3],
            value_hidden: vec![256; 3],
            activation: Activation::Tanh,
            gsde_sample_freq: None,
        };
        let mut actor = Actor::new(spec).expect("actor");
        let (p, v) = actor.num_params();
        let mut r = rng(1, Purpose::Actions(100 + index as u32));
        let mut policy: Vec<f32> = (0..p).map(|_| r.gen_range(-0.05..0.05)).collect();
        let o = actor.layout().obs_dim;
        policy[p - o..].iter_mut().for_each(|x| *x = 1.0); // obs var
        let value: Vec<f32> = (0..v).map(|_| r.gen_range(-0.05..0.05)).collect();
        actor.load_weights(1, &policy, &value).expect("weights");
        let mut header = ChunkHeader::default();
        let mut payload = vec![0.0; actor.layout().len()];
        let (start, mut n) = (Instant::now(), 0usize);
        while start.elapsed() < budget {
            actor.collect(&mut header, &mut payload);
            n += e * CHUNK_STEPS;
        }
        n as f64 / start.elapsed().as_secs_f64()
    })
}
