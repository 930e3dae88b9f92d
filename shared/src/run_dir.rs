//! The run directory: what one training run leaves on disk, the contract
//! between `mlrl train` (which writes it), `mlrl sweep` (which schedules runs
//! and reads their status), `mlrl report` (which reads their evaluations) and
//! the raters (which keep their database there).
//!
//! ```text
//! RUN/
//!   config.toml      the run's full config (Config::to_toml_string); the one input
//!   status.json      {"state": "running"|"done"|"failed", ...}: replaced atomically
//!   eval.csv         env_steps,episodes,return_mean,return_se: one row per evaluation
//!   metrics.csv      training metrics, one row per rollout (columns vary by algorithm)
//!   log.txt          the run's stdout and stderr when an executor started it
//!   segments.jsonl   segments to rate (a segments file; the web rater follows it)
//!   ratings.sqlite   the web rater's store (queries, raters, every rating)
//!   rater_metrics.csv  the web rater's counts and inter-rater agreement over time
//!   rater_secret     the web rater's key for CSRF tokens (mode 0600)
//!   videos/          rendered segment videos (the web rater's cache)
//! ```
//!
//! The final evaluation is the last row of `eval.csv` of a run whose status is
//! `done`. Writers replace `status.json` through a temporary file and
//! `rename`, and append whole lines to `eval.csv`, so a reader never sees half
//! a record; a run killed mid-way leaves `running` behind, which the sweep
//! executor treats as unfinished.

use crate::{input_error, InputError};
use serde::{Deserialize, Serialize};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

pub const CONFIG: &str = "config.toml";
pub const STATUS: &str = "status.json";
pub const EVAL: &str = "eval.csv";
pub const METRICS: &str = "metrics.csv";
pub const LOG: &str = "log.txt";
pub const RATINGS_DB: &str = "ratings.sqlite";
pub const SEGMENTS: &str = "segments.jsonl";
pub const RATER_METRICS: &str = "rater_metrics.csv";
pub const RATER_SECRET: &str = "rater_secret";
pub const VIDEOS: &str = "videos";

/// The header line of `eval.csv`.
pub const EVAL_HEADER: &str = "env_steps,episodes,return_mean,return_se";

/// Where a run stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum State {
    Running,
    Done,
    Failed,
    /// Stopped by a signal (Ctrl-C, SIGTERM, a pre-emption): to run again.
    Interrupted,
}

/// `status.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Status {
    pub state: State,
    /// Seconds since the Unix epoch when this attempt started.
    pub started_unix: u64,
    /// When it ended (done or failed); absent while running.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finished_unix: Option<u64>,
    /// Why it failed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// Which attempt this is (1 for the first); a restart increments it.
    #[serde(default = "one")]
    pub attempt: u32,
}

fn one() -> u32 {
    1
}

/// One row of `eval.csv`: the mean and standard error of the true return
/// over `episodes` evaluation episodes after `env_steps` training steps.
/// Its fields are `eval.csv`'s columns, in order.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    pub env_steps: u64,
    pub episodes: usize,
    pub return_mean: f64,
    pub return_se: f64,
}

/// Mean and standard error (sample SD / √n; 0 for one value, NaN for none):
/// an [`EvalRow`]'s `return_mean` and `return_se`.
pub fn mean_se(xs: &[f64]) -> (f64, f64) {
    if xs.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    if xs.len() < 2 {
        return (mean, 0.0);
    }
    let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// A run directory.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    pub path: PathBuf,
}

/// A sweep's `manifest.json` (in the sweep directory): every planned run, so
/// that executors know what to run and reports know what is missing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// The sweep's name.
    pub sweep: String,
    /// The sweep file it was expanded from, as given.
    pub source: String,
    pub runs: Vec<ManifestRun>,
}

/// One planned run of a sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManifestRun {
    /// Position in the expansion, 0-based (the SLURM array index).
    pub index: usize,
    /// The run's name, stable for the same sweep file: also its directory's name.
    pub name: String,
    /// The run directory, relative to the sweep directory (`runs/<name>`).
    pub dir: String,
    /// The axis values of this point, key (`run.task`, `rating.classes`, ...)
    /// to value as TOML text.
    pub point: Vec<(String, String)>,
}

/// The manifest's file name in a sweep directory.
pub const MANIFEST: &str = "manifest.json";

impl Manifest {
    /// Reads `SWEEP_DIR/manifest.json`; a missing or malformed file is an
    /// error naming it.
    pub fn read(sweep_dir: &Path) -> Result<Manifest, InputError> {
        let path = sweep_dir.join(MANIFEST);
        let text = fs::read_to_string(&path).map_err(|e| {
            input_error!(
                "cannot read {}: {e} (is it a sweep directory?)",
                path.display()
            )
        })?;
        serde_json::from_str(&text).map_err(|e| input_error!("{}: {e}", path.display()))
    }

