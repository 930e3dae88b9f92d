//! The local executor: a sweep's unfinished runs as child processes on this
//! machine, at most `jobs` at once, in manifest order, with progress on
//! stderr (a bar on a terminal, lines in a log).
//!
//! Runs whose status is `done` are skipped; `running` (interrupted) and
//! `failed` ones run again as `mlrl train --run-dir`, which resumes from
//! the run's last checkpoint where it has one (and starts afresh where it
//! has none). A stop signal kills the runs in flight and leaves them
//! `running`, so the next invocation resumes them.
//!
//! One local executor per sweep directory at a time: it holds an exclusive
//! lock on `SWEEP_DIR/.lock` ([`lock`]), so a second one on the same
//! directory stops at once instead of training the same runs twice.
//!
//! How many at once: each run takes about `actors.processes` cores (its
//! actors; the learner shares them), so `jobs × actors.processes` should not
//! exceed the machine's cores. The default is 1, since the task configs
//! already use two actor processes, both cores of a 2-core laptop.

use super::child::{self, Outcome};
use super::some;
use super::status::{eta_secs, format_secs, mean_duration, survey, Counts, RunState};
use mlrl_shared::run_dir::Manifest;
use std::collections::VecDeque;
use std::fs;
use std::io::{IsTerminal, Write};
use std::os::unix::io::AsRawFd;
use std::path::Path;
use std::process::Child;
use std::time::{Duration, Instant};

/// How long a stopped run gets between SIGINT and SIGKILL: the learner
/// checkpoints once the update in flight ends, which at the paper's settings
/// on 2 shared cores takes up to ~30 s (walker-walk; a reward fit longer), and
/// 5 s lost every iteration since the last evaluation's checkpoint (issue 11
/// note). A second stop signal kills at once.
const GRACE: Duration = Duration::from_secs(120);

/// How a local sweep ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Finish {
    /// Every run is done.
    Done,
    /// These runs failed (name, why); the others are done.
    Failed(Vec<(String, String)>),
    /// Stopped by this signal; unfinished runs rerun next time.
    Stopped(i32),
}

/// The lock file in the sweep directory.
pub const LOCK: &str = ".lock";

/// Takes the sweep directory's lock (creating the directory if needed); it is
/// held until the returned file is dropped or the process ends. Another
/// process holding it is an error.
pub fn lock(sweep_dir: &Path) -> anyhow::Result<fs::File> {
    fs::create_dir_all(sweep_dir)?;
    let path = sweep_dir.join(LOCK);
    let file = fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| anyhow::anyhow!("opening {}: {e}", path.display()))?;
    // SAFETY: flock(2) on a descriptor this function owns; no memory is involved.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc != 0 {
        anyhow::bail!(
            "another `mlrl sweep` is running the sweep in {} (it holds {}): wait for it or stop it",
            sweep_dir.display(),
            path.display()
        );
    }
    Ok(file)
}

/// A run in flight.
struct Slot {
    index: usize,
    child: Child,
    started: Instant,
}

