//! The rating protocol's messages as a rater or the learner receives them:
//! any bytes as a `RatingMsg`, an `AckMsg` and a `QueryHeader` with its
//! `[f64]` payload (every bit pattern is a valid value of these plain
//! `#[repr(C)]` types), decoded as the raters decode a query
//! (`mlrl_raters::live::record`) and as both sides read the texts.

use mlrl_shared::rating_wire::{
    from_fixed, to_fixed, AckMsg, QueryHeader, RatingMsg, ID_BYTES, REASON_BYTES,
};
use std::mem::size_of;

/// A `T` from the first `size_of::<T>()` bytes (zeros past the end).
fn read<T: Copy>(bytes: &[u8]) -> T {
    let mut buf = vec![0u8; size_of::<T>()];
    let n = bytes.len().min(buf.len());
    buf[..n].copy_from_slice(&bytes[..n]);
    // SAFETY: the buffer holds size_of::<T>() bytes; only called with the
    // wire types, made of integers and byte arrays, for which every bit
    // pattern is a value.
    unsafe { std::ptr::read_unaligned(buf.as_ptr().cast::<T>()) }
}

/// Panics on a finding.
pub fn check(data: &[u8]) {
    let m: RatingMsg = read(data);
    let id = m.id();
    if let Ok(again) = RatingMsg::new(m.source, m.seq, &id, m.class) {
        assert_eq!(again.id(), id, "an id read from a message round-trips");
    }
    let a: AckMsg = read(data);
    let reason = a.reason();
    let ack = AckMsg::new(a.source, a.upto, Some((a.refused_seq, &reason)));
    assert!(ack.reason().len() <= REASON_BYTES);
    assert!(reason.starts_with(&ack.reason()) || ack.reason().starts_with(&reason));

    let h: QueryHeader = read(data);
    let _ = (h.id(), h.task(), h.payload_len());
    let rest = data.get(size_of::<QueryHeader>()..).unwrap_or(&[]);
    let payload: Vec<f64> = rest
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    for with_rewards in [false, true] {
        if let Ok(seg) = mlrl_raters::live::record(&h, &payload, with_rewards) {
            assert_eq!(seg.validate(), Ok(()));
            assert_eq!(seg.len(), h.steps as usize);
        }
    }
    // A header whose sizes match what came, so that `record` gets past the
    // length check with the fuzzed dimensions.
    if h.steps > 0 && (h.state_dim as usize) < 4096 && (h.action_dim as usize) < 64 {
        let mut fitted = h;
        fitted.steps = fitted.steps.min(64);
        let need = fitted.payload_len();
        let mut p = payload.clone();
        p.resize(need, 0.5);
        let _ = mlrl_raters::live::record(&fitted, &p, data.first() == Some(&1));
    }

    let text = String::from_utf8_lossy(data);
    if let Ok(fixed) = to_fixed::<ID_BYTES>(&text) {
        assert_eq!(from_fixed(&fixed), text, "a text that fits round-trips");
    }
}
