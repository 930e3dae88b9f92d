//! The rating protocol's messages between a learner and its raters, over the
//! run's iceoryx2 services (`mlrl_transport::rating`). Plain `#[repr(C)]`
//! data with fixed sizes, so that a rater in any language can read and write
//! them by mirroring these layouts (a Python example is issue 14's).
//!
//! | service | direction | message |
//! |---|---|---|
//! | `queries` | learner → raters | [`QueryHeader`] + `f64` payload: states (T×S), actions (T×A), zero rewards |
//! | `queries_sim` | learner → simulated raters | the same with the true per-step rewards (T) |
//! | `ratings` | raters → learner | [`RatingMsg`] |
//! | `acks` | learner → raters | [`AckMsg`] |
//!
//! Exactly once: a rater's source (its store) numbers its ratings 1, 2, …
//! (`seq`); the learner applies, per source, only seqs above the last it
//! applied, stores each rating in the run directory before acknowledging it,
//! and acknowledges cumulatively (`upto`). A rating it refuses (unknown
//! segment, class out of range) is acknowledged with the reason, so the
//! rater stops resending it. Queries are republished while unrated, so a
//! rater may attach, detach and attach again at any time.

/// Layout version of these messages; bump when one changes.
pub const RATING_WIRE_VERSION: u32 = 1;

/// Bytes of a segment id (UTF-8, NUL-padded), e.g. `a0-e3-s12050`.
pub const ID_BYTES: usize = 40;
/// Bytes of a task name (UTF-8, NUL-padded).
pub const TASK_BYTES: usize = 24;
/// Bytes of a refusal's reason (UTF-8, NUL-padded, cut at a char boundary).
pub const REASON_BYTES: usize = 112;

/// One segment to rate. Its payload holds `steps × state_dim` MuJoCo states
/// (`mjSTATE_INTEGRATION` before each step), `steps × action_dim` actions
/// (as the policy sampled them, before clipping to the action bounds), then
/// `steps` rewards (zero on the public service).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct QueryHeader {
    pub version: u32,
    /// n: the run's rating classes (0 is the lowest).
    pub classes: u32,
    pub steps: u32,
    pub state_dim: u32,
    pub action_dim: u32,
    /// 1 when the payload carries the true rewards.
    pub has_rewards: u32,
    /// The query round (1, 2, …).
    pub round: u64,
    pub id: [u8; ID_BYTES],
    pub task: [u8; TASK_BYTES],
}

/// A rating of one segment.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RatingMsg {
    pub version: u32,
    pub class: u32,
    /// Who numbers the ratings (a store; any rater picks a fixed random id).
    pub source: u64,
    /// 1, 2, … per source, never reused.
    pub seq: u64,
    pub id: [u8; ID_BYTES],
}

/// The learner's acknowledgement: every rating of `source` up to `upto` is
/// stored (applied or refused); `refused_seq` (0: none) was refused, why in
/// `reason`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AckMsg {
    pub version: u32,
    pub _pad: u32,
    pub source: u64,
    pub upto: u64,
    pub refused_seq: u64,
    pub reason: [u8; REASON_BYTES],
}

impl Default for QueryHeader {
    fn default() -> Self {
        QueryHeader {
            version: RATING_WIRE_VERSION,
            classes: 0,
            steps: 0,
            state_dim: 0,
            action_dim: 0,
            has_rewards: 0,
            round: 0,
            id: [0; ID_BYTES],
            task: [0; TASK_BYTES],
        }
    }
}

impl QueryHeader {
    /// Payload length in f64s.
    pub fn payload_len(&self) -> usize {
        let t = self.steps as usize;
        t * (self.state_dim as usize + self.action_dim as usize + 1)
    }
    pub fn id(&self) -> String {
        from_fixed(&self.id)
    }
    pub fn task(&self) -> String {
        from_fixed(&self.task)
    }
}

impl RatingMsg {
    pub fn new(source: u64, seq: u64, id: &str, class: u32) -> Result<RatingMsg, String> {
        Ok(RatingMsg {
            version: RATING_WIRE_VERSION,
            class,
            source,
            seq,
            id: to_fixed(id)?,
        })
    }
    pub fn id(&self) -> String {
        from_fixed(&self.id)
    }
}

impl AckMsg {
    pub fn new(source: u64, upto: u64, refused: Option<(u64, &str)>) -> AckMsg {
        let mut reason = [0u8; REASON_BYTES];
        let (refused_seq, text) = refused.unwrap_or((0, ""));
        let mut end = text.len().min(REASON_BYTES);
        while !text.is_char_boundary(end) {
            end -= 1;
        }
        reason[..end].copy_from_slice(&text.as_bytes()[..end]);
        AckMsg {
            version: RATING_WIRE_VERSION,
            _pad: 0,
            source,
            upto,
            refused_seq,
            reason,
        }
    }
    pub fn reason(&self) -> String {
        from_fixed(&self.reason)
    }
}

// SAFETY: each message is `#[repr(C)]`, `Copy`, made of integers and byte
// arrays only (no pointers, no heap), so every process that maps it reads
// the same values; the type names carry the layout version.
macro_rules! zero_copy_send {
    ($($t:ty => $name:literal),*) => {$(
        unsafe impl iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend for $t {
            unsafe fn type_name() -> &'static str {
                $name
            }
        }
    )*};
}
zero_copy_send!(
    QueryHeader => "mlrl::rating_wire::QueryHeader/1",
    RatingMsg => "mlrl::rating_wire::RatingMsg/1",
    AckMsg => "mlrl::rating_wire::AckMsg/1"
);

/// `text` NUL-padded into N bytes; an error if it does not fit.
pub fn to_fixed<const N: usize>(text: &str) -> Result<[u8; N], String> {
    if text.len() > N || text.as_bytes().contains(&0) {
        return Err(format!("{text:?} does not fit {N} bytes of NUL-free UTF-8"));
    }
    let mut out = [0u8; N];
    out[..text.len()].copy_from_slice(text.as_bytes());
    Ok(out)
}

/// The text before the first NUL (invalid UTF-8 replaced).
pub fn from_fixed(bytes: &[u8]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_are_fixed_and_texts_round_trip() {
        assert_eq!(
            std::mem::size_of::<QueryHeader>(),
            4 * 6 + 8 + ID_BYTES + TASK_BYTES
        );
        assert_eq!(std::mem::size_of::<RatingMsg>(), 8 + 16 + ID_BYTES);
        assert_eq!(std::mem::size_of::<AckMsg>(), 8 + 24 + REASON_BYTES);
        let m = RatingMsg::new(7, 3, "a0-e3-s12050", 2).unwrap();
        assert_eq!(
            (m.id(), m.class, m.seq, m.source),
            ("a0-e3-s12050".into(), 2, 3, 7)
        );
        assert!(RatingMsg::new(7, 3, &"x".repeat(ID_BYTES + 1), 2).is_err());
        let a = AckMsg::new(7, 9, Some((9, &"é".repeat(100))));
        assert_eq!(a.reason().chars().count(), REASON_BYTES / 2);
        assert_eq!(AckMsg::new(1, 2, None).reason(), "");
        let h = QueryHeader {
            steps: 50,
            state_dim: 4,
            action_dim: 1,
            ..Default::default()
        };
        assert_eq!(h.payload_len(), 50 * 6);
    }
}
