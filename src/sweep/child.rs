//! One run as a child process, `mlrl train --run-dir RUN`, for both
//! executors: its output appended to `RUN/log.txt`, its own process group
//! (so that stopping it stops what it started), killed if the executor dies,
//! and what its status says when it exits.
//!
//! Also the stop signals: SIGINT, SIGTERM and SIGHUP set a flag that the
//! executors poll; they then stop their runs (SIGINT, on which the learner
//! checkpoints the iteration in flight, then SIGKILL after a grace), whose
//! status stays `running`, so the next invocation resumes them.

use mlrl_shared::run_dir::{self, now_unix, RunDir, State, Status};
use mlrl_shared::utc::{utc, LOG};
use std::fs;
use std::io::Write;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicI32, AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// Starts `exe train --run-dir RUN`, stdout and stderr appended to
/// `RUN/log.txt` after a line that says which attempt this is.
pub fn start(exe: &Path, run: &RunDir, name: &str) -> anyhow::Result<Child> {
    let log_path = run.file(run_dir::LOG);
    let mut log = fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .map_err(|e| anyhow::anyhow!("opening {}: {e}", log_path.display()))?;
    writeln!(
        log,
        "== mlrl sweep: {name} started {}",
        utc(now_unix(), LOG)
    )?;
    let mut cmd = Command::new(exe);
    cmd.arg("train")
        .arg("--run-dir")
        .arg(&run.path)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .process_group(0);
    // If the executor dies without stopping its runs (SIGKILL, a crash), they
    // die too rather than train on beside the reruns of the next executor.
    // SAFETY: the closure runs between fork and exec and calls only prctl(2)
    // and getppid(2), which are async-signal-safe.
    let parent = std::process::id() as libc::pid_t;
    unsafe {
        cmd.pre_exec(move || {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 || libc::getppid() != parent
            {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.spawn()
        .map_err(|e| anyhow::anyhow!("starting {} train: {e}", exe.display()))
}

/// How a run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    Done,
    /// Failed, with why (status.json's error, or how the process ended).
    Failed(String),
}

/// What a run's exit means: `done` if its status says so; otherwise failed.
/// A run that ended without marking itself failed (a crash, a signal, exit 0
/// without `done`) is marked failed here, keeping its start and attempt.
pub fn settle(run: &RunDir, exit: ExitStatus) -> Outcome {
    let status = run.status();
    if let Ok(Some(s)) = &status {
        match s.state {
            State::Done => return Outcome::Done,
            State::Failed => return Outcome::Failed(s.error.clone().unwrap_or_default()),
            // Stopped by a signal (the learner marks it): rerun next time.
            State::Interrupted => {
                return Outcome::Failed("interrupted by a signal; it reruns next time".into())
            }
            State::Running => {}
        }
    }
    let why =
        format!("mlrl train ended ({exit}) without marking the run done or failed; see log.txt");
    let (started_unix, attempt) = match status {
        Ok(Some(s)) => (s.started_unix, s.attempt),
        _ => (now_unix(), 1),
    };
    let failed = Status {
        state: State::Failed,
        started_unix,
        finished_unix: Some(now_unix()),
        error: Some(why.clone()),
        attempt,
    };
    if let Err(e) = run.write_status(&failed) {
        return Outcome::Failed(format!("{why} (and writing status.json failed: {e})"));
    }
    Outcome::Failed(why)
}

/// Stops runs and everything in their process groups: SIGINT to all, as a
/// terminal's Ctrl-C would (the actors ignore it, `mlrl train` passes it to
/// the learner, which checkpoints from the actors' snapshots and stops them;
/// a SIGTERM would kill the actors first and leave the learner without the
/// snapshots of the iteration it stops at), then SIGKILL to what is left
/// after `grace` or at a second stop signal (a second Ctrl-C). The grace
/// should cover an iteration: the learner checkpoints when the update in
/// flight ends, and a run killed before resumes from its previous
/// checkpoint. Their status is left as it is (`running`).
pub fn stop(children: &mut [&mut Child], grace: Duration) {
    let stops_before = STOPS.load(Ordering::SeqCst);
    let signal_all = |children: &[&mut Child], signal| {
        for child in children {
            // SAFETY: kill(2) with a negative pid signals that process group;
            // no memory is involved.
            unsafe { libc::kill(-(child.id() as libc::pid_t), signal) };
        }
    };
    signal_all(children, libc::SIGINT);
    let deadline = Instant::now() + grace;
    while Instant::now() < deadline && STOPS.load(Ordering::SeqCst) == stops_before {
        if children
            .iter_mut()
            .all(|c| matches!(c.try_wait(), Ok(Some(_))))
        {
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    // A group may outlive its leader: kill what is left either way.
    signal_all(children, libc::SIGKILL);
    for child in children.iter_mut() {
        let _ = child.wait();
    }
}

/// The signal that asked us to stop, 0 while none has.
static STOP: AtomicI32 = AtomicI32::new(0);
static STOPS: AtomicU32 = AtomicU32::new(0);

extern "C" fn on_stop_signal(signal: libc::c_int) {
    // Only lock-free atomics: async-signal-safe.
    STOP.store(signal, Ordering::SeqCst);
    STOPS.fetch_add(1, Ordering::SeqCst);
}

/// From now on SIGINT, SIGTERM and SIGHUP set the flag [`stop_signal`] reads
/// instead of ending the process.
pub fn catch_stop_signals() {
    let handler = on_stop_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    for signal in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: the handler only stores to an atomic, which is async-signal-safe.
        unsafe { libc::signal(signal, handler) };
    }
}

/// The stop signal received, if any.
pub fn stop_signal() -> Option<i32> {
    match STOP.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// A signal's name for messages.
pub fn signal_name(signal: i32) -> &'static str {
    match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGHUP => "SIGHUP",
        _ => "a signal",
    }
}
