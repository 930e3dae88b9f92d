//! The run's transport between the learner and its K actor processes.
//!
//! For: moving rollout chunks (actor → learner) and policy weights (learner →
//! actors) without copying them, and waking the other side when something
//! arrived. Not for: what a chunk means ([`mlrl_shared::wire`]), starting or
//! watching processes (the learner does that; waits here time out so it can).
//!
//! Two implementations of one protocol, behind four small traits:
//! - [`ipc`]: iceoryx2 shared memory, services named from the run directory
//!   ([`ServiceNames`]). The actor fills its chunk in place in a loaned
//!   sample; the learner reads the K chunks in place.
//! - [`memory`]: an in-process twin (Mutex/Condvar) with the same checks and
//!   errors, for tests that must not touch shared memory.
//!
//! The protocol (synchronous by default): the learner publishes weights of
//! version v; each actor waits for weights newer than the last it used,
//! collects a chunk with them and publishes it; the learner receives K chunks
//! of version v (older ones are dropped and counted as stale) and publishes
//! v + 1. Weights with `stop = 1` ask the actors to exit.

pub mod ipc;
pub mod memory;
mod names;
pub mod rating;

pub use ipc::{ActorEnd, LearnerEnd};
pub use names::ServiceNames;

use mlrl_shared::wire::{ChunkHeader, ChunkLayout, WeightsHeader};
use std::time::Duration;

/// What a transport operation can fail with.
#[derive(Debug)]
pub enum TransportError {
    /// Nothing arrived in time (or, with iceoryx2, a signal ended the wait
    /// early): the caller may check its flags and peers, and retry.
    Timeout,
    /// iceoryx2 refused an operation (creating or opening a service or port,
    /// loaning, sending, receiving, waiting); says which and why.
    Service(String),
    /// A message that does not fit what the ends agreed on (chunk or weights
    /// length, actor index) or the protocol (a chunk of a newer policy than
    /// the learner asked for).
    Invalid(String),
}

impl std::fmt::Display for TransportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            TransportError::Timeout => write!(f, "timed out"),
            TransportError::Service(s) => write!(f, "iceoryx2: {s}"),
            TransportError::Invalid(s) => write!(f, "invalid message: {s}"),
        }
    }
}

impl std::error::Error for TransportError {}

/// Actor side: publishes chunks.
pub trait ChunkSink {
    /// Loans a chunk of the agreed length, lets `fill` write its header and
    /// payload in place (the payload starts as NaN), checks that the header's
    /// layout has that length and names this actor, then publishes it and
    /// wakes the learner.
    fn publish_chunk<F: FnOnce(&mut ChunkHeader, &mut [f64])>(
        &mut self,
        fill: F,
    ) -> Result<(), TransportError>;
}

/// Actor side: receives weights.
pub trait WeightsSource {
    /// Waits up to `timeout` for the latest weights with a version above
    /// `newer_than` (any version for `None`; stop messages always), and
    /// hands them to `f` in place. [`TransportError::Timeout`] if none came.
    fn wait_weights<R, F: FnOnce(&WeightsHeader, &[f32]) -> R>(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: F,
    ) -> Result<R, TransportError>;
}

/// Learner side: receives chunks.
pub trait ChunkSource {
    /// Waits up to `timeout` until `want` chunks of `policy_version` are held,
    /// then hands them to `f` in place (arrival order; the payloads are the
    /// publishers' memory) and releases them when `f` returns. Chunks of an
    /// older version are dropped and counted ([`ChunkSource::stale_chunks`]);
    /// a newer one is [`TransportError::Invalid`]. On
    /// [`TransportError::Timeout`] the chunks received so far stay held for
    /// the next call.
    fn receive_chunks<R, F: FnOnce(&[(ChunkHeader, &[f64])]) -> R>(
        &mut self,
        want: usize,
        policy_version: u64,
        timeout: Duration,
        f: F,
    ) -> Result<R, TransportError>;
    /// Chunks dropped so far because their policy version was older than the
    /// one asked for.
    fn stale_chunks(&self) -> u64;
}

/// Learner side: publishes weights.
pub trait WeightsSink {
    /// Publishes `weights` under `header` (kept as the latest for actors that
    /// start later) and wakes the actors. `weights.len()` must be
    /// `header.len()`, and the agreed length unless `header.stop == 1`.
    fn publish_weights(
        &mut self,
        header: WeightsHeader,
        weights: &[f32],
    ) -> Result<(), TransportError>;
}

