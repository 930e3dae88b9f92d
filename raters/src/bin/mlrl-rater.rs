//! `mlrl-rater`: the rater processes that must not link libtorch (which is
//! why they are not part of `mlrl`; `mlrl rater ...` and `mlrl ratings ...`
//! run this binary).
//!
//! ```text
//! mlrl-rater web --segments FILE [--state-dir DIR] [--classes N] [--labels a,b,..]
//!                [--ratings-per-segment K] [--aggregate median|mean] [--bind ADDR] [--invite CODE]
//!                [--session-hours H] [--lease-seconds S]
//! mlrl-rater web --run-dir RUN [--bind ADDR] [--invite CODE]
//!                [--session-hours H] [--lease-seconds S]
//! mlrl-rater simulated (--segments FILE [...] | --run-dir RUN [--wait-secs S]) [--rater FILE] [--seed S] [--follow]
//! mlrl-rater export DIR_OR_DB --format csv|jsonl [--out FILE]
//! ```
//!
//! `web` prints `listening on http://ADDR/` as its first line of standard
//! output (port 0 picks a free one), then `invite code: CODE` when signing
//! in needs one. Bad input exits with status 2 and a message naming it.
//!
//! With `--run-dir` of a live training both raters attach to it
//! (`mlrl_raters::live`): `web` while it is live, `simulated` rates its
//! queries until the run's status leaves `running` (waiting up to
//! `--wait-secs` for it to start), else the run's `segments.jsonl`.

use clap::{Args, Parser, Subcommand, ValueEnum};
use mlrl_raters::ends::{Input, NothingYet, Options, Rating};
use mlrl_raters::export::{export, export_to_file, ExportFormat};
use mlrl_raters::simulated::{self, Identity, LiveEnd};
use mlrl_raters::store::Store;
use mlrl_raters::web;
use mlrl_raters::RaterConfig;
use mlrl_shared::config::{Aggregate, Config};
use mlrl_shared::run_dir::{RunDir, CONFIG, RATINGS_DB, SEGMENTS};
use mlrl_shared::{input_error, InputError};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "mlrl-rater",
    about = "Rate segments of a training run: the web rater for people, the simulated rater, exports."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the rating page.
    Web(WebArgs),
    /// Rate the segments with the simulated rater (binned true return), into
    /// the same store as the web rater.
    Simulated(SimArgs),
    /// Write every individual rating out of a rating database.
    Export(ExportArgs),
}

/// Where segments come from and how they are rated: the same for every rater.
#[derive(Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["segments", "run_dir"])))]
struct SourceArgs {
    /// A segments file (JSON Lines) saved from an earlier run.
    #[arg(long, value_name = "FILE")]
    segments: Option<PathBuf>,
    /// A run directory: its config.toml's [rating], ratings.sqlite, videos/, segments.jsonl.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["state_dir", "classes", "labels", "ratings_per_segment", "aggregate"])]
    run_dir: Option<PathBuf>,
    /// With --segments: the directory for the database, videos and metrics [default: FILE.rater].
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    /// With --segments: the number of rating classes, 2 to 10.
    #[arg(long, default_value_t = 4)]
    classes: u32,
    /// With --segments: the buttons' labels, lowest first, comma-separated.
    #[arg(long, value_delimiter = ',')]
    labels: Option<Vec<String>>,
    /// With --segments: ratings asked for each segment.
    #[arg(long, default_value_t = 1)]
    ratings_per_segment: u32,
    /// With --segments: how several ratings of one segment become one.
    #[arg(long, value_enum, default_value_t = How::Median)]
    aggregate: How,
}

#[derive(Args)]
struct WebArgs {
    #[command(flatten)]
    source: SourceArgs,
    /// Where to listen; port 0 picks a free one. Beyond loopback, signing in needs an invite code.
    #[arg(long, default_value = "127.0.0.1:8765", value_name = "ADDR")]
    bind: SocketAddr,
    /// The code people type to sign in (generated and printed when binding beyond loopback).
    #[arg(long, value_name = "CODE")]
    invite: Option<String>,
    /// How long a sign-in lasts, in hours (signing out ends it sooner).
    #[arg(long, default_value_t = 720.0, value_name = "HOURS")]
    session_hours: f64,
    /// How long a clip stays with the person shown it before others may get it, in seconds.
    #[arg(long, default_value_t = 180, value_name = "SECONDS")]
    lease_seconds: u64,
}

