//! `mlrl sweep`: a grid of runs from one sweep file, run on this machine or
//! as a SLURM job array, and resumed after an interruption.
//!
//! - `spec`: the sweep file (base config, `[set]`, `[axes]`, `[slurm]`,
//!   `[local]`), its checks, the grid's points and their run names.
//! - `plan`: each point's config, and the sweep directory (manifest, run
//!   directories) written or checked against an earlier expansion.
//! - `status`: where the runs stand, from their `status.json`; the ETA.
//! - `child`: one run as `mlrl train --run-dir RUN` in its own process
//!   group, and the stop signals.
//! - `local`, `slurm`: the two executors.
//!
//! The executors do not care what a run trains: `mlrl train` writes the
//! run's status and evaluations (`mlrl_shared::run_dir` is the contract).
//! Resuming is the run's own (`mlrl train --run-dir` takes up its last
//! checkpoint), so both executors resume interrupted and failed runs just
//! by running them again. Not here: retrying failed runs automatically
//! (rerun the command), or reading results (`mlrl report`).

pub mod child;
pub mod local;
pub mod plan;
pub mod slurm;
pub mod spec;
pub mod status;

/// Up to five names, then how many more: `a, b, c, d, e, and 7 more`.
pub fn some(items: &[&str]) -> String {
    let mut text = items.iter().take(5).copied().collect::<Vec<_>>().join(", ");
    if items.len() > 5 {
        text.push_str(&format!(", and {} more", items.len() - 5));
    }
    text
}
