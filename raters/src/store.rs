//! The durable rating store: segments waiting for people's ratings, the
//! people (raters), their ratings and skips, and the aggregated ratings on
//! their way to the learner. One SQLite file in WAL mode
//! (`synchronous=FULL`, so a committed rating survives a power cut;
//! `foreign_keys=ON`), with a schema version and migrations
//! (`store/schema.rs`). Every statement binds its parameters; no SQL is
//! built from input.
//!
//! Not here: HTTP (`crate::web` calls this), videos, choosing which segments
//! to query (the learner does that).
//!
//! # Flow
//!
//! The learner's segments arrive by [`Store::add_segment`], each asking for
//! `wanted` ratings. A person signs in by name ([`Store::sign_in`]) and gets
//! a token; [`Store::next_for`] gives them the oldest segment that still needs
//! ratings and that they have neither rated nor skipped. [`Store::rate`]
//! checks and stores a rating, and the rating that brings a segment to
//! `wanted` also aggregates it ([`crate::aggregate::aggregate`]) — in the same
//! transaction, so a segment is aggregated exactly once, from exactly `wanted`
//! ratings. A segment that is fully rated takes no more ratings.
//!
//! # Exactly-once delivery to the learner
//!
//! Each aggregate gets the next `seq` (1, 2, …; SQLite `AUTOINCREMENT`, never
//! reused). The store remembers `acked_seq`, the highest seq the learner
//! confirmed. The protocol is at-least-once transport plus an idempotent
//! consumer:
//!
//! 1. The web layer sends [`Store::undelivered`] (every aggregate with
//!    seq > acked_seq, ascending) — again after any restart of either side,
//!    or whenever asked, until acked.
//! 2. The learner applies them in seq order, **dropping any seq ≤ its own
//!    last applied seq**, and persists that seq in its checkpoint atomically
//!    with what it applied ([`Delivery`] does the bookkeeping).
//! 3. It then acks its last applied seq ([`Store::ack`]; monotone, never
//!    moves back, never beyond the last aggregate).
//!
//! A crash of the learner after applying but before acking makes the store
//! resend; the learner's own seq drops the repeats. A crash before its
//! checkpoint makes it re-apply from the older checkpoint, and the resend
//! (nothing above acked_seq was lost) fills it in. A restart of the store
//! loses nothing committed. So each aggregate is applied exactly once.
//!
//! # Threads and processes
//!
//! [`Store`] is `Send + Sync`: share it between the web server's threads in
//! an `Arc`. It holds one writer and [`READERS`] readers, each a connection
//! behind a mutex of its own.
//!
//! - Every call that writes goes through the writer, one at a time, in one
//!   transaction that takes the write lock up front (`BEGIN IMMEDIATE`), so
//!   what it reads to decide (a rating's checks, a lease's room, an ack's
//!   bound) is what it writes against.
//! - Every call that only reads (the sign-in check of each request,
//!   [`Store::next_for`], [`Store::waiting_for`], [`Store::segment`], the
//!   counts and α of `/stats`, [`Store::undelivered`], …) goes through a
//!   reader, opened `SQLITE_OPEN_READ_ONLY`. WAL lets it read the last
//!   committed state while a writer holds the write lock, so a write that
//!   waits for that lock (another process's long transaction, up to
//!   [`BUSY_TIMEOUT`]) or a large one holds up no read. A read sees every
//!   write that returned before it began; reads in one call are not one
//!   snapshot unless they are one statement ([`Store::counts`]).
//!
//! The readers are a fixed handful opened with the store, not a pool crate
//! (r2d2_sqlite, the one for this rusqlite, would bring r2d2 and its
//! scheduler thread into the workspace's lock file): a local file needs no
//! health checks, reconnects or growth, and opening them up front makes a
//! file that cannot be read fail at [`Store::open`], not at some request. A
//! read takes the first free reader (`try_lock`, starting from the next in
//! turn), else waits for that one; reads are short, so a few serve many
//! request threads.
//!
//! Several processes (or several `Store::open` of the same file) also work:
//! WAL lets readers run beside the one writer, and a busy database is
//! waited on for up to [`BUSY_TIMEOUT`].
//!
//! # Sessions, personal codes, leases
//!
//! A sign-in returns a fresh session token, 32 bytes from the operating
//! system's generator in hex; the store keeps only its SHA-256 ([`sha256`])
//! in `sessions`, so a copy of the database signs no one in. A rater may
//! have several sessions (several devices), at most
//! [`MAX_SESSIONS_PER_RATER`] (a new one ends the oldest); each expires
//! after the store's session lifetime ([`Store::with_session_ttl`],
//! [`DEFAULT_SESSION_TTL`]) and [`Store::sign_out`] deletes it. Times are
//! whole unix seconds, so a session of lifetime `ttl` lives between
//! `ttl − 1 s` and `ttl` of wall time.
//!
//! Names are normalised and compared as [`names`] says (NFKC; invisible
//! and bidi characters and mixed scripts refused; any case signs into the
//! same rater; a look-alike of a taken name is refused).
//!
//! Over the web a name is claimed by its first sign-in
//! ([`Store::sign_in_with_code`]), which returns a personal code (about 59
//! bits, shown once); the store keeps its salted SHA-256. Signing in under a
//! taken name needs that code. [`Store::sign_in`] is the local way in, for
//! processes that hold the database file anyway (the simulated rater): it
//! needs no code and a rater it creates has none, so no one can sign into
//! that name over the web. Likewise [`Store::rate`] takes a rating with no
//! lease (local), [`Store::rate_leased`] only with one (the web).
//!
//! Leases (`store/leases.rs`): [`Store::lease_next`] gives a rater the next
//! segment and leases it to them for a while, at most [`MAX_LEASES`] at
//! once, and (the web, [`Store::lease_next_from`]) at most
//! [`MAX_LEASES_PER_ADDRESS`] for all the raters of one client address
//! together, so throwaway names cannot hoard the clips; a segment that asks for k ratings is leased to at most k people
//! at once (counting its ratings), so concurrent raters get different
//! segments. Rating or skipping ends the lease; it also expires.

