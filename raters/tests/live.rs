//! Raters attached to a live training: a fake learner in the test process
//! (`QueryEnd` on a scratch run directory) publishes rating queries and
//! acks; the library's live ends and the real `mlrl-rater simulated`
//! process rate them. Every query is rated exactly once per seq across a
//! SIGKILL and restart, refusals are told once and not resent, the rater
//! stops with the run or a signal, and no iceoryx2 file of the run is left.

use mlrl_raters::ends::{QuerySource, RatingSink};
use mlrl_raters::live::{self, LiveQueries, LiveSink};
use mlrl_raters::store::{Aggregated, Store};
use mlrl_shared::config::{Aggregate, Config};
use mlrl_shared::rating_wire::{to_fixed, AckMsg, QueryHeader, RatingMsg};
use mlrl_shared::run_dir::{RunDir, State, Status};
use mlrl_transport::rating::QueryEnd;
use mlrl_transport::ServiceNames;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const STEPS: usize = 50;
const STATE: usize = 5;
const ACTION: usize = 1;
const CLASSES: u32 = 4;

fn run_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mlrl-live-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let base = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../configs/cartpole-balance.toml"
    );
    let config = Config::load(base, &[format!("rating.classes={CLASSES}")]).unwrap();
    std::fs::write(d.join("config.toml"), config.to_toml_string()).unwrap();
    set_state(&d, State::Running);
    d
}

fn set_state(run: &Path, state: State) {
    RunDir::new(run)
        .write_status(&Status {
            state,
            started_unix: 1,
            finished_unix: None,
            error: None,
            attempt: 1,
        })
        .unwrap();
}

/// The learner's side: queries by id with their segment return, republished
/// until rated; ratings by seq.
struct Learner {
    end: QueryEnd,
    queries: BTreeMap<String, f64>,
    rated: BTreeMap<String, u64>,
    /// seq → (id, class), and every arrival in order.
    by_seq: BTreeMap<u64, (String, u32)>,
    arrivals: Vec<RatingMsg>,
}

impl Learner {
    fn create(run: &Path) -> Learner {
        let names = ServiceNames::for_run(run).unwrap();
        let end = QueryEnd::create(&names, STEPS * (STATE + ACTION + 1)).unwrap();
        Learner {
            end,
            queries: BTreeMap::new(),
            rated: BTreeMap::new(),
            by_seq: BTreeMap::new(),
            arrivals: Vec::new(),
        }
    }

    fn query(&mut self, id: &str, ret: f64) {
        self.queries.insert(id.into(), ret);
        self.publish(id, ret, CLASSES);
    }

    fn publish(&mut self, id: &str, ret: f64, classes: u32) {
        let header = QueryHeader {
            classes,
            steps: STEPS as u32,
            state_dim: STATE as u32,
            action_dim: ACTION as u32,
            round: 1,
            id: to_fixed(id).unwrap(),
            task: to_fixed("cartpole-balance").unwrap(),
            ..Default::default()
        };
        let sa = vec![0.0; STEPS * (STATE + ACTION)];
        let rewards = vec![ret / STEPS as f64; STEPS];
        self.end.publish_query(&header, &sa, &rewards).unwrap();
    }

    /// Republishes the unrated queries, takes the ratings that came; checks
    /// that a seq always names the same rating.
    fn step(&mut self) {
        let unrated: Vec<(String, f64)> = self
            .queries
            .iter()
            .filter(|(id, _)| !self.rated.contains_key(*id))
            .map(|(id, r)| (id.clone(), *r))
            .collect();
        for (id, ret) in unrated {
            self.publish(&id, ret, CLASSES);
        }
        for r in self.end.receive_ratings().unwrap() {
            let (id, class) = (r.id(), r.class);
            if let Some(before) = self.by_seq.get(&r.seq) {
                assert_eq!(before, &(id.clone(), class), "seq {} changed", r.seq);
            }
            self.by_seq.insert(r.seq, (id.clone(), class));
            self.rated.entry(id).or_insert(r.seq);
            self.arrivals.push(r);
        }
    }

