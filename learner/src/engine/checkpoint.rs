//! Checkpoints: everything a run needs to go on exactly where it was.
//!
//! A checkpoint is the state at the top of an iteration, just before the
//! learner publishes policy version `v`: `checkpoints/ckpt-<v>/` in the run
//! directory holds
//!
//! - `learner.bin`: [`LearnerState`] (postcard): counters, the observation
//!   normaliser, every generator of the learner, the episode returns in
//!   progress, PEBBLE's running moments, and the rating side
//!   ([`RatingsState`]: schedule position, pending and staged queries, the
//!   segment pool, the rated set, the class moments);
//! - `ppo.pt`: policy, value and log-std with Adam's moments ([`Ppo::save`]);
//! - `reward.pt`: the reward ensemble with its Adam moments (rating runs);
//! - `actor-<k>.bin`: each actor's snapshot as rollout `v` began
//!   (`mlrl_actors::actor::ActorSnapshot`: physics states, generators).
//!
//! Writing is atomic: into `ckpt-<v>.tmp/`, every file fsynced, the folder
//! renamed to `ckpt-<v>` and the parent fsynced. The previous checkpoint is
//! untouched until the new one is complete; the last [`KEEP`] are kept. A
//! write that fails (a full or read-only disk) removes its temporary folder
//! and fails the run naming the cause, the last complete checkpoint intact.
//!
//! What a checkpoint does not hold: libtorch's generator (tch cannot read
//! it), which the learner therefore seeds afresh for every update from the
//! run's seed and the iteration (`Purpose::TorchUpdate`); the ratings after
//! the checkpoint, which stay in `ratings.jsonl` (see `ratings/link.rs`).

use super::episodes::EpisodeReturns;
use super::ratings::RatingsState;
use crate::ppo::Ppo;
use crate::reward::{RewardModel, StateEntropy};
use crate::stats::running::RunningMeanVar;
use anyhow::Context;
use mlrl_actors::actor::ActorSnapshot;
use mlrl_shared::run_dir::{sync_dir, RunDir, CHECKPOINTS};
use mlrl_shared::seeding::Rng;
use serde::{Deserialize, Serialize};
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Complete checkpoints kept (older ones are removed once a new one is in).
pub const KEEP: usize = 2;
/// Changes whenever [`LearnerState`] does: an older checkpoint is refused.
/// 3: postcard (2 and before: bincode 1).
pub const FORMAT: u32 = 3;

/// The learner's side of a checkpoint (`learner.bin`).
#[derive(Serialize, Deserialize)]
pub struct LearnerState {
    pub format: u32,
    /// The run's `config.toml`, byte for byte: a resume under another config
    /// is refused.
    pub config: String,
    /// The policy version about to be published.
    pub version: u64,
    pub env_steps: u64,
    /// Wall time of the run so far (its attempts together).
    pub wall_s: f64,
    pub last_train_return: f64,
    pub normaliser: RunningMeanVar,
    pub minibatch_rng: Rng,
    pub eval_rngs: (Rng, Rng),
    pub returns: EpisodeReturns,
    pub pretrain: Option<StateEntropy>,
    pub ratings: Option<RatingsState>,
}

/// A checkpoint found on disk.
pub struct Found {
    pub dir: PathBuf,
    pub state: LearnerState,
}

impl Found {
    pub fn ppo_file(&self) -> PathBuf {
        self.dir.join("ppo.pt")
    }
    pub fn reward_file(&self) -> PathBuf {
        self.dir.join("reward.pt")
    }
    pub fn actor_file(&self, k: usize) -> PathBuf {
        self.dir.join(format!("actor-{k}.bin"))
    }
}

fn root(run: &RunDir) -> PathBuf {
    run.path.join(CHECKPOINTS)
}

/// Versions of the complete checkpoints, ascending.
fn complete(run: &RunDir) -> std::io::Result<Vec<u64>> {
    let mut out = Vec::new();
    let entries = match fs::read_dir(root(run)) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => return Err(e),
    };
    for entry in entries {
        let name = entry?.file_name();
        let name = name.to_string_lossy();
        if let Some(v) = name.strip_prefix("ckpt-").and_then(|v| v.parse().ok()) {
            out.push(v);
        }
    }
    out.sort_unstable();
    Ok(out)
}

