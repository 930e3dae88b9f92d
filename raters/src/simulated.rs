//! The simulated rater as a process, `mlrl-rater simulated`: it attaches to
//! a run directory or a segments file exactly as the web rater does — the
//! same [`QuerySource`](crate::web::source::QuerySource), the same store
//! (`ratings.sqlite`), signed in as one more rater — and rates each segment
//! with [`SimulatedRater`] from its true rewards.
//!
//! So simulated and human ratings of the same segments sit side by side in
//! one store: with `ratings_per_segment` ≥ 2 they are aggregated together,
//! and Krippendorff's α on the web rater's stats page measures how well
//! people agree with the simulated rater's bins. Without `--follow` it rates
//! every segment open to it and exits; with it, it goes on rating segments
//! appended to the file.
//!
//! Live ([`run_live`]): with `--run-dir` of a training that is running, it
//! attaches to the run's rating services (the queries with true rewards,
//! [`crate::live`]), rates each query as it arrives and delivers the
//! aggregates to the learner until the run's status leaves `running` or a
//! signal stops it. Killed and restarted at any time, it loses nothing and
//! applies nothing twice: what is in the store is sent again until acked.
//!
//! Determinism: segments are rated in the store's queue order with the
//! generator `seeding::rng(seed, Purpose::Rater(id))`, so the same segments,
//! config and seed give the same classes.

use crate::live::{Link, RunState};
use crate::store::{Store, StoreError};
use crate::web::app::add_to_store;
use crate::web::source::QuerySource;
use crate::web::source::RatingSink;
use crate::web::Options;
use crate::{RaterConfig, SimulatedRater};
use mlrl_shared::run_dir::RATINGS_DB;
use mlrl_shared::segments_file::SegmentRecord;
use mlrl_shared::{input_error, InputError};
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Who the simulated rater is.
#[derive(Debug, Clone, PartialEq)]
pub struct Identity {
    /// The rater's name in the store.
    pub name: String,
    /// The seed its generator derives from (a run's `run.seed`).
    pub seed: u64,
    /// Its id among simulated raters: `Purpose::Rater(id)`.
    pub id: u32,
}

/// What one pass rated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tally {
    pub rated: usize,
    pub skipped: usize,
}

/// Rates every segment of `opts.segments` open to this rater; with
/// `opts.follow`, keeps polling the file every `every` and never returns.
/// `config.classes` must equal `opts.rating.classes`.
pub fn run(
    opts: &Options,
    config: RaterConfig,
    who: &Identity,
    every: Duration,
) -> anyhow::Result<Tally> {
    if config.classes != opts.rating.classes {
        return Err(input_error!(
            "rater.classes = {}: expected the run's {} rating classes",
            config.classes,
            opts.rating.classes
        )
        .into());
    }
    let mut rater = SimulatedRater::new(config, who.seed, who.id)?;
    let (mut source, first, store) = opts.open()?;
    let (me, _token) = store.sign_in(&who.name).map_err(invalid_as_input)?;
    let mut known: HashMap<String, SegmentRecord> = HashMap::new();
    let mut tally = Tally::default();
    let add = |store: &Store, segs: Vec<SegmentRecord>, known: &mut HashMap<_, _>| {
        add_to_store(
            store,
            &segs,
            opts.rating.classes,
            opts.rating.ratings_per_segment,
        )?;
        known.extend(segs.into_iter().map(|s| (s.id.clone(), s)));
        anyhow::Ok(())
    };
    add(&store, first, &mut known)?;
    loop {
        while let Some(meta) = store.next_for(me.id)? {
            // Segments added by another process (not in this file) cannot be
            // rated from their rewards here: pass over them.
            let Some(seg) = known.get(&meta.id) else {
                store.skip(me.id, &meta.id)?;
                continue;
            };
            match rater.rate(&seg.rewards) {
                Some(class) => match store.rate(me.id, &meta.id, class) {
                    Ok(_) => tally.rated += 1,
                    // Others completed it first: nothing to add.
                    Err(StoreError::Invalid(_)) => store.skip(me.id, &meta.id)?,
                    Err(e) => return Err(e.into()),
                },
                None => {
                    store.skip(me.id, &meta.id)?;
                    tally.skipped += 1;
                }
            }
        }
        if !opts.follow {
            return Ok(tally);
        }
        std::thread::sleep(every);
        match source.poll() {
            Ok(new) => add(&store, new, &mut known)?,
            Err(e) => eprintln!("mlrl-rater: {e} (keeping the segments read before)"),
        }
    }
}

/// How long a stopping live rater waits for the acks of its last delivery.
const LAST_ACKS: Duration = Duration::from_secs(1);

/// A flag that SIGINT and SIGTERM set. A signal that finds it set already
/// (a second Ctrl-C; or set by the caller to give the signals back, e.g.
/// before a loop that never looks at it) exits the process with status 1.
pub fn stop_on_signals() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 1, Arc::clone(&stop))?;
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    Ok(stop)
}

