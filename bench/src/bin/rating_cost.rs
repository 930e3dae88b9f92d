//! What the ratings cost: `mlrl train` end to end with PPO on the true reward,
//! RbRL (reward model, rating rounds with the simulated rater, queries) and
//! RbRL-KL (and the push-away term) at the same settings, one run at a time,
//! on the same machine in the same invocation.
//!
//!     cargo build --release -p mlrl -p mlrl-raters -p mlrl-learner -p mlrl-actors --bins
//!     cargo run --release -p mlrl-bench --bin rating_cost [-- --tasks walker-walk \
//!         --sweep configs/quick/sweep.toml --classes 4 --steps 500000 --update faer]
//!
//! The settings are the `[set]` table of the sweep file (by default the quick
//! protocol's: every rating round falls inside the run; `configs/paper/sweep.toml`
//! has none: the task files' paper settings), with `run.total_steps`
//! replaced by --steps. The figure is steps per second over the whole run,
//! evaluation time excluded: rating rounds (reward-model fits, waiting for
//! the rater, query selection) and the per-step reward inference count.
//! Prints a table, then one JSON line with the figures.

use mlrl_bench::{arg, list_arg, mlrl_train};
use std::path::{Path, PathBuf};

fn main() {
    let tasks = list_arg("--tasks", "walker-walk");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let sweep = arg("--sweep").map_or(root.join("configs/quick/sweep.toml"), PathBuf::from);
    let classes = arg("--classes").unwrap_or_else(|| "4".into());
    let steps = arg("--steps").unwrap_or_else(|| "500000".into());
    let mlrl = root.join("target/release/mlrl");
    assert!(
        mlrl.is_file(),
        "build first: cargo build --release -p mlrl -p mlrl-raters -p mlrl-learner -p mlrl-actors --bins"
    );
    let mut sets = sweep_sets(&sweep);
    sets.retain(|s| !s.starts_with("run.total_steps="));
    sets.push(format!("run.total_steps={steps}"));
    sets.push(format!("rating.classes={classes}"));
    // `learner.update` (faer, the CPU default, or libtorch's autograd).
    if let Some(update) = arg("--update") {
        sets.push(format!("learner.update={update}"));
    }
    println!(
        "{:<14} {:<8} {:>10} {:>8} {:>9} {:>9} {:>8}",
        "task", "algo", "steps/s", "of ppo", "fit s", "wait s", "wall s"
    );
    let mut figures = serde_json::Map::new();
    for task in &tasks {
        let mut ppo_sps = f64::NAN;
        for algorithm in ["ppo", "rbrl", "rbrl-kl"] {
            let runs = root.join("target/bench-rating-cost");
            let name = format!("{task}-{algorithm}");
            // A run directory of other settings is refused, --force or not.
            let _ = std::fs::remove_dir_all(runs.join(&name));
            let run_sets: Vec<String> = sets
                .iter()
                .cloned()
                .chain([
                    format!("run.algorithm={algorithm}"),
                    format!("run.name={name}"),
                ])
                .collect();
            let status = mlrl_train(&root, task, &runs, &run_sets)
                .status()
                .expect("start mlrl train");
            assert!(status.success(), "mlrl train {name} failed: {status}");
            let run = runs.join(&name);
            let (sps, wall) = whole_run_sps(&run.join("metrics.csv"));
            let (fit, wait) = round_seconds(&run.join("rating_metrics.csv"));
            if algorithm == "ppo" {
                ppo_sps = sps;
            }
            println!(
                "{:<14} {:<8} {:>10.0} {:>7.1}% {:>9.1} {:>9.1} {:>8.1}",
                task,
                algorithm,
                sps,
                100.0 * sps / ppo_sps,
                fit,
                wait,
                wall
            );
            figures.insert(
                name,
                serde_json::json!({
                    "steps_per_s": sps,
                    "fraction_of_ppo": sps / ppo_sps,
                    "fit_s": fit,
                    "wait_s": wait,
                    "wall_s": wall,
                }),
            );
        }
    }
    println!(
        "{}",
        serde_json::json!({"bench": "rating_cost", "steps": steps, "classes": classes, "figures": figures})
    );
}

/// The sweep file's `[set]` as `key=value` overrides.
fn sweep_sets(path: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let doc: toml::Table =
        toml::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    // No [set] (configs/paper/): the task files' own settings.
    match doc.get("set").and_then(|s| s.as_table()) {
        Some(set) => set.iter().map(|(k, v)| format!("{k}={v}")).collect(),
        None => Vec::new(),
    }
}

/// Steps/s over the whole run (evaluation time excluded) and its wall time.
fn whole_run_sps(metrics: &Path) -> (f64, f64) {
    let rows = read_csv(metrics);
    let last = rows.last().expect("metrics.csv has rows");
    let eval: f64 = rows.iter().map(|r| r.get("eval_s")).sum();
    let wall = last.get("wall_s");
    (last.get("env_steps") / (wall - eval), wall)
}

/// The rating rounds' reward-model fit and rater-wait seconds, summed (0 for PPO).
fn round_seconds(path: &Path) -> (f64, f64) {
    if !path.is_file() {
        return (0.0, 0.0);
    }
    let rows = read_csv(path);
    // `+ 0.0`: an empty f64 sum is −0.0.
    (
        rows.iter().map(|r| r.get("fit_s")).sum::<f64>() + 0.0,
        rows.iter().map(|r| r.get("wait_s")).sum::<f64>() + 0.0,
    )
}

struct Row(Vec<(String, f64)>);

impl Row {
    fn get(&self, column: &str) -> f64 {
        self.0
            .iter()
            .find(|(c, _)| c == column)
            .map_or_else(|| panic!("no column {column}"), |(_, v)| *v)
    }
}

fn read_csv(path: &Path) -> Vec<Row> {
    let mut reader =
        csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    reader
        .records()
        .map(|r| {
            let r = r.unwrap();
            Row(header
                .iter()
                .cloned()
                .zip(r.iter().map(|c| c.parse().unwrap_or(0.0)))
                .collect())
        })
        .collect()
}
