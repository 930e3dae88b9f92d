//! The iceoryx2 ends across processes and runs: a child process as actor, two
//! runs side by side, a second learner of one run, the clean-up of a run
//! killed with SIGKILL, and a timing of a real-sized chunk.
//!
//! Child processes re-run this test binary on [`child_process_role`] with
//! `MLRL_TRANSPORT_CHILD` naming the role and `MLRL_TRANSPORT_RUN` the run
//! directory.

mod common;

use common::*;
use mlrl_transport::{
    ActorEnd, ChunkSink, ChunkSource, LearnerEnd, ServiceNames, TransportError, WeightsSink,
    WeightsSource,
};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(10);

fn names(dir: &Path) -> ServiceNames {
    ServiceNames::for_run(dir).unwrap()
}

/// Starts this test binary as a child in `role` for the run in `dir`, and
/// waits until it printed `READY`.
fn child(role: &str, dir: &Path) -> Child {
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_process_role",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("MLRL_TRANSPORT_CHILD", role)
        .env("MLRL_TRANSPORT_RUN", dir)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    for line in lines.by_ref() {
        // libtest prints the test's name on the same line first.
        if line.unwrap().ends_with("READY") {
            // Keep reading, so that the child's later output has a reader.
            std::thread::spawn(move || lines.for_each(drop));
            return child;
        }
    }
    panic!("the child ended before it was ready: {:?}", child.wait());
}

/// What a child does; a plain test run (no `MLRL_TRANSPORT_CHILD`) passes.
#[test]
fn child_process_role() {
    let Ok(role) = std::env::var("MLRL_TRANSPORT_CHILD") else {
        return;
    };
    let names = names(Path::new(&std::env::var("MLRL_TRANSPORT_RUN").unwrap()));
    match role.as_str() {
        // An actor: two chunks, each with the weights it waited for, then
        // waits for the stop.
        "actor" => {
            let mut end = ActorEnd::open(&names, 0, SMALL.len(), WEIGHTS_LEN).unwrap();
            println!("READY");
            let mut last = None;
            for sequence in 0..2 {
                let v = end.wait_weights(last, LONG, |h, _| h.version).unwrap();
                end.publish_chunk(fill(SMALL, 0, sequence, v)).unwrap();
                last = Some(v);
            }
            assert!(end.wait_weights(last, LONG, |h, _| h.is_stop()).unwrap());
        }
        // Holds both ends of a run until it is killed.
        "hold" => {
            let _learner = LearnerEnd::create(&names, 1, SMALL.len(), WEIGHTS_LEN).unwrap();
            let _actor = ActorEnd::open(&names, 0, SMALL.len(), WEIGHTS_LEN).unwrap();
            println!("READY");
            std::thread::sleep(Duration::from_secs(60));
        }
        other => panic!("unknown role {other}"),
    }
}

#[test]
fn an_actor_process_publishes_chunks_the_learner_reads() {
    let dir = tempfile::tempdir().unwrap();
    let names = names(dir.path());
    let mut learner = LearnerEnd::create(&names, 1, SMALL.len(), WEIGHTS_LEN).unwrap();
    let (h0, w0) = weights(0);
    learner.publish_weights(h0, &w0).unwrap();
    let mut actor = child("actor", dir.path());
    for v in 0..2u64 {
        let got = learner
            .receive_chunks(1, v, LONG, |c| (c[0].0, bits(c[0].1)))
            .unwrap();
        assert_eq!(
            got,
            (header(SMALL, 0, v, v), bits(&payload(SMALL.len(), 0, v)))
        );
        if v == 0 {
            let (h, w) = weights(1);
            learner.publish_weights(h, &w).unwrap();
        }
    }
    learner.publish_weights(stop(2), &[]).unwrap();
    assert!(actor.wait().unwrap().success());
    drop(learner);
    assert_eq!(names.leftover_files(), Vec::<PathBuf>::new());
}

#[test]
fn two_runs_do_not_see_each_others_chunks() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let (na, nb) = (names(a.path()), names(b.path()));
    let mut learner_a = LearnerEnd::create(&na, 1, SMALL.len(), WEIGHTS_LEN).unwrap();
    let mut learner_b = LearnerEnd::create(&nb, 1, SMALL.len(), WEIGHTS_LEN).unwrap();
    let mut actor_a = ActorEnd::open(&na, 0, SMALL.len(), WEIGHTS_LEN).unwrap();
    actor_a.publish_chunk(fill(SMALL, 0, 0, 0)).unwrap();
    let r = learner_b.receive_chunks(1, 0, Duration::from_millis(200), |_| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    assert_eq!(
        learner_a.receive_chunks(1, 0, LONG, |c| c.len()).unwrap(),
        1
    );
    let (h, w) = weights(1);
    learner_b.publish_weights(h, &w).unwrap();
    let r = actor_a.wait_weights(None, Duration::from_millis(200), |_, _| ());
    assert!(matches!(r, Err(TransportError::Timeout)), "{r:?}");
    for f in na.leftover_files() {
        assert!(!f.to_string_lossy().contains(&nb.shm_prefix()), "{f:?}");
    }
}

