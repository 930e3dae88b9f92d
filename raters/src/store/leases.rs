//! Leases that bind: which clip a rater is given, and which of their
//! ratings the web accepts.
//!
//! [`Store::lease_next`] gives a rater the next segment, leases it to them
//! for a while and remembers (in `shown`, for good) that they were shown
//! it. A segment that asks for k ratings is leased to at most k people at
//! once (counting its ratings), so concurrent raters get different clips.
//!
//! - A rater holds at most [`MAX_LEASES`] live leases: the clip on screen
//!   and the few whose ratings the page still holds (its undo window, a
//!   rating being sent). Asking again ends the others, except those named
//!   in `exclude`, and those only up to the cap (the newest kept); a lease
//!   is renewed only by being given again, so it cannot be held forever
//!   on the side.
//! - All the raters asking from one address together hold at most
//!   [`MAX_LEASES_PER_ADDRESS`] live leases ([`Store::lease_next_from`]; a
//!   lease records the address it was given to): names are cheap (an
//!   address gets a burst of free sign-ups), so without it one address
//!   with a handful of throwaway names could hold every clip for the
//!   lease's length and leave honest raters nothing. Past the cap the
//!   address is given nothing new (as if there were nothing to rate) until
//!   its leases are rated, skipped or expire; a rater's own lease renewed
//!   does not count twice. Behind a proxy every person shares one address,
//!   so there the cap is the proxy's in all.
//! - `exclude` may name only clips this rater was shown (by any of their
//!   sessions, so a rating held on the page survives signing out and in).
//! - [`Store::rate_leased`] accepts a rating only of a clip the rater holds
//!   the lease on, or was shown and whose lease lapsed while there is still
//!   room for it (its ratings and the other raters' live leases short of
//!   what it asks for). Rating blind, or a clip leased to others, is
//!   refused.
//!
//! Rating or skipping ends the lease; it also expires.

use super::OPEN_TO_RATER;
use super::{
    invalid, rater_name, segment_meta, to_i64, Aggregated, SegmentMeta, Store, StoreError,
};
use rusqlite::{params, Connection, OptionalExtension, TransactionBehavior};
use std::time::Duration;

/// The most live leases one rater holds at once: the clip on screen, the
/// one in the page's undo window, one being sent, one spare.
pub const MAX_LEASES: usize = 4;

/// The most live leases the raters asking from one address hold together
/// (see the module doc): two people's worth.
pub const MAX_LEASES_PER_ADDRESS: usize = 2 * MAX_LEASES;

impl Store {
    /// The next segment for `rater` (the oldest still needing ratings that
    /// they have neither rated nor skipped, passing over those in
    /// `exclude`), leased to them for `lease`: renewed if they hold it
    /// already, which they then get first, so a reload shows the same clip.
    /// Their other leases end, except on the segments in `exclude` (the page
    /// still holds their ratings), at most [`MAX_LEASES`] in all. While
    /// leased, a segment counts one of its ratings as taken for everyone
    /// else. `Invalid` if `exclude` names a clip `rater` was not shown.
    pub fn lease_next(
        &self,
        rater: i64,
        exclude: &[String],
        lease: Duration,
    ) -> Result<Option<SegmentMeta>, StoreError> {
        self.lease_in(rater, exclude, lease, None)
    }

    /// [`lease_next`](Self::lease_next) for a rater asking from `address`
    /// (the web: the request's client address): nothing new is given while
    /// the raters asking from `address` hold `max_per_address` live leases
    /// together (its own lease renewed aside; see the module doc).
    pub fn lease_next_from(
        &self,
        rater: i64,
        exclude: &[String],
        lease: Duration,
        address: &str,
        max_per_address: usize,
    ) -> Result<Option<SegmentMeta>, StoreError> {
        self.lease_in(rater, exclude, lease, Some((address, max_per_address)))
    }

