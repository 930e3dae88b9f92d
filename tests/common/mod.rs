//! Helpers shared by the integration tests: running the `mlrl` binary and the
//! dm_control reference scripts (tests/reference/*.py, in the venv that
//! scripts/setup.sh makes).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The venv's python (dm_control 1.0.50, mujoco 3.17.0).
pub fn python() -> PathBuf {
    let venv = std::env::var("MLRL_VENV")
        .ok()
        .or(option_env!("MLRL_VENV").map(str::to_string))
        .unwrap_or_else(|| repo().join(".deps/venv").display().to_string());
    let py = Path::new(&venv).join("bin/python");
    assert!(py.exists(), "no {}: run scripts/setup.sh", py.display());
    py
}

/// Runs a reference script with arguments; panics with its stderr on failure.
pub fn run_reference_script(script: &str, args: &[&str]) {
    let out = Command::new(python())
        .arg(repo().join("tests/reference").join(script))
        .args(args)
        .output()
        .expect("start python");
    assert!(
        out.status.success(),
        "{script} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Runs the `mlrl` binary built for these tests.
pub fn mlrl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mlrl"))
        .args(args)
        .output()
        .expect("start mlrl")
}

/// The directory a `configs/cartpole-balance.toml` run with these `--set`s
/// gets under `--runs`: `cartpole-balance-<algorithm>-seed<seed>`, from the
/// last `run.algorithm=` and `run.seed=` (the defaults rbrl-kl and 0).
pub fn run_name(sets: &[&str]) -> String {
    let last = |key: &str| sets.iter().rev().find_map(|s| s.strip_prefix(key));
    format!(
        "cartpole-balance-{}-seed{}",
        last("run.algorithm=").unwrap_or("rbrl-kl"),
        last("run.seed=").unwrap_or("0")
    )
}

/// A fresh scratch folder under target/, unique per test.
pub fn scratch(name: &str) -> PathBuf {
    let dir = repo().join("target/test-scratch").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The main job's fast PPO settings (configs/demo/sweep.toml): 2 actors × 8
/// envs × 250 steps, lr 3e-4 and clip 0.2 constant, 10 epochs of minibatches
/// of 250, 64×64 networks, one libtorch thread on its AVX2 kernels (the
/// learning tests' figures were measured so; another thread count or the
/// AVX-512 kernels round otherwise, and a learning run is chaotic enough that
/// a seed's trajectory then differs: `learner.cpu_kernels` in
/// configs/base.toml). The learning tests add the algorithm, steps and
/// evaluation.
pub const FAST_PPO: &[&str] = &[
    "actors.processes=2",
    "actors.envs_per_process=8",
    "ppo.steps_per_env=250",
    "ppo.epochs=10",
    "ppo.minibatch=250",
    "ppo.learning_rate=3e-4",
    "ppo.lr_schedule=constant",
    "ppo.clip_range=0.2",
    "ppo.clip_schedule=constant",
    "ppo.policy_hidden=[64,64]",
    "ppo.value_hidden=[64,64]",
    "learner.threads=1",
    "learner.cpu_kernels=avx2",
];

/// A rating run of a few seconds (RbRL, the simulated rater): 2 actors ×
/// 2 envs × 250 steps, rounds of 10 queries every 2000 steps after 2000, 40
/// ratings in all.
pub const TINY_RBRL: &[&str] = &[
    "run.algorithm=rbrl",
    "run.total_steps=12000",
    "actors.processes=2",
    "actors.envs_per_process=2",
    "ppo.steps_per_env=250",
    "ppo.epochs=2",
    "ppo.minibatch=250",
    "ppo.policy_hidden=[32,32]",
    "ppo.value_hidden=[32,32]",
    "eval.every_steps=6000",
    "eval.episodes=2",
    "rating.pretrain_steps=2000",
    "rating.round_every_steps=2000",
    "rating.round_size=10",
    "rating.budget=40",
    "reward.hidden=[32,32]",
    "reward.ensemble=2",
    "reward.max_epochs=20",
];

/// Sweep-file `[set]` overrides (quoted keys, one a line) that make a random-policy run take well under a second.
pub const TINY_RUN: &str = r#"
"run.algorithm" = "random"
"run.total_steps" = 2000
"eval.every_steps" = 1000
"eval.episodes" = 1
"actors.processes" = 1
"actors.envs_per_process" = 1
"ppo.steps_per_env" = 1000
"ppo.minibatch" = 64
"#;

/// The status a run killed mid-way leaves behind: `running`, attempt 1.
pub fn interrupted_status() -> mlrl_shared::run_dir::Status {
    mlrl_shared::run_dir::Status {
        state: mlrl_shared::run_dir::State::Running,
        started_unix: 1,
        finished_unix: None,
        error: None,
        attempt: 1,
    }
}

/// A run's metrics.csv without its time columns (`TIME_COLUMNS`): header
/// then rows, what two runs of one config and seed must share.
pub fn metrics_without_time(path: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let keep: Vec<usize> = (0..header.len())
        .filter(|&i| !mlrl_learner::engine::metrics::TIME_COLUMNS.contains(&header[i]))
        .collect();
    std::iter::once(keep.iter().map(|&i| header[i].to_string()).collect())
        .chain(lines.map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            keep.iter().map(|&i| cells[i].to_string()).collect()
        }))
        .collect()
}

/// `ffprobe`'s frame count, frame rate and duration of a video's stream.
pub fn probe_video(path: &std::path::Path) -> (u64, f64, f64) {
    let out = std::process::Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0", "-count_frames"])
        .args([
            "-show_entries",
            "stream=nb_read_frames,avg_frame_rate,codec_name",
        ])
        .args(["-show_entries", "format=duration", "-of", "json"])
        .arg(path)
        .output()
        .expect("ffprobe runs (scripts/setup.sh test installs ffmpeg)");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let stream = &v["streams"][0];
    let frames = stream["nb_read_frames"].as_str().unwrap().parse().unwrap();
    let (num, den) = stream["avg_frame_rate"]
        .as_str()
        .unwrap()
        .split_once('/')
        .unwrap();
    let fps = num.parse::<f64>().unwrap() / den.parse::<f64>().unwrap();
    let duration = v["format"]["duration"].as_str().unwrap().parse().unwrap();
    (frames, fps, duration)
}