/// How the live rater ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LiveEnd {
    /// The run's status left `running` (the state it took).
    RunEnded(mlrl_shared::run_dir::State),
    /// A signal (`stop`).
    Stopped,
    /// The training was never live within the wait (or the run had ended
    /// before it was): nothing was rated.
    NotLive,
}

/// Rates the live training of `run_dir` (see the module doc): waits up to
/// `wait` for it to be live while the run is running or has no status,
/// then rates every query and delivers, polling every `every`, until the
/// status leaves `running` or `stop` is set. `opts` are the run's
/// ([`crate::live::run_options`]).
pub fn run_live(
    opts: &Options,
    config: RaterConfig,
    who: &Identity,
    wait: Duration,
    every: Duration,
    stop: &AtomicBool,
) -> anyhow::Result<(Tally, LiveEnd)> {
    if config.classes != opts.rating.classes {
        return Err(input_error!(
            "rater.classes = {}: expected the run's {} rating classes",
            config.classes,
            opts.rating.classes
        )
        .into());
    }
    let mut rater = SimulatedRater::new(config, who.seed, who.id)?;
    let run_dir = &opts.state_dir;
    let node = format!("mlrl-rater-simulated-{}", who.id);
    let mut link = Link::new(run_dir, true, &node).with_classes(opts.rating.classes);
    let mut tally = Tally::default();
    let started = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok((tally, LiveEnd::Stopped));
        }
        match link.update()? {
            RunState::Attached => break,
            RunState::Ended(_) => return Ok((tally, LiveEnd::NotLive)),
            RunState::Waiting if started.elapsed() >= wait => return Ok((tally, LiveEnd::NotLive)),
            RunState::Waiting => std::thread::sleep(every.min(crate::live::CHECK_EVERY)),
        }
    }
    std::fs::create_dir_all(run_dir)?;
    let store = Store::open(&run_dir.join(RATINGS_DB), opts.rating.aggregate)?;
    let (me, _token) = store.sign_in(&who.name).map_err(invalid_as_input)?;
    let mut known: HashMap<String, SegmentRecord> = HashMap::new();
    // Open segments this process has no rewards for (from an earlier run
    // of it, or the web rater): passed over until their query comes again.
    let mut unknown: Vec<String> = Vec::new();
    loop {
        let state = link.update()?;
        let end = match state {
            RunState::Ended(s) => Some(LiveEnd::RunEnded(s)),
            _ if stop.load(Ordering::Relaxed) => Some(LiveEnd::Stopped),
            _ => None,
        };
        let Some((queries, sink)) = link.ends() else {
            // Detached (another attempt of the run): wait to attach again.
            if let Some(end) = end {
                return Ok((tally, end));
            }
            std::thread::sleep(every);
            continue;
        };
        match crate::web::source::QuerySource::poll(queries) {
            Ok(new) if !new.is_empty() => {
                add_to_store(
                    &store,
                    &new,
                    opts.rating.classes,
                    opts.rating.ratings_per_segment,
                )?;
                known.extend(new.into_iter().map(|s| (s.id.clone(), s)));
                unknown.clear();
            }
            Ok(_) => {}
            Err(e) => eprintln!("mlrl-rater: {e}"),
        }
        rate_open(
            &store,
            me.id,
            &mut rater,
            &mut known,
            &mut unknown,
            &mut tally,
        )?;
        deliver(&store, sink)?;
        if let Some(end) = end {
            if end != LiveEnd::Stopped {
                let deadline = Instant::now() + LAST_ACKS;
                while !store.undelivered(1)?.is_empty() && Instant::now() < deadline {
                    std::thread::sleep(every);
                    deliver(&store, sink)?;
                }
            }
            return Ok((tally, end));
        }
        std::thread::sleep(every);
    }
}

/// Rates every open segment it has the rewards of, in queue order.
fn rate_open(
    store: &Store,
    me: i64,
    rater: &mut SimulatedRater,
    known: &mut HashMap<String, SegmentRecord>,
    unknown: &mut Vec<String>,
    tally: &mut Tally,
) -> anyhow::Result<()> {
    while let Some(meta) = store.next_for_excluding(me, unknown)? {
        let Some(seg) = known.remove(&meta.id) else {
            unknown.push(meta.id);
            continue;
        };
        match rater.rate(&seg.rewards) {
            Some(class) => match store.rate(me, &meta.id, class) {
                Ok(_) => tally.rated += 1,
                Err(StoreError::Invalid(_)) => store.skip(me, &meta.id)?,
                Err(e) => return Err(e.into()),
            },
            None => {
                store.skip(me, &meta.id)?;
                tally.skipped += 1;
            }
        }
    }
    Ok(())
}

/// Sends the store's unacked aggregates and records the learner's ack.
fn deliver(store: &Store, sink: &mut dyn RatingSink) -> anyhow::Result<()> {
    let batch = store.undelivered(1000)?;
    if !batch.is_empty() {
        if let Some(seq) = sink.deliver(&batch)? {
            store.ack(seq)?;
        }
    }
    Ok(())
}

fn invalid_as_input(e: StoreError) -> anyhow::Error {
    match e {
        StoreError::Invalid(m) => InputError(m).into(),
        other => other.into(),
    }
}
