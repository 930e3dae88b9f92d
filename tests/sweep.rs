//! `mlrl sweep`: expansion into a sweep directory, the local executor with
//! real (tiny, random-policy) runs, resuming, refusing a changed sweep file,
//! bad sweep files (exit 2 naming the field), the slurm script, and the
//! protocol sweep files in configs/.

mod common;
use common::*;
use mlrl_shared::config::Config;
use mlrl_shared::run_dir::{Manifest, RunDir, State, Status};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Writes DIR/sweep.toml: `name`, a base of configs/<task>.toml, common::TINY_RUN, then `rest`.
fn write_sweep(dir: &Path, name: &str, rest: &str) -> PathBuf {
    let configs = repo().join("configs").display().to_string();
    let text = format!(
        "name = \"{name}\"\nbase = \"{configs}/{{run.task}}.toml\"\n[set]{tiny}{rest}",
        tiny = common::TINY_RUN
    );
    let path = dir.join("sweep.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn sweep(file: &Path, dir: &Path, args: &[&str]) -> Output {
    let (file, dir) = (file.display().to_string(), dir.display().to_string());
    mlrl(&[&["sweep", &file, "--dir", &dir][..], args].concat())
}

/// A Ctrl-C to a running `mlrl sweep` (SIGINT with `kill`), and what it printed.
fn interrupt(child: std::process::Child) -> Output {
    let kill = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    child.wait_with_output().unwrap()
}

fn text(out: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn status(run: &Path) -> Status {
    RunDir::new(run).status().unwrap().expect("status.json")
}

const GRID: &str = r#"
[axes]
"run.task" = ["cartpole-balance", "finger-spin"]
"run.seed" = { from = 0, to = 1 }
[local]
jobs = 2
"#;

#[test]
fn a_local_sweep_runs_every_run_and_a_rerun_skips_done_and_reruns_the_rest() {
    let scratch = scratch("sweep-local");
    let file = write_sweep(&scratch, "local", GRID);
    let dir = scratch.join("out");
    let t = Instant::now();
    let out = sweep(&file, &dir, &[]);
    let (_, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    eprintln!(
        "4 tiny runs, 2 at a time: {:.1} s",
        t.elapsed().as_secs_f64()
    );
    assert!(stderr.contains("4/4 done, 0 failed"), "{stderr}");

    let manifest = Manifest::read(&dir).unwrap();
    let names: Vec<&str> = manifest.runs.iter().map(|r| r.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "cartpole-balance_s0",
            "cartpole-balance_s1",
            "finger-spin_s0",
            "finger-spin_s1"
        ]
    );
    assert_eq!(manifest.sweep, "local");
    assert!(dir.join("sweep.toml").exists());
    for r in &manifest.runs {
        let run = r.run_dir(&dir);
        assert_eq!(status(&run.path).state, State::Done, "{}", r.name);
        assert_eq!(run.eval_rows().unwrap().len(), 3, "{}: eval.csv", r.name);
        let log = std::fs::read_to_string(run.file("log.txt")).unwrap();
        assert!(
            log.contains("mlrl sweep: ") && log.contains("mlrl train: "),
            "{log}"
        );
        let config = Config::load(run.file("config.toml"), &[]).unwrap();
        assert_eq!(config.run.name.as_deref(), Some(r.name.as_str()));
    }

    // Fake an interrupted run and a failed one; the other two must not be touched.
    let run_of = |i: usize| manifest.runs[i].run_dir(&dir);
    let interrupted = common::interrupted_status();
    run_of(1).write_status(&interrupted).unwrap();
    let failed = Status {
        state: State::Failed,
        finished_unix: Some(2),
        error: Some("fake".into()),
        ..interrupted.clone()
    };
    run_of(2).write_status(&failed).unwrap();
    let untouched: Vec<_> = [0, 3]
        .iter()
        .map(|&i| {
            let path = run_of(i).file("status.json");
            let meta = std::fs::metadata(&path).unwrap();
            (
                path.clone(),
                std::fs::read(&path).unwrap(),
                meta.modified().unwrap(),
            )
        })
        .collect();
    let logs_before: Vec<String> = [0, 3]
        .iter()
        .map(|&i| std::fs::read_to_string(run_of(i).file("log.txt")).unwrap())
        .collect();

    let out = mlrl(&["sweep", "status", &dir.display().to_string()]);
    let (stdout, _) = text(&out);
    assert!(out.status.success());
    assert!(
        stdout.contains("2/4 done, 1 running, 1 failed, 0 pending"),
        "{stdout}"
    );
    assert!(
        stdout.contains("running  cartpole-balance_s1")
            && stdout.contains("failed   finger-spin_s0"),
        "{stdout}"
    );

    let out = sweep(&file, &dir, &[]);
    let (_, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("2 done (skipped), 2 to run"), "{stderr}");
    assert!(
        stderr.contains("rerunning 1 found running (interrupted"),
        "{stderr}"
    );
    assert!(
        stderr.contains("rerunning 1 that failed before: finger-spin_s0"),
        "{stderr}"
    );
    assert!(!stderr.contains("start   cartpole-balance_s0"), "{stderr}");
    for (path, bytes, modified) in &untouched {
        assert_eq!(&std::fs::read(path).unwrap(), bytes, "{}", path.display());
        let meta = std::fs::metadata(path).unwrap();
        assert_eq!(&meta.modified().unwrap(), modified, "{}", path.display());
    }
    for (&i, before) in [0, 3].iter().zip(&logs_before) {
        assert_eq!(
            &std::fs::read_to_string(run_of(i).file("log.txt")).unwrap(),
            before
        );
    }
    for i in [1, 2] {
        let s = status(&run_of(i).path);
        assert_eq!((s.state, s.attempt), (State::Done, 2), "run {i}");
        let log = std::fs::read_to_string(run_of(i).file("log.txt")).unwrap();
        assert_eq!(log.matches("== mlrl sweep: ").count(), 2, "{log}");
    }
    let out = mlrl(&["sweep", "status", &dir.display().to_string()]);
    assert!(text(&out)
        .0
        .contains("4/4 done, 0 running, 0 failed, 0 pending"));
}

#[test]
fn a_failed_run_fails_the_sweep_and_is_listed() {
    let scratch = scratch("sweep-failed");
    let file = write_sweep(&scratch, "failing", GRID);
    let dir = scratch.join("out");
    // Expand only, then make one run's eval.csv impossible to write.
    assert!(sweep(&file, &dir, &["--dry-run"]).status.success());
    let bad = dir.join("runs/finger-spin_s0");
    std::fs::create_dir_all(bad.join("eval.csv")).unwrap();
    let out = sweep(&file, &dir, &[]);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(stderr.contains("FAILED  finger-spin_s0"), "{stderr}");
    assert!(stderr.contains("1 runs failed: finger-spin_s0"), "{stderr}");
    assert!(stderr.contains("3/4 done, 1 failed"), "{stderr}");
    // However train ended, the status now says failed.
    assert_eq!(status(&bad).state, State::Failed);
    assert_eq!(status(&dir.join("runs/finger-spin_s1")).state, State::Done);
}

#[test]
fn a_changed_sweep_file_is_refused_and_an_unchanged_grid_is_reused() {
    let scratch = scratch("sweep-changed");
    let file = write_sweep(&scratch, "changed", GRID);
    let dir = scratch.join("out");
    let out = sweep(&file, &dir, &["--dry-run"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert_eq!(
        stdout.lines().count(),
        4,
        "the runs it would start: {stdout}"
    );
    let config_before = std::fs::read(dir.join("runs/cartpole-balance_s0/config.toml")).unwrap();

    // Other [local] settings and comments change no run: fine.
    let same = write_sweep(
        &scratch,
        "changed",
        &format!("# a comment\n{}", GRID.replace("jobs = 2", "jobs = 1")),
    );
    assert!(sweep(&same, &dir, &["--dry-run"]).status.success());

    let original = std::fs::read_to_string(&same).unwrap();
    for (from, to, needle) in [
        (
            "to = 1",
            "to = 2",
            "2 runs added (cartpole-balance_s2, finger-spin_s2)",
        ),
        (
            "\"run.total_steps\" = 2000",
            "\"run.total_steps\" = 3000",
            "4 runs whose config.toml differs: cartpole-balance_s0 (run.total_steps: 2000 → 3000)",
        ),
    ] {
        let other = scratch.join("other.toml");
        std::fs::write(&other, original.replace(from, to)).unwrap();
        for args in [&["--dry-run"][..], &["--status"], &[]] {
            let out = sweep(&other, &dir, args);
            let (stdout, stderr) = text(&out);
            assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
            assert!(stdout.is_empty(), "{stdout}");
            assert!(
                stderr.contains(needle) && stderr.contains("Refusing to mix"),
                "{stderr}"
            );
        }
    }
    // Nothing was deleted or rewritten.
    let config_after = std::fs::read(dir.join("runs/cartpole-balance_s0/config.toml")).unwrap();
    assert_eq!(config_before, config_after);
    assert_eq!(Manifest::read(&dir).unwrap().runs.len(), 4);
}

#[test]
fn bad_sweep_files_exit_2_naming_the_field() {
    let scratch = scratch("sweep-bad");
    let dir = scratch.join("out");
    let cases: &[(&str, &[&str])] = &[
        (
            "[axes]\n\"run.seed\" = []\n",
            &["[axes]", "\"run.seed\"", "empty axis"],
        ),
        (
            "[axes]\n\"run.seed\" = 4\n",
            &["[axes]", "\"run.seed\"", "expected a list"],
        ),
        (
            "[axes]\n\"run.sead\" = [1]\n",
            &["[axes]", "run.sead", "unknown field `sead`"],
        ),
        ("[sweep]\njobs = 1\n", &["unknown field `sweep`"]),
        (
            "[axes]\n\"run.task\" = [\"walker-walk\"]\n\"rating.classes\" = [4, 12]\n",
            &[
                "run 1 `walker-walk_n12`",
                "rating.classes = 12",
                "from 2 to 10",
            ],
        ),
        (
            "[axes]\n\"run.task\" = [\"walker-run\"]\n",
            &["walker-run.toml", "cannot read config"],
        ),
    ];
    for (rest, needles) in cases {
        let file = write_sweep(&scratch, "bad", rest);
        let out = sweep(&file, &dir, &[]);
        let (stdout, stderr) = text(&out);
        assert_eq!(out.status.code(), Some(2), "{rest}: {stderr}");
        assert!(
            stdout.is_empty() && !stderr.contains("panicked"),
            "{rest}: {stderr}"
        );
        assert!(
            stderr.contains("sweep.toml"),
            "{rest}: names the file: {stderr}"
        );
        for n in *needles {
            assert!(
                stderr.contains(n),
                "{rest}: stderr should mention {n:?}: {stderr}"
            );
        }
        assert!(!dir.exists(), "{rest}: nothing written");
    }
    let missing = scratch.join("nope.toml");
    let out = sweep(&missing, &dir, &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("nope.toml"));
    let file = write_sweep(&scratch, "bad", GRID);
    for (args, needle) in [(&["--wait"][..], "--wait"), (&["--jobs", "0"], "--jobs 0")] {
        let out = sweep(&file, &dir, args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(text(&out).1.contains(needle), "{args:?}: {}", text(&out).1);
    }
    let out = mlrl(&[
        "sweep",
        "status",
        &scratch.join("none").display().to_string(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("manifest.json"));
}

#[test]
fn the_slurm_dry_run_writes_an_array_of_the_unfinished_runs() {
    let scratch = scratch("sweep-slurm-dry");
    let slurm = "[slurm]\npartition = \"cpu\"\nmem = \"8G\"\ntime = \"24:00:00\"\nmax_parallel = 3\nextra = [\"--account=x\"]\n";
    let grid = GRID.replace("to = 1", "to = 4");
    let file = write_sweep(&scratch, "dry", &format!("{grid}{slurm}"));
    let dir = scratch.join("out");
    let out = sweep(&file, &dir, &["--executor", "slurm", "--dry-run"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("\n#SBATCH --array=0-9%3\n"), "{stdout}");

    // Mark some done; the array then holds only the others.
    let manifest = Manifest::read(&dir).unwrap();
    for i in [1, 2, 4] {
        let done = Status {
            state: State::Done,
            started_unix: 1,
            finished_unix: Some(2),
            error: None,
            attempt: 1,
        };
        manifest.runs[i].run_dir(&dir).write_status(&done).unwrap();
    }
    let out = sweep(&file, &dir, &["--executor", "slurm", "--dry-run"]);
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    let abs_dir = dir.display().to_string();
    let exe = Path::new(env!("CARGO_BIN_EXE_mlrl"))
        .canonicalize()
        .unwrap();
    for line in [
        "#SBATCH --job-name=mlrl-dry".to_string(),
        "#SBATCH --array=0,3,5-9%3".into(),
        "#SBATCH --cpus-per-task=1".into(),
        "#SBATCH --mem=8G".into(),
        "#SBATCH --time=24:00:00".into(),
        "#SBATCH --partition=cpu".into(),
        format!("#SBATCH --output={abs_dir}/slurm/%A_%a.log"),
        "#SBATCH --account=x".into(),
        format!(
            "exec '{}' sweep run-index '{abs_dir}' \"$SLURM_ARRAY_TASK_ID\"",
            exe.display()
        ),
    ] {
        assert!(
            stdout.lines().any(|l| l == line),
            "{line:?} missing from:\n{stdout}"
        );
    }
    assert_eq!(
        std::fs::read_to_string(dir.join("sweep.sbatch")).unwrap(),
        stdout
    );
    assert!(stderr.contains("7 of 10 runs in the array"), "{stderr}");
    // Without SLURM's commands, submitting says what is missing.
    let out = Command::new(env!("CARGO_BIN_EXE_mlrl"))
        .args(["sweep", &file.display().to_string(), "--dir", &abs_dir])
        .args(["--executor", "slurm"])
        .env("PATH", "/nonexistent")
        .output()
        .unwrap();
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("sbatch not found") && stderr.contains("--dry-run"),
        "{stderr}"
    );
    // The task runs the manifest's run of its index (done ones are skipped).
    let out = mlrl(&["sweep", "run-index", &abs_dir, "1"]);
    assert!(out.status.success());
    assert!(text(&out).0.contains("already done, skipped"));
    let out = mlrl(&["sweep", "run-index", &abs_dir, "10"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(text(&out).1.contains("no run with index 10"));
}

#[test]
fn sigint_stops_the_runs_and_leaves_them_running_for_the_next_time() {
    let scratch = scratch("sweep-sigint");
    // Walker-walk with an evaluation every 10k of 2M steps: about 20 s a run.
    let long =
        "[axes]\n\"run.task\" = [\"walker-walk\"]\n\"run.seed\" = [0, 1]\n[local]\njobs = 2\n";
    let file = write_sweep(&scratch, "sigint", long);
    let long_text = std::fs::read_to_string(&file)
        .unwrap()
        .replace(
            "\"run.total_steps\" = 2000",
            "\"run.total_steps\" = 2_000_000",
        )
        .replace(
            "\"eval.every_steps\" = 1000",
            "\"eval.every_steps\" = 10_000",
        );
    std::fs::write(&file, long_text).unwrap();
    let dir = scratch.join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_mlrl"))
        .args([
            "sweep",
            &file.display().to_string(),
            "--dir",
            &dir.display().to_string(),
        ])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until both runs have started (their status says running).
    let runs = [
        dir.join("runs/walker-walk_s0"),
        dir.join("runs/walker-walk_s1"),
    ];
    let deadline = Instant::now() + Duration::from_secs(30);
    while !runs
        .iter()
        .all(|r| RunDir::new(r).status().ok().flatten().is_some())
    {
        assert!(Instant::now() < deadline, "runs did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    // A second executor on the same directory stops at once.
    let out = sweep(&file, &dir, &[]);
    let (_, stderr) = text(&out);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains("another `mlrl sweep` is running"),
        "{stderr}"
    );
    let out = interrupt(child);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("SIGINT: stopping 2 runs"), "{stderr}");
    for r in &runs {
        assert_eq!(status(r).state, State::Running, "{}", r.display());
        // No process trains it any more.
        let needle = r.display().to_string();
        for entry in std::fs::read_dir("/proc").unwrap().flatten() {
            let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
                continue;
            };
            let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
            assert!(
                !(cmdline.contains(" train ") && cmdline.contains(&needle)),
                "still running: {cmdline}"
            );
        }
    }
}

#[test]
fn the_protocol_sweep_files_expand_to_valid_configs() {
    for (file, n, name) in [
        ("configs/paper/sweep.toml", 480, "walker-walk_n4_rbrl-kl_s3"),
        ("configs/quick/sweep.toml", 144, "walker-walk_n4_rbrl-kl_s2"),
    ] {
        let scratch = scratch(&format!("sweep-protocol-{n}"));
        let dir = scratch.join("out");
        let out = sweep(
            &repo().join(file),
            &dir,
            &["--executor", "slurm", "--dry-run"],
        );
        let (stdout, stderr) = text(&out);
        assert!(out.status.success(), "{file}: {stderr}");
        assert!(
            stdout.contains(&format!("\n#SBATCH --array=0-{}\n", n - 1)),
            "{stdout}"
        );
        assert!(stdout.contains("\n#SBATCH --cpus-per-task=2\n"), "{stdout}");
        let manifest = Manifest::read(&dir).unwrap();
        assert_eq!(manifest.runs.len(), n, "{file}");
        let mut names: Vec<&str> = manifest.runs.iter().map(|r| r.name.as_str()).collect();
        assert!(names.contains(&name), "{file}: no {name}");
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), n, "{file}: names are unique");
        for r in &manifest.runs {
            let config = Config::load(r.run_dir(&dir).file("config.toml"), &[]).unwrap();
            assert!(config.run.algorithm.uses_ratings());
            assert!((3..=6).contains(&config.rating.classes));
            let steps = if n == 480 { 4_000_000 } else { 500_000 };
            assert_eq!(config.run.total_steps, steps, "{file}: {}", r.name);
            // Every rating round falls inside the run.
            let rating = &config.rating;
            let rounds = rating.budget.div_ceil(rating.round_size) as u64;
            let last_round = rating.pretrain_steps + (rounds - 1) * rating.round_every_steps;
            assert!(
                last_round < steps,
                "{file}: {}: last round at {last_round}",
                r.name
            );
        }
    }
}

/// The resolved configs of a reference sweep (`configs/paper/FILE`, a SLURM
/// dry run of `array` tasks), each checked to be PPO for 4M steps, with the
/// task's own config file loaded beside it; sorted by task.
fn reference_sweep(file: &str, array: &str) -> Vec<(Config, Config)> {
    let scratch = scratch(&format!("sweep-protocol-{file}"));
    let dir = scratch.join("out");
    let out = sweep(
        &repo().join("configs/paper").join(file),
        &dir,
        &["--executor", "slurm", "--dry-run"],
    );
    let (stdout, stderr) = text(&out);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stdout.contains(&format!("\n#SBATCH --array={array}\n")),
        "{stdout}"
    );
    let manifest = Manifest::read(&dir).unwrap();
    let mut configs: Vec<(Config, Config)> = manifest
        .runs
        .iter()
        .map(|r| {
            let config = Config::load(r.run_dir(&dir).file("config.toml"), &[]).unwrap();
            assert_eq!(config.run.algorithm, mlrl_shared::config::Algorithm::Ppo);
            assert_eq!(config.run.total_steps, 4_000_000, "{}", r.name);
            let own = Config::load(
                repo().join(format!("configs/{}.toml", config.run.task)),
                &[],
            )
            .unwrap();
            (config, own)
        })
        .collect();
    configs.sort_by(|a, b| a.0.run.task.cmp(&b.0.run.task));
    configs
}

#[test]
fn the_true_reward_reference_sweep_is_ppo_on_each_tasks_default_config() {
    let configs = reference_sweep("ppo.toml", "0-5");
    for (config, own) in &configs {
        assert_eq!(config.learner.threads, 1, "{}", config.run.task);
        // Otherwise the task's own file: walker-walk keeps the prior's minibatch.
        assert_eq!(config.ppo, own.ppo, "{}", config.run.task);
    }
    let tasks: Vec<&str> = configs.iter().map(|(c, _)| c.run.task.as_str()).collect();
    assert_eq!(
        tasks,
        [
            "ball_in_cup-catch",
            "cartpole-balance",
            "cheetah-run",
            "finger-spin",
            "quadruped-walk",
            "walker-walk"
        ]
    );
}

#[test]
fn the_gsde_reference_sweep_differs_from_the_plain_one_only_in_exploration() {
    let configs = reference_sweep("ppo-gsde.toml", "0-1");
    for (config, own) in &configs {
        let mut want = own.ppo.clone();
        want.gsde = true;
        want.log_std_init = -2.0;
        assert_eq!(config.ppo, want, "{}", config.run.task);
    }
    let tasks: Vec<&str> = configs.iter().map(|(c, _)| c.run.task.as_str()).collect();
    assert_eq!(tasks, ["quadruped-walk", "walker-walk"]);
}

/// A stopped sweep lets a learned run checkpoint where it stands: the
/// executor sends SIGINT (the actors ignore it; the learner takes its
/// checkpoint from their snapshots), not a SIGTERM that kills the actors
/// first — with which a stopped run lost everything since its last
/// evaluation — and the rerun resumes from that checkpoint.
#[test]
fn a_stopped_sweep_checkpoints_its_learned_runs_where_they_stand() {
    let scratch = scratch("sweep-stop-checkpoint");
    let configs = repo().join("configs").display().to_string();
    let spec = format!(
        "name = \"stop\"\nbase = \"{configs}/{{run.task}}.toml\"\n[set]\n\
         \"run.algorithm\" = \"ppo\"\n\"run.total_steps\" = 2_000_000\n\
         \"eval.every_steps\" = 1_000_000\n\"eval.episodes\" = 1\n\
         \"actors.envs_per_process\" = 2\n\"ppo.steps_per_env\" = 250\n\
         \"ppo.epochs\" = 1\n\"ppo.minibatch\" = 250\n\"learner.threads\" = 1\n\
         [axes]\n\"run.task\" = [\"cartpole-balance\"]\n\"run.seed\" = [0]\n"
    );
    let file = scratch.join("sweep.toml");
    std::fs::write(&file, spec).unwrap();
    let dir = scratch.join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_mlrl"))
        .args(["sweep", &file.display().to_string(), "--dir"])
        .arg(&dir)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for a few iterations.
    let run = RunDir::new(dir.join("runs/cartpole-balance_s0"));
    let deadline = Instant::now() + Duration::from_secs(120);
    let rows = || std::fs::read_to_string(run.file("metrics.csv")).map_or(0, |t| t.lines().count());
    while rows() < 4 {
        assert!(Instant::now() < deadline, "the run made no progress");
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = interrupt(child);
    assert_eq!(out.status.code(), Some(130), "{}", text(&out).1);
    let log = std::fs::read_to_string(run.file("log.txt")).unwrap();
    assert!(
        log.contains("mlrl-learner: stopped; checkpoint at"),
        "{log}"
    );
    assert!(run.has_checkpoint(), "{log}");
}
