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
//! Not for: running or scheduling runs (`mlrl sweep`), or rendering SVG to
//! PNG (the command does, with resvg).
//!
//! The paper compares [`PAPER_ALGORITHMS`] only; PPO and the random policy
//! are baselines without rating classes: one row per task in Table 2 (n
//! "—", no paper number) and one line in every figure of their task.
//!
//! A rating run (RbRL, RbRL-KL) also has a rater [`Protocol`], part of its
//! cell: paper and calibrated runs of one task, algorithm and n are two
//! cells, and a floor run (`simulated_rater.random_classes`) is never mixed
//! into either. [`ratings`] reads the class histogram of a run's ratings;
//! [`tables`] sets every rating cell beside its floor (the floor cell of its
//! task, algorithm and n) and its ceiling (PPO of its task).

pub mod curves;
pub mod document;
pub mod gather;
pub mod paired;
pub mod paper;
pub mod plot;
pub mod ratings;
pub mod render;
pub mod stats;
pub mod tables;

pub use mlrl_shared::config::Algorithm;
use mlrl_shared::config::{Config, RaterChoice};

/// The two algorithms the paper compares, in its order.
pub const PAPER_ALGORITHMS: [Algorithm; 2] = [Algorithm::Rbrl, Algorithm::RbrlKl];

/// The algorithms without rating classes, in the order the report lists them.
pub const BASELINES: [Algorithm; 2] = [Algorithm::Ppo, Algorithm::Random];

/// Who rated a rating run, and how: part of the cell key of RbRL and
/// RbRL-KL runs (baselines have none). In the order the report lists them.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Protocol {
    /// The simulated rater with the paper's equal-width bins of the true return.
    Paper,
    /// The simulated rater with bins at the quantiles of recent returns
    /// (`simulated_rater.calibration`).
    Calibrated,
    /// People or another program (`rating.rater = "external"`).
    External,
    /// The simulated rater drawing every class uniformly at random
    /// (`simulated_rater.random_classes`): the floor of a learning claim.
    Floor,
}

impl Protocol {
    /// `paper`, `calibrated`, `external`, `floor`.
    pub fn name(self) -> &'static str {
        match self {
            Protocol::Paper => "paper",
            Protocol::Calibrated => "calibrated",
            Protocol::External => "external",
            Protocol::Floor => "floor",
        }
    }

    /// A run config's protocol; `None` for a baseline. An external rater
    /// is external whatever `[simulated_rater]` says; otherwise the floor
    /// before calibration before the paper's bins.
    pub fn of(c: &Config) -> Option<Protocol> {
        if !c.run.algorithm.uses_ratings() {
            return None;
        }
        Some(if c.rating.rater == RaterChoice::External {
            Protocol::External
        } else if c.simulated_rater.random_classes {
            Protocol::Floor
        } else if c.simulated_rater.calibration.is_some() {
            Protocol::Calibrated
        } else {
            Protocol::Paper
        })
    }
}

impl std::fmt::Display for Protocol {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn protocol_of_a_config() {
        let of = |text: &str| {
            let c: Config = toml::from_str(text).unwrap();
            Protocol::of(&c)
        };
        let rbrl = "[run]\ntask = \"walker-walk\"\nalgorithm = \"rbrl\"\n";
        assert_eq!(of(rbrl), Some(Protocol::Paper));
        let cal = format!("{rbrl}[simulated_rater.calibration]\nhistory = 10\n");
        assert_eq!(of(&cal), Some(Protocol::Calibrated));
        let floor = format!("{rbrl}[simulated_rater]\nrandom_classes = true\n");
        assert_eq!(of(&floor), Some(Protocol::Floor));
        let both = format!("{floor}[simulated_rater.calibration]\nhistory = 10\n");
        assert_eq!(of(&both), Some(Protocol::Floor));
        let ext = format!("{floor}[rating]\nrater = \"external\"\n");
        assert_eq!(of(&ext), Some(Protocol::External));
        let ppo = "[run]\ntask = \"walker-walk\"\nalgorithm = \"ppo\"\n\
                   [simulated_rater]\nrandom_classes = true\n";
        assert_eq!(of(ppo), None);
        let all = [
            Protocol::Paper,
            Protocol::Calibrated,
            Protocol::External,
            Protocol::Floor,
        ];
        assert!(all.windows(2).all(|w| w[0] < w[1]), "listed in this order");
        let names: Vec<String> = all.iter().map(|p| p.to_string()).collect();
        assert_eq!(names, ["paper", "calibrated", "external", "floor"]);
    }

    #[test]
    fn paper_algorithms_and_baselines_partition_all() {
        for a in Algorithm::ALL {
            assert_eq!(PAPER_ALGORITHMS.contains(&a), a.uses_ratings(), "{a}");
            assert_eq!(BASELINES.contains(&a), !a.uses_ratings(), "{a}");
        }
        assert_eq!(Algorithm::RbrlKl.label(), "RbRL-KL");
    }
}
