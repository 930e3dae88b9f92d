//! The web rater: a page where people rate segments, served by
//! `mlrl-rater web`.
//!
//! A person signs in with a name (the first sign-in under a name claims it
//! and shows a personal code, which that name needs from then on, on any
//! device), watches the segment as a looping video
//! (rendered once per segment by [`crate::video::VideoCache`]) and presses one
//! of n buttons (keys 1..n), or skips it. A rating is held on the page for
//! a few seconds so it can be undone, then sent; a page that cannot reach
//! the server keeps it and retries, so restarting the web process loses
//! nothing. Each segment asks for `ratings_per_segment` ratings; the store
//! ([`crate::store`]) aggregates them into the one the learner receives and
//! keeps everything in SQLite (WAL).
//!
//! Parts: [`server`] (hyper on tokio, with its timeouts and limits),
//! [`http`] (requests, replies, parsers), [`access`] (host, origin,
//! cookie, CSRF, invite and sign-in limits), [`limit`] (back-off, token
//! buckets, the log's limit), [`routes`] (the handlers), [`app`] (the
//! shared state), [`source`] (where segments come from and where aggregates
//! go: the ends a live training will plug into), [`stats`] (the progress page
//! and `rater_metrics.csv`), [`tasks`] (what "good" means for each task).
//!
//! # Holding up under hostile clients
//!
//! - HTTP: hyper 1 on tokio ([`server`]), chosen over axum because the
//!   routing is already ours ([`routes`]) and hyper's own builder exposes the
//!   header-read timer (axum's `serve` does not). Bodies are limited and
//!   timed, declared lengths above the limit are refused unread,
//!   connections are counted (in all and per client address) and aged out,
//!   a connection idle for 5 s is closed, a handler panic answers 500, and
//!   4xx answers reach the log at a bounded rate. On loopback, debug build,
//!   2 shared cores: about 1,500 `GET /api/next` per second from 20
//!   concurrent clients (a new connection each, every request a lease
//!   write); with 100 idle or half-header connections open the page answers
//!   in well under 10 ms (`load_figures` in `raters/tests/web.rs`).
//! - Sessions ([`crate::store`]): a few per person, expiring
//!   (`--session-hours`), revoked by sign-out; a taken name needs its
//!   personal code, and the right code always works; wrong codes back off
//!   per client and per name, new names are limited per client
//!   ([`access`]); `--invite` has a minimum strength.
//! - Names ([`crate::store::names`]): NFKC, any case the same person;
//!   invisible and bidi characters, mixed scripts and look-alikes of taken
//!   names refused.
//! - Work: `/api/next` leases the clip to the person for `--lease-seconds`,
//!   so a clip that asks for k ratings is shown to at most k people at
//!   once; a person holds at most [`crate::store::MAX_LEASES`] clips, and
//!   a rating is taken only of a clip leased to its rater (or shown to them
//!   and not taken by others since).
//! - Videos are served only for segments in the store, only as plain files
//!   (no links); a failed render's reason goes to the log, not the client.
//!
//! Two ways to start it:
//!
//! - `--segments FILE`: segments saved earlier (a segments file). The store,
//!   the video cache and the metrics live in a state directory, by default
//!   `FILE.rater/`.
//! - `--run-dir RUN`: the run's `config.toml` sets the classes, labels,
//!   ratings per segment and aggregation; the store is `RUN/ratings.sqlite`,
//!   videos `RUN/videos/`, and segments come from `RUN/segments.jsonl`,
//!   followed as it grows. **Not yet:** a live training does not write that
//!   file, and the aggregates reach no learner — the learner/rater transport
//!   (iceoryx2) cannot be built here yet; it will be another
//!   [`source::QuerySource`] and [`source::RatingSink`].

pub mod access;
pub mod app;
pub mod http;
pub mod limit;
pub mod routes;
pub mod server;
pub mod source;
pub mod stats;
pub mod tasks;

