//! Unit tests of config.rs: defaults, validation messages, unknown fields,
//! overrides, inheritance, round trip.
//!
//! `TASKS` must match `mlrl_actors::TASK_NAMES`; shared cannot see the actors
//! crate, so that cross-check lives in the main crate's tests.

use super::*;
use std::fs;

/// A fresh folder for one test's files.
fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mlrl-config-{}-{name}", std::process::id()));
    let _ = fs::remove_dir_all(&d);
    fs::create_dir_all(&d).unwrap();
    d
}

fn write(dir: &Path, file: &str, text: &str) -> PathBuf {
    let p = dir.join(file);
    if let Some(parent) = p.parent() {
        fs::create_dir_all(parent).unwrap();
    }
    fs::write(&p, text).unwrap();
    p
}

fn sets(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| s.to_string()).collect()
}

/// A one-file config with the given text, loaded with overrides.
fn load_text(name: &str, text: &str, overrides: &[&str]) -> Result<Config, InputError> {
    let d = dir(name);
    Config::load(write(&d, "run.toml", text), &sets(overrides))
}

const WALKER: &str = "[run]\ntask = \"walker-walk\"\n";

fn walker() -> Config {
    let mut c = Config::default();
    c.run.task = "walker-walk".into();
    c
}

#[test]
fn base_toml_is_the_defaults() {
    // configs/base.toml writes every default out with its source; a value
    // changed in the file or in the code alone fails here.
    let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/base.toml");
    let c = Config::load(&base, &sets(&["run.task=walker-walk"])).unwrap();
    let mut expected = walker();
    expected.run.name = Some("walker-walk-rbrl-kl-seed0".into());
    assert_eq!(c, expected);
    walker().validate().unwrap();
    // Without a task it does not load: base.toml leaves run.task out on purpose.
    let e = Config::load(&base, &[]).unwrap_err().0;
    assert!(e.contains("run.task"), "{e}");
}

#[test]
fn the_simulated_raters_noise_models_come_from_the_run_config() {
    let text = format!(
        "{WALKER}[simulated_rater]\nmistake = 0.1\nrationality = 2.0\n[simulated_rater.calibration]\nhistory = 300\nmin_count = 30\n"
    );
    let c = load_text("noisy", &text, &["rating.classes=5"]).unwrap();
    let rater = c.simulated_rater.for_run(c.rating.classes);
    assert_eq!(
        rater,
        RaterConfig {
            classes: 5,
            rationality: Some(2.0),
            mistake: 0.1,
            calibration: Some(Calibration {
                history: 300,
                min_count: 30
            }),
            ..RaterConfig::new(5)
        }
    );
    // Written into the run directory and read back the same; a noiseless
    // rater writes no table.
    let back = load_text("back", &c.to_toml_string(), &[]).unwrap();
    assert_eq!(back, c);
    assert!(c.to_toml_string().contains("[simulated_rater]"));
    assert!(!walker().to_toml_string().contains("simulated_rater"));
}

#[test]
fn a_minimal_file_gets_the_defaults_and_a_derived_name() {
    let c = load_text("minimal", "[run]\ntask = \"finger-spin\"\nseed = 7\n", &[]).unwrap();
    let mut expected = Config::default();
    expected.run.task = "finger-spin".into();
    expected.run.seed = 7;
    expected.run.name = Some("finger-spin-rbrl-kl-seed7".into());
    assert_eq!(c, expected);
    let named = load_text("named", &format!("{WALKER}name = \"mine\"\n"), &[]).unwrap();
    assert_eq!(named.run.name.as_deref(), Some("mine"));
}

