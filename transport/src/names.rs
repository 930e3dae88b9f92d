//! The names of one run's services and files, derived from its run directory
//! so that two trainings never share a service and any later process finds
//! the run's services from `--run-dir` alone.
//!
//! The rule — `mlrl/<h>/<service>` and the file prefix `mlrl_<h>_`, `<h>`
//! the 64-bit FNV-1a of the canonical run directory in 16 hex digits — is
//! written out for other languages in `mlrl_shared::rating_wire`'s module
//! doc; `examples/python_rater/rate.py` (`ServiceNames`) implements it
//! again, and `tests/python_rater.rs` checks that the two agree.

use std::io;
use std::path::{Path, PathBuf};

/// The run's service names and the prefix of its iceoryx2 files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ServiceNames {
    run_dir: PathBuf,
    hash: u64,
}

impl ServiceNames {
    /// Names for the run in `run_dir` (which must exist: its canonical path is
    /// what is hashed, so `runs/x` and `./runs/../runs/x` name the same run).
    pub fn for_run(run_dir: &Path) -> io::Result<ServiceNames> {
        let run_dir = run_dir.canonicalize()?;
        let hash = fnv1a(run_dir.as_os_str().as_encoded_bytes());
        Ok(ServiceNames { run_dir, hash })
    }

    /// The canonical run directory.
    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// The prefix of every file iceoryx2 makes for this run, in `/dev/shm`
    /// and under `/tmp/iceoryx2` (iceoryx2's global `prefix`).
    pub fn shm_prefix(&self) -> String {
        format!("mlrl_{:016x}_", self.hash)
    }

    /// Rollout chunks, actor → learner (publish-subscribe, `[f64]` under a
    /// `ChunkHeader`).
    pub fn chunks(&self) -> String {
        self.service("chunks")
    }
    /// Policy weights, learner → actors (publish-subscribe, `[f32]` under a
    /// `WeightsHeader`, history 1).
    pub fn weights(&self) -> String {
        self.service("weights")
    }
    /// Event: a chunk was published, or an actor joined.
    pub fn chunks_ready(&self) -> String {
        self.service("chunks_ready")
    }
    /// Event: weights were published.
    pub fn weights_ready(&self) -> String {
        self.service("weights_ready")
    }

    /// Rating queries, learner → raters (`[f64]` under a `QueryHeader`;
    /// zero rewards).
    pub fn queries(&self) -> String {
        self.service("queries")
    }
    /// The same queries with the true rewards, for simulated raters only.
    pub fn queries_sim(&self) -> String {
        self.service("queries_sim")
    }
    /// Ratings, raters → learner (`RatingMsg`).
    pub fn ratings(&self) -> String {
        self.service("ratings")
    }
    /// Acknowledgements, learner → raters (`AckMsg`).
    pub fn acks(&self) -> String {
        self.service("acks")
    }

    fn service(&self, what: &str) -> String {
        format!("mlrl/{:016x}/{what}", self.hash)
    }

    /// What of this run exists in `/dev/shm` and under `/tmp/iceoryx2` (the
    /// top-most entries whose name starts with [`ServiceNames::shm_prefix`]).
    /// Empty once every end of the run is dropped, or after the next
    /// `LearnerEnd::create` cleaned up a killed run.
    pub fn leftover_files(&self) -> Vec<PathBuf> {
        let prefix = self.shm_prefix();
        let mut found = Vec::new();
        for root in [Path::new("/dev/shm"), &crate::ipc::iceoryx2_root()] {
            collect_prefixed(root, &prefix, &mut found);
        }
        found.sort();
        found
    }
}

fn collect_prefixed(dir: &Path, prefix: &str, found: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for entry in entries.flatten() {
        let path = entry.path();
        if entry.file_name().to_string_lossy().starts_with(prefix) {
            found.push(path);
        } else if entry.file_type().is_ok_and(|t| t.is_dir()) {
            collect_prefixed(&path, prefix, found);
        }
    }
}

/// 64-bit FNV-1a: stable across processes, builds and Rust versions (unlike
/// `std`'s hasher, which does not promise that).
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_follow_the_canonical_run_dir() {
        let a = tempfile::tempdir().unwrap();
        let b = tempfile::tempdir().unwrap();
        std::fs::create_dir(a.path().join("x")).unwrap();
        let direct = ServiceNames::for_run(a.path()).unwrap();
        let roundabout = ServiceNames::for_run(&a.path().join("x/..")).unwrap();
        let other = ServiceNames::for_run(b.path()).unwrap();
        assert_eq!(direct, roundabout);
        assert_ne!(direct.shm_prefix(), other.shm_prefix());
        assert_ne!(direct.chunks(), other.chunks());
        let p = direct.shm_prefix();
        assert!(
            p.starts_with("mlrl_") && p.ends_with('_') && p.len() == 22,
            "{p}"
        );
        assert!(direct.weights().ends_with("/weights"));
        assert!(ServiceNames::for_run(&a.path().join("missing")).is_err());
    }

    #[test]
    fn the_hash_is_fnv1a() {
        // Reference values of 64-bit FNV-1a.
        assert_eq!(fnv1a(b""), 0xcbf29ce484222325);
        assert_eq!(fnv1a(b"a"), 0xaf63dc4c8601ec8c);
        assert_eq!(fnv1a(b"foobar"), 0x85944171f73967e8);
    }
}
