//! The six DeepMind Control tasks of the paper, re-implemented on MuJoCo.
//!
//! Each task file mirrors its dm_control counterpart (`dm_control/suite/*.py`):
//! the same model (read at run time from the installed dm_control wheel, with the
//! Python task's edits), the same episode initialisation, observations (keys,
//! order, sizes, values) and reward. [`Env`] plays the part of
//! `dm_control.rl.control.Environment`: reset, step with action repeats, time limit.
//! Random draws come from the caller's seeded generator, never a global one.

mod ball_in_cup;
mod cartpole;
mod cheetah;
mod finger;
mod quadruped;
mod suite;
mod walker;

pub mod randomizers;

use crate::mujoco::Physics;
pub use suite::{suite_dir, SuiteError};

/// The generator every task draws from; seeded from the run's seed.
pub type TaskRng = mlrl_shared::seeding::Rng;

/// The tasks, by the names the command line and configs use (one list, kept
/// in `mlrl_shared::config` so that config validation knows it too).
pub const TASK_NAMES: [&str; 6] = mlrl_shared::config::TASKS;

/// One observation key: dm_control's name and its flattened size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObsKey {
    pub name: &'static str,
    pub size: usize,
}

impl ObsKey {
    pub const fn new(name: &'static str, size: usize) -> ObsKey {
        ObsKey { name, size }
    }
}

/// A task's fixed facts: observation keys and dm_control's episode timing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TaskSpec {
    /// The observation keys, in dm_control's order.
    pub obs_keys: &'static [ObsKey],
    /// dm_control's `time_limit`, seconds.
    pub time_limit: f64,
    /// dm_control's `control_timestep`, seconds; `None`: one physics step per
    /// agent step.
    pub control_timestep: Option<f64>,
}

/// What a task defines beyond its model. Observations are written flat, keys in
/// dm_control's order, each value flattened row-major.
pub trait Task: Send {
    fn spec(&self) -> &'static TaskSpec;
    /// `initialize_episode`, run between `Physics.reset()` and `after_reset()`.
    fn initialize_episode(&mut self, physics: &mut Physics, rng: &mut TaskRng);
    /// `get_observation`, flattened into `out` (length = sum of key sizes).
    fn observe(&self, physics: &Physics, out: &mut [f64]);
    /// `get_reward`.
    fn reward(&self, physics: &Physics) -> f64;
}

/// The result of [`Env::step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub reward: f64,
    /// The episode reached its time limit (none of the six tasks terminates early).
    pub last: bool,
    /// MuJoCo raised a warning during the step (an unstable simulation, which it
    /// may have reset): dm_control raises `PhysicsError` here.
    pub unstable: bool,
}

/// An environment's place in its episode (see [`Env::snapshot`]).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EnvSnapshot {
    pub state: Vec<f64>,
    pub step_count: usize,
}

/// A task with its physics: `control.Environment` for one task.
pub struct Env {
    name: &'static str,
    physics: Physics,
    task: Box<dyn Task>,
    n_sub_steps: usize,
    step_limit: f64,
    step_count: usize,
    obs_dim: usize,
    action_low: Vec<f64>,
    action_high: Vec<f64>,
}

/// Errors that come from what the user asked for (exit status 2 at the CLI).
#[derive(Debug)]
pub enum EnvError {
    UnknownTask(String),
    Suite(SuiteError),
    Model { task: &'static str, message: String },
}

impl std::fmt::Display for EnvError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EnvError::UnknownTask(t) => {
                write!(
                    f,
                    "unknown task {t:?}; expected one of: {}",
                    TASK_NAMES.join(", ")
                )
            }
            EnvError::Suite(e) => write!(f, "{e}"),
            EnvError::Model { task, message } => write!(f, "cannot build {task}: {message}"),
        }
    }
}

impl std::error::Error for EnvError {}

