//! The ends every rater works between, and the store between them: what the
//! web rater ([`crate::web`]) and the simulated rater ([`crate::simulated`])
//! share, beneath both of them and beneath the live link ([`crate::live`]).
//!
//! A segment's way through a rater:
//!
//! 1. **in**: a [`QuerySource`] yields it: a segments file
//!    ([`SegmentsFile`], read once or followed as it grows) or the live
//!    training's queries ([`crate::live::LiveQueries`]);
//! 2. **stored**: [`add_to_store`] makes it a query of n classes asking for
//!    `ratings_per_segment` ratings in the store ([`crate::store`]);
//! 3. **rated**: by people on the page or by the simulated rater, each
//!    rating into the store, which aggregates a segment's ratings into one
//!    once it has them all ([`crate::aggregate`]);
//! 4. **out**: [`deliver`] hands the undelivered aggregates to a
//!    [`RatingSink`] (the learner, [`crate::live::LiveSink`]; or
//!    [`NoLearner`]) and records its ack in the store, so each reaches the
//!    learner exactly once.
//!
//! Which ends a rater gets is resolved once, by [`Options::resolve`], from
//! an [`Input`]: a segments file, or a run directory (its `config.toml`'s
//! rating settings, its store, its `segments.jsonl` followed, and its live
//! training, [`Options::run`]).
//!
//! Not here: the page and its HTTP server ([`crate::web`]), the iceoryx2
//! services ([`crate::live`]), how a simulated rater picks a class
//! ([`crate::rater`]).

mod handoff;
mod options;
mod segments_file;

pub use handoff::{add_to_store, deliver, DELIVER_AT_MOST};
pub use options::{run_dir_of_store, Input, NothingYet, Options, Rating};
pub use segments_file::SegmentsFile;

use crate::store::Aggregated;
use mlrl_shared::segments_file::SegmentRecord;
use mlrl_shared::InputError;

/// Yields segments to rate.
pub trait QuerySource: Send {
    /// The segments that arrived since the last call; each segment at most
    /// once over the source's life.
    fn poll(&mut self) -> Result<Vec<SegmentRecord>, InputError>;
}

/// Receives aggregated ratings.
pub trait RatingSink: Send {
    /// Hands over `ratings` (ascending `seq`, possibly repeating ones sent
    /// before an ack); returns the highest `seq` the receiver has durably
    /// taken, or `None` if it has taken nothing.
    fn deliver(&mut self, ratings: &[Aggregated]) -> anyhow::Result<Option<u64>>;
}

/// No learner to receive ratings (a segments file, or a run directory whose
/// training is not live): nothing is delivered, and the aggregates stay in
/// the store for `mlrl-rater export` (or a learner that attaches later).
pub struct NoLearner;

impl RatingSink for NoLearner {
    fn deliver(&mut self, _ratings: &[Aggregated]) -> anyhow::Result<Option<u64>> {
        Ok(None)
    }
}

/// Two sources as one: a poll yields both's segments, and one source's
/// error (printed) does not drop what the other yielded.
pub struct Both<'a>(pub &'a mut dyn QuerySource, pub &'a mut dyn QuerySource);

impl QuerySource for Both<'_> {
    fn poll(&mut self) -> Result<Vec<SegmentRecord>, InputError> {
        match (self.0.poll(), self.1.poll()) {
            (Ok(mut a), Ok(b)) => {
                a.extend(b);
                Ok(a)
            }
            (Ok(a), Err(e)) | (Err(e), Ok(a)) => {
                tracing::warn!("mlrl-rater: {e}");
                Ok(a)
            }
            (Err(e), Err(f)) => Err(InputError(format!("{e}; {f}"))),
        }
    }
}