mod delivery;
mod leases;
pub mod names;
mod schema;
pub mod sha256;
mod summary;

pub use delivery::Delivery;
pub use leases::{MAX_LEASES, MAX_LEASES_PER_ADDRESS};
pub use names::MAX_NAME_CHARS;

use crate::aggregate::aggregate;
use mlrl_shared::config::{Aggregate, CLASSES, RATINGS_PER_SEGMENT};
use rand::RngCore;
use rusqlite::{params, Connection, OpenFlags, OptionalExtension, TransactionBehavior};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, MutexGuard, PoisonError, TryLockError};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// How long a statement waits for another connection's write lock.
pub const BUSY_TIMEOUT: Duration = Duration::from_secs(10);
/// Read-only connections a store opens beside its writer (module doc).
pub const READERS: usize = 4;
/// Longest segment id and task name, in characters.
pub const MAX_ID_CHARS: usize = 200;
/// How long a session lasts unless [`Store::with_session_ttl`] says otherwise.
pub const DEFAULT_SESSION_TTL: Duration = Duration::from_secs(30 * 24 * 3600);
/// Live sessions one rater may have (devices); a new one beyond ends the oldest.
pub const MAX_SESSIONS_PER_RATER: usize = 8;

/// A new session: who signed in, the token for their cookie and, at the
/// first sign-in under a name, the personal code that name now needs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Session {
    pub rater: Rater,
    pub token: String,
    /// Shown to the person once; `None` for a name that already existed.
    pub code: Option<String>,
}

/// A segment as raters see it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct SegmentMeta {
    pub id: String,
    pub task: String,
    pub steps: usize,
    pub n_classes: u32,
}

/// A person who rates.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rater {
    pub id: i64,
    pub name: String,
}

/// One segment's aggregated rating, the learner's unit of delivery.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Aggregated {
    /// Delivery order: 1, 2, …, never reused.
    pub seq: u64,
    pub segment_id: String,
    pub class: u32,
    /// How many individual ratings it aggregates.
    pub n_ratings: u32,
}

/// One individual rating, for export.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct RatingRow {
    pub segment_id: String,
    pub task: String,
    pub rater: String,
    pub class: u32,
    pub created_unix: u64,
}

/// What the store holds, for a status page.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Counts {
    pub segments: usize,
    /// Segments not yet fully rated (not aggregated).
    pub waiting: usize,
    pub ratings: usize,
    pub raters: usize,
    pub aggregated: usize,
    /// Aggregates the learner acked.
    pub delivered: usize,
}

/// Why a store call failed: bad input (unknown segment or rater, class out
/// of range, duplicate rating, a bad name; the web layer answers 4xx) or the
/// database itself (5xx).
#[derive(Debug)]
pub enum StoreError {
    Invalid(String),
    Db(rusqlite::Error),
}

impl fmt::Display for StoreError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            StoreError::Invalid(msg) => f.write_str(msg),
            StoreError::Db(e) => write!(f, "rating database: {e}"),
        }
    }
}

impl std::error::Error for StoreError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            StoreError::Invalid(_) => None,
            StoreError::Db(e) => Some(e),
        }
    }
}

impl From<rusqlite::Error> for StoreError {
    fn from(e: rusqlite::Error) -> StoreError {
        StoreError::Db(e)
    }
}

fn invalid<T>(msg: String) -> Result<T, StoreError> {
    Err(StoreError::Invalid(msg))
}

/// The rating store; see the module doc.
pub struct Store {
    // Before `writer`: dropped first, so the writer closes last and, as the
    // file's last connection, checkpoints the WAL into it.
    readers: Readers,
    writer: Mutex<Connection>,
    how: Aggregate,
    path: PathBuf,
    clock: Box<dyn Fn() -> u64 + Send + Sync>,
    session_ttl: i64,
}

