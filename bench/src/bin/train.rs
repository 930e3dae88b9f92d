//! End to end: `mlrl train` (learner + actor processes over iceoryx2, PPO in
//! tch) against the SB3 peer (`bench/peer/`) at the prior's walker settings —
//! 32 environments, 500 steps per environment, minibatch 64, 10 epochs,
//! GAE λ 0.92, 3×256 networks — on the same machine in the same run; and the
//! peak resident memory of the whole training (every process of it, summed).
//!
//!     cargo build --release -p mlrl -p mlrl-learner -p mlrl-actors --bins
//!     cargo run --release -p mlrl-bench --bin train [-- --tasks walker-walk,cheetah-run --iterations 3 --threads 1,2 --peer-threads 1,2 --modes plain,gsde --updates faer,libtorch --layouts 2x16 --no-peer]
//!
//! `--modes`: plain PPO and/or gSDE (ours `ppo.gsde = true`,
//! `gsde_sample_freq = 4`; the peer SB3's `use_sde=True, sde_sample_freq=4`,
//! as the prior runs every task); `--updates`: ours on `learner.update =
//! "faer"` (the CPU default) and/or `"libtorch"`, each against the same
//! peer figure; `--layouts`: ours with K actor processes of E environments
//! each (`KxE`, default the prior's 2x16 = 32 envs; the peer always runs 32),
//! for the scaling figure (steps/s against K and E; bench/README.md).
//!
//! Our figure: steps per second over the iterations after the first (the
//! warm-up), from metrics.csv's wall clock, evaluation time excluded, at the
//! faster of the given `learner.threads` (`--threads`). The
//! peer's: its own `steps_per_s` (timed after its warm-up iteration), at the
//! faster of the given torch thread counts. Memory: the sum of VmRSS over
//! `mlrl train` and all its descendants, sampled every 20 ms, peak.
//! Prints a table, then one JSON line with the figures.

