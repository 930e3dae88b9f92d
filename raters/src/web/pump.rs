//! The web rater's pump: a thread that moves work between its ends and the
//! store every second — new segments from the sources into the store (and
//! their videos into the render queue), the undelivered aggregates to the
//! sink and its ack back ([`crate::ends`]). When the store is a run's, it
//! attaches to the run's live training ([`crate::live::Link`]) whenever
//! there is one.

use super::app::App;
use crate::ends::{self, Both, QuerySource, RatingSink};
use crate::live::{Link, RunState};
use std::path::Path;
use std::time::Duration;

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
        Err(e) => tracing::warn!("mlrl-rater: {e} (keeping the segments read before)"),
    }
    ends::deliver(app.store(), sink)
}

/// Runs [`pump`] every `every` until the process ends; errors are printed
/// and the loop goes on. With `run` (the run directory the store belongs
/// to, [`crate::ends::Options::run`]) it attaches to the run's live
/// training ([`Link`], the queries without rewards) whenever there is one:
/// its queries join `source`'s and the aggregates go to its learner instead
/// of `sink`.
pub fn pump_forever(
    app: &App,
    run: Option<&Path>,
    mut source: Box<dyn QuerySource>,
    mut sink: Box<dyn RatingSink>,
    every: Duration,
) -> ! {
    let mut link =
        run.map(|run| Link::new(run, false, "mlrl-rater-web").with_classes(app.settings.classes));
    loop {
        let state = match link.as_mut().map(Link::update) {
            Some(Err(e)) => {
                tracing::warn!("mlrl-rater: {e:#}");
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
            tracing::warn!("mlrl-rater: {e:#}");
        }
        if let (Some(RunState::Ended(_)), Some(l)) = (state, link.as_mut()) {
            // After a last delivery: the training is over.
            l.detach();
        }
        std::thread::sleep(every);
    }
}
