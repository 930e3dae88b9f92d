//! `python/mlrl_load.py` against the Rust code on a trained RbRL run: the
//! policy's deterministic actions and values (`policy.json` and
//! `policy_best.json`) and the reward model's r̂ (`reward.pt`) that Python
//! computes for 32 observations equal what mlrl's actors and learner compute
//! for them. And a finished run keeps its best policy: `policy_best.json` is
//! the policy of the evaluation with the highest mean return, which `mlrl
//! rollout --video` shows, and `mlrl report --videos` for each cell's best run.

mod common;

use common::{mlrl, python, repo, scratch, TINY_RBRL};
use mlrl_actors::policy::{GaussianPolicy, Mlp};
use mlrl_actors::Env;
use mlrl_learner::reward::RewardModel;
use mlrl_shared::config::Config;
use mlrl_shared::policy_file::{PolicyFile, BEST_POLICY_FILE, POLICY_FILE};
use mlrl_shared::seeding::{rng, Purpose};
use std::path::Path;
use std::process::Command;

const ROWS: usize = 32;

/// The actions (deterministic, clipped) and values the actors' code gives.
fn rust_policy(file: &Path, obs: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let p = PolicyFile::read(file).unwrap();
    let env = Env::new(&p.task).unwrap();
    let mut g = GaussianPolicy::for_env(&env, &p.policy_hidden, p.activation, ROWS);
    g.load_flat(&p.policy).unwrap();
    let a = p.action_dim;
    let (mut actions, mut raw, mut lp) =
        (vec![0.0; ROWS * a], vec![0.0f32; ROWS * a], [0.0f32; ROWS]);
    let mut r = rng(0, Purpose::Actions(0));
    g.act(obs, &mut r, true, &mut actions, &mut raw, &mut lp);
    let mut sizes = vec![p.obs_dim];
    sizes.extend(&p.value_hidden);
    sizes.push(1);
    let mut value = Mlp::new(&sizes, p.activation);
    value.load_flat(&p.value).unwrap();
    let mut norm = vec![0.0f32; obs.len()];
    g.normalize(obs, &mut norm);
    let mut v = vec![0.0f32; ROWS];
    value.forward_batch(&norm, ROWS, &mut v, &mut value.scratch(ROWS));
    (actions, v.into_iter().map(f64::from).collect())
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

fn floats(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .flat_map(|x| match x.as_array() {
            Some(row) => row.iter().map(|y| y.as_f64().unwrap()).collect(),
            None => vec![x.as_f64().unwrap()],
        })
        .collect()
}

#[test]
fn python_loads_the_runs_policies_and_reward_model_as_mlrl_computes_them() {
    let dir = scratch("python-load");
    let run = dir.join("run");
    let mut args = vec![
        "train",
        "--config",
        "configs/cartpole-balance.toml",
        "--run-dir",
        run.to_str().unwrap(),
    ];
    for s in TINY_RBRL.iter().chain(&["eval.every_steps=3000"]) {
        args.extend(["--set", s]);
    }
    let out = mlrl(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );

    // The best policy is the one of the best evaluation after step 0.
    let eval = std::fs::read_to_string(run.join("eval.csv")).unwrap();
    let rows: Vec<(u64, f64)> = eval
        .lines()
        .skip(1)
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            (c[0].parse().unwrap(), c[2].parse().unwrap())
        })
        .filter(|(steps, _)| *steps > 0)
        .collect();
    assert!(rows.len() >= 4, "{eval}");
    let best = rows
        .iter()
        .fold(rows[0], |b, &r| if r.1 > b.1 { r } else { b });
    let best_file = PolicyFile::read(&run.join(BEST_POLICY_FILE)).unwrap();
    assert_eq!(best_file.env_steps, best.0, "best of {rows:?}");
    let last_file = PolicyFile::read(&run.join(POLICY_FILE)).unwrap();
    assert_eq!(last_file.env_steps, rows.last().unwrap().0);

    // 32 observations in [-2, 2], the task's own scale.
    let env = Env::new("cartpole-balance").unwrap();
    let d = env.obs_dim();
    let obs: Vec<f64> = (0..ROWS * d)
        .map(|i| 2.0 * (0.37 * i as f64).sin())
        .collect();
    let (actions, values) = rust_policy(&run.join(POLICY_FILE), &obs);
    let (best_actions, _) = rust_policy(&run.join(BEST_POLICY_FILE), &obs);

    let config = Config::load(run.join("config.toml"), &[]).unwrap();
    let a = env.action_dim();
    let mut init = rng(0, Purpose::Torch);
    let mut model = RewardModel::new(
        &config.reward,
        config.rating.classes as usize,
        d,
        a,
        &mut init,
    )
    .unwrap();
    model.load(&run.join("reward.pt")).unwrap();
    let (low, high) = env.action_bounds();
    model.set_action_bounds(low, high);
    let obs32: Vec<f32> = obs.iter().map(|&x| x as f32).collect();
    let act32: Vec<f32> = actions.iter().map(|&x| x as f32).collect();
    let rewards: Vec<f64> = model
        .predict(&obs32, &act32, ROWS)
        .into_iter()
        .map(f64::from)
        .collect();
    assert!(
        model.learned(),
        "the tiny run's reward model learned from two classes"
    );

    let input = dir.join("input.json");
    std::fs::write(
        &input,
        serde_json::json!({"obs": obs, "dim": d, "actions": actions}).to_string(),
    )
    .unwrap();
    let script = r#"