use mlrl_bench::{arg, list_arg, mlrl_train};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn main() {
    let tasks = list_arg("--tasks", "walker-walk,cheetah-run");
    let iterations: u64 = arg("--iterations").map_or(3, |s| s.parse().expect("--iterations N"));
    let peer_threads: Vec<u32> = arg("--peer-threads")
        .unwrap_or_else(|| "1,2".into())
        .split(',')
        .map(|s| s.parse().expect("--peer-threads 1,2"))
        .collect();
    let threads: Vec<u32> = arg("--threads")
        .unwrap_or_else(|| "1,2".into())
        .split(',')
        .map(|s| s.parse().expect("--threads 1,2"))
        .collect();
    let modes = list_arg("--modes", "plain,gsde");
    for m in &modes {
        assert!(
            m == "plain" || m == "gsde",
            "--modes: plain and/or gsde, not {m}"
        );
    }
    let updates = list_arg("--updates", "faer");
    for u in &updates {
        assert!(
            u == "faer" || u == "libtorch",
            "--updates: faer and/or libtorch, not {u}"
        );
    }
    let layouts: Vec<(usize, usize)> = list_arg("--layouts", "2x16")
        .iter()
        .map(|l| {
            let (k, e) = l.split_once('x').expect("--layouts KxE,...");
            (
                k.parse().expect("--layouts: K a number"),
                e.parse().expect("--layouts: E a number"),
            )
        })
        .collect();
    let no_peer = std::env::args().any(|a| a == "--no-peer");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mlrl = root.join("target/release/mlrl");
    assert!(
        mlrl.is_file(),
        "build first: cargo build --release -p mlrl -p mlrl-learner -p mlrl-actors --bins"
    );
    println!(
        "{:<14} {:>6} {:>9} {:>6} {:>10} {:>10} {:>8} {:>10} {:>12} {:>13}",
        "task",
        "mode",
        "update",
        "K×E",
        "mlrl sps",
        "peer sps",
        "ratio",
        "peak MB",
        "update s/it",
        "collect s/it"
    );
    let mut figures = serde_json::Map::new();
    for task in &tasks {
        for mode in &modes {
            let gsde = mode == "gsde";
            let peer = if no_peer {
                None
            } else {
                peer_threads
                    .iter()
                    .filter_map(|&t| peer_sps(&root, task, iterations, t, gsde))
                    .max_by(|a, b| a.0.total_cmp(&b.0))
            };
            for update in &updates {
                for &layout in &layouts {
                    // Ours at the faster of the learner thread counts, as the peer's.
                    let (run, ours_threads) = threads
                        .iter()
                        .map(|&t| {
                            let run = mlrl_sps(&root, task, iterations, t, gsde, update, layout);
                            (run, t)
                        })
                        .max_by(|a, b| a.0.sps.total_cmp(&b.0.sps))
                        .expect("at least one --threads");
                    let ratio = peer.map(|(p, _)| run.sps / p);
                    let (k, e) = layout;
                    println!(
                        "{:<14} {:>6} {:>9} {:>6} {:>10} {:>10} {:>8} {:>10.0} {:>12.2} {:>13.2}",
                        task,
                        mode,
                        update,
                        format!("{k}×{e}"),
                        format!("{:.0} ({ours_threads}t)", run.sps),
                        peer.map_or("-".into(), |(p, t)| format!("{p:.0} ({t}t)")),
                        ratio.map_or("-".into(), |r| format!("{r:.2}×")),
                        run.peak_kb as f64 / 1024.0,
                        run.update_s,
                        run.collect_s
                    );
                    // The key of the default layout alone is as before.
                    let key = match layouts.as_slice() {
                        [_] => format!("{task}/{mode}/{update}"),
                        _ => format!("{task}/{mode}/{update}/{k}x{e}"),
                    };
                    figures.insert(
                        key,
                        serde_json::json!({
                            "task": task,
                            "gsde": gsde,
                            "update": update,
                            "actor_processes": k,
                            "envs_per_process": e,
                            "mlrl_steps_per_s": run.sps,
                            "mlrl_threads": ours_threads,
                            "peer_steps_per_s": peer.map(|p| p.0),
                            "peer_threads": peer.map(|p| p.1),
                            "ratio": ratio,
                            "peak_rss_mb": run.peak_kb as f64 / 1024.0,
                            "update_s_per_iteration": run.update_s,
                            "collect_s_per_iteration": run.collect_s,
                            "iterations": iterations,
                        }),
                    );
                }
            }
        }
    }
    println!(
        "{}",
        serde_json::json!({"bench": "train", "figures": figures})
    );
}

/// One `mlrl train` of the bench: steps/s after the warm-up iteration
/// (evaluation excluded), update and collection seconds per iteration, and
/// the peak summed resident memory (kB) of its processes.
struct Run {
    sps: f64,
    update_s: f64,
    collect_s: f64,
    peak_kb: u64,
}

/// `mlrl train` at the prior's walker settings with `learner.threads =
/// threads`, gSDE (resampled every 4 steps, SB3's `sde_sample_freq=4`) or
/// not, the update on `update` (`learner.update`), `layout.0` actor
/// processes of `layout.1` environments each.
fn mlrl_sps(
    root: &Path,
    task: &str,
    iterations: u64,
    threads: u32,
    gsde: bool,
    update: &str,
    (processes, envs): (usize, usize),
) -> Run {
    let runs = root.join("target/bench-train");
    let _ = std::fs::remove_dir_all(&runs);
    let rollout = (processes * envs * 500) as u64;
    let total = (iterations + 1) * rollout;
    let sets = [
        "run.algorithm=ppo".to_string(),
        format!("run.total_steps={total}"),
        format!("actors.processes={processes}"),
        format!("actors.envs_per_process={envs}"),
        "ppo.steps_per_env=500".into(),
        "ppo.minibatch=64".into(),
        "ppo.epochs=10".into(),
        "ppo.gae_lambda=0.92".into(),
        format!("learner.threads={threads}"),
        format!("learner.update={update}"),
        format!("ppo.gsde={gsde}"),
        "ppo.gsde_sample_freq=4".into(),
        format!("eval.every_steps={}", total * 10),
        "eval.episodes=1".into(),
        format!("run.name=bench-{task}"),
    ];
    let mut child = mlrl_train(root, task, &runs, &sets)
        .spawn()
        .expect("start mlrl train");
    let mut peak_kb = 0u64;
    while child.try_wait().unwrap().is_none() {
        peak_kb = peak_kb.max(tree_rss_kb(child.id()));
        std::thread::sleep(Duration::from_millis(20));
    }
    let (sps, update_s, collect_s) =
        steady_sps(&runs.join(format!("bench-{task}")).join("metrics.csv"));
    Run {
        sps,
        update_s,
        collect_s,
        peak_kb,
    }
}