#[test]
fn every_validation_error_names_its_field_and_value() {
    // (override on a valid walker config, the start of the validation message)
    let cases = [
        (
            "run.task=\"\"",
            "run.task is not set: expected one of cartpole-balance",
        ),
        (
            "run.task=walker-run",
            "run.task = \"walker-run\": expected one of cartpole-balance",
        ),
        ("run.name=a/b", "run.name = \"a/b\": expected a name of"),
        ("run.name=\"\"", "run.name = \"\": expected"),
        ("run.name=.hidden", "run.name = \".hidden\": expected"),
        (
            "run.total_steps=1000",
            "run.total_steps = 1000: expected at least one rollout",
        ),
        (
            "actors.processes=0",
            "actors.processes = 0: expected an integer ≥ 1",
        ),
        (
            "actors.envs_per_process=0",
            "actors.envs_per_process = 0: expected",
        ),
        ("ppo.steps_per_env=0", "ppo.steps_per_env = 0: expected"),
        ("ppo.epochs=0", "ppo.epochs = 0: expected"),
        (
            "ppo.minibatch=0",
            "ppo.minibatch = 0: expected an integer from 1",
        ),
        ("ppo.minibatch=16001", "ppo.minibatch = 16001: expected"),
        ("ppo.gamma=0", "ppo.gamma = 0: expected a number in (0, 1]"),
        ("ppo.gamma=1.01", "ppo.gamma = 1.01: expected"),
        (
            "ppo.gae_lambda=nan",
            "ppo.gae_lambda = NaN: expected a number in (0, 1]",
        ),
        (
            "ppo.clip_range=1.5",
            "ppo.clip_range = 1.5: expected a number in (0, 1)",
        ),
        ("ppo.clip_range=0", "ppo.clip_range = 0: expected"),
        (
            "ppo.learning_rate=0",
            "ppo.learning_rate = 0: expected a finite number > 0",
        ),
        ("ppo.learning_rate=inf", "ppo.learning_rate = inf: expected"),
        (
            "ppo.entropy_coef=-0.1",
            "ppo.entropy_coef = -0.1: expected a finite number ≥ 0",
        ),
        ("ppo.value_coef=0", "ppo.value_coef = 0: expected"),
        ("ppo.max_grad_norm=-1", "ppo.max_grad_norm = -1: expected"),
        (
            "ppo.policy_hidden=[]",
            "ppo.policy_hidden = []: expected a non-empty list",
        ),
        (
            "ppo.value_hidden=[64, 0]",
            "ppo.value_hidden = [64, 0]: expected",
        ),
        (
            "ppo.log_std_init=-inf",
            "ppo.log_std_init = -inf: expected a finite number",
        ),
        (
            "ppo.gsde_sample_freq=0",
            "ppo.gsde_sample_freq = 0: expected",
        ),
        ("eval.every_steps=0", "eval.every_steps = 0: expected"),
        ("eval.episodes=0", "eval.episodes = 0: expected"),
        (
            "simulated_rater.classes=4",
            "simulated_rater.classes = 4: expected no value: the simulated rater rates in the run's rating.classes (= 4)",
        ),
        (
            "simulated_rater.mistake=1.5",
            "simulated_rater.mistake = 1.5: expected a number in [0, 1]",
        ),
        (
            "simulated_rater.rationality=0",
            "simulated_rater.rationality = 0: expected a finite number > 0",
        ),
        (
            "simulated_rater.myopic_gamma=0",
            "simulated_rater.myopic_gamma = 0: expected a number in (0, 1]",
        ),
        (
            "simulated_rater.range=[5.0, 1.0]",
            "simulated_rater.range = [5, 1]: expected [lo, hi] with finite lo < hi",
        ),
        (
            "simulated_rater.calibration.min_count=1",
            "simulated_rater.calibration.min_count = 1: expected an integer ≥ 2",
        ),
    ];
    for (set, message) in cases {
        let e = load_text("validate", WALKER, &[set]).expect_err(set).0;
        let (prefix, rest) = e.split_once(": ").unwrap();
        assert!(prefix.ends_with("run.toml with the --set overrides"), "{e}");
        assert!(
            rest.starts_with(message),
            "--set {set}: {e:?} should say {message:?}"
        );
    }
    // The minibatch bound is the rollout size, K × E × steps_per_env.
    load_text("validate", WALKER, &["ppo.minibatch=16000"]).unwrap();
    let mut c = walker();
    c.ppo.clip_range = 1.0;
    let e = c.validate().unwrap_err().0;
    assert!(e.starts_with("ppo.clip_range = 1: expected"), "{e}");
}

