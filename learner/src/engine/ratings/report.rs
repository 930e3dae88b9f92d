//! What a finished round did: its [`RoundReport`], the rows of
//! `rating_metrics.csv` ([`RoundLog`]), and the statistics they use.

use crate::reward::FitStats;
use std::path::Path;

/// What one finished round did, for `rating_metrics.csv`.
#[derive(Debug, Clone)]
pub struct RoundReport {
    pub round: u64,
    pub ratings: usize,
    pub class_counts: Vec<usize>,
    pub fit: FitStats,
    pub fit_s: f64,
    pub wait_s: f64,
    pub pearson: f64,
    pub spearman: f64,
    pub selection_score: f64,
    /// Whether the model has been fitted on two classes or more.
    pub learned: bool,
}

/// The mean (NaN for nothing).
pub fn mean(xs: &[f64]) -> f64 {
    if xs.is_empty() {
        f64::NAN
    } else {
        xs.iter().sum::<f64>() / xs.len() as f64
    }
}

/// `(x − μ) / σ` in place.
pub fn standardize(xs: &mut [f32], [mu, sigma]: [f64; 2]) {
    for x in xs {
        *x = ((*x as f64 - mu) / sigma) as f32;
    }
}

/// Mean and population standard deviation (NaN for nothing).
pub fn mean_std(xs: &[f64]) -> (f64, f64) {
    let m = mean(xs);
    (
        m,
        mean(&xs.iter().map(|x| (x - m).powi(2)).collect::<Vec<_>>()).sqrt(),
    )
}

/// Pearson's r (NaN when either side is constant).
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    sxy / (sxx * syy).sqrt()
}

/// Ranks with ties averaged (for Spearman's ρ as Pearson's r of ranks).
pub fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = rank;
        }
        i = j + 1;
    }
    r
}

/// `rating_metrics.csv`: one row per finished rating round.
pub const ROUND_METRICS: &str = "rating_metrics.csv";

/// Appends rows to `rating_metrics.csv`.
pub struct RoundLog {
    file: csv::Writer<std::fs::File>,
    classes: usize,
}

/// `rating_metrics.csv`'s columns after `round`, ..., `ratings_round` and
/// the class counts.
const ROUND_COLUMNS_AFTER_COUNTS: [&str; 10] = [
    "fit_epochs",
    "fit_loss",
    "fit_accuracy",
    "fit_balanced_accuracy",
    "learned",
    "fit_s",
    "wait_s",
    "pearson",
    "spearman",
    "selection_score",
];

impl RoundLog {
    pub fn create(path: &Path, classes: usize) -> std::io::Result<RoundLog> {
        let mut file = csv::Writer::from_path(path)?;
        let header: Vec<String> = ["round", "env_steps", "ratings_total", "ratings_round"]
            .into_iter()
            .map(str::to_string)
            .chain((0..classes).map(|i| format!("class_{i}")))
            .chain(ROUND_COLUMNS_AFTER_COUNTS.map(str::to_string))
            .collect();
        file.write_record(&header)?;
        file.flush()?;
        Ok(RoundLog { file, classes })
    }

    /// Goes on with the file of an interrupted attempt: keeps its rows up to
    /// `env_steps` (the checkpoint's) and appends.
    pub fn resume(path: &Path, classes: usize, env_steps: u64) -> anyhow::Result<RoundLog> {
        mlrl_shared::run_dir::keep_rows_upto(path, "env_steps", env_steps as f64)?;
        let file = std::fs::OpenOptions::new().append(true).open(path)?;
        Ok(RoundLog {
            file: csv::Writer::from_writer(file),
            classes,
        })
    }

    pub fn write(&mut self, env_steps: u64, r: &RoundReport) -> std::io::Result<()> {
        let members = r.fit.members.len().max(1) as f64;
        let avg = |f: &dyn Fn(&crate::reward::MemberFit) -> f64| {
            r.fit.members.iter().map(f).sum::<f64>() / members
        };
        let num = |x: f64| {
            if x.is_finite() {
                format!("{x}")
            } else {
                String::new()
            }
        };
        let total: usize = r.class_counts.iter().sum();
        let row: Vec<String> = [
            r.round.to_string(),
            env_steps.to_string(),
            total.to_string(),
            r.ratings.to_string(),
        ]
        .into_iter()
        .chain((0..self.classes).map(|i| r.class_counts.get(i).copied().unwrap_or(0).to_string()))
        .chain([
            num(avg(&|m| m.epochs as f64)),
            num(avg(&|m| m.loss)),
            num(avg(&|m| m.accuracy)),
            num(avg(&|m| m.balanced_accuracy)),
            (r.learned as u8).to_string(),
            num(r.fit_s),
            num(r.wait_s),
            num(r.pearson),
            num(r.spearman),
            num(r.selection_score),
        ])
        .collect();
        self.file.write_record(&row)?;
        self.file.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standardised_by_their_own_moments_values_have_mean_0_and_std_1() {
        assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 1.0));
        let mut r = [0.5f32, -0.25, 0.125, 0.75, -0.5];
        let (mu, sigma) = mean_std(&r.map(|x| x as f64));
        standardize(&mut r, [mu, sigma]);
        let (m, s) = mean_std(&r.map(|x| x as f64));
        assert!(m.abs() < 1e-7 && (s - 1.0).abs() < 1e-6, "{m} {s}");
    }

    #[test]
    fn correlations_of_hand_made_data() {
        assert!((pearson(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]) - 1.0).abs() < 1e-12);
        assert!((pearson(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert_eq!(ranks(&[10.0, 30.0, 20.0, 20.0]), [1.0, 4.0, 2.5, 2.5]);
        // Monotone but not linear: Spearman 1, Pearson below 1.
        let x = [1.0, 2.0, 3.0, 4.0];
        let y = [1.0, 4.0, 9.0, 100.0];
        assert!((pearson(&ranks(&x), &ranks(&y)) - 1.0).abs() < 1e-12);
        assert!(pearson(&x, &y) < 0.9);
    }
}
