//! The link: the learner's end of the rating services and its exactly-once
//! ledger, the mirror of a rater's store (`mlrl_raters`). Queries go out, ratings
//! come in, each is judged against the [`Queue`] of pending queries, stored
//! in `ratings.jsonl` and fsynced, then applied, then acknowledged.
//!
//! Exactly once (`mlrl_shared::rating_wire`): per source, ratings are taken
//! in seq order without gaps (the next is `last + 1`; a later one waits for
//! the rater to send the missing one again). A rating for a segment that
//! was never queried (or was already rated) or with a class outside 0..n is
//! refused with the reason in its ack, and the run goes on. While no query
//! is pending, ratings are left unread (not acked): after a resume, a rater
//! resends those the learner had not stored, and they can only be judged
//! once their round is asked again.
//!
//! Hostile or broken raters: a rater's refused ratings are stored (a line
//! and an fsync each) at most [`REFUSALS_PER_S`] a second per source
//! (bursts of [`REFUSAL_BURST`]) and [`ALL_REFUSALS_PER_S`] in all,
//! whatever the number of sources a flood makes up; past that a source's
//! ratings are left unjudged and unstored, its ack says "rate limited" and
//! keeps `upto` where it was, so a well-behaved rater sends them again
//! later and nothing is lost. Applied ratings are never limited (each needs
//! a pending query). A flood costs the learner a read of the ratings queue
//! per poll (at most its buffer, the rest overflowing), not a disk write a
//! message.
//!
//! Resume ([`Link::resume`]): the log is never rewritten. Its lines after
//! the checkpoint's become the replay: their segments' ratings, taken
//! without asking anyone when the resumed run queries the same segments
//! again (the same ids, the run being deterministic), so that none is asked
//! for twice, lost, or applied twice.

use super::rounds::Queue;
use anyhow::Context;
use mlrl_shared::rating_wire::{to_fixed, AckMsg, QueryHeader};
use mlrl_transport::rating::QueryEnd;
use mlrl_transport::ServiceNames;
use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

/// `ratings.jsonl` in the run directory: one line per rating received.
pub const RATINGS_LOG: &str = "ratings.jsonl";

/// Refused ratings stored per second from one source, after a burst.
pub const REFUSALS_PER_S: u32 = 20;
/// Refused ratings one source may have stored at once before the rate holds.
pub const REFUSAL_BURST: u32 = 50;
/// Refused ratings stored per second from all sources together.
pub const ALL_REFUSALS_PER_S: u32 = 100;
/// Rate-limited sources told so in one poll (the rest next time).
const LIMITED_ACKS_PER_POLL: usize = 64;
/// How often pending queries are published again, for raters that attach late.
const REPUBLISH_EVERY: Duration = Duration::from_secs(2);

/// The rate limits of [`REFUSALS_PER_S`] and [`ALL_REFUSALS_PER_S`]
/// (`governor`'s GCRA, kept per source in a map shrunk at each poll).
struct RefusalLimits {
    per_source: governor::DefaultKeyedRateLimiter<u64>,
    all: governor::DefaultDirectRateLimiter,
    /// Ratings left unjudged for a limit so far.
    limited: u64,
    /// When the last "rate limited" line went to stderr (one a second).
    told: Option<Instant>,
}

impl RefusalLimits {
    fn new() -> RefusalLimits {
        use governor::{Quota, RateLimiter};
        use std::num::NonZeroU32;
        let nz = |n: u32| NonZeroU32::new(n).expect("a positive constant");
        RefusalLimits {
            per_source: RateLimiter::hashmap(
                Quota::per_second(nz(REFUSALS_PER_S)).allow_burst(nz(REFUSAL_BURST)),
            ),
            all: RateLimiter::direct(
                Quota::per_second(nz(ALL_REFUSALS_PER_S)).allow_burst(nz(2 * REFUSAL_BURST)),
            ),
            limited: 0,
            told: None,
        }
    }

    /// Whether one more refusal of `source` may be stored now (takes it).
    fn allow(&self, source: u64) -> bool {
        self.per_source.check_key(&source).is_ok() && self.all.check().is_ok()
    }
}

/// The learner's end of the rating services, with its ledger.
pub struct Link {
    classes: u32,
    task: String,
    end: QueryEnd,
    log: std::fs::File,
    /// Lines in `ratings.jsonl`.
    log_lines: u64,
    /// Per source, the last sequence number stored.
    last_stored: HashMap<u64, u64>,
    /// Resumed runs: ratings stored after the checkpoint, by segment id,
    /// taken when their segment is queried again.
    replay: HashMap<String, u32>,
    last_publish: Instant,
    refused: u64,
    limits: RefusalLimits,
}

impl Link {
    /// The run's rating services (queries of `query_len` f64s: a segment's
    /// states, actions and rewards) and a new, empty `ratings.jsonl`.
    pub fn create(
        classes: u32,
        task: &str,
        names: &ServiceNames,
        run_dir: &Path,
        query_len: usize,
    ) -> anyhow::Result<Link> {
        Link::open(classes, task, names, run_dir, query_len, false)
    }

