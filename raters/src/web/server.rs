//! The web rater's HTTP server: hyper 1 (HTTP/1.1) on a tokio runtime of its
//! own thread, in front of a synchronous handler (`Incoming` → `Reply`).
//!
//! Limits hold by construction ([`Limits`]): a request's headers get
//! `header_timeout`; a connection with no request in flight closes after
//! `idle_timeout` without one (a keep-alive connection that only waits, or
//! one whose request never completes); a body gets `body_timeout` and at
//! most [`MAX_BODY`] bytes, and a declared `Content-Length` above that is
//! refused (413, connection closed) before any of it is read, so no length
//! a client declares is ever allocated; at most `max_connections`
//! connections are served at once, at most `max_per_client` from one
//! address (more are closed at once, unread, so one client cannot fill the
//! server), and each lives at most `connection_lifetime`. When all
//! `max_connections` are open, a new connection makes room: the one idle
//! longest (no request in flight: most often a keep-alive connection that
//! only waits) is shut down as the idle timeout would shut it, only
//! sooner, so many addresses, each within its share, cannot together fill
//! the server with idle connections and make honest requests wait out the
//! idle timeout (issue 29). Only while every connection has a request in
//! flight does a new one wait (the rest in the kernel's backlog); it looks
//! for an idle one again every 100 ms. A waiting connection costs a small
//! task, not a thread, so idle or half-sent requests hold nothing that
//! others need.
//! The handler runs on tokio's blocking pool (it uses SQLite), at most
//! `max_handlers` at once; a handler that panics answers 500 and the server
//! goes on. Answers of 4xx are logged at most [`LOG_4XX_PER_MINUTE`] a
//! minute (a count of the rest follows); 5xx always.
//!
//! A client is an address: behind a proxy every person is one client, and
//! `max_per_client` should be raised to the proxy's share (and the clips
//! one address may hold at once, `crate::store::MAX_LEASES_PER_ADDRESS`,
//! are shared by everyone behind it).

use super::http::{split_url, too_large, ApiError, Incoming, Reply, MAX_BODY};
use super::limit::LogLimit;
use http_body_util::{BodyExt, Full, LengthLimitError, Limited};
use hyper::body::Bytes;
use hyper::header::{HeaderName, HeaderValue, CONNECTION, CONTENT_LENGTH};
use hyper::{Request, Response, StatusCode};
use hyper_util::rt::{TokioIo, TokioTimer};
use std::collections::HashMap;
use std::convert::Infallible;
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::sync::{oneshot, Semaphore};

/// What the server allows each client.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// For a request's headers to arrive, and for an idle connection to send its next request.
    pub header_timeout: Duration,
    /// For a request's body to arrive.
    pub body_timeout: Duration,
    /// Connections served at once.
    pub max_connections: usize,
    /// Handler calls running at once.
    pub max_handlers: usize,
    /// The longest a connection stays open.
    pub connection_lifetime: Duration,
    /// Connections served at once from one client address.
    pub max_per_client: usize,
    /// How long a connection with no request in flight stays open.
    pub idle_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Limits {
        Limits {
            header_timeout: Duration::from_secs(10),
            body_timeout: Duration::from_secs(10),
            max_connections: 512,
            max_handlers: 32,
            connection_lifetime: Duration::from_secs(300),
            max_per_client: 16,
            idle_timeout: Duration::from_secs(5),
        }
    }
}

/// At most this many 4xx answers a minute are logged.
pub const LOG_4XX_PER_MINUTE: u32 = 30;

/// What answers each request.
pub type Handler = Arc<dyn Fn(Incoming) -> Reply + Send + Sync>;

/// A running server.
pub struct Server {
    /// The address bound (with the port actually chosen).
    pub addr: SocketAddr,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<std::io::Result<()>>>,
}

impl Server {
    /// Serves until the server stops: an error if it could no longer accept
    /// connections, or was stopped.
    pub fn wait(mut self) -> anyhow::Result<()> {
        let thread = self.thread.take().expect("joined once");
        match thread.join() {
            Ok(Ok(())) => Err(anyhow::anyhow!("the HTTP server was stopped")),
            Ok(Err(e)) => Err(anyhow::anyhow!("the HTTP server stopped: {e}")),
            Err(_) => Err(anyhow::anyhow!("the HTTP server's thread panicked")),
        }
    }

