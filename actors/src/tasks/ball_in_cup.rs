//! `ball_in_cup-catch` (dm_control/suite/ball_in_cup.py: `catch`, the
//! `BallInCup` task).

use super::randomizers::uniform;
use super::{suite, ObsKey, Task, TaskRng, TaskSpec};
use crate::mujoco::{Obj, Physics};
use std::path::Path;

const KEYS: &[ObsKey] = &[ObsKey::new("position", 4), ObsKey::new("velocity", 4)];

const SPEC: TaskSpec = TaskSpec {
    obs_keys: KEYS,
    time_limit: 20.0,
    control_timestep: Some(0.02),
};

struct BallInCup {
    ball_x_qpos: usize,
    ball_z_qpos: usize,
    target_site: usize,
    ball_body: usize,
    /// `site_size['target', [0, 2]] - geom_size['ball', 0]`: how far the ball's
    /// centre may be from the target's, along x and z.
    slack: [f64; 2],
}

pub fn catch(dir: &Path) -> Result<(Physics, Box<dyn Task>), String> {
    let physics = suite::load(dir, "ball_in_cup.xml")?;
    let ball_x = physics.id(Obj::Joint, "ball_x")?;
    let ball_z = physics.id(Obj::Joint, "ball_z")?;
    let target_site = physics.id(Obj::Site, "target")?;
    let target_size = physics.site_size(target_site);
    let ball_radius = physics.geom_size(physics.id(Obj::Geom, "ball")?)[0];
    let task = BallInCup {
        ball_x_qpos: physics.jnt_qposadr(ball_x),
        ball_z_qpos: physics.jnt_qposadr(ball_z),
        target_site,
        ball_body: physics.id(Obj::Body, "ball")?,
        slack: [target_size[0] - ball_radius, target_size[2] - ball_radius],
    };
    assert_eq!(
        (physics.nq(), physics.nv()),
        (4, 4),
        "ball_in_cup has four slide joints"
    );
    Ok((physics, Box::new(task)))
}

impl BallInCup {
    /// `in_target`: 1 if the ball is inside the target box (in x and z), else 0.
    fn in_target(&self, p: &Physics) -> f64 {
        let target = p.site_xpos(self.target_site);
        let ball = p.xpos(self.ball_body);
        let dx = (target[0] - ball[0]).abs();
        let dz = (target[2] - ball[2]).abs();
        f64::from(u8::from(dx < self.slack[0] && dz < self.slack[1]))
    }
}

impl Task for BallInCup {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut TaskRng) {
        // A collision-free random ball position.
        loop {
            p.qpos_mut()[self.ball_x_qpos] = uniform(rng, -0.2, 0.2);
            p.qpos_mut()[self.ball_z_qpos] = uniform(rng, 0.2, 0.5);
            p.after_reset();
            if p.ncon() == 0 {
                break;
            }
        }
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        out[..4].copy_from_slice(p.qpos());
        out[4..8].copy_from_slice(p.qvel());
    }

    fn reward(&self, p: &Physics) -> f64 {
        self.in_target(p)
    }
}