impl fmt::Debug for Store {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Store")
            .field("path", &self.path)
            .field("how", &self.how)
            .finish()
    }
}

/// The conditions under which a segment is open to `?1` (a rater id) at
/// time `?2`: not aggregated, its ratings plus the live leases of other
/// raters short of what it asks for, not rated or skipped by them.
const OPEN_TO_RATER: &str = "
    s.done = 0
    AND (SELECT COUNT(*) FROM ratings r WHERE r.segment_id = s.id)
        + (SELECT COUNT(*) FROM leases l WHERE l.segment_id = s.id AND l.rater_id != ?1
           AND l.expires_unix > ?2) < s.wanted
    AND NOT EXISTS (SELECT 1 FROM ratings r WHERE r.segment_id = s.id AND r.rater_id = ?1)
    AND NOT EXISTS (SELECT 1 FROM skips k WHERE k.segment_id = s.id AND k.rater_id = ?1)";

impl Store {
    /// Opens the store at `path`, creating it or migrating it to this
    /// program's schema; `how` aggregates the segments completed from now on.
    pub fn open(path: &Path, how: Aggregate) -> Result<Store, StoreError> {
        private_file(path).map_err(|e| {
            StoreError::Invalid(format!("{}: cannot make it private: {e}", path.display()))
        })?;
        let mut conn = Connection::open(path)?;
        conn.busy_timeout(BUSY_TIMEOUT)?;
        let mode: String = conn.query_row("PRAGMA journal_mode=WAL", [], |r| r.get(0))?;
        if !mode.eq_ignore_ascii_case("wal") {
            return invalid(format!(
                "{}: SQLite would not use WAL journaling (journal_mode is {mode})",
                path.display()
            ));
        }
        // Migrations rebuild tables: foreign keys are checked after them.
        conn.execute_batch("PRAGMA synchronous=FULL; PRAGMA foreign_keys=OFF;")?;
        schema::migrate(&mut conn)?;
        conn.execute_batch("PRAGMA foreign_keys=ON;")?;
        fill_name_keys(&mut conn)?;
        let readers = Readers::open(path)?;
        // The journal files SQLite made beside it hold the same data.
        for suffix in ["-wal", "-shm"] {
            let mut p = path.as_os_str().to_owned();
            p.push(suffix);
            let p = PathBuf::from(p);
            if p.exists() {
                let _ = set_private(&p);
            }
        }
        Ok(Store {
            readers,
            writer: Mutex::new(conn),
            how,
            path: path.to_path_buf(),
            clock: Box::new(now_unix),
            session_ttl: DEFAULT_SESSION_TTL.as_secs() as i64,
        })
    }

    /// The same store with sessions lasting `ttl` (at least a second).
    pub fn with_session_ttl(mut self, ttl: Duration) -> Store {
        self.session_ttl = to_i64(ttl.as_secs().max(1));
        self
    }

    /// How long a new session lasts.
    pub fn session_ttl(&self) -> Duration {
        Duration::from_secs(self.session_ttl as u64)
    }

    /// The same store with `clock` (unix seconds) in place of the system
    /// clock for the times it records (tests).
    pub fn with_clock(mut self, clock: impl Fn() -> u64 + Send + Sync + 'static) -> Store {
        self.clock = Box::new(clock);
        self
    }

    /// The file this store is in.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// How completed segments are aggregated.
    pub fn how(&self) -> Aggregate {
        self.how
    }

