//! The rating protocol's messages between a learner and its raters, over the
//! run's iceoryx2 services (`mlrl_transport::rating`). Plain `#[repr(C)]`
//! data with fixed sizes, so that a rater in any language can read and write
//! them by mirroring these layouts: this doc is the one description for
//! other languages (the Python rater, `examples/python_rater/rate.py`,
//! mirrors it with ctypes and checks its sizes and offsets against the table
//! below, which this module's test asserts for the Rust types).
//!
//! | service | direction | payload | user header |
//! |---|---|---|---|
//! | `queries` | learner → raters | `[f64]`: states (T×S), actions (T×A), zero rewards (T) | [`QueryHeader`] |
//! | `queries_sim` | learner → simulated raters | the same with the true per-step rewards (T) | [`QueryHeader`] |
//! | `ratings` | raters → learner | [`RatingMsg`] | none (`()`) |
//! | `acks` | learner → raters | [`AckMsg`] | none (`()`) |
//!
//! **Finding the services.** Service names are `mlrl/<h>/<service>` and
//! every iceoryx2 file of the run carries the prefix `mlrl_<h>_` (iceoryx2's
//! `global.prefix`; other settings are iceoryx2's defaults), where `<h>` is
//! 16 lower-case hex digits of the 64-bit FNV-1a hash (offset basis
//! `0xcbf29ce484222325`, prime `0x100000001b3`) of the run directory's
//! canonical path (absolute, symlinks resolved) as bytes
//! (`mlrl_transport::ServiceNames`). The service type is iceoryx2's `ipc`
//! (thread-safe flavour, what the Python bindings' `ServiceType.Ipc` is).
//! Type names, which iceoryx2 checks on opening: the payload `[f64]` is
//! `f64` (a dynamic slice), the headers and messages are named
//! `mlrl::rating_wire::QueryHeader/1`, `…::RatingMsg/1`, `…::AckMsg/1`,
//! and no header is `()` (size 0, alignment 1).
//!
//! **Layouts** (little-endian as the host; every type aligned to 8; texts
//! are UTF-8, NUL-padded):
//!
//! | type | size | fields: byte offset |
//! |---|---|---|
//! | [`QueryHeader`] | 96 | version u32: 0, classes u32: 4, steps u32: 8, state_dim u32: 12, action_dim u32: 16, has_rewards u32: 20, round u64: 24, id \[u8; 40\]: 32, task \[u8; 24\]: 72 |
//! | [`RatingMsg`] | 64 | version u32: 0, class u32: 4, source u64: 8, seq u64: 16, id \[u8; 40\]: 24 |
//! | [`AckMsg`] | 144 | version u32: 0, _pad u32: 4, source u64: 8, upto u64: 16, refused_seq u64: 24, reason \[u8; 112\]: 32 |
//!
//! `version` is [`RATING_WIRE_VERSION`] in every message. A query's payload
//! has `steps × (state_dim + action_dim + 1)` values; the states are the
//! MuJoCo `mjSTATE_INTEGRATION` state before each step (time first).
//!
//! **Exactly once.** A rater's source (its store) numbers its ratings 1, 2,
//! … (`seq`); the learner applies, per source, only the seq after the last
//! it applied (`last + 1`: a later one waits until the missing one comes
//! again; an earlier one is answered with an ack of `last`), stores each
//! rating in the run directory before acknowledging it, and acknowledges
//! cumulatively (`upto`: every seq of that source up to it is settled). So
//! an ack tells a source the last seq the learner holds of it. A rating it
//! refuses (unknown segment, class out of range) is acknowledged with
//! `refused_seq` and the reason, so the rater stops resending it. Unacked
//! ratings are resent (the raters here every 0.5 s). Queries are
//! republished while unrated (every 2 s), so a rater may attach, detach and
//! attach again at any time. The learner's per-source state lives as long
//! as its attempt of the run: a rater without a store of its own (the
//! Python one) picks a fresh random source at each attach, so its seqs
//! start at 1.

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
    /// Payload length in f64s. Saturates at `usize::MAX` (which no payload
    /// matches) for a header whose sizes overflow, as any bytes off the wire
    /// may say.
    pub fn payload_len(&self) -> usize {
        let t = self.steps as usize;
        t.saturating_mul(
            (self.state_dim as usize)
                .saturating_add(self.action_dim as usize)
                .saturating_add(1),
        )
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

    /// Found by fuzz_rating_wire: sizes off the wire whose product overflows
    /// match no payload instead of panicking.
    #[test]
    fn payload_len_saturates() {
        let h = QueryHeader {
            steps: u32::MAX,
            state_dim: u32::MAX,
            action_dim: u32::MAX,
            ..QueryHeader::default()
        };
        assert_eq!(h.payload_len(), usize::MAX);
    }

    /// The layout table of the module doc (which other languages mirror).
    #[test]
    fn layouts_are_fixed_and_texts_round_trip() {
        use std::mem::{align_of, offset_of, size_of};
        assert_eq!(
            (size_of::<QueryHeader>(), align_of::<QueryHeader>()),
            (96, 8)
        );
        assert_eq!(
            [
                offset_of!(QueryHeader, version),
                offset_of!(QueryHeader, classes),
                offset_of!(QueryHeader, steps),
                offset_of!(QueryHeader, state_dim),
                offset_of!(QueryHeader, action_dim),
                offset_of!(QueryHeader, has_rewards),
                offset_of!(QueryHeader, round),
                offset_of!(QueryHeader, id),
                offset_of!(QueryHeader, task),
            ],
            [0, 4, 8, 12, 16, 20, 24, 32, 72]
        );
        assert_eq!((size_of::<RatingMsg>(), align_of::<RatingMsg>()), (64, 8));
        assert_eq!(
            [
                offset_of!(RatingMsg, version),
                offset_of!(RatingMsg, class),
                offset_of!(RatingMsg, source),
                offset_of!(RatingMsg, seq),
                offset_of!(RatingMsg, id),
            ],
            [0, 4, 8, 16, 24]
        );
        assert_eq!((size_of::<AckMsg>(), align_of::<AckMsg>()), (144, 8));
        assert_eq!(
            [
                offset_of!(AckMsg, version),
                offset_of!(AckMsg, _pad),
                offset_of!(AckMsg, source),
                offset_of!(AckMsg, upto),
                offset_of!(AckMsg, refused_seq),
                offset_of!(AckMsg, reason),
            ],
            [0, 4, 8, 16, 24, 32]
        );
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
