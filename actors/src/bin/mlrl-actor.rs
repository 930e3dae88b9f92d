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
//! learner that is gone for `--orphan-timeout` seconds ends it as well.

use clap::Parser;
use mlrl_actors::actor::{Actor, ActorSpec};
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
    /// Exit when no weights have come for this many seconds.
    #[arg(long, default_value_t = 600)]
    orphan_timeout: u64,
}

fn main() -> ExitCode {
    let args = Args::parse();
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
    let mut actor = Actor::new(ActorSpec::from_config(&config, args.index))?;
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
                if waiting_since.elapsed() > Duration::from_secs(args.orphan_timeout) {
                    anyhow::bail!("no weights from the learner for {} s", args.orphan_timeout);
                }
                continue;
            }
            Err(e) => return Err(e.into()),
        };
        last = Some(version);
        end.publish_chunk(|header, payload| actor.collect(header, payload))?;
        waiting_since = Instant::now();
    }
}