    /// The connection that writes: every call that writes, one at a time.
    fn writer(&self) -> MutexGuard<'_, Connection> {
        // A panic while holding the lock dropped its transaction, which rolls
        // back: the connection is fine to use again.
        self.writer.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// A read-only connection, for a call that only reads.
    fn reader(&self) -> MutexGuard<'_, Connection> {
        self.readers.get()
    }

    fn now(&self) -> i64 {
        to_i64((self.clock)())
    }

    /// Adds a segment that asks for `wanted` ratings, after those already
    /// waiting. Idempotent: false if a segment with this id exists with the
    /// same task, steps, classes and `wanted`; an error if it differs.
    pub fn add_segment(&self, seg: &SegmentMeta, wanted: u32) -> Result<bool, StoreError> {
        check_text("segment id", &seg.id, MAX_ID_CHARS)?;
        check_text("task", &seg.task, MAX_ID_CHARS)?;
        if seg.steps == 0 || i64::try_from(seg.steps).is_err() {
            return invalid(format!(
                "segment {:?}: steps must be positive, got {}",
                seg.id, seg.steps
            ));
        }
        if !CLASSES.contains(&seg.n_classes) {
            return invalid(format!(
                "segment {:?}: n_classes must be {} to {}, got {}",
                seg.id,
                CLASSES.start(),
                CLASSES.end(),
                seg.n_classes
            ));
        }
        if !RATINGS_PER_SEGMENT.contains(&wanted) {
            return invalid(format!(
                "segment {:?}: ratings wanted must be {} to {}, got {wanted}",
                seg.id,
                RATINGS_PER_SEGMENT.start(),
                RATINGS_PER_SEGMENT.end()
            ));
        }
        let mut conn = self.writer();
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        let existing = tx
            .query_row(
                "SELECT task, steps, n_classes, wanted FROM segments WHERE id = ?1",
                [&seg.id],
                |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, i64>(1)?,
                        r.get::<_, u32>(2)?,
                        r.get::<_, u32>(3)?,
                    ))
                },
            )
            .optional()?;
        if let Some((task, steps, n_classes, old_wanted)) = existing {
            let same = task == seg.task
                && steps == seg.steps as i64
                && n_classes == seg.n_classes
                && old_wanted == wanted;
            if same {
                return Ok(false);
            }
            return invalid(format!(
                "segment {:?} already exists with task {task:?}, {steps} steps, {n_classes} classes, \
                 {old_wanted} ratings wanted; not with task {:?}, {} steps, {} classes, {wanted} wanted",
                seg.id, seg.task, seg.steps, seg.n_classes
            ));
        }
        tx.execute(
            "INSERT INTO segments (id, seq, task, steps, n_classes, wanted, created_unix)
             SELECT ?1, COALESCE(MAX(seq), 0) + 1, ?2, ?3, ?4, ?5, ?6 FROM segments",
            params![
                seg.id,
                seg.task,
                seg.steps as i64,
                seg.n_classes,
                wanted,
                self.now()
            ],
        )?;
        tx.commit()?;
        Ok(true)
    }

    /// The segment with this id, if any.
    pub fn segment(&self, id: &str) -> Result<Option<SegmentMeta>, StoreError> {
        let conn = self.reader();
        let seg = conn
            .query_row(
                "SELECT id, task, steps, n_classes FROM segments WHERE id = ?1",
                [id],
                segment_meta,
            )
            .optional()?;
        Ok(seg)
    }

    /// Signs in the person called `name` locally, with no code: for
    /// processes that hold the database file (the simulated rater). The
    /// name is normalised and checked ([`names`]); the rater of that name
    /// (any case) is created without a personal code if new, and a new
    /// session's token is returned; their other sessions go on.
    pub fn sign_in(&self, name: &str) -> Result<(Rater, String), StoreError> {
        let now = self.now();
        let mut conn = self.writer();
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        let (id, name) = match find_rater(&tx, name)? {
            Found::Rater { id, name, .. } => (id, name),
            Found::New(n) => {
                tx.execute(
                    "INSERT INTO raters (name, credential_hash, created_unix, name_key)
                     VALUES (?1, NULL, ?2, ?3)",
                    params![n.display, now, n.key],
                )?;
                (tx.last_insert_rowid(), n.display)
            }
        };
        let token = self.new_session(&tx, id, now)?;
        tx.commit()?;
        Ok((Rater { id, name }, token))
    }

    /// Whether signing in as `name` would claim a new name (false for a
    /// taken name, any case, and for a name the store refuses).
    pub fn is_new_name(&self, name: &str) -> Result<bool, StoreError> {
        let conn = self.reader();
        match find_rater(&conn, name) {
            Ok(Found::New(_)) => Ok(true),
            Ok(Found::Rater { .. }) | Err(StoreError::Invalid(_)) => Ok(false),
            Err(e) => Err(e),
        }
    }

    /// Signs in over the web: a new name is claimed, and the session comes
    /// with the personal code it needs from now on; a taken name (any case)
    /// needs its `code` (any case, dashes and spaces ignored). `Ok(None)`:
    /// the name is taken and `code` is missing or not its code (or it has
    /// none). A name the store refuses ([`names`]: invisible or bidi
    /// characters, mixed scripts, a look-alike of a taken name) is
    /// `Invalid`, saying why.
    pub fn sign_in_with_code(
        &self,
        name: &str,
        code: Option<&str>,
    ) -> Result<Option<Session>, StoreError> {
        let now = self.now();
        let mut conn = self.writer();
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        let (id, name, new_code) = match find_rater(&tx, name)? {
            Found::Rater {
                id,
                name,
                code_hash: stored,
            } => {
                let given = code.map(|c| code_hash(&name, c));
                let ok = match (stored, given) {
                    (Some(stored), Some(given)) => {
                        subtle::ConstantTimeEq::ct_eq(stored.as_bytes(), given.as_bytes()).into()
                    }
                    _ => false,
                };
                if !ok {
                    return Ok(None);
                }
                (id, name, None)
            }
            Found::New(n) => {
                let code = new_code();
                tx.execute(
                    "INSERT INTO raters (name, credential_hash, created_unix, name_key)
                     VALUES (?1, ?2, ?3, ?4)",
                    params![n.display, code_hash(&n.display, &code), now, n.key],
                )?;
                (tx.last_insert_rowid(), n.display, Some(code))
            }
        };
        let token = self.new_session(&tx, id, now)?;
        tx.commit()?;
        Ok(Some(Session {
            rater: Rater { id, name },
            token,
            code: new_code,
        }))
    }

    /// A new session for rater `id` from `now` (and expired ones pruned).
    fn new_session(&self, tx: &Connection, id: i64, now: i64) -> Result<String, StoreError> {
        tx.execute("DELETE FROM sessions WHERE expires_unix <= ?1", [now])?;
        let token = new_token();
        tx.execute(
            "INSERT INTO sessions (token_hash, rater_id, created_unix, expires_unix)
             VALUES (?1, ?2, ?3, ?4)",
            params![
                token_hash(&token),
                id,
                now,
                now.saturating_add(self.session_ttl)
            ],
        )?;
        // At most MAX_SESSIONS_PER_RATER: the newest stay.
        tx.execute(
            "DELETE FROM sessions WHERE rater_id = ?1 AND rowid NOT IN
             (SELECT rowid FROM sessions WHERE rater_id = ?1
              ORDER BY created_unix DESC, rowid DESC LIMIT ?2)",
            params![id, MAX_SESSIONS_PER_RATER as i64],
        )?;
        Ok(token)
    }

    /// Ends the session of `token`: it signs no one in any more. Whether
    /// there was such a session.
    pub fn sign_out(&self, token: &str) -> Result<bool, StoreError> {
        let conn = self.writer();
        let n = conn.execute(
            "DELETE FROM sessions WHERE token_hash = ?1",
            [token_hash(token)],
        )?;
        Ok(n > 0)
    }

    /// The rater whose live session this token is; `None` for an unknown,
    /// signed-out, expired or malformed token.
    pub fn rater_by_token(&self, token: &str) -> Result<Option<Rater>, StoreError> {
        if token.len() != 64
            || !token
                .bytes()
                .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
        {
            return Ok(None);
        }
        let conn = self.reader();
        let rater = conn
            .query_row(
                "SELECT r.id, r.name FROM sessions s JOIN raters r ON r.id = s.rater_id
                 WHERE s.token_hash = ?1 AND s.expires_unix > ?2",
                params![token_hash(token), self.now()],
                |r| {
                    Ok(Rater {
                        id: r.get(0)?,
                        name: r.get(1)?,
                    })
                },
            )
            .optional()?;
        Ok(rater)
    }

    /// The oldest segment that still needs ratings and that `rater` has
    /// neither rated nor skipped.
    pub fn next_for(&self, rater: i64) -> Result<Option<SegmentMeta>, StoreError> {
        let conn = self.reader();
        rater_name(&conn, rater)?;
        let sql = format!(
            "SELECT s.id, s.task, s.steps, s.n_classes FROM segments s WHERE {OPEN_TO_RATER}
             ORDER BY s.seq LIMIT 1"
        );
        Ok(conn
            .query_row(&sql, params![rater, self.now()], segment_meta)
            .optional()?)
    }

    /// Like [`next_for`](Self::next_for), passing over the segments in
    /// `exclude` (those whose rating the page holds in its undo window, not
    /// sent yet). Unknown ids in `exclude` are ignored.
    pub fn next_for_excluding(
        &self,
        rater: i64,
        exclude: &[String],
    ) -> Result<Option<SegmentMeta>, StoreError> {
        let conn = self.reader();
        rater_name(&conn, rater)?;
        let sql = format!(
            "SELECT s.id, s.task, s.steps, s.n_classes FROM segments s WHERE {OPEN_TO_RATER}
             AND s.id NOT IN (SELECT value FROM json_each(?3))
             ORDER BY s.seq LIMIT 1"
        );
        let exclude = serde_json::to_string(exclude).expect("strings serialise");
        Ok(conn
            .query_row(&sql, params![rater, self.now(), exclude], segment_meta)
            .optional()?)
    }

    /// How many segments [`next_for`](Self::next_for) could still give
    /// `rater` (if no one else rated them first).
    pub fn waiting_for(&self, rater: i64) -> Result<usize, StoreError> {
        let conn = self.reader();
        rater_name(&conn, rater)?;
        let sql = format!("SELECT COUNT(*) FROM segments s WHERE {OPEN_TO_RATER}");
        let n: i64 = conn.query_row(&sql, params![rater, self.now()], |r| r.get(0))?;
        Ok(n as usize)
    }

    /// Stores `rater`'s rating `class` of `segment_id`, in one transaction:
    /// checks it (known rater and segment, class below the segment's
    /// n_classes, not rated by this rater yet, segment not yet fully rated),
    /// inserts it, and if it is the segment's `wanted`-th rating aggregates
    /// the segment. Returns the aggregate if this rating completed it.
    ///
    /// No lease is asked for: this is the local way in, for processes that
    /// hold the database file (the simulated rater). The web rates with
    /// [`rate_leased`](Self::rate_leased).
    pub fn rate(
        &self,
        rater: i64,
        segment_id: &str,
        class: u32,
    ) -> Result<Option<Aggregated>, StoreError> {
        self.rate_in(rater, segment_id, class, false)
    }

    /// [`rate`](Self::rate), with the lease checked first when `leased`
    /// ([`leases::check_lease`]).
    fn rate_in(
        &self,
        rater: i64,
        segment_id: &str,
        class: u32,
        leased: bool,
    ) -> Result<Option<Aggregated>, StoreError> {
        let mut conn = self.writer();
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        let name = rater_name(&tx, rater)?;
        let (n_classes, wanted) = segment_shape(&tx, segment_id)?;
        if class >= n_classes {
            return invalid(format!(
                "class {class} is out of range for segment {segment_id:?}: its classes are 0 to {}",
                n_classes - 1
            ));
        }
        let rated: bool = tx.query_row(
            "SELECT EXISTS (SELECT 1 FROM ratings WHERE segment_id = ?1 AND rater_id = ?2)",
            params![segment_id, rater],
            |r| r.get(0),
        )?;
        if rated {
            return invalid(format!("{name:?} has already rated segment {segment_id:?}"));
        }
        let done: bool = tx.query_row(
            "SELECT done FROM segments WHERE id = ?1",
            [segment_id],
            |r| r.get(0),
        )?;
        if done {
            return invalid(format!(
                "segment {segment_id:?} already has the {wanted} ratings it asked for"
            ));
        }
        let now = self.now();
        if leased {
            leases::check_lease(&tx, rater, segment_id, wanted, now)?;
        }
        tx.execute(
            "INSERT INTO ratings (segment_id, rater_id, class, created_unix) VALUES (?1, ?2, ?3, ?4)",
            params![segment_id, rater, class, now],
        )?;
        tx.execute(
            "DELETE FROM leases WHERE segment_id = ?1 AND rater_id = ?2",
            params![segment_id, rater],
        )?;
        let classes: Vec<u32> = tx
            .prepare("SELECT class FROM ratings WHERE segment_id = ?1 ORDER BY id")?
            .query_map([segment_id], |r| r.get(0))?
            .collect::<Result<_, _>>()?;
        let mut completed = None;
        if classes.len() >= wanted as usize {
            let class = aggregate(&classes, self.how).expect("at least one rating");
            let n_ratings = classes.len() as u32;
            tx.execute(
                "INSERT INTO aggregated (segment_id, class, n_ratings, created_unix) VALUES (?1, ?2, ?3, ?4)",
                params![segment_id, class, n_ratings, now],
            )?;
            let seq = tx.last_insert_rowid() as u64;
            tx.execute("UPDATE segments SET done = 1 WHERE id = ?1", [segment_id])?;
            tx.execute("DELETE FROM leases WHERE segment_id = ?1", [segment_id])?;
            completed = Some(Aggregated {
                seq,
                segment_id: segment_id.to_string(),
                class,
                n_ratings,
            });
        }
        tx.commit()?;
        Ok(completed)
    }

    /// The class `rater` gave `segment_id`, if they rated it (to tell a
    /// retried rating from a different second one).
    pub fn rating_of(&self, rater: i64, segment_id: &str) -> Result<Option<u32>, StoreError> {
        let conn = self.reader();
        let class = conn
            .query_row(
                "SELECT class FROM ratings WHERE rater_id = ?1 AND segment_id = ?2",
                params![rater, segment_id],
                |r| r.get(0),
            )
            .optional()?;
        Ok(class)
    }

    /// `rater` passes on `segment_id`: [`next_for`](Self::next_for) will not
    /// give it to them again (they may still rate it). Idempotent.
    pub fn skip(&self, rater: i64, segment_id: &str) -> Result<(), StoreError> {
        let mut conn = self.writer();
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        rater_name(&tx, rater)?;
        segment_shape(&tx, segment_id)?;
        tx.execute(
            "INSERT OR IGNORE INTO skips (segment_id, rater_id, created_unix) VALUES (?1, ?2, ?3)",
            params![segment_id, rater, self.now()],
        )?;
        tx.execute(
            "DELETE FROM leases WHERE segment_id = ?1 AND rater_id = ?2",
            params![segment_id, rater],
        )?;
        tx.commit()?;
        Ok(())
    }
}

