//! `mlrl sweep`: expand a sweep file into a sweep directory and run its
//! unfinished runs, here or as a SLURM job array (`crate::sweep` has the
//! parts).
//!
//! ```text
//! mlrl sweep configs/quick/sweep.toml                 # runs/quick, local, 1 job
//! mlrl sweep FILE --dir DIR --jobs 2                  # resume: done runs are skipped
//! mlrl sweep FILE --executor slurm [--dry-run] [--wait]
//! mlrl sweep FILE --status                            # check FILE against DIR, print counts
//! mlrl sweep status DIR                               # counts of an expanded sweep
//! ```
//!
//! Exit status: 0 when every run is done (slurm: when the array is submitted;
//! with --wait, when it ended well), 1 if a run failed (they are listed),
//! 2 for a bad sweep file or a directory expanded from a different one,
//! 130 when stopped by SIGINT, SIGTERM or SIGHUP (as an interrupted `mlrl train`).

use crate::sweep::local::{self, Finish};
use crate::sweep::plan::{self, absolute, PlannedRun};
use crate::sweep::slurm::{self, ArrayJob};
use crate::sweep::spec::Spec;
use crate::sweep::{some, status};
use anyhow::Context;
use mlrl_shared::input_error;
use mlrl_shared::run_dir::{Manifest, MANIFEST};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    action: Option<Action>,
    /// The sweep file, e.g. configs/quick/sweep.toml (src/sweep/spec.rs has the format).
    #[arg(required = true)]
    file: Option<PathBuf>,
    /// The sweep directory [default: runs/<the sweep's name>].
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Where the runs run.
    #[arg(long, value_enum, default_value = "local")]
    executor: Executor,
    /// Local executor: runs at once [default: the sweep file's [local] jobs, else 1].
    /// Each run uses about actors.processes cores: keep jobs × actors.processes
    /// within the machine's cores.
    #[arg(long)]
    jobs: Option<usize>,
    /// Expand and show what would run (local: the runs; slurm: the script, also
    /// written to DIR/sweep.sbatch), but run or submit nothing.
    #[arg(long)]
    dry_run: bool,
    /// Slurm executor: return when the array has ended (sbatch --wait).
    #[arg(long)]
    wait: bool,
    /// Check the sweep file against DIR and print where its runs stand; run nothing.
    #[arg(long)]
    status: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Executor {
    /// Child processes on this machine.
    Local,
    /// One SLURM job array (sbatch).
    Slurm,
}

#[derive(clap::Subcommand)]
enum Action {
    /// Print where an expanded sweep's runs stand: done, running, failed, pending.
    Status {
        /// The sweep directory (holding manifest.json).
        dir: PathBuf,
    },
    /// Train run INDEX of the sweep in DIR (what each SLURM array task runs).
    #[command(hide = true)]
    RunIndex { dir: PathBuf, index: usize },
}

pub fn run(args: Args) -> anyhow::Result<()> {
    match args.action {
        Some(Action::Status { dir }) => {
            let manifest = Manifest::read(&dir)?;
            print!("{}", status::report(&dir, &manifest));
            Ok(())
        }
        Some(Action::RunIndex { dir, index }) => {
            finish(slurm::run_index(&mlrl_exe()?, &dir, index)?)
        }
        None => launch(args),
    }
}

/// Expands the sweep file and hands it to the executor.
fn launch(args: Args) -> anyhow::Result<()> {
    let file = args
        .file
        .clone()
        .expect("clap requires FILE without a subcommand");
    if args.wait && args.executor != Executor::Slurm {
        return Err(input_error!("--wait is for --executor slurm").into());
    }
    if args.jobs.is_some() && args.executor != Executor::Local {
        return Err(input_error!(
            "--jobs is for --executor local; for slurm, [slurm] max_parallel limits the array"
        )
        .into());
    }
    if args.jobs == Some(0) {
        return Err(input_error!("--jobs 0: expected an integer ≥ 1").into());
    }
    let spec = Spec::load(&file)?;
    let runs = plan::plan(&spec)?;
    let dir = args
        .dir
        .clone()
        .unwrap_or_else(|| Path::new("runs").join(&spec.name));

    if args.status {
        plan::verify(&dir, &file, &runs)?;
        if dir.join(MANIFEST).exists() {
            print!("{}", status::report(&dir, &Manifest::read(&dir)?));
        } else {
            println!(
                "sweep {} ({}): not expanded yet; {} runs planned",
                spec.name,
                dir.display(),
                runs.len()
            );
        }
        return Ok(());
    }

    // One local executor per directory: lock before touching it.
    let _lock = match (args.executor, args.dry_run) {
        (Executor::Local, false) => Some(local::lock(&dir)?),
        _ => None,
    };
    let manifest = plan::prepare(&dir, &spec, &runs)?;
    let states = status::survey(&dir, &manifest);
    let todo: Vec<&PlannedRun> = runs
        .iter()
        .zip(&states)
        .filter(|(_, s)| !matches!(s, status::RunState::Done(_)))
        .map(|(r, _)| r)
        .collect();
    let todo = Todo {
        spec: &spec,
        dir: &dir,
        manifest: &manifest,
        runs: &todo,
    };
    match args.executor {
        Executor::Local => run_local(&args, &todo),
        Executor::Slurm => run_slurm(&args, &todo),
    }
}

