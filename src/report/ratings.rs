//! The ratings a run was given, from its `rating_metrics.csv`, and their
//! class histogram over a cell's finished seeds.
//!
//! For: the last row of a run's `rating_metrics.csv` ([`RunRatings`]: the
//! cumulative count of each class, and whether the reward model had
//! learned), and a cell's sum of them ([`Tally`]: shares in percent, the
//! "no multi-level information" flag, the runs whose reward model never
//! fitted).
//! Not for: where the runs are ([`super::gather`]) or layout ([`super::render`]).
//!
//! The file has one row per rating round, with the header
//! `round,env_steps,ratings_total,ratings_round,class_0,...,class_{n-1},fit_epochs,
//! fit_loss,fit_accuracy,fit_balanced_accuracy,learned,fit_s,wait_s,pearson,
//! spearman,selection_score`; `class_i` counts the ratings of class i so far,
//! so the last row is the run's histogram. Columns are read by name: older
//! runs lack `fit_balanced_accuracy` and `learned`, and only `class_0`,
//! `class_1`, ... (consecutive from 0) and `learned` are read.

use mlrl_shared::{input_error, InputError};
use std::path::Path;

/// The file's name in a run directory (the learner writes it).
pub const RATING_METRICS: &str = "rating_metrics.csv";

/// A class needs at least this share of a cell's ratings (in percent) to
/// count as used; fewer than two used classes is "no multi-level information".
pub const MIN_CLASS_SHARE_PCT: u64 = 5;

/// The last row of one run's `rating_metrics.csv`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunRatings {
    /// Ratings of each class so far, class 0 (the lowest) first.
    pub classes: Vec<u64>,
    /// The row's `learned` (whether the reward model had fitted); `None`
    /// where the file has no such column or the field is empty.
    pub learned: Option<bool>,
}

/// Reads `dir/rating_metrics.csv`: `Ok(None)` if there is no such file or
/// it has no rows; an error naming the file if it does not parse.
pub fn read(dir: &Path) -> Result<Option<RunRatings>, InputError> {
    let path = dir.join(RATING_METRICS);
    match std::fs::read_to_string(&path) {
        Ok(text) => parse(&text, &path),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(input_error!("cannot read {}: {e}", path.display())),
    }
}

/// Parses a `rating_metrics.csv`'s text (see the module docs); `path`
/// names it in errors. Blank lines are skipped; only the last row is read
/// past its shape.
pub fn parse(text: &str, path: &Path) -> Result<Option<RunRatings>, InputError> {
    let file = path.display();
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let mut records = reader.records();
    let Some(header) = records.next() else {
        return Ok(None);
    };
    let header = header.map_err(|e| input_error!("{file}: {e}"))?;
    let column = |name: &str| header.iter().position(|h| h == name);
    let classes: Vec<usize> = (0..).map_while(|i| column(&format!("class_{i}"))).collect();
    if classes.is_empty() {
        return Err(input_error!(
            "{file}: the header has no class_0 column (expected round,env_steps,ratings_total,\
             ratings_round,class_0,...)"
        ));
    }
    let learned = column("learned");
    let mut last = None;
    for record in records {
        let record = record.map_err(|e| input_error!("{file}: {e}"))?;
        if !record.iter().all(str::is_empty) {
            last = Some(record);
        }
    }
    let Some(row) = last else { return Ok(None) };
    let line = row.position().map_or(0, |p| p.line());
    let field = |i: usize| row.get(i).unwrap_or("");
    let bad = |name: &str, value: &str, what: &str| {
        input_error!("{file}: line {line}: {name} is {value:?}, not {what}")
    };
    let mut counts = Vec::with_capacity(classes.len());
    for (k, &i) in classes.iter().enumerate() {
        let v = field(i);
        counts.push(
            v.parse::<u64>()
                .map_err(|_| bad(&format!("class_{k}"), v, "a count"))?,
        );
    }
    let learned = match learned.map(field) {
        None | Some("") => None,
        Some("1") | Some("true") => Some(true),
        Some("0") | Some("false") => Some(false),
        Some(v) => return Err(bad("learned", v, "0 or 1")),
    };
    Ok(Some(RunRatings {
        classes: counts,
        learned,
    }))
}

