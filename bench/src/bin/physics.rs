//! Raw physics throughput per task: agent steps per second, no policy — the
//! floor under every later throughput claim.
//!
//!     cargo run --release -p mlrl-bench --bin physics [-- --seconds S]
//!
//! Per task: `physics` steps MuJoCo only (dm_control's step with its substeps,
//! controls from a fixed table of random actions); `env` is the whole
//! `Env::step` (physics, reward, observation) with resets at episode ends.
//! Both on one core, then `env` on every core at once (one thread and one
//! environment per core), the floor for a machine-wide rollout figure.
//! Prints a table, then one JSON line with the figures.

use mlrl_actors::{Env, TASK_NAMES};
use mlrl_shared::seeding::{rng, Purpose};
use rand::Rng;
use std::time::{Duration, Instant};

fn main() {
    let seconds: f64 = std::env::args()
        .skip_while(|a| a != "--seconds")
        .nth(1)
        .map(|s| s.parse().expect("--seconds takes a number"))
        .unwrap_or(2.0);
    let budget = Duration::from_secs_f64(seconds);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "{:<18} {:>9} {:>13} {:>13} {:>11} {:>15}",
        "task",
        "substeps",
        "physics sps",
        "env sps",
        "us/step",
        format!("env sps {cores} cores")
    );
    let mut figures = serde_json::Map::new();
    for task in TASK_NAMES {
        let mut bench = Bench::new(task, 0);
        let env_sps = bench.env_steps(budget);
        let physics_sps = bench.physics_steps(budget);
        let all_cores: f64 = std::thread::scope(|s| {
            let handles: Vec<_> = (0..cores)
                .map(|i| s.spawn(move || Bench::new(task, i as u32).env_steps(budget)))
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("bench thread"))
                .sum()
        });
        println!(
            "{task:<18} {:>9} {physics_sps:>13.0} {env_sps:>13.0} {:>11.1} {all_cores:>15.0}",
            bench.env.n_sub_steps(),
            1e6 / env_sps
        );
        figures.insert(
            task.to_string(),
            serde_json::json!({
                "physics_steps_per_s": physics_sps.round(),
                "env_steps_per_s": env_sps.round(),
                "env_steps_per_s_all_cores": all_cores.round(),
            }),
        );
    }
    println!(
        "{}",
        serde_json::json!({"bench": "physics", "cores": cores, "seconds_per_figure": seconds, "tasks": figures})
    );
}

struct Bench {
    env: Env,
    init: mlrl_shared::seeding::Rng,
    actions: Vec<Vec<f64>>,
    obs: Vec<f64>,
}

impl Bench {
    fn new(task: &str, index: u32) -> Bench {
        let mut env = Env::new(task).expect("task builds");
        let mut init = rng(0, Purpose::EnvInit(index));
        let mut act = rng(0, Purpose::Actions(index));
        let (low, high) = env.action_bounds();
        let actions = (0..1024)
            .map(|_| {
                low.iter()
                    .zip(high)
                    .map(|(&l, &h)| l + (h - l) * act.gen::<f64>())
                    .collect()
            })
            .collect();
        let mut obs = vec![0.0; env.obs_dim()];
        env.reset(&mut init, &mut obs);
        Bench {
            env,
            init,
            actions,
            obs,
        }
    }

    fn env_steps(&mut self, budget: Duration) -> f64 {
        measure(budget, |i| {
            let s = self
                .env
                .step(&self.actions[i % self.actions.len()], &mut self.obs);
            if s.last {
                self.env.reset(&mut self.init, &mut self.obs);
            }
        })
    }

    fn physics_steps(&mut self, budget: Duration) -> f64 {
        self.env.reset(&mut self.init, &mut self.obs);
        measure(budget, |i| {
            self.env
                .step_physics_only(&self.actions[i % self.actions.len()])
        })
    }
}

/// Calls `f(i)` for i = 0, 1, ... in batches until `budget` has passed;
/// returns calls per second.
fn measure(budget: Duration, mut f: impl FnMut(usize)) -> f64 {
    let start = Instant::now();
    let mut n = 0;
    while start.elapsed() < budget {
        for _ in 0..100 {
            f(n);
            n += 1;
        }
    }
    n as f64 / start.elapsed().as_secs_f64()
}