import json, sys
import numpy as np
sys.path.insert(0, sys.argv[1])
import mlrl_load
run, data = sys.argv[2], json.load(open(sys.argv[3]))
obs = np.array(data["obs"]).reshape(-1, data["dim"])
policy = mlrl_load.load_policy(run)
best = mlrl_load.load_policy(run + "/policy_best.json")
reward = mlrl_load.load_reward_model(run)
actions = np.array(data["actions"]).reshape(obs.shape[0], -1)
print(json.dumps({
    "actions": policy.act(obs).tolist(),
    "values": policy.value(obs).tolist(),
    "best_actions": best.act(obs).tolist(),
    "rewards": reward(obs, actions).tolist(),
    "learned": reward.learned,
}))
"#;
    let out = Command::new(python())
        .args(["-W", "ignore", "-c", script])
        .arg(repo().join("python"))
        .arg(&run)
        .arg(&input)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // f32 forward passes on both sides (the actors' tanh within 4.4e-7).
    for (name, rust) in [
        ("actions", &actions),
        ("values", &values),
        ("best_actions", &best_actions),
        ("rewards", &rewards),
    ] {
        let py = floats(&got[name]);
        let diff = max_diff(rust, &py);
        assert!(
            diff < 1e-4,
            "{name}: Python differs by {diff}: {rust:?} against {py:?}"
        );
    }
    assert!(
        max_diff(&actions, &best_actions) > 0.0 || best.0 == rows.last().unwrap().0,
        "the best and the last policy differ unless the last evaluation was the best"
    );
    assert_eq!(got["learned"], true);

    // And a person can watch it: a video of the best policy's first 25 steps.
    let video = dir.join("best.webm");
    let out = mlrl(&[
        "rollout",
        "--policy",
        run.join(BEST_POLICY_FILE).to_str().unwrap(),
        "--max-steps",
        "25",
        "--video",
        video.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(common::probe_video(&video).0, 25);

    // `mlrl report --videos`: the cell's best run (here its only one) as a
    // video, listed in report.md.
    let report = dir.join("report");
    let out = mlrl(&[
        "report",
        run.to_str().unwrap(),
        "--out",
        report.to_str().unwrap(),
        "--videos",
        "--video-steps",
        "20",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cell = format!("cartpole-balance_n{}_rbrl", config.rating.classes);
    assert_eq!(
        common::probe_video(&report.join(format!("videos/{cell}.mp4"))).0,
        20
    );
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(
        md.contains("## Videos") && md.contains(&format!("[videos/{cell}.mp4](videos/{cell}.mp4)")),
        "{md}"
    );
}
