//! [`Tables`] as text: Markdown (Table 2, Table 3 and the cells short of
//! seeds, each apart; [`super::document`] puts them together), CSV (one file per table, full precision)
//! and LaTeX (booktabs tables and a list of the cells short of seeds, apart or
//! together).
//!
//! For: layout only; every number comes from [`super::tables`].
//! Not for: computing anything.
//!
//! Markdown and LaTeX print returns and percentages to 0.01 (as the paper),
//! signed differences with a sign, p-values to 0.001 (`<0.001` below), and a
//! missing value or a baseline's n as "—" (LaTeX `---`). CSV leaves a missing
//! value empty, so
//! that every field is a number or nothing; it prints numbers in Rust's
//! shortest round-trip form, except p-values: seven significant digits in
//! exponent form (`5.653840e-2`), which tiny ones need.
//!
//! A rating row of another rater protocol than the paper's says so after
//! its algorithm (`RbRL (floor)`, Table 3: after its task); the CSV files
//! have a `protocol` column (empty for a baseline), last, so that the
//! columns before it stay where they were. The floor and ceiling table
//! ([`markdown_floor_ceiling`], `floor_ceiling.csv`) prints the class
//! shares of the ratings as whole percent joined by `/` (`71/20/6/3`),
//! and its CSV the counts as well (`710/200/60/30`).

use super::tables::{FloorCeilingRow, MissingRun, PairedRow, Tables};
use super::{Algorithm, Protocol};
use std::fmt::Write;

const DASH: &str = "—";

fn fixed(x: Option<f64>) -> Option<String> {
    x.map(|x| format!("{x:.2}"))
}

fn signed(x: Option<f64>) -> Option<String> {
    // Rounds first, so that −0.001 prints as +0.00, not -0.00.
    x.map(|x| format!("{:+.2}", (x * 100.0).round() / 100.0 + 0.0))
}

fn p_value(p: Option<f64>) -> Option<String> {
    p.map(|p| {
        if p < 0.001 {
            "<0.001".into()
        } else {
            format!("{p:.3}")
        }
    })
}

fn mean_se(s: Option<super::stats::Summary>, pm: &str) -> Option<String> {
    s.map(|s| format!("{:.2}{pm}{:.2}", s.mean, s.se))
}

/// ` (calibrated)` after a name for a protocol other than the paper's.
fn protocol_suffix(p: Option<Protocol>) -> String {
    match p {
        Some(p) if p != Protocol::Paper => format!(" ({p})"),
        _ => String::new(),
    }
}

/// `RbRL`, `RbRL (floor)`: the algorithm with its protocol unless the paper's.
pub(super) fn label(a: Algorithm, p: Option<Protocol>) -> String {
    format!("{}{}", a.label(), protocol_suffix(p))
}

fn missing_line(m: &MissingRun) -> String {
    let a = label(m.algorithm, m.protocol);
    match m.n {
        Some(n) => format!("{} {a} n={n}: {}", m.task, m.reason),
        None => format!("{} {a}: {}", m.task, m.reason),
    }
}

fn protocol_field(p: Option<Protocol>) -> String {
    p.map(|p| p.name().to_string()).unwrap_or_default()
}

fn n_text(n: Option<u32>, none: &str) -> String {
    n.map_or_else(|| none.to_string(), |n| n.to_string())
}

fn cell(x: Option<String>) -> String {
    x.unwrap_or_else(|| DASH.into())
}

pub(super) fn esc(s: &str) -> String {
    s.replace('|', "\\|")
}

/// `## Table 2` with its note.
pub fn markdown_table2(t: &Tables) -> String {
    let mut out = String::new();
    out += "## Table 2: final return, mean ± SE over seeds\n\n";
    out += "| task | algorithm | n | seeds | ours | paper | Δ | Δ/SE |\n";
    out += "|---|---|---:|---:|---:|---:|---:|---:|\n";
    for r in &t.table2 {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} |",
            esc(&r.task),
            label(r.algorithm, r.protocol),
            n_text(r.n, DASH),
            r.seeds,
            cell(mean_se(r.ours, " ± ")),
            cell(mean_se(r.paper, " ± ")),
            cell(signed(r.diff())),
            cell(signed(r.z())),
        );
    }
    out += "\nΔ: ours − paper; Δ/SE: Δ over √(SE_ours² + SE_paper²). The paper's numbers are over 10 seeds.\n";
    if t.table2.iter().any(|r| r.n.is_none()) {
        out += "PPO and Random are baselines: no rating classes (n —), no paper number.\n";
    }
    if t.table2.iter().any(|r| r.protocol == Some(Protocol::Floor)) {
        out += "(floor): the same algorithm rated by a simulated rater that draws every class \
                uniformly at random, so its reward model learns nothing of the task; no paper \
                number.\n";
    }
    if t.table2
        .iter()
        .any(|r| matches!(r.protocol, Some(Protocol::Calibrated | Protocol::External)))
    {
        out += "(calibrated): the simulated rater's bins at the quantiles of recent returns; \
                (external): rated by people or another program; no mark: the paper's \
                equal-width bins. The paper's number is beside each.\n";
    }
    out
}

