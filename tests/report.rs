//! `mlrl report` on synthetic run directories with hand-chosen evaluations:
//! an unfinished sweep, a single run, a folder with a broken run, and bad
//! arguments. Numbers are checked against values worked out by hand.

mod common;
use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const EVAL_HEADER: &str = "env_steps,episodes,return_mean,return_se";

/// A run's config.toml: only what the report reads, the rest defaults.
fn config(task: &str, algorithm: &str, n: u32, seed: u64) -> String {
    format!(
        "[run]\ntask = \"{task}\"\nalgorithm = \"{algorithm}\"\nseed = {seed}\n\n[rating]\nclasses = {n}\n"
    )
}

/// A run directory with a config, a status (`None`: not started) and eval rows.
fn write_run(dir: &Path, config_text: &str, state: Option<&str>, eval: &[(u64, f64)]) {
    std::fs::create_dir_all(dir).unwrap();
    std::fs::write(dir.join("config.toml"), config_text).unwrap();
    if let Some(state) = state {
        let error = if state == "failed" {
            ", \"error\": \"learner: CUDA out of memory\""
        } else {
            ""
        };
        let status = format!("{{\"state\": \"{state}\", \"started_unix\": 1{error}}}");
        std::fs::write(dir.join("status.json"), status).unwrap();
    }
    if !eval.is_empty() {
        let rows: String = eval
            .iter()
            .map(|(steps, ret)| format!("{steps},10,{ret:?},1.5\n"))
            .collect();
        std::fs::write(dir.join("eval.csv"), format!("{EVAL_HEADER}\n{rows}")).unwrap();
    }
}

/// Evaluations at 0, 50k and 100k steps ending at `last`.
fn curve(last: f64) -> Vec<(u64, f64)> {
    vec![(0, 10.0), (50_000, last / 2.0), (100_000, last)]
}

/// `mlrl report ARGS`, with the PNGs' fonts from `font_dir` only where given.
fn report(args: &[&str], font_dir: Option<&str>) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_mlrl"));
    cmd.arg("report").args(args);
    if let Some(dir) = font_dir {
        cmd.env("MLRL_FONT_DIR", dir);
    }
    cmd.output().expect("start mlrl")
}

fn ok(out: &Output) -> (String, String) {
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    );
    assert!(
        out.status.success(),
        "exit {:?}\nstdout: {stdout}\nstderr: {stderr}",
        out.status
    );
    (stdout, stderr)
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The CSV row (as fields) whose first fields are `key`.
fn csv_row(text: &str, key: &[&str]) -> Vec<String> {
    text.lines()
        .map(|l| l.split(',').map(str::to_string).collect::<Vec<_>>())
        .find(|f| f.len() >= key.len() && f.iter().zip(key).all(|(a, b)| a == b))
        .unwrap_or_else(|| panic!("no row {key:?} in\n{text}"))
}

fn num(field: &str) -> f64 {
    field
        .parse()
        .unwrap_or_else(|_| panic!("{field:?} is not a number"))
}

fn close(got: f64, want: f64, tol: f64) {
    assert!((got - want).abs() <= tol, "got {got}, want {want}");
}

/// Width and height from a PNG's IHDR chunk; panics if it is not a PNG.
fn png_size(path: &Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (be(16), be(20))
}