    /// Replaces `SWEEP_DIR/manifest.json` atomically.
    pub fn write(&self, sweep_dir: &Path) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(self).expect("a Manifest serialises");
        write_atomic(&sweep_dir.join(MANIFEST), format!("{text}\n").as_bytes())
    }
}

impl ManifestRun {
    /// This run's directory in the sweep directory `sweep_dir`.
    pub fn run_dir(&self, sweep_dir: &Path) -> RunDir {
        RunDir::new(sweep_dir.join(&self.dir))
    }
}

/// Seconds since the Unix epoch.
pub fn now_unix() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0)
}

impl RunDir {
    pub fn new(path: impl Into<PathBuf>) -> RunDir {
        RunDir { path: path.into() }
    }

    pub fn file(&self, name: &str) -> PathBuf {
        self.path.join(name)
    }

    /// The status, or `None` if the run never started (no `status.json`).
    /// A file that does not parse is an error naming it.
    pub fn status(&self) -> Result<Option<Status>, InputError> {
        let path = self.file(STATUS);
        let text = match fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(input_error!("cannot read {}: {e}", path.display())),
        };
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| input_error!("{}: {e}", path.display()))
    }

    /// Replaces `status.json` atomically (temporary file, fsync, rename).
    pub fn write_status(&self, status: &Status) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(status).expect("a Status serialises");
        write_atomic(&self.file(STATUS), text.as_bytes())
    }

    /// Whether the run finished: `status.json` says `done`.
    pub fn is_done(&self) -> bool {
        matches!(
            self.status(),
            Ok(Some(Status {
                state: State::Done,
                ..
            }))
        )
    }

    /// Starts `eval.csv` afresh (header only), discarding an earlier attempt's rows.
    pub fn reset_eval(&self) -> std::io::Result<()> {
        write_atomic(&self.file(EVAL), format!("{EVAL_HEADER}\n").as_bytes())
    }

    /// Appends one row to `eval.csv` (creating it with its header if needed)
    /// and syncs it to disk. Numbers are written in their shortest text that
    /// reads back to the same value.
    pub fn append_eval(&self, row: &EvalRow) -> std::io::Result<()> {
        let path = self.file(EVAL);
        if !path.exists() {
            self.reset_eval()?;
        }
        let f = fs::OpenOptions::new().append(true).open(&path)?;
        let mut w = csv::WriterBuilder::new().has_headers(false).from_writer(f);
        w.serialize(row)?;
        w.into_inner().map_err(|e| e.into_error())?.sync_data()
    }

    /// Every row of `eval.csv` (empty if the file does not exist yet). A row
    /// that does not parse is an error naming the file and line.
    pub fn eval_rows(&self) -> Result<Vec<EvalRow>, InputError> {
        let path = self.file(EVAL);
        let text = match fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(input_error!("cannot read {}: {e}", path.display())),
        };
        parse_eval(&text, &path)
    }
}

/// Parses the text of an `eval.csv`; `path` names it in errors. Fields
/// may have spaces around them; blank lines are skipped.
pub fn parse_eval(text: &str, path: &Path) -> Result<Vec<EvalRow>, InputError> {
    let columns: Vec<&str> = EVAL_HEADER.split(',').collect();
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let mut records = reader.records();
    let header = match records.next() {
        None => return Ok(Vec::new()),
        Some(r) => r.map_err(|e| input_error!("{}: {e}", path.display()))?,
    };
    if !header.iter().eq(columns.iter().copied()) {
        let line = line_of(text, &header);
        return Err(input_error!(
            "{}: line {line} is {:?}: expected the header {EVAL_HEADER:?}",
            path.display(),
            header.iter().collect::<Vec<_>>().join(",")
        ));
    }
    let mut rows = Vec::new();
    for record in records {
        let record = record.map_err(|e| input_error!("{}: {e}", path.display()))?;
        if record.iter().all(str::is_empty) {
            continue;
        }
        let line = line_of(text, &record);
        let bad = |what: &str| {
            input_error!(
                "{}: line {line} ({:?}): {what}; expected {EVAL_HEADER}",
                path.display(),
                record.iter().collect::<Vec<_>>().join(",")
            )
        };
        if record.len() != columns.len() {
            return Err(bad(&format!("{} fields", record.len())));
        }
        let row: EvalRow = record.deserialize(None).map_err(|e| {
            let field = match e.kind() {
                csv::ErrorKind::Deserialize { err, .. } => err.field(),
                _ => None,
            };
            match field {
                Some(i @ 0..=1) => bad(&format!("{} is not an integer", columns[i as usize])),
                Some(i) => bad(&format!("{} is not a number", columns[i as usize])),
                None => bad(&e.to_string()),
            }
        })?;
        if !(row.return_mean.is_finite() && row.return_se.is_finite() && row.return_se >= 0.0) {
            return Err(bad(
                "return_mean must be finite and return_se finite and ≥ 0",
            ));
        }
        rows.push(row);
    }
    Ok(rows)
}

