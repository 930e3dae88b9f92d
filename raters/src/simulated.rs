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
//! Determinism: segments are rated in the store's queue order with the
//! generator `seeding::rng(seed, Purpose::Rater(id))`, so the same segments,
//! config and seed give the same classes.

use crate::store::{Store, StoreError};
use crate::web::app::add_to_store;
use crate::web::source::QuerySource;
use crate::web::Options;
use crate::{RaterConfig, SimulatedRater};
use mlrl_shared::segments_file::SegmentRecord;
use mlrl_shared::{input_error, InputError};
use std::collections::HashMap;
use std::time::Duration;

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

fn invalid_as_input(e: StoreError) -> anyhow::Error {
    match e {
        StoreError::Invalid(m) => InputError(m).into(),
        other => other.into(),
    }
}