/// `## Table 3` with its note.
pub fn markdown_table3(t: &Tables) -> String {
    let mut out = String::new();
    out += "## Table 3: improvement of RbRL-KL over RbRL (%)\n\n";
    out += "| task | n | ours (%) | Welch p | paper (%) | Δ (pp) | paper's Welch p |\n";
    out += "|---|---:|---:|---:|---:|---:|---:|\n";
    for r in &t.table3 {
        let _ = writeln!(
            out,
            "| {}{} | {} | {} | {} | {} | {} | {} |",
            esc(&r.task),
            protocol_suffix(Some(r.protocol)),
            r.n,
            cell(fixed(r.ours_pct)),
            cell(p_value(r.ours_welch.map(|w| w.p))),
            cell(fixed(r.paper_pct)),
            cell(signed(r.diff_pp())),
            cell(p_value(r.paper_welch.map(|w| w.p))),
        );
    }
    out += "\nImprovement: 100 (mean RbRL-KL − mean RbRL) / mean RbRL. Welch p: two-sided, \
            RbRL-KL against RbRL. Paper: Table 3 as printed; its p from Table 2's mean ± SE \
            with 10 seeds per cell.\n";
    out
}

fn share_text(x: Option<f64>) -> Option<String> {
    x.map(|x| format!("{:.0} %", 100.0 * x))
}

fn flags_text(r: &FloorCeilingRow) -> String {
    r.ratings.flags().join("; ")
}

/// `## Floor and ceiling` with its note: every rating cell beside its floor
/// and ceiling, and the class histogram of its ratings.
pub fn markdown_floor_ceiling(t: &Tables) -> String {
    let mut out = String::new();
    out += "## Floor and ceiling, and the ratings given\n\n";
    if t.floor_ceiling.is_empty() {
        out += "No RbRL or RbRL-KL cell has runs.\n";
        return out;
    }
    out += "| task | algorithm | n | seeds | ours | floor | ceiling (PPO) | share | p (> floor) \
            | ratings (%) | flags |\n";
    out += "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|\n";
    for r in &t.floor_ceiling {
        let ratings = match (r.ratings.shares_text(), r.ratings.runs) {
            (Some(s), _) => s,
            (None, 0) => DASH.to_string(),
            (None, _) => "none".to_string(),
        };
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {ratings} | {} |",
            esc(&r.task),
            label(r.algorithm, Some(r.protocol)),
            r.n,
            r.seeds,
            cell(mean_se(r.ours, " ± ")),
            cell(mean_se(r.floor, " ± ")),
            cell(mean_se(r.ceiling, " ± ")),
            cell(share_text(r.share())),
            cell(p_value(r.p_above_floor())),
            esc(&flags_text(r)),
        );
    }
    out += "\nFloor: the floor cell (classes drawn uniformly at random) of the same task, \
            algorithm and n; ceiling: PPO on the true reward of the task; share: (ours − floor) / \
            (ceiling − floor) of the means; p (> floor): Welch's one-sided p of ours above the \
            floor. Ratings: each class's share of the ratings of the finished seeds (their last \
            rating_metrics.csv row), class 0 (the lowest) first. No multi-level information: \
            fewer than two classes hold ≥ 5 % of the ratings. Reward model never fitted: runs \
            whose last row says learned = 0.\n";
    out
}

