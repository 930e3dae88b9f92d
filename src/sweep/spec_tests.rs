use super::*;

fn parse(text: &str) -> Result<Spec, String> {
    Spec::parse(text, Path::new("dir/sweep.toml")).map_err(|e| e.0)
}

fn names(spec: &Spec) -> Vec<String> {
    (0..spec.len())
        .map(|i| spec.run_name(&spec.point(i)))
        .collect()
}

const GRID: &str = r#"
name = "grid"
base = "../{run.task}.toml"
[set]
"run.total_steps" = 500_000
[axes]
"run.task" = ["cartpole-balance", "walker-walk"]
"rating.classes" = [3, 4, 5]
"run.algorithm" = ["rbrl", "rbrl-kl"]
"run.seed" = { from = 0, to = 1 }
"#;

#[test]
fn the_grid_is_the_product_in_axis_order_last_fastest() {
    let spec = parse(GRID).unwrap();
    let keys: Vec<&str> = spec.axes.iter().map(|a| a.key.as_str()).collect();
    assert_eq!(
        keys,
        ["run.task", "rating.classes", "run.algorithm", "run.seed"]
    );
    assert_eq!(spec.len(), 2 * 3 * 2 * 2);
    assert_eq!(
        spec.set,
        [("run.total_steps".into(), Value::Integer(500_000))]
    );
    let names = names(&spec);
    assert_eq!(names[0], "cartpole-balance_n3_rbrl_s0");
    assert_eq!(names[1], "cartpole-balance_n3_rbrl_s1");
    assert_eq!(names[2], "cartpole-balance_n3_rbrl-kl_s0");
    assert_eq!(names[4], "cartpole-balance_n4_rbrl_s0");
    assert_eq!(names[23], "walker-walk_n5_rbrl-kl_s1");
    let unique: std::collections::HashSet<&String> = names.iter().collect();
    assert_eq!(unique.len(), names.len(), "names are unique");
    // Every combination once.
    let mut points: Vec<Vec<&Value>> = (0..spec.len()).map(|i| spec.point(i)).collect();
    points.sort_by_key(|p| format!("{p:?}"));
    points.dedup();
    assert_eq!(points.len(), spec.len());
    // Stable: the same text gives the same names.
    assert_eq!(names, super::tests::names(&parse(GRID).unwrap()));
}

#[test]
fn nested_tables_flatten_in_file_order() {
    let spec = parse(
        "name = \"x\"\nbase = \"b.toml\"\n[axes.run]\nseed = [1, 0]\ntask = [\"finger-spin\"]\n\
         [axes.ppo]\nclip_range = [0.2, 0.3]\n",
    )
    .unwrap();
    let keys: Vec<&str> = spec.axes.iter().map(|a| a.key.as_str()).collect();
    assert_eq!(keys, ["run.seed", "run.task", "ppo.clip_range"]);
    assert_eq!(
        names(&spec),
        [
            "s1_finger-spin_clip_range-0.2",
            "s1_finger-spin_clip_range-0.3",
            "s0_finger-spin_clip_range-0.2",
            "s0_finger-spin_clip_range-0.3"
        ]
    );
}

#[test]
fn generic_parts_use_the_full_key_when_last_parts_clash_and_lists_join_with_x() {
    let spec = parse(
        "name = \"x\"\nbase = \"b.toml\"\n[axes]\n\"ppo.policy_hidden\" = [[64, 64], [32]]\n\
         \"ppo.epochs\" = [5]\n\"eval.episodes\" = [2]\n\"actors.episodes\" = [1]\n",
    );
    // actors.episodes is not a config key: refused with the key named.
    let err = spec.unwrap_err();
    assert!(
        err.contains("actors.episodes") && err.contains("[axes]"),
        "{err}"
    );
    let spec = parse(
        "name = \"x\"\nbase = \"b.toml\"\n[axes]\n\"ppo.policy_hidden\" = [[64, 64], [32]]\n\
         \"ppo.value_hidden\" = [[8]]\n\"ppo.normalize_obs\" = [false]\n",
    )
    .unwrap();
    assert_eq!(
        names(&spec),
        [
            "policy_hidden-64x64_value_hidden-8_normalize_obs-false",
            "policy_hidden-32_value_hidden-8_normalize_obs-false"
        ]
    );
    let clash = Spec {
        axes: vec![
            Axis {
                key: "a.k".into(),
                values: vec![Value::Integer(1)],
            },
            Axis {
                key: "b.k".into(),
                values: vec![Value::String("p q".into())],
            },
        ],
        ..spec
    };
    assert_eq!(names(&clash), ["a.k-1_b.k-p-q"]);
}

