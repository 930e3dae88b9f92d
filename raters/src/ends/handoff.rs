//! The store's hand-offs: segments from a source into the store as queries
//! ([`add_to_store`]), aggregates out of it to a sink and the sink's ack
//! back ([`deliver`]), and the store and source a rater's options open
//! ([`Options::open`]).

use super::{Options, RatingSink, SegmentsFile};
use crate::store::{SegmentMeta, Store, StoreError};
use mlrl_shared::run_dir::RATINGS_DB;
use mlrl_shared::segments_file::SegmentRecord;
use mlrl_shared::{input_error, InputError};

/// The most aggregates one [`deliver`] hands over.
pub const DELIVER_AT_MOST: usize = 1000;

/// Adds segments to `store` as queries of `classes` classes asking for
/// `wanted` ratings each; a segment already there with the same settings is
/// kept as it is, one with other settings is an input error.
pub fn add_to_store(
    store: &Store,
    segments: &[SegmentRecord],
    classes: u32,
    wanted: u32,
) -> anyhow::Result<()> {
    for seg in segments {
        let meta = SegmentMeta {
            id: seg.id.clone(),
            task: seg.task.clone(),
            steps: seg.len(),
            n_classes: classes,
        };
        match store.add_segment(&meta, wanted) {
            Ok(_) => {}
            // The state directory holds this id with other settings.
            Err(StoreError::Invalid(e)) => {
                return Err(InputError(format!(
                    "{e}; rate with the settings it was added with, or use another state directory"
                ))
                .into())
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// Hands the store's undelivered aggregates (in `seq` order, at most
/// [`DELIVER_AT_MOST`]) to `sink` and records the seq it acks.
pub fn deliver(store: &Store, sink: &mut dyn RatingSink) -> anyhow::Result<()> {
    let batch = store.undelivered(DELIVER_AT_MOST)?;
    if !batch.is_empty() {
        if let Some(seq) = sink.deliver(&batch)? {
            store.ack(seq)?;
        }
    }
    Ok(())
}

impl Options {
    /// What every rater attached to these options starts from: the segments
    /// source with the segments already in it, and the store in the state
    /// directory (made if needed).
    pub fn open(&self) -> anyhow::Result<(SegmentsFile, Vec<SegmentRecord>, Store)> {
        let (source, first) = SegmentsFile::open(&self.segments, self.follow)?;
        let store = self.open_store()?;
        Ok((source, first, store))
    }

    /// The store in the state directory (made if needed).
    pub fn open_store(&self) -> anyhow::Result<Store> {
        std::fs::create_dir_all(&self.state_dir).map_err(|e| {
            input_error!(
                "cannot make the state directory {}: {e}",
                self.state_dir.display()
            )
        })?;
        Ok(Store::open(
            &self.state_dir.join(RATINGS_DB),
            self.rating.aggregate,
        )?)
    }
}
