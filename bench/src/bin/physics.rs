//! Raw physics throughput per task: agent steps per second on one core, no
//! policy — the floor under every later throughput claim.
//!
//!     cargo run --release -p mlrl-bench --bin physics [-- --seconds S]
//!
//! Two figures per task: `physics` steps MuJoCo only (dm_control's step with
//! its substeps, ctrl from a fixed table of random actions); `env` is the full
//! `Env::step` (physics, reward, observation) with resets at episode ends.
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
    println!("{:<18} {:>10} {:>14} {:>14} {:>12}", "task", "substeps", "physics sps", "env sps", "us/step env");
    let mut figures = serde_json::Map::new();
    for task in TASK_NAMES {
        let mut env = Env::new(task).expect("task builds");
        let mut init = rng(0, Purpose::EnvInit(0));
        let mut act = rng(0, Purpose::Actions(0));
        let (low, high) = env.action_bounds();
        let (low, high) = (low.to_vec(), high.to_vec());
        let table: Vec<Vec<f64>> = (0..1024)
            .map(|_| low.iter().zip(&high).map(|(&l, &h)| l + (h - l) * act.gen::<f64>()).collect())
            .collect();
        let mut obs = vec![0.0; env.obs_dim()];

        let env_sps = measure(budget, |i| {
            let s = env.step(&table[i % table.len()], &mut obs);
            if s.last {
                env.reset(&mut init, &mut obs);
            }
        });
        env.reset(&mut init, &mut obs);
        let physics_sps = measure(budget, |i| {
            env.step_physics_only(&table[i % table.len()]);
        });
        println!(
            "{task:<18} {:>10} {physics_sps:>14.0} {env_sps:>14.0} {:>12.1}",
            env.n_sub_steps(),
            1e6 / env_sps
        );
        figures.insert(
            task.to_string(),
            serde_json::json!({"physics_steps_per_s": physics_sps.round(), "env_steps_per_s": env_sps.round()}),
        );
    }
    println!("{}", serde_json::json!({"bench": "physics", "cores": 1, "tasks": figures}));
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