    /// `append`: keep `ratings.jsonl` and write after it (a resume);
    /// otherwise start it empty.
    fn open(
        classes: u32,
        task: &str,
        names: &ServiceNames,
        run_dir: &Path,
        query_len: usize,
        append: bool,
    ) -> anyhow::Result<Link> {
        let end =
            QueryEnd::create(names, query_len).context("creating the run's rating services")?;
        let log_path = run_dir.join(RATINGS_LOG);
        let log = if append {
            std::fs::OpenOptions::new()
                .append(true)
                .create(true)
                .open(&log_path)
        } else {
            std::fs::File::create(&log_path)
        }
        .with_context(|| format!("opening {}", log_path.display()))?;
        mlrl_shared::run_dir::sync_dir(run_dir)?;
        Ok(Link {
            classes,
            task: task.to_string(),
            end,
            log,
            log_lines: 0,
            last_stored: HashMap::new(),
            replay: HashMap::new(),
            last_publish: Instant::now(),
            refused: 0,
            limits: RefusalLimits::new(),
        })
    }

    /// The link of a run resumed from a checkpoint that had taken in the
    /// first `log_lines` lines of `ratings.jsonl` and counted `refused`
    /// refusals: the log is kept and appended to (a last line cut short is
    /// cut off), its later lines become the replay, and every source's last
    /// sequence is the log's, so that raters go on where they were.
    pub fn resume(
        classes: u32,
        task: &str,
        names: &ServiceNames,
        run_dir: &Path,
        query_len: usize,
        (log_lines, refused): (u64, u64),
    ) -> anyhow::Result<Link> {
        let log_path = run_dir.join(RATINGS_LOG);
        let lines = read_log(&log_path)?;
        anyhow::ensure!(
            lines.len() as u64 >= log_lines,
            "{} has {} lines but the checkpoint counted {}: it was changed or cut",
            log_path.display(),
            lines.len(),
            log_lines
        );
        let complete: usize = lines.iter().map(|l| l.text.len() + 1).sum();
        if std::fs::metadata(&log_path)
            .map(|m| m.len() as usize)
            .unwrap_or(0)
            > complete
        {
            // A last line cut short (never acked): cut it off before appending.
            let f = std::fs::OpenOptions::new().write(true).open(&log_path)?;
            f.set_len(complete as u64)?;
            f.sync_all()?;
        }
        let mut link = Link::open(classes, task, names, run_dir, query_len, true)?;
        link.log_lines = lines.len() as u64;
        for l in &lines {
            let last = link.last_stored.entry(l.source).or_insert(0);
            *last = (*last).max(l.seq);
        }
        link.replay = lines[log_lines as usize..]
            .iter()
            .filter(|l| l.applied)
            .map(|l| (l.id.clone(), l.class))
            .collect();
        link.refused = refused;
        Ok(link)
    }

    /// Lines of `ratings.jsonl` taken in so far (a checkpoint keeps it).
    pub fn log_lines(&self) -> u64 {
        self.log_lines
    }

    /// Ratings stored after the checkpoint and not yet taken again.
    pub fn replay_left(&self) -> usize {
        self.replay.len()
    }

    /// Ratings refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Rates the pending queries whose rating the log already holds (a
    /// resumed run asking again what it asked before its interruption).
    pub fn take_replayed(&mut self, queue: &mut Queue) {
        if self.replay.is_empty() {
            return;
        }
        let ids: Vec<String> = queue
            .pending_ids()
            .filter(|id| self.replay.contains_key(*id))
            .map(str::to_string)
            .collect();
        for id in ids {
            let class = self.replay.remove(&id).expect("filtered above");
            queue.rate(&id, class);
        }
    }

    /// (Re)publishes every pending query of `queue`.
    pub fn publish(&mut self, queue: &Queue) -> anyhow::Result<()> {
        for (id, p) in queue.pending() {
            let s = &p.segment;
            let steps = s.steps();
            let header = QueryHeader {
                classes: self.classes,
                steps: steps as u32,
                state_dim: (s.states.len() / steps) as u32,
                action_dim: (s.actions.len() / steps) as u32,
                round: p.round,
                id: to_fixed(id).map_err(anyhow::Error::msg)?,
                task: to_fixed(&self.task).map_err(anyhow::Error::msg)?,
                ..Default::default()
            };
            let sa = [s.states.as_slice(), s.actions.as_slice()].concat();
            self.end.publish_query(&header, &sa, &s.rewards)?;
        }
        self.last_publish = Instant::now();
        Ok(())
    }