/// The floor and ceiling table as CSV, one row per rating cell with runs.
pub fn floor_ceiling_csv(t: &Tables) -> String {
    let header = [
        "task",
        "algorithm",
        "n",
        "protocol",
        "seeds",
        "mean",
        "se",
        "floor_seeds",
        "floor_mean",
        "floor_se",
        "ceiling_seeds",
        "ceiling_mean",
        "ceiling_se",
        "share",
        "welch_t_vs_floor",
        "welch_df_vs_floor",
        "p_above_floor",
        "rating_runs",
        "ratings",
        "class_counts",
        "class_pct",
        "classes_over_5pct",
        "no_multi_level",
        "learned_known",
        "never_fitted",
    ];
    let count = |s: Option<super::stats::Summary>| s.map(|s| s.count.to_string());
    csv_text(
        header,
        t.floor_ceiling.iter().map(|r| {
            let w = r.vs_floor;
            let tally = &r.ratings;
            let has = tally.runs > 0;
            [
                r.task.clone(),
                r.algorithm.name().to_string(),
                r.n.to_string(),
                r.protocol.name().to_string(),
                r.seeds.to_string(),
                num(r.ours.map(|s| s.mean)),
                num(r.ours.map(|s| s.se)),
                count(r.floor).unwrap_or_default(),
                num(r.floor.map(|s| s.mean)),
                num(r.floor.map(|s| s.se)),
                count(r.ceiling).unwrap_or_default(),
                num(r.ceiling.map(|s| s.mean)),
                num(r.ceiling.map(|s| s.se)),
                num(r.share()),
                num(w.map(|w| w.t)),
                num(w.map(|w| w.df)),
                num_e(r.p_above_floor()),
                tally.runs.to_string(),
                if has {
                    tally.total().to_string()
                } else {
                    String::new()
                },
                tally.counts_text().unwrap_or_default(),
                tally.shares_text().unwrap_or_default(),
                if has {
                    tally.used_classes().to_string()
                } else {
                    String::new()
                },
                if has {
                    u8::from(tally.no_multi_level()).to_string()
                } else {
                    String::new()
                },
                tally.learned_known.to_string(),
                if tally.learned_known > 0 {
                    tally.never_fitted.to_string()
                } else {
                    String::new()
                },
            ]
        }),
    )
}

fn ci_text(r: &PairedRow) -> Option<String> {
    r.diff.map(|(m, lo, hi)| {
        format!(
            "{} [{}, {}]",
            signed(Some(m)).unwrap_or_default(),
            signed(Some(lo)).unwrap_or_default(),
            signed(Some(hi)).unwrap_or_default()
        )
    })
}

/// RbRL-KL against RbRL paired by seed as Markdown (no heading).
pub fn markdown_paired(t: &Tables) -> String {
    let mut out = String::new();
    if t.paired.is_empty() {
        out += "No task, n and protocol has RbRL and RbRL-KL runs of the same seed.\n";
        return out;
    }
    out += "| task | n | pairs | RbRL | RbRL-KL | KL − RbRL [95 % CI] | % | paper % | Wilcoxon p | Holm p | verdict |\n";
    out += "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|\n";
    for r in &t.paired {
        let verdict = match (r.counted, r.holm_p, r.diff) {
            (false, _, _) => "not counted: no multi-level information".to_string(),
            (true, Some(p), Some((m, _, _))) if p < 0.05 => if m > 0.0 {
                "RbRL-KL better"
            } else {
                "RbRL-KL worse"
            }
            .to_string(),
            (true, Some(_), _) => "no difference shown".to_string(),
            (true, None, _) => DASH.to_string(),
        };
        let _ = writeln!(
            out,
            "| {}{} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {verdict} |",
            esc(&r.task),
            protocol_suffix(Some(r.protocol)),
            r.n,
            r.pairs,
            cell(fixed(r.rbrl_mean)),
            cell(fixed(r.kl_mean)),
            cell(ci_text(r)),
            cell(signed(r.pct)),
            cell(signed(r.paper_pct)),
            cell(p_value(r.wilcoxon.map(|w| w.p))),
            cell(p_value(r.holm_p)),
        );
    }
    let _ = write!(
        out,
        "\nPaired by seed (the two runs of a seed share everything up to the first KL \
         update). Metric: each run's mean of its last {} evaluations. KL − RbRL: the mean \
         of the per-seed differences, with its 95 % percentile bootstrap interval ({} \
         resamples, a fixed seed); %: that difference over RbRL's mean; paper %: Table 3 \
         as printed. Wilcoxon: the exact two-sided signed-rank p; Holm: that p corrected \
         across the rows whose verdict counts (both cells with multi-level ratings), \
         the verdict at Holm p < 0.05.\n",
        super::gather::LAST_EVALS,
        super::paired::RESAMPLES
    );
    out
}

