//! Long runs survive: checkpoints and exact resume (`learner/src/engine/checkpoint.rs`).
//!
//! - a PPO run and an RbRL-KL run whose learner is killed with SIGKILL at
//!   several points, resumed each time with `mlrl train --run-dir`, end with
//!   the metrics, evaluations, rating rounds and policy of a run never
//!   interrupted; every rating stored is applied once, none is asked twice;
//!   nothing is left in /dev/shm;
//! - SIGTERM mid-run leaves a checkpoint of that very iteration, and the
//!   resumed run is again the uninterrupted one;
//! - an actor killed with SIGKILL fails the run with an error naming it,
//!   nothing is left in /dev/shm, and the run resumes from its last
//!   checkpoint to the uninterrupted run's end;
//! - a run directory on a full or a read-only file system (a small tmpfs
//!   made by the test) fails the run with an error naming the cause, and its
//!   last checkpoint stays intact: with space (or write access) again, the
//!   run resumes and ends as if never stopped.

mod common;

use common::{metrics_without_time, mlrl, run_name, scratch};
use mlrl_shared::run_dir::{RunDir, State};
use mlrl_transport::ServiceNames;
use rand::{Rng, SeedableRng};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// PPO, 2 actors × 2 envs × 100 steps: 10 iterations, an evaluation (and so a
/// checkpoint) every second one.
const PPO: &[&str] = &[
    "run.algorithm=ppo",
    "run.total_steps=4000",
    "actors.processes=2",
    "actors.envs_per_process=2",
    "ppo.steps_per_env=100",
    "ppo.epochs=2",
    "ppo.minibatch=100",
    "ppo.policy_hidden=[32,32]",
    "ppo.value_hidden=[32,32]",
    "eval.every_steps=800",
    "eval.episodes=2",
    "learner.threads=1",
];

/// RbRL-KL with the simulated rater (started by the learner): common's
/// TINY_RBRL (12 iterations, 4 rounds of 10 ratings) with an evaluation, and
/// so a checkpoint, every 2 iterations (later `--set`s win).
fn rbrl_kl() -> Vec<&'static str> {
    let mut sets = common::TINY_RBRL.to_vec();
    sets.extend([
        "run.algorithm=rbrl-kl",
        "eval.every_steps=2000",
        "learner.threads=1",
    ]);
    sets
}

fn train_args<'a>(runs: &'a str, sets: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "train",
        "--config",
        "configs/cartpole-balance.toml",
        "--runs",
        runs,
    ];
    for s in sets {
        a.push("--set");
        a.push(s);
    }
    a
}