    /// Steps every 50 ms until `done` holds; panics after 20 s.
    fn until(&mut self, what: &str, mut done: impl FnMut(&Learner) -> bool) {
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            self.step();
            if done(self) {
                return;
            }
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn ack(&mut self, source: u64, upto: u64, refused: Option<(u64, &str)>) {
        self.end
            .publish_ack(&AckMsg::new(source, upto, refused))
            .unwrap();
    }
}

struct Rater {
    child: Child,
    stderr: PathBuf,
    stdout: PathBuf,
}

fn start_rater(run: &Path, tag: &str, extra: &[&str]) -> Rater {
    let stderr = run.join(format!("rater-{tag}.err"));
    let stdout = run.join(format!("rater-{tag}.out"));
    let child = Command::new(env!("CARGO_BIN_EXE_mlrl-rater"))
        .args(["simulated", "--run-dir", run.to_str().unwrap()])
        .args(extra)
        .stdout(Stdio::from(std::fs::File::create(&stdout).unwrap()))
        .stderr(Stdio::from(std::fs::File::create(&stderr).unwrap()))
        .spawn()
        .expect("start mlrl-rater");
    Rater {
        child,
        stderr,
        stdout,
    }
}

impl Rater {
    /// Waits up to 10 s for the exit; the status code and both outputs.
    fn wait(mut self) -> (Option<i32>, String, String) {
        let deadline = Instant::now() + Duration::from_secs(10);
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("the rater did not exit: {}", self.err());
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        (status.code(), self.out(), self.err())
    }

    fn err(&self) -> String {
        std::fs::read_to_string(&self.stderr).unwrap_or_default()
    }

    fn out(&self) -> String {
        std::fs::read_to_string(&self.stdout).unwrap_or_default()
    }

    fn signal(&self, sig: i32) {
        // SAFETY: a plain kill(2) of our own child.
        assert_eq!(unsafe { libc::kill(self.child.id() as i32, sig) }, 0);
    }
}

fn store(run: &Path) -> Store {
    Store::open(&run.join("ratings.sqlite"), Aggregate::Median).unwrap()
}

/// Noiseless rater, 4 equal-width bins over [0, 50]: edges 12.5, 25, 37.5.
fn expected_class(ret: f64) -> u32 {
    (ret / 12.5).floor().min(3.0) as u32
}

#[test]
fn simulated_rater_rates_every_query_exactly_once_across_a_kill() {
    let run = run_dir("main");
    let mut learner = Learner::create(&run);
    let source = live::source_id(&run.join("ratings.sqlite"));
    for (id, ret) in [("q0", 5.0), ("q1", 20.0), ("q2", 30.0), ("q3", 45.0)] {
        learner.query(id, ret);
    }
    let rater = start_rater(&run, "1", &[]);
    learner.until("the first four ratings", |l| l.rated.len() == 4);
    // First arrivals in seq order 1, 2, 3, 4; classes from the bins.
    let mut firsts: Vec<u64> = Vec::new();
    for r in &learner.arrivals {
        assert_eq!(r.source, source);
        if !firsts.contains(&r.seq) {
            firsts.push(r.seq);
        }
    }
    assert_eq!(firsts, vec![1, 2, 3, 4]);
    for (seq, (id, class)) in &learner.by_seq {
        assert_eq!(
            *class,
            expected_class(learner.queries[id]),
            "seq {seq} {id}"
        );
    }

    // Ack two, then kill the rater before it hears of the rest.
    learner.ack(source, 2, None);
    let st = store(&run);
    learner.until("the store to record the ack", |_| {
        st.acked_seq().unwrap() == 2
    });
    let mut rater = rater;
    rater.child.kill().unwrap();
    rater.child.wait().unwrap();
    learner.step(); // what it sent before the ack

    learner.query("q4", 12.0);
    learner.query("q5", 40.0);
    learner.arrivals.clear();
    let rater = start_rater(&run, "2", &[]);
    learner.until("q4 and q5 rated and 3, 4 resent", |l| {
        let resent: Vec<u64> = l.arrivals.iter().map(|r| r.seq).collect();
        l.rated.len() == 6 && resent.contains(&3) && resent.contains(&4)
    });
    let seqs: Vec<u64> = learner.by_seq.keys().copied().collect();
    assert_eq!(seqs, (1..=6).collect::<Vec<_>>());
    // One seq per query: no query rated twice.
    let mut ids: Vec<&String> = learner.by_seq.values().map(|(id, _)| id).collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 6);
    for (seq, (id, class)) in &learner.by_seq {
        assert_eq!(
            *class,
            expected_class(learner.queries[id]),
            "seq {seq} {id}"
        );
    }
    assert!(
        learner.arrivals.iter().all(|r| r.seq > 2),
        "acked seqs came again"
    );

