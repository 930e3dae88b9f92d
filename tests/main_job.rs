//! The main job's command (`scripts/main-job.sh`, what `./dev run` runs after
//! its set-up and release build) on budget-sized copies of
//! `configs/demo/sweep.toml` and its floor `configs/demo/floor.toml`: the
//! same algorithms, two seeds (a mean ± SE needs two), steps and rating
//! rounds cut down. It must train RbRL-KL with the simulated rater as its own
//! process, write one report over both sweeps with the paper's cell and the
//! floor beside each algorithm, export the ratings, and print its one line.

mod common;

use common::{repo, scratch};
use std::process::Command;

/// `configs/demo/<file>` with `(from, to)` replaced, each exactly once.
fn budget_sized(file: &str, edits: &[(&str, &str)]) -> String {
    let mut text = std::fs::read_to_string(repo().join("configs/demo").join(file)).unwrap();
    for (from, to) in edits {
        assert_eq!(text.matches(from).count(), 1, "{from:?} in the demo sweep");
        text = text.replace(from, to);
    }
    text.replace(
        "base = \"../",
        &format!("base = \"{}/configs/", repo().display()),
    )
}

#[test]
fn the_main_job_trains_rates_and_reports() {
    let dir = scratch("main-job");
    let edits = [
        (
            "\"run.total_steps\" = 500_000",
            "\"run.total_steps\" = 8_000",
        ),
        (
            "\"eval.every_steps\" = 50_000",
            "\"eval.every_steps\" = 4_000",
        ),
        ("\"eval.episodes\" = 5", "\"eval.episodes\" = 2"),
        (
            "\"actors.envs_per_process\" = 8",
            "\"actors.envs_per_process\" = 2",
        ),
        ("\"ppo.epochs\" = 10", "\"ppo.epochs\" = 2"),
        (
            "\"rating.pretrain_steps\" = 10_000",
            "\"rating.pretrain_steps\" = 2_000",
        ),
        (
            "\"rating.round_every_steps\" = 10_000",
            "\"rating.round_every_steps\" = 2_000",
        ),
        ("\"rating.round_size\" = 200", "\"rating.round_size\" = 10"),
        ("\"rating.budget\" = 400", "\"rating.budget\" = 30"),
        (
            "\"run.seed\" = { from = 0, to = 2 }",
            "\"run.seed\" = { from = 0, to = 1 }",
        ),
    ];
    let sweeps: Vec<_> = ["sweep.toml", "floor.toml"]
        .iter()
        .map(|file| {
            let path = dir.join(file);
            std::fs::write(&path, budget_sized(file, &edits)).unwrap();
            path
        })
        .collect();
    let out_dir = dir.join("demo");
    let bin = std::path::Path::new(env!("CARGO_BIN_EXE_mlrl"))
        .parent()
        .unwrap();
    let out = Command::new(repo().join("scripts/main-job.sh"))
        .arg(bin)
        .arg(&out_dir)
        .args(&sweeps)
        .current_dir(repo())
        .output()
        .unwrap();
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    assert!(out.status.success(), "{stdout}\n{stderr}");
    // The one line: where the report is, each algorithm's final return and
    // the paper's cell where it has one.
    let line = stdout
        .lines()
        .find(|l| l.starts_with("mlrl: "))
        .unwrap_or_else(|| panic!("no summary line: {stdout}"));
    assert!(line.contains("report/report.md"), "{line}");
    for algorithm in ["rbrl-kl ", "ppo ", "random "] {
        assert!(line.contains(algorithm), "{algorithm}: {line}");
    }
    assert!(!line.contains("no finished run"), "{line}");
    assert!(line.contains("(paper "), "{line}");
    assert!(line.contains("(floor "), "{line}");
    // RbRL-KL trained on its 30 ratings from the simulated rater's process.
    let run = out_dir.join("demo/runs/cartpole-balance_rbrl-kl_s0");
    let ratings = std::fs::read_to_string(run.join("ratings.jsonl")).unwrap();
    assert_eq!(ratings.lines().count(), 30, "{ratings}");
    let csv = std::fs::read_to_string(run.join("ratings.csv")).unwrap();
    assert_eq!(csv.lines().count(), 31, "a header and 30 ratings: {csv}");
    // The simulated rater's own store (the learner has none).
    assert!(run.join("ratings.sqlite").exists());
    let report = std::fs::read_to_string(out_dir.join("report/report.md")).unwrap();
    assert!(report.contains("cartpole-balance"), "{report}");
    assert!(report.contains("RbRL-KL (floor)"), "{report}");
    let floor = out_dir.join("demo-floor/runs/cartpole-balance_rbrl-kl_s0");
    assert!(floor.join("ratings.jsonl").exists());
    assert!(out_dir.join("report/table2.csv").exists());
}