#[derive(Args)]
struct SimArgs {
    #[command(flatten)]
    source: SourceArgs,
    /// The simulated rater's settings (a TOML RaterConfig: classes, range,
    /// rationality, mistake, ...) [default: with --run-dir the run's
    /// `[simulated_rater]` table, else RbRL's noiseless equal-width bins].
    #[arg(long, value_name = "FILE")]
    rater: Option<PathBuf>,
    /// The seed of its draws [default: the run's run.seed, or 0 with --segments].
    #[arg(long)]
    seed: Option<u64>,
    /// Its id among simulated raters (its own stream of draws).
    #[arg(long, default_value_t = 0)]
    id: u32,
    /// Its name in the store.
    #[arg(long, default_value = "simulated")]
    name: String,
    /// Keep rating segments appended to the file instead of exiting when done.
    #[arg(long)]
    follow: bool,
    /// With --run-dir: how long to wait for its training to be live.
    #[arg(long, default_value_t = 60.0, value_name = "S")]
    wait_secs: f64,
}

#[derive(Clone, Copy, ValueEnum)]
enum How {
    Median,
    Mean,
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Csv,
    Jsonl,
}

#[derive(Args)]
struct ExportArgs {
    /// A run or state directory (holding ratings.sqlite), or the database file.
    #[arg(value_name = "DIR_OR_DB")]
    from: PathBuf,
    #[arg(long, value_enum)]
    format: Format,
    /// Write here instead of standard output.
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = mlrl_shared::logging::init() {
        eprintln!("mlrl-rater: {e}");
        std::process::exit(2);
    }
    let result = match cli.command {
        Command::Web(args) => run_web(args),
        Command::Simulated(args) => run_simulated(args),
        Command::Export(args) => run_export(args),
    };
    if let Err(e) = result {
        eprintln!("mlrl-rater: {e:#}");
        let input = e.downcast_ref::<InputError>().is_some();
        std::process::exit(if input { 2 } else { 1 });
    }
}

/// What `--segments ...` or `--run-dir` names.
fn input(args: &SourceArgs) -> anyhow::Result<Input> {
    match (&args.segments, &args.run_dir) {
        (Some(file), None) => {
            let how = match args.aggregate {
                How::Median => Aggregate::Median,
                How::Mean => Aggregate::Mean,
            };
            let rating = Rating::new(
                args.classes,
                args.labels.clone(),
                args.ratings_per_segment,
                how,
            )?;
            Ok(Input::Segments {
                file: file.clone(),
                state_dir: args.state_dir.clone(),
                rating,
            })
        }
        (None, Some(run)) => Ok(Input::RunDir(run.clone())),
        _ => unreachable!("clap requires exactly one of --segments and --run-dir"),
    }
}

fn run_web(args: WebArgs) -> anyhow::Result<()> {
    let rater = Options::resolve(&input(&args.source)?, NothingYet::Refuse)?;
    let mut opts = web::Options::new(rater, args.bind);
    opts.invite = args.invite;
    if !(args.session_hours.is_finite()
        && args.session_hours > 0.0
        && args.session_hours <= 87_600.0)
    {
        return Err(mlrl_shared::input_error!(
            "--session-hours {}: expected a number of hours above 0, at most 87600",
            args.session_hours
        )
        .into());
    }
    opts.session_ttl = std::time::Duration::from_secs_f64(args.session_hours * 3600.0);
    opts.lease = std::time::Duration::from_secs(args.lease_seconds.clamp(1, 86_400));
    let state_dir = opts.rater.state_dir.clone();
    let running = web::start(opts)?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "listening on {}", running.url)?;
    if let Some(code) = &running.invite {
        writeln!(out, "invite code: {code}")?;
    }
    out.flush()?;
    drop(out);
    let c = running.app.store().counts()?;
    tracing::info!(
        "mlrl-rater: segments: {}, waiting for ratings: {}; ratings are kept in {}; progress at {}stats",
        c.segments,
        c.waiting,
        state_dir.join(RATINGS_DB).display(),
        running.url
    );
    running.wait()
}