fn spawn(args: &[&str]) -> Child {
    Command::new(env!("CARGO_BIN_EXE_mlrl"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

fn stderr_of(child: &mut Child) -> String {
    let mut err = String::new();
    if let Some(e) = child.stderr.as_mut() {
        std::io::Read::read_to_string(e, &mut err).unwrap();
    }
    err
}

fn metrics_rows(run: &RunDir) -> usize {
    std::fs::read_to_string(run.file("metrics.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

/// The pid of the `mlrl-learner` of the run in `run_dir`.
fn learner_pid(run_dir: &Path) -> Option<libc::pid_t> {
    pid_of("mlrl-learner", &[run_dir.to_str().unwrap()])
}

/// The pid of a process of binary `bin` whose arguments include `with`.
fn pid_of(bin: &str, with: &[&str]) -> Option<libc::pid_t> {
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<libc::pid_t>() else {
            continue;
        };
        let Ok(cmd) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmd
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args.first().is_some_and(|a| a.ends_with(bin))
            && with.iter().all(|w| args.iter().any(|a| a == w))
        {
            return Some(pid);
        }
    }
    None
}

/// Runs (or resumes) the training until metrics.csv has `rows` rows plus a
/// pause of `delay`, then kills its learner with SIGKILL. Returns whether
/// the run was still going when killed.
fn run_and_kill(args: &[&str], run: &RunDir, rows: usize, delay: Duration) -> bool {
    let mut child = spawn(args);
    let started = Instant::now();
    while metrics_rows(run) < rows {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no {rows} metrics rows in 120 s: {}",
            stderr_of(&mut child)
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(delay);
    let killed = match learner_pid(&run.path) {
        // SAFETY: a signal to a process of this test's run.
        Some(pid) => unsafe { libc::kill(pid, libc::SIGKILL) == 0 },
        None => false,
    };
    let status = child.wait().unwrap();
    assert!(
        !killed || !status.success(),
        "a run whose learner was killed cannot succeed"
    );
    killed
}

/// The same run twice: once straight through into `a`, once into `b` with its
/// learner killed at each of `kills` (metrics rows, plus a seeded random
/// pause) and resumed with `mlrl train --run-dir` until it is done.
fn straight_and_killed(name: &str, sets: &[&str], kills: &[usize]) -> (RunDir, RunDir, usize) {
    let dir = scratch(name);
    let (a, b) = (dir.join("a"), dir.join("b"));
    let out = mlrl(&train_args(a.to_str().unwrap(), sets));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run_a = RunDir::new(a.join(run_name(sets)));
    let run_b = RunDir::new(b.join(run_name(sets)));
    let first = train_args(b.to_str().unwrap(), sets);
    let resume = ["train", "--run-dir", run_b.path.to_str().unwrap()];
    let mut pauses = rand::rngs::StdRng::seed_from_u64(7);
    let mut killed = 0;
    for (i, &rows) in kills.iter().enumerate() {
        let args: &[&str] = if i == 0 { &first } else { &resume };
        let delay = Duration::from_millis(pauses.gen_range(0..150));
        if run_and_kill(args, &run_b, rows, delay) {
            killed += 1;
        }
    }
    let out = mlrl(&resume);
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(out.status.success(), "{err}");
    assert!(err.contains("resuming"), "the last attempt resumed: {err}");
    assert_eq!(run_b.status().unwrap().unwrap().state, State::Done);
    (run_a, run_b, killed)
}

fn assert_same_run(a: &RunDir, b: &RunDir) {
    assert_eq!(
        metrics_without_time(&a.file("metrics.csv")),
        metrics_without_time(&b.file("metrics.csv")),
        "metrics.csv"
    );
    assert_eq!(a.eval_rows().unwrap(), b.eval_rows().unwrap(), "eval.csv");
    let policy = |r: &RunDir| {
        let v = common::read_json(&r.file("policy.json"));
        (
            v["policy"].clone(),
            v["value"].clone(),
            v["env_steps"].clone(),
        )
    };
    assert_eq!(policy(a), policy(b), "policy.json");
    assert!(
        !b.file("checkpoints").exists(),
        "a finished run keeps no checkpoint"
    );
    let names = ServiceNames::for_run(&b.path).unwrap();
    assert!(
        names.leftover_files().is_empty(),
        "{:?}",
        names.leftover_files()
    );
}

#[test]
fn a_ppo_run_killed_three_times_ends_as_if_never_stopped() {
    let (a, b, killed) = straight_and_killed("resume-ppo", PPO, &[3, 6, 8]);
    assert!(killed >= 2, "only {killed} kills landed mid-run");
    assert_same_run(&a, &b);
}

/// `ratings.jsonl` as (id, applied).
fn applied_ids(run: &RunDir) -> Vec<String> {
    std::fs::read_to_string(run.file("ratings.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap())
        .filter(|v| v["applied"].as_bool().unwrap())
        .map(|v| v["id"].as_str().unwrap().to_string())
        .collect()
}

/// rating_metrics.csv without fit_s and wait_s.
fn rounds_without_time(run: &RunDir) -> Vec<String> {
    std::fs::read_to_string(run.file("rating_metrics.csv"))
        .unwrap()
        .lines()
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            let n = c.len();
            [&c[..n - 5], &c[n - 3..]].concat().join(",")
        })
        .collect()
}

#[test]
fn an_rbrl_kl_run_killed_mid_rounds_ends_as_if_never_stopped() {
    let (a, b, killed) = straight_and_killed("resume-rbrl-kl", &rbrl_kl(), &[4, 7, 10]);
    assert!(killed >= 2, "only {killed} kills landed mid-run");
    assert_same_run(&a, &b);
    assert_eq!(rounds_without_time(&a), rounds_without_time(&b));
    // Every segment rated once and applied once, the whole budget.
    let ids = applied_ids(&b);
    let unique: std::collections::BTreeSet<&String> = ids.iter().collect();
    assert_eq!(ids.len(), 40, "{ids:?}");
    assert_eq!(unique.len(), 40, "a segment applied twice: {ids:?}");
    let mut sorted_a = applied_ids(&a);
    sorted_a.sort();
    let mut sorted_b = ids.clone();
    sorted_b.sort();
    assert_eq!(sorted_a, sorted_b, "the same segments were rated");
}

#[test]
fn sigterm_checkpoints_the_iteration_in_flight_and_the_run_resumes() {
    let dir = scratch("resume-sigterm");
    let (a, b) = (dir.join("a"), dir.join("b"));
    // Evaluations (and so regular checkpoints) only at the end: what resumes
    // is the SIGTERM checkpoint.
    let mut sets = PPO.to_vec();
    sets.push("eval.every_steps=4000");
    let out = mlrl(&train_args(a.to_str().unwrap(), &sets));
    assert!(out.status.success());
    let run_b = RunDir::new(b.join("cartpole-balance-ppo-seed0"));
    let mut child = spawn(&train_args(b.to_str().unwrap(), &sets));
    let started = Instant::now();
    while metrics_rows(&run_b) < 4 {
        assert!(started.elapsed() < Duration::from_secs(120));
        assert!(child.try_wait().unwrap().is_none(), "ended early");
        std::thread::sleep(Duration::from_millis(5));
    }
    // SAFETY: a signal to our own child.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    let status = child.wait().unwrap();
    let err = stderr_of(&mut child);
    assert_eq!(status.code(), Some(130), "{err}");
    assert!(err.contains("stopped; checkpoint at"), "{err}");
    assert_eq!(run_b.status().unwrap().unwrap().state, State::Interrupted);
    assert!(run_b.has_checkpoint());
    let out = mlrl(&["train", "--run-dir", run_b.path.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_same_run(&RunDir::new(a.join("cartpole-balance-ppo-seed0")), &run_b);
}

/// Mounts a tmpfs of `size` at `at` for the guard's life (and unmounts
/// what a test mounted inside it).
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    fn mount(at: &Path, size: &str) -> Tmpfs {
        std::fs::create_dir_all(at).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(at)
            .output()
            .expect("run mount");
        assert!(
            out.status.success(),
            "this test mounts a small tmpfs (it needs root, as CI here has): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        Tmpfs(at.to_path_buf())
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount")
            .arg("--recursive")
            .arg(&self.0)
            .status();
    }
}

/// How the file system under a run is spoilt once its first checkpoint is in.
enum Spoil {
    Full,
    ReadOnly,
}

/// A run on a small tmpfs spoilt after its first checkpoint: it fails with
/// an error that names the cause and the file, keeps that checkpoint, and,
/// the file system mended, resumes to the uninterrupted run's end.
fn on_a_spoilt_file_system(name: &str, spoil: Spoil, cause: &str) {
    let dir = scratch(name);
    let a = dir.join("a");
    let out = mlrl(&train_args(a.to_str().unwrap(), PPO));
    assert!(out.status.success());
    let fs_dir = dir.join("fs");
    let _fs = Tmpfs::mount(&fs_dir, "8m");
    let runs = fs_dir.join("runs");
    let run = RunDir::new(runs.join("cartpole-balance-ppo-seed0"));
    let mut child = spawn(&train_args(runs.to_str().unwrap(), PPO));
    // Once the first checkpoint is in, spoil the file system.
    let started = Instant::now();
    while !run.has_checkpoint() {
        assert!(started.elapsed() < Duration::from_secs(120));
        assert!(child.try_wait().unwrap().is_none(), "ended early");
        std::thread::sleep(Duration::from_millis(2));
    }
    let filler = fs_dir.join("filler");
    // Read-only: a read-only bind mount of the runs folder over itself (a
    // remount of the tmpfs is refused while the run has files open); what
    // the run opens from now on is on a read-only file system.
    let mount = |args: &[&str]| {
        let out = Command::new(args[0]).args(&args[1..]).output().unwrap();
        assert!(
            out.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let runs_arg = runs.to_str().unwrap();
    match spoil {
        Spoil::Full => {
            use std::io::Write;
            let mut f = std::fs::File::create(&filler).unwrap();
            let block = vec![0u8; 4096];
            while f.write_all(&block).is_ok() {}
        }
        Spoil::ReadOnly => {
            mount(&["mount", "--bind", runs_arg, runs_arg]);
            mount(&["mount", "-o", "remount,bind,ro", runs_arg]);
        }
    }
    let status = child.wait().unwrap();
    let err = stderr_of(&mut child);
    assert!(!status.success(), "a run on a spoilt disk cannot succeed");
    assert!(
        err.contains(cause) && err.contains("writing"),
        "the error names the cause and the file: {err}"
    );
    // Mended: the run resumes from its last checkpoint and ends as the
    // uninterrupted run.
    match spoil {
        Spoil::Full => std::fs::remove_file(&filler).unwrap(),
        Spoil::ReadOnly => mount(&["umount", runs_arg]),
    }
    assert!(run.has_checkpoint(), "the last checkpoint is still there");
    let out = mlrl(&["train", "--run-dir", run.path.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("resuming"), "{err}");
    assert_same_run(&RunDir::new(a.join("cartpole-balance-ppo-seed0")), &run);
}

#[test]
fn a_full_disk_fails_the_run_clearly_and_keeps_its_last_checkpoint() {
    on_a_spoilt_file_system("resume-full-disk", Spoil::Full, "No space left on device");
}

#[test]
fn a_read_only_disk_fails_the_run_clearly_and_keeps_its_last_checkpoint() {
    on_a_spoilt_file_system("resume-read-only", Spoil::ReadOnly, "Read-only file system");
}

#[test]
fn a_killed_actor_fails_the_run_naming_it_and_the_run_resumes() {
    let dir = scratch("resume-actor-killed");
    let (a, b) = (dir.join("a"), dir.join("b"));
    let out = mlrl(&train_args(a.to_str().unwrap(), PPO));
    assert!(out.status.success());
    let run = RunDir::new(b.join("cartpole-balance-ppo-seed0"));
    let mut child = spawn(&train_args(b.to_str().unwrap(), PPO));
    let started = Instant::now();
    while !(run.has_checkpoint() && metrics_rows(&run) >= 3) {
        assert!(started.elapsed() < Duration::from_secs(120));
        assert!(child.try_wait().unwrap().is_none(), "ended early");
        std::thread::sleep(Duration::from_millis(2));
    }
    let run_arg = run.path.to_str().unwrap();
    let pid = pid_of("mlrl-actor", &[run_arg, "1"]).expect("actor 1 is running");
    // SAFETY: a signal to a process of this test's run.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    let status = child.wait().unwrap();
    let err = stderr_of(&mut child);
    assert!(!status.success(), "{err}");
    assert!(
        err.contains(&format!("actor 1 (pid {pid}) exited")),
        "the error names the actor: {err}"
    );
    assert_eq!(run.status().unwrap().unwrap().state, State::Failed);
    let names = ServiceNames::for_run(&run.path).unwrap();
    assert!(
        names.leftover_files().is_empty(),
        "{:?}",
        names.leftover_files()
    );
    assert!(run.has_checkpoint());
    let out = mlrl(&["train", "--run-dir", run_arg]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("resuming"), "{err}");
    assert_same_run(&RunDir::new(a.join("cartpole-balance-ppo-seed0")), &run);
}

/// A sweep file of one PPO run (the settings of [`PPO`]).
fn ppo_sweep(dir: &Path) -> std::path::PathBuf {
    let configs = common::repo().join("configs").display().to_string();
    let mut text =
        format!("name = \"resume\"\nbase = \"{configs}/cartpole-balance.toml\"\n[set]\n");
    for s in PPO {
        let (k, v) = s.split_once('=').unwrap();
        let v = if v.parse::<f64>().is_ok() || v.starts_with('[') {
            v.to_string()
        } else {
            format!("\"{v}\"")
        };
        text.push_str(&format!("\"{k}\" = {v}\n"));
    }
    text.push_str("[axes]\n\"run.seed\" = [0]\n[local]\njobs = 1\n");
    std::fs::create_dir_all(dir).unwrap();
    let file = dir.join("sweep.toml");
    std::fs::write(&file, text).unwrap();
    file
}

#[test]
fn a_sweep_whose_run_was_killed_resumes_it_exactly() {
    let dir = scratch("resume-sweep");
    let file = ppo_sweep(&dir);
    let file = file.to_str().unwrap();
    let (a, b) = (dir.join("a"), dir.join("b"));
    let out = mlrl(&["sweep", file, "--dir", a.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let manifest = mlrl_shared::run_dir::Manifest::read(&a).unwrap();
    assert_eq!(manifest.runs.len(), 1);
    let (run_a, run_b) = (manifest.runs[0].run_dir(&a), manifest.runs[0].run_dir(&b));
    // The second sweep's run: its learner killed once it has a checkpoint.
    let mut child = spawn(&["sweep", file, "--dir", b.to_str().unwrap()]);
    let started = Instant::now();
    while !(run_b.has_checkpoint() && metrics_rows(&run_b) >= 3) {
        assert!(started.elapsed() < Duration::from_secs(120));
        assert!(child.try_wait().unwrap().is_none(), "ended early");
        std::thread::sleep(Duration::from_millis(2));
    }
    let pid = learner_pid(&run_b.path).expect("the run's learner");
    // SAFETY: a signal to a process of this test's run.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGKILL) }, 0);
    let status = child.wait().unwrap();
    let err = stderr_of(&mut child);
    assert_eq!(
        status.code(),
        Some(1),
        "the sweep fails with its run: {err}"
    );
    // Run again, the sweep resumes the run from its checkpoint.
    let out = mlrl(&["sweep", file, "--dir", b.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("rerunning 1 that failed before"), "{err}");
    let log = std::fs::read_to_string(run_b.file("log.txt")).unwrap();
    assert!(log.contains("resuming"), "{log}");
    assert_same_run(&run_a, &run_b);
}