/// The checks both implementations make on a filled chunk before sending.
fn check_filled_chunk(
    header: &ChunkHeader,
    actor: u32,
    chunk_len: usize,
) -> Result<(), TransportError> {
    if header.actor != actor {
        return Err(TransportError::Invalid(format!(
            "actor {actor} filled a chunk that names actor {}",
            header.actor
        )));
    }
    check_chunk(header, chunk_len, chunk_len)
}

/// A chunk's header, payload length and the agreed length must match.
fn check_chunk(
    header: &ChunkHeader,
    payload_len: usize,
    chunk_len: usize,
) -> Result<(), TransportError> {
    let needs = ChunkLayout::from_header(header).len();
    if needs != chunk_len || payload_len != chunk_len {
        return Err(TransportError::Invalid(format!(
            "chunk of actor {} has {payload_len} values and a layout of {needs}, \
             the run's chunks have {chunk_len}",
            header.actor
        )));
    }
    Ok(())
}

/// Weights must have the length their header says and, unless they are a
/// stop message, the agreed length.
fn check_weights(
    header: &WeightsHeader,
    payload_len: usize,
    weights_len: usize,
) -> Result<(), TransportError> {
    if payload_len != header.len() || (!header.is_stop() && payload_len != weights_len) {
        return Err(TransportError::Invalid(format!(
            "weights of version {} have {payload_len} values, their header says {} + {}, \
             the run's weights have {weights_len}",
            header.version, header.policy_len, header.value_len
        )));
    }
    Ok(())
}

/// Whether a received chunk is wanted (`Ok(true)`), stale (`Ok(false)`) or
/// from the future (an error).
fn wanted(header: &ChunkHeader, policy_version: u64) -> Result<bool, TransportError> {
    match header.policy_version {
        v if v == policy_version => Ok(true),
        v if v < policy_version => Ok(false),
        v => Err(TransportError::Invalid(format!(
            "chunk of actor {} comes from policy version {v}, newer than the {policy_version} asked for",
            header.actor
        ))),
    }
}

/// Drops the held chunks of an older version than `policy_version` (one of
/// a newer version is an error); returns how many it dropped. `header`
/// reads an item's chunk header.
fn drop_stale<T>(
    pending: &mut Vec<T>,
    header: impl Fn(&T) -> &ChunkHeader,
    policy_version: u64,
) -> Result<u64, TransportError> {
    let before = pending.len();
    let mut kept = Vec::with_capacity(before);
    for item in pending.drain(..) {
        if wanted(header(&item), policy_version)? {
            kept.push(item);
        }
    }
    *pending = kept;
    Ok((before - pending.len()) as u64)
}

/// Whether weights with `header` answer a wait for versions above `newer_than`.
fn answers(header: &WeightsHeader, newer_than: Option<u64>) -> bool {
    header.is_stop() || newer_than.is_none_or(|v| header.version > v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every end can move to a thread of its own.
    #[test]
    fn ends_are_send() {
        fn send<T: Send>() {}
        send::<LearnerEnd>();
        send::<ActorEnd>();
        send::<memory::MemoryLearner>();
        send::<memory::MemoryActor>();
        send::<TransportError>();
    }

    #[test]
    fn checks_name_what_is_wrong() {
        let h = ChunkHeader {
            actor: 2,
            envs: 1,
            steps: 2,
            obs_dim: 1,
            action_dim: 1,
            state_dim: 1,
            ..Default::default()
        };
        // 1×2 steps × (1 + 1 + 5 + 1) + 1 bootstrap = 17 values.
        assert!(check_chunk(&h, 17, 17).is_ok());
        let e = check_chunk(&h, 17, 18).unwrap_err().to_string();
        assert_eq!(
            e,
            "invalid message: chunk of actor 2 has 17 values and a layout of 17, \
             the run's chunks have 18"
        );
        assert!(check_filled_chunk(&h, 1, 17).is_err());
        assert!(!wanted(&h, 1).unwrap() && wanted(&h, 0).unwrap());
        let w = WeightsHeader {
            version: 3,
            policy_len: 2,
            value_len: 1,
            ..Default::default()
        };
        assert!(check_weights(&w, 3, 3).is_ok());
        assert!(check_weights(&w, 3, 4).is_err());
        assert!(answers(&w, None) && answers(&w, Some(2)) && !answers(&w, Some(3)));
        let stop = WeightsHeader {
            stop: 1,
            ..Default::default()
        };
        assert!(check_weights(&stop, 0, 3).is_ok() && answers(&stop, Some(9)));
    }
}
