//! The fuzz targets' checks (`fuzz/checks/*.rs`, which `cargo fuzz` runs
//! from `fuzz/fuzz_targets/`) over the committed inputs: the minimised seed
//! corpus `fuzz/corpus/<target>/` and the crashes found and fixed,
//! `fuzz/regressions/<target>/`. On stable, without cargo-fuzz.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};

#[path = "../fuzz/checks/config.rs"]
mod config;
#[path = "../fuzz/checks/rating_wire.rs"]
mod rating_wire;
#[path = "../fuzz/checks/segments.rs"]
mod segments;
#[path = "../fuzz/checks/trace.rs"]
mod trace;
#[path = "../fuzz/checks/web_request.rs"]
mod web_request;

/// Runs `check` on every file of `fuzz/corpus/<target>/` and
/// `fuzz/regressions/<target>/`; fails naming each file that panics.
fn run(target: &str, check: fn(&[u8])) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut files: Vec<PathBuf> = Vec::new();
    for folder in ["corpus", "regressions"] {
        let dir = root.join(folder).join(target);
        let Ok(entries) = std::fs::read_dir(&dir) else {
            continue;
        };
        files.extend(entries.map(|e| e.expect("a readable folder").path()));
    }
    files.sort();
    assert!(
        !files.is_empty(),
        "no inputs for {target} under {}",
        root.display()
    );
    let mut failed = Vec::new();
    for file in &files {
        let data = std::fs::read(file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
        if catch_unwind(AssertUnwindSafe(|| check(&data))).is_err() {
            failed.push(file.display().to_string());
        }
    }
    assert!(
        failed.is_empty(),
        "{target}: {} of {} inputs fail (the panics above): {}",
        failed.len(),
        files.len(),
        failed.join(", ")
    );
}

#[test]
fn fuzz_config() {
    run("fuzz_config", config::check);
}

#[test]
fn fuzz_trace() {
    run("fuzz_trace", trace::check);
}

#[test]
fn fuzz_segments() {
    run("fuzz_segments", segments::check);
}

#[test]
fn fuzz_rating_wire() {
    run("fuzz_rating_wire", rating_wire::check);
}

#[test]
fn fuzz_web_request() {
    run("fuzz_web_request", web_request::check);
}
