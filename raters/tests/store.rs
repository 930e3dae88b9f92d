//! The rating store end to end: ratings in, aggregates out exactly once,
//! across restarts of the store and of its consumer; validation; agreement;
//! export; the SQLite file's settings.

use mlrl_raters::alpha::krippendorff_alpha_ordinal;
use mlrl_raters::export::{export, ExportFormat};
use mlrl_raters::store::{Aggregated, Counts, Delivery, SegmentMeta, Store, StoreError};
use mlrl_shared::config::Aggregate;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        static N: AtomicU64 = AtomicU64::new(0);
        let dir = std::env::temp_dir().join(format!(
            "mlrl-store-{name}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        TempDir(dir)
    }

    fn db(&self) -> PathBuf {
        self.0.join("ratings.sqlite")
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn seg(id: &str, n_classes: u32) -> SegmentMeta {
    SegmentMeta {
        id: id.into(),
        task: "walker-walk".into(),
        steps: 50,
        n_classes,
    }
}

fn open(path: &Path) -> Store {
    Store::open(path, Aggregate::Median).unwrap()
}

fn invalid_message<T: std::fmt::Debug>(r: Result<T, StoreError>) -> String {
    match r {
        Err(StoreError::Invalid(msg)) => msg,
        other => panic!("expected Invalid, got {other:?}"),
    }
}

#[test]
fn rating_round_trip() {
    let dir = TempDir::new("round-trip");
    let store = open(&dir.db());
    assert!(store.add_segment(&seg("s1", 3), 1).unwrap());
    let (alice, token) = store.sign_in("  alice ").unwrap();
    assert_eq!(alice.name, "alice");
    assert_eq!(store.rater_by_token(&token).unwrap(), Some(alice.clone()));
    assert_eq!(store.next_for(alice.id).unwrap(), Some(seg("s1", 3)));
    assert_eq!(store.waiting_for(alice.id).unwrap(), 1);

    let done = store.rate(alice.id, "s1", 2).unwrap();
    assert_eq!(
        done,
        Some(Aggregated {
            seq: 1,
            segment_id: "s1".into(),
            class: 2,
            n_ratings: 1
        })
    );
    assert_eq!(store.next_for(alice.id).unwrap(), None);
    assert_eq!(store.waiting_for(alice.id).unwrap(), 0);
    let rows = store.ratings().unwrap();
    assert_eq!(rows.len(), 1);
    assert_eq!(
        (
            rows[0].segment_id.as_str(),
            rows[0].task.as_str(),
            rows[0].rater.as_str(),
            rows[0].class
        ),
        ("s1", "walker-walk", "alice", 2)
    );
    assert_eq!(store.undelivered(10).unwrap(), vec![done.unwrap()]);
}

#[test]
fn validation_errors_are_invalid_with_clear_messages() {
    let dir = TempDir::new("validation");
    let store = open(&dir.db());
    store.add_segment(&seg("s1", 3), 2).unwrap();
    let (alice, _) = store.sign_in("alice").unwrap();

    let msg = invalid_message(store.rate(alice.id, "s1", 3));
    assert_eq!(
        msg,
        "class 3 is out of range for segment \"s1\": its classes are 0 to 2"
    );
    let msg = invalid_message(store.rate(alice.id, "nope", 0));
    assert_eq!(msg, "unknown segment \"nope\"");
    let msg = invalid_message(store.rate(alice.id + 100, "s1", 0));
    assert_eq!(msg, format!("unknown rater {}", alice.id + 100));
    assert_eq!(store.rating_of(alice.id, "s1").unwrap(), None);
    store.rate(alice.id, "s1", 1).unwrap();
    assert_eq!(store.rating_of(alice.id, "s1").unwrap(), Some(1));
    let msg = invalid_message(store.rate(alice.id, "s1", 0));
    assert_eq!(msg, "\"alice\" has already rated segment \"s1\"");
    // The failed calls stored nothing.
    assert_eq!(store.ratings().unwrap().len(), 1);

    assert!(invalid_message(store.next_for(999)).contains("unknown rater 999"));
    assert!(invalid_message(store.skip(alice.id, "nope")).contains("unknown segment"));
    assert!(invalid_message(store.sign_in("   ")).contains("1 to 40 characters"));
    assert!(invalid_message(store.sign_in(&"x".repeat(41))).contains("got 41"));
    assert!(
        store.sign_in(&"é".repeat(40)).is_ok(),
        "40 characters, 80 bytes"
    );
    assert!(invalid_message(store.sign_in("a\tb")).contains("control"));
    assert!(invalid_message(store.add_segment(&seg("s2", 1), 3)).contains("n_classes"));
    assert!(invalid_message(store.add_segment(&seg("s2", 3), 0)).contains("ratings wanted"));
    assert!(invalid_message(store.add_segment(&seg("", 3), 1)).contains("segment id"));
    // The error displays as its message.
    let err = store.rate(alice.id, "s1", 9).unwrap_err();
    assert_eq!(
        err.to_string(),
        "class 9 is out of range for segment \"s1\": its classes are 0 to 2"
    );
}

#[test]
fn add_segment_is_idempotent_and_fifo() {
    let dir = TempDir::new("fifo");
    let store = open(&dir.db());
    assert!(store.add_segment(&seg("b", 3), 1).unwrap());
    assert!(store.add_segment(&seg("a", 3), 1).unwrap());
    assert!(
        !store.add_segment(&seg("b", 3), 1).unwrap(),
        "same segment again"
    );
    let msg = invalid_message(store.add_segment(&seg("b", 5), 1));
    assert!(
        msg.starts_with("segment \"b\" already exists with task"),
        "{msg}"
    );
    assert_eq!(store.counts().unwrap().segments, 2);
    let (r, _) = store.sign_in("r").unwrap();
    // Order of arrival, not of id.
    assert_eq!(store.next_for(r.id).unwrap().unwrap().id, "b");
    store.skip(r.id, "b").unwrap();
    store.skip(r.id, "b").unwrap();
    assert_eq!(store.next_for(r.id).unwrap().unwrap().id, "a");
    assert_eq!(store.waiting_for(r.id).unwrap(), 1);
    // Another rater still gets the skipped one first.
    let (q, _) = store.sign_in("q").unwrap();
    assert_eq!(store.next_for(q.id).unwrap().unwrap().id, "b");
}

#[test]
fn three_ratings_aggregate_to_the_lower_median() {
    let dir = TempDir::new("median");
    let store = open(&dir.db());
    store.add_segment(&seg("s1", 5), 3).unwrap();
    let raters: Vec<i64> = ["a", "b", "c", "d"]
        .iter()
        .map(|n| store.sign_in(n).unwrap().0.id)
        .collect();
    assert_eq!(store.rate(raters[0], "s1", 4).unwrap(), None);
    assert_eq!(store.rate(raters[1], "s1", 0).unwrap(), None);
    assert_eq!(store.undelivered(10).unwrap(), vec![]);
    // Sorted 0 2 4: 2.
    let done = store.rate(raters[2], "s1", 2).unwrap().unwrap();
    assert_eq!(
        done,
        Aggregated {
            seq: 1,
            segment_id: "s1".into(),
            class: 2,
            n_ratings: 3
        }
    );
    // Full: no fourth rating, and no one is offered it.
    assert_eq!(store.next_for(raters[3]).unwrap(), None);
    let msg = invalid_message(store.rate(raters[3], "s1", 1));
    assert_eq!(msg, "segment \"s1\" already has the 3 ratings it asked for");
    assert_eq!(store.undelivered(10).unwrap(), vec![done]);
}

#[test]
fn mean_store_aggregates_by_mean() {
    let dir = TempDir::new("mean");
    let store = Store::open(&dir.db(), Aggregate::Mean).unwrap();
    store.add_segment(&seg("s1", 5), 3).unwrap();
    let ids: Vec<i64> = ["a", "b", "c"]
        .iter()
        .map(|n| store.sign_in(n).unwrap().0.id)
        .collect();
    store.rate(ids[0], "s1", 0).unwrap();
    store.rate(ids[1], "s1", 4).unwrap();
    // (0 + 4 + 4) / 3 = 2.67 -> 3.
    assert_eq!(store.rate(ids[2], "s1", 4).unwrap().unwrap().class, 3);
}

#[test]
fn reopening_loses_nothing() {
    let dir = TempDir::new("reopen");
    let (alice, token, bob_token) = {
        let store = open(&dir.db());
        store.add_segment(&seg("s1", 3), 2).unwrap();
        store.add_segment(&seg("s2", 3), 2).unwrap();
        store.add_segment(&seg("s3", 3), 2).unwrap();
        let (alice, token) = store.sign_in("alice").unwrap();
        let (bob, bob_token) = store.sign_in("bob").unwrap();
        store.rate(alice.id, "s1", 0).unwrap();
        store.rate(bob.id, "s1", 2).unwrap();
        store.rate(alice.id, "s2", 1).unwrap();
        store.skip(bob.id, "s2").unwrap();
        store.ack(1).unwrap();
        (alice, token, bob_token)
    };
    let store = open(&dir.db());
    assert_eq!(store.rater_by_token(&token).unwrap(), Some(alice.clone()));
    let bob = store.rater_by_token(&bob_token).unwrap().unwrap();
    assert_eq!(store.acked_seq().unwrap(), 1);
    assert_eq!(
        store.counts().unwrap(),
        Counts {
            segments: 3,
            waiting: 2,
            ratings: 3,
            raters: 2,
            aggregated: 1,
            delivered: 1
        }
    );
    // Bob's skip survived: he gets s3, not s2.
    assert_eq!(store.next_for(bob.id).unwrap().unwrap().id, "s3");
    assert_eq!(
        store.per_rater().unwrap(),
        vec![("alice".to_string(), 2), ("bob".to_string(), 1)]
    );
    // Alice's rating of s2 survived: one more (from a new rater) completes it.
    let (carol, _) = store.sign_in("carol").unwrap();
    let done = store.rate(carol.id, "s2", 1).unwrap().unwrap();
    assert_eq!((done.seq, done.class, done.n_ratings), (2, 1, 2));
    assert_eq!(store.undelivered(10).unwrap(), vec![done]);
    // New segments queue after the old ones.
    store.add_segment(&seg("s0", 3), 1).unwrap();
    assert_eq!(store.next_for(carol.id).unwrap().unwrap().id, "s3");
}

#[test]
fn signing_in_again_is_the_same_rater_with_a_second_session() {
    let dir = TempDir::new("sign-in");
    let store = open(&dir.db());
    let (first, old) = store.sign_in("alice").unwrap();
    let (again, new) = store.sign_in("alice").unwrap();
    assert_eq!(first, again);
    assert_ne!(old, new);
    // Two devices: both sessions work; signing one out ends that one only.
    assert_eq!(store.rater_by_token(&old).unwrap(), Some(first.clone()));
    assert!(store.sign_out(&old).unwrap());
    assert!(!store.sign_out(&old).unwrap());
    assert_eq!(store.rater_by_token(&old).unwrap(), None);
    assert_eq!(store.rater_by_token(&new).unwrap(), Some(first));
    assert_eq!(store.rater_by_token("").unwrap(), None);
    assert_eq!(store.rater_by_token(&new.to_uppercase()).unwrap(), None);
    assert_eq!(store.rater_by_token("' OR 1=1 --").unwrap(), None);
    // The file keeps no token.
    drop(store);
    let bytes = std::fs::read(dir.db()).unwrap();
    let wal = std::fs::read(dir.0.join("ratings.sqlite-wal")).unwrap_or_default();
    for haystack in [&bytes, &wal] {
        assert!(
            !haystack.windows(64).any(|w| w == new.as_bytes()),
            "token stored in plain"
        );
    }
}

#[test]
fn acks_are_monotone_and_bounded() {
    let dir = TempDir::new("ack");
    let store = open(&dir.db());
    let (r, _) = store.sign_in("r").unwrap();
    for i in 0..3 {
        store.add_segment(&seg(&format!("s{i}"), 2), 1).unwrap();
        store.rate(r.id, &format!("s{i}"), 1).unwrap();
    }
    store.ack(2).unwrap();
    store.ack(1).unwrap();
    assert_eq!(store.acked_seq().unwrap(), 2);
    assert_eq!(
        store
            .undelivered(10)
            .unwrap()
            .iter()
            .map(|a| a.seq)
            .collect::<Vec<_>>(),
        vec![3]
    );
    let msg = invalid_message(store.ack(4));
    assert_eq!(msg, "cannot ack seq 4: the last aggregated seq is 3");
    assert_eq!(
        store
            .aggregated_after(0, 2)
            .unwrap()
            .iter()
            .map(|a| a.seq)
            .collect::<Vec<_>>(),
        vec![1, 2]
    );
    assert_eq!(store.counts().unwrap().delivered, 2);
}

/// A learner stand-in: what it applied and its last seq live in a
/// checkpoint file, written atomically after each batch; a crash loses what
/// is only in memory.
struct FakeLearner {
    checkpoint: PathBuf,
    applied: Vec<(u64, String, u32)>,
    delivery: Delivery,
}

impl FakeLearner {
    fn start(checkpoint: &Path) -> FakeLearner {
        let (applied, last) = match std::fs::read_to_string(checkpoint) {
            Ok(text) => serde_json::from_str::<(Vec<(u64, String, u32)>, u64)>(&text).unwrap(),
            Err(_) => (Vec::new(), 0),
        };
        FakeLearner {
            checkpoint: checkpoint.to_path_buf(),
            applied,
            delivery: Delivery::new(last),
        }
    }

    fn apply(&mut self, batch: &[Aggregated]) {
        for a in self.delivery.fresh(batch) {
            self.applied.push((a.seq, a.segment_id.clone(), a.class));
            assert!(self.delivery.applied(a.seq));
        }
    }

    fn checkpoint(&self) {
        let tmp = self.checkpoint.with_extension("tmp");
        let text = serde_json::to_string(&(&self.applied, self.delivery.last_applied())).unwrap();
        std::fs::write(&tmp, text).unwrap();
        std::fs::rename(&tmp, &self.checkpoint).unwrap();
    }

    /// One full round: fetch, apply, checkpoint, ack.
    fn round(&mut self, store: &Store) {
        self.apply(&store.undelivered(2).unwrap());
        self.checkpoint();
        store.ack(self.delivery.last_applied()).unwrap();
    }
}

#[test]
fn each_aggregate_reaches_the_learner_exactly_once_across_restarts() {
    let dir = TempDir::new("exactly-once");
    let ckpt = dir.0.join("learner.json");
    let mut store = open(&dir.db());
    let (r, token) = store.sign_in("r").unwrap();
    let mut learner = FakeLearner::start(&ckpt);
    let mut n = 0;
    let mut rate_one = |store: &Store| {
        let id = format!("s{n}");
        n += 1;
        store.add_segment(&seg(&id, 4), 1).unwrap();
        store.rate(r.id, &id, (n % 4) as u32).unwrap().unwrap();
    };

    for _ in 0..3 {
        rate_one(&store);
    }
    learner.round(&store); // applies 1, 2 (limit 2); acks 2
    rate_one(&store); // 4

    // The learner crashes after applying and checkpointing, before acking.
    learner.apply(&store.undelivered(10).unwrap()); // 3, 4
    learner.checkpoint();
    drop(learner);
    let mut learner = FakeLearner::start(&ckpt);
    learner.round(&store); // resent 3, 4 are dropped; acks 4
    assert_eq!(learner.applied.len(), 4);

    // The learner crashes after applying, before its checkpoint.
    rate_one(&store); // 5
    learner.apply(&store.undelivered(10).unwrap());
    drop(learner);
    let mut learner = FakeLearner::start(&ckpt);
    assert_eq!(learner.applied.len(), 4, "the crash lost the unsaved apply");

    // The store restarts (the web process), with 5 unacked.
    drop(store);
    store = open(&dir.db());
    assert_eq!(store.rater_by_token(&token).unwrap().unwrap().id, r.id);
    rate_one(&store); // 6
    learner.round(&store); // 5, 6
    learner.round(&store); // nothing new
                           // Both restart at once, with nothing unacked and then more to come.
    drop(store);
    drop(learner);
    store = open(&dir.db());
    let mut learner = FakeLearner::start(&ckpt);
    rate_one(&store); // 7
    learner.round(&store);
    // An ack lost in transit: the learner re-fetches everything it already has.
    learner.apply(&store.aggregated_after(0, 100).unwrap());

    let seqs: Vec<u64> = learner.applied.iter().map(|a| a.0).collect();
    assert_eq!(seqs, (1..=7).collect::<Vec<u64>>());
    let ids: Vec<String> = learner.applied.iter().map(|a| a.1.clone()).collect();
    assert_eq!(ids, (0..7).map(|i| format!("s{i}")).collect::<Vec<_>>());
    assert_eq!(store.acked_seq().unwrap(), 7);
    assert_eq!(store.undelivered(10).unwrap(), vec![]);
}

#[test]
fn concurrent_raters_complete_each_segment_once() {
    let dir = TempDir::new("threads");
    let store = Arc::new(open(&dir.db()));
    let segments = 20;
    for i in 0..segments {
        store.add_segment(&seg(&format!("s{i}"), 3), 3).unwrap();
    }
    // Six raters on four threads, half of them through a second connection
    // to the same file (a second process).
    let other = Arc::new(open(&dir.db()));
    let handles: Vec<_> = (0..6)
        .map(|t| {
            let store = if t % 2 == 0 {
                Arc::clone(&store)
            } else {
                Arc::clone(&other)
            };
            std::thread::spawn(move || {
                let (me, _) = store.sign_in(&format!("rater {t}")).unwrap();
                let mut completed = Vec::new();
                while let Some(s) = store.next_for(me.id).unwrap() {
                    match store.rate(me.id, &s.id, (t % 3) as u32) {
                        Ok(Some(a)) => completed.push(a),
                        Ok(None) => {}
                        // Someone else filled it between next_for and rate.
                        Err(StoreError::Invalid(msg)) => {
                            assert!(msg.contains("already has"), "{msg}")
                        }
                        Err(e) => panic!("{e}"),
                    }
                }
                completed
            })
        })
        .collect();
    let mut completed: Vec<Aggregated> = handles
        .into_iter()
        .flat_map(|h| h.join().unwrap())
        .collect();
    completed.sort_by_key(|a| a.seq);
    assert_eq!(
        completed.iter().map(|a| a.seq).collect::<Vec<_>>(),
        (1..=segments as u64).collect::<Vec<_>>()
    );
    assert!(completed.iter().all(|a| a.n_ratings == 3));
    assert_eq!(store.undelivered(100).unwrap(), completed);
    let counts = store.counts().unwrap();
    assert_eq!(
        (counts.ratings, counts.aggregated, counts.waiting),
        (3 * segments, segments, 0)
    );
}

/// Krippendorff (2011)'s example (classes 1..5 there, 0..4 here; see
/// `alpha.rs` for the hand computation): ordinal α = 1 − 1891·13/133160.
#[test]
fn alpha_from_the_store_equals_the_hand_value() {
    let dir = TempDir::new("alpha");
    let store = open(&dir.db());
    let rows: [[u32; 12]; 4] = [
        [1, 2, 3, 3, 2, 1, 4, 1, 2, 0, 0, 0],
        [1, 2, 3, 3, 2, 2, 4, 1, 2, 5, 0, 3],
        [0, 3, 3, 3, 2, 3, 4, 2, 2, 5, 1, 0],
        [1, 2, 3, 3, 2, 4, 4, 1, 2, 5, 1, 0],
    ];
    assert_eq!(store.alpha().unwrap(), None);
    for u in 0..12 {
        store.add_segment(&seg(&format!("u{u}"), 5), 4).unwrap();
    }
    for (coder, row) in rows.iter().enumerate() {
        let (r, _) = store.sign_in(&format!("coder {coder}")).unwrap();
        for (u, &v) in row.iter().enumerate() {
            if v > 0 {
                store.rate(r.id, &format!("u{u}"), v - 1).unwrap();
            }
        }
    }
    let units = store.units().unwrap();
    assert_eq!(units.len(), 12);
    assert_eq!(units[5], vec![0, 1, 2, 3]);
    assert_eq!(units[11], vec![2]);
    let alpha = store.alpha().unwrap().unwrap();
    assert!(
        (alpha - (1.0 - 1891.0 * 13.0 / 133160.0)).abs() < 1e-12,
        "{alpha}"
    );
    assert_eq!(Some(alpha), krippendorff_alpha_ordinal(&units));
}

fn export_fixture(dir: &TempDir) -> Store {
    let clock = Arc::new(AtomicU64::new(1_704_164_645)); // 2024-01-02T03:04:05Z
    let tick = Arc::clone(&clock);
    let store = open(&dir.db()).with_clock(move || tick.fetch_add(61, Ordering::Relaxed));
    store.add_segment(&seg("s1", 3), 2).unwrap();
    store
        .add_segment(
            &SegmentMeta {
                id: "s,2".into(),
                task: "cheetah-run".into(),
                steps: 50,
                n_classes: 3,
            },
            2,
        )
        .unwrap();
    let (plain, _) = store.sign_in("alice").unwrap();
    let (odd, _) = store.sign_in("Smith, \"Bo\"").unwrap();
    store.rate(plain.id, "s1", 2).unwrap();
    store.rate(odd.id, "s,2", 0).unwrap();
    store.rate(odd.id, "s1", 1).unwrap();
    store
}

#[test]
fn export_csv_is_exact() {
    let dir = TempDir::new("csv");
    let store = export_fixture(&dir);
    let mut out = Vec::new();
    assert_eq!(export(&store, ExportFormat::Csv, &mut out).unwrap(), 3);
    // Clock ticks: segments at :05 and +61, sign-ins +122 and +183, ratings
    // +244, +305, +366.
    let expected = "segment_id,task,rater,class,time,unix\r\n\
        s1,walker-walk,alice,2,2024-01-02T03:08:09Z,1704164889\r\n\
        \"s,2\",cheetah-run,\"Smith, \"\"Bo\"\"\",0,2024-01-02T03:09:10Z,1704164950\r\n\
        s1,walker-walk,\"Smith, \"\"Bo\"\"\",1,2024-01-02T03:10:11Z,1704165011\r\n";
    assert_eq!(String::from_utf8(out).unwrap(), expected);
}

#[test]
fn export_jsonl_is_exact() {
    let dir = TempDir::new("jsonl");
    let store = export_fixture(&dir);
    let mut out = Vec::new();
    assert_eq!(export(&store, ExportFormat::Jsonl, &mut out).unwrap(), 3);
    let expected = concat!(
        r#"{"segment_id":"s1","task":"walker-walk","rater":"alice","class":2,"time":"2024-01-02T03:08:09Z","unix":1704164889}"#,
        "\n",
        r#"{"segment_id":"s,2","task":"cheetah-run","rater":"Smith, \"Bo\"","class":0,"time":"2024-01-02T03:09:10Z","unix":1704164950}"#,
        "\n",
        r#"{"segment_id":"s1","task":"walker-walk","rater":"Smith, \"Bo\"","class":1,"time":"2024-01-02T03:10:11Z","unix":1704165011}"#,
        "\n",
    );
    assert_eq!(String::from_utf8(out).unwrap(), expected);
}

#[test]
fn sql_injection_in_a_name_is_just_a_name() {
    let dir = TempDir::new("injection");
    let store = open(&dir.db());
    store.add_segment(&seg("s1", 3), 2).unwrap();
    let evil = "Robert'); DROP TABLE ratings;--";
    let (bobby, token) = store.sign_in(evil).unwrap();
    assert_eq!(bobby.name, evil);
    store.rate(bobby.id, "s1", 1).unwrap();
    store
        .add_segment(&seg("x'); DROP TABLE segments;--", 3), 1)
        .unwrap();
    assert_eq!(
        invalid_message(store.rate(bobby.id, "' OR '1'='1", 0)),
        "unknown segment \"' OR '1'='1\""
    );
    drop(store);
    let store = open(&dir.db());
    assert_eq!(store.rater_by_token(&token).unwrap().unwrap().name, evil);
    assert_eq!(store.per_rater().unwrap(), vec![(evil.to_string(), 1)]);
    assert_eq!(store.ratings().unwrap()[0].rater, evil);
    assert_eq!(store.counts().unwrap().segments, 2);
}

#[test]
fn the_file_is_in_wal_mode_with_a_schema_version() {
    let dir = TempDir::new("wal");
    let store = open(&dir.db());
    let conn = rusqlite::Connection::open(dir.db()).unwrap();
    let mode: String = conn
        .query_row("PRAGMA journal_mode", [], |r| r.get(0))
        .unwrap();
    assert_eq!(mode, "wal");
    let version: i64 = conn
        .query_row("SELECT version FROM schema_version", [], |r| r.get(0))
        .unwrap();
    assert_eq!(version, 4);
    drop(store);

    // A file from a newer program is refused, not mangled.
    conn.execute("UPDATE schema_version SET version = 99", [])
        .unwrap();
    drop(conn);
    let msg = invalid_message(Store::open(&dir.db(), Aggregate::Median));
    assert!(msg.contains("schema version 99"), "{msg}");
}

#[test]
fn a_name_is_claimed_with_a_personal_code() {
    let dir = TempDir::new("codes");
    let store = open(&dir.db());
    let ada = store.sign_in_with_code(" Ada ", None).unwrap().unwrap();
    let code = ada.code.clone().expect("a new name gets a code");
    assert_eq!(ada.rater.name, "Ada");
    assert_eq!(code.len(), 14, "{code}");
    assert_eq!(code.matches('-').count(), 2, "{code}");
    // Taken: no code, a wrong code → refused; the first session goes on.
    assert_eq!(store.sign_in_with_code("Ada", None).unwrap(), None);
    assert_eq!(
        store
            .sign_in_with_code("Ada", Some("aaaa-bbbb-cccc"))
            .unwrap(),
        None
    );
    assert_eq!(
        store.rater_by_token(&ada.token).unwrap(),
        Some(ada.rater.clone())
    );
    // The right code, in any case and without dashes: a second device.
    let typed = code.to_uppercase().replace('-', " ");
    let again = store
        .sign_in_with_code("Ada", Some(&typed))
        .unwrap()
        .unwrap();
    assert_eq!(
        (again.rater.clone(), again.code.clone()),
        (ada.rater.clone(), None)
    );
    assert_ne!(again.token, ada.token);
    assert_eq!(
        store.rater_by_token(&ada.token).unwrap(),
        Some(ada.rater.clone())
    );
    // Another name's code does not open this one.
    let bob = store.sign_in_with_code("Bob", None).unwrap().unwrap();
    assert_eq!(
        store.sign_in_with_code("Ada", bob.code.as_deref()).unwrap(),
        None
    );
    // A name made locally (the simulated rater) has no code: the web cannot take it.
    store.sign_in("simulated").unwrap();
    assert_eq!(store.sign_in_with_code("simulated", None).unwrap(), None);
    assert_eq!(
        store.sign_in_with_code("simulated", Some("")).unwrap(),
        None
    );
    // The file keeps no code.
    drop(store);
    let bytes = std::fs::read(dir.db()).unwrap();
    let wal = std::fs::read(dir.0.join("ratings.sqlite-wal")).unwrap_or_default();
    for haystack in [&bytes, &wal] {
        assert!(!haystack.windows(14).any(|w| w == code.as_bytes()));
    }
}

#[test]
fn sessions_expire() {
    let dir = TempDir::new("expiry");
    let now = Arc::new(AtomicU64::new(1_000_000));
    let clock = Arc::clone(&now);
    let store = open(&dir.db())
        .with_clock(move || clock.load(Ordering::Relaxed))
        .with_session_ttl(std::time::Duration::from_secs(60));
    assert_eq!(store.session_ttl().as_secs(), 60);
    let (alice, token) = store.sign_in("alice").unwrap();
    now.fetch_add(59, Ordering::Relaxed);
    assert_eq!(store.rater_by_token(&token).unwrap(), Some(alice));
    now.fetch_add(1, Ordering::Relaxed);
    assert_eq!(store.rater_by_token(&token).unwrap(), None);
}

#[test]
fn leases_give_concurrent_raters_different_segments() {
    let dir = TempDir::new("leases");
    let now = Arc::new(AtomicU64::new(1_000_000));
    let clock = Arc::clone(&now);
    let store = open(&dir.db()).with_clock(move || clock.load(Ordering::Relaxed));
    for id in ["a", "b"] {
        store.add_segment(&seg(id, 3), 2).unwrap();
    }
    let lease = std::time::Duration::from_secs(100);
    let ids: Vec<i64> = ["p", "q", "r", "s", "t"]
        .iter()
        .map(|n| store.sign_in(n).unwrap().0.id)
        .collect();
    let next = |r: i64| store.lease_next(r, &[], lease).unwrap().map(|s| s.id);
    // "a" needs 2 ratings: two people at most; then "b"; then nothing.
    assert_eq!(next(ids[0]).as_deref(), Some("a"));
    assert_eq!(
        next(ids[0]).as_deref(),
        Some("a"),
        "asking again renews, same clip"
    );
    assert_eq!(next(ids[1]).as_deref(), Some("a"));
    assert_eq!(next(ids[2]).as_deref(), Some("b"));
    assert_eq!(next(ids[3]).as_deref(), Some("b"));
    assert_eq!(next(ids[4]), None);
    assert_eq!(store.waiting_for(ids[4]).unwrap(), 0);
    // A rating ends its lease and counts instead: still full.
    store.rate(ids[0], "a", 1).unwrap();
    assert_eq!(next(ids[4]), None);
    // A skip frees the place.
    store.skip(ids[1], "a").unwrap();
    assert_eq!(next(ids[4]).as_deref(), Some("a"));
    // Leases expire: after 100 s, "b" is open to others again.
    now.fetch_add(100, Ordering::Relaxed);
    assert_eq!(store.waiting_for(ids[0]).unwrap(), 1);
    assert_eq!(next(ids[0]).as_deref(), Some("b"));
    // `exclude` may name only clips the rater was shown.
    let e = invalid_message(store.lease_next(ids[1], &["b".to_string()], lease));
    assert!(e.contains("\"b\", a clip you were not shown"), "{e}");
}

#[test]
fn the_raters_of_one_address_share_a_cap_on_leases() {
    let dir = TempDir::new("leases-address");
    let now = Arc::new(AtomicU64::new(1_000_000));
    let clock = Arc::clone(&now);
    let store = open(&dir.db()).with_clock(move || clock.load(Ordering::Relaxed));
    for i in 0..6 {
        store.add_segment(&seg(&format!("s{i}"), 3), 1).unwrap();
    }
    let lease = std::time::Duration::from_secs(100);
    let ids: Vec<i64> = ["p", "q", "r"]
        .iter()
        .map(|n| store.sign_in(n).unwrap().0.id)
        .collect();
    let next = |r: i64, from: &str| {
        store
            .lease_next_from(r, &[], lease, from, 2)
            .unwrap()
            .map(|s| s.id)
    };
    assert_eq!(next(ids[0], "10.0.0.1").as_deref(), Some("s0"));
    assert_eq!(next(ids[1], "10.0.0.1").as_deref(), Some("s1"));
    // The address holds its two: nothing new for it, not even another name.
    assert_eq!(next(ids[2], "10.0.0.1"), None);
    // A lease renewed does not count twice.
    assert_eq!(next(ids[0], "10.0.0.1").as_deref(), Some("s0"));
    // Another address is not held back; the local way in has no cap.
    assert_eq!(next(ids[2], "10.0.0.2").as_deref(), Some("s2"));
    assert_eq!(
        store
            .lease_next(ids[2], &[], lease)
            .unwrap()
            .map(|s| s.id)
            .as_deref(),
        Some("s2")
    );
    // A rating frees its place.
    store.rate_leased(ids[1], "s1", 1).unwrap();
    assert_eq!(next(ids[1], "10.0.0.1").as_deref(), Some("s3"));
    // Leases expire, and the place with them.
    now.fetch_add(100, Ordering::Relaxed);
    assert!(next(ids[2], "10.0.0.1").is_some());
}

#[test]
fn leases_hold_under_concurrent_requests() {
    let dir = TempDir::new("leases-threads");
    let store = Arc::new(open(&dir.db()));
    for i in 0..8 {
        store.add_segment(&seg(&format!("s{i}"), 3), 1).unwrap();
    }
    let got: Vec<Option<String>> = (0..8)
        .map(|t| {
            let store = Arc::clone(&store);
            std::thread::spawn(move || {
                let (me, _) = store.sign_in(&format!("rater {t}")).unwrap();
                store
                    .lease_next(me.id, &[], std::time::Duration::from_secs(60))
                    .unwrap()
                    .map(|s| s.id)
            })
        })
        .collect::<Vec<_>>()
        .into_iter()
        .map(|h| h.join().unwrap())
        .collect();
    let mut ids: Vec<String> = got.into_iter().map(Option::unwrap).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(
        ids.len(),
        8,
        "eight raters, eight different segments: {ids:?}"
    );
}

/// Issue 29: a write that waits for the database's write lock (held here
/// by another connection, as another process or a long transaction would
/// hold it) holds up no read. While the store's own write waits, the reads
/// every request makes (the sign-in check), those of /stats, /api/next's
/// listing and the video lookup answer, from many threads at once, with
/// what is committed (not the other connection's uncommitted row); then
/// the lock is freed and the write goes through.
#[test]
fn reads_answer_while_a_write_waits_for_the_lock() {
    use std::time::Duration;
    let dir = TempDir::new("read-beside-write");
    let store = open(&dir.db());
    store.add_segment(&seg("s1", 3), 2).unwrap();
    store.add_segment(&seg("s2", 3), 2).unwrap();
    let (alice, token) = store.sign_in("alice").unwrap();
    store.rate(alice.id, "s1", 2).unwrap();
    let counts = store.counts().unwrap();
    // Another connection's long write: it holds the write lock until it commits.
    let other = rusqlite::Connection::open(dir.db()).unwrap();
    other
        .execute_batch(
            "BEGIN IMMEDIATE;
             INSERT INTO segments (id, seq, task, steps, n_classes, wanted, created_unix)
             VALUES ('s9', 9, 'walker-walk', 50, 3, 2, 0);",
        )
        .unwrap();
    std::thread::scope(|scope| {
        // The store's write waits for the lock (up to its BUSY_TIMEOUT, 10 s).
        let write = scope.spawn(|| store.skip(alice.id, "s2"));
        std::thread::sleep(Duration::from_millis(500));
        assert!(!write.is_finished(), "the write waits for the lock");
        let reads: Vec<_> = (0..8)
            .map(|_| {
                scope.spawn(|| {
                    assert_eq!(store.rater_by_token(&token).unwrap(), Some(alice.clone()));
                    assert_eq!(store.counts().unwrap(), counts);
                    assert_eq!(store.per_rater().unwrap(), vec![("alice".to_string(), 1)]);
                    assert_eq!(store.alpha().unwrap(), None);
                    assert_eq!(store.segment("s2").unwrap(), Some(seg("s2", 3)));
                    assert_eq!(store.segment("s9").unwrap(), None, "not committed yet");
                    assert_eq!(store.waiting_for(alice.id).unwrap(), 1);
                    assert_eq!(store.next_for(alice.id).unwrap(), Some(seg("s2", 3)));
                    assert_eq!(store.rating_of(alice.id, "s1").unwrap(), Some(2));
                    assert_eq!(store.undelivered(10).unwrap(), vec![]);
                })
            })
            .collect();
        for r in reads {
            r.join().expect("the reads answer");
        }
        assert!(
            !write.is_finished(),
            "every read answered while the write still waited for the lock"
        );
        other.execute_batch("COMMIT").unwrap();
        write
            .join()
            .unwrap()
            .expect("the write goes through once the lock is free");
    });
    // The skip landed, and the other connection's segment is there now.
    assert_eq!(store.next_for(alice.id).unwrap(), Some(seg("s9", 3)));
    assert_eq!(store.counts().unwrap().segments, 3);
}

#[cfg(unix)]
#[test]
fn the_database_is_private_to_its_owner() {
    use std::os::unix::fs::PermissionsExt;
    let dir = TempDir::new("private");
    let store = open(&dir.db());
    store.sign_in("alice").unwrap();
    for name in ["ratings.sqlite", "ratings.sqlite-wal", "ratings.sqlite-shm"] {
        let mode = std::fs::metadata(dir.0.join(name))
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o077, 0, "{name}: {mode:o}");
    }
    // A file made readable by others is made private again when opened.
    drop(store);
    std::fs::set_permissions(dir.db(), std::fs::Permissions::from_mode(0o644)).unwrap();
    let _store = open(&dir.db());
    let mode = std::fs::metadata(dir.db()).unwrap().permissions().mode();
    assert_eq!(mode & 0o777, 0o600);
}

/// Version 1 of the schema, as released (a step never changes).
const SCHEMA_V1: &str = "
    CREATE TABLE segments (id TEXT PRIMARY KEY NOT NULL, seq INTEGER NOT NULL UNIQUE,
        task TEXT NOT NULL, steps INTEGER NOT NULL CHECK (steps > 0),
        n_classes INTEGER NOT NULL CHECK (n_classes >= 2), wanted INTEGER NOT NULL CHECK (wanted >= 1),
        created_unix INTEGER NOT NULL, done INTEGER NOT NULL DEFAULT 0 CHECK (done IN (0, 1)));
    CREATE INDEX segments_open ON segments(seq) WHERE done = 0;
    CREATE TABLE raters (id INTEGER PRIMARY KEY, name TEXT NOT NULL UNIQUE,
        token_hash TEXT NOT NULL UNIQUE, created_unix INTEGER NOT NULL);
    CREATE TABLE ratings (id INTEGER PRIMARY KEY, segment_id TEXT NOT NULL REFERENCES segments(id),
        rater_id INTEGER NOT NULL REFERENCES raters(id), class INTEGER NOT NULL CHECK (class >= 0),
        created_unix INTEGER NOT NULL, UNIQUE (segment_id, rater_id));
    CREATE INDEX ratings_by_rater ON ratings(rater_id);
    CREATE TABLE skips (segment_id TEXT NOT NULL REFERENCES segments(id),
        rater_id INTEGER NOT NULL REFERENCES raters(id), created_unix INTEGER NOT NULL,
        UNIQUE (segment_id, rater_id));
    CREATE TABLE aggregated (seq INTEGER PRIMARY KEY AUTOINCREMENT,
        segment_id TEXT NOT NULL UNIQUE REFERENCES segments(id), class INTEGER NOT NULL,
        n_ratings INTEGER NOT NULL, created_unix INTEGER NOT NULL);
    CREATE TABLE delivery (id INTEGER PRIMARY KEY CHECK (id = 1), acked_seq INTEGER NOT NULL);
    INSERT INTO delivery (id, acked_seq) VALUES (1, 0);
    CREATE TABLE schema_version (version INTEGER NOT NULL);
    INSERT INTO schema_version (version) VALUES (1);
";

#[test]
fn a_version_1_file_keeps_its_raters_ratings_and_sign_ins() {
    let dir = TempDir::new("v1");
    let token = "ab".repeat(32);
    let hash =
        mlrl_raters::store::sha256::hex(&mlrl_raters::store::sha256::sha256(token.as_bytes()));
    {
        let conn = rusqlite::Connection::open(dir.db()).unwrap();
        conn.execute_batch(SCHEMA_V1).unwrap();
        conn.execute_batch(&format!(
            "INSERT INTO segments VALUES ('s1', 1, 'walker-walk', 50, 3, 2, 0, 0);
             INSERT INTO raters VALUES (7, 'alice', '{hash}', 0);
             INSERT INTO ratings VALUES (1, 's1', 7, 2, 0);"
        ))
        .unwrap();
    }
    let store = open(&dir.db());
    let alice = store
        .rater_by_token(&token)
        .unwrap()
        .expect("the v1 sign-in still works");
    assert_eq!((alice.id, alice.name.as_str()), (7, "alice"));
    assert_eq!(store.rating_of(7, "s1").unwrap(), Some(2));
    assert_eq!(store.per_rater().unwrap(), vec![("alice".to_string(), 1)]);
    // No personal code came with v1: the name cannot be typed into.
    assert_eq!(store.sign_in_with_code("alice", None).unwrap(), None);
    let (bob, _) = store.sign_in("bob").unwrap();
    store.rate(bob.id, "s1", 1).unwrap().expect("s1 completes");
}