    // Refuse 5 (acked with the reason): told once, never sent again; 6,
    // still unacked, is resent meanwhile.
    learner.ack(
        source,
        5,
        Some((5, "segment q4 is unknown to this learner")),
    );
    learner.until("the store to record the refusal", |_| {
        st.acked_seq().unwrap() == 5
    });
    learner.step(); // what it sent before the ack
    learner.arrivals.clear();
    let quiet = Instant::now();
    learner.until("1.5 s of resends", |_| {
        quiet.elapsed() > Duration::from_millis(1500)
    });
    let again: Vec<u64> = learner.arrivals.iter().map(|r| r.seq).collect();
    assert!(!again.contains(&5), "refused 5 was resent: {again:?}");
    assert!(again.contains(&6), "unacked 6 was not resent: {again:?}");
    learner.ack(source, 6, None);
    learner.until("the store to record 6", |_| st.acked_seq().unwrap() == 6);
    assert!(st.undelivered(10).unwrap().is_empty());
    let c = st.counts().unwrap();
    assert_eq!(
        (c.segments, c.ratings, c.aggregated, c.delivered),
        (6, 6, 6, 6)
    );

    // The run ends: the rater exits 0.
    set_state(&run, State::Done);
    let (code, out, err) = rater.wait();
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("rated 2 segments"), "{out}");
    let told = "the learner refused rating 5 (segment q4): segment q4 is unknown to this learner";
    assert_eq!(err.matches(told).count(), 1, "{err}");
    drop(learner);
    let names = ServiceNames::for_run(&run).unwrap();
    assert!(
        names.leftover_files().is_empty(),
        "{:?}",
        names.leftover_files()
    );
}

#[test]
fn simulated_rater_waits_for_the_training_and_stops_on_sigterm() {
    let run = run_dir("wait");
    let mut rater = start_rater(&run, "w", &["--wait-secs", "20"]);
    std::thread::sleep(Duration::from_millis(800));
    assert!(rater_alive(&mut rater), "{}", rater.err());
    let mut learner = Learner::create(&run);
    learner.query("late", 26.0);
    learner.until("the late query rated", |l| l.rated.len() == 1);
    assert_eq!(learner.by_seq[&1], ("late".to_string(), 2));
    rater.signal(libc::SIGTERM);
    let (code, out, err) = rater.wait();
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("stopped by a signal"), "{out}");
    // Never acked: still waiting for the learner in the store.
    assert_eq!(store(&run).undelivered(10).unwrap().len(), 1);
    drop(learner);
    let names = ServiceNames::for_run(&run).unwrap();
    assert!(
        names.leftover_files().is_empty(),
        "{:?}",
        names.leftover_files()
    );
}

fn rater_alive(r: &mut Rater) -> bool {
    r.child.try_wait().unwrap().is_none()
}

#[test]
fn simulated_rater_without_a_training_gives_up_after_the_wait() {
    let run = run_dir("none");
    let (code, _, err) = start_rater(&run, "n", &["--wait-secs", "0.6"]).wait();
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("no live training of"), "{err}");
    assert!(ServiceNames::for_run(&run)
        .unwrap()
        .leftover_files()
        .is_empty());
}