/// The store's read-only connections (module doc): a read takes the first
/// free one, starting from the next in turn, else waits for that one.
struct Readers {
    conns: Vec<Mutex<Connection>>,
    turn: AtomicUsize,
}

impl Readers {
    /// [`READERS`] connections to `path`, which the writer has opened (and
    /// so put in WAL mode and migrated) already.
    fn open(path: &Path) -> Result<Readers, StoreError> {
        let conns = (0..READERS)
            .map(|_| {
                // As `Connection::open` opens the writer, but read-only.
                let flags = OpenFlags::SQLITE_OPEN_READ_ONLY
                    | OpenFlags::SQLITE_OPEN_URI
                    | OpenFlags::SQLITE_OPEN_NO_MUTEX;
                let conn = Connection::open_with_flags(path, flags)?;
                // Readers wait only in SQLite's rare cases (a WAL being
                // recovered after a crash), but those they wait out.
                conn.busy_timeout(BUSY_TIMEOUT)?;
                Ok(Mutex::new(conn))
            })
            .collect::<Result<_, StoreError>>()?;
        Ok(Readers {
            conns,
            turn: AtomicUsize::new(0),
        })
    }

    fn get(&self) -> MutexGuard<'_, Connection> {
        let n = self.conns.len();
        let first = self.turn.fetch_add(1, Ordering::Relaxed) % n;
        for i in 0..n {
            match self.conns[(first + i) % n].try_lock() {
                Ok(conn) => return conn,
                // A panic while reading ended its statement: the connection
                // is fine to use again.
                Err(TryLockError::Poisoned(p)) => return p.into_inner(),
                Err(TryLockError::WouldBlock) => {}
            }
        }
        self.conns[first]
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }
}

