//! What the rating so far amounts to: the `/stats` page (for the people
//! running a study), `/api/stats` (the same as JSON) and `rater_metrics.csv`.
//!
//! `rater_metrics.csv` lives beside `ratings.sqlite` (the run directory, or
//! the state directory of `--segments`); the learner owns `metrics.csv`, so
//! the rater writes its own file. One row per aggregated segment:
//!
//! ```text
//! unix_time,segments,ratings,raters,aggregated,delivered,alpha
//! ```
//!
//! `alpha` is Krippendorff's α (ordinal) over every segment rated by two or
//! more people, empty while there is none.
//!
//! When the store is a run directory's, the page also shows the training's
//! side ([`RunProgress`]): the last row of the learner's
//! `rating_metrics.csv` (ratings used per class, rounds, the reward model's
//! correlation with the true reward) and the run's rating budget.

use crate::store::Counts;
use mlrl_shared::config::Config;
use mlrl_shared::run_dir::CONFIG;
use serde_json::{json, Value};
use std::path::Path;

/// The learner's per-round log in the run directory (columns: round,
/// env_steps, ratings_total, ratings_round, class_0 … class_{n−1}, the fit,
/// pearson, spearman, …; written by the learner's `RoundLog`).
pub const ROUND_METRICS: &str = "rating_metrics.csv";

/// The file name, beside `ratings.sqlite`.
pub use mlrl_shared::run_dir::RATER_METRICS;

pub const METRICS_HEADER: &str = "unix_time,segments,ratings,raters,aggregated,delivered,alpha";

/// One row of `rater_metrics.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct MetricsRow {
    pub unix_time: u64,
    pub segments: usize,
    pub ratings: usize,
    pub raters: usize,
    pub aggregated: usize,
    pub delivered: usize,
    pub alpha: Option<f64>,
}

impl MetricsRow {
    pub fn new(c: &Counts, alpha: Option<f64>) -> MetricsRow {
        MetricsRow {
            unix_time: mlrl_shared::run_dir::now_unix(),
            segments: c.segments,
            ratings: c.ratings,
            raters: c.raters,
            aggregated: c.aggregated,
            delivered: c.delivered,
            alpha,
        }
    }

    /// Appends the row (and the header first if the file is new), synced;
    /// written in one piece when the row is whole.
    pub fn append(&self, path: &Path) -> std::io::Result<()> {
        let new = !path.exists();
        let f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        let mut csv = csv::Writer::from_writer(f);
        if new {
            csv.write_record(METRICS_HEADER.split(','))?;
        }
        let alpha = self.alpha.map(|a| format!("{a:?}")).unwrap_or_default();
        csv.write_record([
            self.unix_time.to_string(),
            self.segments.to_string(),
            self.ratings.to_string(),
            self.raters.to_string(),
            self.aggregated.to_string(),
            self.delivered.to_string(),
            alpha,
        ])?;
        csv.into_inner().map_err(|e| e.into_error())?.sync_data()
    }
}

/// The training's rating progress, as its learner last logged it.
#[derive(Debug, Clone, PartialEq)]
pub struct RunProgress {
    /// Rounds finished.
    pub rounds: u64,
    pub env_steps: u64,
    /// Ratings in the reward model's rated set.
    pub ratings: u64,
    /// Of those, per class (lowest first).
    pub per_class: Vec<u64>,
    /// The run's `rating.budget`, if its config reads.
    pub budget: Option<usize>,
    /// Correlation of the reward model's segment returns with the true ones
    /// on fresh segments (absent when the learner could not compute it).
    pub pearson: Option<f64>,
    pub spearman: Option<f64>,
}

