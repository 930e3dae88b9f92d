//! The iceoryx2 ends and the in-memory twin behave the same: every scenario
//! below runs against both (`memory_twin::*` and `iceoryx2::*`), and the
//! iceoryx2 runs also check that nothing of the run is left in /dev/shm or
//! /tmp/iceoryx2 once the ends are dropped.

mod common;

use common::*;
use mlrl_shared::wire::ChunkHeader;
use mlrl_transport::memory::{self, MemoryActor, MemoryLearner};
use mlrl_transport::{
    ActorEnd, ChunkSink, ChunkSource, LearnerEnd, ServiceNames, TransportError, WeightsSink,
    WeightsSource,
};
use std::time::{Duration, Instant};

const K: usize = 3;
const SHORT: Duration = Duration::from_millis(100);
const LONG: Duration = Duration::from_secs(5);

fn memory_ends() -> (MemoryLearner, impl FnMut(u32) -> MemoryActor) {
    let (learner, actors) = memory::pair(K, SMALL.len(), WEIGHTS_LEN);
    let mut actors: Vec<Option<MemoryActor>> = actors.into_iter().map(Some).collect();
    (learner, move |k: u32| actors[k as usize].take().unwrap())
}

fn ipc_ends(names: &ServiceNames) -> (LearnerEnd, impl FnMut(u32) -> ActorEnd) {
    let learner = LearnerEnd::create(names, K, SMALL.len(), WEIGHTS_LEN).unwrap();
    let names = names.clone();
    (learner, move |k: u32| {
        ActorEnd::open(&names, k, SMALL.len(), WEIGHTS_LEN).unwrap()
    })
}

/// Runs each scenario against both implementations.
macro_rules! both {
    ($($scenario:ident),* $(,)?) => {
        mod memory_twin {
            $(#[test]
            fn $scenario() {
                let (learner, open) = super::memory_ends();
                super::$scenario(learner, open);
            })*
        }
        mod iceoryx2 {
            $(#[test]
            fn $scenario() {
                let dir = tempfile::tempdir().unwrap();
                let names = mlrl_transport::ServiceNames::for_run(dir.path()).unwrap();
                let (learner, open) = super::ipc_ends(&names);
                assert!(!names.leftover_files().is_empty(), "the run's files are recognisable");
                super::$scenario(learner, open);
                assert_eq!(names.leftover_files(), Vec::<std::path::PathBuf>::new());
            })*
        }
    };
}

both!(
    a_chunk_arrives_bytewise_identical,
    the_learner_holds_k_chunks_at_once_and_keeps_them_over_a_timeout,
    weights_arrive_with_their_version_once,
    a_late_actor_gets_the_latest_weights,
    waits_time_out_instead_of_hanging,
    stale_chunks_are_dropped_and_counted,
    malformed_messages_are_refused,
    stop_reaches_the_actors,
);

fn a_chunk_arrives_bytewise_identical<L, A>(mut learner: L, mut open: impl FnMut(u32) -> A)
where
    L: ChunkSource + WeightsSink,
    A: ChunkSink + WeightsSource,
{
    let mut actor = open(1);
    actor.publish_chunk(fill(SMALL, 1, 4, 0)).unwrap();
    let got = learner
        .receive_chunks(1, 0, LONG, |chunks| {
            chunks
                .iter()
                .map(|(h, p)| (*h, bits(p)))
                .collect::<Vec<_>>()
        })
        .unwrap();
    assert_eq!(
        got,
        vec![(header(SMALL, 1, 4, 0), bits(&payload(SMALL.len(), 1, 4)))]
    );
}