fn dir_of(run: &RunDir, version: u64) -> PathBuf {
    root(run).join(format!("ckpt-{version:08}"))
}

/// The newest complete checkpoint of the run, if any, checked against the
/// run's config.
pub fn latest(run: &RunDir, config_text: &str) -> anyhow::Result<Option<Found>> {
    let Some(&v) = complete(run)?.last() else {
        return Ok(None);
    };
    let dir = dir_of(run, v);
    let path = dir.join("learner.bin");
    let bytes = fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    // The format comes first (a u32, which bincode 1 wrote as 4 bytes little
    // endian and postcard as a varint: the first byte is the format either
    // way while it is below 128), so an older checkpoint is named as such.
    let (format, _) = postcard::take_from_bytes::<u32>(&bytes)
        .with_context(|| format!("{}: not a checkpoint of this mlrl", path.display()))?;
    anyhow::ensure!(
        format == FORMAT,
        "{}: checkpoint format {format}, this mlrl reads {FORMAT}{}; resume with the mlrl \
         that wrote it, or start over (mlrl train --force)",
        path.display(),
        if format < FORMAT {
            " (an older mlrl's: bincode)"
        } else {
            ""
        }
    );
    let state: LearnerState = postcard::from_bytes(&bytes)
        .with_context(|| format!("{}: not a checkpoint of this mlrl", path.display()))?;
    anyhow::ensure!(
        state.config == config_text,
        "{}: the run's config.toml changed since this checkpoint was written; \
         resume with the config it was written under, or start over (mlrl train --force)",
        path.display()
    );
    Ok(Some(Found { dir, state }))
}

/// Removes every checkpoint and actor snapshot of the run (a fresh start).
pub fn clear(run: &RunDir) -> std::io::Result<()> {
    match fs::remove_dir_all(root(run)) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e),
        _ => Ok(()),
    }
}

/// A checkpoint being taken: the learner's state serialised when it was
/// consistent (before version `version` was published), written once the
/// actors' snapshots of that version are in.
pub struct Pending {
    pub version: u64,
    pub env_steps: u64,
    learner: Vec<u8>,
}

impl Pending {
    pub fn new(state: &LearnerState) -> anyhow::Result<Pending> {
        Ok(Pending {
            version: state.version,
            env_steps: state.env_steps,
            learner: postcard::to_stdvec(state).context("serialising the learner's state")?,
        })
    }
}

/// Waits up to `wait` for every actor's snapshot of version `version`
/// (they write it as the rollout starts) and returns their bytes.
fn actor_snapshots(
    run: &RunDir,
    k: usize,
    version: u64,
    wait: Duration,
) -> anyhow::Result<Vec<Vec<u8>>> {
    let deadline = Instant::now() + wait;
    let mut out = Vec::with_capacity(k);
    for i in 0..k {
        let path = run.actor_snapshot(i);
        loop {
            let found = fs::read(&path)
                .ok()
                .and_then(|b| ActorSnapshot::from_bytes(&b).ok().map(|s| (b, s)));
            match found {
                Some((bytes, snap)) if snap.policy_version == version => {
                    out.push(bytes);
                    break;
                }
                _ if Instant::now() >= deadline => anyhow::bail!(
                    "actor {i} has no snapshot of version {version} at {}",
                    path.display()
                ),
                _ => std::thread::sleep(Duration::from_millis(10)),
            }
        }
    }
    Ok(out)
}

fn write_synced(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let mut f = fs::File::create(path)?;
    f.write_all(bytes)?;
    f.sync_all()
}

fn sync_file(path: &Path) -> std::io::Result<()> {
    fs::File::open(path)?.sync_all()
}