/// Runs every unfinished run of the sweep in `sweep_dir`, `jobs` at a time,
/// each as `exe train --run-dir RUN`.
pub fn run(
    exe: &Path,
    sweep_dir: &Path,
    manifest: &Manifest,
    jobs: usize,
) -> anyhow::Result<Finish> {
    let jobs = jobs.max(1);
    let states = survey(sweep_dir, manifest);
    let name_of = |i: usize| manifest.runs[i].name.as_str();
    let mut durations: Vec<f64> = Vec::new();
    let (mut interrupted, mut failed_before) = (Vec::new(), Vec::new());
    let mut queue = VecDeque::new();
    let mut done = 0;
    for (i, s) in states.iter().enumerate() {
        match s {
            RunState::Done(d) => {
                done += 1;
                durations.extend(d.map(|d| d as f64));
            }
            RunState::Running => interrupted.push(name_of(i)),
            RunState::Failed(_) => failed_before.push(name_of(i)),
            RunState::Pending => {}
        }
        if !matches!(s, RunState::Done(_)) {
            queue.push_back(i);
        }
    }

    let mut progress = Progress::new(&manifest.sweep, manifest.runs.len());
    progress.event(&format!(
        "sweep {} ({}): {} runs, {done} done (skipped), {} to run, {jobs} at a time",
        manifest.sweep,
        sweep_dir.display(),
        manifest.runs.len(),
        queue.len()
    ));
    if !interrupted.is_empty() {
        progress.event(&format!(
            "rerunning {} found running (interrupted; each resumes from its last checkpoint, if any): {}",
            interrupted.len(),
            some(&interrupted)
        ));
    }
    if !failed_before.is_empty() {
        progress.event(&format!(
            "rerunning {} that failed before: {}",
            failed_before.len(),
            some(&failed_before)
        ));
    }

    child::catch_stop_signals();
    let began = Instant::now();
    let mut running: Vec<Slot> = Vec::new();
    let mut failed: Vec<(String, String)> = Vec::new();
    loop {
        if let Some(signal) = child::stop_signal() {
            let names: Vec<&str> = running.iter().map(|s| name_of(s.index)).collect();
            progress.event(&format!(
                "{}: stopping {} runs ({}) — each checkpoints when its iteration ends (up to {} s; \
                 a second Ctrl-C kills them now); their status stays running, so they rerun next time",
                child::signal_name(signal),
                running.len(),
                some(&names),
                GRACE.as_secs()
            ));
            let mut children: Vec<&mut Child> = running.iter_mut().map(|s| &mut s.child).collect();
            child::stop(&mut children, GRACE);
            return Ok(Finish::Stopped(signal));
        }

        let mut i = 0;
        while i < running.len() {
            let Some(exit) = running[i].child.try_wait()? else {
                i += 1;
                continue;
            };
            let slot = running.swap_remove(i);
            let r = &manifest.runs[slot.index];
            let took = slot.started.elapsed().as_secs_f64();
            match child::settle(&r.run_dir(sweep_dir), exit) {
                Outcome::Done => {
                    done += 1;
                    durations.push(took);
                    progress.event(&format!("done    {} in {}", r.name, format_secs(took)));
                }
                Outcome::Failed(why) => {
                    let why = why.lines().next().unwrap_or("").to_string();
                    progress.event(&format!("FAILED  {} ({}/log.txt): {why}", r.name, r.dir));
                    failed.push((r.name.clone(), why));
                }
            }
        }

        while running.len() < jobs {
            let Some(index) = queue.pop_front() else {
                break;
            };
            let r = &manifest.runs[index];
            match child::start(exe, &r.run_dir(sweep_dir), &r.name) {
                Ok(child) => {
                    progress.event(&format!("start   {}", r.name));
                    running.push(Slot {
                        index,
                        child,
                        started: Instant::now(),
                    });
                }
                Err(e) => {
                    progress.event(&format!("FAILED  {}: {e:#}", r.name));
                    failed.push((r.name.clone(), format!("{e:#}")));
                }
            }
        }

        let counts = Counts {
            done,
            running: running.len(),
            failed: failed.len(),
            pending: queue.len(),
        };
        let elapsed: Vec<f64> = running
            .iter()
            .map(|s| s.started.elapsed().as_secs_f64())
            .collect();
        let mean = mean_duration(&durations);
        let eta = match (mean, eta_secs(mean, queue.len(), &elapsed, jobs)) {
            (Some(mean), Some(eta)) => {
                format!("; {}/run, ETA {}", format_secs(mean), format_secs(eta))
            }
            _ => String::new(),
        };
        progress.set_line(counts, eta);
        if running.is_empty() && queue.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }

    progress.finish(&format!(
        "sweep {}: {done}/{} done, {} failed, in {}",
        manifest.sweep,
        manifest.runs.len(),
        failed.len(),
        format_secs(began.elapsed().as_secs_f64())
    ));
    Ok(if failed.is_empty() {
        Finish::Done
    } else {
        Finish::Failed(failed)
    })
}

/// The progress display on stderr. On a terminal: an `indicatif` bar of runs
/// done out of all, with the counts and the ETA beside it, events printed
/// above it. Otherwise (a log file): events and, when they change, the
/// counts, each on its own line.
struct Progress {
    bar: Option<indicatif::ProgressBar>,
    sweep: String,
    counts: Option<Counts>,
}

impl Progress {
    fn new(sweep: &str, runs: usize) -> Progress {
        let bar = std::io::stderr().is_terminal().then(|| {
            let bar = indicatif::ProgressBar::new(runs as u64);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "sweep {prefix} [{bar:30}] {pos}/{len} runs  {msg}",
                )
                .expect("a valid template")
                .progress_chars("=> "),
            );
            bar.set_prefix(sweep.to_string());
            bar
        });
        Progress {
            bar,
            sweep: sweep.to_string(),
            counts: None,
        }
    }

    fn event(&mut self, text: &str) {
        match &self.bar {
            Some(bar) => bar.println(text),
            None => {
                let mut err = std::io::stderr().lock();
                let _ = writeln!(err, "{text}");
                let _ = err.flush();
            }
        }
    }

    /// Sets the status: the counts and the ETA. On a terminal the bar shows
    /// them (indicatif redraws it at most 20 times a second); in a log, a
    /// line when the counts change.
    fn set_line(&mut self, counts: Counts, eta: String) {
        let changed = self.counts != Some(counts);
        self.counts = Some(counts);
        match &self.bar {
            Some(bar) => {
                bar.set_position(counts.done as u64);
                bar.set_message(format!(
                    "{} running, {} failed, {} pending{eta}",
                    counts.running, counts.failed, counts.pending
                ));
            }
            None if changed => {
                let _ = writeln!(std::io::stderr(), "sweep {}: {counts}{eta}", self.sweep);
            }
            None => {}
        }
    }

    fn finish(&mut self, text: &str) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
        let _ = writeln!(std::io::stderr(), "{text}");
    }
}
