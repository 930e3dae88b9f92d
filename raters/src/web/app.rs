//! The web rater's shared state: the store, the segments it can show (with
//! their physics states, for rendering), the video cache, access control
//! and the rating settings. Handlers (`routes`) and the pump (`pump`)
//! borrow it from every worker thread.

use super::access::Access;
use super::stats;
use crate::store::Store;
use crate::video::VideoCache;
use mlrl_shared::segments_file::SegmentRecord;
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Mutex, RwLock};
use std::time::Duration;

/// Where it always was (the fuzz checks use it here); it lives in [`crate::ends`].
pub use crate::ends::add_to_store;

/// How segments are rated.
#[derive(Debug, Clone, PartialEq)]
pub struct Settings {
    /// n: the number of classes; class 0 is the lowest.
    pub classes: u32,
    /// One button label per class, lowest first.
    pub labels: Vec<String>,
    /// Ratings asked for each segment before it is aggregated.
    pub ratings_per_segment: u32,
    /// `rater_metrics.csv`: a row per aggregation.
    pub metrics_path: PathBuf,
    /// How long `/api/next` holds a clip for the person shown it.
    pub lease: Duration,
}

pub struct App {
    store: Store,
    segments: RwLock<HashMap<String, SegmentRecord>>,
    pub videos: VideoCache,
    pub access: Access,
    pub settings: Settings,
    metrics: Mutex<()>,
}

impl App {
    pub fn new(store: Store, videos: VideoCache, access: Access, settings: Settings) -> App {
        App {
            store,
            segments: RwLock::new(HashMap::new()),
            videos,
            access,
            settings,
            metrics: Mutex::new(()),
        }
    }

    /// The store (`Sync`: its writes go one at a time, each one transaction;
    /// its reads go beside them, on read-only connections).
    pub fn store(&self) -> &Store {
        &self.store
    }

    /// Adds segments to the store (asking for `ratings_per_segment` ratings
    /// of each; one already there is kept as it is) and queues their videos.
    pub fn add_segments(&self, segments: Vec<SegmentRecord>) -> anyhow::Result<()> {
        add_to_store(
            self.store(),
            &segments,
            self.settings.classes,
            self.settings.ratings_per_segment,
        )?;
        for seg in segments {
            self.videos.request(&seg);
            self.segments
                .write()
                .unwrap_or_else(|e| e.into_inner())
                .insert(seg.id.clone(), seg);
        }
        Ok(())
    }

    /// Calls `f` with the segment's record, if this process knows it.
    pub fn with_segment<T>(&self, id: &str, f: impl FnOnce(&SegmentRecord) -> T) -> Option<T> {
        self.segments
            .read()
            .unwrap_or_else(|e| e.into_inner())
            .get(id)
            .map(f)
    }

    /// Appends a row to `rater_metrics.csv` (errors are printed, not fatal:
    /// the ratings themselves are in the store).
    pub fn record_metrics(&self) {
        let _one_writer = self.metrics.lock().unwrap_or_else(|e| e.into_inner());
        let row = {
            let store = self.store();
            match (store.counts(), store.alpha()) {
                (Ok(c), Ok(a)) => stats::MetricsRow::new(&c, a),
                (Err(e), _) | (_, Err(e)) => {
                    tracing::error!("mlrl-rater: metrics: {e}");
                    return;
                }
            }
        };
        if let Err(e) = row.append(&self.settings.metrics_path) {
            tracing::error!(
                "mlrl-rater: cannot append to {}: {e}",
                self.settings.metrics_path.display()
            );
        }
    }
}
