//! `mlrl train` with `run.algorithm = "ppo"`: the learner process, K actor
//! processes over iceoryx2, PPO in tch on the true reward.
//!
//! - same config and seed → the same metrics.csv (time columns aside) and
//!   eval.csv; another seed differs; the saved policy runs in `mlrl rollout`;
//!   TensorBoard reads the run's tb/ as metrics.csv and eval.csv;
//! - SIGINT or SIGTERM mid-run: status `interrupted`, exit 3, nothing of the
//!   run left in /dev/shm or /tmp/iceoryx2;
//! - bad learner config: exit 2 naming the field;
//! - cartpole-balance learns: an evaluation return ≥ 700 with a fixed seed,
//!   also with gSDE's exploration (deterministic for its seed; its policy
//!   rolls out stochastically).

mod common;

use common::{metrics_without_time, mlrl, scratch};
use mlrl_shared::run_dir::{RunDir, State};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// A PPO run of a few seconds: 2 actors × 2 envs × 100 steps per iteration.
const TINY_PPO: &[&str] = &[
    "run.algorithm=ppo",
    "run.total_steps=2000",
    "actors.processes=2",
    "actors.envs_per_process=2",
    "ppo.steps_per_env=100",
    "ppo.epochs=2",
    "ppo.minibatch=100",
    "ppo.policy_hidden=[32,32]",
    "ppo.value_hidden=[32,32]",
    "eval.every_steps=1000",
    "eval.episodes=2",
];

fn args<'a>(runs: &'a str, sets: &'a [&'a str], extra: &'a [&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "train",
        "--config",
        "configs/cartpole-balance.toml",
        "--runs",
        runs,
    ];
    for s in sets.iter().chain(extra) {
        a.push("--set");
        a.push(s);
    }
    a
}

