//! Tests of [`super`] on run directories written to a temporary folder.

use super::*;
use mlrl_shared::run_dir::{Status, EVAL_HEADER};
use std::fs;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mlrl-gather-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    d
}

fn config(task: &str, algorithm: &str, n: u32, seed: u64) -> String {
    format!(
        "[run]\ntask = \"{task}\"\nalgorithm = \"{algorithm}\"\nseed = {seed}\n\
         [rating]\nclasses = {n}\n"
    )
}

fn write_run(dir: &Path, config_text: &str, state: Option<State>, eval: Option<&str>) {
    fs::create_dir_all(dir).unwrap();
    fs::write(dir.join(run_dir::CONFIG), config_text).unwrap();
    let run = RunDir::new(dir);
    if let Some(state) = state {
        let status = Status {
            state,
            started_unix: 1,
            finished_unix: None,
            error: (state == State::Failed).then(|| "out of memory".to_string()),
            attempt: 1,
        };
        run.write_status(&status).unwrap();
    }
    if let Some(rows) = eval {
        fs::write(run.file(run_dir::EVAL), format!("{EVAL_HEADER}\n{rows}")).unwrap();
    }
}

#[test]
fn point_values_are_toml_text() {
    let point: Vec<(String, String)> = [
        ("run.task", "\"walker-walk\""),
        ("run.algorithm", "'rbrl-kl'"),
        ("rating.classes", "5"),
        ("run.seed", "1_0"),
    ]
    .iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect();
    let key = key_from_point(&point).unwrap();
    assert_eq!(
        key,
        RunKey {
            task: "walker-walk".into(),
            algorithm: Algorithm::RbrlKl,
            n: Some(5),
            seed: 10
        }
    );
    assert_eq!(key_from_point(&point[1..]), None, "no task: unplaced");
    let ppo = [
        ("run.task".to_string(), "\"walker-walk\"".to_string()),
        ("run.algorithm".to_string(), "\"ppo\"".to_string()),
        ("run.seed".to_string(), "2".to_string()),
    ];
    assert_eq!(key_from_point(&ppo).unwrap().n, None);
}

#[test]
fn a_folder_of_runs_in_every_state() {
    let root = scratch("folder");
    let c = |seed| config("cartpole-balance", "rbrl", 3, seed);
    write_run(
        &root.join("a/s0"),
        &c(0),
        Some(State::Done),
        Some("0,10,5,1\n100,10,100,2\n"),
    );
    write_run(
        &root.join("a/s1"),
        &c(1),
        Some(State::Running),
        Some("0,10,5,1\n"),
    );
    write_run(&root.join("a/s2"), &c(2), Some(State::Failed), None);
    write_run(&root.join("b"), &c(3), Some(State::Done), Some(""));
    write_run(&root.join("c"), &c(4), None, None);
    write_run(
        &root.join("d"),
        &c(5),
        Some(State::Done),
        Some("0,ten,5,1\n"),
    );
    write_run(
        &root.join("e"),
        &c(0),
        Some(State::Done),
        Some("0,10,7,1\n"),
    );
    write_run(
        &root.join("f"),
        &config("cartpole-balance", "ppo", 9, 0),
        Some(State::Done),
        Some("0,10,900,1\n"),
    );
    write_run(&root.join("report/x"), &c(6), None, None); // the output: skipped
    write_run(&root.join(".hidden"), &c(7), None, None);
    let g = gather(&root, &root.join("report")).unwrap();
    assert_eq!(g.source, Source::Folder);
    let states: Vec<(&str, &str)> = g
        .runs
        .iter()
        .map(|r| (r.dir.as_str(), r.outcome.state()))
        .collect();
    assert_eq!(
        states,
        [
            ("a/s0", "finished"),
            ("a/s1", "running"),
            ("a/s2", "failed"),
            ("b", "no_evaluation"),
            ("c", "not_started"),
            ("d", "broken"),
            ("e", "duplicate"),
            ("f", "finished"),
        ]
    );
    let why: Vec<String> = g
        .missing()
        .iter()
        .filter_map(|r| r.outcome.why_missing())
        .collect();
    assert_eq!(why[0], "running (1 evaluation so far, the last at 0 steps)");
    assert_eq!(why[1], "failed: out of memory");
    assert!(
        why[4].starts_with("broken: ") && why[4].contains("d/eval.csv: line 2"),
        "{}",
        why[4]
    );
    assert_eq!(
        why[5],
        "duplicate of a/s0 (same task, algorithm, n and seed; not counted)"
    );
    assert_eq!((g.finished(), g.expected_seeds()), (2, 6));
    let cells = g.cells();
    assert_eq!(cells.len(), 2);
    assert_eq!((cells[0].algorithm, cells[0].n), (Algorithm::Rbrl, Some(3)));
    assert_eq!(cells[0].final_returns, [100.0]);
    assert_eq!((cells[1].algorithm, cells[1].n), (Algorithm::Ppo, None));
    let rbrl = CellKey {
        task: "cartpole-balance".into(),
        algorithm: Algorithm::Rbrl,
        n: Some(3),
    };
    assert_eq!(g.curves()[&rbrl].len(), 1);
}

#[test]
fn a_bad_config_is_a_broken_run_and_an_empty_folder_an_error() {
    let root = scratch("bad");
    write_run(
        &root.join("r"),
        "[run]\ntask = \"walker-run\"\n",
        None,
        None,
    );
    let g = gather(&root.join("r"), &root.join("r/report")).unwrap();
    assert_eq!(g.source, Source::Run);
    assert_eq!(g.runs[0].dir, ".");
    assert_eq!(g.runs[0].key, None);
    let Outcome::Broken { error } = &g.runs[0].outcome else {
        panic!("{:?}", g.runs[0])
    };
    assert!(
        error.contains("config.toml") && error.contains("walker-run"),
        "{error}"
    );
    fs::create_dir_all(root.join("empty/sub")).unwrap();
    let e = gather(&root.join("empty"), &root.join("x")).unwrap_err().0;
    assert!(
        e.ends_with(
            "no manifest.json (a sweep), no config.toml (a run) and no run directories below it"
        ),
        "{e}"
    );
    let e = gather(&root.join("nothing"), &root.join("x"))
        .unwrap_err()
        .0;
    assert!(e.contains("nothing: not a directory"), "{e}");
    fs::write(root.join("empty/manifest.json"), "{\"sweep\": 1}").unwrap();
    let e = gather(&root.join("empty"), &root.join("x")).unwrap_err().0;
    assert!(e.contains("empty/manifest.json: "), "{e}");
}