#[test]
fn unknown_fields_and_wrong_types_name_file_key_and_line() {
    let e = load_text("unknown", &format!("{WALKER}[ppo]\nclip_rang = 0.2\n"), &[])
        .unwrap_err()
        .0;
    for needle in [
        "run.toml",
        "unknown field `clip_rang`",
        "`clip_range`",
        "at line 4, column 1", // the key itself (toml 0.5 named its table's line)
    ] {
        assert!(e.contains(needle), "{e:?} lacks {needle:?}");
    }
    let e = load_text("section", &format!("{WALKER}[critic]\nx = 1\n"), &[])
        .unwrap_err()
        .0;
    assert!(e.contains("unknown field `critic`"), "{e}");
    let e = load_text("type", &format!("{WALKER}[ppo]\nepochs = \"ten\"\n"), &[])
        .unwrap_err()
        .0;
    for needle in ["run.toml", "ppo.epochs", "line 4"] {
        assert!(e.contains(needle), "{e:?} lacks {needle:?}");
    }
    let e = load_text(
        "enum",
        &format!("{WALKER}[ppo]\nactivation = \"gelu\"\n"),
        &[],
    )
    .unwrap_err()
    .0;
    assert!(
        e.contains("gelu") && e.contains("leaky_relu") && e.contains("ppo.activation"),
        "{e}"
    );
    let e = load_text("negative", "[run]\nseed = -1\n", &[])
        .unwrap_err()
        .0;
    assert!(e.contains("run.seed") && e.contains("-1"), "{e}");
    let e = load_text("syntax", "[run\ntask = 1\n", &[]).unwrap_err().0;
    assert!(e.contains("run.toml") && e.contains("line 1"), "{e}");
}

#[test]
fn a_missing_file_is_an_input_error_naming_it() {
    let e = Config::load("/nonexistent/run.toml", &[]).unwrap_err().0;
    assert!(
        e.contains("cannot read config /nonexistent/run.toml"),
        "{e}"
    );
}

#[test]
fn overrides_set_numbers_lists_bools_and_strings() {
    let c = load_text(
        "overrides",
        WALKER,
        &[
            "ppo.clip_range=0.2",
            "ppo.policy_hidden=[64, 64]",
            "ppo.gsde = true",
            "run.task=cheetah-run",
            "run.name=\"quoted\"",
            "ppo.lr_schedule=constant",
            "actors.processes=1",
            "actors.processes=4",
            "ppo.learning_rate=1",
        ],
    )
    .unwrap();
    assert_eq!(c.ppo.clip_range, 0.2);
    assert_eq!(c.ppo.policy_hidden, vec![64, 64]);
    assert!(c.ppo.gsde);
    assert_eq!(c.run.task, "cheetah-run");
    assert_eq!(c.run.name.as_deref(), Some("quoted"));
    assert_eq!(c.ppo.lr_schedule, Schedule::Constant);
    assert_eq!(c.actors.processes, 4, "the last override wins");
    assert_eq!(c.ppo.learning_rate, 1.0);
    // The rest of the section stays as it was.
    assert_eq!(c.ppo.value_hidden, vec![256, 256, 256]);
    // The derived name follows overridden task, algorithm and seed.
    let c = load_text("override-name", WALKER, &["run.seed=3"]).unwrap();
    assert_eq!(c.run.name.as_deref(), Some("walker-walk-rbrl-kl-seed3"));
    let c = load_text(
        "override-algo",
        WALKER,
        &["run.algorithm=ppo", "run.seed=3"],
    )
    .unwrap();
    assert_eq!(c.run.name.as_deref(), Some("walker-walk-ppo-seed3"));
}