fn segment_meta(r: &rusqlite::Row<'_>) -> rusqlite::Result<SegmentMeta> {
    Ok(SegmentMeta {
        id: r.get(0)?,
        task: r.get(1)?,
        steps: r.get::<_, i64>(2)? as usize,
        n_classes: r.get(3)?,
    })
}

/// The name of rater `id`; `Invalid` if there is none.
fn rater_name(conn: &Connection, id: i64) -> Result<String, StoreError> {
    match conn
        .query_row("SELECT name FROM raters WHERE id = ?1", [id], |r| r.get(0))
        .optional()?
    {
        Some(name) => Ok(name),
        None => invalid(format!("unknown rater {id}")),
    }
}

/// `(n_classes, wanted)` of the segment; `Invalid` if there is none.
fn segment_shape(conn: &Connection, id: &str) -> Result<(u32, u32), StoreError> {
    let shape = conn
        .query_row(
            "SELECT n_classes, wanted FROM segments WHERE id = ?1",
            [id],
            |r| Ok((r.get(0)?, r.get(1)?)),
        )
        .optional()?;
    match shape {
        Some(shape) => Ok(shape),
        None => invalid(format!("unknown segment {id:?}")),
    }
}

/// Who a typed name is.
enum Found {
    /// A rater there: the name as stored, and their personal code's hash.
    Rater {
        id: i64,
        name: String,
        code_hash: Option<String>,
    },
    /// No one yet: the name to create.
    New(names::Name),
}