/// The 1-based line of `text` where `record` starts, from its byte offset
/// (the csv crate's own line count misses some of the blank lines it skips).
fn line_of(text: &str, record: &csv::StringRecord) -> usize {
    let start = record.position().map_or(0, |p| p.byte() as usize);
    let skipped = text.as_bytes()[start..]
        .iter()
        .take_while(|b| matches!(b, b'\n' | b'\r'))
        .count();
    text.as_bytes()[..start + skipped]
        .iter()
        .filter(|&&b| b == b'\n')
        .count()
        + 1
}

/// Writes `bytes` to `path` so that readers see the old or the new content,
/// never a mix: a temporary file beside it, fsync, rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.tmp{}", std::process::id()));
    let written = (|| {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)
    })();
    if written.is_err() {
        // A full disk: the old file stays as it was, and no half-written copy.
        let _ = fs::remove_file(&tmp);
        return written;
    }
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

/// fsync of a directory, so that a rename or a new entry in it survives a crash.
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    let dir = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    fs::File::open(dir)?.sync_all()
}

/// The run's checkpoints (`learner/src/engine/checkpoint.rs`).
pub const CHECKPOINTS: &str = "checkpoints";

impl RunDir {
    /// Whether the run has a complete checkpoint to resume from (a
    /// `checkpoints/ckpt-<version>` folder; the learner checks its contents).
    pub fn has_checkpoint(&self) -> bool {
        fs::read_dir(self.path.join(CHECKPOINTS))
            .map(|entries| {
                entries.flatten().any(|e| {
                    let name = e.file_name();
                    let name = name.to_string_lossy();
                    name.strip_prefix("ckpt-")
                        .is_some_and(|v| v.parse::<u64>().is_ok())
                })
            })
            .unwrap_or(false)
    }

    /// Removes the run's checkpoints (a start from zero).
    pub fn clear_checkpoints(&self) -> std::io::Result<()> {
        match fs::remove_dir_all(self.path.join(CHECKPOINTS)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
            _ => Ok(()),
        }
    }

    /// Where actor `index` keeps its latest snapshot, taken as each rollout
    /// starts; a checkpoint copies it.
    pub fn actor_snapshot(&self, index: usize) -> PathBuf {
        self.path
            .join(CHECKPOINTS)
            .join("actors")
            .join(format!("actor-{index}.bin"))
    }
}