#[test]
fn bad_overrides_name_the_argument() {
    let cases: &[(&str, &[&str])] = &[
        (
            "ppo.clip_range",
            &["\"ppo.clip_range\"", "expected KEY=VALUE"],
        ),
        ("=0.2", &["\"=0.2\"", "empty"]),
        ("ppo..clip_range=0.2", &["ppo..clip_range", "empty part"]),
        (
            "ppo.clip_rang=0.2",
            &["ppo.clip_rang=0.2", "unknown field `clip_rang`"],
        ),
        ("critic.lr=1", &["critic.lr=1", "unknown field `critic`"]),
        ("base=other.toml", &["unknown field `base`"]),
        (
            "ppo.epochs=ten",
            &["ppo.epochs=ten", "invalid type: string \"ten\""],
        ),
        (
            "ppo.clip_range.x=1",
            &["ppo.clip_range.x=1", "invalid type"],
        ),
        (
            "ppo.clip_range=1.5",
            &["ppo.clip_range = 1.5: expected a number in (0, 1)"],
        ),
    ];
    for (raw, needles) in cases {
        let e = load_text("bad-override", WALKER, &[raw]).expect_err(raw).0;
        for needle in *needles {
            assert!(e.contains(needle), "--set {raw}: {e:?} lacks {needle:?}");
        }
    }
}

#[test]
fn inheritance_merges_key_by_key_child_winning() {
    let d = dir("inherit");
    write(
        &d,
        "base.toml",
        "[ppo]\nclip_range = 0.3\nepochs = 5\npolicy_hidden = [8, 8, 8]\n[eval]\nepisodes = 3\n",
    );
    write(
        &d,
        "mid/mid.toml",
        "base = \"../base.toml\"\n[ppo]\nepochs = 7\npolicy_hidden = [4]\n",
    );
    let top = write(
        &d,
        "mid/top.toml",
        "base = \"mid.toml\"\n[run]\ntask = \"walker-walk\"\n[ppo]\nclip_range = 0.25\n",
    );
    let c = Config::load(&top, &[]).unwrap();
    assert_eq!(c.ppo.clip_range, 0.25, "child wins");
    assert_eq!(c.ppo.epochs, 7, "middle layer wins over base");
    assert_eq!(
        c.ppo.policy_hidden,
        vec![4],
        "lists are replaced, not merged"
    );
    assert_eq!(c.eval.episodes, 3, "untouched base values survive");
    assert_eq!(c.ppo.gamma, 0.99, "unset everywhere: the default");
    // An override beats every file.
    let c = Config::load(&top, &sets(&["ppo.epochs=9"])).unwrap();
    assert_eq!(c.ppo.epochs, 9);
}

#[test]
fn errors_in_a_base_name_the_base_file() {
    let d = dir("base-errors");
    write(&d, "base.toml", "[ppo]\nepoch = 5\n");
    let top = write(&d, "top.toml", &format!("base = \"base.toml\"\n{WALKER}"));
    let e = Config::load(&top, &[]).unwrap_err().0;
    assert!(
        e.contains("base.toml") && e.contains("`epoch`") && e.contains("line 2"),
        "{e}"
    );
    let missing = write(&d, "missing.toml", "base = \"nope.toml\"\n");
    let e = Config::load(&missing, &[]).unwrap_err().0;
    assert!(
        e.contains("nope.toml") && e.contains("the base of") && e.contains("missing.toml"),
        "{e}"
    );
    let not_string = write(&d, "number.toml", "base = 3\n");
    let e = Config::load(&not_string, &[]).unwrap_err().0;
    assert!(e.contains("number.toml") && e.contains("base"), "{e}");
}

