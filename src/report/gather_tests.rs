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
            protocol: Some(Protocol::Paper),
            seed: 10
        }
    );
    let with = |k: &str, v: &str| {
        let mut p = point.clone();
        p.push((k.to_string(), v.to_string()));
        key_from_point(&p).unwrap().protocol
    };
    assert_eq!(
        with("simulated_rater.random_classes", "true"),
        Some(Protocol::Floor)
    );
    assert_eq!(
        with("simulated_rater.random_classes", "false"),
        Some(Protocol::Paper)
    );
    assert_eq!(
        with("simulated_rater.calibration.history", "500"),
        Some(Protocol::Calibrated)
    );
    assert_eq!(
        with("rating.protocol", "\"calibrated\""),
        Some(Protocol::Calibrated)
    );
    assert_eq!(
        with("rating.rater", "\"external\""),
        Some(Protocol::External)
    );
    assert_eq!(key_from_point(&point[1..]), None, "no task: unplaced");
    let ppo = [
        ("run.task".to_string(), "\"walker-walk\"".to_string()),
        ("run.algorithm".to_string(), "\"ppo\"".to_string()),
        ("run.seed".to_string(), "2".to_string()),
    ];
    assert_eq!(key_from_point(&ppo).unwrap().n, None);
    assert_eq!(key_from_point(&ppo).unwrap().protocol, None);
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
        "duplicate of a/s0 (same task, algorithm, n, rater protocol and seed; not counted)"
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
        protocol: Some(Protocol::Paper),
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

const ROUNDS: &str = "round,env_steps,ratings_total,ratings_round,class_0,class_1,class_2,\
                      fit_epochs,fit_loss,fit_accuracy,fit_balanced_accuracy,learned,fit_s,wait_s,\
                      pearson,spearman,selection_score";

#[test]
fn a_floor_run_is_a_cell_of_its_own_with_its_ratings() {
    let root = scratch("floor");
    let c = |seed| config("walker-walk", "rbrl", 3, seed);
    let floor = |seed| format!("{}[simulated_rater]\nrandom_classes = true\n", c(seed));
    let rounds = |dir: &str, last: &str| {
        let text = format!("{ROUNDS}\n1,10,3,3,1,1,1,1,1,1,1,0,1,1,,,\n{last}\n");
        fs::write(root.join(dir).join(ratings::RATING_METRICS), text).unwrap();
    };
    // Paper: seeds 0 and 1; floor: seeds 0 and 1 (the same seeds: no
    // duplicates), and a floor run still running, whose ratings are not read.
    for (dir, text, ret) in [
        ("p0", c(0), "100"),
        ("p1", c(1), "300"),
        ("f0", floor(0), "10"),
        ("f1", floor(1), "30"),
    ] {
        let rows = format!("0,10,5,1\n100,10,{ret},1\n");
        write_run(&root.join(dir), &text, Some(State::Done), Some(&rows));
    }
    write_run(&root.join("f2"), &floor(2), Some(State::Running), None);
    rounds("p0", "2,20,100,97,90,8,2,1,1,1,1,1,1,1,,,");
    rounds("p1", "2,20,100,97,60,30,10,1,1,1,1,1,1,1,,,");
    rounds("f0", "2,20,90,87,30,30,30,1,1,1,1,0,1,1,,,");
    rounds("f2", "garbage");
    // f1 has no rating_metrics.csv: it counts, without ratings.
    let g = gather(&root, &root.join("report")).unwrap();
    let states: Vec<&str> = g.runs.iter().map(|r| r.outcome.state()).collect();
    assert_eq!(
        states,
        ["finished", "finished", "running", "finished", "finished"]
    );
    assert_eq!(
        g.protocol_counts(),
        [(Protocol::Paper, 2), (Protocol::Floor, 3)]
    );
    let cells = g.cells();
    type Summary = (Option<Protocol>, Vec<f64>, usize, Vec<u64>, usize);
    let summary: Vec<Summary> = cells
        .iter()
        .map(|c| {
            (
                c.protocol,
                c.final_returns.clone(),
                c.ratings.runs,
                c.ratings.classes.clone(),
                c.ratings.never_fitted,
            )
        })
        .collect();
    assert_eq!(
        summary,
        [
            (
                Some(Protocol::Paper),
                vec![100.0, 300.0],
                2,
                vec![150, 38, 12],
                0
            ),
            (
                Some(Protocol::Floor),
                vec![10.0, 30.0],
                1,
                vec![30, 30, 30],
                1
            ),
        ]
    );
    assert_eq!(cells[0].ratings.shares_text().as_deref(), Some("75/19/6"));
    // A finished run whose rating_metrics.csv does not parse is broken.
    rounds("p1", "2,20,100,97,60,x,10,1,1,1,1,1,1,1,,,");
    let g = gather(&root, &root.join("report")).unwrap();
    let Outcome::Broken { error } = &g.runs[4].outcome else {
        panic!("{:?}", g.runs[4])
    };
    assert!(
        error.ends_with("p1/rating_metrics.csv: line 3: class_1 is \"x\", not a count"),
        "{error}"
    );
}
