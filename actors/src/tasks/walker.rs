//! `walker-walk` (dm_control/suite/walker.py: `walk`, a `PlanarWalker` with
//! `move_speed = _WALK_SPEED`).

use super::randomizers::randomize_limited_and_rotational_joints;
use super::{suite, ObsKey, Task, TaskRng, TaskSpec};
use crate::mujoco::{Obj, Physics};
use crate::rewards::{tol, tolerance, Sigmoid};
use std::path::Path;

/// Minimal torso height above which the stand reward is 1.
const STAND_HEIGHT: f64 = 1.2;
/// Horizontal speed (m/s) above which the move reward is 1.
const WALK_SPEED: f64 = 1.0;

const KEYS: &[ObsKey] = &[
    ObsKey::new("orientations", 14),
    ObsKey::new("height", 1),
    ObsKey::new("velocity", 9),
];

const SPEC: TaskSpec = TaskSpec {
    obs_keys: KEYS,
    time_limit: 25.0,
    control_timestep: Some(0.025),
};

struct Walk {
    torso_body: usize,
    /// `torso_subtreelinvel`.
    velocity_sensor: usize,
    move_speed: f64,
}

pub fn walk(dir: &Path) -> Result<(Physics, Box<dyn Task>), String> {
    let physics = suite::load(dir, "walker.xml")?;
    if physics.nbody() != 8 || physics.nv() != 9 {
        return Err(format!(
            "expected 8 bodies and 9 dofs, got nbody = {}, nv = {}",
            physics.nbody(),
            physics.nv()
        ));
    }
    let task = Walk {
        torso_body: physics.id(Obj::Body, "torso")?,
        velocity_sensor: physics.id(Obj::Sensor, "torso_subtreelinvel")?,
        move_speed: WALK_SPEED,
    };
    Ok((physics, Box::new(task)))
}

impl Walk {
    /// `xmat['torso', 'zz']`.
    fn torso_upright(&self, p: &Physics) -> f64 {
        p.xmat(self.torso_body)[8]
    }
    /// `xpos['torso', 'z']`.
    fn torso_height(&self, p: &Physics) -> f64 {
        p.xpos(self.torso_body)[2]
    }
    /// Horizontal velocity of the torso subtree's centre of mass.
    fn horizontal_velocity(&self, p: &Physics) -> f64 {
        p.sensor(self.velocity_sensor)[0]
    }
}

impl Task for Walk {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut TaskRng) {
        randomize_limited_and_rotational_joints(p, rng);
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        // orientations: xmat[1:, ['xx', 'xz']], flattened.
        let xmat = p.xmat_all();
        for b in 1..p.nbody() {
            out[2 * (b - 1)] = xmat[9 * b];
            out[2 * (b - 1) + 1] = xmat[9 * b + 2];
        }
        out[14] = self.torso_height(p);
        out[15..24].copy_from_slice(p.qvel());
    }

    fn reward(&self, p: &Physics) -> f64 {
        let standing = tol(
            self.torso_height(p),
            (STAND_HEIGHT, f64::INFINITY),
            STAND_HEIGHT / 2.0,
        );
        let upright = (1.0 + self.torso_upright(p)) / 2.0;
        let stand_reward = (3.0 * standing + upright) / 4.0;
        if self.move_speed == 0.0 {
            return stand_reward;
        }
        let move_reward = tolerance(
            self.horizontal_velocity(p),
            (self.move_speed, f64::INFINITY),
            self.move_speed / 2.0,
            Sigmoid::Linear,
            0.5,
        );
        stand_reward * (5.0 * move_reward + 1.0) / 6.0
    }
}
