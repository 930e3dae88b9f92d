//! `mlrl replay` reproduces dm_control: for every task and two initial states,
//! 300 random actions from the post-reset state give every observation value
//! and reward within 1e-6 of dm_control's, with the same keys in the same order.
//! The reference traces are generated here from the installed dm_control.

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
