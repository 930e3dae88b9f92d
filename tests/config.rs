//! `mlrl config`: every file in configs/ loads and validates, the printed TOML
//! loads back the same, and bad configs or overrides exit 2 naming the field.

mod common;
use common::*;
use mlrl_shared::config::{Config, TASKS};
use std::path::PathBuf;

fn configs() -> PathBuf {
    repo().join("configs")
}

fn config_path(file: &str) -> String {
    configs().join(file).display().to_string()
}

/// Runs `mlrl config --config FILE ARGS...`, expects success, returns stdout.
fn resolve(file: &str, args: &[&str]) -> String {
    let path = config_path(file);
    let out = mlrl(&[&["config", "--config", &path][..], args].concat());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{file} {args:?}: {stderr}");
    String::from_utf8(out.stdout).unwrap()
}

/// Runs mlrl, expects exit 2, nothing on stdout and a stderr holding every needle.
fn expect_input_error(args: &[&str], needles: &[&str]) {
    let out = mlrl(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: stderr: {stderr}");
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    assert!(
        out.stdout.is_empty(),
        "{args:?}: nothing on stdout on error"
    );
    for n in needles {
        assert!(
            stderr.contains(n),
            "{args:?}: stderr should mention {n:?}: {stderr}"
        );
    }
}

#[test]
fn every_task_file_loads_validates_and_round_trips() {
    let dir = scratch("config-round-trip");
    let mut files: Vec<String> = std::fs::read_dir(configs())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|f| f.ends_with(".toml") && f != "base.toml")
        .collect();
    files.sort();
    let mut expected: Vec<String> = TASKS.iter().map(|t| format!("{t}.toml")).collect();
    expected.sort();
    assert_eq!(
        files, expected,
        "configs/ holds base.toml and one file per task"
    );

    for file in &files {
        let task = file.trim_end_matches(".toml");
        let text = resolve(file, &[]);
        assert!(
            text.contains(&format!("task = \"{task}\"")),
            "{file}: {text}"
        );
        // What `mlrl config` prints loads back to the same config and text.
        let resolved = dir.join(file);
        std::fs::write(&resolved, &text).unwrap();
        let again = Config::load(&resolved, &[]).unwrap();
        assert_eq!(again, Config::load(configs().join(file), &[]).unwrap());
        assert_eq!(again.to_toml_string(), text);
    }
}

#[test]
fn base_holds_the_defaults_and_needs_a_task() {
    expect_input_error(
        &["config", "--config", &config_path("base.toml")],
        &["base.toml", "run.task is not set", "walker-walk"],
    );
    resolve("base.toml", &["--set", "run.task=walker-walk"]);
    let base = Config::load(
        configs().join("base.toml"),
        &["run.task=walker-walk".into()],
    )
    .unwrap();
    let mut defaults = Config::default();
    defaults.run.task = "walker-walk".into();
    defaults.run.name = Some("walker-walk-rbrl-kl-seed0".into());
    assert_eq!(
        base, defaults,
        "configs/base.toml writes out the code's defaults"
    );
}

#[test]
fn task_files_carry_the_prior_implementations_values() {
    let load = |task: &str| Config::load(configs().join(format!("{task}.toml")), &[]).unwrap();
    let envs = |c: &Config| c.actors.processes * c.actors.envs_per_process;
    let walker = load("walker-walk");
    assert_eq!(
        (envs(&walker), walker.ppo.minibatch, walker.ppo.gae_lambda),
        (32, 64, 0.92)
    );
    let quadruped = load("quadruped-walk");
    assert_eq!(
        (
            envs(&quadruped),
            quadruped.ppo.minibatch,
            quadruped.ppo.gae_lambda
        ),
        (16, 128, 0.9)
    );
    assert_eq!(
        (quadruped.rating.budget, quadruped.rating.round_size),
        (2000, 200)
    );
    assert_eq!(
        (walker.rating.budget, walker.rating.round_size),
        (1000, 100)
    );
    for task in [
        "cartpole-balance",
        "ball_in_cup-catch",
        "finger-spin",
        "cheetah-run",
    ] {
        let c = load(task);
        let mut defaults = Config::default();
        defaults.run.task = task.into();
        defaults.run.name = Some(format!("{task}-rbrl-kl-seed0"));
        assert_eq!(c, defaults, "{task} uses the base values");
    }
}

#[test]
fn overrides_reach_the_printed_config() {
    let text = resolve(
        "walker-walk.toml",
        &[
            "--set",
            "ppo.clip_range=0.2",
            "--set",
            "ppo.policy_hidden=[64, 64]",
            "--set",
            "run.seed=3",
        ],
    );
    for needle in [
        "clip_range = 0.2",
        "policy_hidden = [64, 64]",
        "name = \"walker-walk-rbrl-kl-seed3\"",
    ] {
        assert!(text.contains(needle), "{needle:?} in {text}");
    }
}

#[test]
fn bad_configs_and_overrides_exit_2_naming_the_field() {
    let walker = config_path("walker-walk.toml");
    let dir = scratch("config-bad");
    let unknown = dir.join("unknown.toml");
    std::fs::write(&unknown, "base = \"../../../configs/base.toml\"\n[run]\ntask = \"walker-walk\"\n[ppo]\nclip_rang = 0.2\n").unwrap();
    let unknown = unknown.display().to_string();
    expect_input_error(
        &["config", "--config", &unknown],
        &[
            "unknown.toml",
            "unknown field `clip_rang`",
            "ppo.clip_rang: ",
            "at line 5, column 1",
        ],
    );
    expect_input_error(
        &["config", "--config", &walker, "--set", "ppo.clip_range=1.5"],
        &["ppo.clip_range = 1.5: expected a number in (0, 1)"],
    );
    expect_input_error(
        &["config", "--config", &walker, "--set", "ppo.minibatch=0"],
        &["ppo.minibatch = 0"],
    );
    expect_input_error(
        &["config", "--config", &walker, "--set", "ppo.clip_rang=0.2"],
        &["ppo.clip_rang=0.2", "unknown field `clip_rang`"],
    );
    expect_input_error(
        &["config", "--config", &walker, "--set", "ppo.clip_range"],
        &["\"ppo.clip_range\"", "expected KEY=VALUE"],
    );
    expect_input_error(
        &["config", "--config", &walker, "--set", "=3"],
        &["\"=3\"", "empty"],
    );
    expect_input_error(
        &[
            "config",
            "--config",
            &walker,
            "--set",
            "run.task=walker-run",
        ],
        &["run.task = \"walker-run\"", "quadruped-walk"],
    );
    let missing = dir.join("missing.toml").display().to_string();
    expect_input_error(
        &["config", "--config", &missing],
        &["cannot read config", "missing.toml"],
    );
}