/// What `rating_metrics.csv` in `run_dir` says after its last complete row;
/// `Ok(None)` while there is no file or no row yet.
pub fn run_progress(run_dir: &Path) -> Result<Option<RunProgress>, String> {
    let path = run_dir.join(ROUND_METRICS);
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    // Up to the last newline: the learner may be mid-line.
    let whole = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
    let mut csv = csv::ReaderBuilder::new()
        .flexible(true)
        .from_reader(whole.as_bytes());
    let bad = |e: csv::Error| format!("{}: {e}", path.display());
    let header = csv.headers().map_err(bad)?.clone();
    if header.is_empty() {
        return Ok(None);
    }
    // The last row with every column.
    let mut last = None;
    for record in csv.records() {
        let record = record.map_err(bad)?;
        if record.len() == header.len() {
            last = Some(record);
        }
    }
    let Some(row) = last else {
        return Ok(None);
    };
    let cell = |name: &str| {
        header
            .iter()
            .position(|h| h == name)
            .map(|i| &row[i])
            .ok_or_else(|| format!("{}: no column {name}", path.display()))
    };
    let int = |name: &str| -> Result<u64, String> {
        let c = cell(name)?;
        c.parse()
            .map_err(|_| format!("{}: {name} = {c:?}: expected a count", path.display()))
    };
    let real = |name: &str| -> Result<Option<f64>, String> {
        match cell(name)? {
            "" => Ok(None),
            c => c
                .parse()
                .map(Some)
                .map_err(|_| format!("{}: {name} = {c:?}: expected a number", path.display())),
        }
    };
    let classes = header.iter().filter(|h| h.starts_with("class_")).count();
    let per_class = (0..classes)
        .map(|i| int(&format!("class_{i}")))
        .collect::<Result<Vec<u64>, String>>()?;
    let budget = Config::load(run_dir.join(CONFIG), &[])
        .ok()
        .map(|c| c.rating.budget);
    Ok(Some(RunProgress {
        rounds: int("round")?,
        env_steps: int("env_steps")?,
        ratings: int("ratings_total")?,
        per_class,
        budget,
        pearson: real("pearson")?,
        spearman: real("spearman")?,
    }))
}

/// What the stats page knows of the training: `None` when the store is no
/// run directory's, `Some(None)` while the learner has logged no round.
pub type RunView<'a> = Option<Option<&'a RunProgress>>;

/// `/api/stats` (`run`: the training's progress, `null` without one).
pub fn stats_json(
    c: &Counts,
    per_rater: &[(String, usize)],
    alpha: Option<f64>,
    run: Option<&RunProgress>,
) -> Value {
    json!({
        "segments": c.segments,
        "waiting": c.waiting,
        "ratings": c.ratings,
        "raters": c.raters,
        "aggregated": c.aggregated,
        "delivered": c.delivered,
        "alpha": alpha,
        "per_rater": per_rater.iter().map(|(n, k)| json!({"name": n, "ratings": k})).collect::<Vec<_>>(),
        "run": run.map(|r| json!({
            "rounds": r.rounds,
            "env_steps": r.env_steps,
            "ratings": r.ratings,
            "per_class": r.per_class,
            "budget": r.budget,
            "pearson": r.pearson,
            "spearman": r.spearman,
        })),
    })
}

/// The training's part of the stats page (`labels`: one per class).
fn run_html(run: RunView, labels: &[String]) -> String {
    let Some(run) = run else {
        return String::new();
    };
    let Some(r) = run else {
        return "<h2>The training</h2>\n<p>The training has not finished a round of \
                ratings yet.</p>\n"
            .to_string();
    };
    let used = match r.budget {
        Some(b) => format!("{} of {b}", r.ratings),
        None => r.ratings.to_string(),
    };
    let mut classes = String::new();
    for (i, n) in r.per_class.iter().enumerate() {
        let label = labels
            .get(i)
            .cloned()
            .unwrap_or_else(|| format!("class {i}"));
        classes.push_str(&format!(
            "<tr><td>{}</td><td class=\"num\">{n}</td></tr>\n",
            escape(&label)
        ));
    }
    let corr = match (r.pearson, r.spearman) {
        (Some(p), Some(s)) => format!(
            "<p>How closely the reward the training learned from the ratings \
             follows the task's true reward, on clips nobody rated: \
             <strong>{p:.2}</strong> (Pearson), <strong>{s:.2}</strong> (Spearman; \
             1 is perfect, 0 none).</p>\n"
        ),
        _ => "<p>How closely the learned reward follows the task's true reward: not \
              known yet.</p>\n"
            .to_string(),
    };
    format!(
        "<h2>The training</h2>\n<table class=\"counts\">\n\
         <tr><th>Ratings the training has used</th><td class=\"num\">{used}</td></tr>\n\
         <tr><th>Rounds of questions</th><td class=\"num\">{}</td></tr>\n\
         <tr><th>Steps it has trained</th><td class=\"num\">{}</td></tr>\n\
         </table>\n<h3>Ratings it has used, per button</h3>\n<table class=\"people\">\n\
         <tr><th>Button</th><th>Ratings</th></tr>\n{classes}</table>\n{corr}",
        r.rounds, r.env_steps
    )
}

