//! Finding run directories and reading what `mlrl report` needs from each.
//!
//! For: turning a folder into [`Run`]s (which cell and seed each is, where it
//! stands, its evaluations) and those into the tables' [`Cell`]s and the
//! curves' seeds. Reads files through `mlrl_shared::run_dir`, the contract
//! with `mlrl train` and `mlrl sweep`.
//! Not for: statistics ([`super::tables`], [`super::curves`]) or output.
//!
//! What a folder is, in this order:
//! 1. a sweep: it has `manifest.json`; its runs are the manifest's, in its
//!    order, finished or not (a run directory that does not exist yet is
//!    "not started");
//! 2. one run: it has `config.toml`;
//! 3. anything else: every folder below it with a `config.toml` is a run
//!    (not looking inside runs, hidden folders, symbolic links or the
//!    report's own output folder), in path order.
//!
//! A run's task, algorithm, n (`rating.classes`, RbRL and RbRL-KL only),
//! rater protocol ([`Protocol::of`], RbRL and RbRL-KL only) and seed come
//! from its `config.toml`; a sweep's run without one yet takes them from
//! its manifest point (`run.task`, `run.algorithm`, `rating.classes`,
//! `run.seed`; the protocol from `rating.rater`,
//! `simulated_rater.random_classes`, `rating.protocol` and
//! `simulated_rater.calibration.*`, paper if it names none), and is unplaced if the point lacks one.
//! The final return of a run is the last `eval.csv` row's `return_mean`,
//! and its paired metric the mean of the last [`LAST_EVALS`] rows', both
//! counted only when `status.json` says `done`; a finished rating run's
//! ratings are the last row of its `rating_metrics.csv` ([`ratings`]), if
//! it has one.
//!
//! A file that does not parse (config, status, evaluations, rating
//! metrics of a finished run) makes its run
//! [`Outcome::Broken`] with the error naming the file, and the report lists
//! it with the other missing runs: one bad file in a long sweep should not
//! hide the rest (`mlrl report --strict` makes it an error instead). Only a
//! folder that is none of the three above, or a `manifest.json` that does
//! not parse, is an error here.

use super::ratings::{self, RunRatings, Tally};
use super::tables::Cell;
use super::{Algorithm, Protocol};
use mlrl_shared::config::Config;
use mlrl_shared::run_dir::{self, EvalRow, Manifest, RunDir, State};
use mlrl_shared::{input_error, InputError};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Which cell of the tables a run belongs to, and its seed.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RunKey {
    pub task: String,
    pub algorithm: Algorithm,
    /// Rating classes; `None` for a baseline (PPO, random), whose config's
    /// `rating.classes` means nothing.
    pub n: Option<u32>,
    /// The rater protocol; `None` for a baseline.
    pub protocol: Option<Protocol>,
    pub seed: u64,
}

impl RunKey {
    /// The key of the cell (everything but the seed).
    pub fn cell(&self) -> CellKey {
        CellKey {
            task: self.task.clone(),
            algorithm: self.algorithm,
            n: self.n,
            protocol: self.protocol,
        }
    }
}

/// A cell: task × algorithm × n × rater protocol.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct CellKey {
    pub task: String,
    pub algorithm: Algorithm,
    pub n: Option<u32>,
    pub protocol: Option<Protocol>,
}

/// Where a run stands, as far as the report is concerned.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    /// `done` with at least one evaluation: counted.
    Finished { evals: Vec<EvalRow> },
    /// No `status.json` (or no directory yet).
    NotStarted,
    /// `running`, with the evaluations written so far (empty if unreadable).
    Running { evals: Vec<EvalRow> },
    /// `failed`, with the status's error if it has one.
    Failed { error: Option<String> },
    /// `done` but `eval.csv` has no rows.
    NoEvaluation,
    /// A file that does not parse; the message names it.
    Broken { error: String },
    /// Finished, but an earlier run (this directory) has the same key.
    Duplicate { of: String },
}

