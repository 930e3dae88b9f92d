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

/// `work(i)` on threads i = 0..`threads` at once, each returning its own
/// rate: the rates summed.
pub fn summed_rates(threads: usize, work: impl Fn(usize) -> f64 + Sync) -> f64 {
    let work = &work;
    std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads).map(|i| s.spawn(move || work(i))).collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("bench thread"))
            .sum()
    })
}

/// `Env::step` with random actions on `threads` threads at once: steps/s in all.
pub fn env_floor(task: &str, threads: usize, budget: Duration) -> f64 {
    summed_rates(threads, |i| {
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

    /// Steps `env` through the trajectory: each step from its recorded state
    /// (set before every step, so that the replay does not drift from the
    /// rollout where the physics is chaotic) with its recorded action
    /// clipped to the task's bounds (as the actor clips its policy's
    /// sample), and where an episode ended `Env::reset` (drawing from
    /// `init`), as the actor resets. `after_step(t, env)` sees the physics
    /// after step t, before any reset.
    pub fn replay(&self, env: &mut Env, init: &mut Rng, mut after_step: impl FnMut(usize, &Env)) {
        let (low, high) = env.action_bounds();
        let (low, high) = (low.to_vec(), high.to_vec());
        let mut obs = vec![0.0; env.obs_dim()];
        let mut action = vec![0.0; env.action_dim()];
        for (t, raw) in self.actions.iter().enumerate() {
            env.physics_mut().set_state(&self.states[t]);
            for (j, a) in action.iter_mut().enumerate() {
                *a = raw[j].clamp(low[j], high[j]);
            }
            env.step(&action, &mut obs);
            after_step(t, env);
            if self.ends[t] {
                env.reset(init, &mut obs);
            }
        }
    }
}

/// The physics floor of a rollout: `Env::step` alone over the same states
/// with the same actions as `trajectories` ([`Trajectory::replay`]: each
/// step from its recorded state; `Env::reset` where an episode ended, so
/// that resets cost what they cost the rollout), the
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
    summed_rates(threads, |k| {
        let share: Vec<&Trajectory> = trajectories.iter().skip(k).step_by(threads).collect();
        let mut env = Env::new(task).expect("task");
        let mut init = rng(0, Purpose::EnvInit(k as u32));
        let (start, mut n) = (Instant::now(), 0usize);
        while start.elapsed() < budget && !share.is_empty() {
            for traj in &share {
                traj.replay(&mut env, &mut init, |_, _| n += 1);
            }
        }
        n as f64 / start.elapsed().as_secs_f64()
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mlrl_actors::actor::{Actor, ActorSpec};
    use mlrl_actors::policy::Activation;
    use mlrl_shared::wire::{ChunkHeader, ChunkView};

    /// A replay visits the rollout's own states: after each step the physics
    /// is the chunk's next recorded state — cartpole's bit for bit;
    /// quadruped's positions and velocities to 1e-6 from the 12th step of an
    /// episode on. Its first steps after a reset come out otherwise (by up
    /// to 1.6 in a velocity at the first, decaying to 1e-8 by the 12th;
    /// cause not found: the solver's warm start is in the state set), so
    /// the replay is a floor of the same work, not a bitwise re-run.
    #[test]
    fn a_replay_steps_through_the_recorded_states() {
        for task in ["cartpole-balance", "quadruped-walk"] {
            let spec = ActorSpec {
                task: task.into(),
                index: 0,
                envs: 2,
                steps: 40,
                seed: 5,
                policy_hidden: vec![8],
                value_hidden: vec![8],
                activation: Activation::Tanh,
                gsde_sample_freq: None,
            };
            let mut actor = Actor::new(spec).unwrap();
            let (p, v) = actor.num_params();
            // Zero weights: actions are the Gaussian's noise, std 1 (and
            // often clipped); the normaliser's variances 1.
            let o = actor.layout().obs_dim;
            let mut policy = vec![0.0f32; p];
            policy[p - o..].fill(1.0);
            actor.load_weights(1, &policy, &vec![0.0; v]).unwrap();
            let mut payload = vec![0.0; actor.layout().len()];
            let mut header = ChunkHeader::default();
            actor.collect(&mut header, &mut payload);
            let view = ChunkView::new(actor.layout(), &payload).unwrap();
            let trajectories = Trajectory::of_chunk(&view);
            assert_eq!(trajectories.len(), 2);
            let mut env = Env::new(task).unwrap();
            let mut init = rng(0, Purpose::EnvInit(0));
            for traj in &trajectories {
                let mut checked = 0;
                traj.replay(&mut env, &mut init, |t, env| {
                    if t + 1 < traj.states.len() && !traj.ends[t] {
                        let (got, want) = (env.physics().state(), &traj.states[t + 1]);
                        // time, qpos, qvel: where the bodies are and move.
                        let n = 1 + env.physics().nq() + env.physics().nv();
                        let worst = got[..n]
                            .iter()
                            .zip(&want[..n])
                            .map(|(g, w)| (g - w).abs())
                            .fold(0.0, f64::max);
                        match task {
                            "cartpole-balance" => assert_eq!(got, *want, "{task} step {t}"),
                            _ if t >= 12 => assert!(worst < 1e-6, "{task} step {t}: {worst:e}"),
                            _ => {}
                        }
                        checked += 1;
                    }
                });
                assert_eq!(checked, 39, "{task}");
            }
            assert!(replay_floor(task, &trajectories, 1, Duration::from_millis(50)) > 0.0);
        }
    }
}
