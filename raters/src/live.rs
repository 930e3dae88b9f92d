//! The raters' link to a live training: the run's rating services
//! (`mlrl_transport::rating`) as a [`QuerySource`] ([`LiveQueries`]) and a
//! [`RatingSink`] ([`LiveSink`]), the live kind of the ends of
//! [`crate::ends`]. The web rater and the simulated rater
//! attach through [`attach`] (or a [`Link`], which attaches and detaches as
//! the run starts and ends).
//!
//! Exactly once: every rater of a run works on one store (`ratings.sqlite`),
//! whose aggregates carry increasing seqs; the sink sends those not acked
//! under the store's source id ([`source_id`]), resending what stays unacked,
//! and hands back the learner's cumulative ack for the store to record
//! (`Store::ack`). The learner applies only seqs above the last it applied,
//! so resends, restarts of raters and two raters of one store are harmless.
//!
//! What the learner's `QueryHeader` must carry: `id` (a valid segment id),
//! `task`, `steps` ≥ 1, `state_dim` ≥ 1, `action_dim`, `classes` (the run's
//! n; a query of other classes is refused here) and, on the simulated
//! raters' service, `has_rewards = 1` with the true rewards.

use crate::ends::{QuerySource, RatingSink};
use crate::store::Aggregated;
use mlrl_shared::rating_wire::{AckMsg, QueryHeader, RatingMsg};
use mlrl_shared::run_dir::{RunDir, State, Status, RATINGS_DB};
use mlrl_shared::segments_file::SegmentRecord;
use mlrl_shared::{input_error, InputError};
use mlrl_transport::rating::RaterEnd;
use mlrl_transport::{ServiceNames, TransportError};
use std::collections::{HashMap, HashSet};
use std::path::Path;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// How long an unacked rating waits before it is sent again.
pub const RESEND_AFTER: Duration = Duration::from_millis(500);
/// How often a [`Link`] tries to attach and reads the run's status.
pub const CHECK_EVERY: Duration = Duration::from_millis(500);

type Shared = Arc<Mutex<RaterEnd>>;

fn lock(end: &Shared) -> std::sync::MutexGuard<'_, RaterEnd> {
    end.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The run's rating queries, each segment id yielded once.
pub struct LiveQueries {
    end: Shared,
    with_rewards: bool,
    classes: Option<u32>,
    seen: HashSet<String>,
    /// Received by a poll that failed, yielded by the next.
    pending: Vec<SegmentRecord>,
}

/// Sends the store's aggregates to the learner and reads its acks.
pub struct LiveSink {
    end: Shared,
    source: u64,
    acked: Option<u64>,
    /// Unacked seqs sent: when last, and which segment.
    sent: HashMap<u64, (Instant, String)>,
    refusals_told: HashSet<u64>,
}

/// Attaches to the live training of `run_dir` (`with_rewards`: the simulated
/// raters' queries, with the true rewards); `who` names the rater's
/// iceoryx2 node. `Ok(None)` when no training of that run is live.
pub fn attach(
    run_dir: &Path,
    with_rewards: bool,
    who: &str,
) -> anyhow::Result<Option<(LiveQueries, LiveSink)>> {
    let names = ServiceNames::for_run(run_dir)
        .map_err(|e| input_error!("--run-dir {}: {e}", run_dir.display()))?;
    let end = match RaterEnd::open(&names, with_rewards, who) {
        Ok(end) => Arc::new(Mutex::new(end)),
        Err(TransportError::Service(m)) if not_live(&m) => return Ok(None),
        Err(e) => return Err(e.into()),
    };
    let source = source_id(&names.run_dir().join(RATINGS_DB));
    let queries = LiveQueries {
        end: Arc::clone(&end),
        with_rewards,
        classes: None,
        seen: HashSet::new(),
        pending: Vec::new(),
    };
    let sink = LiveSink {
        end,
        source,
        acked: None,
        sent: HashMap::new(),
        refusals_told: HashSet::new(),
    };
    Ok(Some((queries, sink)))
}

/// Opening failed because the services are not there (or going away).
fn not_live(message: &str) -> bool {
    ["DoesNotExist", "IsMarkedForDestruction", "HangsInCreation"]
        .iter()
        .any(|m| message.contains(m))
}

