//! `mlrl report` (issue 6): final returns per task × algorithm × number of
//! rating classes n, set beside the paper's Tables 2 and 3, and the learning
//! curves of its Figure 2, from a sweep's or any folder's run directories.
//!
//! For: [`gather`] reads run directories (`mlrl_shared::run_dir`) into
//! [`gather::Run`]s and the cells and curves they make; [`stats`] has the
//! mean, standard error and Welch's t-test; [`paper`] loads the paper's
//! numbers (`configs/paper/results.csv`); [`tables`] computes the rows of
//! Table 2 (mean ± SE) and Table 3 (improvement of RbRL-KL over RbRL, Welch's
//! p) with the paper's number beside each and lists the cells short of seeds;
//! [`render`] writes them as Markdown, CSV and LaTeX; [`curves`] averages
//! learning curves over seeds; [`plot`] draws them as SVG; [`document`]
//! composes `report.md` and `missing.csv`.
//! Not for: running or scheduling runs (`mlrl sweep`), or converting SVG to
//! PNG (the command runs `rsvg-convert`).
//!
//! The paper compares [`PAPER_ALGORITHMS`] only; PPO and the random policy
//! are baselines without rating classes: one row per task in Table 2 (n
//! "—", no paper number) and one line in every figure of their task.

pub mod curves;
pub mod document;
pub mod gather;
pub mod paper;
pub mod plot;
pub mod render;
pub mod stats;
pub mod tables;

pub use mlrl_shared::config::Algorithm;

/// The two algorithms the paper compares, in its order.
pub const PAPER_ALGORITHMS: [Algorithm; 2] = [Algorithm::Rbrl, Algorithm::RbrlKl];

/// The algorithms without rating classes, in the order the report lists them.
pub const BASELINES: [Algorithm; 2] = [Algorithm::Ppo, Algorithm::Random];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_algorithms_and_baselines_partition_all() {
        for a in Algorithm::ALL {
            assert_eq!(PAPER_ALGORITHMS.contains(&a), a.uses_ratings(), "{a}");
            assert_eq!(BASELINES.contains(&a), !a.uses_ratings(), "{a}");
        }
        assert_eq!(Algorithm::RbrlKl.label(), "RbRL-KL");
    }
}