#[test]
fn no_axes_is_one_point_named_after_the_sweep() {
    let spec = parse("name = \"single\"\nbase = \"b.toml\"\n").unwrap();
    assert_eq!(spec.len(), 1);
    assert_eq!(names(&spec), ["single"]);
}

#[test]
fn bad_files_name_the_field() {
    let cases: &[(&str, &[&str])] = &[
        ("name = \"x\"\n", &["missing field `base`"]),
        (
            "name = \"x\"\nbase = \"b\"\nsett = 1\n",
            &["unknown field `sett`"],
        ),
        ("name = \"a b\"\nbase = \"b\"\n", &["name = \"a b\""]),
        (
            "name = \"x\"\nbase = \"b\"\n[axes]\n\"run.seed\" = []\n",
            &["[axes]", "run.seed", "empty axis"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[axes]\n\"run.seed\" = 3\n",
            &["[axes]", "run.seed", "expected a list"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[axes]\n\"run.seed\" = { from = 3, to = 1 }\n",
            &["run.seed", "from ≤ to"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[axes]\n\"run.seed\" = { from = 0, to = \"9\" }\n",
            &["run.seed", "to must be an integer"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[axes]\n\"run.seed\" = [1, 1]\n",
            &["run.seed", "listed twice"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[axes]\n\"rating.classes\" = [3, \"four\"]\n",
            &["[axes]", "rating.classes", "four"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[set]\n\"run.total_step\" = 5\n",
            &["[set]", "run.total_step", "unknown field"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[set]\n\"run.name\" = \"y\"\n",
            &["[set]", "run.name", "remove it"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[set]\n\"run.seed\" = 1\n[axes]\n\"run.seed\" = [1]\n",
            &["run.seed", "both in [set] and in [axes]"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[axes]\n\"run.seed\" = [1]\n[axes.run]\nseed = [2]\n",
            &["run.seed", "given twice"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[slurm]\nmem = \"8G\\n#SBATCH --x\"\n",
            &["slurm.mem", "one line"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[slurm]\nextra = [\"account=x\"]\n",
            &["slurm.extra[0]"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[slurm]\nmax_parallel = 0\n",
            &["slurm.max_parallel = 0"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[local]\njobs = 0\n",
            &["local.jobs = 0"],
        ),
        (
            "name = \"x\"\nbase = \"b\"\n[local]\ncores = 2\n",
            &["unknown field `cores`"],
        ),
    ];
    for (text, needles) in cases {
        let err = parse(text).expect_err(text);
        assert!(err.starts_with("dir/sweep.toml: "), "{text}: {err}");
        for n in *needles {
            assert!(err.contains(n), "{text}: {err:?} should mention {n:?}");
        }
    }
}

#[test]
fn templates_fill_placeholders_and_name_unknown_keys() {
    let lookup = |k: &str| (k == "run.task").then(|| "walker-walk".to_string());
    assert_eq!(
        fill_template("../{run.task}.toml", lookup).unwrap(),
        "../walker-walk.toml"
    );
    assert_eq!(fill_template("base.toml", lookup).unwrap(), "base.toml");
    let err = fill_template("{run.seed}.toml", lookup).unwrap_err();
    assert!(err.contains("{run.seed}"), "{err}");
    assert!(fill_template("{run.task", lookup)
        .unwrap_err()
        .contains("unclosed"));
    assert_eq!(template_text(&Value::String("a".into())), "a");
    assert_eq!(template_text(&Value::Integer(4)), "4");
    assert_eq!(toml_text(&Value::String("a".into())), "\"a\"");
    assert_eq!(
        toml_text(&Value::Array(vec![Value::Integer(64), Value::Integer(64)])),
        "[64, 64]"
    );
}

#[test]
fn collisions_are_found() {
    let names: Vec<String> = ["a", "b", "a"].iter().map(|s| s.to_string()).collect();
    assert_eq!(name_collision(&names), Some((0, 2, "a")));
    assert_eq!(name_collision(&names[..2]), None);
}
