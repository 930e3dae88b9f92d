//! `metrics.csv` (one row per PPO iteration) and the progress line on stderr.
//!
//! Columns are fixed when the file is created: the engine's own, then the
//! named terms of the losses (RbRL-KL's `kl_class_i`, ...). Time columns
//! (`wall_s`, `sps`, `collect_s`, `update_s`, `eval_s`) are the only ones that
//! differ between two runs of one config and seed ([`TIME_COLUMNS`]).
//!
//! Each row also goes to the run's TensorBoard event file (`tb/`, see
//! [`super::tensorboard`]): every value of the row at step `env_steps`,
//! under SB3's tag where SB3 has the quantity and in its namespaces
//! otherwise ([`tb_tag`]: `rollout/ep_rew_mean`, `train/approx_kl`,
//! `time/fps`, ..., and ours under `rating/` and `kl/`); with it, the
//! `eval.csv` rows written since the last row (`eval/mean_reward` and
//! `eval/mean_reward_se`, at their own `env_steps`), so the evaluation at 0
//! steps arrives with the first row. The row's `eval_return` is that same
//! number and is not written twice.

use super::tensorboard::{EventWriter, TB_DIR};
use mlrl_shared::run_dir::RunDir;
use std::collections::BTreeMap;
use std::path::Path;
use std::time::Duration;