impl Outcome {
    /// A short machine name: `finished`, `not_started`, `running`, `failed`,
    /// `no_evaluation`, `broken`, `duplicate`.
    pub fn state(&self) -> &'static str {
        match self {
            Outcome::Finished { .. } => "finished",
            Outcome::NotStarted => "not_started",
            Outcome::Running { .. } => "running",
            Outcome::Failed { .. } => "failed",
            Outcome::NoEvaluation => "no_evaluation",
            Outcome::Broken { .. } => "broken",
            Outcome::Duplicate { .. } => "duplicate",
        }
    }

    /// Why a run is not counted, for people; `None` for a finished run.
    pub fn why_missing(&self) -> Option<String> {
        Some(match self {
            Outcome::Finished { .. } => return None,
            Outcome::NotStarted => "not started".into(),
            Outcome::Running { evals } => match evals.last() {
                None => "running (no evaluation yet)".into(),
                Some(last) => {
                    let s = if evals.len() == 1 { "" } else { "s" };
                    format!(
                        "running ({} evaluation{s} so far, the last at {} steps)",
                        evals.len(),
                        last.env_steps
                    )
                }
            },
            Outcome::Failed { error: Some(e) } => format!("failed: {e}"),
            Outcome::Failed { error: None } => "failed (no error recorded)".into(),
            Outcome::NoEvaluation => "no evaluation (done, but eval.csv has no rows)".into(),
            Outcome::Broken { error } => format!("broken: {error}"),
            Outcome::Duplicate { of } => {
                format!(
                    "duplicate of {of} (same task, algorithm, n, rater protocol and seed; not \
                     counted)"
                )
            }
        })
    }
}

/// One run directory, planned or found.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    /// Its directory relative to the gathered folder (`.` for the folder itself).
    pub dir: String,
    /// `None` if unknown (no readable config and no manifest point saying).
    pub key: Option<RunKey>,
    pub outcome: Outcome,
    /// The last `rating_metrics.csv` row of a finished run that has one.
    pub ratings: Option<RunRatings>,
}

impl Run {
    /// The final evaluation return, if the run counts.
    pub fn final_return(&self) -> Option<f64> {
        match &self.outcome {
            Outcome::Finished { evals } => evals.last().map(|r| r.return_mean),
            _ => None,
        }
    }

    /// The paired comparison's metric, if the run counts: the mean of its
    /// last [`LAST_EVALS`] evaluations' `return_mean` (all of them if it has
    /// fewer).
    pub fn last_evals_mean(&self) -> Option<f64> {
        match &self.outcome {
            Outcome::Finished { evals } if !evals.is_empty() => {
                let last = &evals[evals.len().saturating_sub(LAST_EVALS)..];
                Some(last.iter().map(|r| r.return_mean).sum::<f64>() / last.len() as f64)
            }
            _ => None,
        }
    }
}

/// Evaluations averaged into the paired comparison's metric (issue 25: fixed
/// in advance, the last 5).
pub const LAST_EVALS: usize = 5;

/// What the gathered folder was.
#[derive(Clone, Debug, PartialEq)]
pub enum Source {
    /// A sweep directory with its manifest's name.
    Sweep { name: String },
    /// One run directory.
    Run,
    /// A folder searched for run directories.
    Folder,
}

/// Every run of a folder, in order (see the module docs).
#[derive(Clone, Debug, PartialEq)]
pub struct Gathered {
    pub root: PathBuf,
    pub source: Source,
    pub runs: Vec<Run>,
}

/// Reads `dir` as a sweep, a run or a folder of runs; the scan skips `skip`
/// (the report's output folder). Errors only as the module docs say.
pub fn gather(dir: &Path, skip: &Path) -> Result<Gathered, InputError> {
    if !dir.is_dir() {
        return Err(input_error!(
            "{}: not a directory (expected a sweep, a run directory or a folder of runs)",
            dir.display()
        ));
    }
    let manifest_path = dir.join(run_dir::MANIFEST);
    let (source, mut runs) = if manifest_path.exists() {
        let text = std::fs::read_to_string(&manifest_path)
            .map_err(|e| input_error!("cannot read {}: {e}", manifest_path.display()))?;
        let manifest: Manifest = serde_json::from_str(&text)
            .map_err(|e| input_error!("{}: {e}", manifest_path.display()))?;
        let runs = manifest
            .runs
            .iter()
            .map(|m| read_run(dir, &dir.join(&m.dir), Some(&m.point)))
            .collect();
        (
            Source::Sweep {
                name: manifest.sweep,
            },
            runs,
        )
    } else if dir.join(run_dir::CONFIG).exists() {
        (Source::Run, vec![read_run(dir, dir, None)])
    } else {
        let skip = skip.canonicalize().ok();
        let mut found = Vec::new();
        scan(dir, skip.as_deref(), &mut found);
        if found.is_empty() {
            return Err(input_error!(
                "{}: no {} (a sweep), no {} (a run) and no run directories below it",
                dir.display(),
                run_dir::MANIFEST,
                run_dir::CONFIG
            ));
        }
        found.sort();
        let runs = found.iter().map(|p| read_run(dir, p, None)).collect();
        (Source::Folder, runs)
    };
    mark_duplicates(&mut runs);
    Ok(Gathered {
        root: dir.to_path_buf(),
        source,
        runs,
    })
}