/// The `/stats` page: plain HTML, no script, names escaped.
pub fn stats_html(
    c: &Counts,
    per_rater: &[(String, usize)],
    alpha: Option<f64>,
    run: RunView,
    labels: &[String],
) -> String {
    let mut rows = String::new();
    for (name, n) in per_rater {
        rows.push_str(&format!(
            "<tr><td>{}</td><td class=\"num\">{n}</td></tr>\n",
            escape(name)
        ));
    }
    if per_rater.is_empty() {
        rows.push_str("<tr><td colspan=\"2\">Nobody has rated yet.</td></tr>\n");
    }
    let agreement = match alpha {
        Some(a) => format!(
            "<p class=\"big\">Agreement: <strong>{a:.2}</strong> ({})</p>",
            agreement_words(a)
        ),
        None => "<p class=\"big\">Agreement: not known yet — it needs clips that \
                 two or more people have rated.</p>"
            .to_string(),
    };
    let training = run_html(run, labels);
    format!(
        r#"<!doctype html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta http-equiv="refresh" content="10">
<title>Rating progress</title>
<link rel="icon" href="/static/icon.svg" type="image/svg+xml">
<link rel="stylesheet" href="/static/style.css">
</head>
<body class="stats">
<main>
<h1>Rating progress</h1>
<table class="counts">
<tr><th>Clips</th><td class="num">{segments}</td></tr>
<tr><th>Clips still waiting for ratings</th><td class="num">{waiting}</td></tr>
<tr><th>Ratings given</th><td class="num">{ratings}</td></tr>
<tr><th>People who signed in</th><td class="num">{raters}</td></tr>
<tr><th>Clips with all their ratings</th><td class="num">{aggregated}</td></tr>
<tr><th>Of those, received by the training</th><td class="num">{delivered}</td></tr>
</table>
<h2>Ratings per person</h2>
<table class="people">
<tr><th>Name</th><th>Ratings</th></tr>
{rows}</table>
<h2>Do the raters agree?</h2>
{agreement}
<p>This is Krippendorff's alpha over the clips rated by more than one person,
counting how far apart two ratings are (neighbouring buttons disagree less than
opposite ones). <strong>1</strong> means everyone chose the same button for the
same clip; <strong>0</strong> means no more agreement than picking at random;
below 0 means people disagree more than chance would. Studies usually want
0.67 or more, and 0.8 to trust the ratings fully.</p>
{training}<p><a href="/">Back to rating</a></p>
</main>
</body>
</html>
"#,
        segments = c.segments,
        waiting = c.waiting,
        ratings = c.ratings,
        raters = c.raters,
        aggregated = c.aggregated,
        delivered = c.delivered,
    )
}

fn agreement_words(a: f64) -> &'static str {
    match a {
        a if a >= 0.8 => "strong",
        a if a >= 0.667 => "fair",
        a if a > 0.0 => "weak",
        _ => "none beyond chance",
    }
}

