//! Where the web rater's segments come from and where its aggregated
//! ratings go: the two ends a live training plugs into.
//!
//! - [`QuerySource`]: yields segments to rate. [`SegmentsFile`] reads a
//!   segments file (`mlrl_shared::segments_file`) once, or follows it as it
//!   grows (`--run-dir`: `RUN/segments.jsonl`).
//! - [`RatingSink`]: receives the aggregated ratings in `seq` order and says
//!   which it has taken, so the store can mark them delivered
//!   (`Store::ack`). [`NoLearner`] takes none: without a training the
//!   aggregates stay in the store for `mlrl-rater export`.
//!
//! - The live training's ends, [`crate::live::LiveQueries`] and
//!   [`crate::live::LiveSink`]: [`pump_forever`] of a run directory's store
//!   attaches to them while the run's training is live (and keeps reading
//!   the segments file beside them).

use super::app::App;
use crate::live::{Link, RunState};
use crate::store::Aggregated;
use mlrl_shared::segments_file::{self, SegmentRecord};
use mlrl_shared::InputError;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Duration;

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

/// A segments file, read once or followed.
pub struct SegmentsFile {
    path: PathBuf,
    follow: bool,
    seen: HashSet<String>,
    /// The length of the file at the last read: a follower re-reads when it grows.
    read_len: u64,
    /// The last error a follower met, reported once.
    last_error: Option<String>,
}

impl SegmentsFile {
    /// Reads `path` now (an error names the file and line); with `follow`,
    /// later polls pick up segments appended to it.
    pub fn open(
        path: &Path,
        follow: bool,
    ) -> Result<(SegmentsFile, Vec<SegmentRecord>), InputError> {
        // A followed file may come later (a live training feeds the rater).
        let segments = if follow && !path.exists() {
            Vec::new()
        } else {
            segments_file::read(path)?
        };
        let read_len = std::fs::metadata(path).map(|m| m.len()).unwrap_or(0);
        let seen = segments.iter().map(|s| s.id.clone()).collect();
        let source = SegmentsFile {
            path: path.to_path_buf(),
            follow,
            seen,
            read_len,
            last_error: None,
        };
        Ok((source, segments))
    }
}

impl QuerySource for SegmentsFile {
    fn poll(&mut self) -> Result<Vec<SegmentRecord>, InputError> {
        if !self.follow {
            return Ok(Vec::new());
        }
        let len = std::fs::metadata(&self.path).map(|m| m.len()).unwrap_or(0);
        if len == self.read_len {
            return Ok(Vec::new());
        }
        let text = std::fs::read_to_string(&self.path).map_err(|e| {
            InputError(format!(
                "cannot read segments file {}: {e}",
                self.path.display()
            ))
        })?;
        // A writer may be mid-line: only complete lines count.
        let complete = match text.rfind('\n') {
            Some(i) => &text[..=i],
            None => return Ok(Vec::new()),
        };
        match segments_file::parse(complete, &self.path.display().to_string()) {
            Ok(all) => {
                self.read_len = complete.len() as u64;
                self.last_error = None;
                Ok(all
                    .into_iter()
                    .filter(|s| self.seen.insert(s.id.clone()))
                    .collect())
            }
            Err(e) if self.last_error.as_deref() == Some(e.0.as_str()) => Ok(Vec::new()),
            Err(e) => {
                self.last_error = Some(e.0.clone());
                Err(e)
            }
        }
    }
}

/// No learner to receive ratings (segments-file mode, and run directories
/// until the transport exists): nothing is delivered.
pub struct NoLearner;

impl RatingSink for NoLearner {
    fn deliver(&mut self, _ratings: &[Aggregated]) -> anyhow::Result<Option<u64>> {
        Ok(None)
    }
}