/// The paired comparison as CSV, one row per task × n × protocol with pairs.
pub fn paired_csv(t: &Tables) -> String {
    let header = [
        "task",
        "n",
        "protocol",
        "pairs",
        "rbrl_mean",
        "kl_mean",
        "diff_mean",
        "diff_ci_low",
        "diff_ci_high",
        "diff_pct",
        "paper_improvement_pct",
        "wilcoxon_n",
        "wilcoxon_w_plus",
        "wilcoxon_p",
        "holm_p",
        "counted",
    ];
    csv_text(
        header,
        t.paired.iter().map(|r| {
            let w = r.wilcoxon;
            [
                r.task.clone(),
                r.n.to_string(),
                r.protocol.name().to_string(),
                r.pairs.to_string(),
                num(r.rbrl_mean),
                num(r.kl_mean),
                num(r.diff.map(|d| d.0)),
                num(r.diff.map(|d| d.1)),
                num(r.diff.map(|d| d.2)),
                num(r.pct),
                num(r.paper_pct),
                w.map(|w| w.n.to_string()).unwrap_or_default(),
                num(w.map(|w| w.w_plus)),
                num_e(w.map(|w| w.p)),
                num_e(r.holm_p),
                u8::from(r.counted).to_string(),
            ]
        }),
    )
}

/// The cells short of seeds as a Markdown list (no heading).
pub fn markdown_short_cells(t: &Tables) -> String {
    let mut out = String::new();
    if t.missing.is_empty() {
        let _ = writeln!(out, "None: every cell has {} seeds.", t.expected_seeds);
    } else {
        let _ = writeln!(
            out,
            "Cells with fewer than {} seeds (the tables show {DASH} below 2):\n",
            t.expected_seeds
        );
        for m in &t.missing {
            let _ = writeln!(out, "- {}", esc(&missing_line(m)));
        }
    }
    out
}

/// CSV text: the header, then the rows, written by the `csv` crate (a field
/// is quoted, RFC 4180, where it holds a comma, quote or line break; lines
/// end in `\n`). Numbers come in already formatted, so that their text is
/// ours (see the module docs), not the crate's.
pub(super) fn csv_text<const N: usize>(
    header: [&str; N],
    rows: impl IntoIterator<Item = [String; N]>,
) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record(header).expect("writing CSV to memory");
    for row in rows {
        w.write_record(&row).expect("writing CSV to memory");
    }
    let bytes = w.into_inner().expect("flushing CSV to memory");
    String::from_utf8(bytes).expect("CSV of UTF-8 fields is UTF-8")
}

fn num(x: Option<f64>) -> String {
    x.map(|x| format!("{x}")).unwrap_or_default()
}

fn num_e(x: Option<f64>) -> String {
    x.map(|x| format!("{x:.6e}")).unwrap_or_default()
}

/// Table 2 as CSV, one row per task × algorithm × n.
pub fn table2_csv(t: &Tables) -> String {
    let header = [
        "task",
        "algorithm",
        "n",
        "seeds",
        "mean",
        "se",
        "paper_mean",
        "paper_se",
        "diff",
        "z",
        "protocol",
    ];
    csv_text(
        header,
        t.table2.iter().map(|r| {
            [
                r.task.clone(),
                r.algorithm.name().to_string(),
                n_text(r.n, ""),
                r.seeds.to_string(),
                num(r.ours.map(|s| s.mean)),
                num(r.ours.map(|s| s.se)),
                num(r.paper.map(|s| s.mean)),
                num(r.paper.map(|s| s.se)),
                num(r.diff()),
                num(r.z()),
                protocol_field(r.protocol),
            ]
        }),
    )
}

/// Table 3 as CSV, one row per task × n.
pub fn table3_csv(t: &Tables) -> String {
    let header = [
        "task",
        "n",
        "improvement_pct",
        "welch_t",
        "welch_df",
        "welch_p",
        "paper_improvement_pct",
        "diff_pp",
        "paper_welch_p",
        "protocol",
    ];
    csv_text(
        header,
        t.table3.iter().map(|r| {
            let w = r.ours_welch;
            [
                r.task.clone(),
                r.n.to_string(),
                num(r.ours_pct),
                num(w.map(|w| w.t)),
                num(w.map(|w| w.df)),
                num_e(w.map(|w| w.p)),
                num(r.paper_pct),
                num(r.diff_pp()),
                num_e(r.paper_welch.map(|w| w.p)),
                r.protocol.name().to_string(),
            ]
        }),
    )
}

/// The cells short of seeds as CSV (n empty for a baseline).
pub fn missing_csv(t: &Tables) -> String {
    csv_text(
        ["task", "algorithm", "n", "seeds", "reason", "protocol"],
        t.missing.iter().map(|m| {
            [
                m.task.clone(),
                m.algorithm.name().to_string(),
                n_text(m.n, ""),
                m.seeds.to_string(),
                m.reason.clone(),
                protocol_field(m.protocol),
            ]
        }),
    )
}