/// Steps/s over the rows after the first, evaluation time excluded, and the
/// mean update and collection times per iteration over the same rows.
fn steady_sps(metrics: &Path) -> (f64, f64, f64) {
    let text = std::fs::read_to_string(metrics).expect("metrics.csv of the bench run");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| header.iter().position(|c| *c == n).unwrap();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse().unwrap_or(0.0)).collect())
        .collect();
    assert!(
        rows.len() >= 2,
        "need two iterations or more: {}",
        metrics.display()
    );
    let (first, last) = (&rows[0], &rows[rows.len() - 1]);
    let eval: f64 = rows[1..].iter().map(|r| r[col("eval_s")]).sum();
    let steps = last[col("env_steps")] - first[col("env_steps")];
    let secs = last[col("wall_s")] - first[col("wall_s")] - eval;
    let mean = |c: &str| rows[1..].iter().map(|r| r[col(c)]).sum::<f64>() / (rows.len() - 1) as f64;
    (steps / secs, mean("update_s"), mean("collect_s"))
}

/// The peer's steps/s with `threads` torch threads, gSDE (`use_sde=True,
/// sde_sample_freq=4`) or not.
fn peer_sps(
    root: &Path,
    task: &str,
    iterations: u64,
    threads: u32,
    gsde: bool,
) -> Option<(f64, u32)> {
    let started = Instant::now();
    let out = Command::new(root.join("bench/peer/run.sh"))
        .args(["--task", task, "--envs", "32", "--epochs", "10"])
        .args(gsde.then_some("--use-sde"))
        .args([
            "--iterations",
            &iterations.to_string(),
            "--threads",
            &threads.to_string(),
        ])
        .output()
        .ok()?;
    if !out.status.success() {
        eprintln!("peer failed: {}", String::from_utf8_lossy(&out.stderr));
        return None;
    }
    let last = String::from_utf8_lossy(&out.stdout)
        .lines()
        .last()?
        .to_string();
    let v: serde_json::Value = serde_json::from_str(&last).ok()?;
    eprintln!(
        "peer {task} {threads}t gsde {gsde}: {:.0} s",
        started.elapsed().as_secs_f64()
    );
    Some((v["steps_per_s"].as_f64()?, threads))
}

/// The summed VmRSS (kB) of `pid` and all its descendants.
fn tree_rss_kb(pid: u32) -> u64 {
    let mut total = 0;
    let mut stack = vec![pid];
    while let Some(p) = stack.pop() {
        if let Ok(status) = std::fs::read_to_string(format!("/proc/{p}/status")) {
            total += status
                .lines()
                .find_map(|l| l.strip_prefix("VmRSS:"))
                .and_then(|v| v.split_whitespace().next())
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0);
        }
        if let Ok(children) = std::fs::read_to_string(format!("/proc/{p}/task/{p}/children")) {
            stack.extend(
                children
                    .split_whitespace()
                    .filter_map(|c| c.parse::<u32>().ok()),
            );
        }
    }
    total
}
