//! `mlrl rollout`: one JSON line per episode; same seed, same output.

mod common;
use common::*;

fn rollout(task: &str, policy: &str, episodes: &str, seed: &str) -> String {
    let out = mlrl(&[
        "rollout",
        "--task",
        task,
        "--policy",
        policy,
        "--episodes",
        episodes,
        "--seed",
        seed,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn same_seed_same_episodes_other_seed_other_episodes() {
    for task in ["cartpole-balance", "finger-spin"] {
        let a = rollout(task, "random", "3", "5");
        assert_eq!(
            a,
            rollout(task, "random", "3", "5"),
            "{task}: rerun differs"
        );
        assert_ne!(
            a,
            rollout(task, "random", "3", "6"),
            "{task}: seed has no effect"
        );
    }
}

#[test]
fn lines_are_episode_return_length() {
    let text = rollout("cheetah-run", "zero", "2", "0");
    let lines: Vec<serde_json::Value> = text
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    for (i, l) in lines.iter().enumerate() {
        let keys: Vec<&String> = l.as_object().unwrap().keys().collect();
        assert_eq!(keys, ["episode", "return", "length"]);
        assert_eq!(l["episode"], i);
        assert_eq!(l["length"], 1000);
        let r = l["return"].as_f64().unwrap();
        assert!((0.0..=1000.0).contains(&r), "return {r} outside [0, 1000]");
    }
}