/// Writes the checkpoint of `pending` (see the module doc), then removes
/// all but the newest [`KEEP`]. Returns its size in bytes.
pub fn write(
    run: &RunDir,
    pending: &Pending,
    ppo: &Ppo,
    reward: Option<&RewardModel>,
    actors: usize,
    wait: Duration,
) -> anyhow::Result<u64> {
    let what = || {
        format!(
            "writing the checkpoint at {} steps in {}",
            pending.env_steps,
            root(run).display()
        )
    };
    let snapshots = actor_snapshots(run, actors, pending.version, wait).with_context(what)?;
    let final_dir = dir_of(run, pending.version);
    let tmp = final_dir.with_extension("tmp");
    let result = (|| -> anyhow::Result<u64> {
        let _ = fs::remove_dir_all(&tmp);
        fs::create_dir_all(&tmp)?;
        write_synced(&tmp.join("learner.bin"), &pending.learner)?;
        ppo.save(tmp.join("ppo.pt"))?;
        sync_file(&tmp.join("ppo.pt"))?;
        if let Some(model) = reward {
            model
                .save(&tmp.join("reward.pt"))
                .map_err(anyhow::Error::msg)?;
            sync_file(&tmp.join("reward.pt"))?;
        }
        for (i, bytes) in snapshots.iter().enumerate() {
            write_synced(&tmp.join(format!("actor-{i}.bin")), bytes)?;
        }
        sync_dir(&tmp)?;
        let _ = fs::remove_dir_all(&final_dir); // a same-version leftover
        fs::rename(&tmp, &final_dir)?;
        sync_dir(&root(run))?;
        let mut size = 0;
        for entry in fs::read_dir(&final_dir)? {
            size += entry?.metadata()?.len();
        }
        Ok(size)
    })();
    let size = match result {
        Ok(size) => size,
        Err(e) => {
            let _ = fs::remove_dir_all(&tmp);
            return Err(e.context(what()));
        }
    };
    let versions = complete(run)?;
    for &v in versions.iter().rev().skip(KEEP) {
        fs::remove_dir_all(dir_of(run, v)).with_context(what)?;
    }
    Ok(size)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_complete_checkpoints_count_and_the_newest_wins() {
        let d = tempfile::tempdir().unwrap();
        let run = RunDir::new(d.path());
        assert!(latest(&run, "").unwrap().is_none());
        fs::create_dir_all(root(&run).join("ckpt-00000003.tmp")).unwrap();
        assert!(
            latest(&run, "").unwrap().is_none(),
            "a .tmp is not complete"
        );
        fs::create_dir_all(dir_of(&run, 2)).unwrap();
        fs::create_dir_all(dir_of(&run, 10)).unwrap();
        assert_eq!(complete(&run).unwrap(), [2, 10]);
        // ckpt-10 has no learner.bin: a clear error naming it.
        let err = latest(&run, "").err().unwrap().to_string();
        assert!(err.contains("ckpt-00000010"), "{err}");
        clear(&run).unwrap();
        assert!(complete(&run).unwrap().is_empty());
    }

    #[test]
    fn an_older_format_is_refused_by_name_and_this_one_round_trips() {
        let d = tempfile::tempdir().unwrap();
        let run = RunDir::new(d.path());
        fs::create_dir_all(dir_of(&run, 4)).unwrap();
        let file = dir_of(&run, 4).join("learner.bin");
        // The head of a bincode 1 checkpoint of format 2: the u32 as 4 bytes,
        // then the config's length as a u64.
        fs::write(&file, [2u8, 0, 0, 0, 9, 0, 0, 0, 0, 0, 0, 0]).unwrap();
        let err = format!("{:#}", latest(&run, "").err().unwrap());
        assert!(
            err.contains("checkpoint format 2, this mlrl reads 3 (an older mlrl's: bincode)")
                && err.contains("start over (mlrl train --force)"),
            "{err}"
        );
        let state = LearnerState {
            format: FORMAT,
            config: "a = 1\n".into(),
            version: 4,
            env_steps: 4000,
            wall_s: 1.5,
            last_train_return: f64::NAN,
            normaliser: RunningMeanVar::new(3),
            minibatch_rng: mlrl_shared::seeding::rng(7, mlrl_shared::seeding::Purpose::Minibatches),
            eval_rngs: (
                mlrl_shared::seeding::rng(7, mlrl_shared::seeding::Purpose::Minibatches),
                mlrl_shared::seeding::rng(8, mlrl_shared::seeding::Purpose::Minibatches),
            ),
            returns: EpisodeReturns::default(),
            pretrain: None,
            ratings: None,
        };
        fs::write(&file, postcard::to_stdvec(&state).unwrap()).unwrap();
        let err = format!("{:#}", latest(&run, "b = 2\n").err().unwrap());
        assert!(err.contains("config.toml changed"), "{err}");
        let found = latest(&run, "a = 1\n").unwrap().unwrap();
        assert_eq!(found.state.env_steps, 4000);
        assert_eq!(found.state.minibatch_rng, state.minibatch_rng);
    }
}
