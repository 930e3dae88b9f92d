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
//! shared state), [`pump`] (the thread that moves segments in from the
//! rater's ends and aggregates out to them, [`crate::ends`]), [`stats`]
//! (the progress page and `rater_metrics.csv`), [`tasks`] (what "good"
//! means for each task).
//!
//! # Holding up under hostile clients
//!
//! - HTTP: hyper 1 on tokio ([`server`]), chosen over axum because the
//!   routing is already ours ([`routes`]) and hyper's own builder exposes the
//!   header-read timer (axum's `serve` does not). Bodies are limited and
//!   timed, declared lengths above the limit are refused unread,
//!   connections are counted (in all and per client address) and aged out,
//!   a connection idle for 5 s is closed (and the one idle longest at once
//!   when the server is full, so idle connections of many addresses cannot
//!   make others wait), a handler panic answers 500, and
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
//!   once; a person holds at most [`crate::store::MAX_LEASES`] clips, all
//!   the names signed in from one address together at most
//!   [`crate::store::MAX_LEASES_PER_ADDRESS`] (names are cheap: without it
//!   one address with a few throwaway names held every clip), and a rating is taken only of a clip leased to its rater (or shown to them
//!   and not taken by others since).
//! - Videos are served only for segments in the store, only as plain files
//!   (no links); a failed render's reason goes to the log, not the client.
//!
//! Two ways to start it ([`crate::ends::Options::resolve`]):
//!
//! - `--segments FILE`: segments saved earlier (a segments file). The store,
//!   the video cache and the metrics live in a state directory, by default
//!   `FILE.rater/`.
//! - `--run-dir RUN`: the run's `config.toml` sets the classes, labels,
//!   ratings per segment and aggregation; the store is `RUN/ratings.sqlite`,
//!   videos `RUN/videos/`, and segments come from the run's live training
//!   whenever it is live ([`crate::live`], the aggregates going back to its
//!   learner) and from `RUN/segments.jsonl`, followed as it grows.

pub mod access;
pub mod app;
pub mod http;
pub mod limit;
pub mod pump;
pub mod routes;
pub mod server;
pub mod stats;
pub mod tasks;

use crate::ends::{self, NoLearner};
use crate::video::VideoCache;
use app::{App, Settings};
use mlrl_shared::run_dir::VIDEOS;
use mlrl_shared::{input_error, InputError};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

/// What `mlrl-rater web` serves.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// What it rates: the segments, the state directory, the rating
    /// settings, the run ([`ends::Options::resolve`]).
    pub rater: ends::Options,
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
    /// Serving `rater` on `bind`, with the default sign-in, lease and limits.
    pub fn new(rater: ends::Options, bind: SocketAddr) -> Options {
        Options {
            rater,
            bind,
            invite: None,
            session_ttl: DEFAULT_SESSION_TTL,
            lease: DEFAULT_LEASE,
            limits: server::Limits::default(),
        }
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
    let rater = &opts.rater;
    let (source, first, store) = rater.open()?;
    let store = store.with_session_ttl(opts.session_ttl);
    let videos = VideoCache::new(&rater.state_dir.join(VIDEOS))?;
    let secret = access::load_or_make_secret(&rater.state_dir)?;
    let listener =
        server::bind(opts.bind).map_err(|e| input_error!("cannot listen on {}: {e}", opts.bind))?;
    let addr = listener.local_addr()?;
    let settings = Settings {
        classes: rater.rating.classes,
        labels: rater.rating.labels.clone(),
        ratings_per_segment: rater.rating.ratings_per_segment,
        metrics_path: rater.state_dir.join(stats::RATER_METRICS),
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
        let run = rater.run.clone();
        std::thread::Builder::new()
            .name("mlrl-rater-pump".into())
            .spawn(move || {
                pump::pump_forever(
                    &app,
                    run.as_deref(),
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