/// Collects the run directories below `dir` (not `dir` itself).
fn scan(dir: &Path, skip: Option<&Path>, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let hidden = entry.file_name().to_string_lossy().starts_with('.');
        let is_dir = entry.file_type().map(|t| t.is_dir()).unwrap_or(false);
        if hidden || !is_dir || skip.is_some_and(|s| path.canonicalize().ok().as_deref() == Some(s))
        {
            continue;
        }
        if path.join(run_dir::CONFIG).is_file() {
            found.push(path);
        } else {
            scan(&path, skip, found);
        }
    }
}

/// Reads one run; never fails (a bad file makes it [`Outcome::Broken`]).
fn read_run(root: &Path, path: &Path, point: Option<&Vec<(String, String)>>) -> Run {
    let dir = match path.strip_prefix(root) {
        Ok(rel) if rel.as_os_str().is_empty() => ".".to_string(),
        Ok(rel) => rel.display().to_string(),
        Err(_) => path.display().to_string(),
    };
    let from_point = point.and_then(|p| key_from_point(p));
    let run = RunDir::new(path);
    let config_path = run.file(run_dir::CONFIG);
    let key = if config_path.exists() {
        match Config::load(&config_path, &[]) {
            Ok(c) => Some(key_of(&c)),
            Err(e) => {
                return Run {
                    dir,
                    key: from_point,
                    outcome: Outcome::Broken { error: e.0 },
                    ratings: None,
                }
            }
        }
    } else {
        from_point
    };
    let mut outcome = outcome_of(&run);
    let mut ratings = None;
    if matches!(outcome, Outcome::Finished { .. }) {
        match ratings::read(path) {
            Ok(r) => ratings = r,
            Err(e) => outcome = Outcome::Broken { error: e.0 },
        }
    }
    Run {
        dir,
        key,
        outcome,
        ratings,
    }
}

fn outcome_of(run: &RunDir) -> Outcome {
    let broken = |e: InputError| Outcome::Broken { error: e.0 };
    let status = match run.status() {
        Ok(Some(s)) => s,
        Ok(None) => return Outcome::NotStarted,
        Err(e) => return broken(e),
    };
    match status.state {
        State::Running | State::Interrupted => Outcome::Running {
            evals: run.eval_rows().unwrap_or_default(),
        },
        State::Failed => Outcome::Failed {
            error: status.error,
        },
        State::Done => match run.eval_rows() {
            Ok(evals) if evals.is_empty() => Outcome::NoEvaluation,
            Ok(evals) => Outcome::Finished { evals },
            Err(e) => broken(e),
        },
    }
}

/// The key a config gives: baselines have no n and no protocol.
pub fn key_of(c: &Config) -> RunKey {
    RunKey {
        task: c.run.task.clone(),
        algorithm: c.run.algorithm,
        n: c.run.algorithm.uses_ratings().then_some(c.rating.classes),
        protocol: Protocol::of(c),
        seed: c.run.seed,
    }
}

/// The key a manifest point gives, if it names task, algorithm, seed and
/// (for RbRL and RbRL-KL) n. Values are TOML text: `"walker-walk"` or `4`.
fn key_from_point(point: &[(String, String)]) -> Option<RunKey> {
    let get = |key: &str| {
        point
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| toml_scalar(v))
    };
    let algorithm: Algorithm = get("run.algorithm")?.parse().ok()?;
    let (n, protocol) = if algorithm.uses_ratings() {
        let calibrated = get("rating.protocol").as_deref() == Some("calibrated")
            || point
                .iter()
                .any(|(k, _)| k.starts_with("simulated_rater.calibration"));
        let protocol = if get("rating.rater").as_deref() == Some("external") {
            Protocol::External
        } else if get("simulated_rater.random_classes").as_deref() == Some("true") {
            Protocol::Floor
        } else if calibrated {
            Protocol::Calibrated
        } else {
            Protocol::Paper
        };
        (Some(get("rating.classes")?.parse().ok()?), Some(protocol))
    } else {
        (None, None)
    };
    Some(RunKey {
        task: get("run.task")?,
        algorithm,
        n,
        protocol,
        seed: get("run.seed")?.parse().ok()?,
    })
}