/// The source id of the store in `store_path`: 64-bit FNV-1a of its
/// canonical path (the directory canonicalised, the file need not exist).
/// Every rater of one store sends under this id.
pub fn source_id(store_path: &Path) -> u64 {
    let canonical = match (store_path.parent(), store_path.file_name()) {
        (Some(dir), Some(name)) => dir
            .canonicalize()
            .map(|d| d.join(name))
            .unwrap_or_else(|_| store_path.to_path_buf()),
        _ => store_path.to_path_buf(),
    };
    fnv1a(canonical.as_os_str().as_encoded_bytes())
}

/// 64-bit FNV-1a (stable across processes and builds).
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

impl LiveQueries {
    /// Refuses (reports) queries whose `classes` is not `n`.
    pub fn with_classes(mut self, n: u32) -> LiveQueries {
        self.classes = Some(n);
        self
    }
}

/// The segment of one query: states (T × S) and rewards (T; zeros on the
/// public service); the actions are not kept.
pub fn record(
    h: &QueryHeader,
    payload: &[f64],
    with_rewards: bool,
) -> Result<SegmentRecord, String> {
    let (t, s, a) = (
        h.steps as usize,
        h.state_dim as usize,
        h.action_dim as usize,
    );
    if payload.len() != h.payload_len() {
        return Err(format!(
            "query {}: {} values, its header says {t} × ({s} + {a} + 1)",
            h.id(),
            payload.len()
        ));
    }
    if with_rewards && h.has_rewards != 1 {
        return Err(format!(
            "query {} carries no rewards: a simulated rater cannot rate it",
            h.id()
        ));
    }
    let rewards = if with_rewards {
        payload[t * (s + a)..].to_vec()
    } else {
        vec![0.0; t]
    };
    let seg = SegmentRecord {
        id: h.id(),
        task: h.task(),
        state_size: s,
        states: payload[..t * s].to_vec(),
        rewards,
    };
    seg.validate()
        .map_err(|e| format!("query {}: {e}", h.id()))?;
    Ok(seg)
}

impl QuerySource for LiveQueries {
    fn poll(&mut self) -> Result<Vec<SegmentRecord>, InputError> {
        let mut out = std::mem::take(&mut self.pending);
        let mut errors = Vec::new();
        let (seen, with_rewards, classes) = (&mut self.seen, self.with_rewards, self.classes);
        let received = lock(&self.end).receive_queries(|h, payload| {
            if seen.contains(&h.id()) {
                return;
            }
            // Reported once: a bad query is not looked at again.
            seen.insert(h.id());
            if let Some(n) = classes.filter(|&n| n != h.classes) {
                errors.push(format!(
                    "query {} asks for {} classes, this rater's run has {n}",
                    h.id(),
                    h.classes
                ));
                return;
            }
            match record(h, payload, with_rewards) {
                Ok(seg) => out.push(seg),
                Err(e) => errors.push(e),
            }
        });
        if let Err(e) = received {
            errors.push(format!("receiving queries: {e}"));
        }
        if errors.is_empty() {
            Ok(out)
        } else {
            self.pending = out;
            Err(InputError(errors.join("; ")))
        }
    }
}

impl LiveSink {
    /// The source id its ratings carry.
    pub fn source(&self) -> u64 {
        self.source
    }

    /// Reads the acks that arrived; tells each refusal once.
    fn read_acks(&mut self, end: &mut RaterEnd) -> anyhow::Result<()> {
        for ack in end.receive_acks()? {
            self.take_ack(&ack);
        }
        Ok(())
    }

    fn take_ack(&mut self, ack: &AckMsg) {
        if ack.source != self.source {
            return;
        }
        if ack.refused_seq != 0 && self.refusals_told.insert(ack.refused_seq) {
            let what = self
                .sent
                .get(&ack.refused_seq)
                .map(|(_, id)| format!(" (segment {id})"))
                .unwrap_or_default();
            tracing::warn!(
                "mlrl-rater: the learner refused rating {}{what}: {}",
                ack.refused_seq,
                ack.reason()
            );
        }
        self.acked = self.acked.max(Some(ack.upto));
        let acked = ack.upto;
        self.sent.retain(|&seq, _| seq > acked);
    }
}

