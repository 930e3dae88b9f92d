//! The run's K actor processes (`mlrl-actor`): started, watched, stopped.
//!
//! Each actor is started with PR_SET_PDEATHSIG, so it dies with the learner
//! whatever kills the learner. A crashed actor fails the run with a message
//! naming it ([`ActorPool::check`]); it is not restarted, since its
//! environments' episode streams (and so the run's determinism) would be lost.

use anyhow::Context;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// The actor processes of one run.
pub struct ActorPool {
    children: Vec<Child>,
}

/// The `mlrl-actor` binary: `$MLRL_ACTOR_BIN`, or beside the running binary
/// (the learner's, or a test's parent directory as cargo lays them out).
pub fn actor_binary() -> anyhow::Result<PathBuf> {
    if let Some(path) = std::env::var_os("MLRL_ACTOR_BIN") {
        return Ok(PathBuf::from(path));
    }
    let exe = std::env::current_exe()?;
    let mut candidates = vec![exe.with_file_name("mlrl-actor")];
    if let Some(parent) = exe.parent().and_then(Path::parent) {
        candidates.push(parent.join("mlrl-actor")); // target/<profile>/deps/<test>
    }
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .with_context(|| {
            format!(
                "no mlrl-actor binary at {} (build it: cargo build -p mlrl-actors --bins)",
                candidates[0].display()
            )
        })
}

impl ActorPool {
    /// Starts actors 0..k of the run in `run_dir`.
    pub fn spawn(binary: &Path, run_dir: &Path, k: usize) -> anyhow::Result<ActorPool> {
        ActorPool::spawn_from(binary, run_dir, k, |_| None)
    }

    /// Starts actors 0..k, actor i from the snapshot `restore(i)` if there is one
    /// (a resumed run: `mlrl-actor --restore FILE`).
    pub fn spawn_from(
        binary: &Path,
        run_dir: &Path,
        k: usize,
        restore: impl Fn(usize) -> Option<PathBuf>,
    ) -> anyhow::Result<ActorPool> {
        let mut pool = ActorPool {
            children: Vec::with_capacity(k),
        };
        for index in 0..k {
            let mut cmd = Command::new(binary);
            cmd.arg("--run-dir")
                .arg(run_dir)
                .arg("--index")
                .arg(index.to_string());
            if let Some(file) = restore(index) {
                cmd.arg("--restore").arg(file);
            }
            // SAFETY: prctl is async-signal-safe; nothing else runs between fork and exec.
            unsafe {
                cmd.pre_exec(|| {
                    if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                });
            }
            let child = cmd
                .spawn()
                .with_context(|| format!("starting actor {index} ({})", binary.display()))?;
            pool.children.push(child);
        }
        Ok(pool)
    }

    /// Process ids, actor by actor.
    pub fn pids(&self) -> Vec<u32> {
        self.children.iter().map(Child::id).collect()
    }

    /// An error naming the first actor that has exited, if one has.
    pub fn check(&mut self) -> anyhow::Result<()> {
        for (index, child) in self.children.iter_mut().enumerate() {
            if let Some(status) = child.try_wait()? {
                anyhow::bail!(
                    "actor {index} (pid {}) exited ({status}) while the run needed it; \
                     its error, if it printed one, is above (log.txt under mlrl sweep)",
                    child.id()
                );
            }
        }
        Ok(())
    }

    /// Waits up to `grace` for every actor to exit (after a stop was
    /// published), then kills those still running.
    pub fn stop(&mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        for child in &mut self.children {
            loop {
                match child.try_wait() {
                    Ok(Some(_)) | Err(_) => break,
                    Ok(None) if Instant::now() >= deadline => {
                        let _ = child.kill();
                        let _ = child.wait();
                        break;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                }
            }
        }
        self.children.clear();
    }
}

impl Drop for ActorPool {
    fn drop(&mut self) {
        for child in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Starts `mlrl-rater simulated --run-dir RUN` (the binary beside the
/// learner's, or `$MLRL_RATER_BIN`) for a run whose `rating.rater` is
/// `simulated`; it dies with the learner.
pub fn spawn_rater(run_dir: &Path) -> anyhow::Result<Child> {
    let binary = match std::env::var_os("MLRL_RATER_BIN") {
        Some(p) => PathBuf::from(p),
        None => {
            let exe = std::env::current_exe()?;
            let beside = exe.with_file_name("mlrl-rater");
            match exe.parent().and_then(Path::parent) {
                Some(up) if !beside.is_file() => up.join("mlrl-rater"),
                _ => beside,
            }
        }
    };
    let mut cmd = Command::new(&binary);
    cmd.arg("simulated").arg("--run-dir").arg(run_dir);
    // SAFETY: prctl is async-signal-safe.
    unsafe {
        cmd.pre_exec(|| {
            if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    cmd.spawn().with_context(|| {
        format!(
            "starting the simulated rater {} (build it: cargo build -p mlrl-raters --bins)",
            binary.display()
        )
    })
}

/// An error if the simulated rater has exited.
pub fn check_rater(rater: &mut Option<Child>) -> anyhow::Result<()> {
    if let Some(child) = rater {
        if let Some(status) = child.try_wait()? {
            anyhow::bail!(
                "the simulated rater (pid {}) exited ({status}) while the run waited for ratings; \
                 its error, if it printed one, is above",
                child.id()
            );
        }
    }
    Ok(())
}

/// Stops the simulated rater: SIGTERM, a grace period, then SIGKILL.
pub fn stop_rater(rater: &mut Option<Child>) {
    if let Some(mut child) = rater.take() {
        // SAFETY: a signal to our own child.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}
