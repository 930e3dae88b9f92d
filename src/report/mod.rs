//! The statistics and tables of `mlrl report` (issue 6): final returns per
//! task × algorithm × number of rating classes n, set beside the paper's
//! Tables 2 and 3.
//!
//! For: pure functions from in-memory results to tables. [`stats`] has the
//! mean, standard error and Welch's t-test; [`paper`] loads the paper's
//! numbers (`configs/paper/results.csv`); [`tables`] computes the rows of
//! Table 2 (mean ± SE) and Table 3 (improvement of RbRL-KL over RbRL, Welch's
//! p) with the paper's number beside each and lists the missing runs;
//! [`render`] writes them as Markdown, CSV and LaTeX.
//! Not for: finding run directories or reading their logs (the `report`
//! command will gather [`tables::Cell`]s from those), or plotting.

pub mod paper;
pub mod render;
pub mod stats;
pub mod tables;

use std::fmt;
use std::str::FromStr;

/// The two algorithms the paper compares.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Algorithm {
    /// Rating-based RL (White et al., AAAI 2024).
    Rbrl,
    /// RbRL with the KL push-away from low-rated classes (the paper's method).
    RbrlKl,
}

impl Algorithm {
    pub const ALL: [Algorithm; 2] = [Algorithm::Rbrl, Algorithm::RbrlKl];

    /// The name in files and on the command line: `rbrl`, `rbrl-kl`.
    pub fn name(self) -> &'static str {
        match self {
            Algorithm::Rbrl => "rbrl",
            Algorithm::RbrlKl => "rbrl-kl",
        }
    }

    /// The name as the paper prints it: `RbRL`, `RbRL-KL`.
    pub fn label(self) -> &'static str {
        match self {
            Algorithm::Rbrl => "RbRL",
            Algorithm::RbrlKl => "RbRL-KL",
        }
    }
}

impl fmt::Display for Algorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Algorithm {
    type Err = String;

    /// `rbrl` or `rbrl-kl`; the error says what was expected.
    fn from_str(s: &str) -> Result<Self, String> {
        Algorithm::ALL
            .into_iter()
            .find(|a| a.name() == s)
            .ok_or_else(|| format!("unknown algorithm `{s}` (expected `rbrl` or `rbrl-kl`)"))
    }
}

#[cfg(test)]
mod tests {
    use super::Algorithm;

    #[test]
    fn algorithm_names_round_trip() {
        for a in Algorithm::ALL {
            assert_eq!(a.name().parse::<Algorithm>(), Ok(a));
        }
        assert_eq!(Algorithm::RbrlKl.label(), "RbRL-KL");
        let err = "RbRL".parse::<Algorithm>().unwrap_err();
        assert!(err.contains("`RbRL`") && err.contains("`rbrl-kl`"), "{err}");
    }
}