impl RatingSink for LiveSink {
    fn deliver(&mut self, ratings: &[Aggregated]) -> anyhow::Result<Option<u64>> {
        let end = Arc::clone(&self.end);
        let mut end = lock(&end);
        self.read_acks(&mut end)?;
        let now = Instant::now();
        for a in ratings {
            if self.acked.is_some_and(|u| a.seq <= u) {
                continue;
            }
            let due = self
                .sent
                .get(&a.seq)
                .is_none_or(|(at, _)| now.duration_since(*at) >= RESEND_AFTER);
            if !due {
                continue;
            }
            let msg = RatingMsg::new(self.source, a.seq, &a.segment_id, a.class)
                .map_err(|e| anyhow::anyhow!("rating {}: {e}", a.seq))?;
            end.publish_rating(&msg)?;
            self.sent.insert(a.seq, (now, a.segment_id.clone()));
        }
        self.read_acks(&mut end)?;
        // Never beyond what the store has (an ack of an older store's seqs).
        let last = ratings.iter().map(|a| a.seq).max();
        Ok(match (self.acked, last) {
            (Some(u), Some(l)) => Some(u.min(l)),
            _ => None,
        })
    }
}

/// What a [`Link`] found at its last check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunState {
    /// Attached to the live training.
    Attached,
    /// Not live (yet); the run is running or has no status.
    Waiting,
    /// The status says the run is no longer running.
    Ended(State),
}

/// Follows a run: attaches when its training is live, detaches when its
/// status leaves `running` or names another attempt (so that a restarted
/// learner can create the services anew).
pub struct Link {
    run: RunDir,
    with_rewards: bool,
    who: String,
    classes: Option<u32>,
    ends: Option<(LiveQueries, LiveSink)>,
    /// (attempt, started) of the status when attached.
    attempt: Option<(u32, u64)>,
    state: RunState,
    next_check: Instant,
}

impl Link {
    pub fn new(run_dir: &Path, with_rewards: bool, who: &str) -> Link {
        Link {
            run: RunDir::new(run_dir),
            with_rewards,
            who: who.to_string(),
            classes: None,
            ends: None,
            attempt: None,
            state: RunState::Waiting,
            next_check: Instant::now(),
        }
    }

    /// Queries of other than `n` classes are refused.
    pub fn with_classes(mut self, n: u32) -> Link {
        self.classes = Some(n);
        self
    }

    pub fn run_dir(&self) -> &Path {
        &self.run.path
    }

    /// Reads the status and attaches or detaches, at most every
    /// [`CHECK_EVERY`] (sooner calls return the last state).
    pub fn update(&mut self) -> anyhow::Result<RunState> {
        if Instant::now() < self.next_check {
            return Ok(self.state);
        }
        self.next_check = Instant::now() + CHECK_EVERY;
        let status = self.run.status()?;
        let attempt = status
            .as_ref()
            .map(|s: &Status| (s.attempt, s.started_unix));
        match status.map(|s| s.state) {
            Some(State::Running) | None => {
                if self.ends.is_some() && self.attempt.is_some() && attempt != self.attempt {
                    self.detach();
                }
                if self.ends.is_none() {
                    if let Some((q, s)) = attach(&self.run.path, self.with_rewards, &self.who)? {
                        let q = match self.classes {
                            Some(n) => q.with_classes(n),
                            None => q,
                        };
                        self.ends = Some((q, s));
                        self.attempt = attempt;
                    }
                }
                self.state = if self.ends.is_some() {
                    RunState::Attached
                } else {
                    RunState::Waiting
                };
            }
            Some(other) => self.state = RunState::Ended(other),
        }
        Ok(self.state)
    }

    /// The ends while attached.
    pub fn ends(&mut self) -> Option<(&mut LiveQueries, &mut LiveSink)> {
        self.ends.as_mut().map(|(q, s)| (q, s))
    }

    /// Drops the ends (the services go once no one holds them).
    pub fn detach(&mut self) {
        self.ends = None;
        self.attempt = None;
        if self.state == RunState::Attached {
            self.state = RunState::Waiting;
        }
    }
}