    /// Stops accepting and drops the open connections.
    pub fn stop(mut self) {
        self.shut();
    }

    fn shut(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shut();
    }
}

/// Binds `addr` (an input error names it if that fails).
pub fn bind(addr: SocketAddr) -> std::io::Result<std::net::TcpListener> {
    std::net::TcpListener::bind(addr)
}

/// Serves `listener` with `handler` under `limits`, on a thread of its own.
pub fn serve(
    listener: std::net::TcpListener,
    limits: Limits,
    handler: Handler,
) -> std::io::Result<Server> {
    let addr = listener.local_addr()?;
    listener.set_nonblocking(true)?;
    let threads = std::thread::available_parallelism()
        .map_or(2, |n| n.get())
        .clamp(2, 8);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(threads)
        .max_blocking_threads(limits.max_handlers.max(1))
        .thread_name("mlrl-rater-http")
        .enable_all()
        .build()?;
    let (stop, stopped) = oneshot::channel();
    let thread = std::thread::Builder::new()
        .name("mlrl-rater-accept".into())
        .spawn(move || {
            let result = runtime.block_on(accept_loop(listener, limits, handler, stopped));
            runtime.shutdown_timeout(Duration::from_millis(100));
            result
        })?;
    Ok(Server {
        addr,
        stop: Some(stop),
        thread: Some(thread),
    })
}