fn agg(seq: u64, id: &str, class: u32) -> Aggregated {
    Aggregated {
        seq,
        segment_id: id.into(),
        class,
        n_ratings: 1,
    }
}

fn poll_until(q: &mut LiveQueries, learner: &mut Learner, n: usize) -> Vec<String> {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut got = Vec::new();
    while got.len() < n {
        assert!(Instant::now() < deadline, "only {got:?}");
        learner.step();
        got.extend(q.poll().unwrap().into_iter().map(|s| s.id));
        std::thread::sleep(Duration::from_millis(20));
    }
    got
}

#[test]
fn live_ends_yield_each_query_once_and_take_acks() {
    let run = run_dir("ends");
    assert!(live::attach(&run, false, "t").unwrap().is_none());
    let mut learner = Learner::create(&run);
    let (mut q, mut sink): (LiveQueries, LiveSink) =
        live::attach(&run, false, "web").unwrap().unwrap();
    let (mut qs, _sim_sink) = live::attach(&run, true, "sim").unwrap().unwrap();
    assert_eq!(sink.source(), live::source_id(&run.join("ratings.sqlite")));
    learner.query("a", 25.0);
    // Republished every step: yielded once.
    assert_eq!(poll_until(&mut q, &mut learner, 1), vec!["a"]);
    learner.query("b", 50.0);
    let mut sim = Vec::new();
    let deadline = Instant::now() + Duration::from_secs(10);
    while sim.len() < 2 {
        assert!(Instant::now() < deadline);
        learner.step();
        sim.extend(qs.poll().unwrap());
        std::thread::sleep(Duration::from_millis(20));
    }
    let b = sim.iter().find(|s| s.id == "b").unwrap();
    assert_eq!(
        (b.state_size, b.states.len(), b.true_return()),
        (STATE, STATE * STEPS, 50.0)
    );
    assert_eq!(poll_until(&mut q, &mut learner, 1), vec!["b"]);
    learner.step();
    std::thread::sleep(Duration::from_millis(50));
    assert!(q.poll().unwrap().is_empty());
    // The public service's rewards are zeros.
    learner.publish("c", 50.0, CLASSES);
    let deadline = Instant::now() + Duration::from_secs(10);
    let c = loop {
        assert!(Instant::now() < deadline);
        if let Some(c) = q.poll().unwrap().pop() {
            break c;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(
        (c.id.as_str(), c.true_return(), c.rewards.len()),
        ("c", 0.0, STEPS)
    );
    // A query of other classes is refused by a source that knows the run's.
    let mut q = q.with_classes(CLASSES);
    learner.publish("d", 1.0, 7);
    let deadline = Instant::now() + Duration::from_secs(10);
    let err = loop {
        assert!(Instant::now() < deadline);
        match q.poll() {
            Err(e) => break e.0,
            Ok(v) => assert!(v.is_empty()),
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(err.contains("query d asks for 7 classes"), "{err}");

    // The sink: nothing acked yet, then the learner's ack (never beyond
    // the batch: an ack of 9 for a batch up to 2 hands back 2).
    let batch = [agg(1, "a", 2), agg(2, "b", 3)];
    assert_eq!(sink.deliver(&batch).unwrap(), None);
    learner.until("two ratings", |l| l.by_seq.len() == 2);
    assert_eq!(learner.by_seq[&2], ("b".to_string(), 3));
    learner.ack(sink.source() + 1, 2, None);
    learner.ack(sink.source(), 1, None);
    let deadline = Instant::now() + Duration::from_secs(10);
    while sink.deliver(&batch).unwrap() != Some(1) {
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(20));
    }
    learner.ack(sink.source(), 9, None);
    let deadline = Instant::now() + Duration::from_secs(10);
    while sink.deliver(&batch).unwrap() != Some(2) {
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(20));
    }
    drop((q, sink, qs, _sim_sink));
    drop(learner);
    let names = ServiceNames::for_run(&run).unwrap();
    assert!(
        names.leftover_files().is_empty(),
        "{:?}",
        names.leftover_files()
    );
}