use crate::store::Store;
use crate::video::VideoCache;
use app::{App, Settings};
use mlrl_shared::config::{
    check_classes, check_labels, check_ratings_per_segment, default_labels, Aggregate, Config,
};
use mlrl_shared::run_dir::{CONFIG, RATINGS_DB, VIDEOS};
use mlrl_shared::segments_file::SegmentRecord;
use mlrl_shared::{input_error, InputError};
use source::{NoLearner, SegmentsFile};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

/// The segments file a run directory's rater reads (and a live training
/// will write, once the transport exists).
pub use mlrl_shared::run_dir::SEGMENTS as RUN_SEGMENTS;

/// How ratings are gathered.
#[derive(Debug, Clone, PartialEq)]
pub struct Rating {
    pub classes: u32,
    pub labels: Vec<String>,
    pub ratings_per_segment: u32,
    pub aggregate: Aggregate,
}

impl Rating {
    /// Checks the values; errors name the flag.
    pub fn new(
        classes: u32,
        labels: Option<Vec<String>>,
        ratings_per_segment: u32,
        aggregate: Aggregate,
    ) -> Result<Rating, InputError> {
        check_classes("--classes", classes)?;
        check_ratings_per_segment("--ratings-per-segment", ratings_per_segment)?;
        let labels = match labels {
            None => default_labels(classes),
            Some(l) => {
                check_labels(("--labels", &l), ("--classes", classes))?;
                l.into_iter().map(|s| s.trim().to_string()).collect()
            }
        };
        Ok(Rating {
            classes,
            labels,
            ratings_per_segment,
            aggregate,
        })
    }
}

/// What `mlrl-rater web` serves.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// The segments file and whether to follow it as it grows.
    pub segments: PathBuf,
    pub follow: bool,
    /// Holds `ratings.sqlite`, `videos/`, `rater_metrics.csv`, `rater_secret`.
    pub state_dir: PathBuf,
    pub rating: Rating,
    pub bind: SocketAddr,
    /// The sign-in code; generated when binding beyond loopback without one.
    pub invite: Option<String>,
    /// How long a sign-in lasts.
    pub session_ttl: Duration,
    /// How long `/api/next` holds a clip for the person it showed it to.
    pub lease: Duration,
    /// The HTTP server's timeouts and limits.
    pub limits: server::Limits,
}

/// How long a sign-in lasts by default.
pub const DEFAULT_SESSION_TTL: Duration = crate::store::DEFAULT_SESSION_TTL;
/// How long a clip is held for the person shown it, by default.
pub const DEFAULT_LEASE: Duration = Duration::from_secs(180);

impl Options {
    /// `--segments FILE`: the state directory defaults to `FILE.rater/`.
    pub fn for_segments(
        file: &Path,
        state_dir: Option<PathBuf>,
        rating: Rating,
        bind: SocketAddr,
    ) -> Options {
        let state_dir = state_dir.unwrap_or_else(|| {
            let mut name = file.as_os_str().to_owned();
            name.push(".rater");
            PathBuf::from(name)
        });
        Options {
            segments: file.to_path_buf(),
            follow: false,
            state_dir,
            rating,
            bind,
            invite: None,
            session_ttl: DEFAULT_SESSION_TTL,
            lease: DEFAULT_LEASE,
            limits: server::Limits::default(),
        }
    }

    /// `--run-dir RUN`: the rating settings from `RUN/config.toml`, segments
    /// from `RUN/segments.jsonl`.
    pub fn for_run_dir(run: &Path, bind: SocketAddr) -> Result<Options, InputError> {
        if !run.is_dir() {
            return Err(input_error!(
                "--run-dir {}: no such directory",
                run.display()
            ));
        }
        let config = Config::load(run.join(CONFIG), &[])?;
        let segments = run.join(RUN_SEGMENTS);
        if !segments.is_file() {
            return Err(input_error!(
                "{} has no {RUN_SEGMENTS} and no training has started there: there is nothing \
                 to rate yet. Start its training (`mlrl train --run-dir {}`) and this rater \
                 attaches to it, or rate saved segments with `--segments FILE` (or put them at {})",
                run.display(),
                run.display(),
                segments.display()
            ));
        }
        let r = &config.rating;
        let rating = Rating::new(
            r.classes,
            Some(r.labels()),
            r.ratings_per_segment,
            r.aggregate,
        )?;
        Ok(Options {
            segments,
            follow: true,
            state_dir: run.to_path_buf(),
            rating,
            bind,
            invite: None,
            session_ttl: DEFAULT_SESSION_TTL,
            lease: DEFAULT_LEASE,
            limits: server::Limits::default(),
        })
    }
}

