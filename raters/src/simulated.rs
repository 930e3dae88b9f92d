//! The simulated rater as a process, `mlrl-rater simulated`: it attaches to
//! a run directory or a segments file exactly as the web rater does — the
//! same ends ([`crate::ends`]: a [`QuerySource`], a [`RatingSink`]), the
//! same store (`ratings.sqlite`), signed in as one more rater — and rates
//! each segment with [`SimulatedRater`] from its true rewards.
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
//! Both modes are one loop (`rate_until_end`): each round its feed (the
//! file, `FileFeed`; or the live link, `LiveFeed`) gives the new segments
//! and the sink, the rater rates every open segment it has the rewards of
//! (`Session::rate_open`), the aggregates are delivered through
//! [`ends::deliver`], and the feed says when it is over.
//!
//! Determinism: segments are rated in the store's queue order with the
//! generator `seeding::rng(seed, Purpose::Rater(id))`, so the same segments,
//! config and seed give the same classes.

use crate::ends::{self, NoLearner, Options, QuerySource, RatingSink, SegmentsFile};
use crate::live::{Link, RunState};
use crate::store::{Store, StoreError};
use crate::{RaterConfig, SimulatedRater};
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
    check_classes(&config, opts)?;
    let rater = SimulatedRater::new(config, who.seed, who.id)?;
    let (source, first, store) = opts.open()?;
    // Segments added by another process (not in this file) cannot be rated
    // from their rewards here: skipped.
    let mut session = Session::sign_in(store, who, rater, opts, Strangers::Skip)?;
    let mut feed = FileFeed {
        source,
        first: Some(first),
        follow: opts.follow,
        sink: NoLearner,
    };
    rate_until_end(&mut session, &mut feed, every)?;
    Ok(session.tally)
}

fn check_classes(config: &RaterConfig, opts: &Options) -> Result<(), InputError> {
    if config.classes != opts.rating.classes {
        return Err(input_error!(
            "rater.classes = {}: expected the run's {} rating classes",
            config.classes,
            opts.rating.classes
        ));
    }
    Ok(())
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

/// Rates the live training of `opts.run` (see the module doc): waits up to
/// `wait` for it to be live while the run is running or has no status,
/// then rates every query and delivers, polling every `every`, until the
/// status leaves `running` or `stop` is set. `opts` are the run's
/// ([`Options::resolve`] of `--run-dir`).
pub fn run_live(
    opts: &Options,
    config: RaterConfig,
    who: &Identity,
    wait: Duration,
    every: Duration,
    stop: &AtomicBool,
) -> anyhow::Result<(Tally, LiveEnd)> {
    check_classes(&config, opts)?;
    let rater = SimulatedRater::new(config, who.seed, who.id)?;
    let Some(run_dir) = &opts.run else {
        return Err(input_error!("the live simulated rater needs a run directory").into());
    };
    let node = format!("mlrl-rater-simulated-{}", who.id);
    let mut link = Link::new(run_dir, true, &node).with_classes(opts.rating.classes);
    let started = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok((Tally::default(), LiveEnd::Stopped));
        }
        match link.update()? {
            RunState::Attached => break,
            RunState::Ended(_) => return Ok((Tally::default(), LiveEnd::NotLive)),
            RunState::Waiting if started.elapsed() >= wait => {
                return Ok((Tally::default(), LiveEnd::NotLive))
            }
            RunState::Waiting => std::thread::sleep(every.min(crate::live::CHECK_EVERY)),
        }
    }
    let store = opts.open_store()?;
    // Open segments this process has no rewards for (from an earlier run
    // of it, or the web rater): passed over until their query comes again.
    let mut session = Session::sign_in(store, who, rater, opts, Strangers::PassOver)?;
    let mut feed = LiveFeed { link, stop };
    let end = match rate_until_end(&mut session, &mut feed, every)? {
        End::Live(end) => end,
        End::Done => unreachable!("a live feed ends with the run or a signal"),
    };
    Ok((session.tally, end))
}

/// How a rating loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum End {
    /// A file read once: every segment in it open to the rater was rated.
    Done,
    /// The live run ended, or a signal.
    Live(LiveEnd),
}

/// One round of a feed.
enum Round<'a> {
    /// Nothing attached to rate from (a live run detached); `Some` ends the
    /// loop.
    Idle(Option<End>),
    /// The segments that arrived, the sink for the aggregates, and `Some`
    /// in the last round.
    Work {
        new: Vec<SegmentRecord>,
        sink: &'a mut dyn RatingSink,
        end: Option<End>,
    },
}

/// Where the loop's segments come from and its aggregates go, and when it
/// ends.
trait Feed {
    fn round(&mut self) -> anyhow::Result<Round<'_>>;
}

/// A segments file: its segments first, then (following) what is
/// appended; no learner.
struct FileFeed {
    source: SegmentsFile,
    first: Option<Vec<SegmentRecord>>,
    follow: bool,
    sink: NoLearner,
}