/// A sweep of cartpole-balance n = 3 planned with seeds 0..3 of RbRL and
/// RbRL-KL and two PPO seeds: RbRL seeds 0..2 end at 100, 200, 300 and
/// RbRL-KL's at 300, 400, 500; RbRL-KL seed 3 is running, RbRL seed 3 never
/// started (no directory), PPO seed 1 failed.
fn sweep(name: &str) -> PathBuf {
    let root = scratch(name);
    let mut planned = Vec::new();
    let mut plan = |algorithm: &str, seed: u64| {
        let name = format!("{algorithm}_s{seed}");
        let point = format!(
            "[[\"run.algorithm\", \"\\\"{algorithm}\\\"\"], [\"run.seed\", \"{seed}\"], \
             [\"run.task\", \"\\\"cartpole-balance\\\"\"], [\"rating.classes\", \"3\"]]"
        );
        planned.push(format!(
            "{{\"index\": {}, \"name\": \"{name}\", \"dir\": \"runs/{name}\", \"point\": {point}}}",
            planned.len()
        ));
        root.join("runs").join(name)
    };
    for (seed, last) in [100.0, 200.0, 300.0].into_iter().enumerate() {
        let dir = plan("rbrl", seed as u64);
        write_run(
            &dir,
            &config("cartpole-balance", "rbrl", 3, seed as u64),
            Some("done"),
            &curve(last),
        );
    }
    plan("rbrl", 3); // not started: no directory at all
    for (seed, last) in [300.0, 400.0, 500.0].into_iter().enumerate() {
        let dir = plan("rbrl-kl", seed as u64);
        write_run(
            &dir,
            &config("cartpole-balance", "rbrl-kl", 3, seed as u64),
            Some("done"),
            &curve(last),
        );
    }
    let dir = plan("rbrl-kl", 3);
    write_run(
        &dir,
        &config("cartpole-balance", "rbrl-kl", 3, 3),
        Some("running"),
        &[(0, 12.0)],
    );
    let dir = plan("ppo", 0);
    write_run(
        &dir,
        &config("cartpole-balance", "ppo", 3, 0),
        Some("done"),
        &curve(900.0),
    );
    let dir = plan("ppo", 1);
    write_run(
        &dir,
        &config("cartpole-balance", "ppo", 3, 1),
        Some("failed"),
        &[],
    );
    let manifest = format!(
        "{{\"sweep\": \"cartpole\", \"source\": \"sweeps/cartpole.toml\", \"runs\": [{}]}}",
        planned.join(", ")
    );
    std::fs::write(root.join("manifest.json"), manifest).unwrap();
    root
}

