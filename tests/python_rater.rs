//! The Python rater (`examples/python_rater/rate.py`, the `iceoryx2` Python
//! package of the venv) against a live RbRL training with
//! `rating.rater = "external"`:
//!
//! - its ctypes structures have the Rust wire types' sizes and offsets, and
//!   it derives the run's service names as `ServiceNames` does;
//! - three Python raters in turn rate the whole budget: one stops itself
//!   after `--max 15`, one is stopped by SIGINT mid-run, the last runs until
//!   the run is done. Every rating is applied once, each attach numbers its
//!   own source's seqs from 1, the classes follow the script's rule from the
//!   true returns it decoded, and nothing of the run is left in shared memory.

mod common;

use common::{python, repo, scratch};
use mlrl_shared::rating_wire::{AckMsg, QueryHeader, RatingMsg};
use mlrl_shared::run_dir::{RunDir, State};
use mlrl_transport::ServiceNames;
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::mem::{align_of, offset_of, size_of};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BUDGET: usize = 40;

fn script() -> PathBuf {
    repo().join("examples/python_rater/rate.py")
}

/// The venv's python, which must import iceoryx2 (scripts/setup.sh installs
/// scripts/requirements.txt).
fn python_with_iceoryx2() -> PathBuf {
    let py = python();
    let out = Command::new(&py)
        .args(["-c", "import iceoryx2"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{} does not import iceoryx2: run scripts/setup.sh (scripts/requirements.txt pins \
         iceoryx2==0.10.0): {}",
        py.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    py
}

#[test]
fn the_python_wire_types_and_names_are_the_rust_ones() {
    let dir = scratch("python-rater-layout");
    let out = Command::new(python_with_iceoryx2())
        .arg(script())
        .args(["--layout", "--run-dir", dir.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: Value = serde_json::from_slice(&out.stdout).unwrap();
    let layout = |size: usize, align: usize, offsets: &[(&str, usize)]| {
        let offsets: serde_json::Map<String, Value> = offsets
            .iter()
            .map(|(k, v)| (k.to_string(), Value::from(*v)))
            .collect();
        serde_json::json!({"size": size, "align": align, "offsets": offsets})
    };
    let want = serde_json::json!({
        "QueryHeader": layout(size_of::<QueryHeader>(), align_of::<QueryHeader>(), &[
            ("version", offset_of!(QueryHeader, version)),
            ("classes", offset_of!(QueryHeader, classes)),
            ("steps", offset_of!(QueryHeader, steps)),
            ("state_dim", offset_of!(QueryHeader, state_dim)),
            ("action_dim", offset_of!(QueryHeader, action_dim)),
            ("has_rewards", offset_of!(QueryHeader, has_rewards)),
            ("round", offset_of!(QueryHeader, round)),
            ("id", offset_of!(QueryHeader, id)),
            ("task", offset_of!(QueryHeader, task)),
        ]),
        "RatingMsg": layout(size_of::<RatingMsg>(), align_of::<RatingMsg>(), &[
            ("version", offset_of!(RatingMsg, version)),
            ("class", offset_of!(RatingMsg, class)),
            ("source", offset_of!(RatingMsg, source)),
            ("seq", offset_of!(RatingMsg, seq)),
            ("id", offset_of!(RatingMsg, id)),
        ]),
        "AckMsg": layout(size_of::<AckMsg>(), align_of::<AckMsg>(), &[
            ("version", offset_of!(AckMsg, version)),
            ("_pad", offset_of!(AckMsg, _pad)),
            ("source", offset_of!(AckMsg, source)),
            ("upto", offset_of!(AckMsg, upto)),
            ("refused_seq", offset_of!(AckMsg, refused_seq)),
            ("reason", offset_of!(AckMsg, reason)),
        ]),
    });
    for t in ["QueryHeader", "RatingMsg", "AckMsg"] {
        assert_eq!(got[t], want[t], "{t}");
    }
    // Reached through a symlink: the canonical path is what is hashed.
    let link = dir.with_extension("link");
    let _ = std::fs::remove_file(&link);
    std::os::unix::fs::symlink(&dir, &link).unwrap();
    let names = ServiceNames::for_run(&link).unwrap();
    assert_eq!(
        got["names"],
        serde_json::json!({
            "prefix": names.shm_prefix(),
            "queries_sim": names.queries_sim(),
            "ratings": names.ratings(),
            "acks": names.acks(),
        })
    );
}

fn start_rater(run: &Path, log: &Path, extra: &[&str]) -> Child {
    Command::new(python_with_iceoryx2())
        .arg(script())
        .args(["--run-dir", run.to_str().unwrap()])
        .args(["--log", log.to_str().unwrap()])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Waits for `child` to exit (within `secs`), successfully; its stderr.
fn finish(mut child: Child, secs: u64, what: &str) -> String {
    let deadline = Instant::now() + Duration::from_secs(secs);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("{what}: no exit within {secs} s");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(child.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "{what}: {status}: {err}");
    err
}

fn jsonl(path: &Path) -> Vec<Value> {
    std::fs::read_to_string(path)
        .unwrap_or_default()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn wait_for(what: &str, secs: u64, mut ok: impl FnMut() -> bool) {
    let started = Instant::now();
    while !ok() {
        assert!(started.elapsed() < Duration::from_secs(secs), "{what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn python_raters_rate_a_live_training_exactly_once() {
    let dir = scratch("python-rater-live");
    let mut args = vec![
        "train",
        "--config",
        "configs/cartpole-balance.toml",
        "--runs",
        dir.to_str().unwrap(),
    ];
    for s in common::TINY_RBRL.iter().chain(&["rating.rater=external"]) {
        args.extend(["--set", s]);
    }
    let train = Command::new(env!("CARGO_BIN_EXE_mlrl"))
        .args(&args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let run = RunDir::new(dir.join("cartpole-balance-rbrl-seed0"));
    wait_for("no run directory in 60 s", 60, || {
        run.file("status.json").exists()
    });
    let logs: Vec<PathBuf> = (1..=3)
        .map(|i| dir.join(format!("rater{i}.jsonl")))
        .collect();
    let applied = || jsonl(&run.file("ratings.jsonl")).len();

    // 1: stops by itself after 15 ratings.
    let err = finish(
        start_rater(&run.path, &logs[0], &["--max", "15"]),
        120,
        "rater 1",
    );
    assert!(err.contains("15 ratings applied; done"), "{err}");
    assert_eq!(applied(), 15);
    // 2: stopped by SIGINT once 25 are in.
    let second = start_rater(&run.path, &logs[1], &[]);
    wait_for("not 25 ratings in 120 s", 120, || applied() >= 25);
    unsafe { libc::kill(second.id() as libc::pid_t, libc::SIGINT) };
    let err = finish(second, 30, "rater 2");
    assert!(err.contains("stopped by a signal"), "{err}");
    assert!(applied() < BUDGET, "rater 2 was stopped mid-run");
    // 3: until the run is done.
    let third = start_rater(&run.path, &logs[2], &[]);
    finish(train, 180, "mlrl train");
    let err = finish(third, 30, "rater 3");
    assert!(err.contains("the run is done"), "{err}");
    assert_eq!(run.status().unwrap().unwrap().state, State::Done);

    // The learner's record: the budget, each segment's rating applied once.
    // (A rating the stopped rater sent may reach the learner after it left,
    // and the next rater rate the same segment meanwhile: the learner
    // refuses the second, which is no loss.)
    let all = jsonl(&run.file("ratings.jsonl"));
    let (stored, refused): (Vec<Value>, Vec<Value>) =
        all.iter().cloned().partition(|r| r["applied"] == true);
    assert_eq!(stored.len(), BUDGET);
    for r in &refused {
        assert!(
            r["reason"]
                .as_str()
                .unwrap()
                .contains("not a pending query"),
            "{r}"
        );
    }
    let ids: BTreeSet<&str> = stored.iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids.len(), BUDGET, "every query rated once");
    // Per source (one per attach), seqs 1, 2, … in order.
    let mut seqs: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
    for r in &all {
        seqs.entry(r["source"].as_u64().unwrap())
            .or_default()
            .push(r["seq"].as_u64().unwrap());
    }
    assert_eq!(seqs.len(), 3, "three attaches, three sources");
    for s in seqs.values() {
        assert_eq!(*s, (1..=s.len() as u64).collect::<Vec<_>>());
    }

    // The raters' records (each rating as first sent): what the learner
    // stored, but for what the stopped rater sent last; classes by the rule.
    let logged: Vec<Value> = logs.iter().flat_map(|l| jsonl(l)).collect();
    assert_eq!(jsonl(&logs[0]).len(), 15, "--max 15 sends 15");
    let key = |r: &Value| {
        (
            r["source"].as_u64().unwrap(),
            r["seq"].as_u64().unwrap(),
            r["id"].as_str().unwrap().to_string(),
            r["class"].as_u64().unwrap(),
        )
    };
    let from_learner: BTreeSet<_> = all.iter().map(key).collect();
    let from_raters: BTreeSet<_> = logged.iter().map(key).collect();
    assert!(from_learner.is_subset(&from_raters));
    let second_source = jsonl(&logs[1])[0]["source"].as_u64().unwrap();
    for k in from_raters.difference(&from_learner) {
        assert_eq!(k.0, second_source, "only the stopped rater's last: {k:?}");
    }
    for r in &logged {
        let ret = r["return"].as_f64().unwrap();
        assert!((0.0..=50.0).contains(&ret), "{r}");
        let want = ((4.0 * ret / 50.0).floor() as u64).min(3);
        assert_eq!(r["class"].as_u64().unwrap(), want, "{r}");
        assert_eq!(
            (&r["steps"], &r["action_dim"], &r["classes"], &r["task"]),
            (
                &Value::from(50),
                &Value::from(1),
                &Value::from(4),
                &Value::from("cartpole-balance")
            )
        );
        // The state's first value is MuJoCo's time (0.01 s a step): a
        // segment `a?-e?-sN` starts at episode step N mod 1000, and its
        // last state is 49 steps later, so the states were read in place.
        let id = r["id"].as_str().unwrap();
        let start: u64 = id.rsplit("-s").next().unwrap().parse().unwrap();
        let (t0, t1) = (
            r["time_first"].as_f64().unwrap(),
            r["time_last"].as_f64().unwrap(),
        );
        assert!((t0 - 0.01 * (start % 1000) as f64).abs() < 1e-9, "{r}");
        assert!((t1 - t0 - 0.49).abs() < 1e-9, "{r}");
    }

    // The learner's rounds: the budget's class counts.
    let metrics = std::fs::read_to_string(run.file("rating_metrics.csv")).unwrap();
    let rows: Vec<Vec<&str>> = metrics.lines().map(|l| l.split(',').collect()).collect();
    let col = |n: &str| rows[0].iter().position(|c| *c == n).unwrap();
    let last = &rows[rows.len() - 1];
    assert_eq!(rows.len(), 1 + 4, "four rounds");
    assert_eq!(last[col("ratings_total")], BUDGET.to_string());
    for c in 0..4u64 {
        let n = stored.iter().filter(|r| r["class"] == c).count();
        assert_eq!(last[col(&format!("class_{c}"))], n.to_string(), "class {c}");
    }
    let names = ServiceNames::for_run(&run.path).unwrap();
    assert!(
        names.leftover_files().is_empty(),
        "{:?}",
        names.leftover_files()
    );
}