/// The rater a typed name signs into: one stored with exactly that name
/// (trimmed; so names kept before [`names`]' rules still sign in), else the
/// one whose case fold it shares. A new name must pass [`names::normalise`]
/// and not look like a taken one (the same [`names::key`]).
fn find_rater(conn: &Connection, typed: &str) -> Result<Found, StoreError> {
    let row = |r: &rusqlite::Row<'_>| -> rusqlite::Result<(i64, String, Option<String>)> {
        Ok((r.get(0)?, r.get(1)?, r.get(2)?))
    };
    let exact = conn
        .query_row(
            "SELECT id, name, credential_hash FROM raters WHERE name = ?1",
            [typed.trim()],
            row,
        )
        .optional()?;
    if let Some((id, name, code_hash)) = exact {
        return Ok(Found::Rater {
            id,
            name,
            code_hash,
        });
    }
    let name = names::normalise(typed).map_err(StoreError::Invalid)?;
    let fold = names::fold(&name.display);
    let alike: Vec<(i64, String, Option<String>)> = conn
        .prepare("SELECT id, name, credential_hash FROM raters WHERE name_key = ?1 ORDER BY id")?
        .query_map([&name.key], row)?
        .collect::<Result<_, _>>()?;
    if let Some((id, stored, code_hash)) = alike.iter().find(|(_, n, _)| names::fold(n) == fold) {
        return Ok(Found::Rater {
            id: *id,
            name: stored.clone(),
            code_hash: code_hash.clone(),
        });
    }
    if let Some((_, other, _)) = alike.first() {
        return invalid(format!(
            "the name {:?} looks too much like {other:?}, another rater's name: choose a name \
             that reads differently",
            name.display
        ));
    }
    Ok(Found::New(name))
}

/// Gives every rater stored without a `name_key` (before schema 3) theirs.
fn fill_name_keys(conn: &mut Connection) -> Result<(), StoreError> {
    let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
    let missing: Vec<(i64, String)> = tx
        .prepare("SELECT id, name FROM raters WHERE name_key IS NULL")?
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
        .collect::<Result<_, _>>()?;
    for (id, name) in missing {
        tx.execute(
            "UPDATE raters SET name_key = ?1 WHERE id = ?2",
            params![names::key(&name), id],
        )?;
    }
    tx.commit()?;
    Ok(())
}

/// The letters of personal codes: lower case and digits, no look-alikes.
pub const CODE_ALPHABET: &[u8] = b"abcdefghjkmnpqrstuvwxyz23456789";

