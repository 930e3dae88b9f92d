//! `report.md` and `missing.csv`: the report as one document, and the runs
//! that do not count.
//!
//! For: composing what [`super::render`] makes of the tables with the run
//! list of [`super::gather`] and links to the figures. Pure text.
//! Not for: computing numbers or writing files.

use super::gather::{Gathered, Run, Source};
use super::paper::PaperTable;
use super::render::{self, csv_text, esc};
use super::tables::Tables;
use std::fmt::Write;

/// A figure the command wrote, as paths relative to the report folder.
#[derive(Clone, Debug, PartialEq)]
pub struct Figure {
    pub title: String,
    pub svg: String,
    /// `None` if no PNG was made.
    pub png: Option<String>,
}

/// Everything `report.md` shows.
pub struct Document<'a> {
    /// The folder reported on, as the user named it.
    pub dir: &'a str,
    pub gathered: &'a Gathered,
    pub tables: &'a Tables,
    /// The paper's numbers and where they came from.
    pub paper: &'a PaperTable,
    pub paper_source: &'a str,
    /// One per task × n, in table order.
    pub figures: &'a [Figure],
    pub overview: Option<&'a Figure>,
    /// Why there are no PNGs, if there are none.
    pub png_skipped: Option<&'a str>,
}

/// The header's line naming the rater protocols of the runs, e.g.
/// `Rater protocols: paper (24 runs), calibrated (24 runs), floor (12 runs).`
pub fn protocols_line(g: &Gathered) -> String {
    let counts = g.protocol_counts();
    if counts.is_empty() {
        return "Rater protocols: none (no RbRL or RbRL-KL runs).".to_string();
    }
    let parts: Vec<String> = counts
        .iter()
        .map(|(p, k)| {
            let s = if *k == 1 { "" } else { "s" };
            format!("{p} ({k} run{s})")
        })
        .collect();
    format!("Rater protocols: {}.", parts.join(", "))
}

/// One line: newlines (multi-line parse errors) become spaces.
fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The key fields of a run as text: task, algorithm, n, seed (empty if unknown).
fn key_fields(run: &Run) -> [String; 4] {
    match &run.key {
        Some(k) => [
            k.task.clone(),
            k.algorithm.name().to_string(),
            k.n.map(|n| n.to_string()).unwrap_or_default(),
            k.seed.to_string(),
        ],
        None => Default::default(),
    }
}

/// The runs that do not count as CSV: `dir,task,algorithm,n,seed,state,reason`
/// (n empty for a baseline; key fields empty for an unplaced run).
pub fn missing_runs_csv(runs: &[&Run]) -> String {
    let header = ["dir", "task", "algorithm", "n", "seed", "state", "reason"];
    csv_text(
        header,
        runs.iter().map(|run| {
            let [task, algorithm, n, seed] = key_fields(run);
            let why = one_line(&run.outcome.why_missing().unwrap_or_default());
            [
                run.dir.clone(),
                task,
                algorithm,
                n,
                seed,
                run.outcome.state().to_string(),
                why,
            ]
        }),
    )
}

/// A note on the rows of our Table 3 where the paper's printed Table 3 is
/// no rounding of its own Table 2 ([`PaperTable::table3_checks`]); empty if none.
fn table3_caveat(doc: &Document) -> String {
    let odd: Vec<String> = doc
        .paper
        .table3_checks()
        .into_iter()
        .filter(|c| !c.consistent)
        .filter(|c| {
            doc.tables
                .table3
                .iter()
                .any(|r| r.task == c.task && r.n == c.n)
        })
        .map(|c| {
            format!(
                "{} n={} (printed {:.2}, from Table 2 {:.2})",
                esc(&c.task),
                c.n,
                c.printed,
                c.recomputed
            )
        })
        .collect();
    if odd.is_empty() {
        return String::new();
    }
    format!(
        "The paper's Table 3 is not any rounding of its Table 2's means at {}; \
         the paper (%) column is Table 3 as printed.\n",
        odd.join(", ")
    )
}