#[test]
fn unfinished_sweep_gives_tables_missing_runs_and_figures() {
    let root = sweep("report-sweep");
    let (stdout, _) = ok(&report(&[root.to_str().unwrap()], None));
    let out = root.join("report");
    assert!(
        stdout.contains(&format!("report: {}", out.join("report.md").display())),
        "{stdout}"
    );
    assert!(
        stdout.contains("runs: 7 counted of 10, 3 missing (1 failed, 1 not started, 1 running)"),
        "{stdout}"
    );

    // Table 2: mean ± 100/√3 = 57.735..., the paper's number and the difference beside.
    let t2 = read(&out.join("table2.csv"));
    assert_eq!(
        t2.lines().next().unwrap(),
        "task,algorithm,n,seeds,mean,se,paper_mean,paper_se,diff,z,protocol"
    );
    let se = 100.0 / 3f64.sqrt();
    for (algorithm, mean, paper_mean, paper_se) in [
        ("rbrl", 200.0, 341.50, 47.77),
        ("rbrl-kl", 400.0, 394.62, 41.30),
    ] {
        let r = csv_row(&t2, &["cartpole-balance", algorithm, "3"]);
        assert_eq!(r[3], "3", "seeds");
        close(num(&r[4]), mean, 1e-9);
        close(num(&r[5]), se, 1e-9);
        close(num(&r[5]), 57.735, 1e-3);
        assert_eq!((num(&r[6]), num(&r[7])), (paper_mean, paper_se));
        close(num(&r[8]), mean - paper_mean, 1e-9);
        close(
            num(&r[9]),
            (mean - paper_mean) / (se * se + paper_se * paper_se).sqrt(),
            1e-9,
        );
    }
    // PPO: a baseline row, no n, no paper number; one seed counted, so no mean.
    assert_eq!(
        csv_row(&t2, &["cartpole-balance", "ppo"]),
        [
            "cartpole-balance",
            "ppo",
            "",
            "1",
            "",
            "",
            "",
            "",
            "",
            "",
            ""
        ]
    );

    // Table 3: +100 %, Welch t = +√6 (RbRL-KL − RbRL), df 4, p = 1 − 0.6 √2.4.
    let t3 = read(&out.join("table3.csv"));
    let r = csv_row(&t3, &["cartpole-balance", "3"]);
    close(num(&r[2]), 100.0, 1e-9);
    close(num(&r[3]), 2.449_489_742_783_178, 1e-12);
    close(num(&r[4]), 4.0, 1e-9);
    close(num(&r[5]), 0.070_484, 1e-6);
    assert_eq!(r[5], "7.048400e-2");
    assert_eq!(num(&r[6]), 15.54);
    close(num(&r[7]), 100.0 - 15.54, 1e-9);

    let md = read(&out.join("report.md"));
    for needle in [
        "Runs from `",
        "sweep `cartpole` (10 runs planned in manifest.json)",
        "\nRater protocols: paper (8 runs).\n",
        "| cartpole-balance | RbRL | 3 | 3 | 200.00 ± 57.74 | 341.50 ± 47.77 | -141.50 | -1.89 |",
        "| cartpole-balance | RbRL-KL | 3 | 3 | 400.00 ± 57.74 | 394.62 ± 41.30 | +5.38 | +0.08 |",
        "| cartpole-balance | PPO | — | 1 | — | — | — | — |",
        "| cartpole-balance | 3 | 100.00 | 0.070 | 15.54 | +84.46 |",
        "### Runs not counted (3)",
        "| runs/rbrl_s3 | cartpole-balance | rbrl | 3 | 3 | not started |",
        "| runs/rbrl-kl_s3 | cartpole-balance | rbrl-kl | 3 | 3 | running (1 evaluation so far, the last at 0 steps) |",
        "| runs/ppo_s1 | cartpole-balance | ppo |  | 1 | failed: learner: CUDA out of memory |",
        "- cartpole-balance RbRL n=3: 3 of 4 seeds",
        "- cartpole-balance PPO: 1 of 4 seeds (at least 2 needed)",
        "The paper's Table 3 is not any rounding of its Table 2's means at cartpole-balance n=3",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}:\n{md}");
    }
    let missing = read(&out.join("missing.csv"));
    assert_eq!(
        missing,
        "dir,task,algorithm,n,seed,state,reason\n\
         runs/rbrl_s3,cartpole-balance,rbrl,3,3,not_started,not started\n\
         runs/rbrl-kl_s3,cartpole-balance,rbrl-kl,3,3,running,\
         \"running (1 evaluation so far, the last at 0 steps)\"\n\
         runs/ppo_s1,cartpole-balance,ppo,,1,failed,failed: learner: CUDA out of memory\n"
    );
    for f in [
        "table2.tex",
        "table3.tex",
        "tables.tex",
        "missing_cells.csv",
    ] {
        assert!(out.join(f).is_file(), "{f}");
    }
    assert!(read(&out.join("table2.tex")).contains("cartpole-balance & PPO & --- & 1 &"));

    // Figure 2: one line per algorithm with a band where there are two seeds or more.
    let svg = read(&out.join("curves/cartpole-balance_n3.svg"));
    assert!(svg.contains(">cartpole-balance, n = 3</text>"));
    for a in ["rbrl", "rbrl-kl", "ppo"] {
        let line = format!("<polyline class=\"mean\" data-algorithm=\"{a}\"");
        assert_eq!(svg.matches(&line).count(), 1, "{a}");
    }
    assert_eq!(
        svg.matches("<polygon class=\"band\" data-algorithm=\"rbrl\"")
            .count(),
        1
    );
    assert_eq!(
        svg.matches("<polygon class=\"band\" data-algorithm=\"rbrl-kl\"")
            .count(),
        1
    );
    assert_eq!(
        svg.matches("<polygon class=\"band\"").count(),
        2,
        "PPO has one seed: no band"
    );
    assert!(svg.contains(">RbRL-KL (3 seeds)</text>") && svg.contains(">PPO (1 seed)</text>"));
    assert!(
        !out.join("curves/overview.svg").exists(),
        "one panel: no overview"
    );
    // Rendered in process at twice the SVG's 760×440.
    let png = out.join("curves/cartpole-balance_n3.png");
    assert_eq!(png_size(&png), (1520, 880));
    assert!(md.contains("![cartpole-balance, n = 3](curves/cartpole-balance_n3.png) ([SVG](curves/cartpole-balance_n3.svg))"));
    // The title is text alone (the plot starts below it): its glyphs are
    // there only if a font was found and drawn.
    let title = dark_pixels(&png, 0..70);
    assert!(
        title > 500,
        "{}: {title} dark pixels in the title band",
        png.display()
    );
}