    /// Takes the ratings that arrived: stores, rates in `queue` and
    /// acknowledges them; returns how many were applied. Republishes the
    /// pending queries every [`REPUBLISH_EVERY`] so that raters that attach
    /// late see them.
    pub fn poll(&mut self, queue: &mut Queue) -> anyhow::Result<usize> {
        if queue.pending_len() > 0 && self.last_publish.elapsed() > REPUBLISH_EVERY {
            self.publish(queue)?;
        }
        let mut msgs = self.end.receive_ratings()?;
        if queue.pending_len() == 0 {
            return Ok(0); // nothing can be judged now: the raters send again
        }
        msgs.sort_by_key(|m| (m.source, m.seq));
        let mut taken = 0;
        let mut acks: BTreeMap<u64, AckMsg> = BTreeMap::new();
        let mut limited: BTreeMap<u64, u64> = BTreeMap::new();
        self.limits.per_source.retain_recent();
        for m in msgs {
            // Not `entry()`: a flood of made-up sources must not grow the map.
            let last = self.last_stored.get(&m.source).copied().unwrap_or(0);
            if m.seq <= last {
                acks.insert(m.source, AckMsg::new(m.source, last, None));
                continue; // sent again before our ack arrived
            }
            if m.seq > last + 1 || limited.contains_key(&m.source) {
                continue; // one before it is missing (a full queue, a limit): it comes again
            }
            let id = m.id();
            let verdict = if m.class >= self.classes {
                Err(format!(
                    "class {} is out of range: this run has {} classes, 0..{}",
                    m.class,
                    self.classes,
                    self.classes - 1
                ))
            } else if !queue.is_pending(&id) {
                Err(format!(
                    "segment {id:?} is not a pending query of this run (unknown or already rated)"
                ))
            } else {
                Ok(())
            };
            if verdict.is_err() && !self.limits.allow(m.source) {
                self.limits.limited += 1;
                limited.insert(m.source, m.seq);
                acks.remove(&m.source);
                continue;
            }
            let line = serde_json::json!({
                "source": m.source, "seq": m.seq, "id": id, "class": m.class,
                "applied": verdict.is_ok(), "reason": verdict.as_ref().err(),
            });
            writeln!(self.log, "{line}")
                .and_then(|()| self.log.sync_data())
                .with_context(|| format!("storing a rating in {RATINGS_LOG}"))?;
            self.log_lines += 1;
            self.last_stored.insert(m.source, m.seq);
            match verdict {
                Ok(()) => {
                    queue.rate(&id, m.class);
                    acks.insert(m.source, AckMsg::new(m.source, m.seq, None));
                    taken += 1;
                }
                Err(reason) => {
                    self.refused += 1;
                    tracing::warn!(
                        "mlrl-learner: refused rating {} of source {:x}: {reason}",
                        m.seq,
                        m.source
                    );
                    let ack = AckMsg::new(m.source, m.seq, Some((m.seq, &reason)));
                    self.end.publish_ack(&ack)?;
                    acks.remove(&m.source);
                }
            }
        }
        for ack in acks.values() {
            self.end.publish_ack(ack)?;
        }
        if !limited.is_empty() && self.limits.told.is_none_or(|t| t.elapsed().as_secs() >= 1) {
            self.limits.told = Some(Instant::now());
            tracing::warn!(
                "mlrl-learner: rate limited {} source(s) sending refused ratings ({} left unjudged so far)",
                limited.len(),
                self.limits.limited
            );
        }
        for (&source, &seq) in limited.iter().take(LIMITED_ACKS_PER_POLL) {
            let last = self.last_stored.get(&source).copied().unwrap_or(0);
            let reason = format!(
                "rate limited: more than {REFUSALS_PER_S} refused ratings a second; \
                 not stored, send it again later"
            );
            self.end
                .publish_ack(&AckMsg::new(source, last, Some((seq, &reason))))?;
        }
        Ok(taken)
    }
}

/// One line of `ratings.jsonl`, with its text.
struct LogLine {
    /// The line's text (without its newline).
    text: String,
    source: u64,
    seq: u64,
    id: String,
    class: u32,
    applied: bool,
}

/// Every line of `ratings.jsonl`. A last line cut short (a crash while it
/// was written, before its fsync and so before its ack) is dropped; any
/// other line that does not parse is an error naming it.
fn read_log(path: &Path) -> anyhow::Result<Vec<LogLine>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => anyhow::bail!("cannot read {}: {e}", path.display()),
    };
    let complete = text.ends_with('\n');
    let all: Vec<&str> = text.lines().collect();
    let mut out = Vec::with_capacity(all.len());
    for (i, line) in all.iter().enumerate() {
        let parsed = (|| -> Option<LogLine> {
            let v: serde_json::Value = serde_json::from_str(line).ok()?;
            Some(LogLine {
                text: line.to_string(),
                source: v.get("source")?.as_u64()?,
                seq: v.get("seq")?.as_u64()?,
                id: v.get("id")?.as_str()?.to_string(),
                class: u32::try_from(v.get("class")?.as_u64()?).ok()?,
                applied: v.get("applied")?.as_bool()?,
            })
        })();
        match parsed {
            Some(l) => out.push(l),
            None if i + 1 == all.len() && !complete => break,
            None => anyhow::bail!(
                "{}: line {} is not a rating record: {line:?}",
                path.display(),
                i + 1
            ),
        }
    }
    Ok(out)
}