impl From<SuiteError> for EnvError {
    fn from(e: SuiteError) -> Self {
        EnvError::Suite(e)
    }
}

/// dm_control's `compute_n_steps`: control timestep / physics timestep, which
/// must be an integer to within 1e-8.
fn compute_n_steps(control_timestep: f64, physics_timestep: f64) -> Result<usize, String> {
    if control_timestep < physics_timestep {
        return Err(format!(
            "control timestep {control_timestep} is smaller than the physics timestep {physics_timestep}"
        ));
    }
    let ratio = control_timestep / physics_timestep;
    if (ratio - ratio.round()).abs() > 1e-8 {
        return Err(format!(
            "control timestep {control_timestep} is not a multiple of the physics timestep {physics_timestep}"
        ));
    }
    Ok(ratio.round() as usize)
}

impl Env {
    /// Builds a task by name, loading its model from the installed dm_control.
    pub fn new(name: &str) -> Result<Env, EnvError> {
        let Some(&name) = TASK_NAMES.iter().find(|&&t| t == name) else {
            return Err(EnvError::UnknownTask(name.to_string()));
        };
        let dir = suite_dir()?;
        let model_err = |message: String| EnvError::Model {
            task: name,
            message,
        };
        let (physics, task): (Physics, Box<dyn Task>) = match name {
            "cartpole-balance" => cartpole::balance(&dir),
            "ball_in_cup-catch" => ball_in_cup::catch(&dir),
            "finger-spin" => finger::spin(&dir),
            "cheetah-run" => cheetah::run(&dir),
            "walker-walk" => walker::walk(&dir),
            "quadruped-walk" => quadruped::walk(&dir),
            _ => unreachable!("TASK_NAMES and this match list the same tasks"),
        }
        .map_err(model_err)?;
        let spec = task.spec();
        let n_sub_steps = match spec.control_timestep {
            Some(dt) => compute_n_steps(dt, physics.timestep()).map_err(model_err)?,
            None => 1,
        };
        let step_limit = spec.time_limit / (physics.timestep() * n_sub_steps as f64);
        let obs_dim = spec.obs_keys.iter().map(|k| k.size).sum();
        let (mut action_low, mut action_high) = (Vec::new(), Vec::new());
        for a in 0..physics.nu() {
            let r = physics.actuator_ctrlrange_all();
            let limited = physics.actuator_ctrllimited(a);
            action_low.push(if limited { r[2 * a] } else { f64::NEG_INFINITY });
            action_high.push(if limited { r[2 * a + 1] } else { f64::INFINITY });
        }
        Ok(Env {
            name,
            physics,
            task,
            n_sub_steps,
            step_limit,
            step_count: 0,
            obs_dim,
            action_low,
            action_high,
        })
    }

