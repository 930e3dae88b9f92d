//! `quadruped-walk` (dm_control/suite/quadruped.py: `walk`, the `Move` task with
//! `desired_speed=_WALK_SPEED`, on `make_model(floor_size=_DEFAULT_TIME_LIMIT *
//! _WALK_SPEED)`: no terrain, no rangefinders, no walls and ball).
//!
//! dm_control edits the model's XML with lxml; [`make_model`] makes the same
//! edits on the parsed model with MuJoCo's mjSpec ([`ModelSpec`]): set the
//! floor's size, delete the four walls, the ball body, the target site, the
//! terrain geom and every rangefinder sensor.

use super::{suite, ObsKey, Task, TaskRng, TaskSpec};
use crate::mujoco::{ModelSpec, Obj, Physics, SensorType, JNT_HINGE};
use crate::rewards::{tolerance, Sigmoid};
use rand::Rng;
use rand_distr::StandardNormal;
use std::path::Path;

const DEFAULT_TIME_LIMIT: f64 = 20.0;
const CONTROL_TIMESTEP: f64 = 0.02;
const WALK_SPEED: f64 = 0.5;

const WALLS: [&str; 4] = ["wall_px", "wall_py", "wall_nx", "wall_ny"];

const KEYS: &[ObsKey] = &[
    ObsKey::new("egocentric_state", 44),
    ObsKey::new("torso_velocity", 3),
    ObsKey::new("torso_upright", 1),
    ObsKey::new("imu", 6),
    ObsKey::new("force_torque", 24),
];

const SPEC: TaskSpec = TaskSpec {
    obs_keys: KEYS,
    time_limit: DEFAULT_TIME_LIMIT,
    control_timestep: Some(CONTROL_TIMESTEP),
};

/// `IMU` sensors (types gyro and accelerometer), in model (sensor id) order, as
/// `Physics._get_sensor_names` lists them.
const IMU_SENSORS: [&str; 2] = ["imu_accel", "imu_gyro"];
/// The force and torque sensors, in model order.
const FORCE_TORQUE_SENSORS: [&str; 8] = [
    "force_toe_front_left",
    "force_toe_front_right",
    "force_toe_back_right",
    "force_toe_back_left",
    "torque_toe_front_left",
    "torque_toe_front_right",
    "torque_toe_back_right",
    "torque_toe_back_left",
];

/// `make_model(floor_size, terrain=False, rangefinders=False,
/// walls_and_ball=False)` applied to the parsed `quadruped.xml`. dm_control
/// writes the floor's size as the text `f'{floor_size} {floor_size} .5'`,
/// which parses back to these doubles (Python's `str(float)` round-trips).
fn make_model(spec: &mut ModelSpec, floor_size: Option<f64>) -> Result<(), String> {
    if let Some(size) = floor_size {
        spec.set_geom_size("floor", [size, size, 0.5])?;
    }
    // Walls, ball and target.
    for wall in WALLS {
        spec.delete(Obj::Geom, wall)?;
    }
    spec.delete(Obj::Body, "ball")?;
    spec.delete(Obj::Site, "target")?;
    // Terrain.
    spec.delete(Obj::Geom, "terrain")?;
    // Rangefinders (`findall('.//rangefinder')`: none is not an error).
    spec.delete_sensors(SensorType::Rangefinder)?;
    Ok(())
}

struct Move {
    desired_speed: f64,
    root_qpos: usize,
    torso_body: usize,
    /// qpos and qvel addresses of the hinge joints, in joint id order.
    hinge_qpos: Vec<usize>,
    hinge_dof: Vec<usize>,
    velocimeter: usize,
    imu: [usize; 2],
    force_torque: [usize; 8],
}

pub fn walk(dir: &Path) -> Result<(Physics, Box<dyn Task>), String> {
    let floor_size = DEFAULT_TIME_LIMIT * WALK_SPEED;
    let physics = suite::load_edited(dir, "quadruped.xml", |spec| {
        make_model(spec, Some(floor_size))
    })?;
    let root = physics.id(Obj::Joint, "root")?;
    let hinges: Vec<usize> = (0..physics.njnt())
        .filter(|&j| physics.jnt_type(j) == JNT_HINGE)
        .collect();
    let sensor = |name: &str| physics.id(Obj::Sensor, name);
    let imu = [sensor(IMU_SENSORS[0])?, sensor(IMU_SENSORS[1])?];
    let mut force_torque = [0; 8];
    for (id, name) in force_torque.iter_mut().zip(FORCE_TORQUE_SENSORS) {
        *id = sensor(name)?;
    }
    let task = Move {
        desired_speed: WALK_SPEED,
        root_qpos: physics.jnt_qposadr(root),
        torso_body: physics.id(Obj::Body, "torso")?,
        hinge_qpos: hinges.iter().map(|&j| physics.jnt_qposadr(j)).collect(),
        hinge_dof: hinges.iter().map(|&j| physics.jnt_dofadr(j)).collect(),
        velocimeter: sensor("velocimeter")?,
        imu,
        force_torque,
    };
    let ego = 2 * task.hinge_qpos.len() + physics.na();
    if ego != KEYS[0].size {
        return Err(format!(
            "egocentric_state has {ego} values, expected {}",
            KEYS[0].size
        ));
    }
    let ft: usize = force_torque.iter().map(|&s| physics.sensor(s).len()).sum();
    let imu_len: usize = imu.iter().map(|&s| physics.sensor(s).len()).sum();
    if ft != 24 || imu_len != 6 {
        return Err(format!(
            "force_torque has {ft} values and imu {imu_len}, expected 24 and 6"
        ));
    }
    Ok((physics, Box::new(task)))
}

