//! `cheetah-run` (dm_control/suite/cheetah.py: `run`).

use super::randomizers::uniform;
use super::{suite, ObsKey, Task, TaskRng, TaskSpec};
use crate::mujoco::{Obj, Physics};
use crate::rewards::{tolerance, Sigmoid};
use std::path::Path;

/// Running speed above which reward is 1.
const RUN_SPEED: f64 = 10.0;

const KEYS: &[ObsKey] = &[ObsKey::new("position", 8), ObsKey::new("velocity", 9)];

const SPEC: TaskSpec = TaskSpec {
    obs_keys: KEYS,
    time_limit: 10.0,
    control_timestep: None,
};

struct Run {
    /// `torso_subtreelinvel`.
    speed_sensor: usize,
}

pub fn run(dir: &Path) -> Result<(Physics, Box<dyn Task>), String> {
    let physics = suite::load(dir, "cheetah.xml")?;
    // The indexing of `initialize_episode` assumes one dof per joint.
    if physics.nq() != physics.njnt() || physics.nq() != 9 || physics.nv() != 9 {
        return Err(format!(
            "expected 9 single-dof joints, got nq = {}, nv = {}, njnt = {}",
            physics.nq(),
            physics.nv(),
            physics.njnt()
        ));
    }
    let task = Run {
        speed_sensor: physics.id(Obj::Sensor, "torso_subtreelinvel")?,
    };
    Ok((physics, Box::new(task)))
}

impl Run {
    /// Horizontal speed of the torso's subtree.
    fn speed(&self, p: &Physics) -> f64 {
        p.sensor(self.speed_sensor)[0]
    }
}

impl Task for Run {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut TaskRng) {
        // Limited joints uniform in their range (one draw per joint, in order).
        for j in 0..p.njnt() {
            if p.jnt_limited(j) {
                let [lo, hi] = p.jnt_range(j);
                let adr = p.jnt_qposadr(j);
                p.qpos_mut()[adr] = uniform(rng, lo, hi);
            }
        }
        // Stabilise the model with zero controls, then restart the clock.
        p.step(200);
        p.set_time(0.0);
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        // position: qpos without the horizontal root position; velocity: qvel.
        out[..8].copy_from_slice(&p.qpos()[1..9]);
        out[8..17].copy_from_slice(p.qvel());
    }

    fn reward(&self, p: &Physics) -> f64 {
        tolerance(
            self.speed(p),
            (RUN_SPEED, f64::INFINITY),
            RUN_SPEED,
            Sigmoid::Linear,
            0.0,
        )
    }
}