/// A TOML string or integer as text: quotes removed (basic strings through
/// JSON, whose escapes they share for the values a point holds).
fn toml_scalar(text: &str) -> String {
    let t = text.trim();
    if let Some(inner) = t.strip_prefix('\'').and_then(|s| s.strip_suffix('\'')) {
        return inner.to_string();
    }
    match serde_json::from_str::<String>(t) {
        Ok(s) => s,
        Err(_) => t.replace('_', ""), // an integer such as 1_000
    }
}

/// Of several finished runs with one key, the first counts; the others
/// become [`Outcome::Duplicate`].
fn mark_duplicates(runs: &mut [Run]) {
    let mut first: BTreeMap<RunKey, String> = BTreeMap::new();
    for run in runs.iter_mut() {
        let (Some(key), Outcome::Finished { .. }) = (&run.key, &run.outcome) else {
            continue;
        };
        match first.get(key) {
            Some(of) => run.outcome = Outcome::Duplicate { of: of.clone() },
            None => {
                first.insert(key.clone(), run.dir.clone());
            }
        }
    }
}

impl Gathered {
    /// One cell per key of the placed runs (finished or not, duplicates
    /// aside), with the final returns of its finished runs and the sum of
    /// their ratings; in key order.
    pub fn cells(&self) -> Vec<Cell> {
        type Acc = (Vec<f64>, Vec<(u64, f64)>, Tally);
        let mut cells: BTreeMap<CellKey, Acc> = BTreeMap::new();
        for run in &self.runs {
            let Some(key) = &run.key else { continue };
            if matches!(run.outcome, Outcome::Duplicate { .. }) {
                continue;
            }
            let (returns, by_seed, tally) = cells.entry(key.cell()).or_default();
            returns.extend(run.final_return());
            by_seed.extend(run.last_evals_mean().map(|m| (key.seed, m)));
            if let (Some(r), Some(_)) = (&run.ratings, run.final_return()) {
                tally.add(r);
            }
        }
        cells
            .into_iter()
            .map(|(k, (final_returns, mut by_seed, ratings))| {
                by_seed.sort_by_key(|(seed, _)| *seed);
                Cell {
                    task: k.task,
                    algorithm: k.algorithm,
                    n: k.n,
                    protocol: k.protocol,
                    final_returns,
                    last_evals: by_seed,
                    ratings,
                }
            })
            .collect()
    }

    /// How many placed rating runs (duplicates aside) each rater protocol
    /// has, in [`Protocol`] order, protocols without runs left out.
    pub fn protocol_counts(&self) -> Vec<(Protocol, usize)> {
        let mut counts: BTreeMap<Protocol, usize> = BTreeMap::new();
        for run in &self.runs {
            if let (Some(p), false) = (
                run.key.as_ref().and_then(|k| k.protocol),
                matches!(run.outcome, Outcome::Duplicate { .. }),
            ) {
                *counts.entry(p).or_default() += 1;
            }
        }
        counts.into_iter().collect()
    }

    /// The seeds a cell should have: the most runs (planned or found,
    /// duplicates aside) that any cell has; at least 1.
    pub fn expected_seeds(&self) -> usize {
        let mut per_cell: BTreeMap<CellKey, usize> = BTreeMap::new();
        for run in &self.runs {
            if let (Some(key), false) = (&run.key, matches!(run.outcome, Outcome::Duplicate { .. }))
            {
                *per_cell.entry(key.cell()).or_default() += 1;
            }
        }
        per_cell.values().copied().max().unwrap_or(0).max(1)
    }

    /// The evaluations of each cell's finished runs, one slice per seed in
    /// run order; cells without a finished run are absent.
    pub fn curves(&self) -> BTreeMap<CellKey, Vec<&[EvalRow]>> {
        let mut out: BTreeMap<CellKey, Vec<&[EvalRow]>> = BTreeMap::new();
        for run in &self.runs {
            if let (Some(key), Outcome::Finished { evals }) = (&run.key, &run.outcome) {
                out.entry(key.cell()).or_default().push(evals);
            }
        }
        out
    }

    /// The runs that do not count, in order.
    pub fn missing(&self) -> Vec<&Run> {
        self.runs
            .iter()
            .filter(|r| r.final_return().is_none())
            .collect()
    }

    /// How many runs count.
    pub fn finished(&self) -> usize {
        self.runs.len() - self.missing().len()
    }
}

#[cfg(test)]
#[path = "gather_tests.rs"]
mod tests;