async fn accept_loop(
    listener: std::net::TcpListener,
    limits: Limits,
    handler: Handler,
    mut stopped: oneshot::Receiver<()>,
) -> std::io::Result<()> {
    let listener = tokio::net::TcpListener::from_std(listener)?;
    let connections = Arc::new(Semaphore::new(limits.max_connections.max(1)));
    let handlers = Arc::new(Semaphore::new(limits.max_handlers.max(1)));
    let clients = Clients::default();
    let log = Arc::new(LogLimit::new(LOG_4XX_PER_MINUTE, Duration::from_secs(60)));
    let open = Open::default();
    loop {
        let (stream, peer) = tokio::select! {
            r = listener.accept() => match r {
                Ok(c) => c,
                Err(e) => {
                    // Out of file descriptors, a connection reset before
                    // accept: wait a little and go on.
                    tracing::error!("mlrl-rater: accept: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = &mut stopped => return Ok(()),
        };
        // Over its share: closed at once, unread.
        let Some(client) = clients.enter(peer.ip(), limits.max_per_client) else {
            continue;
        };
        // At the cap, room is made by closing the connection idle longest
        // (a keep-alive one that only waits); while every one has a
        // request in flight, this one waits (and the rest in the backlog).
        let permit = loop {
            if let Ok(p) = Arc::clone(&connections).try_acquire_owned() {
                break p;
            }
            open.close_oldest_idle();
            tokio::select! {
                p = Arc::clone(&connections).acquire_owned() => break p.expect("never closed"),
                _ = tokio::time::sleep(Duration::from_millis(100)) => {}
                _ = &mut stopped => return Ok(()),
            }
        };
        let _ = stream.set_nodelay(true);
        let (handler, handlers, log) = (
            Arc::clone(&handler),
            Arc::clone(&handlers),
            Arc::clone(&log),
        );
        let (activity, opened) = open.enter();
        tokio::spawn(async move {
            let (_permit, _client, _opened) = (permit, client, opened);
            let service = {
                let activity = Arc::clone(&activity);
                hyper::service::service_fn(move |req| {
                    let busy = activity.begin();
                    let reply = respond(
                        req,
                        peer,
                        limits,
                        Arc::clone(&handlers),
                        Arc::clone(&handler),
                        Arc::clone(&log),
                    );
                    async move {
                        let r = reply.await;
                        drop(busy);
                        r
                    }
                })
            };
            let mut http = hyper::server::conn::http1::Builder::new();
            http.timer(TokioTimer::new())
                .header_read_timeout(limits.header_timeout)
                .max_buf_size(64 * 1024)
                .keep_alive(true);
            let conn = http.serve_connection(TokioIo::new(stream), service);
            // Served until it ends, or shut down once it has had no request
            // in flight for idle_timeout (hyper then closes it at once if
            // it is between requests, or after the answer in progress).
            let idle = limits.idle_timeout;
            let served = async {
                let mut conn = std::pin::pin!(conn);
                let mut shut = false;
                loop {
                    let wake = tokio::time::sleep_until(activity.idle_deadline(idle).into());
                    tokio::select! {
                        _ = conn.as_mut() => return,
                        _ = wake, if !shut => {
                            if activity.is_idle_for(idle) {
                                conn.as_mut().graceful_shutdown();
                                shut = true;
                            }
                        }
                        // Asked to make room (the server is full).
                        _ = activity.close.notified(), if !shut => {
                            conn.as_mut().graceful_shutdown();
                            shut = true;
                        }
                    }
                }
            };
            let _ = tokio::time::timeout(limits.connection_lifetime, served).await;
        });
    }
}

/// Whether a connection has a request in flight, and since when it has not.
struct Activity {
    state: std::sync::Mutex<ActivityState>,
    /// Wakes the connection to close as soon as it is idle.
    close: tokio::sync::Notify,
}

struct ActivityState {
    /// Requests in flight.
    busy: usize,
    /// The last request's start or end (or the connection's opening).
    last: Instant,
    /// Asked to close to make room.
    closing: bool,
}

/// A request in flight on a connection; ends when dropped.
struct Busy(Arc<Activity>);

impl Drop for Busy {
    fn drop(&mut self) {
        let mut s = self.0.lock();
        s.busy = s.busy.saturating_sub(1);
        s.last = Instant::now();
    }
}

impl Activity {
    fn new() -> Activity {
        Activity {
            state: std::sync::Mutex::new(ActivityState {
                busy: 0,
                last: Instant::now(),
                closing: false,
            }),
            close: tokio::sync::Notify::new(),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, ActivityState> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn begin(self: &Arc<Self>) -> Busy {
        let mut s = self.lock();
        s.busy += 1;
        s.last = Instant::now();
        Busy(Arc::clone(self))
    }

    fn is_idle_for(&self, idle: Duration) -> bool {
        let s = self.lock();
        s.busy == 0 && s.last.elapsed() >= idle
    }

    /// When the connection will have been idle for `idle`, if nothing
    /// happens before (a second from now while a request is in flight).
    fn idle_deadline(&self, idle: Duration) -> Instant {
        let s = self.lock();
        if s.busy > 0 {
            Instant::now() + Duration::from_secs(1).min(idle)
        } else {
            s.last + idle
        }
    }
}

/// The open connections, to find the one idle longest when the server is
/// full.
#[derive(Clone, Default)]
struct Open(Arc<std::sync::Mutex<OpenState>>);

/// The last id given, and each open connection's activity by id.
#[derive(Default)]
struct OpenState(u64, HashMap<u64, Arc<Activity>>);

/// One open connection; leaves [`Open`] when dropped.
struct Opened(Open, u64);

impl Open {
    fn enter(&self) -> (Arc<Activity>, Opened) {
        let activity = Arc::new(Activity::new());
        let mut open = self.0.lock().unwrap_or_else(|e| e.into_inner());
        open.0 += 1;
        let id = open.0;
        open.1.insert(id, Arc::clone(&activity));
        (activity, Opened(self.clone(), id))
    }

    /// Asks the connection idle longest (no request in flight, not asked
    /// already) to close, if there is one.
    fn close_oldest_idle(&self) {
        let open = self.0.lock().unwrap_or_else(|e| e.into_inner());
        let oldest = open
            .1
            .values()
            .filter_map(|a| {
                let s = a.lock();
                (s.busy == 0 && !s.closing).then_some((s.last, a))
            })
            .min_by_key(|(last, _)| *last)
            .map(|(_, a)| a);
        if let Some(a) = oldest {
            a.lock().closing = true;
            a.close.notify_one();
        }
    }
}

impl Drop for Opened {
    fn drop(&mut self) {
        let mut open = (self.0).0.lock().unwrap_or_else(|e| e.into_inner());
        open.1.remove(&self.1);
    }
}

/// Open connections per client address.
#[derive(Clone, Default)]
struct Clients(Arc<std::sync::Mutex<HashMap<IpAddr, usize>>>);

/// One open connection of a client; leaves when dropped.
struct Client(Clients, IpAddr);

impl Clients {
    /// A place for one more connection of `ip`, if it has fewer than `max`.
    fn enter(&self, ip: IpAddr, max: usize) -> Option<Client> {
        let mut map = self.0.lock().unwrap_or_else(|e| e.into_inner());
        let n = map.entry(ip).or_insert(0);
        if *n >= max.max(1) {
            return None;
        }
        *n += 1;
        Some(Client(self.clone(), ip))
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        let mut map = (self.0).0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(n) = map.get_mut(&self.1) {
            *n -= 1;
            if *n == 0 {
                map.remove(&self.1);
            }
        }
    }
}

/// Reads the body under the limits, calls the handler off the runtime's
/// threads, and turns its reply into a response.
async fn respond(
    req: Request<hyper::body::Incoming>,
    peer: SocketAddr,
    limits: Limits,
    handlers: Arc<Semaphore>,
    handler: Handler,
    log: Arc<LogLimit>,
) -> Result<Response<Full<Bytes>>, Infallible> {
    let (parts, body) = req.into_parts();
    let declared = parts
        .headers
        .get(CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    // After a body that was not read to its end, the connection cannot carry
    // another request: it closes after this answer.
    let mut close = false;
    let body = if declared.is_some_and(|n| n > MAX_BODY as u64) {
        close = true;
        Err(too_large())
    } else {
        match tokio::time::timeout(limits.body_timeout, Limited::new(body, MAX_BODY).collect())
            .await
        {
            Ok(Ok(collected)) => Ok(collected.to_bytes().to_vec()),
            Ok(Err(e)) if e.downcast_ref::<LengthLimitError>().is_some() => {
                close = true;
                Err(too_large())
            }
            Ok(Err(e)) => {
                close = true;
                Err(ApiError::new(
                    400,
                    format!("cannot read the request body: {e}"),
                ))
            }
            Err(_) => {
                close = true;
                Err(ApiError::new(
                    408,
                    format!(
                        "the request body did not arrive within {} s",
                        limits.body_timeout.as_secs()
                    ),
                ))
            }
        }
    };
    let target = parts
        .uri
        .path_and_query()
        .map_or_else(|| parts.uri.to_string(), |p| p.as_str().to_string());
    let (path, query) = split_url(&target);
    let headers = parts
        .headers
        .iter()
        .map(|(n, v)| {
            (
                n.as_str().to_ascii_lowercase(),
                String::from_utf8_lossy(v.as_bytes()).into_owned(),
            )
        })
        .collect();
    let incoming = Incoming {
        method: parts.method.as_str().to_ascii_uppercase(),
        path,
        query,
        headers,
        body,
        peer: Some(peer.ip()),
    };
    let (method, path) = (incoming.method.clone(), incoming.path.clone());
    let reply = {
        let _running = handlers.acquire_owned().await.expect("never closed");
        let call = tokio::task::spawn_blocking(move || {
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| handler(incoming)))
        });
        match call.await {
            Ok(Ok(reply)) => reply,
            // The panic hook printed the panic.
            Ok(Err(_)) | Err(_) => {
                ApiError::new(500, "the rater hit a bug; the error is in its log").into()
            }
        }
    };
    let logged = match reply.status {
        500.. => Some(0),
        400.. => log.allow(),
        _ => None,
    };
    if let Some(held) = logged {
        if held > 0 {
            tracing::info!("mlrl-rater: ({held} more 4xx answers were not logged)");
        }
        tracing::info!(
            "mlrl-rater: {method} {} -> {} {}",
            path.chars().take(200).collect::<String>(),
            reply.status,
            String::from_utf8_lossy(&reply.body)
                .chars()
                .take(200)
                .collect::<String>()
        );
    }
    Ok(to_response(reply, close))
}

/// The hyper response of a reply: status, every header of
/// [`Reply::all_headers`] (a value a handler made invalid is dropped), and
/// the body with its `Content-Length` (never chunked: media players seek by
/// byte ranges of a known length).
fn to_response(reply: Reply, close: bool) -> Response<Full<Bytes>> {
    let mut resp = Response::new(Full::new(Bytes::new()));
    *resp.status_mut() =
        StatusCode::from_u16(reply.status).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR);
    let headers = resp.headers_mut();
    for (name, value) in reply.all_headers() {
        if let (Ok(n), Ok(v)) = (
            HeaderName::from_bytes(name.as_bytes()),
            HeaderValue::from_str(value),
        ) {
            headers.append(n, v);
        }
    }
    if close {
        headers.insert(CONNECTION, HeaderValue::from_static("close"));
    }
    *resp.body_mut() = Full::new(Bytes::from(reply.body));
    resp
}