/// Every record of a CSV text (the header first), through the `csv` crate;
/// `path` names the file in errors.
fn csv_records(text: &str, path: &Path) -> anyhow::Result<Vec<csv::StringRecord>> {
    csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(text.as_bytes())
        .records()
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// The columns every run writes, in order.
pub const BASE_COLUMNS: [&str; 19] = [
    "iteration",
    "env_steps",
    "wall_s",
    "sps",
    "collect_s",
    "update_s",
    "eval_s",
    "checkpoint_s",
    "train_return",
    "eval_return",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "clip_fraction",
    "explained_variance",
    "learning_rate",
    "clip_range",
    "std",
];

/// The TensorBoard tag of a `metrics.csv` column: SB3's name where SB3 logs
/// the quantity (`rollout/ep_rew_mean`, `train/approx_kl`, `time/fps`, ...),
/// else the column under the namespace SB3 would use (`train/`, `time/`),
/// `rating/` for the rating runs' columns and `kl/` for RbRL-KL's; `None`
/// for `eval_return`, which the `eval.csv` rows bring as `eval/mean_reward`.
pub fn tb_tag(column: &str) -> Option<String> {
    let sb3 = match column {
        "eval_return" => return None,
        "iteration" => "time/iterations",
        "env_steps" => "time/total_timesteps",
        "wall_s" => "time/time_elapsed",
        "sps" => "time/fps",
        "train_return" => "rollout/ep_rew_mean",
        "policy_loss" => "train/policy_gradient_loss",
        _ => "",
    };
    if !sb3.is_empty() {
        return Some(sb3.to_string());
    }
    Some(if let Some(rest) = column.strip_prefix("kl_") {
        format!("kl/{rest}")
    } else if column == "ratings" || column == "rounds" || column.starts_with("reward_") {
        format!("rating/{column}")
    } else if TIME_COLUMNS.contains(&column) {
        format!("time/{column}")
    } else {
        format!("train/{column}")
    })
}

/// The tags of `eval.csv`'s `return_mean` and `return_se` (SB3's EvalCallback
/// logs the first as `eval/mean_reward`).
pub const EVAL_TAGS: [&str; 2] = ["eval/mean_reward", "eval/mean_reward_se"];

/// Columns that measure time, not the run's numbers.
pub const TIME_COLUMNS: [&str; 6] = [
    "wall_s",
    "sps",
    "collect_s",
    "update_s",
    "eval_s",
    "checkpoint_s",
];

/// Appends rows to `metrics.csv` and to the run's TensorBoard event file,
/// and shows the progress ([`MetricsWriter::progress`]).
pub struct MetricsWriter {
    file: csv::Writer<std::fs::File>,
    progress: Option<Progress>,
    columns: Vec<String>,
    tb: EventWriter,
    /// The run directory (metrics.csv's folder), for `eval.csv`.
    run: RunDir,
    /// `eval.csv` rows already in TensorBoard, and the file's length then.
    evals_logged: usize,
    eval_len: u64,
}

impl MetricsWriter {
    /// Creates (truncates) the file with `BASE_COLUMNS` then `extra`, and a new
    /// event file in `tb/` beside it. `eval.csv` rows already there are taken
    /// as logged (an earlier attempt's).
    pub fn create(path: &Path, extra: &[String]) -> std::io::Result<MetricsWriter> {
        let columns: Vec<String> = BASE_COLUMNS
            .iter()
            .map(|s| s.to_string())
            .chain(extra.iter().cloned())
            .collect();
        let mut file = csv::Writer::from_path(path)?;
        file.write_record(&columns)?;
        file.flush()?;
        let run = RunDir::new(path.parent().unwrap_or(Path::new(".")));
        let tb = EventWriter::create(&run.file(TB_DIR))?;
        let mut w = MetricsWriter {
            file,
            progress: None,
            columns,
            tb,
            run,
            evals_logged: 0,
            eval_len: 0,
        };
        w.evals_logged = w.new_evals()?.len();
        Ok(w)
    }

    /// `eval.csv`'s rows after the first `evals_logged` (none if its length is
    /// unchanged since the last look).
    fn new_evals(&mut self) -> std::io::Result<Vec<mlrl_shared::run_dir::EvalRow>> {
        let path = self.run.file(mlrl_shared::run_dir::EVAL);
        let len = std::fs::metadata(&path).map_or(0, |m| m.len());
        if len == self.eval_len {
            return Ok(Vec::new());
        }
        self.eval_len = len;
        let rows = self
            .run
            .eval_rows()
            .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidData, e.to_string()))?;
        Ok(rows.into_iter().skip(self.evals_logged).collect())
    }

    /// Goes on with the `metrics.csv` of an interrupted attempt: keeps its
    /// rows up to `iteration` (those of the checkpoint being resumed),
    /// drops the later ones, and appends. The header must be the one
    /// [`MetricsWriter::create`] would write. `tb/` is written anew from the
    /// rows kept (and `eval.csv`, already cut back to the checkpoint), so that
    /// TensorBoard shows no point of the attempt past its checkpoint.
    pub fn resume(path: &Path, extra: &[String], iteration: u64) -> anyhow::Result<MetricsWriter> {
        let columns: Vec<String> = BASE_COLUMNS
            .iter()
            .map(|s| s.to_string())
            .chain(extra.iter().cloned())
            .collect();
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let header = csv_records(&text, path)?
            .into_iter()
            .next()
            .unwrap_or_default();
        anyhow::ensure!(
            header.iter().eq(columns.iter()),
            "{}: its header is {:?}, expected {:?} (a run of another version or config)",
            path.display(),
            header.iter().collect::<Vec<_>>().join(","),
            columns.join(",")
        );
        mlrl_shared::run_dir::keep_rows_upto(path, "iteration", iteration as f64)?;
        let kept = csv_records(&std::fs::read_to_string(path)?, path)?;
        let file = csv::Writer::from_writer(std::fs::OpenOptions::new().append(true).open(path)?);
        let run = RunDir::new(path.parent().unwrap_or(Path::new(".")));
        match std::fs::remove_dir_all(run.file(TB_DIR)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e.into()),
            _ => {}
        }
        let tb = EventWriter::create(&run.file(TB_DIR))?;
        let mut w = MetricsWriter {
            file,
            progress: None,
            columns,
            tb,
            run,
            evals_logged: 0,
            eval_len: u64::MAX,
        };
        for record in kept.iter().skip(1) {
            let row: BTreeMap<String, f64> = w
                .columns
                .iter()
                .zip(record.iter())
                .filter_map(|(c, v)| v.parse().ok().map(|v: f64| (c.clone(), v)))
                .collect();
            w.log_to_tensorboard(&row)?;
        }
        Ok(w)
    }

    /// One row; a column without a value (or a NaN) is left empty.
    pub fn write(&mut self, row: &BTreeMap<String, f64>) -> std::io::Result<()> {
        let cells: Vec<String> = self
            .columns
            .iter()
            .map(|c| match row.get(c) {
                Some(v) if v.is_finite() => format_value(*v),
                _ => String::new(),
            })
            .collect();
        self.file.write_record(&cells)?;
        self.file.flush()?;
        self.log_to_tensorboard(row)
    }

    /// The row's values and the new `eval.csv` rows, to `tb/`.
    fn log_to_tensorboard(&mut self, row: &BTreeMap<String, f64>) -> std::io::Result<()> {
        for eval in self.new_evals()? {
            self.tb.scalars(
                eval.env_steps as i64,
                [
                    (EVAL_TAGS[0], eval.return_mean),
                    (EVAL_TAGS[1], eval.return_se),
                ],
            )?;
            self.evals_logged += 1;
        }
        let step = row.get("env_steps").copied().unwrap_or(0.0) as i64;
        let values: Vec<(String, f64)> = self
            .columns
            .iter()
            .filter_map(|c| Some((tb_tag(c)?, *row.get(c)?)))
            .collect();
        self.tb
            .scalars(step, values.iter().map(|(t, v)| (t.as_str(), *v)))
    }

    /// Shows a row's progress towards `total` env steps on stderr: on a
    /// terminal an `indicatif` bar (steps, steps/s, the last train and eval
    /// return, ETA); otherwise (a log, a test) one plain line per row,
    /// `mlrl-learner: 4096/200000 steps  2311 steps/s  train return 23.1  eval 40.2  ETA 1m24s`.
    pub fn progress(&mut self, total: u64, row: &BTreeMap<String, f64>) {
        let get = |c: &str| row.get(c).copied().unwrap_or(f64::NAN);
        let (env_steps, sps) = (get("env_steps") as u64, get("sps"));
        let (train, eval) = (get("train_return"), get("eval_return"));
        let left = total.saturating_sub(env_steps) as f64 / sps.max(1e-9);
        let eta = eta(Duration::from_secs_f64(left));
        let p = self.progress.get_or_insert_with(|| Progress::new(total));
        match &p.bar {
            Some(bar) => {
                if eval.is_finite() {
                    p.last_eval = eval;
                }
                bar.set_position(env_steps);
                bar.set_message(format!(
                    "{sps:.0} steps/s  train return {train:.1}{}  ETA {eta}",
                    if p.last_eval.is_finite() {
                        format!("  eval {:.1}", p.last_eval)
                    } else {
                        String::new()
                    },
                ));
            }
            None => tracing::info!(
                "mlrl-learner: {env_steps}/{total} steps  {sps:.0} steps/s  train return {train:.1}{}  ETA {eta}",
                if eval.is_finite() { format!("  eval {eval:.1}") } else { String::new() },
            ),
        }
    }
}

