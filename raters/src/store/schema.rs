//! The store's schema and its migrations. `schema_version` holds one row,
//! the version the file is at; [`migrate`] applies the missing steps of
//! [`MIGRATIONS`] in one transaction, so a file is always at some version
//! exactly. A new version appends a step; a step never changes once released.

use super::StoreError;
use rusqlite::{Connection, OptionalExtension, TransactionBehavior};

/// Step i brings a file from version i to version i + 1.
const MIGRATIONS: &[&str] = &[
    // Version 1.
    "
    CREATE TABLE segments (
        id           TEXT PRIMARY KEY NOT NULL,
        seq          INTEGER NOT NULL UNIQUE,      -- FIFO order of arrival
        task         TEXT NOT NULL,
        steps        INTEGER NOT NULL CHECK (steps > 0),
        n_classes    INTEGER NOT NULL CHECK (n_classes >= 2),
        wanted       INTEGER NOT NULL CHECK (wanted >= 1),
        created_unix INTEGER NOT NULL,
        done         INTEGER NOT NULL DEFAULT 0 CHECK (done IN (0, 1))  -- aggregated
    );
    -- next_for scans the open segments only, oldest first.
    CREATE INDEX segments_open ON segments(seq) WHERE done = 0;
    CREATE TABLE raters (
        id           INTEGER PRIMARY KEY,
        name         TEXT NOT NULL UNIQUE,
        token_hash   TEXT NOT NULL UNIQUE,         -- hex SHA-256 of the token
        created_unix INTEGER NOT NULL
    );
    CREATE TABLE ratings (
        id           INTEGER PRIMARY KEY,
        segment_id   TEXT NOT NULL REFERENCES segments(id),
        rater_id     INTEGER NOT NULL REFERENCES raters(id),
        class        INTEGER NOT NULL CHECK (class >= 0),
        created_unix INTEGER NOT NULL,
        UNIQUE (segment_id, rater_id)
    );
    CREATE INDEX ratings_by_rater ON ratings(rater_id);
    CREATE TABLE skips (
        segment_id   TEXT NOT NULL REFERENCES segments(id),
        rater_id     INTEGER NOT NULL REFERENCES raters(id),
        created_unix INTEGER NOT NULL,
        UNIQUE (segment_id, rater_id)
    );
    CREATE TABLE aggregated (
        seq          INTEGER PRIMARY KEY AUTOINCREMENT,  -- never reused
        segment_id   TEXT NOT NULL UNIQUE REFERENCES segments(id),
        class        INTEGER NOT NULL,
        n_ratings    INTEGER NOT NULL,
        created_unix INTEGER NOT NULL
    );
    CREATE TABLE delivery (
        id        INTEGER PRIMARY KEY CHECK (id = 1),
        acked_seq INTEGER NOT NULL
    );
    INSERT INTO delivery (id, acked_seq) VALUES (1, 0);
    ",
    // Version 2: sessions (several per rater, expiring, revocable), personal
    // codes, leases. Runs with foreign keys off (`Store::open`), as SQLite's
    // procedure for rebuilding a table asks. A v1 rater keeps their token as
    // a session (30 days from the migration) and has no personal code: their
    // name can no longer be signed into by typing it.
    "
    CREATE TABLE raters_v2 (
        id              INTEGER PRIMARY KEY,
        name            TEXT NOT NULL UNIQUE,
        credential_hash TEXT,                     -- hex SHA-256 of the personal code; NULL: none
        created_unix    INTEGER NOT NULL
    );
    INSERT INTO raters_v2 (id, name, credential_hash, created_unix)
        SELECT id, name, NULL, created_unix FROM raters;
    CREATE TABLE sessions (
        token_hash   TEXT PRIMARY KEY NOT NULL,   -- hex SHA-256 of the cookie's token
        rater_id     INTEGER NOT NULL REFERENCES raters(id),
        created_unix INTEGER NOT NULL,
        expires_unix INTEGER NOT NULL
    );
    INSERT INTO sessions (token_hash, rater_id, created_unix, expires_unix)
        SELECT token_hash, id, CAST(strftime('%s', 'now') AS INTEGER),
               CAST(strftime('%s', 'now') AS INTEGER) + 2592000 FROM raters;
    DROP TABLE raters;
    ALTER TABLE raters_v2 RENAME TO raters;
    CREATE INDEX sessions_by_rater ON sessions(rater_id);
    -- Who is being shown which segment, until when (/api/next).
    CREATE TABLE leases (
        segment_id   TEXT NOT NULL REFERENCES segments(id),
        rater_id     INTEGER NOT NULL REFERENCES raters(id),
        expires_unix INTEGER NOT NULL,
        PRIMARY KEY (segment_id, rater_id)
    );
    CREATE INDEX leases_by_rater ON leases(rater_id);
    ",
    // Version 3: leases that bind (`store/leases.rs`) and names compared by
    // look-alike key (`store/names.rs`). `shown` remembers every clip
    // /api/next gave a rater, past the lease; the live leases at the
    // migration count as shown. `name_key` is filled in by `Store::open`
    // for the raters already there (SQL cannot compute it).
    "
    CREATE TABLE shown (
        segment_id   TEXT NOT NULL REFERENCES segments(id),
        rater_id     INTEGER NOT NULL REFERENCES raters(id),
        shown_unix   INTEGER NOT NULL,
        PRIMARY KEY (segment_id, rater_id)
    );
    INSERT OR IGNORE INTO shown (segment_id, rater_id, shown_unix)
        SELECT segment_id, rater_id, CAST(strftime('%s', 'now') AS INTEGER) FROM leases;
    ALTER TABLE raters ADD COLUMN name_key TEXT;
    CREATE INDEX raters_by_key ON raters(name_key);
    ",
    // Version 4: the client address a lease was given to (NULL: given
    // locally), so the raters of one address share a cap
    // (`store/leases.rs`).
    "
    ALTER TABLE leases ADD COLUMN address TEXT;
    CREATE INDEX leases_by_address ON leases(address);
    ",
];

/// The version this program writes.
pub const VERSION: i64 = MIGRATIONS.len() as i64;

/// Brings the file to [`VERSION`]; fails on a file from a newer program.
pub fn migrate(conn: &mut Connection) -> Result<(), StoreError> {
    let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
    tx.execute_batch("CREATE TABLE IF NOT EXISTS schema_version (version INTEGER NOT NULL);")?;
    let current: Option<i64> =
        tx.query_row("SELECT MAX(version) FROM schema_version", [], |r| r.get(0))?;
    let current = current.unwrap_or(0);
    if current > VERSION {
        return Err(StoreError::Invalid(format!(
            "the rating database is at schema version {current}, newer than this program's \
             {VERSION}: use a newer mlrl"
        )));
    }
    for step in &MIGRATIONS[current as usize..] {
        tx.execute_batch(step)?;
    }
    let broken: Option<String> = tx
        .query_row("PRAGMA foreign_key_check", [], |r| r.get(0))
        .optional()?;
    if let Some(table) = broken {
        return Err(StoreError::Invalid(format!(
            "the rating database's table {table} has rows whose references are broken"
        )));
    }
    tx.execute("DELETE FROM schema_version", [])?;
    tx.execute(
        "INSERT INTO schema_version (version) VALUES (?1)",
        [VERSION],
    )?;
    tx.commit()?;
    Ok(())
}
