//! `mlrl-actor --run-dir DIR --index K`: one rollout actor process of a run,
//! started by the learner (`mlrl-learner`), never by hand.
//!
//! It builds actor K of the run's config (`actors.envs_per_process`
//! environments of `run.task`), opens the run's iceoryx2 services
//! (`mlrl_transport`) and loops: wait for policy weights newer than the last
//! (an event wakes it), load them, step every environment
//! `ppo.steps_per_env` times writing the chunk in place into a loaned
//! shared-memory sample, publish it. Weights flagged `stop` end it cleanly.
//! It never loads libtorch. If the learner dies, the kernel kills this
//! process too (PR_SET_PDEATHSIG, set by the learner at spawn), and a
//! parent that is no longer the learner that started it ends it as well.
//!
//! Checkpoints: as each rollout starts, the actor writes its snapshot
//! ([`ActorSnapshot`]: environments, generators, sequence) to
//! `checkpoints/actors/actor-K.bin` in the run directory (atomically, a few
//! kB), which the learner copies into a checkpoint; `--restore FILE` starts
//! from one. SIGINT is ignored: a Ctrl-C reaches the whole process group, and
//! the learner, which stops the actors itself, must first take its
//! checkpoint from their snapshots.

use clap::Parser;
use mlrl_actors::actor::{Actor, ActorSnapshot, ActorSpec};
use mlrl_shared::config::Config;
use mlrl_shared::run_dir::{self, RunDir};
use mlrl_transport::{ActorEnd, ChunkSink, ServiceNames, TransportError, WeightsSource};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(name = "mlrl-actor", about = "A rollout actor process of an mlrl run")]
struct Args {
    /// The run directory (its config.toml; its services).
    #[arg(long)]
    run_dir: PathBuf,
    /// This actor's index, 0..actors.processes.
    #[arg(long)]
    index: u32,
    /// Exit when no weights have come for this many seconds (0: never). The
    /// learner's death ends the actor at once (PR_SET_PDEATHSIG, and a check
    /// of the parent at every wait), so there is no timeout by default: a
    /// learner may rightly send nothing for hours (an update niced on a busy
    /// machine, people rating a round).
    #[arg(long, default_value_t = 0)]
    orphan_timeout: u64,
    /// Start from this snapshot (a checkpoint's copy of `actor-K.bin`).
    #[arg(long)]
    restore: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if let Err(e) = mlrl_shared::logging::init() {
        eprintln!("mlrl-actor {}: error: {e}", args.index);
        return ExitCode::from(2);
    }
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("mlrl-actor {}: error: {e:#}", args.index);
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> anyhow::Result<()> {
    let run = RunDir::new(&args.run_dir);
    let config = Config::load(run.file(run_dir::CONFIG), &[])?;
    anyhow::ensure!(
        (args.index as usize) < config.actors.processes,
        "--index {} but the run has actors.processes = {}",
        args.index,
        config.actors.processes
    );
    // SAFETY: getppid has no preconditions.
    let parent = unsafe { libc::getppid() };
    // SAFETY: setting a signal's disposition to ignore has no preconditions.
    unsafe { libc::signal(libc::SIGINT, libc::SIG_IGN) };
    let mut actor = Actor::new(ActorSpec::from_config(&config, args.index))?;
    if let Some(file) = &args.restore {
        let bytes = std::fs::read(file)
            .map_err(|e| anyhow::anyhow!("--restore {}: {e}", file.display()))?;
        ActorSnapshot::from_bytes(&bytes)
            .and_then(|snap| actor.restore(&snap))
            .map_err(|e| anyhow::anyhow!("--restore {}: {e}", file.display()))?;
    }
    let snapshot_path = run.actor_snapshot(args.index as usize);
    if let Some(dir) = snapshot_path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    let (policy_len, value_len) = actor.num_params();
    let names = ServiceNames::for_run(&run.path)?;
    let mut end = ActorEnd::open(
        &names,
        args.index,
        actor.layout().len(),
        policy_len + value_len,
    )?;
    let mut last: Option<u64> = None;
    let mut waiting_since = Instant::now();
    loop {
        let got = end.wait_weights(last, Duration::from_millis(500), |h, w| {
            if h.stop != 0 {
                return Ok(None);
            }
            let (policy, value) = w.split_at(h.policy_len as usize);
            actor
                .load_weights(h.version, policy, value)
                .map_err(|e| anyhow::anyhow!("weights of version {}: {e}", h.version))?;
            Ok::<_, anyhow::Error>(Some(h.version))
        });
        let version = match got {
            Ok(Ok(Some(v))) => v,
            Ok(Ok(None)) => return Ok(()), // stop
            Ok(Err(e)) => return Err(e),
            Err(TransportError::Timeout) => {
                // SAFETY: getppid has no preconditions.
                if unsafe { libc::getppid() } != parent {
                    anyhow::bail!("the learner (pid {parent}) is gone");
                }
                if args.orphan_timeout > 0
                    && waiting_since.elapsed() > Duration::from_secs(args.orphan_timeout)
                {
                    anyhow::bail!("no weights from the learner for {} s", args.orphan_timeout);
                }
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        last = Some(version);
        write_snapshot(&snapshot_path, &actor.snapshot())?;
        end.publish_chunk(|header, payload| actor.collect(header, payload))?;
        waiting_since = Instant::now();
    }
}

/// Replaces the snapshot file atomically (temporary file, rename), without
/// fsync: the learner syncs the copy it puts in a checkpoint.
fn write_snapshot(path: &std::path::Path, snap: &ActorSnapshot) -> anyhow::Result<()> {
    let tmp = path.with_extension("bin.tmp");
    std::fs::write(&tmp, snap.to_bytes())
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| anyhow::anyhow!("writing the actor snapshot {}: {e}", path.display()))
}
