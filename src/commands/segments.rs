//! `mlrl segments record`: segments of a fixed policy saved as a segments
//! file (`mlrl_shared::segments_file`), for the web rater's offline mode
//! (`mlrl rater web --segments FILE`) and for trying the page without a run.

use mlrl_actors::record::{record_segments, RecordPolicy};
use mlrl_actors::EnvError;
use mlrl_shared::{input_error, segments_file};
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum Command {
    /// Record segments of a fixed policy into a segments file (JSON Lines).
    Record(RecordArgs),
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Policy {
    /// Actions uniform in the task's action bounds.
    Random,
    /// All-zero actions.
    Zero,
}

#[derive(clap::Args)]
pub struct RecordArgs {
    /// Task name (see `mlrl tasks`).
    #[arg(long)]
    task: String,
    #[arg(long, value_enum, default_value = "random")]
    policy: Policy,
    /// How many segments.
    #[arg(long, default_value_t = 20)]
    count: usize,
    /// Steps per segment.
    #[arg(long, default_value_t = 50)]
    steps: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// The segments file to write.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(command: Command) -> anyhow::Result<()> {
    let Command::Record(args) = command;
    if !(1..=10_000).contains(&args.count) {
        return Err(input_error!("--count {}: expected 1 to 10000", args.count).into());
    }
    if !(1..=1000).contains(&args.steps) {
        return Err(input_error!(
            "--steps {}: expected 1 to 1000 (an episode's length)",
            args.steps
        )
        .into());
    }
    let policy = match args.policy {
        Policy::Random => RecordPolicy::Random,
        Policy::Zero => RecordPolicy::Zero,
    };
    let segments = record_segments(&args.task, policy, args.count, args.steps, args.seed).map_err(
        |e| match e {
            EnvError::UnknownTask(_) => anyhow::Error::new(mlrl_shared::InputError(e.to_string())),
            other => anyhow::Error::new(other),
        },
    )?;
    segments_file::write(&args.out, &segments)
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", args.out.display()))?;
    println!(
        "{} segments of {} steps of {} in {}",
        segments.len(),
        args.steps,
        args.task,
        args.out.display()
    );
    Ok(())
}
