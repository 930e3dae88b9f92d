//! What mlrl's benchmark binaries share: flags, medians, random action tables.

use mlrl_actors::Env;
use mlrl_shared::seeding::{rng, Purpose, Rng};
use std::time::{Duration, Instant};

/// The value after `--name` on the command line, if any.
pub fn arg(name: &str) -> Option<String> {
    std::env::args().skip_while(|a| a != name).nth(1)
}

/// `target/release/mlrl train` of `configs/<task>.toml` into `runs` with
/// `--set` overrides, its output discarded: the end-to-end benches' run.
pub fn mlrl_train(
    root: &std::path::Path,
    task: &str,
    runs: &std::path::Path,
    sets: &[String],
) -> std::process::Command {
    let mut cmd = std::process::Command::new(root.join("target/release/mlrl"));
    cmd.arg("train")
        .arg("--config")
        .arg(root.join(format!("configs/{task}.toml")))
        .arg("--runs")
        .arg(runs)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    for s in sets {
        cmd.arg("--set").arg(s);
    }
    cmd
}

/// The comma-separated list after `--name` (e.g. `--tasks a,b`), or `default`'s.
pub fn list_arg(name: &str, default: &str) -> Vec<String> {
    arg(name)
        .unwrap_or_else(|| default.into())
        .split(',')
        .map(str::to_string)
        .collect()
}

/// The number after `--name`, or `default`; panics with the flag named if it
/// is not a number (benchmarks are tools for developers).
pub fn num_arg(name: &str, default: f64) -> f64 {
    arg(name).map_or(default, |s| {
        s.parse()
            .unwrap_or_else(|_| panic!("{name} takes a number, got {s:?}"))
    })
}

/// The median (upper median for even lengths).
pub fn median(mut xs: Vec<f64>) -> f64 {
    assert!(!xs.is_empty(), "median of nothing");
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// `n` actions uniform in `env`'s action bounds.
pub fn random_actions(env: &Env, n: usize, rng: &mut Rng) -> Vec<Vec<f64>> {
    (0..n)
        .map(|_| {
            let mut action = vec![0.0; env.action_dim()];
            env.random_action(rng, &mut action);
            action
        })
        .collect()
}

/// `Env::step` with random actions on `threads` threads at once: steps/s in all.
pub fn env_floor(task: &str, threads: usize, budget: Duration) -> f64 {
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|i| {
                s.spawn(move || {
                    let mut env = Env::new(task).expect("task");
                    let mut init = rng(0, Purpose::EnvInit(i as u32));
                    let mut act = rng(0, Purpose::Actions(i as u32));
                    let actions = random_actions(&env, 1024, &mut act);
                    let mut obs = vec![0.0; env.obs_dim()];
                    env.reset(&mut init, &mut obs);
                    let (start, mut n) = (Instant::now(), 0usize);
                    while start.elapsed() < budget {
                        if env.step(&actions[n % actions.len()], &mut obs).last {
                            env.reset(&mut init, &mut obs);
                        }
                        n += 1;
                    }
                    n as f64 / start.elapsed().as_secs_f64()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("floor thread"))
            .sum()
    })
}

/// One environment's part of a chunk, for [`replay_floor`]: its states and
/// the actions it took (the policy's raw sample, clipped here as the actor
/// clips them), and where its episodes ended.
pub struct Trajectory {
    pub states: Vec<Vec<f64>>,
    pub actions: Vec<Vec<f64>>,
    pub ends: Vec<bool>,
}

impl Trajectory {
    /// Every environment's trajectory of a chunk.
    pub fn of_chunk(chunk: &mlrl_shared::wire::ChunkView) -> Vec<Trajectory> {
        let l = chunk.layout();
        (0..l.envs)
            .map(|i| Trajectory {
                states: (0..l.steps).map(|t| chunk.state(i, t).to_vec()).collect(),
                actions: (0..l.steps).map(|t| chunk.action(i, t).to_vec()).collect(),
                ends: (0..l.steps)
                    .map(|t| chunk.end(i, t).expect("end code").ends_episode())
                    .collect(),
            })
            .collect()
    }
}

/// The physics floor of a rollout: `Env::step` alone over the same states
/// with the same actions as `trajectories` (each started from its recorded
/// state; at each episode's end `Env::reset`, as the actor, then the
/// recorded state of the next step, so that resets cost what they cost the
/// rollout and the steps after them are the rollout's), the
/// trajectories shared out over `threads` threads, each replaying its share
/// until `budget` has passed: steps/s in all. Random actions
/// ([`env_floor`]) reach other states than a policy's, and the physics'
/// cost depends on the state (contacts): only a replay measures the floor
/// of the steps a rollout took.
pub fn replay_floor(
    task: &str,
    trajectories: &[Trajectory],
    threads: usize,
    budget: Duration,
) -> f64 {
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|k| {
                let share: Vec<&Trajectory> =
                    trajectories.iter().skip(k).step_by(threads).collect();
                s.spawn(move || {
                    let mut env = Env::new(task).expect("task");
                    let mut init = rng(0, Purpose::EnvInit(k as u32));
                    let (low, high) = env.action_bounds();
                    let (low, high) = (low.to_vec(), high.to_vec());
                    let mut obs = vec![0.0; env.obs_dim()];
                    let mut action = vec![0.0; env.action_dim()];
                    let (start, mut n) = (Instant::now(), 0usize);
                    while start.elapsed() < budget && !share.is_empty() {
                        for traj in &share {
                            env.physics_mut().set_state(&traj.states[0]);
                            for (t, raw) in traj.actions.iter().enumerate() {
                                for (j, a) in action.iter_mut().enumerate() {
                                    *a = raw[j].clamp(low[j], high[j]);
                                }
                                env.step(&action, &mut obs);
                                n += 1;
                                if traj.ends[t] {
                                    env.reset(&mut init, &mut obs);
                                    if t + 1 < traj.states.len() {
                                        env.physics_mut().set_state(&traj.states[t + 1]);
                                    }
                                }
                            }
                        }
                    }
                    n as f64 / start.elapsed().as_secs_f64()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("replay thread"))
            .sum()
    })
}