/// A new personal code: 12 letters of [`CODE_ALPHABET`] (about 59 bits)
/// from the operating system's generator, as `xxxx-xxxx-xxxx`.
fn new_code() -> String {
    use rand::Rng;
    let mut rng = rand::rngs::OsRng;
    let mut s = String::with_capacity(14);
    for i in 0..12 {
        if i > 0 && i % 4 == 0 {
            s.push('-');
        }
        s.push(CODE_ALPHABET[rng.gen_range(0..CODE_ALPHABET.len())] as char);
    }
    s
}

/// What the store keeps of a personal code: SHA-256 of the name and the
/// code (lower case, without dashes and spaces), so equal codes of two
/// raters hash differently.
fn code_hash(name: &str, code: &str) -> String {
    let code: String = code
        .chars()
        .filter(|c| !c.is_whitespace() && *c != '-')
        .flat_map(char::to_lowercase)
        .collect();
    let mut msg = b"mlrl-rater personal code\0".to_vec();
    msg.extend_from_slice(name.as_bytes());
    msg.push(0);
    msg.extend_from_slice(code.as_bytes());
    sha256::hex(&sha256::sha256(&msg))
}

/// Makes `path` readable and writable by its owner only, creating it empty
/// if it does not exist (so SQLite's file and its journals are never
/// readable by others, not even for a moment).
fn private_file(path: &Path) -> std::io::Result<()> {
    let mut opts = std::fs::OpenOptions::new();
    opts.write(true).create(true).truncate(false);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut opts, 0o600);
    opts.open(path)?;
    set_private(path)
}

fn set_private(path: &Path) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600))?;
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

/// `what` must be 1 to `max` characters with no control characters.
fn check_text(what: &str, value: &str, max: usize) -> Result<(), StoreError> {
    let chars = value.chars().count();
    if chars == 0 || chars > max {
        return invalid(format!("{what} must be 1 to {max} characters, got {chars}"));
    }
    if value.chars().any(char::is_control) {
        return invalid(format!("{what} {value:?} contains control characters"));
    }
    Ok(())
}

/// A new sign-in token: 32 bytes from the operating system, in hex.
fn new_token() -> String {
    let mut bytes = [0u8; 32];
    rand::rngs::OsRng.fill_bytes(&mut bytes);
    sha256::hex(&bytes)
}

/// What the store keeps of a token.
fn token_hash(token: &str) -> String {
    sha256::hex(&sha256::sha256(token.as_bytes()))
}

fn now_unix() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs())
}

/// SQLite integers are i64; values above saturate (no seq or time gets there).
fn to_i64(v: u64) -> i64 {
    i64::try_from(v).unwrap_or(i64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn store_is_send_and_sync() {
        fn assert_send_sync<T: Send + Sync>() {}
        assert_send_sync::<Store>();
    }

    /// A store in a fresh file, removed with its journals when dropped.
    struct Scratch(PathBuf);

    impl Scratch {
        fn new(name: &str) -> Scratch {
            let dir =
                std::env::temp_dir().join(format!("mlrl-store-unit-{name}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            std::fs::create_dir_all(&dir).unwrap();
            Scratch(dir)
        }
    }

    impl Drop for Scratch {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn readers_only_read_and_a_busy_one_is_passed_over() {
        let dir = Scratch::new("readers");
        let store = Store::open(&dir.0.join("ratings.sqlite"), Aggregate::Median).unwrap();
        store.sign_in("alice").unwrap();
        let held: Vec<_> = (0..READERS - 1).map(|_| store.reader()).collect();
        // The one reader left answers; the held ones are not waited for.
        assert_eq!(store.counts().unwrap().raters, 1);
        for conn in &held {
            let e = conn.execute("DELETE FROM raters", []).unwrap_err();
            assert_eq!(
                e.sqlite_error_code(),
                Some(rusqlite::ErrorCode::ReadOnly),
                "{e}"
            );
        }
        drop(held);
        assert_eq!(store.counts().unwrap().raters, 1);
        // The writer closes last: the WAL is checkpointed into the file and
        // removed, as with one connection.
        drop(store);
        assert!(!dir.0.join("ratings.sqlite-wal").exists());
    }

    #[test]
    fn tokens_are_fresh_hex_and_hashed() {
        let (a, b) = (new_token(), new_token());
        assert_eq!(a.len(), 64);
        assert!(a
            .bytes()
            .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase()));
        assert_ne!(a, b);
        assert_ne!(token_hash(&a), a);
        assert_eq!(token_hash(&a), token_hash(&a));
    }

    #[test]
    fn text_checks() {
        assert!(check_text("task", "walker-walk", 10 + 1).is_ok());
        assert!(check_text("task", "", 10).is_err());
        assert!(check_text("task", "a\nb", 10).is_err());
        assert!(check_text("task", "ééééé", 5).is_ok());
        assert!(check_text("task", "ééééé", 4).is_err());
    }
}