fn run_simulated(args: SimArgs) -> anyhow::Result<()> {
    let mut opts = Options::resolve(&input(&args.source)?, NothingYet::Wait)?;
    opts.follow = args.follow;
    let run_config = match &args.source.run_dir {
        Some(run) => Some(Config::load(run.join(CONFIG), &[])?),
        None => None,
    };
    let config = match (&args.rater, &run_config) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| input_error!("cannot read {}: {e}", path.display()))?;
            let config: RaterConfig = mlrl_shared::config::from_toml(&text)
                .map_err(|e| input_error!("{}: {e}", path.display()))?;
            config
        }
        // The run's own noise models (validated when the run was configured).
        (None, Some(run)) => run.simulated_rater.for_run(run.rating.classes),
        (None, None) => RaterConfig::new(opts.rating.classes),
    };
    let seed = match (args.seed, &run_config) {
        (Some(s), _) => s,
        (None, Some(run)) => run.run.seed,
        (None, None) => 0,
    };
    let who = Identity {
        name: args.name,
        seed,
        id: args.id,
    };
    if let Some(run) = &args.source.run_dir {
        if !(args.wait_secs.is_finite() && args.wait_secs >= 0.0) {
            return Err(
                input_error!("--wait-secs {}: expected seconds ≥ 0", args.wait_secs).into(),
            );
        }
        let stop = simulated::stop_on_signals()?;
        let wait = Duration::from_secs_f64(args.wait_secs);
        let every = Duration::from_millis(50);
        let (tally, end) = simulated::run_live(&opts, config.clone(), &who, wait, every, &stop)?;
        match end {
            LiveEnd::NotLive if run.join(SEGMENTS).is_file() => {
                tracing::info!(
                    "mlrl-rater: no live training of {}: rating its {SEGMENTS}",
                    run.display()
                );
                // The file loop does not look at the flag: signals end it at once.
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
            }
            LiveEnd::NotLive => {
                let state = match RunDir::new(run).status()? {
                    Some(s) => format!("its status is {:?}", s.state).to_lowercase(),
                    None => "it has no status.json".into(),
                };
                return Err(anyhow::anyhow!(
                    "no live training of {} within {} s ({state}) and no {SEGMENTS}: nothing to rate",
                    run.display(),
                    args.wait_secs
                ));
            }
            LiveEnd::RunEnded(_) | LiveEnd::Stopped => {
                println!(
                    "{}: rated {} segments, skipped {}; ratings in {} ({})",
                    who.name,
                    tally.rated,
                    tally.skipped,
                    opts.state_dir.join(RATINGS_DB).display(),
                    match end {
                        LiveEnd::Stopped => "stopped by a signal",
                        _ => "the run ended",
                    }
                );
                return Ok(());
            }
        }
    }
    let tally = simulated::run(&opts, config, &who, Duration::from_secs(1))?;
    println!(
        "{}: rated {} segments, skipped {}; ratings in {}",
        who.name,
        tally.rated,
        tally.skipped,
        opts.state_dir.join(RATINGS_DB).display()
    );
    Ok(())
}

fn run_export(args: ExportArgs) -> anyhow::Result<()> {
    let db = if args.from.is_dir() {
        args.from.join(RATINGS_DB)
    } else {
        args.from.clone()
    };
    if !db.is_file() {
        return Err(input_error!("no rating database at {}", db.display()).into());
    }
    let store = Store::open(&db, Aggregate::Median)
        .map_err(|e| input_error!("{}: not a rating database ({e})", db.display()))?;
    let format = match args.format {
        Format::Csv => ExportFormat::Csv,
        Format::Jsonl => ExportFormat::Jsonl,
    };
    let n = match &args.out {
        Some(path) => export_to_file(&store, format, path)
            .map_err(|e| input_error!("cannot export to {}: {e}", path.display()))?,
        None => {
            let mut out = std::io::stdout().lock();
            let n = export(&store, format, &mut out)?;
            out.flush()?;
            n
        }
    };
    tracing::info!("mlrl-rater: exported {n} ratings from {}", db.display());
    Ok(())
}
