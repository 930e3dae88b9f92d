//! The web rater's routes. Every request passes the checks of
//! [`super::access`]; every input is validated and a bad one gets a 4xx with
//! `{"error": "..."}` saying what is wrong.
//!
//! | route | what |
//! |---|---|
//! | `GET /` | the page (sign-in, then rating) |
//! | `GET /static/<file>` | the page's script and style (embedded; nothing else is served) |
//! | `GET /api/session` | `{signed_in, name?, csrf?, invite_required}` |
//! | `POST /api/signin` | `{name, invite?, code?}` → sets the sign-in cookie; `{name, csrf, code?}` (`code`: the new name's personal code, shown once); a taken name needs its `code`, a new one the `invite` |
//! | `POST /api/signout` | ends the session on the server and clears the cookie |
//! | `GET /api/next?exclude=a,b` | the next clip for this person, leased to them for a while, or `{"state": "empty"}` (also while the raters of this client address hold `MAX_LEASES_PER_ADDRESS` clips together); `exclude` names clips they were shown whose ratings the page holds |
//! | `GET /video/<id>.webm` | the clip's video (ranges supported); 202 while it is being made |
//! | `POST /api/rate` | `{segment, class}`: only of a clip leased to them (or shown, and not taken by others since) |
//! | `POST /api/skip` | `{segment}` |
//! | `GET /stats`, `GET /api/stats` | progress and agreement (sign-in needed when an invite is) |

use super::access::{cookie_header, COOKIE};
use super::app::App;
use super::http::{byte_range, percent_decode, ApiError, ByteRange, Incoming, Reply};
use super::{stats, tasks};
use crate::store::{names, Counts, Rater, SegmentMeta, StoreError, MAX_LEASES_PER_ADDRESS};
use crate::video::VideoStatus;
use mlrl_shared::config::default_labels;
use mlrl_shared::segments_file::valid_id;
use serde::Deserialize;
use serde_json::json;
use std::time::Duration;

/// The page's files, embedded in the binary: `(name, content type, bytes)`.
pub const STATIC_FILES: [(&str, &str, &str); 4] = [
    (
        "index.html",
        "text/html; charset=utf-8",
        include_str!("static/index.html"),
    ),
    (
        "app.js",
        "text/javascript; charset=utf-8",
        include_str!("static/app.js"),
    ),
    (
        "style.css",
        "text/css; charset=utf-8",
        include_str!("static/style.css"),
    ),
    ("icon.svg", "image/svg+xml", include_str!("static/icon.svg")),
];

/// How many ids `/api/next?exclude=` may name.
const MAX_EXCLUDE: usize = 32;

/// Answers one request.
pub fn handle(app: &App, req: &Incoming) -> Reply {
    match route(app, req) {
        Ok(r) | Err(r) => r,
    }
}