/// The ratings of a cell's finished runs, summed.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Tally {
    /// Finished runs with a `rating_metrics.csv` row.
    pub runs: usize,
    /// Ratings of each class over those runs, class 0 first.
    pub classes: Vec<u64>,
    /// Runs whose last row has `learned`.
    pub learned_known: usize,
    /// Of those, the runs whose last row has `learned = 0`: the reward
    /// model never fitted, so the policy trained on a model that learned nothing.
    pub never_fitted: usize,
}

impl Tally {
    /// Adds one run's last row.
    pub fn add(&mut self, r: &RunRatings) {
        self.runs += 1;
        if self.classes.len() < r.classes.len() {
            self.classes.resize(r.classes.len(), 0);
        }
        for (sum, c) in self.classes.iter_mut().zip(&r.classes) {
            *sum += c;
        }
        if let Some(learned) = r.learned {
            self.learned_known += 1;
            self.never_fitted += usize::from(!learned);
        }
    }

    /// All ratings.
    pub fn total(&self) -> u64 {
        self.classes.iter().sum()
    }

    /// Each class's share of the ratings in percent; `None` without ratings.
    pub fn shares_pct(&self) -> Option<Vec<f64>> {
        let total = self.total();
        (total > 0).then(|| {
            self.classes
                .iter()
                .map(|&c| 100.0 * c as f64 / total as f64)
                .collect()
        })
    }

    /// The shares rounded to whole percent (half away from zero), class 0
    /// first, joined by `/`: `71/20/6/3`. `None` without ratings.
    pub fn shares_text(&self) -> Option<String> {
        let shares = self.shares_pct()?;
        let parts: Vec<String> = shares
            .iter()
            .map(|s| format!("{}", s.round() as u64))
            .collect();
        Some(parts.join("/"))
    }

    /// The counts joined by `/`: `710/200/60/30`; `None` without runs.
    pub fn counts_text(&self) -> Option<String> {
        (self.runs > 0).then(|| {
            let parts: Vec<String> = self.classes.iter().map(u64::to_string).collect();
            parts.join("/")
        })
    }

    /// How many classes hold at least [`MIN_CLASS_SHARE_PCT`] % of the
    /// ratings (exactly, in integers).
    pub fn used_classes(&self) -> usize {
        let total = self.total();
        self.classes
            .iter()
            .filter(|&&c| total > 0 && 100 * c >= MIN_CLASS_SHARE_PCT * total)
            .count()
    }

    /// "No multi-level information": the cell has runs with ratings
    /// files, and fewer than two classes hold ≥ 5 % of their ratings (so
    /// also when there are no ratings at all).
    pub fn no_multi_level(&self) -> bool {
        self.runs > 0 && self.used_classes() < 2
    }