#[test]
fn inheritance_cycles_are_detected() {
    let d = dir("cycle");
    let a = write(&d, "a.toml", "base = \"b.toml\"\n");
    write(&d, "b.toml", "base = \"sub/../a.toml\"\n");
    fs::create_dir_all(d.join("sub")).unwrap();
    let e = Config::load(&a, &[]).unwrap_err().0;
    assert!(
        e.contains("cycle") && e.contains("a.toml -> ") && e.contains("b.toml"),
        "{e}"
    );
    let own = write(&d, "self.toml", "base = \"self.toml\"\n");
    let e = Config::load(&own, &[]).unwrap_err().0;
    assert!(e.contains("cycle"), "{e}");
    // A chain that passes through files without returning is no cycle.
    write(&d, "root.toml", WALKER);
    write(&d, "left.toml", "base = \"root.toml\"\n");
    let right = write(
        &d,
        "right.toml",
        "base = \"left.toml\"\n[ppo]\nepochs = 2\n",
    );
    assert_eq!(Config::load(&right, &[]).unwrap().ppo.epochs, 2);
}

#[test]
fn to_toml_string_round_trips() {
    let d = dir("round-trip");
    let src = write(&d, "run.toml", WALKER);
    let overrides = sets(&[
        "ppo.learning_rate=3e-5",
        "ppo.clip_range=0.123456789012345",
        "ppo.activation=leaky_relu",
        "ppo.clip_schedule=constant",
        "ppo.value_hidden=[7]",
        "ppo.log_std_init=-0.5",
        "eval.deterministic=false",
        "run.seed=18446744073709551615",
    ]);
    let c = Config::load(&src, &overrides);
    // u64::MAX does not fit TOML's i64 integers: an input error, not a panic.
    let e = c.unwrap_err().0;
    assert!(e.contains("run.seed"), "{e}");
    let c = Config::load(&src, &overrides[..overrides.len() - 1]).unwrap();
    let text = c.to_toml_string();
    let again = Config::load(write(&d, "resolved.toml", &text), &[]).unwrap();
    assert_eq!(again, c, "{text}");
    assert_eq!(again.to_toml_string(), text);
    assert!(text.contains("activation = \"leaky_relu\""), "{text}");
}

#[test]
fn rating_section_defaults_labels_and_errors() {
    let c = walker();
    assert_eq!(c.run.algorithm, Algorithm::RbrlKl);
    assert_eq!((c.rating.classes, c.rating.segment_steps), (4, 50));
    assert_eq!(c.rating.labels(), ["very bad", "bad", "good", "very good"]);
    assert_eq!(default_labels(8)[0], "1 (worst)");
    assert_eq!(default_labels(8)[7], "8 (best)");
    for n in 2..=10 {
        assert_eq!(default_labels(n).len(), n as usize);
    }
    let c = load_text(
        "rating-ok",
        WALKER,
        &["run.algorithm=rbrl", "rating.classes=6"],
    )
    .unwrap();
    assert_eq!((c.run.algorithm, c.rating.classes), (Algorithm::Rbrl, 6));
    for (set, want) in [
        (
            "rating.classes=1",
            "rating.classes = 1: expected an integer from 2 to 10",
        ),
        (
            "rating.round_size=2000",
            "rating.round_size = 2000: expected an integer from 1 to rating.budget = 1000",
        ),
        (
            "rating.labels=[\"a\",\"b\"]",
            "rating.labels = [\"a\", \"b\"]: expected one label per class, rating.classes = 4",
        ),
        (
            "rating.labels=[\"a\",\"b\",\" \",\"d\"]",
            "rating.labels[2] = \" \": expected a non-empty label",
        ),
        ("rating.segment_steps=0", "rating.segment_steps = 0"),
        ("run.algorithm=ppo2", "run.algorithm"),
    ] {
        let err = load_text("rating-bad", WALKER, &[set]).unwrap_err().0;
        assert!(err.contains(want), "--set {set}: {err}");
    }
    assert_eq!("rbrl-kl".parse::<Algorithm>(), Ok(Algorithm::RbrlKl));
    assert!("RbRL"
        .parse::<Algorithm>()
        .unwrap_err()
        .contains("`random`"));
}

