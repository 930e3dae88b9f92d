//! `finger-spin` (dm_control/suite/finger.py: `spin`, the `Spin` task).

use super::randomizers::randomize_limited_and_rotational_joints;
use super::{suite, ObsKey, Task, TaskRng, TaskSpec};
use crate::mujoco::{Obj, Physics};
use std::path::Path;

const KEYS: &[ObsKey] = &[
    ObsKey::new("position", 4),
    ObsKey::new("velocity", 3),
    ObsKey::new("touch", 2),
];

const SPEC: TaskSpec = TaskSpec {
    obs_keys: KEYS,
    time_limit: 20.0,
    control_timestep: Some(0.02),
};

/// Spinning faster than this (radian/second, clockwise) earns the reward.
const SPIN_VELOCITY: f64 = 15.0;
/// `Spin.initialize_episode` sets `dof_damping['hinge']` to this.
const HINGE_DAMPING: f64 = 0.03;
const MAX_ATTEMPTS: usize = 1000;

struct Spin {
    hinge_dof: usize,
    proximal: usize,
    distal: usize,
    proximal_velocity: usize,
    distal_velocity: usize,
    hinge_velocity: usize,
    tip: usize,
    spinner: usize,
    touchtop: usize,
    touchbottom: usize,
}

pub fn spin(dir: &Path) -> Result<(Physics, Box<dyn Task>), String> {
    let mut physics = suite::load(dir, "finger.xml")?;
    let sensor = |name| physics.id(Obj::Sensor, name);
    let hinge = physics.id(Obj::Joint, "hinge")?;
    let task = Spin {
        hinge_dof: physics.jnt_dofadr(hinge),
        proximal: sensor("proximal")?,
        distal: sensor("distal")?,
        proximal_velocity: sensor("proximal_velocity")?,
        distal_velocity: sensor("distal_velocity")?,
        hinge_velocity: sensor("hinge_velocity")?,
        tip: sensor("tip")?,
        spinner: sensor("spinner")?,
        touchtop: sensor("touchtop")?,
        touchbottom: sensor("touchbottom")?,
    };
    // dm_control edits the model in every `initialize_episode` (and the edit
    // persists); applying it here too makes a restored state (`replay`, which
    // skips `initialize_episode`) run on the same model. Nothing reads the
    // damping before the first `initialize_episode` but a forward pass at rest.
    physics.dof_damping_mut()[task.hinge_dof] = HINGE_DAMPING;
    // It also hides the target and tip sites (alpha 0): visual only, once here.
    for name in ["target", "tip"] {
        let site = physics.id(Obj::Site, name)?;
        physics.site_rgba_all_mut()[4 * site + 3] = 0.0;
    }
    Ok((physics, Box::new(task)))
}

impl Spin {
    fn hinge_velocity(&self, p: &Physics) -> f64 {
        p.sensor(self.hinge_velocity)[0]
    }
    /// The (x, z) position of the tip relative to the hinge.
    fn tip_position(&self, p: &Physics) -> [f64; 2] {
        let tip = p.sensor(self.tip);
        let spinner = p.sensor(self.spinner);
        [tip[0] - spinner[0], tip[2] - spinner[2]]
    }
}

impl Task for Spin {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut TaskRng) {
        // The site_rgba alpha edits are visual only: `spin` makes them once.
        p.dof_damping_mut()[self.hinge_dof] = HINGE_DAMPING;
        // `_set_random_joint_angles`: a random collision-free state.
        for _ in 0..MAX_ATTEMPTS {
            randomize_limited_and_rotational_joints(p, rng);
            p.after_reset();
            if p.ncon() == 0 {
                return;
            }
        }
        panic!("finger-spin: could not find a collision-free state after {MAX_ATTEMPTS} attempts");
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        // bounded_position: the finger's joint angles, then the tip position.
        out[0] = p.sensor(self.proximal)[0];
        out[1] = p.sensor(self.distal)[0];
        out[2..4].copy_from_slice(&self.tip_position(p));
        out[4] = p.sensor(self.proximal_velocity)[0];
        out[5] = p.sensor(self.distal_velocity)[0];
        out[6] = self.hinge_velocity(p);
        out[7] = p.sensor(self.touchtop)[0].ln_1p();
        out[8] = p.sensor(self.touchbottom)[0].ln_1p();
    }

    fn reward(&self, p: &Physics) -> f64 {
        f64::from(u8::from(self.hinge_velocity(p) <= -SPIN_VELOCITY))
    }
}