/// One round of moving work: new segments from `source` into the store (and
/// their videos into the render queue), undelivered aggregates to `sink`,
/// and the sink's ack back into the store.
pub fn pump(
    app: &App,
    source: &mut dyn QuerySource,
    sink: &mut dyn RatingSink,
) -> anyhow::Result<()> {
    match source.poll() {
        Ok(new) => app.add_segments(new)?,
        Err(e) => eprintln!("mlrl-rater: {e} (keeping the segments read before)"),
    }
    let batch = app.store().undelivered(1000)?;
    if !batch.is_empty() {
        if let Some(seq) = sink.deliver(&batch)? {
            app.store().ack(seq)?;
        }
    }
    Ok(())
}

/// Two sources as one.
struct Both<'a>(&'a mut dyn QuerySource, &'a mut dyn QuerySource);

impl QuerySource for Both<'_> {
    fn poll(&mut self) -> Result<Vec<SegmentRecord>, InputError> {
        // One source's error must not drop what the other yielded.
        match (self.0.poll(), self.1.poll()) {
            (Ok(mut a), Ok(b)) => {
                a.extend(b);
                Ok(a)
            }
            (Ok(a), Err(e)) | (Err(e), Ok(a)) => {
                eprintln!("mlrl-rater: {e}");
                Ok(a)
            }
            (Err(e), Err(f)) => Err(InputError(format!("{e}; {f}"))),
        }
    }
}

/// Runs [`pump`] every `every` until the process ends; errors are printed
/// and the loop goes on. When the store is a run directory's, it attaches
/// to the run's live training ([`crate::live::Link`], the queries without
/// rewards) whenever there is one: its queries join `source`'s and the
/// aggregates go to its learner instead of `sink`.
pub fn pump_forever(
    app: &App,
    mut source: Box<dyn QuerySource>,
    mut sink: Box<dyn RatingSink>,
    every: Duration,
) -> ! {
    let mut link = crate::live::run_dir_of_store(app.store().path())
        .map(|run| Link::new(&run, false, "mlrl-rater-web").with_classes(app.settings.classes));
    loop {
        let state = match link.as_mut().map(Link::update) {
            Some(Err(e)) => {
                eprintln!("mlrl-rater: {e:#}");
                None
            }
            Some(Ok(s)) => Some(s),
            None => None,
        };
        let live = link.as_mut().and_then(Link::ends);
        let pumped = match live {
            Some((queries, live_sink)) => {
                let mut both = Both(queries, source.as_mut());
                pump(app, &mut both, live_sink)
            }
            None => pump(app, source.as_mut(), sink.as_mut()),
        };
        if let Err(e) = pumped {
            eprintln!("mlrl-rater: {e:#}");
        }
        if let (Some(RunState::Ended(_)), Some(l)) = (state, link.as_mut()) {
            // After a last delivery: the training is over.
            l.detach();
        }
        std::thread::sleep(every);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(id: &str) -> SegmentRecord {
        SegmentRecord {
            id: id.into(),
            task: "cartpole-balance".into(),
            state_size: 1,
            states: vec![0.0],
            rewards: vec![0.5],
        }
    }

    #[test]
    fn a_followed_file_yields_each_new_complete_line_once() {
        let dir = std::env::temp_dir().join(format!("mlrl-web-source-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("segments.jsonl");
        segments_file::write(&path, &[seg("a")]).unwrap();
        let (mut src, first) = SegmentsFile::open(&path, true).unwrap();
        assert_eq!(first, vec![seg("a")]);
        assert!(src.poll().unwrap().is_empty());
        let line = |s: &SegmentRecord| serde_json::to_string(s).unwrap();
        let half = line(&seg("c"));
        let text = format!("{}\n{}\n{}", line(&seg("a")), line(&seg("b")), &half[..10]);
        std::fs::write(&path, text).unwrap();
        assert_eq!(src.poll().unwrap(), vec![seg("b")]);
        let text = format!("{}\n{}\n{half}\n", line(&seg("a")), line(&seg("b")));
        std::fs::write(&path, text).unwrap();
        assert_eq!(src.poll().unwrap(), vec![seg("c")]);
        assert!(src.poll().unwrap().is_empty());

        let (mut once, _) = SegmentsFile::open(&path, false).unwrap();
        std::fs::write(&path, format!("{}\n", line(&seg("d")))).unwrap();
        assert!(once.poll().unwrap().is_empty());
    }
}