/// Pixels darker than mid-grey in the rows `rows` of a PNG.
fn dark_pixels(path: &Path, rows: std::ops::Range<u32>) -> usize {
    let pixmap = resvg::tiny_skia::Pixmap::load_png(path).unwrap();
    let width = pixmap.width() as usize;
    pixmap
        .pixels()
        .chunks(width)
        .skip(rows.start as usize)
        .take(rows.len())
        .flatten()
        .filter(|p| p.alpha() > 0 && p.red().max(p.green()).max(p.blue()) < 128)
        .count()
}

#[test]
fn without_a_font_the_svgs_are_written_and_a_warning_says_so() {
    let root = sweep("report-no-font");
    let out = root.join("elsewhere");
    let empty = scratch("report-no-font-dir");
    let (stdout, stderr) = ok(&report(
        &[root.to_str().unwrap(), "--out", out.to_str().unwrap()],
        Some(empty.to_str().unwrap()),
    ));
    assert!(
        stderr.contains(&format!(
            "WARN mlrl report: PNGs skipped, SVGs written: no font found in MLRL_FONT_DIR={}",
            empty.display()
        )),
        "{stderr}"
    );
    assert!(stdout.contains("(SVG only)"), "{stdout}");
    assert!(out.join("curves/cartpole-balance_n3.svg").is_file());
    assert!(!out.join("curves/cartpole-balance_n3.png").exists());
    let md = read(&out.join("report.md"));
    assert!(
        md.contains("PNGs were not made (no font found in MLRL_FONT_DIR="),
        "{md}"
    );
    assert!(md.contains("![cartpole-balance, n = 3](curves/cartpole-balance_n3.svg)"));
    assert!(!root.join("report").exists(), "--out is where it goes");
}

#[test]
fn a_single_run_directory() {
    let root = scratch("report-single");
    let run = root.join("walker-walk-seed0");
    write_run(
        &run,
        &config("walker-walk", "rbrl-kl", 4, 0),
        Some("done"),
        &curve(640.0),
    );
    let (stdout, _) = ok(&report(&[run.to_str().unwrap()], None));
    assert!(
        stdout.contains("runs: 1 counted of 1, 0 missing"),
        "{stdout}"
    );
    let out = run.join("report");
    let md = read(&out.join("report.md"));
    assert!(md.contains(": one run directory."), "{md}");
    // One seed: no mean ± SE, and the cell says so; the paper's number is still beside it.
    assert!(
        md.contains("| walker-walk | RbRL-KL | 4 | 1 | — | 742.05 ± 50.99 | — | — |"),
        "{md}"
    );
    assert!(
        md.contains("- walker-walk RbRL-KL n=4: 1 of 1 seeds (at least 2 needed)"),
        "{md}"
    );
    assert!(md.contains("None: every run finished with an evaluation."));
    let svg = read(&out.join("curves/walker-walk_n4.svg"));
    assert_eq!(
        svg.matches("<polyline class=\"mean\" data-algorithm=\"rbrl-kl\"")
            .count(),
        1
    );
    assert_eq!(svg.matches("<polygon class=\"band\"").count(), 0);
    // Again: the report folder inside the run is not mistaken for anything.
    ok(&report(&[run.to_str().unwrap()], None));
}

