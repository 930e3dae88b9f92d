//! `mlrl train`: a run directory from a config; same config and seed give
//! the same evaluations; a done run is not trained again; a directory
//! holding another run's config is refused. (The learner's algorithms:
//! `train_ppo.rs`.)

mod common;

use common::{mlrl, scratch, TINY_RUN};
use mlrl_shared::run_dir::{RunDir, State};

/// `--set` arguments from the tiny-run overrides, plus `extra`.
fn sets(extra: &[&str]) -> Vec<String> {
    TINY_RUN
        .lines()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.replace('"', "").replace(" = ", "="))
        .chain(extra.iter().map(|s| s.to_string()))
        .flat_map(|kv| ["--set".to_string(), kv])
        .collect()
}

fn train(runs: &str, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "train",
        "--config",
        "configs/cartpole-balance.toml",
        "--runs",
        runs,
    ];
    let sets = sets(extra);
    args.extend(sets.iter().map(String::as_str));
    mlrl(&args)
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn same_seed_same_evaluations_and_done_runs_stay_done() {
    let dir = scratch("train-determinism");
    let (a, b) = (dir.join("a"), dir.join("b"));
    for runs in [&a, &b] {
        let out = train(runs.to_str().unwrap(), &[]);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let run_a = RunDir::new(a.join("cartpole-balance-random-seed0"));
    let run_b = RunDir::new(b.join("cartpole-balance-random-seed0"));
    let rows = run_a.eval_rows().unwrap();
    assert_eq!(
        rows.iter().map(|r| r.env_steps).collect::<Vec<_>>(),
        [0, 1000, 2000]
    );
    assert_eq!(rows, run_b.eval_rows().unwrap());
    assert_eq!(run_a.status().unwrap().unwrap().state, State::Done);

    // Another seed, other episodes.
    let out = train(a.to_str().unwrap(), &["run.seed=1"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let other = RunDir::new(a.join("cartpole-balance-random-seed1"))
        .eval_rows()
        .unwrap();
    assert_ne!(rows, other);

    // Done: not trained again (status untouched) unless --force.
    let before = std::fs::read(run_a.file("status.json")).unwrap();
    let out = train(a.to_str().unwrap(), &[]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("already done"));
    assert_eq!(std::fs::read(run_a.file("status.json")).unwrap(), before);
    let out = mlrl(&[
        "train",
        "--run-dir",
        run_a.path.to_str().unwrap(),
        "--force",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let status = run_a.status().unwrap().unwrap();
    assert_eq!((status.state, status.attempt), (State::Done, 2));
    assert_eq!(run_a.eval_rows().unwrap(), rows);
}

#[test]
fn another_runs_directory_is_refused_and_nothing_changes() {
    let dir = scratch("train-refuse");
    let runs = dir.to_str().unwrap();
    assert!(train(runs, &[]).status.success());
    let run = RunDir::new(dir.join("cartpole-balance-random-seed0"));
    let (config, eval) = (
        std::fs::read(run.file("config.toml")).unwrap(),
        std::fs::read(run.file("eval.csv")).unwrap(),
    );
    let out = train(runs, &["eval.episodes=2"]);
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    // The message says what differs.
    assert!(
        stderr(&out).contains("holds another run's config: it differs in eval.episodes:"),
        "{}",
        stderr(&out)
    );
    assert_eq!(std::fs::read(run.file("config.toml")).unwrap(), config);
    assert_eq!(std::fs::read(run.file("eval.csv")).unwrap(), eval);
}

#[test]
fn task_algo_and_seed_are_shortcuts_for_their_sets() {
    let dir = scratch("train-shortcuts");
    let runs = dir.to_str().unwrap();
    let out = mlrl(&[
        "train",
        "--task",
        "cartpole-balance",
        "--algo",
        "random",
        "--seed",
        "4",
        "--runs",
        runs,
        "--set",
        "run.total_steps=2000",
        "--set",
        "eval.every_steps=1000",
        "--set",
        "eval.episodes=1",
        "--set",
        "actors.processes=1",
        "--set",
        "actors.envs_per_process=1",
        "--set",
        "ppo.steps_per_env=1000",
        "--set",
        "ppo.minibatch=64",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let config =
        std::fs::read_to_string(dir.join("cartpole-balance-random-seed4/config.toml")).unwrap();
    assert!(config.contains("algorithm = \"random\""), "{config}");
    assert!(config.contains("seed = 4"), "{config}");
    // An unknown task names the config it looked for.
    let out = mlrl(&["train", "--task", "no-such-task", "--runs", runs]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        stderr(&out).contains("configs/no-such-task.toml"),
        "{}",
        stderr(&out)
    );
    // --algo without a config is refused.
    let out = mlrl(&["train", "--algo", "ppo", "--runs", runs]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("need a config"), "{}", stderr(&out));
}

/// `mlrl train` with the global flags (or `RUST_LOG`) in front.
fn train_with(flags: &[&str], log: Option<&str>, runs: &str) -> std::process::Output {
    let mut args: Vec<String> = flags.iter().map(|s| s.to_string()).collect();
    args.extend(
        [
            "train",
            "--config",
            "configs/cartpole-balance.toml",
            "--runs",
            runs,
        ]
        .map(String::from),
    );
    // PPO, so that the learner (a process of its own) logs too.
    args.extend(sets(&[
        "run.algorithm=ppo",
        "ppo.epochs=1",
        "ppo.policy_hidden=[16,16]",
        "ppo.value_hidden=[16,16]",
    ]));
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_mlrl"));
    cmd.args(&args).env_remove("RUST_LOG");
    if let Some(filter) = log {
        cmd.env("RUST_LOG", filter);
    }
    cmd.output().expect("start mlrl")
}

#[test]
fn logs_have_levels_that_flags_and_rust_log_choose() {
    let dir = scratch("train-logging");
    // The default (info): the learner's progress reaches stderr with its level.
    let out = train_with(&[], None, dir.join("info").to_str().unwrap());
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("INFO mlrl train: cartpole-balance-ppo-seed0"),
        "{err}"
    );
    assert!(
        err.contains("INFO mlrl-learner: 0 steps: eval return"),
        "{err}"
    );
    // -q: warnings and errors only, from mlrl and from the learner and
    // actors it starts.
    let out = train_with(&["-q"], None, dir.join("quiet").to_str().unwrap());
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(!stderr(&out).contains("INFO"), "{}", stderr(&out));
    // RUST_LOG=warn alike; a RUST_LOG that does not parse is bad input.
    let out = train_with(&[], Some("warn"), dir.join("warn").to_str().unwrap());
    assert!(
        out.status.success() && !stderr(&out).contains("INFO"),
        "{}",
        stderr(&out)
    );
    let out = train_with(
        &[],
        Some("mlrl=notalevel"),
        dir.join("bad").to_str().unwrap(),
    );
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("RUST_LOG=\"mlrl=notalevel\""),
        "{}",
        stderr(&out)
    );
    assert!(!dir.join("bad").exists(), "nothing was trained");
}
