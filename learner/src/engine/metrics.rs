//! `metrics.csv` (one row per PPO iteration) and the progress line on stderr.
//!
//! Columns are fixed when the file is created: the engine's own, then the
//! named terms of the losses (RbRL-KL's `kl_class_i`, ...). Time columns
//! (`wall_s`, `sps`, `collect_s`, `update_s`, `eval_s`) are the only ones that
//! differ between two runs of one config and seed ([`TIME_COLUMNS`]).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;
use std::time::Duration;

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

/// Columns that measure time, not the run's numbers.
pub const TIME_COLUMNS: [&str; 6] = [
    "wall_s",
    "sps",
    "collect_s",
    "update_s",
    "eval_s",
    "checkpoint_s",
];

/// Appends rows to `metrics.csv`.
pub struct MetricsWriter {
    file: std::fs::File,
    columns: Vec<String>,
}

impl MetricsWriter {
    /// Creates (truncates) the file with `BASE_COLUMNS` then `extra`.
    pub fn create(path: &Path, extra: &[String]) -> std::io::Result<MetricsWriter> {
        let columns: Vec<String> = BASE_COLUMNS
            .iter()
            .map(|s| s.to_string())
            .chain(extra.iter().cloned())
            .collect();
        let mut file = std::fs::File::create(path)?;
        writeln!(file, "{}", columns.join(","))?;
        Ok(MetricsWriter { file, columns })
    }

    /// One row; a column without a value (or a NaN) is left empty.
    /// Goes on with the `metrics.csv` of an interrupted attempt: keeps its
    /// rows up to `iteration` (those of the checkpoint being resumed),
    /// drops the later ones, and appends. The header must be the one
    /// [`MetricsWriter::create`] would write.
    pub fn resume(path: &Path, extra: &[String], iteration: u64) -> anyhow::Result<MetricsWriter> {
        let columns: Vec<String> = BASE_COLUMNS
            .iter()
            .map(|s| s.to_string())
            .chain(extra.iter().cloned())
            .collect();
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
        let header = text.lines().next().unwrap_or("");
        anyhow::ensure!(
            header == columns.join(","),
            "{}: its header is {header:?}, expected {:?} (a run of another version or config)",
            path.display(),
            columns.join(",")
        );
        mlrl_shared::run_dir::keep_rows_upto(path, "iteration", iteration as f64)?;
        let file = std::fs::OpenOptions::new().append(true).open(path)?;
        Ok(MetricsWriter { file, columns })
    }

    pub fn write(&mut self, row: &BTreeMap<String, f64>) -> std::io::Result<()> {
        let cells: Vec<String> = self
            .columns
            .iter()
            .map(|c| match row.get(c) {
                Some(v) if v.is_finite() => format_value(*v),
                _ => String::new(),
            })
            .collect();
        writeln!(self.file, "{}", cells.join(","))?;
        self.file.flush()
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
}
