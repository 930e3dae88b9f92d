//! `mlrl`: the command-line front end. Each subcommand lives in `commands/`.
//!
//! Exit status: 0 on success, 2 for bad input (the message names the field or
//! value and what was expected), 1 for anything else. Logging:
//! `mlrl_shared::logging` (`RUST_LOG`, `-q`, `-v`).

mod commands;
mod report;
mod sweep;

use clap::{Parser, Subcommand};
use mlrl_shared::InputError;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "mlrl",
    // "0.1.0 (MuJoCo 3.17.0, libtorch 2.13.0, iceoryx2 0.10.0)": what the build used (build.rs).
    version = env!("MLRL_VERSION"),
    about = "Rating-based RL (RbRL, RbRL-KL) on DeepMind Control tasks"
)]
struct Cli {
    /// Say less: warnings and errors only (RUST_LOG=warn, for the processes
    /// this command starts too).
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    quiet: bool,
    /// Say more: -v debug, -vv trace (RUST_LOG=debug or trace). Without
    /// either flag RUST_LOG applies, `info` when it is unset.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    verbose: u8,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print a run configuration as resolved: the file with its `base` files and
    /// the --set overrides, validated, as TOML.
    Config(commands::config::Args),
    /// Replay a trace through a task and print observations and rewards as JSON
    /// (the fidelity interface against dm_control).
    Replay(commands::replay::Args),
    /// Run episodes of a task with a fixed policy and print one JSON line per episode.
    Rollout(commands::rollout::Args),
    /// List the tasks with their observation keys and action dimensions.
    Tasks,
    /// A rater that attaches to a run: `mlrl rater web --run-dir DIR` or
    /// `--segments FILE` serves the rating page (the `mlrl-rater` binary).
    Rater(commands::rater::Args),
    /// The ratings a web rater stored: `mlrl ratings export DIR --format csv|jsonl`.
    Ratings(commands::rater::Args),
    /// Segments files: `mlrl segments record --task T --count N --out FILE`.
    #[command(subcommand)]
    Segments(commands::segments::Command),
    /// Train one run into its run directory (config.toml, status.json, eval.csv).
    Train(commands::train::Args),
    /// The paper's Tables 2 and 3 and Figure 2 from a sweep's or folder's runs,
    /// beside the paper's numbers, into DIR/report (Markdown, CSV, LaTeX, SVG, PNG).
    Report(commands::report::Args),
    /// Expand a sweep file into its runs and run the unfinished ones, here or as a
    /// SLURM job array; `mlrl sweep status DIR` says where they stand.
    Sweep(commands::sweep::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let level = match (cli.quiet, cli.verbose) {
        (true, _) => Some("warn"),
        (false, 0) => None,
        (false, 1) => Some("debug"),
        (false, _) => Some("trace"),
    };
    if let Some(level) = level {
        // Before any thread starts; the learner, actors and raters inherit it.
        std::env::set_var("RUST_LOG", level);
    }
    if let Err(e) = mlrl_shared::logging::init() {
        eprintln!("mlrl: error: {e}");
        return ExitCode::from(2);
    }
    let result = match cli.command {
        Command::Config(args) => commands::config::run(args),
        Command::Replay(args) => commands::replay::run(args),
        Command::Rollout(args) => commands::rollout::run(args),
        Command::Tasks => commands::tasks(),
        Command::Train(args) => commands::train::run(args),
        Command::Rater(args) => commands::rater::exec(&[], args),
        Command::Ratings(args) => commands::rater::exec(&[], args),
        Command::Segments(command) => commands::segments::run(command),
        Command::Report(args) => commands::report::run(args),
        Command::Sweep(args) => commands::sweep::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            let input = e.downcast_ref::<InputError>().is_some();
            eprintln!("mlrl: error: {e:#}");
            ExitCode::from(if input { 2 } else { 1 })
        }
    }
}