    /// The flags to print, in order: no multi-level information; the reward
    /// model never fitted in k of m runs. Empty if none.
    pub fn flags(&self) -> Vec<String> {
        let mut out = Vec::new();
        if self.no_multi_level() {
            out.push(if self.total() == 0 {
                "no multi-level information (no ratings)".to_string()
            } else {
                "no multi-level information".to_string()
            });
        }
        if self.never_fitted > 0 {
            out.push(format!(
                "reward model never fitted ({} of {} runs)",
                self.never_fitted, self.learned_known
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "round,env_steps,ratings_total,ratings_round,class_0,class_1,class_2,\
                          class_3,fit_epochs,fit_loss,fit_accuracy,fit_balanced_accuracy,learned,\
                          fit_s,wait_s,pearson,spearman,selection_score";

    fn p(text: &str) -> Result<Option<RunRatings>, InputError> {
        parse(text, Path::new("r/rating_metrics.csv"))
    }

    fn tally(counts: &[&[u64]]) -> Tally {
        let mut t = Tally::default();
        for c in counts {
            t.add(&RunRatings {
                classes: c.to_vec(),
                learned: None,
            });
        }
        t
    }

    #[test]
    fn the_last_row_by_column_name() {
        let text = format!(
            "{HEADER}\n1,1000,100,100,50,30,15,5,10,0.9,0.5,0.4,1,2.0,0.1,0.3,0.2,0.1\n\
             2,2000,200,100,120,50,20,10,10,0.8,0.6,0.5,0,2.0,0.1,0.3,0.2,0.1\n\n"
        );
        assert_eq!(
            p(&text).unwrap(),
            Some(RunRatings {
                classes: vec![120, 50, 20, 10],
                learned: Some(false)
            })
        );
        // An older file: no fit_balanced_accuracy, no learned.
        let old = "round,env_steps,ratings_total,ratings_round,class_0,class_1,class_2,fit_epochs,\
                   fit_loss,fit_accuracy,fit_s,wait_s,pearson,spearman,selection_score\n\
                   1,500,9,9,7,2,0,3,1.0,0.5,0.1,0.1,,,\n";
        assert_eq!(
            p(old).unwrap(),
            Some(RunRatings {
                classes: vec![7, 2, 0],
                learned: None
            })
        );
        assert_eq!(p("").unwrap(), None);
        assert_eq!(p(&format!("{HEADER}\n")).unwrap(), None);
        assert_eq!(read(Path::new("/nonexistent-run")).unwrap(), None);
    }

    #[test]
    fn bad_files_name_the_file_line_and_column() {
        assert_eq!(
            p("round,env_steps\n1,2\n").unwrap_err().0,
            "r/rating_metrics.csv: the header has no class_0 column (expected round,env_steps,\
             ratings_total,ratings_round,class_0,...)"
        );
        let text = format!("{HEADER}\n1,1000,100,100,50,x,15,5,10,0.9,0.5,0.4,1,2,0,0,0,0\n");
        assert_eq!(
            p(&text).unwrap_err().0,
            "r/rating_metrics.csv: line 2: class_1 is \"x\", not a count"
        );
        let text = format!("{HEADER}\n1,1000,100,100,50,30,15,5,10,0.9,0.5,0.4,2,2,0,0,0,0\n");
        assert_eq!(
            p(&text).unwrap_err().0,
            "r/rating_metrics.csv: line 2: learned is \"2\", not 0 or 1"
        );
    }

    #[test]
    fn shares_and_the_five_percent_flag() {
        // Two runs summed: 700 + 10, 190 + 10, ... = 710/200/60/30 of 1000.
        let t = tally(&[&[700, 190, 60, 20], &[10, 10, 0, 10]]);
        assert_eq!((t.runs, t.total()), (2, 1000));
        assert_eq!(t.classes, [710, 200, 60, 30]);
        assert_eq!(t.shares_text().as_deref(), Some("71/20/6/3"));
        assert_eq!(t.counts_text().as_deref(), Some("710/200/60/30"));
        assert_eq!(t.used_classes(), 3);
        assert!(!t.no_multi_level());
        // 97/3/0/0: one class above 5 %: flagged.
        let t = tally(&[&[97, 3, 0, 0]]);
        assert_eq!(t.shares_text().as_deref(), Some("97/3/0/0"));
        assert_eq!(t.used_classes(), 1);
        assert!(t.no_multi_level());
        assert_eq!(t.flags(), ["no multi-level information"]);
        // 80/15/5/0: exactly 5 % counts: not flagged.
        let t = tally(&[&[160, 30, 10, 0]]);
        assert_eq!(t.shares_text().as_deref(), Some("80/15/5/0"));
        assert_eq!(t.used_classes(), 3);
        assert!(!t.no_multi_level());
        assert!(t.flags().is_empty());
        // Just under 5 % (49 of 1000) does not count.
        let t = tally(&[&[951, 49]]);
        assert_eq!((t.used_classes(), t.no_multi_level()), (1, true));
        // No ratings at all, and no runs with a file.
        let t = tally(&[&[0, 0, 0]]);
        assert_eq!(t.shares_text(), None);
        assert_eq!(t.flags(), ["no multi-level information (no ratings)"]);
        let t = Tally::default();
        assert_eq!((t.shares_text(), t.counts_text()), (None, None));
        assert!(!t.no_multi_level() && t.flags().is_empty());
    }

    #[test]
    fn runs_whose_reward_model_never_fitted() {
        let mut t = Tally::default();
        for learned in [Some(true), Some(false), None, Some(false)] {
            t.add(&RunRatings {
                classes: vec![5, 5],
                learned,
            });
        }
        assert_eq!((t.runs, t.learned_known, t.never_fitted), (4, 3, 2));
        assert_eq!(t.flags(), ["reward model never fitted (2 of 3 runs)"]);
    }
}
