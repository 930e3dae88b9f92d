//! Raters: who puts a 50-step segment of a training run into one of n classes.
//!
//! Raters are separate processes that attach to a running training and answer
//! its rating queries: the simulated rater, and the web page for people
//! (`mlrl-rater web`, the binary in `src/bin/`). They must never load libtorch
//! (keep this crate's dependencies free of tch and of anything that links it):
//! they render with EGL/Mesa, which has crashed processes that also load a CUDA
//! build of libtorch.
//!
//! # Where a segment goes, rater-side
//!
//! 1. **Query in from the learner**: the live training publishes a rating
//!    query ([`live::LiveQueries`], over iceoryx2), or a segments file holds
//!    it ([`ends::SegmentsFile`]); both are [`ends::QuerySource`]s, and
//!    [`ends::Options::resolve`] picks the ends from `--segments FILE` or
//!    `--run-dir RUN`.
//! 2. **Stored**: [`ends::add_to_store`] makes it a query in the [`store`]
//!    (SQLite, WAL; one store per run, shared by every rater of it).
//! 3. **Shown and rated**: by people on the [`web`] page (its video rendered
//!    once by [`video`]), or by the [`simulated`] rater from its true rewards
//!    ([`SimulatedRater`], below); each rating goes into the store.
//! 4. **Aggregated**: once a segment has its `ratings_per_segment` ratings,
//!    the store makes them one ([`aggregate`]: median or mean) with the
//!    next delivery seq.
//! 5. **Sent back**: [`ends::deliver`] hands the undelivered aggregates to an
//!    [`ends::RatingSink`] — the learner ([`live::LiveSink`]), or
//!    [`ends::NoLearner`] — and records its ack, so each reaches the learner
//!    exactly once.
//!
//! # Modules
//!
//! - [`ends`]: what every rater shares: the source and sink traits, the
//!   segments file, the options and their one resolver, the store hand-offs.
//! - [`live`]: the link to a live training (its rating services over
//!   iceoryx2) as ends.
//! - [`web`]: the page, its HTTP server, access checks and pump;
//!   [`video`]: segment videos rendered once and cached.
//! - [`simulated`]: the simulated rater as a process (one rating loop for a
//!   segments file and a live run); [`rater`]: [`SimulatedRater`] itself,
//!   from the pure steps in [`bins`] and [`noise`].
//! - [`store`]: queries, raters, ratings, aggregation and exactly-once
//!   delivery; [`alpha`]: Krippendorff's α; [`export`]: every rating as CSV
//!   or JSON Lines.
//!
//! The modules build on each other in one direction: `ends` ← `live` ←
//! (`web`, `simulated`), all over `store`.
//!
//! # The simulated rater
//!
//! RbRL's simulated rater bins a segment's true return: the sum of its
//! per-step DeepMind Control rewards, each in [0, 1], so in [0, L] for a
//! segment of L steps. Class i of n (class 0 the lowest) is the i-th of n
//! equal-width bins over [0, L] (or over a configured range). On top of that,
//! [`SimulatedRater`] has the noise models of B-Pref (Lee et al. 2021),
//! adapted from preferences to ratings, each off by default. One call of
//! [`SimulatedRater::rate`] composes them in this order:
//!
//! 0. **random classes** ([`RaterConfig::random_classes`], the floor of a
//!    learning claim): the class is drawn uniformly from 0..n with the first
//!    of the two draws, and none of the steps below runs.
//! 1. **skip** ([`RaterConfig::skip_below`]): no rating (`None`) when the true,
//!    undiscounted return is below the threshold.
//! 2. **myopic** ([`RaterConfig::myopic_gamma`] = γ): the return the rater
//!    judges is `Σ_t γ^(L−1−t) r_t`, heaviest at the end of the segment; the
//!    fixed range is scaled by `Σ_{k<L} γ^k / L` so the bins cover the same
//!    share of what is possible ([`noise::myopic_return`], [`noise::discount_mass`]).
//! 3. **bins**: equal-width edges over the (scaled) fixed range, or, with
//!    [`RaterConfig::calibration`], the k/n quantiles of the judged returns of
//!    the last `history` rated segments, once there are `min_count` of them
//!    ([`bins::equal_width_edges`], [`bins::quantile_edges`]).
//! 4. **class**: deterministic ([`bins::class_of`]), or, with
//!    [`RaterConfig::rationality`] = β, drawn from a softmax over −β × the
//!    distance from the return to each bin ([`noise::class_probabilities`]).
//! 5. **mistake** ([`RaterConfig::mistake`] = ε): with probability ε the class
//!    moves to a random neighbour, one up or one down, staying inside 0..n
//!    ([`noise::apply_mistake`]).
//!
//! Every step is a pure function in [`bins`] or [`noise`]; the rater only
//! holds the configuration, its seeded generator
//! (`mlrl_shared::seeding::Purpose::Rater(id)`) and the calibration history.
//!
//! Not here: choosing which segments to query (the learner does that), the
//! reward model, and the RbRL fact that quadruped needed hand-set thresholds
//! (give a `range`, or use calibration).

pub mod aggregate;
pub mod alpha;
pub mod bins;
pub mod ends;
pub mod export;
pub mod live;
pub mod noise;
pub mod rater;
pub mod simulated;
pub mod store;
pub mod video;
pub mod web;

pub use mlrl_shared::config::{Calibration, RaterConfig};
pub use rater::SimulatedRater;