#[test]
fn a_bad_eval_csv_is_listed_as_broken_or_with_strict_an_error() {
    let root = scratch("report-broken");
    for seed in 0..2 {
        let dir = root.join(format!("good{seed}"));
        write_run(
            &dir,
            &config("finger-spin", "rbrl", 5, seed),
            Some("done"),
            &curve(500.0 + seed as f64),
        );
    }
    let bad = root.join("nested/bad");
    write_run(
        &bad,
        &config("finger-spin", "rbrl", 5, 2),
        Some("done"),
        &[],
    );
    std::fs::write(
        bad.join("eval.csv"),
        format!("{EVAL_HEADER}\n0,10,5.0,1.0\n100,10,oops,1.0\n"),
    )
    .unwrap();

    let (stdout, stderr) = ok(&report(&[root.to_str().unwrap()], None));
    assert!(
        stdout.contains("runs: 2 counted of 3, 1 missing (1 broken)"),
        "{stdout}"
    );
    assert!(
        stderr.contains("WARN mlrl report: listing run nested/bad as broken:"),
        "{stderr}"
    );
    assert!(stderr.contains("nested/bad/eval.csv: line 3"), "{stderr}");
    let missing = read(&root.join("report/missing.csv"));
    let row = missing.lines().nth(1).unwrap();
    assert!(
        row.starts_with("nested/bad,finger-spin,rbrl,5,2,broken,\"broken: "),
        "{row}"
    );
    assert!(
        row.contains("eval.csv: line 3") && row.contains("return_mean is not a number"),
        "{row}"
    );
    let t2 = read(&root.join("report/table2.csv"));
    let r = csv_row(&t2, &["finger-spin", "rbrl", "5"]);
    assert_eq!((r[3].as_str(), num(&r[4])), ("2", 500.5));

    let strict = report(&[root.to_str().unwrap(), "--strict"], None);
    let stderr = String::from_utf8_lossy(&strict.stderr);
    assert_eq!(strict.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("nested/bad/eval.csv: line 3"), "{stderr}");
}

#[test]
fn bad_arguments_are_input_errors() {
    let root = scratch("report-errors");
    let expect = |args: &[&str], needle: &str| {
        let out = report(args, None);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
        assert!(!stderr.contains("panicked"));
    };
    let missing = root.join("nope");
    expect(&[missing.to_str().unwrap()], "nope: not a directory");
    expect(
        &[root.to_str().unwrap()],
        "no manifest.json (a sweep), no config.toml (a run) and no run directories below it",
    );
    std::fs::write(root.join("manifest.json"), "{\"sweep\": \"x\"}").unwrap();
    expect(&[root.to_str().unwrap()], "manifest.json: missing field");
    std::fs::remove_file(root.join("manifest.json")).unwrap();
    write_run(
        &root.join("r"),
        &config("walker-walk", "rbrl", 3, 0),
        Some("done"),
        &curve(1.0),
    );
    let paper = root.join("paper.csv");
    std::fs::write(&paper, "task,algorithm\n").unwrap();
    expect(
        &[root.to_str().unwrap(), "--paper", paper.to_str().unwrap()],
        "paper.csv:1: expected the header",
    );
}

const ROUND_HEADER: &str = "round,env_steps,ratings_total,ratings_round,class_0,class_1,class_2,\
                            class_3,fit_epochs,fit_loss,fit_accuracy,fit_balanced_accuracy,learned,\
                            fit_s,wait_s,pearson,spearman,selection_score";

/// A `rating_metrics.csv` of two rounds, the last with these cumulative
/// class counts and `learned`; the first round's counts are half of them.
fn write_rounds(dir: &Path, classes: [u64; 4], learned: u8) {
    let row = |round: u32, c: [u64; 4], learned: u8| {
        let total: u64 = c.iter().sum();
        format!(
            "{round},{},{total},{total},{},{},{},{},10,0.5,0.6,0.5,{learned},1.0,0.1,0.3,0.2,0.1\n",
            round * 1000,
            c[0],
            c[1],
            c[2],
            c[3]
        )
    };
    let text = format!(
        "{ROUND_HEADER}\n{}{}",
        row(1, classes.map(|c| c / 2), 0),
        row(2, classes, learned)
    );
    std::fs::write(dir.join("rating_metrics.csv"), text).unwrap();
}

/// The CSV row whose first fields are `key` and whose last field is `last`.
fn csv_row_ending(text: &str, key: &[&str], last: &str) -> Vec<String> {
    text.lines()
        .map(|l| l.split(',').map(str::to_string).collect::<Vec<_>>())
        .find(|f| {
            f.iter().zip(key).all(|(a, b)| a == b) && f.last().map(String::as_str) == Some(last)
        })
        .unwrap_or_else(|| panic!("no row {key:?} ending {last:?} in\n{text}"))
}