#[test]
fn a_second_learner_of_a_live_run_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let names = names(dir.path());
    let first = LearnerEnd::create(&names, 2, SMALL.len(), WEIGHTS_LEN).unwrap();
    let second = LearnerEnd::create(&names, 2, SMALL.len(), WEIGHTS_LEN);
    assert!(
        matches!(&second, Err(TransportError::Service(m)) if m.contains("creating the chunks service")),
        "{:?}",
        second.err()
    );
    drop(first);
    assert!(LearnerEnd::create(&names, 2, SMALL.len(), WEIGHTS_LEN).is_ok());
    assert_eq!(names.leftover_files(), Vec::<PathBuf>::new());
}

#[test]
fn opening_a_run_without_a_learner_fails() {
    let dir = tempfile::tempdir().unwrap();
    let names = names(dir.path());
    let r = ActorEnd::open(&names, 0, SMALL.len(), WEIGHTS_LEN);
    assert!(
        matches!(&r, Err(TransportError::Service(m)) if m.contains("opening")),
        "{:?}",
        r.err()
    );
    assert_eq!(names.leftover_files(), Vec::<PathBuf>::new());
}

#[test]
fn the_next_learner_cleans_up_a_run_killed_with_sigkill() {
    let dir = tempfile::tempdir().unwrap();
    let names = names(dir.path());
    let mut held = child("hold", dir.path());
    let files = names.leftover_files();
    assert!(files.iter().any(|f| f.starts_with("/dev/shm")), "{files:?}");
    held.kill().unwrap(); // SIGKILL
    held.wait().unwrap();
    assert_eq!(
        names.leftover_files(),
        files,
        "a killed process cleans up nothing"
    );
    let learner = LearnerEnd::create(&names, 1, SMALL.len(), WEIGHTS_LEN).unwrap();
    drop(learner);
    assert_eq!(names.leftover_files(), Vec::<PathBuf>::new());
}

/// Publish + receive of a walker-sized chunk (3.46 MB), in place: prints the
/// median over 30 round trips (`--nocapture` to see it).
#[test]
fn a_real_sized_chunk_round_trip_is_timed() {
    let dir = tempfile::tempdir().unwrap();
    let names = names(dir.path());
    let len = WALKER.len();
    let mut learner = LearnerEnd::create(&names, 1, len, WEIGHTS_LEN).unwrap();
    let mut actor = ActorEnd::open(&names, 0, len, WEIGHTS_LEN).unwrap();
    let (mut publish, mut receive, mut round) = (vec![], vec![], vec![]);
    for sequence in 0..30u64 {
        let t0 = Instant::now();
        actor
            .publish_chunk(|h, p| {
                *h = header(WALKER, 0, sequence, 0);
                p[0] = sequence as f64;
                p[len - 1] = -(sequence as f64);
            })
            .unwrap();
        let t1 = Instant::now();
        let (first, last) = learner
            .receive_chunks(1, 0, LONG, |c| (c[0].1[0], c[0].1[len - 1]))
            .unwrap();
        let t2 = Instant::now();
        assert_eq!((first, last), (sequence as f64, -(sequence as f64)));
        publish.push(t1 - t0);
        receive.push(t2 - t1);
        round.push(t2 - t0);
    }
    let median = |xs: &mut Vec<Duration>| {
        xs.sort();
        xs[xs.len() / 2]
    };
    // For scale: one copy of the payload.
    let src = vec![1.0f64; len];
    let t = Instant::now();
    let copy = std::hint::black_box(src.clone());
    let copy_time = t.elapsed();
    drop(copy);
    eprintln!(
        "chunk of {len} f64 ({:.2} MB): publish (loan, NaN init, header, send, notify) {:?}, \
         receive (wake, borrow, closure, release) {:?}, round trip {:?}; one memcpy {:?}",
        (len * 8) as f64 / 1e6,
        median(&mut publish),
        median(&mut receive),
        median(&mut round),
        copy_time
    );
}