impl Move {
    fn torso_upright(&self, p: &Physics) -> f64 {
        p.xmat(self.torso_body)[8]
    }
    fn torso_velocity<'a>(&self, p: &'a Physics) -> &'a [f64] {
        p.sensor(self.velocimeter)
    }

    /// `_find_non_contacting_height(physics, orientation)` at x = y = 0: from
    /// z = 0 up in 1 cm steps until the reset model has no contacts.
    fn find_non_contacting_height(&self, p: &mut Physics, orientation: [f64; 4]) {
        let mut z = 0.0;
        let mut attempts = 0;
        loop {
            // `with physics.reset_context()`: reset, set the root, after_reset.
            p.reset();
            let a = self.root_qpos;
            p.qpos_mut()[a..a + 3].copy_from_slice(&[0.0, 0.0, z]);
            p.qpos_mut()[a + 3..a + 7].copy_from_slice(&orientation);
            p.after_reset();
            let ncon = p.ncon();
            z += 0.01;
            attempts += 1;
            if ncon == 0 {
                return;
            }
            assert!(
                attempts <= 10000,
                "Failed to find a non-contacting configuration."
            );
        }
    }
}

impl Task for Move {
    fn spec(&self) -> &'static TaskSpec {
        &SPEC
    }

    fn initialize_episode(&mut self, p: &mut Physics, rng: &mut TaskRng) {
        let mut q: [f64; 4] = std::array::from_fn(|_| rng.sample(StandardNormal));
        // `orientation /= np.linalg.norm(orientation)`.
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        q.iter_mut().for_each(|x| *x /= norm);
        self.find_non_contacting_height(p, q);
    }

    fn observe(&self, p: &Physics, out: &mut [f64]) {
        let mut at = 0;
        let mut put = |values: &[f64]| {
            out[at..at + values.len()].copy_from_slice(values);
            at += values.len();
        };
        // egocentric_state: hinge qpos, hinge qvel, act.
        let (qpos, qvel) = (p.qpos(), p.qvel());
        put(&self.hinge_qpos.iter().map(|&i| qpos[i]).collect::<Vec<_>>());
        put(&self.hinge_dof.iter().map(|&i| qvel[i]).collect::<Vec<_>>());
        put(p.act());
        put(self.torso_velocity(p));
        put(&[self.torso_upright(p)]);
        for &s in &self.imu {
            put(p.sensor(s));
        }
        for &s in &self.force_torque {
            put(&p.sensor(s).iter().map(|x| x.asinh()).collect::<Vec<_>>());
        }
        debug_assert_eq!(at, out.len());
    }

    fn reward(&self, p: &Physics) -> f64 {
        let speed = self.desired_speed;
        let move_reward = tolerance(
            self.torso_velocity(p)[0],
            (speed, f64::INFINITY),
            speed,
            Sigmoid::Linear,
            0.5,
        );
        // `_upright_reward(physics)`, deviation_angle = 0: cos(0) = 1.
        let deviation = 1.0;
        let upright = tolerance(
            self.torso_upright(p),
            (deviation, f64::INFINITY),
            1.0 + deviation,
            Sigmoid::Linear,
            0.0,
        );
        upright * move_reward
    }
}

#[cfg(test)]
mod tests {
    /// The sizes dm_control's `quadruped.make_model(floor_size=10.0)` compiles
    /// to (measured in the venv's Python: nbody 18, ngeom 20, nsite 29,
    /// nsensordata 36, nq 23, nv 22, nu 12, na 12, floor size 10 10 .5).
    #[test]
    fn compiled_model_matches_dm_control() {
        use crate::mujoco::Obj;
        let dir = crate::tasks::suite_dir().expect("dm_control suite (run scripts/setup.sh)");
        let (p, _) = super::walk(&dir).unwrap();
        let sizes = (
            p.nbody(),
            p.ngeom(),
            p.nsite(),
            p.nsensordata(),
            p.nq(),
            p.nv(),
            p.nu(),
            p.na(),
        );
        assert_eq!(sizes, (18, 20, 29, 36, 23, 22, 12, 12));
        assert_eq!(
            p.geom_size(p.id(Obj::Geom, "floor").unwrap()),
            [10.0, 10.0, 0.5]
        );
        for gone in [
            "wall_px", "wall_py", "wall_nx", "wall_ny", "terrain", "ball",
        ] {
            assert!(p.id(Obj::Geom, gone).is_err(), "{gone}");
        }
        assert!(p.id(Obj::Site, "target").is_err());
        assert!(p.id(Obj::Sensor, "rf_00").is_err());
        assert!(p.id(Obj::Site, "rf_00").is_ok());
    }
}