fn route(app: &App, req: &Incoming) -> Result<Reply, Reply> {
    app.access.check_host(req)?;
    let path = req.path.as_str();
    match path {
        "/" => {
            method(req, "GET")?;
            Ok(static_reply("index.html").expect("embedded"))
        }
        "/stats" => {
            method(req, "GET")?;
            stats_gate(app, req)?;
            let (c, p, a, run) = stats_now(app)?;
            let run = run.as_ref().map(Option::as_ref);
            Ok(Reply::html(stats::stats_html(
                &c,
                &p,
                a,
                run,
                &app.settings.labels,
            )))
        }
        "/api/stats" => {
            method(req, "GET")?;
            stats_gate(app, req)?;
            let (c, p, a, run) = stats_now(app)?;
            let run = run.as_ref().and_then(Option::as_ref);
            Ok(Reply::json(200, &stats::stats_json(&c, &p, a, run)))
        }
        "/api/session" => {
            method(req, "GET")?;
            session(app, req)
        }
        "/api/signin" => {
            method(req, "POST")?;
            sign_in(app, req)
        }
        "/api/signout" => {
            method(req, "POST")?;
            let (_, token) = post_auth(app, req)?;
            app.store().sign_out(&token).map_err(db)?;
            Ok(Reply::json(200, &json!({"ok": true}))
                .with_header("Set-Cookie", cookie_header(None, Duration::ZERO)))
        }
        "/api/next" => {
            method(req, "GET")?;
            Ok(next(app, req)?)
        }
        "/api/rate" => {
            method(req, "POST")?;
            Ok(rate(app, req)?)
        }
        "/api/skip" => {
            method(req, "POST")?;
            Ok(skip(app, req)?)
        }
        _ if path.starts_with("/static/") => {
            method(req, "GET")?;
            let name = percent_decode(&path["/static/".len()..]);
            name.as_deref()
                .and_then(static_reply)
                .ok_or_else(|| ApiError::new(404, "no such file").into())
        }
        _ if path.starts_with("/video/") => {
            method(req, "GET")?;
            Ok(video(app, req, &path["/video/".len()..])?)
        }
        _ => Err(ApiError::new(
            404,
            format!("nothing here: {path:?} is not a page of this rater"),
        )
        .into()),
    }
}

/// Rejects a method other than `allowed` (HEAD counts as GET) with 405.
fn method(req: &Incoming, allowed: &str) -> Result<(), Reply> {
    let m = req.method.as_str();
    if m == allowed || (allowed == "GET" && m == "HEAD") {
        return Ok(());
    }
    let e = ApiError::new(
        405,
        format!("{} does not take {m}: use {allowed}", req.path),
    );
    Err(Reply::from(e).with_header("Allow", allowed))
}

/// A static file by exact name; anything else (`..`, `/`, encoded or not) is none.
pub fn static_reply(name: &str) -> Option<Reply> {
    let (_, ctype, body) = STATIC_FILES.iter().find(|(n, _, _)| *n == name)?;
    Some(Reply::new(200, ctype, body.as_bytes().to_vec()).with_cache("no-cache"))
}

/// A store error: bad input is the client's (400), the database ours (500).
fn store_err(e: StoreError) -> ApiError {
    match e {
        StoreError::Invalid(msg) => ApiError::new(400, msg),
        StoreError::Db(_) => db(e),
    }
}

fn db(e: StoreError) -> ApiError {
    tracing::error!("mlrl-rater: {e}");
    ApiError::new(
        500,
        "the rating database failed; the error is in the rater's log",
    )
}

/// The signed-in person and their token, from the cookie.
fn signed_in(app: &App, req: &Incoming) -> Result<(Rater, String), ApiError> {
    let Some(token) = req.cookie(COOKIE).filter(|t| !t.is_empty()) else {
        return Err(ApiError::new(
            401,
            "not signed in: sign in with your name first",
        ));
    };
    match app.store().rater_by_token(token).map_err(db)? {
        Some(r) => Ok((r, token.to_string())),
        None => Err(ApiError::new(
            401,
            "this sign-in is no longer valid (you signed out, it expired, or the rating \
             database is new): sign in again",
        )),
    }
}

/// A POST by a signed-in person: JSON, same origin, the right CSRF token.
/// The person and their sign-in token.
fn post_auth(app: &App, req: &Incoming) -> Result<(Rater, String), ApiError> {
    app.access.check_post(req)?;
    let (rater, token) = signed_in(app, req)?;
    app.access.check_csrf(req, &token)?;
    Ok((rater, token))
}

fn stats_gate(app: &App, req: &Incoming) -> Result<(), ApiError> {
    if app.access.invite_required() {
        signed_in(app, req)?;
    }
    Ok(())
}

