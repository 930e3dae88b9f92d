use super::*;
use mlrl_shared::config::Algorithm;

/// A sweep file as if it lived in configs/quick/ (so `../{run.task}.toml` is a task file).
fn spec(text: &str) -> Spec {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/quick/test-sweep.toml");
    Spec::parse(text, &path).unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("mlrl-sweep-plan-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    dir
}

const GRID: &str = r#"
name = "t"
base = "../{run.task}.toml"
[set]
"run.total_steps" = 64_000
[axes]
"run.task" = ["walker-walk", "quadruped-walk"]
"rating.classes" = [3, 6]
"run.algorithm" = ["rbrl", "rbrl-kl"]
"run.seed" = [7]
"#;

#[test]
fn each_point_loads_its_task_file_with_set_and_point_values() {
    let runs = plan(&spec(GRID)).unwrap();
    assert_eq!(runs.len(), 8);
    let r = &runs[5];
    assert_eq!(r.run.index, 5);
    assert_eq!(r.run.name, "quadruped-walk_n3_rbrl-kl_s7");
    assert_eq!(r.run.dir, "runs/quadruped-walk_n3_rbrl-kl_s7");
    assert_eq!(
        r.run.point,
        [
            ("run.task".to_string(), "\"quadruped-walk\"".to_string()),
            ("rating.classes".into(), "3".into()),
            ("run.algorithm".into(), "\"rbrl-kl\"".into()),
            ("run.seed".into(), "7".into()),
        ]
    );
    let c = &r.config;
    assert_eq!(c.run.task, "quadruped-walk");
    assert_eq!(c.run.algorithm, Algorithm::RbrlKl);
    assert_eq!(
        (c.rating.classes, c.run.seed, c.run.total_steps),
        (3, 7, 64_000)
    );
    assert_eq!(c.run.name.as_deref(), Some("quadruped-walk_n3_rbrl-kl_s7"));
    // From the quadruped file, not base.toml: the base template took the task.
    assert_eq!((c.actors.envs_per_process, c.ppo.gae_lambda), (8, 0.9));
    assert_eq!(runs[0].config.ppo.gae_lambda, 0.92);
}

#[test]
fn bad_points_name_the_run_and_the_key() {
    let text = GRID.replace("[3, 6]", "[3, 11]");
    let err = plan(&spec(&text)).unwrap_err().0;
    for needle in [
        "test-sweep.toml",
        "run 2 `walker-walk_n11_rbrl_s7`",
        "rating.classes = 11",
        "from 2 to 10",
    ] {
        assert!(err.contains(needle), "{err:?} should mention {needle:?}");
    }
    let text = GRID.replace("../{run.task}.toml", "../{run.task}-v2.toml");
    let err = plan(&spec(&text)).unwrap_err().0;
    assert!(
        err.contains("cannot read config") && err.contains("walker-walk-v2.toml"),
        "{err}"
    );
    let text = GRID.replace("../{run.task}.toml", "../{run.tsk}.toml");
    let err = plan(&spec(&text)).unwrap_err().0;
    assert!(err.contains("base") && err.contains("{run.tsk}"), "{err}");
}

#[test]
fn names_that_collide_are_refused() {
    let text = r#"
name = "t"
base = "../cartpole-balance.toml"
[set]
"rating.classes" = 2
[axes]
"rating.labels" = [["a b", "c"], ["a-b", "c"]]
"#;
    let err = plan(&spec(text)).unwrap_err().0;
    assert!(err.contains("both get the name `labels-a-bxc`"), "{err}");
}

#[test]
fn an_identical_expansion_resumes_and_a_different_one_is_refused() {
    let dir = scratch("verify");
    let s = spec(GRID);
    let runs = plan(&s).unwrap();
    // The sweep file itself must exist to be copied: point the spec at a real one.
    let file = dir.with_extension("toml");
    fs::write(&file, GRID).unwrap();
    let s = Spec {
        path: file.clone(),
        ..s
    };
    let manifest = prepare(&dir, &s, &runs).unwrap();
    assert_eq!(manifest, Manifest::read(&dir).unwrap());
    assert_eq!(manifest.runs.len(), 8);
    assert!(dir
        .join("runs/walker-walk_n6_rbrl-kl_s7/config.toml")
        .exists());
    assert_eq!(fs::read_to_string(dir.join(SWEEP_COPY)).unwrap(), GRID);
    // Again, the same: fine.
    prepare(&dir, &s, &runs).unwrap();

    // A changed value: refused, naming the run and the key.
    let changed = plan(&spec(&GRID.replace("64_000", "96_000"))).unwrap();
    let err = verify(&dir, &file, &changed).unwrap_err().to_string();
    assert!(
        err.contains("8 runs whose config.toml differs")
            && err.contains("run.total_steps: 64000 → 96000"),
        "{err}"
    );
    // More seeds: refused (runs added, and indices would move).
    let more = plan(&spec(&GRID.replace("[7]", "[7, 8]"))).unwrap();
    let err = verify(&dir, &file, &more).unwrap_err().to_string();
    assert!(err.contains("8 runs added"), "{err}");
    // Fewer tasks: refused, and nothing is deleted.
    let fewer = plan(&spec(&GRID.replace(", \"quadruped-walk\"", ""))).unwrap();
    let err = verify(&dir, &file, &fewer).unwrap_err().to_string();
    assert!(
        err.contains("4 runs dropped") && err.contains("4 run directories"),
        "{err}"
    );
    assert!(dir
        .join("runs/quadruped-walk_n6_rbrl-kl_s7/config.toml")
        .exists());
    let _ = fs::remove_dir_all(&dir);
    let _ = fs::remove_file(&file);
}
