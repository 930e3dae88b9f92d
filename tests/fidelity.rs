//! `mlrl replay` reproduces dm_control: for every task and two initial states,
//! 300 random actions from the post-reset state give every observation value
//! and reward within 1e-6 of dm_control's, with the same keys in the same order.
//! The reference traces are generated here from the installed dm_control.
//! Each task's compiled model is dm_control's, byte for byte.

mod common;
use common::*;
use serde_json::Value;

const TOLERANCE: f64 = 1e-6;

fn floats(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// Max abs difference between two observation dicts, checking key order.
fn obs_diff(ours: &Value, theirs: &Value, what: &str) -> f64 {
    let (o, t) = (ours.as_object().unwrap(), theirs.as_object().unwrap());
    let ok: Vec<&String> = o.keys().collect();
    let tk: Vec<&String> = t.keys().collect();
    assert_eq!(ok, tk, "{what}: observation keys differ");
    let mut worst = 0.0f64;
    for (key, tv) in t {
        let (a, b) = (floats(&o[key]), floats(tv));
        assert_eq!(a.len(), b.len(), "{what}: size of {key}");
        for (x, y) in a.iter().zip(&b) {
            worst = worst.max((x - y).abs());
        }
    }
    worst
}

fn check_task(task: &str) {
    let dir = scratch(&format!("fidelity-{task}"));
    run_reference_script(
        "make_traces.py",
        &[
            "--out",
            dir.to_str().unwrap(),
            "--tasks",
            task,
            "--seeds",
            "0,1",
            "--steps",
            "300",
        ],
    );
    for seed in [0, 1] {
        let path = dir.join(format!("{task}_seed{seed}.json"));
        let reference = read_json(&path);
        let out = mlrl(&["replay", "--trace", path.to_str().unwrap()]);
        assert!(
            out.status.success(),
            "replay failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let ours: Value = serde_json::from_slice(&out.stdout).expect("replay prints JSON");
        let what = format!("{task} seed {seed}");

        let d0 = obs_diff(
            &ours["initial_observation"],
            &reference["initial_observation"],
            &what,
        );
        assert!(
            d0 <= TOLERANCE,
            "{what}: initial observation differs by {d0:e}"
        );

        let (oo, ro) = (
            ours["observations"].as_array().unwrap(),
            reference["observations"].as_array().unwrap(),
        );
        assert_eq!(oo.len(), 300, "{what}: one observation per action");
        assert_eq!(oo.len(), ro.len());
        for (t, (a, b)) in oo.iter().zip(ro).enumerate() {
            let d = obs_diff(a, b, &what);
            assert!(
                d <= TOLERANCE,
                "{what}: observation after step {t} differs by {d:e}"
            );
        }
        let (rw, rr) = (floats(&ours["rewards"]), floats(&reference["rewards"]));
        assert_eq!(rw.len(), rr.len());
        for (t, (a, b)) in rw.iter().zip(&rr).enumerate() {
            assert!(
                (a - b).abs() <= TOLERANCE,
                "{what}: reward at step {t}: {a} vs dm_control {b}"
            );
        }
    }
}

#[test]
fn cartpole_balance_matches_dm_control() {
    check_task("cartpole-balance");
}

#[test]
fn ball_in_cup_catch_matches_dm_control() {
    check_task("ball_in_cup-catch");
}

#[test]
fn finger_spin_matches_dm_control() {
    check_task("finger-spin");
}

#[test]
fn cheetah_run_matches_dm_control() {
    check_task("cheetah-run");
}

#[test]
fn walker_walk_matches_dm_control() {
    check_task("walker-walk");
}

#[test]
fn quadruped_walk_matches_dm_control() {
    check_task("quadruped-walk");
}

/// Every task compiles to dm_control's model, byte for byte in MuJoCo's binary
/// format (`mj_saveModel`): the same elements in the same order (ids), names
/// and parameters; quadruped's after `make_model`'s edits, finger's after
/// `initialize_episode`'s.
#[test]
fn models_are_dm_controls() {
    let dir = scratch("fidelity-models");
    run_reference_script("save_models.py", &["--out", dir.to_str().unwrap()]);
    for task in mlrl_actors::TASK_NAMES {
        let env = mlrl_actors::Env::new(task).expect("task loads");
        let ours = env.physics().model_bytes().expect("mj_saveModel");
        let theirs = std::fs::read(dir.join(format!("{task}.mjb"))).unwrap();
        let first_diff = ours.iter().zip(&theirs).position(|(a, b)| a != b);
        assert!(
            ours.len() == theirs.len() && first_diff.is_none(),
            "{task}: models differ ({} vs {} bytes, first difference at byte {first_diff:?})",
            ours.len(),
            theirs.len()
        );
    }
}
