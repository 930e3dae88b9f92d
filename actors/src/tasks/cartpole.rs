//! `cartpole-balance` (dm_control/suite/cartpole.py: `balance`, one pole,
//! `swing_up=False`, `sparse=False`).

use super::randomizers::uniform;
use super::{suite, ObsKey, Task, TaskRng, TaskSpec};
use crate::mujoco::{Obj, Physics};
use crate::rewards::{tol, tolerance, Sigmoid};
use rand::Rng;
use rand_distr::StandardNormal;
use std::path::Path;

const KEYS: &[ObsKey] = &[ObsKey::new("position", 3), ObsKey::new("velocity", 2)];

const SPEC: TaskSpec = TaskSpec {
    obs_keys: KEYS,
    time_limit: 10.0,
    control_timestep: None,
};

struct Balance {
    slider_qpos: usize,
    pole_body: usize,
}

pub fn balance(dir: &Path) -> Result<(Physics, Box<dyn Task>), String> {
    let physics = suite::load(dir, "cartpole.xml")?;
    let slider = physics.id(Obj::Joint, "slider")?;
    let task = Balance {
        slider_qpos: physics.jnt_qposadr(slider),
        // `xmat[2:]`: the pole is body 2 (world, cart, pole_1).
        pole_body: 2,
    };
    assert_eq!(
        physics.nbody(),
        3,
        "one-pole cartpole has world, cart and pole"
    );
    Ok((physics, Box::new(task)))
}

impl Balance {
    fn cart_position(&self, p: &Physics) -> f64 {
        p.qpos()[self.slider_qpos]
    }
    fn pole_angle_cosine(&self, p: &Physics) -> f64 {
        p.xmat(self.pole_body)[8]
    }
}

impl Task for Balance {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut TaskRng) {
        let nv = p.nv();
        p.qpos_mut()[self.slider_qpos] = uniform(rng, -0.1, 0.1);
        for i in 1..nv {
            p.qpos_mut()[i] = uniform(rng, -0.034, 0.034);
        }
        for i in 0..nv {
            p.qvel_mut()[i] = 0.01 * rng.sample::<f64, _>(StandardNormal);
        }
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        // bounded_position: cart position, then the pole's xmat zz and xz.
        let m = p.xmat(self.pole_body);
        out[0] = self.cart_position(p);
        out[1] = m[8];
        out[2] = m[2];
        out[3..5].copy_from_slice(&p.qvel()[..2]);
    }

    fn reward(&self, p: &Physics) -> f64 {
        let upright = (self.pole_angle_cosine(p) + 1.0) / 2.0;
        let centered = (1.0 + tol(self.cart_position(p), (0.0, 0.0), 2.0)) / 2.0;
        let small_control = tolerance(p.ctrl()[0], (0.0, 0.0), 1.0, Sigmoid::Quadratic, 0.0);
        let small_control = (4.0 + small_control) / 5.0;
        let small_velocity = (1.0 + tol(p.qvel()[1], (0.0, 0.0), 5.0)) / 2.0;
        upright * small_control * small_velocity * centered
    }
}
