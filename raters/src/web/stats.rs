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

use crate::store::Counts;
use serde_json::{json, Value};
use std::io::Write;
use std::path::Path;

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

    /// Appends the row (and the header first if the file is new), synced.
    pub fn append(&self, path: &Path) -> std::io::Result<()> {
        let new = !path.exists();
        let mut f = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)?;
        let alpha = self.alpha.map(|a| format!("{a:?}")).unwrap_or_default();
        let mut line = String::new();
        if new {
            line.push_str(METRICS_HEADER);
            line.push('\n');
        }
        line.push_str(&format!(
            "{},{},{},{},{},{},{alpha}\n",
            self.unix_time,
            self.segments,
            self.ratings,
            self.raters,
            self.aggregated,
            self.delivered
        ));
        f.write_all(line.as_bytes())?;
        f.sync_data()
    }
}

/// `/api/stats`.
pub fn stats_json(c: &Counts, per_rater: &[(String, usize)], alpha: Option<f64>) -> Value {
    json!({
        "segments": c.segments,
        "waiting": c.waiting,
        "ratings": c.ratings,
        "raters": c.raters,
        "aggregated": c.aggregated,
        "delivered": c.delivered,
        "alpha": alpha,
        "per_rater": per_rater.iter().map(|(n, k)| json!({"name": n, "ratings": k})).collect::<Vec<_>>(),
    })
}

/// The `/stats` page: plain HTML, no script, names escaped.
pub fn stats_html(c: &Counts, per_rater: &[(String, usize)], alpha: Option<f64>) -> String {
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
<p><a href="/">Back to rating</a></p>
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
}
