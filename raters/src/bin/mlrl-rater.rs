//! `mlrl-rater`: the rater processes that must not link libtorch (which is
//! why they are not part of `mlrl`; `mlrl rater ...` and `mlrl ratings ...`
//! run this binary).
//!
//! ```text
//! mlrl-rater web --segments FILE [--state-dir DIR] [--classes N] [--labels a,b,..]
//!                [--ratings-per-segment K] [--aggregate median|mean] [--bind ADDR] [--invite CODE]
//! mlrl-rater web --run-dir RUN [--bind ADDR] [--invite CODE]
//! mlrl-rater export DIR_OR_DB --format csv|jsonl [--out FILE]
//! ```
//!
//! `web` prints `listening on http://ADDR/` as its first line of standard
//! output (port 0 picks a free one), then `invite code: CODE` when signing
//! in needs one. Bad input exits with status 2 and a message naming it.

use clap::{Args, Parser, Subcommand, ValueEnum};
use mlrl_raters::export::{export, ExportFormat};
use mlrl_raters::store::Store;
use mlrl_raters::web::{self, Options, Rating};
use mlrl_shared::config::Aggregate;
use mlrl_shared::run_dir::RATINGS_DB;
use mlrl_shared::{input_error, InputError};
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "mlrl-rater",
    about = "People rate segments of a training run: the web rater and its exports."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Serve the rating page.
    Web(WebArgs),
    /// Write every individual rating out of a rating database.
    Export(ExportArgs),
}

#[derive(Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["segments", "run_dir"])))]
struct WebArgs {
    /// A segments file (JSON Lines) saved from an earlier run.
    #[arg(long, value_name = "FILE")]
    segments: Option<PathBuf>,
    /// A run directory: its config.toml's [rating], ratings.sqlite, videos/, segments.jsonl.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["state_dir", "classes", "labels", "ratings_per_segment", "aggregate"])]
    run_dir: Option<PathBuf>,
    /// Where to listen; port 0 picks a free one. Beyond loopback, signing in needs an invite code.
    #[arg(long, default_value = "127.0.0.1:8765", value_name = "ADDR")]
    bind: SocketAddr,
    /// The code people type to sign in (generated and printed when binding beyond loopback).
    #[arg(long, value_name = "CODE")]
    invite: Option<String>,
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
    let result = match cli.command {
        Command::Web(args) => run_web(args),
        Command::Export(args) => run_export(args),
    };
    if let Err(e) = result {
        eprintln!("mlrl-rater: {e:#}");
        let input = e.downcast_ref::<InputError>().is_some();
        std::process::exit(if input { 2 } else { 1 });
    }
}

fn run_web(args: WebArgs) -> anyhow::Result<()> {
    let mut opts = match (&args.segments, &args.run_dir) {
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
            Options::for_segments(file, args.state_dir.clone(), rating, args.bind)
        }
        (None, Some(run)) => Options::for_run_dir(run, args.bind)?,
        _ => unreachable!("clap requires exactly one of --segments and --run-dir"),
    };
    opts.invite = args.invite;
    let state_dir = opts.state_dir.clone();
    let running = web::start(opts)?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "listening on {}", running.url)?;
    if let Some(code) = &running.invite {
        writeln!(out, "invite code: {code}")?;
    }
    out.flush()?;
    drop(out);
    let c = running.app.store().counts()?;
    eprintln!(
        "mlrl-rater: segments: {}, waiting for ratings: {}; ratings are kept in {}; progress at {}stats",
        c.segments,
        c.waiting,
        state_dir.join(RATINGS_DB).display(),
        running.url
    );
    running.wait()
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
        Some(path) => {
            let mut buf = Vec::new();
            let n = export(&store, format, &mut buf)?;
            std::fs::write(path, buf)
                .map_err(|e| input_error!("cannot write {}: {e}", path.display()))?;
            n
        }
        None => {
            let mut out = std::io::stdout().lock();
            let n = export(&store, format, &mut out)?;
            out.flush()?;
            n
        }
    };
    eprintln!("mlrl-rater: exported {n} ratings from {}", db.display());
    Ok(())
}