    fn lease_in(
        &self,
        rater: i64,
        exclude: &[String],
        lease: Duration,
        from: Option<(&str, usize)>,
    ) -> Result<Option<SegmentMeta>, StoreError> {
        let mut conn = self.writer();
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        rater_name(&tx, rater)?;
        let now = self.now();
        let exclude = serde_json::to_string(exclude).expect("strings serialise");
        let unseen: Option<String> = tx
            .query_row(
                "SELECT value FROM json_each(?1) WHERE value NOT IN
                 (SELECT segment_id FROM shown WHERE rater_id = ?2) LIMIT 1",
                params![exclude, rater],
                |r| r.get(0),
            )
            .optional()?;
        if let Some(id) = unseen {
            return invalid(format!(
                "exclude names {id:?}, a clip you were not shown: exclude only the clips whose \
                 ratings the page holds"
            ));
        }
        tx.execute("DELETE FROM leases WHERE expires_unix <= ?1", [now])?;
        let sql = format!(
            "SELECT s.id, s.task, s.steps, s.n_classes FROM segments s WHERE {OPEN_TO_RATER}
             AND s.id NOT IN (SELECT value FROM json_each(?3))
             ORDER BY EXISTS (SELECT 1 FROM leases l WHERE l.segment_id = s.id AND l.rater_id = ?1) DESC,
                      s.seq
             LIMIT 1"
        );
        let seg = tx
            .query_row(&sql, params![rater, now, exclude], segment_meta)
            .optional()?;
        let given = seg.as_ref().map(|s| s.id.as_str());
        tx.execute(
            "DELETE FROM leases WHERE rater_id = ?1
             AND segment_id NOT IN (SELECT value FROM json_each(?2))
             AND segment_id IS NOT ?3",
            params![rater, exclude, given],
        )?;
        let kept = MAX_LEASES - usize::from(given.is_some());
        tx.execute(
            "DELETE FROM leases WHERE rater_id = ?1 AND segment_id IS NOT ?2
             AND segment_id NOT IN (SELECT segment_id FROM leases WHERE rater_id = ?1
                                    AND segment_id IS NOT ?2
                                    ORDER BY expires_unix DESC, rowid DESC LIMIT ?3)",
            params![rater, given, kept as i64],
        )?;
        // The address's share (its leases but the one renewed).
        let seg = match (seg, from) {
            (Some(seg), Some((address, max))) => {
                let held: i64 = tx.query_row(
                    "SELECT COUNT(*) FROM leases WHERE address = ?1 AND expires_unix > ?2
                     AND NOT (rater_id = ?3 AND segment_id = ?4)",
                    params![address, now, rater, seg.id],
                    |r| r.get(0),
                )?;
                (usize::try_from(held).unwrap_or(usize::MAX) < max).then_some(seg)
            }
            (seg, _) => seg,
        };
        if let Some(seg) = &seg {
            tx.execute(
                "INSERT INTO leases (segment_id, rater_id, expires_unix, address)
                 VALUES (?1, ?2, ?3, ?4)
                 ON CONFLICT (segment_id, rater_id) DO UPDATE
                 SET expires_unix = excluded.expires_unix, address = excluded.address",
                params![
                    seg.id,
                    rater,
                    now.saturating_add(to_i64(lease.as_secs().max(1))),
                    from.map(|f| f.0)
                ],
            )?;
            tx.execute(
                "INSERT OR IGNORE INTO shown (segment_id, rater_id, shown_unix) VALUES (?1, ?2, ?3)",
                params![seg.id, rater, now],
            )?;
        }
        tx.commit()?;
        Ok(seg)
    }

    /// [`rate`](Self::rate) for the web: only a clip `rater` holds the
    /// lease on, or was shown and may still rate (see the module doc).
    pub fn rate_leased(
        &self,
        rater: i64,
        segment_id: &str,
        class: u32,
    ) -> Result<Option<Aggregated>, StoreError> {
        self.rate_in(rater, segment_id, class, true)
    }

    /// How many live leases `rater` holds.
    pub fn leases_of(&self, rater: i64) -> Result<usize, StoreError> {
        let conn = self.reader();
        let n: i64 = conn.query_row(
            "SELECT COUNT(*) FROM leases WHERE rater_id = ?1 AND expires_unix > ?2",
            params![rater, self.now()],
            |r| r.get(0),
        )?;
        Ok(n as usize)
    }
}

/// Whether `rater` may rate `segment_id` (which asks for `wanted` ratings)
/// at `now`: they hold a live lease on it, or were shown it and its ratings
/// plus the other raters' live leases are short of `wanted`.
pub(super) fn check_lease(
    tx: &Connection,
    rater: i64,
    segment_id: &str,
    wanted: u32,
    now: i64,
) -> Result<(), StoreError> {
    let (held, shown, others): (bool, bool, i64) = tx.query_row(
        "SELECT
            EXISTS (SELECT 1 FROM leases WHERE segment_id = ?1 AND rater_id = ?2 AND expires_unix > ?3),
            EXISTS (SELECT 1 FROM shown WHERE segment_id = ?1 AND rater_id = ?2),
            (SELECT COUNT(*) FROM ratings WHERE segment_id = ?1)
              + (SELECT COUNT(*) FROM leases WHERE segment_id = ?1 AND rater_id != ?2
                 AND expires_unix > ?3)",
        params![segment_id, rater, now],
        |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
    )?;
    if held {
        return Ok(());
    }
    if !shown {
        return invalid(format!(
            "you were not shown clip {segment_id:?}: rate the clips the page gives you \
             (/api/next)"
        ));
    }
    if others >= i64::from(wanted) {
        return invalid(format!(
            "your hold on clip {segment_id:?} lapsed and other raters hold it now: it needs no \
             rating from you"
        ));
    }
    Ok(())
}