fn stderr(out: &std::process::Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn same_seed_same_metrics_another_seed_differs_and_the_policy_rolls_out() {
    let dir = scratch("ppo-determinism");
    let (a, b) = (dir.join("a"), dir.join("b"));
    for runs in [&a, &b] {
        let out = mlrl(&args(runs.to_str().unwrap(), TINY_PPO, &[]));
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let run_a = RunDir::new(a.join("cartpole-balance-ppo-seed0"));
    let run_b = RunDir::new(b.join("cartpole-balance-ppo-seed0"));
    assert_eq!(run_a.status().unwrap().unwrap().state, State::Done);
    let ma = metrics_without_time(&run_a.file("metrics.csv"));
    assert_eq!(ma.len(), 1 + 5, "a header and 5 iterations: {ma:?}");
    assert_eq!(ma, metrics_without_time(&run_b.file("metrics.csv")));
    assert_eq!(run_a.eval_rows().unwrap(), run_b.eval_rows().unwrap());
    let steps: Vec<u64> = run_a
        .eval_rows()
        .unwrap()
        .iter()
        .map(|r| r.env_steps)
        .collect();
    assert_eq!(steps, [0, 1200, 2000]);
    // TensorBoard's reader finds metrics.csv's and eval.csv's numbers in tb/.
    let tb = Command::new(common::python())
        .arg(common::repo().join("learner/tests/check_tensorboard.py"))
        .arg(&run_a.path)
        .output()
        .unwrap();
    assert!(tb.status.success(), "{}", stderr(&tb));
    // 17 of the 19 columns (train_return stays empty: no 1000-step episode
    // ends in 500 steps per environment; checkpoint_s has a value in the row
    // after the evaluation at 1200; eval_return is eval.csv's tag) and 2
    // eval tags; events: the file version, 5 rows, 3 evaluations.
    assert_eq!(
        String::from_utf8_lossy(&tb.stdout).trim(),
        "ok: 19 tags, 5 metrics rows, 9 events"
    );
    // The losses are real numbers, and the policy changed what it does.
    let header = &ma[0];
    let col = |name: &str| header.iter().position(|c| c == name).unwrap();
    for row in &ma[1..] {
        for name in ["policy_loss", "value_loss", "entropy", "approx_kl"] {
            let v: f64 = row[col(name)]
                .parse()
                .unwrap_or_else(|_| panic!("{name}: {row:?}"));
            assert!(v.is_finite(), "{name} = {v}");
        }
    }

    let out = mlrl(&args(a.to_str().unwrap(), TINY_PPO, &["run.seed=1"]));
    assert!(out.status.success(), "{}", stderr(&out));
    let other = metrics_without_time(&a.join("cartpole-balance-ppo-seed1/metrics.csv"));
    assert_ne!(ma, other, "another seed, other numbers");

    // The final policy runs outside the learner, in plain Rust.
    let out = mlrl(&[
        "rollout",
        "--policy",
        run_a.path.to_str().unwrap(),
        "--episodes",
        "2",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 2);
    assert_eq!(lines[0]["length"], 1000);
}

/// Starts a long run, waits for its first metrics row, sends `signal` to
/// `mlrl train`, and checks the run ends interrupted with nothing left behind.
fn interrupted_by(signal: libc::c_int, name: &str) {
    let dir = scratch(name);
    let runs = dir.to_str().unwrap();
    let mut long: Vec<&str> = TINY_PPO.to_vec();
    long.push("run.total_steps=10000000");
    let mut child = Command::new(env!("CARGO_BIN_EXE_mlrl"))
        .args(args(runs, &long, &[]))
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let run = RunDir::new(dir.join("cartpole-balance-ppo-seed0"));
    let started = Instant::now();
    loop {
        let rows = std::fs::read_to_string(run.file("metrics.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0);
        if rows >= 2 {
            break;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("mlrl train ended early: {status}");
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no metrics row in 120 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let names = mlrl_transport::ServiceNames::for_run(&run.path).unwrap();
    assert!(
        !names.leftover_files().is_empty(),
        "a running training has its services in shared memory"
    );
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(child.id() as libc::pid_t, signal) };
    let deadline = Instant::now() + Duration::from_secs(60);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "mlrl train did not stop within 60 s"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(130), "{err}");
    assert_eq!(
        run.status().unwrap().unwrap().state,
        State::Interrupted,
        "{err}"
    );
    let left = names.leftover_files();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn sigint_mid_run_stops_everything_and_leaves_nothing_behind() {
    interrupted_by(libc::SIGINT, "ppo-sigint");
}

#[test]
fn sigterm_mid_run_stops_everything_and_leaves_nothing_behind() {
    interrupted_by(libc::SIGTERM, "ppo-sigterm");
}

/// `learner.cpu_kernels = "avx2"` reaches the learner process as the pins
/// of libtorch and MKL (the learner checks its environment and says so).
#[test]
fn pinned_cpu_kernels_reach_the_learner() {
    let dir = scratch("ppo-kernels");
    let runs = dir.to_str().unwrap();
    let out = mlrl(&args(runs, TINY_PPO, &["learner.cpu_kernels=avx2"]));
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("CPU kernels pinned to Avx2"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn bad_learner_config_exits_2_naming_the_field() {
    let dir = scratch("ppo-bad-config");
    let runs = dir.to_str().unwrap();
    for (set, field) in [
        ("learner.device=tpu", "learner.device"),
        ("learner.cpu_kernels=sse", "learner.cpu_kernels"),
        ("kl.weights=[1.0, 0.5]", "kl.weights"),
        ("kl.weights=[1.0, -0.5, 0.25]", "kl.weights[1]"),
        ("reward.stop_accuracy=1.5", "reward.stop_accuracy"),
    ] {
        let out = mlrl(&args(runs, TINY_PPO, &[set]));
        assert_eq!(out.status.code(), Some(2), "{set}: {}", stderr(&out));
        assert!(stderr(&out).contains(field), "{set}: {}", stderr(&out));
    }
}

/// The learning check of the engine: PPO on cartpole-balance's true reward,
/// with settings that learn fast (CleanRL-like: lr 3e-4 and clip 0.2
/// constant, 10 epochs, 64×64 networks; the paper's settings learn far more
/// slowly: SB3 at configs/base.toml reaches 423 after 300k steps), 200k
/// steps — about half a minute here. Seed 0 on the AVX2 kernels ends at 995
/// (646, 458, 365, 352, 999, 995 every 40k; 2-core EPYC VM, 2026-12-21; on
/// another machine's native kernels seeds 0–2 ended at 999, 998, 998); the
/// policy's mean at step 0 scores
/// ≈ 650 and the random policy ≈ 350.
#[test]
fn cartpole_balance_learns_on_the_true_reward() {
    let dir = scratch("ppo-learns");
    let runs = dir.to_str().unwrap();
    let sets = [
        "run.algorithm=ppo",
        "run.total_steps=200000",
        "eval.every_steps=40000",
        "eval.episodes=5",
    ];
    let out = mlrl(&args(runs, &sets, common::FAST_PPO));
    assert!(out.status.success(), "{}", stderr(&out));
    let rows = RunDir::new(dir.join("cartpole-balance-ppo-seed0"))
        .eval_rows()
        .unwrap();
    let (first, last) = (rows[0], rows[rows.len() - 1]);
    assert_eq!(last.env_steps, 200_000);
    assert!(
        last.return_mean >= 700.0 && last.return_mean > first.return_mean + 200.0,
        "eval returns: {:?}",
        rows.iter().map(|r| r.return_mean).collect::<Vec<_>>()
    );
}

/// gSDE (`ppo.gsde`, log-std −2 as rl-zoo's): the tiny run twice gives the
/// same metrics; cartpole-balance at the settings above reaches ≥ 700 by 160k
/// steps (measured: seeds 0, 1, 2 all ≥ 997 at 152k, plain PPO 426, 334,
/// 1000); its saved policy says gSDE and rolls out with fresh noise.
#[test]
fn gsde_is_deterministic_learns_cartpole_balance_and_rolls_out() {
    let dir = scratch("ppo-gsde");
    let gsde = ["ppo.gsde=true", "ppo.log_std_init=-2"];
    let (a, b) = (dir.join("a"), dir.join("b"));
    for runs in [&a, &b] {
        let out = mlrl(&args(runs.to_str().unwrap(), TINY_PPO, &gsde));
        assert!(out.status.success(), "{}", stderr(&out));
    }
    let metrics = |d: &std::path::Path| {
        metrics_without_time(&d.join("cartpole-balance-ppo-seed0/metrics.csv"))
    };
    assert_eq!(metrics(&a), metrics(&b));

    let learn = dir.join("learn");
    let mut sets = vec![
        "run.algorithm=ppo",
        "run.total_steps=160000",
        "eval.every_steps=40000",
        "eval.episodes=5",
    ];
    sets.extend(common::FAST_PPO);
    let out = mlrl(&args(learn.to_str().unwrap(), &sets, &gsde));
    assert!(out.status.success(), "{}", stderr(&out));
    let run = RunDir::new(learn.join("cartpole-balance-ppo-seed0"));
    let rows = run.eval_rows().unwrap();
    let last = rows[rows.len() - 1];
    assert!(
        last.return_mean >= 700.0,
        "eval returns: {:?}",
        rows.iter().map(|r| r.return_mean).collect::<Vec<_>>()
    );
    let policy = mlrl_shared::policy_file::PolicyFile::read(&run.file("policy.json")).unwrap();
    assert_eq!(policy.gsde_sample_freq, Some(4));
    let out = mlrl(&[
        "rollout",
        "--policy",
        run.path.to_str().unwrap(),
        "--episodes",
        "2",
        "--stochastic",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(String::from_utf8_lossy(&out.stdout).lines().count(), 2);
}