/// cheetah-run n = 4: RbRL with the paper's rater (100, 200, 300; ratings
/// 710/200/60/30 summed over the seeds), its floor (0, 50, 100; uniform
/// ratings, one run's reward model never fitted), RbRL with the calibrated
/// rater (500, 700; older rating files without `learned`, 97/3/0/0) and PPO
/// (490, 510).
#[test]
fn floor_runs_form_their_own_cells_beside_the_ceiling() {
    let root = scratch("report-floor");
    let rbrl = |seed| config("cheetah-run", "rbrl", 4, seed);
    let paper = [
        (100.0, [300, 100, 30, 10]),
        (200.0, [210, 50, 20, 10]),
        (300.0, [200, 50, 10, 10]),
    ];
    for (seed, (last, classes)) in paper.into_iter().enumerate() {
        let dir = root.join(format!("paper/s{seed}"));
        write_run(&dir, &rbrl(seed as u64), Some("done"), &curve(last));
        write_rounds(&dir, classes, 1);
    }
    for (seed, last) in [0.0, 50.0, 100.0].into_iter().enumerate() {
        let dir = root.join(format!("floor/s{seed}"));
        let text = format!(
            "{}[simulated_rater]\nrandom_classes = true\n",
            rbrl(seed as u64)
        );
        write_run(&dir, &text, Some("done"), &[(0, 10.0), (100_000, last)]);
        write_rounds(&dir, [80, 80, 80, 80], u8::from(seed != 1));
    }
    let old_header = "round,env_steps,ratings_total,ratings_round,class_0,class_1,class_2,class_3,\
                      fit_epochs,fit_loss,fit_accuracy,fit_s,wait_s,pearson,spearman,selection_score";
    for (seed, (last, row)) in [
        (500.0, "1,1000,50,50,48,2,0,0"),
        (700.0, "1,1000,50,50,49,1,0,0"),
    ]
    .into_iter()
    .enumerate()
    {
        let dir = root.join(format!("calibrated/s{seed}"));
        let text = format!(
            "{}[simulated_rater.calibration]\nhistory = 100\nmin_count = 10\n",
            rbrl(seed as u64)
        );
        write_run(&dir, &text, Some("done"), &curve(last));
        std::fs::write(
            dir.join("rating_metrics.csv"),
            format!("{old_header}\n{row},10,0.5,0.6,1.0,0.1,,,\n"),
        )
        .unwrap();
    }
    for (seed, last) in [490.0, 510.0].into_iter().enumerate() {
        let dir = root.join(format!("ppo/s{seed}"));
        write_run(
            &dir,
            &config("cheetah-run", "ppo", 4, seed as u64),
            Some("done"),
            &curve(last),
        );
    }

    let (stdout, _) = ok(&report(&[root.to_str().unwrap()], None));
    assert!(
        stdout.contains("runs: 10 counted of 10, 0 missing"),
        "{stdout}"
    );
    assert!(
        stdout.contains("rater protocols: paper (3 runs), calibrated (2 runs), floor (3 runs)\n"),
        "{stdout}"
    );
    let out = root.join("report");

    // Table 2: the paper cell has its own three seeds (mean 200, not the 125 of
    // all six), the floor its own, with no paper number.
    let t2 = read(&out.join("table2.csv"));
    let r = csv_row_ending(&t2, &["cheetah-run", "rbrl", "4"], "paper");
    assert_eq!((r[3].as_str(), num(&r[4])), ("3", 200.0));
    assert_eq!(r[6], "238.99", "the paper's number");
    let r = csv_row_ending(&t2, &["cheetah-run", "rbrl", "4"], "floor");
    assert_eq!((r[3].as_str(), num(&r[4])), ("3", 50.0));
    assert_eq!((r[6].as_str(), r[7].as_str()), ("", ""));
    let r = csv_row_ending(&t2, &["cheetah-run", "rbrl", "4"], "calibrated");
    assert_eq!((r[3].as_str(), num(&r[4])), ("2", 600.0));

    // Floor and ceiling: share (200 − 50)/(500 − 50) = 1/3; one-sided Welch p
    // of scipy.stats.ttest_ind([100, 200, 300], [0, 50, 100], equal_var=False,
    // alternative="greater") = 0.05223944334236094; calibrated: (600 − 50)/450,
    // p 0.04659722798016211 (t 5.284229075567875, df 1.1695501730103808).
    let fc = read(&out.join("floor_ceiling.csv"));
    let r = csv_row(&fc, &["cheetah-run", "rbrl", "4", "paper"]);
    assert_eq!(r[4], "3");
    assert_eq!((num(&r[8]), num(&r[11]), num(&r[12])), (50.0, 500.0, 10.0));
    assert_eq!(r[13], "0.3333333333333333");
    assert_eq!(r[16], "5.223944e-2");
    assert_eq!(r[17..].join(","), "3,1000,710/200/60/30,71/20/6/3,3,0,3,0");
    let r = csv_row(&fc, &["cheetah-run", "rbrl", "4", "floor"]);
    assert_eq!(r[7..10].join(","), ",,", "a floor has no floor");
    assert_eq!(
        r[17..].join(","),
        "3,960,240/240/240/240,25/25/25/25,4,0,3,1"
    );
    let r = csv_row(&fc, &["cheetah-run", "rbrl", "4", "calibrated"]);
    assert_eq!(r[13], "1.2222222222222223");
    close(num(&r[14]), 5.284229075567875, 1e-12);
    close(num(&r[15]), 1.1695501730103808, 1e-12);
    assert_eq!(r[16], "4.659723e-2");
    assert_eq!(r[17..].join(","), "2,100,97/3/0/0,97/3/0/0,1,1,0,");

    let md = read(&out.join("report.md"));
    for needle in [
        "\nRater protocols: paper (3 runs), calibrated (2 runs), floor (3 runs).\n",
        "| cheetah-run | RbRL | 4 | 3 | 200.00 ± 57.74 | 238.99 ± ",
        "| cheetah-run | RbRL (floor) | 4 | 3 | 50.00 ± 28.87 | — | — | — |\n",
        "| cheetah-run | RbRL (calibrated) | 4 | 2 | 600.00 ± 100.00 | 238.99 ± ",
        "| cheetah-run | RbRL | 4 | 3 | 200.00 ± 57.74 | 50.00 ± 28.87 | 500.00 ± 10.00 | 33 % \
         | 0.052 | 71/20/6/3 |  |\n",
        "| cheetah-run | RbRL (floor) | 4 | 3 | 50.00 ± 28.87 | — | 500.00 ± 10.00 | — | — \
         | 25/25/25/25 | reward model never fitted (1 of 3 runs) |\n",
        "| cheetah-run | RbRL (calibrated) | 4 | 2 | 600.00 ± 100.00 | 50.00 ± 28.87 \
         | 500.00 ± 10.00 | 122 % | 0.047 | 97/3/0/0 | no multi-level information |\n",
        "| cheetah-run (calibrated) | 4 | — | — |",
    ] {
        assert!(md.contains(needle), "report.md lacks {needle:?}:\n{md}");
    }

    // Figures: the paper's panel with the floor dashed beside it; the
    // calibrated rater's panel apart, with the same floor.
    let svg = read(&out.join("curves/cheetah-run_n4.svg"));
    assert_eq!(
        svg.matches("<polyline class=\"mean\" data-algorithm=\"rbrl\"")
            .count(),
        1
    );
    assert_eq!(
        svg.matches("<polyline class=\"mean floor\" data-algorithm=\"rbrl\"")
            .count(),
        1
    );
    assert!(svg.contains(">RbRL floor (3 seeds)</text>"), "{svg}");
    let cal = read(&out.join("curves/cheetah-run_n4_calibrated.svg"));
    assert!(cal.contains(">cheetah-run, n = 4, calibrated rater</text>"));
    assert!(cal.contains(">RbRL (2 seeds)</text>") && cal.contains(">RbRL floor (3 seeds)</text>"));
    assert!(out.join("curves/overview.svg").is_file());
}
