//! The slurm executor end to end on a real one-node SLURM cluster on this
//! machine (tests/slurm/cluster.sh): a tiny random-policy sweep submitted as
//! a job array, every run done with its evaluations; a resubmission covers
//! only the unfinished runs.
//!
//! Needs slurm-wlm and munge (scripts/setup.sh installs them) and root. Set
//! MLRL_SKIP_SLURM=1 to skip it where they cannot be had.

mod common;
use common::*;
use mlrl_shared::run_dir::{Manifest, RunDir, State};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

/// What the cluster script needs.
const BINARIES: [&str; 6] = [
    "/usr/sbin/munged",
    "/usr/sbin/slurmctld",
    "/usr/sbin/slurmd",
    "sbatch",
    "sinfo",
    "squeue",
];

fn on_path(bin: &str) -> bool {
    if bin.contains('/') {
        return Path::new(bin).exists();
    }
    std::env::var_os("PATH")
        .map(|p| std::env::split_paths(&p).any(|d| d.join(bin).exists()))
        .unwrap_or(false)
}

/// The running test cluster; stopped when dropped, also when the test fails.
struct Cluster {
    dir: PathBuf,
}

impl Cluster {
    fn script() -> PathBuf {
        repo().join("tests/slurm/cluster.sh")
    }

    /// Starts the daemons with their files in `dir` (after stopping any that a
    /// crashed earlier run left there).
    fn start(dir: &Path) -> Cluster {
        if dir.exists() {
            let _ = Command::new(Cluster::script())
                .arg("stop")
                .arg(dir)
                .output();
            std::fs::remove_dir_all(dir).unwrap();
        }
        let cluster = Cluster {
            dir: dir.to_path_buf(),
        };
        let out = Command::new(Cluster::script())
            .arg("start")
            .arg(dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "cluster.sh start failed:\n{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        cluster
    }

    fn conf(&self) -> PathBuf {
        self.dir.join("slurm.conf")
    }

    /// `mlrl ARGS` as a client of this cluster.
    fn mlrl(&self, args: &[&str]) -> Output {
        Command::new(env!("CARGO_BIN_EXE_mlrl"))
            .args(args)
            .env("SLURM_CONF", self.conf())
            .output()
            .unwrap()
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let out = Command::new(Cluster::script())
            .arg("stop")
            .arg(&self.dir)
            .output();
        if !matches!(&out, Ok(o) if o.status.success()) {
            eprintln!("cluster.sh stop {}: {out:?}", self.dir.display());
        }
    }
}

const SWEEP: &str = r#"
name = "slurm"
base = "CONFIGS/{run.task}.toml"
[set]
TINY
[axes]
"run.task" = ["cartpole-balance", "finger-spin", "cheetah-run"]
[slurm]
time = "00:05:00"
"#;

/// Waits until every run of the sweep is done (or `limit` passes).
fn wait_done(dir: &Path, manifest: &Manifest, limit: Duration) {
    let deadline = Instant::now() + limit;
    loop {
        let states: Vec<Option<State>> = manifest
            .runs
            .iter()
            .map(|r| r.run_dir(dir).status().ok().flatten().map(|s| s.state))
            .collect();
        if states.iter().all(|s| *s == Some(State::Done)) {
            return;
        }
        assert!(
            !states.contains(&Some(State::Failed)),
            "a run failed: {states:?}; see {}/runs/*/log.txt and slurm/",
            dir.display()
        );
        assert!(
            Instant::now() < deadline,
            "runs not done after {limit:?}: {states:?}; see {}/slurm/",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(250));
    }
}

#[test]
fn a_sweep_runs_as_a_slurm_job_array_and_resubmits_only_unfinished_runs() {
    let missing: Vec<&str> = BINARIES.iter().copied().filter(|b| !on_path(b)).collect();
    if !missing.is_empty() {
        if std::env::var("MLRL_SKIP_SLURM").as_deref() == Ok("1") {
            eprintln!("skipped (MLRL_SKIP_SLURM=1): SLURM is not installed ({missing:?})");
            return;
        }
        panic!(
            "SLURM is not installed (missing {missing:?}): run scripts/setup.sh, which installs \
             slurm-wlm and munge, or set MLRL_SKIP_SLURM=1 to skip this test"
        );
    }
    let t = Instant::now();
    let cluster = Cluster::start(&repo().join("target/test-scratch/slurm-cluster"));
    eprintln!("cluster up in {:.1} s", t.elapsed().as_secs_f64());

    let scratch = scratch("slurm-sweep");
    let file = scratch.join("sweep.toml");
    let configs = repo().join("configs").display().to_string();
    std::fs::write(
        &file,
        SWEEP
            .replace("CONFIGS", &configs)
            .replace("TINY\n", common::TINY_RUN.trim_start()),
    )
    .unwrap();
    let dir = scratch.join("out");
    let (file_s, dir_s) = (file.display().to_string(), dir.display().to_string());
    let submit = ["sweep", &file_s, "--dir", &dir_s, "--executor", "slurm"];

    let t = Instant::now();
    let out = cluster.mlrl(&submit);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let job = String::from_utf8_lossy(&out.stdout).trim().to_string();
    assert!(
        job.parse::<u64>().is_ok(),
        "stdout should be the job id: {job:?}"
    );
    let manifest = Manifest::read(&dir).unwrap();
    assert_eq!(manifest.runs.len(), 3);
    wait_done(&dir, &manifest, Duration::from_secs(180));
    eprintln!(
        "3 runs done as array {job} in {:.1} s",
        t.elapsed().as_secs_f64()
    );
    for r in &manifest.runs {
        let run = r.run_dir(&dir);
        assert_eq!(run.eval_rows().unwrap().len(), 3, "{}: eval.csv", r.name);
        // The array task's own log (SLURM writes it as the task ends).
        let log = dir.join(format!("slurm/{job}_{}.log", r.index));
        let deadline = Instant::now() + Duration::from_secs(30);
        let text = loop {
            let text = std::fs::read_to_string(&log).unwrap_or_default();
            if text.contains("done in") || Instant::now() > deadline {
                break text;
            }
            std::thread::sleep(Duration::from_millis(250));
        };
        assert!(
            text.contains(&format!("{} (run {}): done in", r.name, r.index)),
            "{}: {text:?}",
            log.display()
        );
    }

    // Nothing left: nothing submitted.
    let out = cluster.mlrl(&submit);
    assert!(out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("nothing to submit"));

    // Fake one run as interrupted: a resubmission with --wait runs it alone.
    let rerun = manifest.runs[1].run_dir(&dir);
    let interrupted = common::interrupted_status();
    rerun.write_status(&interrupted).unwrap();
    let t = Instant::now();
    let out = cluster.mlrl(&[&submit[..], &["--wait"]].concat());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    eprintln!("1 run with --wait in {:.1} s", t.elapsed().as_secs_f64());
    let script = std::fs::read_to_string(dir.join("sweep.sbatch")).unwrap();
    assert!(script.contains("\n#SBATCH --array=1\n"), "{script}");
    assert!(script.contains("\n#SBATCH --time=00:05:00\n"), "{script}");
    let s = RunDir::new(&rerun.path).status().unwrap().unwrap();
    assert_eq!((s.state, s.attempt), (State::Done, 2));
    assert!(stderr.contains("3/3 done"), "{stderr}");
    drop(cluster);
}