/// The learner's progress bar, when stderr is a terminal.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    last_eval: f64,
}

impl Progress {
    fn new(total: u64) -> Progress {
        use std::io::IsTerminal;
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(total);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "mlrl-learner [{bar:30}] {pos}/{len} steps  {msg}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            bar
        });
        Progress {
            bar,
            last_eval: f64::NAN,
        }
    }
}

/// The bar stays on the screen, full or where an interruption left it.
impl Drop for Progress {
    fn drop(&mut self) {
        if let Some(bar) = &self.bar {
            bar.abandon();
        }
    }
}

/// Integers as integers, other numbers in Rust's shortest round-trip form.
fn format_value(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v}")
    }
}

/// `1h02m`, `3m05s`, `12s`.
pub fn eta(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mlrl_shared::run_dir::EvalRow;

    #[test]
    fn rows_follow_the_header_and_leave_gaps_empty() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        let mut w = MetricsWriter::create(&path, &["kl_term".into()]).unwrap();
        let mut row = BTreeMap::new();
        row.insert("iteration".to_string(), 3.0);
        row.insert("policy_loss".to_string(), -0.25);
        row.insert("eval_return".to_string(), f64::NAN);
        row.insert("kl_term".to_string(), 1.5);
        w.write(&row).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0].split(',').count(), BASE_COLUMNS.len() + 1);
        let cells: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(cells.len(), BASE_COLUMNS.len() + 1);
        assert_eq!(cells[0], "3");
        assert_eq!(cells[9], "", "NaN eval_return is empty");
        assert_eq!(cells[10], "-0.25");
        assert_eq!(cells[19], "1.5");
        assert_eq!(eta(Duration::from_secs(3725)), "1h02m");
        assert_eq!(eta(Duration::from_secs(185)), "3m05s");
    }

    #[test]
    fn tensorboard_tags_are_sb3s_where_sb3_has_the_quantity() {
        let tag = |c: &str| tb_tag(c).unwrap();
        assert_eq!(tag("train_return"), "rollout/ep_rew_mean");
        assert_eq!(tag("approx_kl"), "train/approx_kl");
        assert_eq!(tag("clip_fraction"), "train/clip_fraction");
        assert_eq!(tag("policy_loss"), "train/policy_gradient_loss");
        assert_eq!(tag("value_loss"), "train/value_loss");
        assert_eq!(tag("explained_variance"), "train/explained_variance");
        assert_eq!(tag("sps"), "time/fps");
        assert_eq!(tag("env_steps"), "time/total_timesteps");
        assert_eq!(tag("update_s"), "time/update_s");
        assert_eq!(tag("reward_corr"), "rating/reward_corr");
        assert_eq!(tag("ratings"), "rating/ratings");
        assert_eq!(tag("kl_class_0"), "kl/class_0");
        assert_eq!(tag("kl_active"), "kl/active");
        assert_eq!(tb_tag("eval_return"), None);
        assert_eq!(EVAL_TAGS[0], "eval/mean_reward");
        // Every base column has a namespace.
        for c in BASE_COLUMNS.iter().filter(|&&c| c != "eval_return") {
            assert!(tag(c).contains('/'), "{c}");
        }
    }

    /// The venv's python (tensorboard 2.21.0), as the integration tests find it.
    fn python() -> std::path::PathBuf {
        let venv = std::env::var("MLRL_VENV")
            .ok()
            .or(option_env!("MLRL_VENV").map(str::to_string))
            .unwrap_or_else(|| concat!(env!("CARGO_MANIFEST_DIR"), "/../.deps/venv").into());
        std::path::Path::new(&venv).join("bin/python")
    }

    fn check_tensorboard(run: &Path) -> std::process::Output {
        std::process::Command::new(python())
            .arg(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/check_tensorboard.py"
            ))
            .arg(run)
            .output()
            .expect("start the venv's python")
    }

    #[test]
    fn tensorboard_reads_back_the_rows_and_evaluations() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::new(dir.path());
        run.reset_eval().unwrap();
        let eval = |env_steps, return_mean, return_se| EvalRow {
            env_steps,
            episodes: 3,
            return_mean,
            return_se,
        };
        // The engine's order: evaluation at 0, metrics created, rows with
        // evaluations between them.
        let mut w = MetricsWriter::create(&run.file("metrics.csv"), &["kl_term".into()]).unwrap();
        run.append_eval(&eval(0, 12.25, 0.5)).unwrap();
        for it in 1..=4u64 {
            let mut row = BTreeMap::new();
            row.insert("iteration".to_string(), it as f64);
            row.insert("env_steps".to_string(), (it * 2048) as f64);
            row.insert("wall_s".to_string(), 0.37 * it as f64);
            row.insert("policy_loss".to_string(), -0.1 / it as f64);
            row.insert("std".to_string(), 0.0);
            // kl_term in two rows only, eval_return NaN except at evaluations.
            if it % 2 == 0 {
                row.insert("kl_term".to_string(), 1e-7 * it as f64);
                run.append_eval(&eval(it * 2048, 100.0 * it as f64 + 0.1, 3.0))
                    .unwrap();
                row.insert("eval_return".to_string(), 100.0 * it as f64 + 0.1);
            } else {
                row.insert("eval_return".to_string(), f64::NAN);
            }
            w.write(&row).unwrap();
        }
        let out = check_tensorboard(dir.path());
        assert!(
            out.status.success(),
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        // 7 columns with values, eval_return not a tag, and the two eval
        // tags; 1 + 4 + 3 events.
        assert_eq!(
            String::from_utf8_lossy(&out.stdout).trim(),
            "ok: 8 tags, 4 metrics rows, 8 events"
        );

        // The check can fail: one value changed in metrics.csv.
        let path = run.file("metrics.csv");
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::write(&path, text.replacen("-0.05,", "-0.0501,", 1)).unwrap();
        let out = check_tensorboard(dir.path());
        assert!(!out.status.success());
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("tag train/policy_gradient_loss"),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}