/// Escapes LaTeX's special characters in text.
pub fn latex_escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '\\' => out += r"\textbackslash{}",
            '~' => out += r"\textasciitilde{}",
            '^' => out += r"\textasciicircum{}",
            '&' | '%' | '$' | '#' | '_' | '{' | '}' => {
                out.push('\\');
                out.push(ch);
            }
            _ => out.push(ch),
        }
    }
    out
}

fn math(x: Option<String>) -> String {
    x.map_or_else(|| "---".into(), |x| format!("${x}$"))
}

/// Table 2 and Table 3 as booktabs `table` environments, then the cells
/// short of seeds under `\paragraph{Missing runs}`.
pub fn latex(t: &Tables) -> String {
    let mut out = latex_table2(t);
    out += "\n";
    out += &latex_table3(t);
    out += "\n";
    out += &latex_short_cells(t);
    out
}

/// Table 2 as a booktabs `table` environment.
pub fn latex_table2(t: &Tables) -> String {
    let mut out = String::new();
    out += "\\begin{table}[ht]\n\\centering\n";
    out += "\\caption{Final return, mean $\\pm$ SE over seeds, beside the paper's Table~2 (10 seeds); \
            $\\Delta$ = ours $-$ paper, $\\Delta/\\mathrm{SE}$ over $\\sqrt{\\mathrm{SE}_\\mathrm{ours}^2 + \
            \\mathrm{SE}_\\mathrm{paper}^2}$.}\n";
    out += "\\label{tab:report-returns}\n\\begin{tabular}{llrrrrrr}\n\\toprule\n";
    out += "Task & Algorithm & $n$ & Seeds & Ours & Paper & $\\Delta$ & $\\Delta/\\mathrm{SE}$ \\\\\n\\midrule\n";
    for (i, r) in t.table2.iter().enumerate() {
        if i > 0 && t.table2[i - 1].task != r.task {
            out += "\\midrule\n";
        }
        let _ = writeln!(
            out,
            "{} & {} & {} & {} & {} & {} & {} & {} \\\\",
            latex_escape(&r.task),
            label(r.algorithm, r.protocol),
            n_text(r.n, "---"),
            r.seeds,
            math(mean_se(r.ours, " \\pm ")),
            math(mean_se(r.paper, " \\pm ")),
            math(signed(r.diff())),
            math(signed(r.z())),
        );
    }
    out += "\\bottomrule\n\\end{tabular}\n\\end{table}\n";
    out
}

/// Table 3 as a booktabs `table` environment.
pub fn latex_table3(t: &Tables) -> String {
    let p = |x: Option<f64>| math(p_value(x));
    let mut out = String::new();
    out += "\\begin{table}[ht]\n\\centering\n";
    out +=
        "\\caption{Improvement of RbRL-KL over RbRL (\\%) with Welch's two-sided $p$, beside the \
            paper's Table~3 (its $p$ from Table~2, 10 seeds per cell).}\n";
    out += "\\label{tab:report-improvement}\n\\begin{tabular}{lrrrrrr}\n\\toprule\n";
    out += "Task & $n$ & Ours (\\%) & $p$ & Paper (\\%) & $\\Delta$ (pp) & Paper's $p$ \\\\\n\\midrule\n";
    for r in &t.table3 {
        let _ = writeln!(
            out,
            "{}{} & {} & {} & {} & {} & {} & {} \\\\",
            latex_escape(&r.task),
            protocol_suffix(Some(r.protocol)),
            r.n,
            math(fixed(r.ours_pct)),
            p(r.ours_welch.map(|w| w.p)),
            math(fixed(r.paper_pct)),
            math(signed(r.diff_pp())),
            p(r.paper_welch.map(|w| w.p)),
        );
    }
    out += "\\bottomrule\n\\end{tabular}\n\\end{table}\n";
    out
}

/// The cells short of seeds under `\paragraph{Missing runs}`.
pub fn latex_short_cells(t: &Tables) -> String {
    let mut out = String::from("\\paragraph{Missing runs}\n");
    if t.missing.is_empty() {
        let _ = writeln!(out, "None: every cell has {} seeds.", t.expected_seeds);
    } else {
        out += "\\begin{itemize}\n";
        for m in &t.missing {
            let _ = writeln!(out, "\\item {}", latex_escape(&missing_line(m)));
        }
        out += "\\end{itemize}\n";
    }
    out
}

#[cfg(test)]
#[path = "render_tests.rs"]
mod tests;
