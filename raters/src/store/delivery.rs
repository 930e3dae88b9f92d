//! Exactly-once delivery of aggregates to the learner (the protocol is in
//! [`crate::store`]'s module doc): the store's half (what is unacked, acks)
//! and the consumer's ([`Delivery`]: which aggregates of a resent batch are
//! new, given the last seq the consumer applied).

use super::{invalid, to_i64, Aggregated, Store, StoreError};
use rusqlite::{params, TransactionBehavior};
use serde::{Deserialize, Serialize};

/// What a consumer of aggregated ratings (the learner) keeps, and persists
/// with what it applied (in its checkpoint): the highest seq it applied.
///
/// ```text
/// loop {
///     let batch = fetch();                       // store.undelivered(limit), over the wire
///     for a in delivery.fresh(&batch) {          // drops seq <= last applied
///         apply(&a);
///         delivery.applied(a.seq);
///     }
///     checkpoint(state, delivery.last_applied()); // applied + seq, atomically
///     ack(delivery.last_applied());               // store.ack(seq), over the wire
/// }
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Delivery {
    last_applied: u64,
}

impl Delivery {
    /// A consumer that has applied every seq up to `last_applied` (0: none;
    /// seqs start at 1).
    pub fn new(last_applied: u64) -> Delivery {
        Delivery { last_applied }
    }

    /// The highest seq applied.
    pub fn last_applied(&self) -> u64 {
        self.last_applied
    }

    /// The aggregates of `batch` not applied yet, in ascending seq, each
    /// once (a batch may repeat what an earlier one sent, or be unordered).
    pub fn fresh(&self, batch: &[Aggregated]) -> Vec<Aggregated> {
        let mut new: Vec<Aggregated> = batch
            .iter()
            .filter(|a| a.seq > self.last_applied)
            .cloned()
            .collect();
        new.sort_by_key(|a| a.seq);
        new.dedup_by_key(|a| a.seq);
        new
    }

    /// Records that `seq` was applied; false, changing nothing, if it was
    /// already (seq ≤ last applied).
    pub fn applied(&mut self, seq: u64) -> bool {
        if seq <= self.last_applied {
            return false;
        }
        self.last_applied = seq;
        true
    }
}

/// The store's half.
impl Store {
    /// Up to `limit` aggregates the learner has not acked, ascending by seq.
    pub fn undelivered(&self, limit: usize) -> Result<Vec<Aggregated>, StoreError> {
        let acked = self.acked_seq()?;
        self.aggregated_after(acked, limit)
    }

    /// Up to `limit` aggregates with seq > `after`, ascending, acked or not
    /// (a consumer that says where it is).
    pub fn aggregated_after(
        &self,
        after: u64,
        limit: usize,
    ) -> Result<Vec<Aggregated>, StoreError> {
        let conn = self.reader();
        let mut stmt = conn.prepare(
            "SELECT seq, segment_id, class, n_ratings FROM aggregated WHERE seq > ?1 ORDER BY seq LIMIT ?2",
        )?;
        let rows = stmt
            .query_map(params![to_i64(after), to_i64(limit as u64)], |r| {
                Ok(Aggregated {
                    seq: r.get::<_, i64>(0)? as u64,
                    segment_id: r.get(1)?,
                    class: r.get(2)?,
                    n_ratings: r.get(3)?,
                })
            })?
            .collect::<Result<_, _>>()?;
        Ok(rows)
    }

    /// The highest seq the learner acked (0: none).
    pub fn acked_seq(&self) -> Result<u64, StoreError> {
        let conn = self.reader();
        let acked: i64 =
            conn.query_row("SELECT acked_seq FROM delivery WHERE id = 1", [], |r| {
                r.get(0)
            })?;
        Ok(acked as u64)
    }

    /// The learner confirms every aggregate up to `upto_seq`. Monotone: an
    /// older ack changes nothing. Acking a seq not yet aggregated is an error
    /// (it would swallow aggregates still to come).
    pub fn ack(&self, upto_seq: u64) -> Result<(), StoreError> {
        let mut conn = self.writer();
        let tx = conn.transaction_with_behavior(TransactionBehavior::Immediate)?;
        let last: i64 = tx.query_row("SELECT COALESCE(MAX(seq), 0) FROM aggregated", [], |r| {
            r.get(0)
        })?;
        if upto_seq > last as u64 {
            return invalid(format!(
                "cannot ack seq {upto_seq}: the last aggregated seq is {last}"
            ));
        }
        tx.execute(
            "UPDATE delivery SET acked_seq = MAX(acked_seq, ?1) WHERE id = 1",
            [to_i64(upto_seq)],
        )?;
        tx.commit()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn agg(seq: u64) -> Aggregated {
        Aggregated {
            seq,
            segment_id: format!("s{seq}"),
            class: 0,
            n_ratings: 1,
        }
    }

    #[test]
    fn fresh_drops_applied_repeats_and_sorts() {
        let mut d = Delivery::new(2);
        let batch = [agg(4), agg(1), agg(3), agg(2), agg(3)];
        let seqs: Vec<u64> = d.fresh(&batch).iter().map(|a| a.seq).collect();
        assert_eq!(seqs, vec![3, 4]);
        assert!(d.applied(3));
        assert!(!d.applied(3));
        assert!(!d.applied(1));
        assert!(d.applied(4));
        assert_eq!(d.last_applied(), 4);
        assert!(d.fresh(&batch).is_empty());
    }
}
