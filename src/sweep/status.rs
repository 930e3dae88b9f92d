//! Where a sweep's runs stand, read from their `status.json`: the counts of
//! `mlrl sweep status`, the executors' progress line and its ETA.
//!
//! `running` on disk means a run is being trained or was killed mid-way (the
//! two look the same from its directory); executors rerun such runs.

use mlrl_shared::run_dir::{Manifest, State};
use std::path::Path;

/// One run as its directory says.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// No status.json: never started.
    Pending,
    Running,
    /// Done, with how long the attempt took (seconds) if the status says.
    Done(Option<u64>),
    /// Failed (or a status.json that does not read), with why.
    Failed(String),
}

/// Every run's state, in manifest order.
pub fn survey(sweep_dir: &Path, manifest: &Manifest) -> Vec<RunState> {
    manifest
        .runs
        .iter()
        .map(|r| match r.run_dir(sweep_dir).status() {
            Ok(None) => RunState::Pending,
            Ok(Some(s)) => match s.state {
                State::Running | State::Interrupted => RunState::Running,
                State::Done => {
                    RunState::Done(s.finished_unix.map(|f| f.saturating_sub(s.started_unix)))
                }
                State::Failed => RunState::Failed(s.error.unwrap_or_default()),
            },
            Err(e) => RunState::Failed(e.0),
        })
        .collect()
}

/// Runs by state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counts {
    pub done: usize,
    pub running: usize,
    pub failed: usize,
    pub pending: usize,
}

impl Counts {
    pub fn of(states: &[RunState]) -> Counts {
        let mut c = Counts::default();
        for s in states {
            match s {
                RunState::Pending => c.pending += 1,
                RunState::Running => c.running += 1,
                RunState::Done(_) => c.done += 1,
                RunState::Failed(_) => c.failed += 1,
            }
        }
        c
    }

    pub fn total(&self) -> usize {
        self.done + self.running + self.failed + self.pending
    }
}

impl std::fmt::Display for Counts {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{}/{} done, {} running, {} failed, {} pending",
            self.done,
            self.total(),
            self.running,
            self.failed,
            self.pending
        )
    }
}

/// The mean of finished runs' durations in seconds, if any finished.
pub fn mean_duration(durations: &[f64]) -> Option<f64> {
    if durations.is_empty() {
        None
    } else {
        Some(durations.iter().sum::<f64>() / durations.len() as f64)
    }
}

/// Seconds until the sweep ends, from the mean duration of finished runs:
/// each pending run takes the mean, each running one the mean less what it
/// has run (at least nothing), spread over `jobs` slots. `None` before any
/// run has finished.
pub fn eta_secs(
    mean: Option<f64>,
    pending: usize,
    running_elapsed: &[f64],
    jobs: usize,
) -> Option<f64> {
    let mean = mean?;
    let left: f64 = pending as f64 * mean
        + running_elapsed
            .iter()
            .map(|e| (mean - e).max(0.0))
            .sum::<f64>();
    Some(left / jobs.max(1) as f64)
}

/// `45 s`, `3 m 05 s`, `2 h 10 m`, `3 d 4 h`.
pub fn format_secs(secs: f64) -> String {
    let s = secs.max(0.0).round() as u64;
    match s {
        0..=59 => format!("{s} s"),
        60..=3599 => format!("{} m {:02} s", s / 60, s % 60),
        3600..=86_399 => format!("{} h {:02} m", s / 3600, s % 3600 / 60),
        _ => format!("{} d {} h", s / 86_400, s % 86_400 / 3600),
    }
}

/// The report of `mlrl sweep status`: counts, then the runs that failed or
/// are marked running, by name.
pub fn report(sweep_dir: &Path, manifest: &Manifest) -> String {
    let states = survey(sweep_dir, manifest);
    let counts = Counts::of(&states);
    let mut text = format!(
        "sweep {} ({}): {counts}\n",
        manifest.sweep,
        sweep_dir.display()
    );
    let durations: Vec<f64> = states
        .iter()
        .filter_map(|s| match s {
            RunState::Done(Some(d)) => Some(*d as f64),
            _ => None,
        })
        .collect();
    let left = counts.pending + counts.running + counts.failed;
    if let (Some(mean), true) = (mean_duration(&durations), left > 0) {
        text.push_str(&format!(
            "mean run time {}; the {left} left take about {} at one run at a time\n",
            format_secs(mean),
            format_secs(mean * left as f64)
        ));
    }
    for (r, s) in manifest.runs.iter().zip(&states) {
        match s {
            RunState::Failed(why) => {
                let why = why.lines().next().unwrap_or("");
                text.push_str(&format!("failed   {} ({}/log.txt): {why}\n", r.name, r.dir));
            }
            RunState::Running => {
                text.push_str(&format!(
                    "running  {} (or interrupted; it reruns)\n",
                    r.name
                ));
            }
            _ => {}
        }
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eta_is_the_mean_times_what_is_left_over_the_slots() {
        assert_eq!(eta_secs(None, 5, &[], 1), None);
        assert_eq!(eta_secs(Some(10.0), 5, &[], 1), Some(50.0));
        assert_eq!(eta_secs(Some(10.0), 5, &[], 2), Some(25.0));
        // A running run counts its remainder; one past the mean counts nothing.
        assert_eq!(eta_secs(Some(10.0), 1, &[4.0, 30.0], 1), Some(16.0));
        assert_eq!(mean_duration(&[]), None);
        assert_eq!(mean_duration(&[2.0, 4.0]), Some(3.0));
    }

    #[test]
    fn durations_read_well() {
        assert_eq!(format_secs(0.4), "0 s");
        assert_eq!(format_secs(59.0), "59 s");
        assert_eq!(format_secs(185.0), "3 m 05 s");
        assert_eq!(format_secs(7800.0), "2 h 10 m");
        assert_eq!(format_secs(3.0 * 86_400.0 + 4.0 * 3600.0), "3 d 4 h");
    }

    #[test]
    fn counts_add_up() {
        let states = [
            RunState::Pending,
            RunState::Done(Some(3)),
            RunState::Done(None),
            RunState::Failed("x".into()),
            RunState::Running,
        ];
        let c = Counts::of(&states);
        assert_eq!(
            (c.done, c.running, c.failed, c.pending, c.total()),
            (2, 1, 1, 1, 5)
        );
        assert_eq!(c.to_string(), "2/5 done, 1 running, 1 failed, 1 pending");
    }
}