fn session(app: &App, req: &Incoming) -> Result<Reply, Reply> {
    let invite = app.access.invite_required();
    Ok(match signed_in(app, req) {
        Ok((rater, token)) => Reply::json(
            200,
            &json!({"signed_in": true, "name": rater.name, "csrf": app.access.csrf_for(&token),
                    "invite_required": invite}),
        ),
        Err(e) if e.status == 401 => {
            Reply::json(200, &json!({"signed_in": false, "invite_required": invite}))
        }
        Err(e) => return Err(e.into()),
    })
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SignIn {
    name: String,
    #[serde(default)]
    invite: Option<String>,
    /// The personal code of a name signed into before.
    #[serde(default)]
    code: Option<String>,
}

/// An optional text field, trimmed; `None` if absent or blank.
fn given(v: &Option<String>) -> Option<&str> {
    v.as_deref().map(str::trim).filter(|v| !v.is_empty())
}

/// 429 with `Retry-After`: `what` must wait `wait`.
fn too_many(what: &str, wait: Duration) -> Reply {
    let secs = wait.as_secs_f64().ceil().max(1.0) as u64;
    Reply::from(ApiError::new(
        429,
        format!("{what}: wait {secs} s before trying again"),
    ))
    .with_header("Retry-After", secs.to_string())
}

/// Signing in (see [`super::access`]'s module doc for the limits): a taken
/// name with its right code always signs in; a wrong code counts against
/// the name and the client address; a new name needs the invite (if any)
/// and a sign-up of the address's allowance.
fn sign_in(app: &App, req: &Incoming) -> Result<Reply, Reply> {
    app.access.check_post(req)?;
    let body: SignIn = req.json()?;
    let (failures, store) = (&app.access.failures, app.store());
    let peer_key = format!("peer:{}", req.peer.map_or("-".into(), |p| p.to_string()));
    let name_key = format!("name:{}", names::key(&body.name));
    let code = given(&body.code);
    let session = if !store.is_new_name(&body.name).map_err(db)? {
        let session = store
            .sign_in_with_code(&body.name, code)
            .map_err(store_err)?;
        match (session, code) {
            (Some(session), _) => session,
            (None, None) => {
                // Strangers (no invite) learn nothing of which names are taken.
                app.access.check_invite(body.invite.as_deref())?;
                return Err(ApiError::new(
                    403,
                    format!(
                        "the name {:?} is taken: if it is yours, type the personal code you were \
                         shown when you first signed in; if not, choose another name",
                        body.name.trim()
                    ),
                )
                .into());
            }
            (None, Some(_)) => {
                for key in [&peer_key, &name_key] {
                    failures
                        .check(key)
                        .map_err(|w| too_many("too many wrong codes", w))?;
                }
                failures.fail(&peer_key);
                failures.fail(&name_key);
                return Err(ApiError::new(
                    403,
                    format!("that is not the personal code of {:?}", body.name.trim()),
                )
                .into());
            }
        }
    } else {
        failures
            .check(&peer_key)
            .map_err(|w| too_many("too many wrong codes from here", w))?;
        if let Err(e) = app.access.check_invite(body.invite.as_deref()) {
            if given(&body.invite).is_some() {
                failures.fail(&peer_key);
            }
            return Err(e.into());
        }
        app.access
            .signups
            .take(&peer_key)
            .map_err(|w| too_many("too many new names from this address", w))?;
        match store
            .sign_in_with_code(&body.name, None)
            .map_err(store_err)?
        {
            Some(session) => session,
            // Claimed by someone else a moment ago.
            None => {
                return Err(ApiError::new(409, "that name was just taken: choose another").into())
            }
        }
    };
    let mut reply =
        json!({"name": session.rater.name, "csrf": app.access.csrf_for(&session.token)});
    if let Some(code) = &session.code {
        reply["code"] = json!(code);
    }
    let cookie = cookie_header(Some(&session.token), app.store().session_ttl());
    Ok(Reply::json(200, &reply).with_header("Set-Cookie", cookie))
}

/// What the stats page and API show: counts, ratings per rater, α, and
/// the training's progress when the store is a run directory's.
type StatsNow = (
    Counts,
    Vec<(String, usize)>,
    Option<f64>,
    Option<Option<stats::RunProgress>>,
);

/// The store's counts, ratings per rater and α, and the run's progress
/// (`rating_metrics.csv`; one that does not read is shown as none yet, and
/// said on stderr), for the stats page and API.
fn stats_now(app: &App) -> Result<StatsNow, ApiError> {
    let s = app.store();
    let run = crate::ends::run_dir_of_store(s.path()).map(|dir| {
        stats::run_progress(&dir).unwrap_or_else(|e| {
            tracing::error!("mlrl-rater: {e}");
            None
        })
    });
    Ok((
        s.counts().map_err(db)?,
        s.per_rater().map_err(db)?,
        s.alpha().map_err(db)?,
        run,
    ))
}

fn next(app: &App, req: &Incoming) -> Result<Reply, ApiError> {
    let (rater, _) = signed_in(app, req)?;
    let exclude: Vec<String> = req
        .query_param("exclude")
        .unwrap_or_default()
        .split(',')
        .filter(|s| !s.is_empty())
        .map(String::from)
        .collect();
    if exclude.len() > MAX_EXCLUDE {
        return Err(ApiError::new(
            400,
            format!("exclude names more than {MAX_EXCLUDE} clips"),
        ));
    }
    let store = app.store();
    let waiting = store.waiting_for(rater.id).map_err(store_err)?;
    let waiting = waiting.saturating_sub(exclude.len());
    let Some(seg) = store
        .lease_next_from(
            rater.id,
            &exclude,
            app.settings.lease,
            &req.peer.map_or_else(|| "-".to_string(), |p| p.to_string()),
            MAX_LEASES_PER_ADDRESS,
        )
        .map_err(store_err)?
    else {
        if exclude.is_empty() {
            return Ok(Reply::json(200, &json!({"state": "empty", "waiting": 0})));
        }
        // Nothing but the clips whose ratings the page holds (the undo
        // window): it sends them, then asks again.
        return Ok(Reply::json(
            200,
            &json!({"state": "pending", "waiting": waiting}),
        ));
    };
    // Queue its video first if this process has not (a no-op otherwise).
    app.with_segment(&seg.id, |rec| app.videos.request(rec));
    Ok(Reply::json(200, &segment_json(app, &seg, waiting)))
}

fn segment_json(app: &App, seg: &SegmentMeta, waiting: usize) -> serde_json::Value {
    let (title, good) = tasks::describe(&seg.task).unwrap_or(("A task", "Do the task well."));
    let labels = if app.settings.labels.len() == seg.n_classes as usize {
        app.settings.labels.clone()
    } else {
        default_labels(seg.n_classes)
    };
    json!({
        "state": "segment",
        "segment": seg.id,
        "title": title,
        "good": good,
        "labels": labels,
        "classes": seg.n_classes,
        "waiting": waiting,
        "video": format!("/video/{}.webm", seg.id),
    })
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RateBody {
    segment: String,
    class: i64,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SkipBody {
    segment: String,
}

/// The segment a body names, which must be in the store.
fn known_segment(app: &App, id: &str) -> Result<SegmentMeta, ApiError> {
    let unknown = || {
        ApiError::new(
            400,
            format!("unknown segment {id:?}: it is not one of the clips to rate"),
        )
    };
    if !valid_id(id) {
        return Err(unknown());
    }
    app.store().segment(id).map_err(db)?.ok_or_else(unknown)
}

fn rate(app: &App, req: &Incoming) -> Result<Reply, ApiError> {
    let (rater, _) = post_auth(app, req)?;
    let body: RateBody = req.json()?;
    let seg = known_segment(app, &body.segment)?;
    let n = i64::from(seg.n_classes);
    if !(0..n).contains(&body.class) {
        return Err(ApiError::new(
            400,
            format!(
                "class {} is out of range: expected 0 to {} ({n} classes)",
                body.class,
                n - 1
            ),
        ));
    }
    let class = body.class as u32;
    let store = app.store();
    let already = match store.rate_leased(rater.id, &seg.id, class) {
        Ok(Some(_aggregated)) => {
            app.record_metrics();
            false
        }
        Ok(None) => false,
        Err(StoreError::Invalid(msg)) => {
            // A retry of a rating that was stored but whose answer was lost
            // (the process stopped, the network dropped) is a success.
            match store.rating_of(rater.id, &seg.id).map_err(db)? {
                Some(c) if c == class => true,
                Some(_) => {
                    return Err(ApiError::new(
                        409,
                        "you have already rated this clip differently",
                    ))
                }
                None => return Err(ApiError::new(409, msg)),
            }
        }
        Err(e) => return Err(db(e)),
    };
    let waiting = store.waiting_for(rater.id).map_err(store_err)?;
    Ok(Reply::json(
        200,
        &json!({"ok": true, "already": already, "waiting": waiting}),
    ))
}

fn skip(app: &App, req: &Incoming) -> Result<Reply, ApiError> {
    let (rater, _) = post_auth(app, req)?;
    let body: SkipBody = req.json()?;
    let seg = known_segment(app, &body.segment)?;
    app.store().skip(rater.id, &seg.id).map_err(store_err)?;
    let waiting = app.store().waiting_for(rater.id).map_err(store_err)?;
    Ok(Reply::json(200, &json!({"ok": true, "waiting": waiting})))
}

fn video(app: &App, req: &Incoming, name: &str) -> Result<Reply, ApiError> {
    signed_in(app, req)?;
    let no_video = || ApiError::new(404, "no such clip");
    let id = name
        .strip_suffix(".webm")
        .filter(|id| valid_id(id))
        .ok_or_else(no_video)?;
    // Only the videos of the segments being rated, whatever else is in the folder.
    if app.store().segment(id).map_err(db)?.is_none() {
        return Err(no_video());
    }
    let status = match app.videos.status(id) {
        VideoStatus::Missing => match app.with_segment(id, |rec| app.videos.request(rec)) {
            Some(()) => app.videos.status(id),
            None => return Err(no_video()),
        },
        s => s,
    };
    match status {
        VideoStatus::Ready => {}
        VideoStatus::Queued | VideoStatus::Missing => {
            let body = json!({"state": "rendering", "message": "the clip is being made; try again in a moment"});
            return Ok(Reply::json(202, &body).with_header("Retry-After", "1"));
        }
        VideoStatus::Failed(e) => {
            // The reason names files and ffmpeg's output: for the log only.
            tracing::error!("mlrl-rater: the video of {id} could not be made: {e}");
            return Err(ApiError::new(
                500,
                "this clip could not be made into a video; the reason is in the rater's log",
            ));
        }
    }
    let path = app.videos.path(id);
    // A plain file only: a link in the folder is not followed.
    match std::fs::symlink_metadata(&path) {
        Ok(m) if m.file_type().is_file() => {}
        _ => {
            tracing::error!(
                "mlrl-rater: {} is not a plain file: not served",
                path.display()
            );
            return Err(no_video());
        }
    }
    let bytes = std::fs::read(&path).map_err(|e| {
        tracing::error!("mlrl-rater: reading the video of {id}: {e}");
        ApiError::new(500, "the clip's video could not be read")
    })?;
    let len = bytes.len();
    let reply = match byte_range(req.header("range"), len) {
        ByteRange::Whole => Reply::new(200, "video/webm", bytes),
        ByteRange::Part(a, b) => Reply::new(206, "video/webm", bytes[a..=b].to_vec())
            .with_header("Content-Range", format!("bytes {a}-{b}/{len}")),
        ByteRange::Unsatisfiable => Reply::new(416, "video/webm", Vec::new())
            .with_header("Content-Range", format!("bytes */{len}")),
    };
    Ok(reply
        .with_header("Accept-Ranges", "bytes")
        .with_cache("private, max-age=86400"))
}
