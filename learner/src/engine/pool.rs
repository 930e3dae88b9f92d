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
        let mut pool = ActorPool {
            children: Vec::with_capacity(k),
        };
        for index in 0..k {
            let mut cmd = Command::new(binary);
            cmd.arg("--run-dir").arg(run_dir).arg("--index").arg(index.to_string());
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
