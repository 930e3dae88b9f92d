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

#[test]
fn a_video_has_a_frame_per_step_at_the_control_rate() {
    let dir = scratch("rollout-video");
    let video = dir.join("zero.mp4");
    let out = mlrl(&[
        "rollout",
        "--task",
        "cartpole-balance",
        "--policy",
        "zero",
        "--episodes",
        "2",
        "--max-steps",
        "30",
        "--video",
        video.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lengths: Vec<u64> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["length"]
                .as_u64()
                .unwrap()
        })
        .collect();
    assert_eq!(lengths, [30, 30], "--max-steps ends each episode");
    // Episode 0 only: 30 frames at cartpole's 100 Hz control rate, 0.3 s.
    let (frames, fps, duration) = common::probe_video(&video);
    assert_eq!(frames, 30);
    assert!((fps - 100.0).abs() < 1e-9, "{fps} fps");
    assert!((duration - 0.3).abs() < 0.02, "{duration} s");
    // A name that is neither .mp4 nor .webm is bad input; nothing written.
    let bad = dir.join("zero.avi");
    let out = mlrl(&[
        "rollout",
        "--task",
        "cartpole-balance",
        "--policy",
        "zero",
        "--video",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--video") && err.contains(".mp4 or .webm"),
        "{err}"
    );
    assert!(!bad.exists());
}