impl Feed for FileFeed {
    fn round(&mut self) -> anyhow::Result<Round<'_>> {
        let new = match self.first.take() {
            Some(first) => first,
            None => self.source.poll().unwrap_or_else(|e| {
                tracing::warn!("mlrl-rater: {e} (keeping the segments read before)");
                Vec::new()
            }),
        };
        Ok(Round::Work {
            new,
            sink: &mut self.sink,
            end: (!self.follow).then_some(End::Done),
        })
    }
}

/// The live run's queries (with true rewards) and its learner, through a
/// [`Link`]; ends when the run's status leaves `running` or `stop` is set.
struct LiveFeed<'s> {
    link: Link,
    stop: &'s AtomicBool,
}

impl Feed for LiveFeed<'_> {
    fn round(&mut self) -> anyhow::Result<Round<'_>> {
        let end = match self.link.update()? {
            RunState::Ended(s) => Some(End::Live(LiveEnd::RunEnded(s))),
            _ if self.stop.load(Ordering::Relaxed) => Some(End::Live(LiveEnd::Stopped)),
            _ => None,
        };
        // Detached (another attempt of the run): wait to attach again.
        let Some((queries, sink)) = self.link.ends() else {
            return Ok(Round::Idle(end));
        };
        let new = queries.poll().unwrap_or_else(|e| {
            tracing::warn!("mlrl-rater: {e}");
            Vec::new()
        });
        Ok(Round::Work { new, sink, end })
    }
}

/// The one rating loop of both modes: each round, the feed's new segments
/// into the store, every open segment rated, the aggregates delivered;
/// after the last round of a run that ended, up to [`LAST_ACKS`] for the
/// learner to ack what was sent.
fn rate_until_end(
    session: &mut Session,
    feed: &mut dyn Feed,
    every: Duration,
) -> anyhow::Result<End> {
    loop {
        match feed.round()? {
            Round::Idle(Some(end)) => return Ok(end),
            Round::Idle(None) => {}
            Round::Work { new, sink, end } => {
                session.add(new)?;
                session.rate_open()?;
                ends::deliver(&session.store, sink)?;
                if let Some(end) = end {
                    if matches!(end, End::Live(LiveEnd::RunEnded(_))) {
                        let deadline = Instant::now() + LAST_ACKS;
                        while !session.store.undelivered(1)?.is_empty() && Instant::now() < deadline
                        {
                            std::thread::sleep(every);
                            ends::deliver(&session.store, sink)?;
                        }
                    }
                    return Ok(end);
                }
            }
        }
        std::thread::sleep(every);
    }
}

/// What the rater does with an open segment it has no rewards for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Strangers {
    /// Skips it in the store (it will never have them: a file's rater).
    Skip,
    /// Passes over it until new segments arrive (its query may come again).
    PassOver,
}

/// The simulated rater signed in to a store, with the rewards of the
/// segments it was given.
struct Session {
    store: Store,
    me: i64,
    rater: SimulatedRater,
    rating: ends::Rating,
    /// The segments it has the rewards of and has not rated, by id.
    known: HashMap<String, SegmentRecord>,
    /// Open segments passed over ([`Strangers::PassOver`]).
    unknown: Vec<String>,
    strangers: Strangers,
    tally: Tally,
}

impl Session {
    fn sign_in(
        store: Store,
        who: &Identity,
        rater: SimulatedRater,
        opts: &Options,
        strangers: Strangers,
    ) -> anyhow::Result<Session> {
        let (me, _token) = store.sign_in(&who.name).map_err(invalid_as_input)?;
        Ok(Session {
            store,
            me: me.id,
            rater,
            rating: opts.rating.clone(),
            known: HashMap::new(),
            unknown: Vec::new(),
            strangers,
            tally: Tally::default(),
        })
    }

    /// New segments into the store, their rewards kept for rating.
    fn add(&mut self, new: Vec<SegmentRecord>) -> anyhow::Result<()> {
        if new.is_empty() {
            return Ok(());
        }
        ends::add_to_store(
            &self.store,
            &new,
            self.rating.classes,
            self.rating.ratings_per_segment,
        )?;
        self.known
            .extend(new.into_iter().map(|s| (s.id.clone(), s)));
        self.unknown.clear();
        Ok(())
    }

    /// Rates every open segment it has the rewards of, in queue order.
    fn rate_open(&mut self) -> anyhow::Result<()> {
        let (store, me) = (&self.store, self.me);
        while let Some(meta) = store.next_for_excluding(me, &self.unknown)? {
            let Some(seg) = self.known.remove(&meta.id) else {
                match self.strangers {
                    Strangers::Skip => store.skip(me, &meta.id)?,
                    Strangers::PassOver => self.unknown.push(meta.id),
                }
                continue;
            };
            match self.rater.rate(&seg.rewards) {
                Some(class) => match store.rate(me, &meta.id, class) {
                    Ok(_) => self.tally.rated += 1,
                    // Others completed it first: nothing to add.
                    Err(StoreError::Invalid(_)) => store.skip(me, &meta.id)?,
                    Err(e) => return Err(e.into()),
                },
                None => {
                    store.skip(me, &meta.id)?;
                    self.tally.skipped += 1;
                }
            }
        }
        Ok(())
    }
}

fn invalid_as_input(e: StoreError) -> anyhow::Error {
    match e {
        StoreError::Invalid(m) => InputError(m).into(),
        other => other.into(),
    }
}