/// Rewrites the CSV file at `path` (atomically) keeping its header and the
/// rows whose `column` is at most `max`: what a resumed run keeps of the rows
/// an interrupted attempt wrote past its checkpoint. A missing file is left
/// missing. A row whose `column` does not parse as a number is an error.
pub fn keep_rows_upto(path: &Path, column: &str, max: f64) -> Result<(), InputError> {
    let text = match fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(input_error!("cannot read {}: {e}", path.display())),
    };
    // A last row without its newline was cut short (a crash, a full disk):
    // only the text up to the last newline is read.
    let whole = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(whole.as_bytes());
    let mut records = reader.records();
    let Some(header) = records.next() else {
        return Ok(());
    };
    let header = header.map_err(|e| input_error!("{}: {e}", path.display()))?;
    let at = header.iter().position(|c| c == column).ok_or_else(|| {
        input_error!(
            "{}: no column {column:?} in {:?}",
            path.display(),
            header.iter().collect::<Vec<_>>().join(",")
        )
    })?;
    // Rows are kept as they are written: each record's own line of `whole`
    // (a record's position can be the line ending before it, or a blank line).
    let line_of = |r: &csv::StringRecord| {
        let start = r.position().map_or(0, |p| p.byte() as usize);
        let rest = whole[start..].trim_start_matches(['\r', '\n']);
        &rest[..rest.find('\n').unwrap_or(rest.len())]
    };
    let mut out = String::with_capacity(text.len());
    out.push_str(line_of(&header).trim_end_matches('\r'));
    out.push('\n');
    for record in records {
        let record = record.map_err(|e| input_error!("{}: {e}", path.display()))?;
        let field = record.get(at).unwrap_or("");
        let value: f64 = field.parse().map_err(|_| {
            input_error!(
                "{}: line {}: {column} is {field:?}, not a number",
                path.display(),
                record.position().map_or(0, |p| p.line())
            )
        })?;
        if value <= max {
            out.push_str(line_of(&record).trim_end_matches('\r'));
            out.push('\n');
        }
    }
    write_atomic(path, out.as_bytes())
        .map_err(|e| input_error!("cannot rewrite {}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_standard_error() {
        let (m, se) = mean_se(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(m, 2.5);
        assert!((se - (5.0f64 / 3.0 / 4.0).sqrt()).abs() < 1e-15);
        assert_eq!(mean_se(&[7.0]), (7.0, 0.0));
        let (m, se) = mean_se(&[]);
        assert!(m.is_nan() && se.is_nan());
    }

    fn dir(name: &str) -> RunDir {
        let d = std::env::temp_dir().join(format!("mlrl-rundir-{}-{name}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        RunDir::new(d)
    }

    #[test]
    fn keep_rows_upto_drops_the_rows_past_a_checkpoint() {
        let d = dir("keep-rows");
        let path = d.file("m.csv");
        fs::write(&path, "iteration,env_steps\n1,100\n2,200\n3,300\n").unwrap();
        keep_rows_upto(&path, "iteration", 2.0).unwrap();
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            "iteration,env_steps\n1,100\n2,200\n"
        );
        let err = keep_rows_upto(&path, "steps", 2.0).unwrap_err();
        assert!(err.to_string().contains("no column \"steps\""), "{err}");
        fs::write(&path, "iteration,env_steps\n1,100\n2,200\n1").unwrap();
        keep_rows_upto(&path, "iteration", 5.0).unwrap();
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            "iteration,env_steps\n1,100\n2,200\n",
            "a row cut short is dropped"
        );
        fs::write(&path, "iteration,env_steps\r\n1,100\r\n\n2,200\n3,300\n").unwrap();
        keep_rows_upto(&path, "env_steps", 200.0).unwrap();
        assert_eq!(
            fs::read_to_string(&path).unwrap(),
            "iteration,env_steps\n1,100\n2,200\n",
            "blank lines and CRLF endings are read as the csv crate reads them"
        );
        fs::write(&path, "iteration\n1\nx\n").unwrap();
        let err = keep_rows_upto(&path, "iteration", 2.0).unwrap_err();
        assert!(
            err.to_string().contains("line 3: iteration is \"x\""),
            "{err}"
        );
        keep_rows_upto(&d.file("absent.csv"), "iteration", 1.0).unwrap();
        assert!(!d.file("absent.csv").exists());
    }

    #[test]
    fn status_round_trips_and_absent_is_none() {
        let run = dir("status");
        assert_eq!(run.status().unwrap(), None);
        assert!(!run.is_done());
        let s = Status {
            state: State::Done,
            started_unix: 5,
            finished_unix: Some(9),
            error: None,
            attempt: 2,
        };
        run.write_status(&s).unwrap();
        assert_eq!(run.status().unwrap(), Some(s));
        assert!(run.is_done());
        fs::write(run.file(STATUS), "{\"state\": \"sleeping\"}").unwrap();
        let err = run.status().unwrap_err().0;
        assert!(
            err.contains("status.json") && err.contains("sleeping"),
            "{err}"
        );
    }

    #[test]
    fn eval_rows_append_and_read_back_exactly() {
        let run = dir("eval");
        assert!(run.eval_rows().unwrap().is_empty());
        let rows = [
            EvalRow {
                env_steps: 0,
                episodes: 10,
                return_mean: 0.1 + 0.2,
                return_se: 1e-300,
            },
            EvalRow {
                env_steps: 100_000,
                episodes: 10,
                return_mean: 812.5,
                return_se: 3.25,
            },
        ];
        for r in &rows {
            run.append_eval(r).unwrap();
        }
        assert_eq!(run.eval_rows().unwrap(), rows);
        run.reset_eval().unwrap();
        assert!(run.eval_rows().unwrap().is_empty());
    }

    #[test]
    fn bad_eval_files_name_file_and_line() {
        let p = Path::new("x/eval.csv");
        let err = parse_eval("steps,ret\n", p).unwrap_err().0;
        assert!(
            err.contains("x/eval.csv") && err.contains("line 1"),
            "{err}"
        );
        let text = format!("{EVAL_HEADER}\n0,10,1.5,0.1\n10,ten,1.5,0.1\n");
        let err = parse_eval(&text, p).unwrap_err().0;
        assert!(err.contains("line 3") && err.contains("episodes"), "{err}");
        let text = format!("{EVAL_HEADER}\n0,10,NaN,0.1\n");
        assert!(parse_eval(&text, p).unwrap_err().0.contains("finite"));
        let text = format!("{EVAL_HEADER}\n\n 5 , 10,1.5 ,0.25\n\n7,10,2.5\n");
        let err = parse_eval(&text, p).unwrap_err().0;
        assert!(err.contains("line 5") && err.contains("3 fields"), "{err}");
        let text = format!("{EVAL_HEADER}\n\n 5 , 10,1.5 ,0.25\n");
        let want = EvalRow {
            env_steps: 5,
            episodes: 10,
            return_mean: 1.5,
            return_se: 0.25,
        };
        assert_eq!(parse_eval(&text, p).unwrap(), [want]);
    }
}
