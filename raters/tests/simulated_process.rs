//! `mlrl-rater simulated`: the simulated rater as a process over the same
//! store as the web rater. It rates every open segment exactly as the
//! library's `SimulatedRater` does in queue order, a rerun adds nothing,
//! two simulated raters are aggregated together, and bad settings exit 2.

use mlrl_actors::record::{record_segments, RecordPolicy};
use mlrl_raters::store::Store;
use mlrl_raters::{RaterConfig, SimulatedRater};
use mlrl_shared::config::Aggregate;
use mlrl_shared::segments_file;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mlrl-simproc-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn rater(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_mlrl-rater"))
        .args(args)
        .output()
        .expect("run mlrl-rater")
}

fn text(out: &Output) -> String {
    format!(
        "status {:?}\nstdout: {}\nstderr: {}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// (rater, segment, class) of every rating in the store.
fn ratings(state: &Path) -> Vec<(String, String, u32)> {
    let store = Store::open(&state.join("ratings.sqlite"), Aggregate::Median).unwrap();
    let mut rows: Vec<_> = store
        .ratings()
        .unwrap()
        .into_iter()
        .map(|r| (r.rater, r.segment_id, r.class))
        .collect();
    rows.sort();
    rows
}

#[test]
fn rates_like_the_library_once_and_with_others() {
    let dir = temp_dir("main");
    let file = dir.join("seg.jsonl");
    let segs = record_segments("cartpole-balance", RecordPolicy::Random, 12, 50, 3).unwrap();
    segments_file::write(&file, &segs).unwrap();
    let state = dir.join("state");
    let (f, s) = (file.to_str().unwrap(), state.to_str().unwrap());
    let common = ["--segments", f, "--state-dir", s, "--classes", "3"];

    let out = rater(
        &[
            &["simulated"][..],
            &common,
            &["--ratings-per-segment", "2", "--seed", "5"],
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", text(&out));
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("rated 12 segments"),
        "{}",
        text(&out)
    );

    // The library's rater with the same seed and id, in the same (file) order.
    let mut lib = SimulatedRater::new(RaterConfig::new(3), 5, 0).unwrap();
    let mut want: Vec<_> = segs
        .iter()
        .map(|seg| {
            (
                "simulated".to_string(),
                seg.id.clone(),
                lib.rate(&seg.rewards).unwrap(),
            )
        })
        .collect();
    want.sort();
    assert_eq!(ratings(&state), want);
    // The classes are not all alike (cartpole under random actions falls at times).
    let mut classes: Vec<u32> = want.iter().map(|w| w.2).collect();
    classes.dedup();
    assert!(classes.len() > 1, "{want:?}");

    // Again: nothing new, nothing lost.
    let out = rater(
        &[
            &["simulated"][..],
            &common,
            &["--ratings-per-segment", "2", "--seed", "5"],
        ]
        .concat(),
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("rated 0 segments"),
        "{}",
        text(&out)
    );
    assert_eq!(ratings(&state).len(), 12);

    // A second, noisy simulated rater completes each segment's two ratings.
    let noisy = dir.join("noisy.toml");
    std::fs::write(&noisy, "classes = 3\nrationality = 0.2\n").unwrap();
    let out = rater(
        &[
            &["simulated"][..],
            &common,
            &["--ratings-per-segment", "2", "--id", "1", "--name", "noisy"],
            &["--rater", noisy.to_str().unwrap()],
        ]
        .concat(),
    );
    assert!(out.status.success(), "{}", text(&out));
    let store = Store::open(&state.join("ratings.sqlite"), Aggregate::Median).unwrap();
    let c = store.counts().unwrap();
    assert_eq!(
        (c.ratings, c.raters, c.aggregated, c.waiting),
        (24, 2, 12, 0)
    );
    assert!(store.alpha().unwrap().is_some());
}

#[test]
fn bad_settings_exit_2_naming_the_field() {
    let dir = temp_dir("bad");
    let file = dir.join("seg.jsonl");
    let segs = record_segments("cartpole-balance", RecordPolicy::Zero, 2, 10, 0).unwrap();
    segments_file::write(&file, &segs).unwrap();
    let f = file.to_str().unwrap();
    let four = dir.join("four.toml");
    std::fs::write(&four, "classes = 4\n").unwrap();
    let typo = dir.join("typo.toml");
    std::fs::write(&typo, "classes = 3\nrationalty = 2.0\n").unwrap();
    for (extra, want) in [
        (
            vec!["--rater", four.to_str().unwrap()],
            "rater.classes = 4: expected the run's 3",
        ),
        (vec!["--rater", typo.to_str().unwrap()], "rationalty"),
        (
            vec!["--rater", "/nonexistent.toml"],
            "cannot read /nonexistent.toml",
        ),
    ] {
        let out = rater(
            &[
                &["simulated", "--segments", f, "--classes", "3"][..],
                &extra,
            ]
            .concat(),
        );
        assert_eq!(out.status.code(), Some(2), "{}", text(&out));
        assert!(
            String::from_utf8_lossy(&out.stderr).contains(want),
            "{want}: {}",
            text(&out)
        );
    }
    // Nothing was stored by the refused runs.
    assert!(!dir.join("seg.jsonl.rater/ratings.sqlite").exists());
}