fn the_learner_holds_k_chunks_at_once_and_keeps_them_over_a_timeout<L, A>(
    mut learner: L,
    mut open: impl FnMut(u32) -> A,
) where
    L: ChunkSource + WeightsSink,
    A: ChunkSink + WeightsSource,
{
    let mut actors: Vec<A> = (0..K as u32).map(&mut open).collect();
    for k in [2, 0] {
        actors[k]
            .publish_chunk(fill(SMALL, k as u32, 0, 7))
            .unwrap();
    }
    let r = learner.receive_chunks(K, 7, SHORT, |_| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    actors[1].publish_chunk(fill(SMALL, 1, 0, 7)).unwrap();
    let mut got = learner
        .receive_chunks(K, 7, LONG, |chunks| {
            // All K are borrowed at once, each still its publisher's bytes.
            for (h, p) in chunks {
                assert_eq!(bits(p), bits(&payload(SMALL.len(), h.actor, 0)));
            }
            chunks.iter().map(|(h, _)| h.actor).collect::<Vec<_>>()
        })
        .unwrap();
    got.sort();
    assert_eq!(got, vec![0, 1, 2]);
    assert_eq!(learner.stale_chunks(), 0);
    // Released: the next iteration starts empty.
    let r = learner.receive_chunks(1, 7, SHORT, |_| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
}

fn weights_arrive_with_their_version_once<L, A>(mut learner: L, mut open: impl FnMut(u32) -> A)
where
    L: ChunkSource + WeightsSink,
    A: ChunkSink + WeightsSource,
{
    let mut actors: Vec<A> = (0..2).map(&mut open).collect();
    let (h3, w3) = weights(3);
    learner.publish_weights(h3, &w3).unwrap();
    for actor in &mut actors {
        let got = actor
            .wait_weights(None, LONG, |h, w| (*h, w.to_vec()))
            .unwrap();
        assert_eq!(got, (h3, w3.clone()));
    }
    // Seen once: waiting again, even for any version, times out.
    let r = actors[0].wait_weights(None, SHORT, |h, _| h.version);
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    let (h4, w4) = weights(4);
    learner.publish_weights(h4, &w4).unwrap();
    let got = actors[0].wait_weights(Some(3), LONG, |h, w| (h.version, w.to_vec()));
    assert_eq!(got.unwrap(), (4, w4));
    // An older version than asked for is not an answer.
    let (h5, w5) = weights(5);
    learner.publish_weights(h5, &w5).unwrap();
    let r = actors[1].wait_weights(Some(5), SHORT, |h, _| h.version);
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
}

fn a_late_actor_gets_the_latest_weights<L, A>(mut learner: L, mut open: impl FnMut(u32) -> A)
where
    L: ChunkSource + WeightsSink,
    A: ChunkSink + WeightsSource,
{
    for v in [1, 2] {
        let (h, w) = weights(v);
        learner.publish_weights(h, &w).unwrap();
    }
    let mut late = open(2);
    // The learner waits for chunks, as it does while actors start.
    let r = learner.receive_chunks(1, 2, SHORT, |_| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    let got = late.wait_weights(None, LONG, |h, w| (*h, w.to_vec()));
    assert_eq!(got.unwrap(), weights(2));
}

fn waits_time_out_instead_of_hanging<L, A>(mut learner: L, mut open: impl FnMut(u32) -> A)
where
    L: ChunkSource + WeightsSink,
    A: ChunkSink + WeightsSource,
{
    let mut actor = open(0);
    let t = Instant::now();
    let r = learner.receive_chunks(1, 0, Duration::from_millis(200), |_| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    let r = actor.wait_weights(None, Duration::from_millis(200), |_, _| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    let took = t.elapsed();
    assert!(
        took >= Duration::from_millis(400) && took < Duration::from_secs(3),
        "{took:?}"
    );
}

fn stale_chunks_are_dropped_and_counted<L, A>(mut learner: L, mut open: impl FnMut(u32) -> A)
where
    L: ChunkSource + WeightsSink,
    A: ChunkSink + WeightsSource,
{
    let mut actors: Vec<A> = (0..2).map(&mut open).collect();
    actors[0].publish_chunk(fill(SMALL, 0, 0, 0)).unwrap();
    actors[1].publish_chunk(fill(SMALL, 1, 0, 0)).unwrap();
    let r = learner.receive_chunks(2, 0, SHORT, |c| c.len());
    assert_eq!(r.unwrap(), 2);
    // Actor 1 publishes an old chunk again; actor 0 one of version 1.
    actors[1].publish_chunk(fill(SMALL, 1, 1, 0)).unwrap();
    actors[0].publish_chunk(fill(SMALL, 0, 1, 1)).unwrap();
    let got = learner.receive_chunks(1, 1, LONG, |c| {
        c.iter().map(|(h, _)| *h).collect::<Vec<_>>()
    });
    assert_eq!(got.unwrap(), vec![header(SMALL, 0, 1, 1)]);
    assert_eq!(learner.stale_chunks(), 1);
    // A chunk held over a timeout turns stale when the learner moves on.
    actors[1].publish_chunk(fill(SMALL, 1, 2, 1)).unwrap();
    let r = learner.receive_chunks(2, 1, SHORT, |_| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    let r = learner.receive_chunks(1, 2, SHORT, |_| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    assert_eq!(learner.stale_chunks(), 2);
    // A chunk of a policy the learner has not published is a protocol error.
    actors[1].publish_chunk(fill(SMALL, 1, 3, 9)).unwrap();
    let r = learner.receive_chunks(1, 2, LONG, |_| ());
    assert!(
        matches!(&r, Err(TransportError::Invalid(m)) if m.contains("newer")),
        "{r:?}"
    );
}

fn malformed_messages_are_refused<L, A>(mut learner: L, mut open: impl FnMut(u32) -> A)
where
    L: ChunkSource + WeightsSink,
    A: ChunkSink + WeightsSource,
{
    let mut actor = open(0);
    let other_actor = fill(SMALL, 1, 0, 0);
    let r = actor.publish_chunk(other_actor);
    assert!(
        matches!(&r, Err(TransportError::Invalid(m)) if m.contains("names actor 1")),
        "{r:?}"
    );
    let r = actor.publish_chunk(|h: &mut ChunkHeader, _: &mut [f64]| {
        *h = header(SMALL, 0, 0, 0);
        h.steps = 4;
    });
    assert!(
        matches!(&r, Err(TransportError::Invalid(m)) if m.contains("layout")),
        "{r:?}"
    );
    // Nothing was sent.
    let r = learner.receive_chunks(1, 0, SHORT, |_| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    // Weights of another length than agreed, or than their header says.
    let (h, w) = weights(1);
    let r = learner.publish_weights(h, &w[..4]);
    assert!(matches!(r, Err(TransportError::Invalid(_))), "{r:?}");
    let mut h6 = h;
    h6.value_len = 3;
    let r = learner.publish_weights(h6, &[0.0; 6]);
    assert!(matches!(r, Err(TransportError::Invalid(_))), "{r:?}");
    // The unfilled payload is NaN, not a previous chunk's values.
    actor
        .publish_chunk(|h: &mut ChunkHeader, _: &mut [f64]| *h = header(SMALL, 0, 0, 0))
        .unwrap();
    let all_nan = learner.receive_chunks(1, 0, LONG, |c| c[0].1.iter().all(|x| x.is_nan()));
    assert!(all_nan.unwrap());
}

fn stop_reaches_the_actors<L, A>(mut learner: L, mut open: impl FnMut(u32) -> A)
where
    L: ChunkSource + WeightsSink,
    A: ChunkSink + WeightsSource,
{
    let mut actor = open(0);
    let (h, w) = weights(1);
    learner.publish_weights(h, &w).unwrap();
    assert_eq!(actor.wait_weights(None, LONG, |h, _| h.version).unwrap(), 1);
    learner.publish_weights(stop(1), &[]).unwrap();
    let got = actor.wait_weights(Some(1), LONG, |h, w| (h.is_stop(), w.len()));
    assert_eq!(got.unwrap(), (true, 0));
}
