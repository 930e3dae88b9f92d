//! `mlrl-learner --run-dir DIR`: the learner process of one run, started by
//! `mlrl train` for `run.algorithm` = `ppo`, `rbrl` or `rbrl-kl` (the `mlrl`
//! binary does not link libtorch; this one does).
//!
//! It trains the run's `config.toml` (`mlrl_learner::engine`), starting the
//! actor processes itself, and ends the run's `status.json` as `done`,
//! `interrupted` (SIGINT or SIGTERM: the actors are stopped and the run's
//! shared memory removed) or `failed` with the reason. Exit status: 0 done,
//! 2 bad input, 3 interrupted, 1 failed.

use clap::Parser;
use mlrl_learner::engine::{self, Outcome};
use mlrl_shared::config::Config;
use mlrl_shared::run_dir::{self, now_unix, RunDir, State, Status};
use mlrl_shared::InputError;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Exit status of an interrupted run.
pub const EXIT_INTERRUPTED: u8 = 3;

#[derive(Parser)]
#[command(
    name = "mlrl-learner",
    version,
    about = "The learner process of an mlrl run"
)]
struct Args {
    /// The run directory, prepared by `mlrl train` (config.toml, status.json).
    #[arg(long)]
    run_dir: PathBuf,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = mlrl_shared::logging::init() {
        eprintln!("mlrl-learner: error: {e}");
        return ExitCode::from(2);
    }
    let stop = Arc::new(AtomicBool::new(false));
    for signal in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(signal, Arc::clone(&stop)) {
            eprintln!("mlrl-learner: error: cannot handle signal {signal}: {e}");
            return ExitCode::FAILURE;
        }
    }
    let run = RunDir::new(&args.run_dir);
    let result = Config::load(run.file(run_dir::CONFIG), &[])
        .map_err(anyhow::Error::from)
        .and_then(|config| engine::train(&run, &config, &stop));
    let previous = run.status().ok().flatten();
    let mut status = Status {
        state: State::Failed,
        started_unix: previous.as_ref().map_or_else(now_unix, |s| s.started_unix),
        finished_unix: Some(now_unix()),
        error: None,
        attempt: previous.as_ref().map_or(1, |s| s.attempt),
    };
    let code = match &result {
        Ok(Outcome::Done) => {
            status.state = State::Done;
            ExitCode::SUCCESS
        }
        Ok(Outcome::Interrupted) => {
            status.state = State::Interrupted;
            tracing::info!(
                "mlrl-learner: interrupted; mlrl train --run-dir {} resumes it from its last checkpoint",
                run.path.display()
            );
            ExitCode::from(EXIT_INTERRUPTED)
        }
        Err(e) => {
            status.error = Some(format!("{e:#}"));
            eprintln!("mlrl-learner: error: {e:#}");
            if e.downcast_ref::<InputError>().is_some() {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    };
    if let Err(e) = run.write_status(&status) {
        eprintln!(
            "mlrl-learner: error: writing {}: {e}",
            run.file(run_dir::STATUS).display()
        );
        return ExitCode::FAILURE;
    }
    code
}
