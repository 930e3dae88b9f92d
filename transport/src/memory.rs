//! The in-memory twin of [`crate::ipc`]: the same traits, checks, errors and
//! semantics (latest weights kept for late actors, each publication seen
//! once per actor, stale chunks dropped and counted, at most 2 queued chunks
//! per actor with the oldest overwritten, timeouts) over a Mutex and two Condvars, for tests that must not touch
//! shared memory. Ends are `Send`, so each actor can run on its own thread.

use crate::{
    answers, check_chunk, check_filled_chunk, check_weights, drop_stale, wanted, ChunkSink,
    ChunkSource, TransportError, WeightsSink, WeightsSource,
};
use mlrl_shared::wire::{ChunkHeader, WeightsHeader};
use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Queued chunks per actor, as the iceoryx2 subscriber's buffer.
const BUFFER: usize = 2;

#[derive(Default)]
struct State {
    chunks: VecDeque<(ChunkHeader, Vec<f64>)>,
    weights: Option<(WeightsHeader, Arc<[f32]>)>,
    /// Weights published so far (each reaches each actor once, as a sample).
    weights_published: u64,
}

#[derive(Default)]
struct Shared {
    state: Mutex<State>,
    chunks_ready: Condvar,
    weights_ready: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The learner's end of an in-memory pair.
pub struct MemoryLearner {
    shared: Arc<Shared>,
    chunk_len: usize,
    weights_len: usize,
    pending: Vec<(ChunkHeader, Vec<f64>)>,
    stale: u64,
}

/// One actor's end of an in-memory pair.
pub struct MemoryActor {
    shared: Arc<Shared>,
    actor: u32,
    chunk_len: usize,
    weights_len: usize,
    /// `weights_published` when this actor last looked.
    weights_seen: u64,
}

/// A learner end and `actors` actor ends (index i is actor i), for chunks of
/// `chunk_len` f64s and weights of `weights_len` f32s.
pub fn pair(
    actors: usize,
    chunk_len: usize,
    weights_len: usize,
) -> (MemoryLearner, Vec<MemoryActor>) {
    let shared = Arc::new(Shared::default());
    let ends = (0..actors as u32)
        .map(|actor| MemoryActor {
            shared: shared.clone(),
            actor,
            chunk_len,
            weights_len,
            weights_seen: 0,
        })
        .collect();
    let learner = MemoryLearner {
        shared,
        chunk_len,
        weights_len,
        pending: Vec::with_capacity(actors),
        stale: 0,
    };
    (learner, ends)
}

impl MemoryActor {
    pub fn actor(&self) -> u32 {
        self.actor
    }
}

/// Waits on `cv` until `deadline`; `None` when it has passed.
fn wait_until<'a>(
    cv: &Condvar,
    guard: MutexGuard<'a, State>,
    deadline: Instant,
) -> Option<MutexGuard<'a, State>> {
    let now = Instant::now();
    if now >= deadline {
        return None;
    }
    let (guard, _) = cv
        .wait_timeout(guard, deadline - now)
        .unwrap_or_else(|e| e.into_inner());
    Some(guard)
}

impl ChunkSource for MemoryLearner {
    fn receive_chunks<R, F: FnOnce(&[(ChunkHeader, &[f64])]) -> R>(
        &mut self,
        want: usize,
        policy_version: u64,
        timeout: Duration,
        f: F,
    ) -> Result<R, TransportError> {
        let deadline = Instant::now() + timeout;
        self.stale += drop_stale(&mut self.pending, |c| &c.0, policy_version)?;
        let shared = self.shared.clone();
        let mut state = shared.lock();
        loop {
            while let Some((header, payload)) = state.chunks.pop_front() {
                check_chunk(&header, payload.len(), self.chunk_len)?;
                if wanted(&header, policy_version)? {
                    self.pending.push((header, payload));
                } else {
                    self.stale += 1;
                }
            }
            if self.pending.len() >= want {
                drop(state);
                let chunks = std::mem::take(&mut self.pending);
                let refs: Vec<(ChunkHeader, &[f64])> =
                    chunks.iter().map(|(h, p)| (*h, p.as_slice())).collect();
                return Ok(f(&refs));
            }
            state =
                wait_until(&shared.chunks_ready, state, deadline).ok_or(TransportError::Timeout)?;
        }
    }

    fn stale_chunks(&self) -> u64 {
        self.stale
    }
}

impl WeightsSink for MemoryLearner {
    fn publish_weights(
        &mut self,
        header: WeightsHeader,
        weights: &[f32],
    ) -> Result<(), TransportError> {
        check_weights(&header, weights.len(), self.weights_len)?;
        let mut state = self.shared.lock();
        state.weights = Some((header, weights.into()));
        state.weights_published += 1;
        drop(state);
        self.shared.weights_ready.notify_all();
        Ok(())
    }
}

impl ChunkSink for MemoryActor {
    fn publish_chunk<F: FnOnce(&mut ChunkHeader, &mut [f64])>(
        &mut self,
        fill: F,
    ) -> Result<(), TransportError> {
        let mut header = ChunkHeader::default();
        let mut payload = vec![f64::NAN; self.chunk_len];
        fill(&mut header, &mut payload);
        check_filled_chunk(&header, self.actor, self.chunk_len)?;
        let mut state = self.shared.lock();
        let queued: Vec<usize> = (state.chunks.iter().enumerate())
            .filter(|(_, (h, _))| h.actor == self.actor)
            .map(|(i, _)| i)
            .collect();
        if queued.len() >= BUFFER {
            state.chunks.remove(queued[0]);
        }
        state.chunks.push_back((header, payload));
        drop(state);
        self.shared.chunks_ready.notify_all();
        Ok(())
    }
}

impl WeightsSource for MemoryActor {
    fn wait_weights<R, F: FnOnce(&WeightsHeader, &[f32]) -> R>(
        &mut self,
        newer_than: Option<u64>,
        timeout: Duration,
        f: F,
    ) -> Result<R, TransportError> {
        let deadline = Instant::now() + timeout;
        let mut state = self.shared.lock();
        loop {
            let fresh = state.weights_published > self.weights_seen;
            self.weights_seen = state.weights_published;
            if let (true, Some((header, weights))) = (fresh, &state.weights) {
                if answers(header, newer_than) {
                    let (header, weights) = (*header, weights.clone());
                    drop(state);
                    check_weights(&header, weights.len(), self.weights_len)?;
                    return Ok(f(&header, &weights));
                }
            }
            state = wait_until(&self.shared.weights_ready, state, deadline)
                .ok_or(TransportError::Timeout)?;
        }
    }
}
