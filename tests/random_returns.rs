//! The random-policy mean return per task agrees with dm_control's within three
//! combined standard errors. The initial-state distribution, the reward and the
//! episode length all feed into it, so this checks what the fixed-state replay
//! test cannot: that episodes start as dm_control's do.

mod common;
use common::*;
use mlrl_shared::run_dir::mean_se;
use serde_json::Value;

/// dm_control episodes per task (its cost dominates) and ours.
const REFERENCE_EPISODES: usize = 30;
const OUR_EPISODES: usize = 100;

fn check_task(task: &str) {
    let dir = scratch(&format!("random-returns-{task}"));
    let file = dir.join("reference.json");
    let n = REFERENCE_EPISODES.to_string();
    run_reference_script(
        "random_returns.py",
        &[
            "--out",
            file.to_str().unwrap(),
            "--tasks",
            task,
            "--episodes",
            &n,
            "--seed",
            "0",
        ],
    );
    let reference = &read_json(&file)["tasks"][task];
    let (dm_mean, dm_se) = (
        reference["mean"].as_f64().unwrap(),
        reference["se"].as_f64().unwrap(),
    );
    let dm_lengths: Vec<u64> = reference["lengths"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_u64().unwrap())
        .collect();

    let out = mlrl(&[
        "rollout",
        "--task",
        task,
        "--policy",
        "random",
        "--episodes",
        &OUR_EPISODES.to_string(),
        "--seed",
        "0",
    ]);
    assert!(
        out.status.success(),
        "rollout failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<Value> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).expect("one JSON object per line"))
        .collect();
    assert_eq!(lines.len(), OUR_EPISODES);
    let returns: Vec<f64> = lines
        .iter()
        .map(|l| l["return"].as_f64().unwrap())
        .collect();
    for (i, l) in lines.iter().enumerate() {
        assert_eq!(l["episode"].as_u64(), Some(i as u64));
        assert_eq!(
            l["length"].as_u64(),
            Some(dm_lengths[0]),
            "{task}: episode length differs from dm_control's"
        );
    }
    let (mean, se) = mean_se(&returns);
    let bound = 3.0 * (se * se + dm_se * dm_se).sqrt();
    eprintln!("{task}: ours {mean:.3} ± {se:.3} (n={OUR_EPISODES}), dm_control {dm_mean:.3} ± {dm_se:.3} (n={REFERENCE_EPISODES})");
    assert!(
        (mean - dm_mean).abs() <= bound,
        "{task}: random-policy mean return {mean:.3} ± {se:.3} vs dm_control {dm_mean:.3} ± {dm_se:.3}: differs by more than 3 SE ({bound:.3})"
    );
}

#[test]
fn cartpole_balance_random_return() {
    check_task("cartpole-balance");
}

#[test]
fn ball_in_cup_catch_random_return() {
    check_task("ball_in_cup-catch");
}

#[test]
fn finger_spin_random_return() {
    check_task("finger-spin");
}

#[test]
fn cheetah_run_random_return() {
    check_task("cheetah-run");
}

#[test]
fn walker_walk_random_return() {
    check_task("walker-walk");
}

#[test]
fn quadruped_walk_random_return() {
    check_task("quadruped-walk");
}