impl Options {
    /// What every rater attached to these options starts from: the segments
    /// source with the segments already in it, and the store in the state
    /// directory (made if needed). The web rater and the simulated rater
    /// both start here.
    pub fn open(&self) -> anyhow::Result<(SegmentsFile, Vec<SegmentRecord>, Store)> {
        let (source, first) = SegmentsFile::open(&self.segments, self.follow)?;
        std::fs::create_dir_all(&self.state_dir).map_err(|e| {
            input_error!(
                "cannot make the state directory {}: {e}",
                self.state_dir.display()
            )
        })?;
        let store = Store::open(&self.state_dir.join(RATINGS_DB), self.rating.aggregate)?;
        Ok((source, first, store))
    }
}

/// A started web rater.
pub struct Running {
    /// `http://ADDR/`, with the port actually bound.
    pub url: String,
    pub addr: SocketAddr,
    /// The invite code sign-in needs, if any.
    pub invite: Option<String>,
    pub app: Arc<App>,
    server: server::Server,
}

impl Running {
    /// Serves until the process ends; an error if the server stopped (it
    /// could no longer accept connections).
    pub fn wait(self) -> anyhow::Result<()> {
        self.server.wait()
    }

    /// Stops accepting requests (tests).
    pub fn stop(self) {
        self.server.stop()
    }
}

/// Opens the store and the video cache, adds the segments, binds and serves.
/// Input problems (the segments file, the address, a weak invite code) are
/// [`InputError`]s.
pub fn start(opts: Options) -> anyhow::Result<Running> {
    let invite = match (&opts.invite, opts.bind.ip().is_loopback()) {
        (Some(code), _) if code.trim().is_empty() => {
            return Err(input_error!("--invite: the code must not be empty").into())
        }
        (Some(code), _) => {
            access::check_invite_strength(code.trim()).map_err(InputError)?;
            Some(code.trim().to_string())
        }
        (None, true) => None,
        (None, false) => Some(access::make_invite()),
    };
    let (source, first, store) = opts.open()?;
    let store = store.with_session_ttl(opts.session_ttl);
    let videos = VideoCache::new(&opts.state_dir.join(VIDEOS))?;
    let secret = access::load_or_make_secret(&opts.state_dir)?;
    let listener =
        server::bind(opts.bind).map_err(|e| input_error!("cannot listen on {}: {e}", opts.bind))?;
    let addr = listener.local_addr()?;
    let settings = Settings {
        classes: opts.rating.classes,
        labels: opts.rating.labels.clone(),
        ratings_per_segment: opts.rating.ratings_per_segment,
        metrics_path: opts.state_dir.join(stats::RATER_METRICS),
        lease: opts.lease,
    };
    let app = Arc::new(App::new(
        store,
        videos,
        access::Access::new(secret, addr, invite.clone()),
        settings,
    ));
    app.add_segments(first)?;
    {
        let app = Arc::clone(&app);
        std::thread::Builder::new()
            .name("mlrl-rater-pump".into())
            .spawn(move || {
                source::pump_forever(
                    &app,
                    Box::new(source),
                    Box::new(NoLearner),
                    Duration::from_secs(1),
                )
            })?;
    }
    let handler: server::Handler = {
        let app = Arc::clone(&app);
        Arc::new(move |req| routes::handle(&app, &req))
    };
    let server = server::serve(listener, opts.limits, handler)?;
    Ok(Running {
        url: format!("http://{addr}/"),
        addr,
        invite,
        app,
        server,
    })
}