    pub fn name(&self) -> &'static str {
        self.name
    }
    pub fn obs_keys(&self) -> &'static [ObsKey] {
        self.task.spec().obs_keys
    }
    /// Length of the flat observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn action_dim(&self) -> usize {
        self.action_low.len()
    }
    /// Lower and upper action bounds (dm_control's action_spec).
    pub fn action_bounds(&self) -> (&[f64], &[f64]) {
        (&self.action_low, &self.action_high)
    }
    /// One action uniform in the bounds into `action`: component i is
    /// `low[i] + (high[i] − low[i]) · U[0, 1)`, drawn in order from `rng`
    /// ([`randomizers::uniform`]). The random policy everywhere: the random
    /// baseline, `mlrl rollout --policy random`, recorded segments, benchmarks.
    pub fn random_action(&self, rng: &mut TaskRng, action: &mut [f64]) {
        let bounds = self.action_low.iter().zip(&self.action_high);
        for (a, (&low, &high)) in action.iter_mut().zip(bounds) {
            *a = randomizers::uniform(rng, low, high);
        }
    }
    /// Physics steps per agent step.
    pub fn n_sub_steps(&self) -> usize {
        self.n_sub_steps
    }
    /// Agent steps per episode (dm_control's step limit, rounded up).
    pub fn episode_steps(&self) -> usize {
        self.step_limit.ceil() as usize
    }
    pub fn physics(&self) -> &Physics {
        &self.physics
    }
    /// Mutable access for benchmarks and tools; what it changes mid-episode is
    /// the caller's responsibility.
    pub fn physics_mut(&mut self) -> &mut Physics {
        &mut self.physics
    }

    /// `Environment.reset()`: `Physics.reset()`, `initialize_episode`,
    /// `after_reset()`; writes the first observation into `obs`.
    pub fn reset(&mut self, rng: &mut TaskRng, obs: &mut [f64]) {
        self.step_count = 0;
        self.physics.reset();
        self.task.initialize_episode(&mut self.physics, rng);
        self.physics.after_reset();
        self.task.observe(&self.physics, obs);
    }

    /// Restores an `mjSTATE_INTEGRATION` state taken right after a reset, as
    /// `replay` does: sets it, recomputes derived quantities like `after_reset`,
    /// and restarts the episode clock. Writes the observation into `obs`.
    pub fn restore_reset_state(&mut self, state: &[f64], obs: &mut [f64]) {
        self.step_count = 0;
        self.physics.set_state(state);
        self.physics.after_reset();
        self.task.observe(&self.physics, obs);
    }

    /// Where the episode is, exactly: the `mjSTATE_INTEGRATION` state (which
    /// holds the solver's warm start) and the episode clock. With
    /// [`Env::restore`] an environment goes on bit for bit as if never stopped.
    pub fn snapshot(&self) -> EnvSnapshot {
        EnvSnapshot {
            state: self.physics.state(),
            step_count: self.step_count,
        }
    }

    /// Puts the environment where [`Env::snapshot`] found it: sets the state,
    /// recomputes the derived quantities that a step assumes current
    /// (`mj_forward`, which leaves the integration state as it is), and
    /// writes the observation into `obs`.
    pub fn restore(&mut self, snap: &EnvSnapshot, obs: &mut [f64]) -> Result<(), String> {
        if snap.state.len() != self.physics.state_size() {
            return Err(format!(
                "{}: a state of {} values, expected {}",
                self.name,
                snap.state.len(),
                self.physics.state_size()
            ));
        }
        self.step_count = snap.step_count;
        self.physics.set_state(&snap.state);
        self.physics.forward();
        self.task.observe(&self.physics, obs);
        Ok(())
    }

    /// `Environment.step(action)`: sets the controls, steps the physics
    /// `n_sub_steps` times, and writes the new observation into `obs`.
    pub fn step(&mut self, action: &[f64], obs: &mut [f64]) -> Step {
        assert_eq!(action.len(), self.action_dim(), "action dimension");
        self.physics.ctrl_mut().copy_from_slice(action);
        let warnings = self.physics.warnings();
        self.physics.step(self.n_sub_steps);
        let reward = self.task.reward(&self.physics);
        self.task.observe(&self.physics, obs);
        self.step_count += 1;
        Step {
            reward,
            last: self.step_count as f64 >= self.step_limit,
            unstable: self.physics.warnings() > warnings,
        }
    }

    /// The physics part of [`Env::step`] alone (no reward, observation or episode
    /// clock): what the physics benchmark measures.
    pub fn step_physics_only(&mut self, action: &[f64]) {
        self.physics.ctrl_mut().copy_from_slice(action);
        self.physics.step(self.n_sub_steps);
    }

    /// Splits a flat observation into its named parts.
    pub fn split_obs<'a>(&self, obs: &'a [f64]) -> Vec<(&'static str, &'a [f64])> {
        let mut out = Vec::new();
        let mut at = 0;
        for k in self.obs_keys() {
            out.push((k.name, &obs[at..at + k.size]));
            at += k.size;
        }
        out
    }
}
