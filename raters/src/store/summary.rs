//! What the store holds, read out for people: every rating (for export),
//! the units of inter-rater agreement and α, counts for a status page.

use super::{Counts, RatingRow, Store, StoreError};
use crate::alpha::krippendorff_alpha_ordinal;

impl Store {
    /// Every individual rating, by time, then by order of arrival.
    pub fn ratings(&self) -> Result<Vec<RatingRow>, StoreError> {
        let conn = self.reader();
        let mut stmt = conn.prepare(
            "SELECT r.segment_id, s.task, p.name, r.class, r.created_unix
             FROM ratings r JOIN segments s ON s.id = r.segment_id JOIN raters p ON p.id = r.rater_id
             ORDER BY r.created_unix, r.id",
        )?;
        let rows = stmt
            .query_map([], |r| {
                Ok(RatingRow {
                    segment_id: r.get(0)?,
                    task: r.get(1)?,
                    rater: r.get(2)?,
                    class: r.get(3)?,
                    created_unix: r.get::<_, i64>(4)? as u64,
                })
            })?
            .collect::<Result<_, _>>()?;
        Ok(rows)
    }

    /// For each segment with ratings, in order of arrival, the classes it
    /// was given (the units of Krippendorff's α).
    pub fn units(&self) -> Result<Vec<Vec<u32>>, StoreError> {
        let conn = self.reader();
        let mut stmt = conn.prepare(
            "SELECT s.seq, r.class FROM ratings r JOIN segments s ON s.id = r.segment_id
             ORDER BY s.seq, r.id",
        )?;
        let mut units: Vec<Vec<u32>> = Vec::new();
        let mut current = None;
        let mut rows = stmt.query([])?;
        while let Some(row) = rows.next()? {
            let seq: i64 = row.get(0)?;
            if current != Some(seq) {
                units.push(Vec::new());
                current = Some(seq);
            }
            units.last_mut().expect("pushed above").push(row.get(1)?);
        }
        Ok(units)
    }

    /// Krippendorff's ordinal α over every stored rating
    /// ([`krippendorff_alpha_ordinal`]); `None` while undefined.
    pub fn alpha(&self) -> Result<Option<f64>, StoreError> {
        Ok(krippendorff_alpha_ordinal(&self.units()?))
    }

    /// What the store holds, from one consistent snapshot.
    pub fn counts(&self) -> Result<Counts, StoreError> {
        let conn = self.reader();
        let counts = conn.query_row(
            "SELECT (SELECT COUNT(*) FROM segments),
                    (SELECT COUNT(*) FROM segments WHERE done = 0),
                    (SELECT COUNT(*) FROM ratings),
                    (SELECT COUNT(*) FROM raters),
                    (SELECT COUNT(*) FROM aggregated),
                    (SELECT COUNT(*) FROM aggregated
                        WHERE seq <= (SELECT acked_seq FROM delivery WHERE id = 1))",
            [],
            |r| {
                let n = |i| r.get::<_, i64>(i).map(|v| v as usize);
                Ok(Counts {
                    segments: n(0)?,
                    waiting: n(1)?,
                    ratings: n(2)?,
                    raters: n(3)?,
                    aggregated: n(4)?,
                    delivered: n(5)?,
                })
            },
        )?;
        Ok(counts)
    }

    /// Ratings per rater name, every rater (also those with none), most
    /// first, then by name.
    pub fn per_rater(&self) -> Result<Vec<(String, usize)>, StoreError> {
        let conn = self.reader();
        let mut stmt = conn.prepare(
            "SELECT p.name, COUNT(r.id) AS n FROM raters p LEFT JOIN ratings r ON r.rater_id = p.id
             GROUP BY p.id ORDER BY n DESC, p.name",
        )?;
        let rows = stmt
            .query_map([], |r| Ok((r.get(0)?, r.get::<_, i64>(1)? as usize)))?
            .collect::<Result<_, _>>()?;
        Ok(rows)
    }
}