/// The whole `report.md`.
pub fn markdown(doc: &Document) -> String {
    let g = doc.gathered;
    let missing = g.missing();
    let mut out = String::from("# mlrl report\n\n");
    let what = match &g.source {
        Source::Sweep { name } => format!(
            "sweep `{}` ({} runs planned in manifest.json)",
            esc(name),
            g.runs.len()
        ),
        Source::Run => "one run directory".to_string(),
        Source::Folder => format!("a folder of {} run directories", g.runs.len()),
    };
    let _ = writeln!(out, "Runs from `{}`: {what}.", esc(doc.dir));
    let _ = writeln!(out, "{}", protocols_line(g));
    let _ = writeln!(
        out,
        "Counted: {} of {} runs (finished, with an evaluation); {} not counted (see Missing \
         runs). Seeds per full cell: {}. Paper numbers: {}.\n",
        g.finished(),
        g.runs.len(),
        missing.len(),
        doc.tables.expected_seeds,
        esc(doc.paper_source)
    );
    out += "The final return of a run is the mean evaluation return of the last row of its \
            eval.csv, counted when its status is done.\n\n";
    out += &render::markdown_table2(doc.tables);
    out += "\n";
    out += &render::markdown_table3(doc.tables);
    out += &table3_caveat(doc);
    out += "\n";
    out += &render::markdown_floor_ceiling(doc.tables);
    out += "\n## RbRL-KL against RbRL, paired by seed\n\n";
    out += &render::markdown_paired(doc.tables);
    out += "\n## Missing runs\n\n";
    let _ = writeln!(out, "### Runs not counted ({})\n", missing.len());
    if missing.is_empty() {
        out += "None: every run finished with an evaluation.\n";
    } else {
        out += "| run | task | algorithm | n | seed | why |\n|---|---|---|---:|---:|---|\n";
        for run in &missing {
            let [task, algorithm, n, seed] = key_fields(run).map(|f| esc(&f));
            let why = esc(&one_line(&run.outcome.why_missing().unwrap_or_default()));
            let _ = writeln!(
                out,
                "| {} | {task} | {algorithm} | {n} | {seed} | {why} |",
                esc(&run.dir)
            );
        }
    }
    out += "\n### Cells short of seeds\n\n";
    out += &render::markdown_short_cells(doc.tables);
    out += "\n## Figure 2: learning curves\n\n";
    out += "Mean evaluation return over the finished seeds, ±1 standard error shaded, \
            against environment steps. Seeds are aligned by env_steps; a step that only some \
            seeds reach is drawn if at least half of them do, over those seeds.\n\n";
    if let Some(why) = doc.png_skipped {
        let _ = writeln!(
            out,
            "PNGs were not made ({}); the figures are SVG only.\n",
            esc(why)
        );
    }
    if doc.figures.is_empty() {
        out += "No figures: no run has finished.\n";
    }
    let link = |f: &Figure| {
        let image = f.png.as_deref().unwrap_or(&f.svg);
        format!("![{}]({image}) ([SVG]({}))\n", esc(&f.title), f.svg)
    };
    for f in doc.figures {
        out += &link(f);
        out += "\n";
    }
    if let Some(f) = doc.overview {
        out += "All tasks and n at once:\n\n";
        out += &link(f);
        out += "\n";
    }
    out += "## Files\n\n";
    out += "table2.csv, table3.csv (full precision; Welch's t is RbRL-KL minus RbRL), \
            table2.tex, table3.tex (booktabs; tables.tex has both and the cells short of seeds), missing.csv (the runs not counted), \
            floor_ceiling.csv (every rating cell's floor, ceiling and class histogram), \
            paired.csv (RbRL-KL against RbRL paired by seed), \
            missing_cells.csv (the cells short of seeds), curves/ (the figures).\n";
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::gather::{Outcome, RunKey};
    use crate::report::paper::PaperTable;
    use crate::report::tables::{build, Grid};
    use crate::report::{Algorithm, Protocol};

    fn run(dir: &str, key: Option<(Algorithm, Option<u32>, u64)>, outcome: Outcome) -> Run {
        Run {
            dir: dir.into(),
            key: key.map(|(algorithm, n, seed)| RunKey {
                task: "walker-walk".into(),
                algorithm,
                n,
                protocol: algorithm.uses_ratings().then_some(Protocol::Paper),
                seed,
            }),
            outcome,
            ratings: None,
        }
    }

    #[test]
    fn missing_runs_as_csv_and_markdown() {
        let evals = vec![mlrl_shared::run_dir::EvalRow {
            env_steps: 5,
            episodes: 1,
            return_mean: 3.0,
            return_se: 0.0,
        }];
        let g = Gathered {
            root: "sweep".into(),
            source: Source::Sweep { name: "s|1".into() },
            runs: vec![
                run(
                    "runs/a",
                    Some((Algorithm::Rbrl, Some(3), 0)),
                    Outcome::Finished { evals },
                ),
                run(
                    "runs/b",
                    Some((Algorithm::Ppo, None, 1)),
                    Outcome::Failed {
                        error: Some("a, \"b\"\n  c".into()),
                    },
                ),
                run(
                    "runs/c",
                    None,
                    Outcome::Broken {
                        error: "runs/c/config.toml: bad".into(),
                    },
                ),
            ],
        };
        let missing = g.missing();
        assert_eq!(
            missing_runs_csv(&missing),
            "dir,task,algorithm,n,seed,state,reason\n\
             runs/b,walker-walk,ppo,,1,failed,\"failed: a, \"\"b\"\" c\"\n\
             runs/c,,,,,broken,broken: runs/c/config.toml: bad\n"
        );
        let cells = g.cells();
        let tables = build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 1).unwrap();
        let figures = [Figure {
            title: "walker-walk, n = 3".into(),
            svg: "curves/walker-walk_n3.svg".into(),
            png: None,
        }];
        let md = markdown(&Document {
            dir: "sweep",
            gathered: &g,
            tables: &tables,
            paper: &PaperTable::bundled(),
            paper_source: "configs/paper/results.csv (bundled)",
            figures: &figures,
            overview: None,
            png_skipped: Some("no font found"),
        });
        assert!(md.starts_with(
            "# mlrl report\n\nRuns from `sweep`: sweep `s\\|1` (3 runs planned in manifest.json).\n\
             Rater protocols: paper (1 run).\n\
             Counted: 1 of 3 runs (finished, with an evaluation); 2 not counted (see Missing \
             runs). Seeds per full cell: 1."
        ));
        assert!(md.contains("### Runs not counted (2)\n\n| run | task |"));
        assert!(md.contains("| runs/b | walker-walk | ppo |  | 1 | failed: a, \"b\" c |\n"));
        assert!(md.contains("| runs/c |  |  |  |  | broken: runs/c/config.toml: bad |\n"));
        assert!(md.contains("PNGs were not made (no font found)"));
        assert!(md.contains(
            "![walker-walk, n = 3](curves/walker-walk_n3.svg) ([SVG](curves/walker-walk_n3.svg))\n"
        ));
        let t2 = md.find("## Table 2").unwrap();
        let t3 = md.find("## Table 3").unwrap();
        let fc = md.find("## Floor and ceiling").unwrap();
        let m = md.find("## Missing runs").unwrap();
        let f = md.find("## Figure 2").unwrap();
        assert!(t2 < t3 && t3 < fc && fc < m && m < f);
    }

    #[test]
    fn the_header_names_the_rater_protocols() {
        let key = |algorithm, protocol: Option<Protocol>, seed| RunKey {
            task: "walker-walk".into(),
            algorithm,
            n: protocol.map(|_| 3),
            protocol,
            seed,
        };
        let mut runs = Vec::new();
        for (i, (a, p)) in [
            (Algorithm::Rbrl, Some(Protocol::Paper)),
            (Algorithm::RbrlKl, Some(Protocol::Paper)),
            (Algorithm::Rbrl, Some(Protocol::Floor)),
            (Algorithm::Rbrl, Some(Protocol::Calibrated)),
            (Algorithm::Ppo, None),
        ]
        .into_iter()
        .enumerate()
        {
            runs.push(Run {
                dir: format!("r{i}"),
                key: Some(key(a, p, 0)),
                outcome: Outcome::NotStarted,
                ratings: None,
            });
        }
        let mut g = Gathered {
            root: "x".into(),
            source: Source::Folder,
            runs,
        };
        assert_eq!(
            protocols_line(&g),
            "Rater protocols: paper (2 runs), calibrated (1 run), floor (1 run)."
        );
        g.runs
            .retain(|r| r.key.as_ref().unwrap().protocol.is_none());
        assert_eq!(
            protocols_line(&g),
            "Rater protocols: none (no RbRL or RbRL-KL runs)."
        );
    }
}
