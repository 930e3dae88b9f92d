//! Raw physics throughput per task: agent steps per second, no policy — the
//! floor under every later throughput claim.
//!
//!     cargo run --release -p mlrl-bench --bin physics [-- --seconds S --repeats R]
//!
//! Per task, all with controls from a fixed table of random actions and a reset
//! at every episode end (1000 agent steps):
//! - `mj_step`: MuJoCo's `mj_step` once per substep, nothing else (the engine);
//! - `physics`: dm_control's step (the same plus one `mj_step1` per agent step,
//!   which keeps position-dependent fields current for the observation);
//! - `env`: the whole `Env::step` (physics, reward, observation);
//! - `env, all cores`: `env` on one thread and environment per core at once.
//!
//! Each figure is the median of R runs of S seconds (the VM's timings wander by
//! tens of percent between runs). Prints a table, then one JSON line.

use mlrl_actors::{Env, TASK_NAMES};
use mlrl_bench::{median, num_arg, random_actions};
use mlrl_shared::seeding::{rng, Purpose};
use std::time::{Duration, Instant};

#[derive(Clone, Copy)]
enum Kind {
    MjStep,
    Physics,
    Env,
}

fn main() {
    let budget = Duration::from_secs_f64(num_arg("--seconds", 1.0));
    let repeats = num_arg("--repeats", 3.0) as usize;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let all_cores_title = format!("env, {cores} cores");
    println!(
        "{:<18} {:>8} {:>12} {:>12} {:>12} {:>9} {:>15}",
        "task", "substeps", "mj_step sps", "physics sps", "env sps", "us/step", all_cores_title
    );
    let mut figures = serde_json::Map::new();
    for task in TASK_NAMES {
        let mut bench = Bench::new(task, 0);
        let mut one_core = |kind| median((0..repeats).map(|_| bench.run(kind, budget)).collect());
        let (mj_step, physics, env) = (
            one_core(Kind::MjStep),
            one_core(Kind::Physics),
            one_core(Kind::Env),
        );
        let all_cores = median(
            (0..repeats)
                .map(|_| {
                    std::thread::scope(|s| {
                        let handles: Vec<_> = (0..cores)
                            .map(|i| {
                                s.spawn(move || Bench::new(task, i as u32).run(Kind::Env, budget))
                            })
                            .collect();
                        handles
                            .into_iter()
                            .map(|h| h.join().expect("bench thread"))
                            .sum()
                    })
                })
                .collect(),
        );
        let substeps = bench.env.n_sub_steps();
        println!(
            "{task:<18} {substeps:>8} {mj_step:>12.0} {physics:>12.0} {env:>12.0} {:>9.1} {all_cores:>15.0}",
            1e6 / env
        );
        figures.insert(
            task.to_string(),
            serde_json::json!({
                "substeps": substeps,
                "mj_step_agent_steps_per_s": mj_step.round(),
                "physics_agent_steps_per_s": physics.round(),
                "env_steps_per_s": env.round(),
                "env_steps_per_s_all_cores": all_cores.round(),
            }),
        );
    }
    let summary = serde_json::json!({
        "bench": "physics",
        "cores": cores,
        "seconds_per_run": budget.as_secs_f64(),
        "repeats": repeats,
        "tasks": figures,
    });
    println!("{summary}");
}

struct Bench {
    env: Env,
    init: mlrl_shared::seeding::Rng,
    actions: Vec<Vec<f64>>,
    obs: Vec<f64>,
}

impl Bench {
    fn new(task: &str, index: u32) -> Bench {
        let env = Env::new(task).expect("task builds");
        let mut act = rng(0, Purpose::Actions(index));
        let actions = random_actions(&env, 1024, &mut act);
        let obs = vec![0.0; env.obs_dim()];
        let init = rng(0, Purpose::EnvInit(index));
        Bench {
            env,
            init,
            actions,
            obs,
        }
    }

    /// Agent steps per second of `kind` over `budget`, resetting every episode.
    fn run(&mut self, kind: Kind, budget: Duration) -> f64 {
        let episode = self.env.episode_steps();
        let substeps = self.env.n_sub_steps();
        let start = Instant::now();
        let mut n = 0;
        while start.elapsed() < budget {
            self.env.reset(&mut self.init, &mut self.obs);
            for t in 0..episode {
                let action = &self.actions[(n + t) % self.actions.len()];
                match kind {
                    Kind::MjStep => {
                        let p = self.env.physics_mut();
                        p.ctrl_mut().copy_from_slice(action);
                        for _ in 0..substeps {
                            p.mj_step();
                        }
                    }
                    Kind::Physics => self.env.step_physics_only(action),
                    Kind::Env => {
                        self.env.step(action, &mut self.obs);
                    }
                }
            }
            n += episode;
        }
        n as f64 / start.elapsed().as_secs_f64()
    }
}