/// An expanded sweep and its runs that are not done.
struct Todo<'a> {
    spec: &'a Spec,
    dir: &'a Path,
    manifest: &'a Manifest,
    runs: &'a [&'a PlannedRun],
}

impl Todo<'_> {
    /// The largest `actors.processes` among the runs to run: the cores one takes.
    fn max_processes(&self) -> usize {
        self.runs
            .iter()
            .map(|r| r.config.actors.processes)
            .max()
            .unwrap_or(1)
    }
}

fn run_local(args: &Args, todo: &Todo) -> anyhow::Result<()> {
    let jobs = args.jobs.or(todo.spec.local.jobs).unwrap_or(1);
    let processes = todo.max_processes();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if jobs * processes > cores {
        tracing::warn!(
            "{jobs} jobs × actors.processes {processes} = {} processes on {cores} cores: \
             the runs will slow each other down",
            jobs * processes
        );
    }
    if args.dry_run {
        for r in todo.runs {
            println!("{}\t{}", r.run.index, r.run.name);
        }
        tracing::info!(
            "sweep {}: {} of {} runs to run, {jobs} at a time (dry run: nothing started)",
            todo.spec.name,
            todo.runs.len(),
            todo.manifest.runs.len()
        );
        return Ok(());
    }
    finish(local::run(&mlrl_exe()?, todo.dir, todo.manifest, jobs)?)
}

fn run_slurm(args: &Args, todo: &Todo) -> anyhow::Result<()> {
    let total = todo.manifest.runs.len();
    if todo.runs.is_empty() {
        tracing::info!(
            "sweep {}: all {total} runs are done; nothing to submit",
            todo.spec.name
        );
        return Ok(());
    }
    let sweep_dir = absolute(todo.dir)?;
    let exe = mlrl_exe()?;
    let indices: Vec<usize> = todo.runs.iter().map(|r| r.run.index).collect();
    let job = ArrayJob {
        settings: &todo.spec.slurm,
        sweep: &todo.spec.name,
        sweep_dir: &sweep_dir,
        exe: &exe,
        indices: &indices,
        default_cpus: todo.max_processes() as u32,
    };
    let script = job.script();
    let script_path = sweep_dir.join(slurm::SCRIPT);
    std::fs::create_dir_all(sweep_dir.join(slurm::LOGS))?;
    std::fs::write(&script_path, &script)
        .with_context(|| format!("writing {}", script_path.display()))?;
    if args.dry_run {
        print!("{script}");
        tracing::info!(
            "sweep {}: {} of {total} runs in the array; wrote {} (dry run: not submitted)",
            todo.spec.name,
            todo.runs.len(),
            script_path.display()
        );
        return Ok(());
    }
    if let Some(ids) = slurm::queued(&job.job_name()) {
        if !ids.is_empty() {
            let ids: Vec<&str> = ids.iter().map(String::as_str).collect();
            anyhow::bail!(
                "jobs named {} are still queued or running ({}): submitting again would train \
                 their runs twice; wait for them or scancel them first",
                job.job_name(),
                some(&ids)
            );
        }
    }
    let ended = slurm::submit(&script_path, args.wait)?;
    if !args.wait {
        return Ok(());
    }
    eprint!("{}", status::report(todo.dir, todo.manifest));
    let counts = status::Counts::of(&status::survey(todo.dir, todo.manifest));
    if counts.done < counts.total() || !ended.success() {
        anyhow::bail!(
            "job array {}: {} of {} runs are not done (sbatch --wait: {})",
            ended.job,
            counts.total() - counts.done,
            counts.total(),
            ended.status
        );
    }
    Ok(())
}

/// The exit an executor's end calls for.
fn finish(end: Finish) -> anyhow::Result<()> {
    match end {
        Finish::Done => Ok(()),
        Finish::Failed(failed) => {
            let names: Vec<&str> = failed.iter().map(|(n, _)| n.as_str()).collect();
            anyhow::bail!(
                "{} runs failed: {} (each run's log.txt says why; rerunning the sweep retries them)",
                failed.len(),
                some(&names)
            )
        }
        Finish::Stopped(signal) => {
            tracing::info!(
                "mlrl sweep: stopped by signal {signal}; run the same command again to resume"
            );
            std::process::exit(super::train::EXIT_INTERRUPTED)
        }
    }
}

/// This binary, by absolute path: what runs each training run.
fn mlrl_exe() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("finding the mlrl binary")?;
    Ok(exe.canonicalize().unwrap_or(exe))
}
