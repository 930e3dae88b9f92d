//! dm_control's `suite.utils.randomizers`, drawing from the task's generator.

use super::TaskRng;
use crate::mujoco::{Physics, JNT_BALL, JNT_FREE, JNT_HINGE, JNT_SLIDE};
use rand::Rng;
use rand_distr::StandardNormal;

fn normalized<const N: usize>(mut v: [f64; N]) -> [f64; N] {
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    v.iter_mut().for_each(|x| *x /= norm);
    v
}

fn randn<const N: usize>(rng: &mut TaskRng) -> [f64; N] {
    std::array::from_fn(|_| rng.sample(StandardNormal))
}

/// numpy's `uniform(low, high)`: `low + (high - low) * U[0, 1)`; never panics
/// on an empty range.
pub fn uniform(rng: &mut TaskRng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.gen::<f64>()
}

/// `mju_axisAngle2Quat` for a unit axis.
pub fn axis_angle_quat(axis: [f64; 3], angle: f64) -> [f64; 4] {
    let (s, c) = (angle / 2.0).sin_cos();
    [c, axis[0] * s, axis[1] * s, axis[2] * s]
}

/// `random_limited_quaternion`: a random unit axis, an angle uniform in [0, limit).
pub fn random_limited_quaternion(rng: &mut TaskRng, limit: f64) -> [f64; 4] {
    let axis = normalized(randn::<3>(rng));
    let angle = rng.gen::<f64>() * limit;
    axis_angle_quat(axis, angle)
}

/// `randomize_limited_and_rotational_joints`: limited hinges and slides uniform
/// in their range, unlimited hinges uniform in [-pi, pi], ball joints uniform on
/// the 3-sphere (or a sector of it when limited), free joints' orientation from
/// normalised `rand(4)` (as dm_control does), their position untouched.
pub fn randomize_limited_and_rotational_joints(physics: &mut Physics, rng: &mut TaskRng) {
    for j in 0..physics.njnt() {
        let kind = physics.jnt_type(j);
        let [lo, hi] = physics.jnt_range(j);
        let adr = physics.jnt_qposadr(j);
        if physics.jnt_limited(j) {
            if kind == JNT_HINGE || kind == JNT_SLIDE {
                physics.qpos_mut()[adr] = uniform(rng, lo, hi);
            } else if kind == JNT_BALL {
                let q = random_limited_quaternion(rng, hi);
                physics.qpos_mut()[adr..adr + 4].copy_from_slice(&q);
            }
        } else if kind == JNT_HINGE {
            physics.qpos_mut()[adr] = uniform(rng, -std::f64::consts::PI, std::f64::consts::PI);
        } else if kind == JNT_BALL {
            let q = normalized(randn::<4>(rng));
            physics.qpos_mut()[adr..adr + 4].copy_from_slice(&q);
        } else if kind == JNT_FREE {
            let q = normalized(std::array::from_fn::<f64, 4, _>(|_| rng.gen::<f64>()));
            physics.qpos_mut()[adr + 3..adr + 7].copy_from_slice(&q);
        }
    }
}