#[test]
fn the_rater_protocols_expand_as_documented() {
    // "paper": nothing changes (equal-width bins, the schedule as set).
    let paper = load_text("protocol-paper", WALKER, &["rating.protocol=paper"]).unwrap();
    assert_eq!(paper, load_text("protocol-none", WALKER, &[]).unwrap());
    assert_eq!(paper.simulated_rater.calibration, None);
    // "calibrated": quantile bins over every rating so far from the first
    // round on, and the budget's rounds spread to 3/4 of the run.
    let c = load_text(
        "protocol-calibrated",
        WALKER,
        &[
            "rating.protocol=calibrated",
            "run.total_steps=1000000",
            "rating.budget=1000",
            "rating.round_size=100",
            "rating.pretrain_steps=32000",
        ],
    )
    .unwrap();
    assert_eq!(
        c.simulated_rater.calibration,
        Some(Calibration {
            history: 1000,
            min_count: 100
        })
    );
    // 10 rounds, the first at 32k and the last at 750k: 9 intervals.
    assert_eq!(c.rating.round_every_steps, (750_000 - 32_000) / 9);
    // A calibration table given by hand is kept; an interval shorter than a
    // rollout becomes one rollout.
    let text = format!("{WALKER}[simulated_rater.calibration]\nhistory = 300\nmin_count = 30\n");
    let kept = load_text(
        "protocol-kept",
        &text,
        &["rating.protocol=calibrated", "run.total_steps=40000"],
    )
    .unwrap();
    assert_eq!(
        kept.simulated_rater.calibration,
        Some(Calibration {
            history: 300,
            min_count: 30
        })
    );
    assert_eq!(kept.rating.round_every_steps, kept.rollout_steps() as u64);
    // The expanded config is written out and reads back the same.
    assert_eq!(
        load_text("protocol-back", &c.to_toml_string(), &[]).unwrap(),
        c
    );
    // An unknown protocol names the choices.
    let e = load_text("protocol-bad", WALKER, &["rating.protocol=people"]).unwrap_err();
    assert!(
        e.0.contains("protocol") && e.0.contains("calibrated"),
        "{e}"
    );
}

#[test]
fn the_update_kernel_resolves_by_device_and_pinning_and_faer_refuses_avx2() {
    use super::{CpuKernels, UpdateKernel};
    let c = walker();
    assert_eq!(c.learner.update, UpdateKernel::Auto, "the default");
    assert_eq!(c.learner.update_kernel(true), UpdateKernel::Faer);
    assert_eq!(
        c.learner.update_kernel(false),
        UpdateKernel::Libtorch,
        "CUDA"
    );
    let mut pinned = c.clone();
    pinned.learner.cpu_kernels = CpuKernels::Avx2;
    assert_eq!(pinned.learner.update_kernel(true), UpdateKernel::Libtorch);
    let mut torch = c.clone();
    torch.learner.update = UpdateKernel::Libtorch;
    assert_eq!(torch.learner.update_kernel(true), UpdateKernel::Libtorch);

    let e = load_text(
        "update-kernel",
        WALKER,
        &["learner.update=\"faer\"", "learner.cpu_kernels=\"avx2\""],
    )
    .expect_err("faer with avx2")
    .0;
    assert!(
        e.contains("learner.update = \"faer\": expected \"auto\" or \"libtorch\" with learner.cpu_kernels = \"avx2\""),
        "{e}"
    );
    let e = load_text(
        "update-kernel",
        WALKER,
        &["learner.update=\"faer\"", "learner.device=\"cuda\""],
    )
    .expect_err("faer on cuda")
    .0;
    assert!(e.contains("learner.update = \"faer\": expected"), "{e}");
    let e = load_text("update-kernel", WALKER, &["learner.update=\"mkl\""])
        .expect_err("an unknown kernel")
        .0;
    assert!(e.contains("learner.update"), "{e}");
    load_text("update-kernel", WALKER, &["learner.update=\"faer\""]).unwrap();
    load_text(
        "update-kernel",
        WALKER,
        &[
            "learner.update=\"libtorch\"",
            "learner.cpu_kernels=\"avx2\"",
        ],
    )
    .unwrap();
}