/// Escapes text for HTML content and attribute values.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn escaping() {
        assert_eq!(
            escape("<b onclick='x'>&\"</b>"),
            "&lt;b onclick=&#39;x&#39;&gt;&amp;&quot;&lt;/b&gt;"
        );
    }

    #[test]
    fn metrics_rows_append_under_one_header() {
        let dir = std::env::temp_dir().join(format!("mlrl-web-metrics-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(RATER_METRICS);
        let mut row = MetricsRow {
            unix_time: 5,
            segments: 3,
            ratings: 4,
            raters: 2,
            aggregated: 1,
            delivered: 0,
            alpha: None,
        };
        row.append(&path).unwrap();
        row.alpha = Some(0.5);
        row.append(&path).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(
            text,
            format!("{METRICS_HEADER}\n5,3,4,2,1,0,\n5,3,4,2,1,0,0.5\n")
        );
    }

    /// The training's progress is the last complete row of the learner's
    /// `rating_metrics.csv`, and the page and API show it.
    #[test]
    fn run_progress_reads_the_last_round() {
        let dir = std::env::temp_dir().join(format!("mlrl-web-run-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(run_progress(&dir), Ok(None), "no file yet");
        let header = "round,env_steps,ratings_total,ratings_round,class_0,class_1,class_2,\
                      fit_epochs,fit_loss,fit_accuracy,fit_s,wait_s,pearson,spearman,selection_score\n";
        let path = dir.join(ROUND_METRICS);
        std::fs::write(&path, header).unwrap();
        assert_eq!(run_progress(&dir), Ok(None), "no round yet");
        let rows = "1,2000,10,10,4,5,1,20,0.9,0.5,0.1,0.2,,,\n\
                    2,4000,20,10,7,9,4,20,0.8,0.6,0.1,0.2,0.8125,0.75,\n\
                    3,6000,30";
        std::fs::write(&path, format!("{header}{rows}")).unwrap();
        let base = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/cartpole-balance.toml");
        let sets = ["rating.budget=40", "rating.round_size=10"].map(String::from);
        let config = Config::load(base, &sets).unwrap();
        std::fs::write(dir.join(CONFIG), config.to_toml_string()).unwrap();
        let want = RunProgress {
            rounds: 2,
            env_steps: 4000,
            ratings: 20,
            per_class: vec![7, 9, 4],
            budget: Some(40),
            pearson: Some(0.8125),
            spearman: Some(0.75),
        };
        let got = run_progress(&dir).unwrap().unwrap();
        assert_eq!(got, want, "the half-written third row is not read");
        let c = Counts::default();
        let labels: Vec<String> = ["bad", "okay", "<good>"].map(String::from).to_vec();
        let html = stats_html(&c, &[], None, Some(Some(&got)), &labels);
        for part in [
            "Ratings the training has used</th><td class=\"num\">20 of 40</td>",
            "Rounds of questions</th><td class=\"num\">2</td>",
            "<tr><td>bad</td><td class=\"num\">7</td></tr>",
            "<tr><td>&lt;good&gt;</td><td class=\"num\">4</td></tr>",
            "<strong>0.81</strong> (Pearson), <strong>0.75</strong> (Spearman",
        ] {
            assert!(html.contains(part), "{part} in {html}");
        }
        let none_yet = stats_html(&c, &[], None, Some(None), &labels);
        assert!(none_yet.contains("has not finished a round"));
        assert!(!stats_html(&c, &[], None, None, &labels).contains("The training"));
        let j = stats_json(&c, &[], None, Some(&got));
        assert_eq!(j["run"]["per_class"], json!([7, 9, 4]));
        assert_eq!(j["run"]["pearson"], json!(0.8125));
        // The first round's correlation is empty: not known.
        std::fs::write(
            &path,
            format!("{header}{}", &rows[..rows.find("2,4000").unwrap()]),
        )
        .unwrap();
        let first = run_progress(&dir).unwrap().unwrap();
        assert_eq!((first.rounds, first.pearson), (1, None));
        std::fs::write(
            &path,
            format!("{header}x,2000,10,10,4,5,1,20,0.9,0.5,0.1,0.2,,,\n"),
        )
        .unwrap();
        assert!(run_progress(&dir).unwrap_err().contains("round = \"x\""));
    }
}
