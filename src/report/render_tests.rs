//! Exact output of [`super`] for a small synthetic set: two tasks, n = 3, 4,
//! both algorithms, one cell with too few seeds and one absent. Every cell
//! has four seeds with deviations (−3, 1, 1, 1)·k from its mean, so its SE is
//! exactly k (s² = 12k²/3, SE = 2k/2). The expected numbers were computed
//! independently in Python: scipy.stats.ttest_ind(kl, rbrl, equal_var=False)
//! for our p, scipy.stats.ttest_ind_from_stats(m_kl, se_kl·√10, 10, m_rb,
//! se_rb·√10, 10, equal_var=False) for the paper's, repr() for CSV numbers.

use super::*;
use crate::report::paper::PaperTable;
use crate::report::ratings::Tally;
use crate::report::tables::{baseline, build, cell, Cell, Grid};
use crate::report::Algorithm::{Ppo, Rbrl, RbrlKl};
use crate::report::Protocol;

/// The three Markdown parts as `report.md` once was: Table 2, Table 3, the
/// cells short of seeds under `## Missing runs`.
fn markdown(t: &Tables) -> String {
    let mut out = markdown_table2(t);
    out += "\n";
    out += &markdown_table3(t);
    out += "\n## Missing runs\n\n";
    out += &markdown_short_cells(t);
    out
}

fn synthetic() -> Tables {
    let cells = [
        cell(
            "ball_in_cup-catch",
            RbrlKl,
            3,
            &[872.0, 824.0, 872.0, 872.0],
        ), // 860 ± 12
        cell("ball_in_cup-catch", Rbrl, 3, &[685.0, 705.0, 705.0, 705.0]), // 700 ± 5
        cell("ball_in_cup-catch", Rbrl, 4, &[800.0, f64::NAN]),
        cell("cartpole-balance", Rbrl, 3, &[295.0, 355.0, 355.0, 355.0]), // 340 ± 15
        cell("cartpole-balance", RbrlKl, 3, &[340.0, 420.0, 420.0, 420.0]), // 400 ± 20
        cell("cartpole-balance", Rbrl, 4, &[382.0, 406.0, 406.0, 406.0]), // 400 ± 6
        cell("cartpole-balance", RbrlKl, 4, &[396.0, 428.0, 428.0, 428.0]), // 420 ± 8
    ];
    build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 4).unwrap()
}

#[test]
fn markdown_exact() {
    let want = "\
## Table 2: final return, mean ± SE over seeds

| task | algorithm | n | seeds | ours | paper | Δ | Δ/SE |
|---|---|---:|---:|---:|---:|---:|---:|
| cartpole-balance | RbRL | 3 | 4 | 340.00 ± 15.00 | 341.50 ± 47.77 | -1.50 | -0.03 |
| cartpole-balance | RbRL | 4 | 4 | 400.00 ± 6.00 | 402.55 ± 60.65 | -2.55 | -0.04 |
| cartpole-balance | RbRL-KL | 3 | 4 | 400.00 ± 20.00 | 394.62 ± 41.30 | +5.38 | +0.12 |
| cartpole-balance | RbRL-KL | 4 | 4 | 420.00 ± 8.00 | 417.54 ± 58.89 | +2.46 | +0.04 |
| ball_in_cup-catch | RbRL | 3 | 4 | 700.00 ± 5.00 | 706.20 ± 104.26 | -6.20 | -0.06 |
| ball_in_cup-catch | RbRL | 4 | 1 | — | 789.30 ± 84.62 | — | — |
| ball_in_cup-catch | RbRL-KL | 3 | 4 | 860.00 ± 12.00 | 856.25 ± 77.26 | +3.75 | +0.05 |
| ball_in_cup-catch | RbRL-KL | 4 | 0 | — | 861.47 ± 33.34 | — | — |

Δ: ours − paper; Δ/SE: Δ over √(SE_ours² + SE_paper²). The paper's numbers are over 10 seeds.

## Table 3: improvement of RbRL-KL over RbRL (%)

| task | n | ours (%) | Welch p | paper (%) | Δ (pp) | paper's Welch p |
|---|---:|---:|---:|---:|---:|---:|
| cartpole-balance | 3 | 17.65 | 0.057 | 15.54 | +2.11 | 0.412 |
| cartpole-balance | 4 | 5.00 | 0.096 | 3.72 | +1.28 | 0.861 |
| ball_in_cup-catch | 3 | 22.86 | <0.001 | 21.27 | +1.59 | 0.264 |
| ball_in_cup-catch | 4 | — | — | 9.14 | — | 0.443 |

Improvement: 100 (mean RbRL-KL − mean RbRL) / mean RbRL. Welch p: two-sided, RbRL-KL against RbRL. \
Paper: Table 3 as printed; its p from Table 2's mean ± SE with 10 seeds per cell.

## Missing runs

Cells with fewer than 4 seeds (the tables show — below 2):

- ball_in_cup-catch RbRL n=4: 1 of 4 seeds (at least 2 needed); 1 non-finite return dropped
- ball_in_cup-catch RbRL-KL n=4: absent
";
    assert_eq!(markdown(&synthetic()), want);
}

#[test]
fn csv_exact() {
    let t = synthetic();
    assert_eq!(
        table2_csv(&t),
        "\
task,algorithm,n,seeds,mean,se,paper_mean,paper_se,diff,z,protocol
cartpole-balance,rbrl,3,4,340,15,341.5,47.77,-1.5,-0.029958249915478116,paper
cartpole-balance,rbrl,4,4,400,6,402.55,60.65,-2.5500000000000114,-0.04184027494406042,paper
cartpole-balance,rbrl-kl,3,4,400,20,394.62,41.3,5.3799999999999955,0.11724249672552157,paper
cartpole-balance,rbrl-kl,4,4,420,8,417.54,58.89,2.4599999999999795,0.04139260757584834,paper
ball_in_cup-catch,rbrl,3,4,700,5,706.2,104.26,-6.2000000000000455,-0.059398452488096797,paper
ball_in_cup-catch,rbrl,4,1,,,789.3,84.62,,,paper
ball_in_cup-catch,rbrl-kl,3,4,860,12,856.25,77.26,3.75,0.04796232721724662,paper
ball_in_cup-catch,rbrl-kl,4,0,,,861.47,33.34,,,paper
"
    );
    assert_eq!(
        table3_csv(&t),
        "\
task,n,improvement_pct,welch_t,welch_df,welch_p,paper_improvement_pct,diff_pp,paper_welch_p,protocol
cartpole-balance,3,17.647058823529413,2.4,5.5637982195845685,5.653840e-2,15.54,2.107058823529414,4.115002e-1,paper
cartpole-balance,4,5,2,5.56379821958457,9.615916e-2,3.72,1.2799999999999998,8.612393e-1,paper
ball_in_cup-catch,3,22.857142857142858,12.307692307692308,4.011188614765227,2.463357e-4,21.27,1.587142857142858,2.639304e-1,paper
ball_in_cup-catch,4,,,,,9.14,,4.432424e-1,paper
"
    );
    assert_eq!(
        missing_csv(&t),
        "\
task,algorithm,n,seeds,reason,protocol
ball_in_cup-catch,rbrl,4,1,1 of 4 seeds (at least 2 needed); 1 non-finite return dropped,paper
ball_in_cup-catch,rbrl-kl,4,0,absent,paper
"
    );
}

#[test]
fn latex_exact() {
    let want = r"\begin{table}[ht]
\centering
\caption{Final return, mean $\pm$ SE over seeds, beside the paper's Table~2 (10 seeds); $\Delta$ = ours $-$ paper, $\Delta/\mathrm{SE}$ over $\sqrt{\mathrm{SE}_\mathrm{ours}^2 + \mathrm{SE}_\mathrm{paper}^2}$.}
\label{tab:report-returns}
\begin{tabular}{llrrrrrr}
\toprule
Task & Algorithm & $n$ & Seeds & Ours & Paper & $\Delta$ & $\Delta/\mathrm{SE}$ \\
\midrule
cartpole-balance & RbRL & 3 & 4 & $340.00 \pm 15.00$ & $341.50 \pm 47.77$ & $-1.50$ & $-0.03$ \\
cartpole-balance & RbRL & 4 & 4 & $400.00 \pm 6.00$ & $402.55 \pm 60.65$ & $-2.55$ & $-0.04$ \\
cartpole-balance & RbRL-KL & 3 & 4 & $400.00 \pm 20.00$ & $394.62 \pm 41.30$ & $+5.38$ & $+0.12$ \\
cartpole-balance & RbRL-KL & 4 & 4 & $420.00 \pm 8.00$ & $417.54 \pm 58.89$ & $+2.46$ & $+0.04$ \\
\midrule
ball\_in\_cup-catch & RbRL & 3 & 4 & $700.00 \pm 5.00$ & $706.20 \pm 104.26$ & $-6.20$ & $-0.06$ \\
ball\_in\_cup-catch & RbRL & 4 & 1 & --- & $789.30 \pm 84.62$ & --- & --- \\
ball\_in\_cup-catch & RbRL-KL & 3 & 4 & $860.00 \pm 12.00$ & $856.25 \pm 77.26$ & $+3.75$ & $+0.05$ \\
ball\_in\_cup-catch & RbRL-KL & 4 & 0 & --- & $861.47 \pm 33.34$ & --- & --- \\
\bottomrule
\end{tabular}
\end{table}

\begin{table}[ht]
\centering
\caption{Improvement of RbRL-KL over RbRL (\%) with Welch's two-sided $p$, beside the paper's Table~3 (its $p$ from Table~2, 10 seeds per cell).}
\label{tab:report-improvement}
\begin{tabular}{lrrrrrr}
\toprule
Task & $n$ & Ours (\%) & $p$ & Paper (\%) & $\Delta$ (pp) & Paper's $p$ \\
\midrule
cartpole-balance & 3 & $17.65$ & $0.057$ & $15.54$ & $+2.11$ & $0.412$ \\
cartpole-balance & 4 & $5.00$ & $0.096$ & $3.72$ & $+1.28$ & $0.861$ \\
ball\_in\_cup-catch & 3 & $22.86$ & $<0.001$ & $21.27$ & $+1.59$ & $0.264$ \\
ball\_in\_cup-catch & 4 & --- & --- & $9.14$ & --- & $0.443$ \\
\bottomrule
\end{tabular}
\end{table}

\paragraph{Missing runs}
\begin{itemize}
\item ball\_in\_cup-catch RbRL n=4: 1 of 4 seeds (at least 2 needed); 1 non-finite return dropped
\item ball\_in\_cup-catch RbRL-KL n=4: absent
\end{itemize}
";
    assert_eq!(latex(&synthetic()), want);
}

#[test]
fn nothing_missing() {
    let cells = [cell("walker-walk", Rbrl, 3, &[1.0, 2.0])];
    let t = build(&cells, &Grid::empty(), &PaperTable::bundled(), 2).unwrap();
    let t = Tables {
        missing: vec![],
        ..t
    }; // RbRL-KL is absent; pretend it is not
    assert!(markdown(&t).ends_with("## Missing runs\n\nNone: every cell has 2 seeds.\n"));
    assert!(latex(&t).ends_with("\\paragraph{Missing runs}\nNone: every cell has 2 seeds.\n"));
}

#[test]
fn escaping() {
    assert_eq!(latex_escape("ball_in_cup-catch"), r"ball\_in\_cup-catch");
    assert_eq!(
        latex_escape(r"a&b%c$d#e{f}g~h^i\j"),
        r"a\&b\%c\$d\#e\{f\}g\textasciitilde{}h\textasciicircum{}i\textbackslash{}j"
    );
    assert_eq!(
        csv_text(
            ["a", "b"],
            [
                ["plain".to_string(), "a,b".to_string()],
                ["say \"hi\"".to_string(), "two\nlines".to_string()],
            ]
        ),
        "a,b\nplain,\"a,b\"\n\"say \"\"hi\"\"\",\"two\nlines\"\n"
    );
    let t = build(
        &[cell("odd|task,x", Rbrl, 3, &[1.0, 3.0])],
        &Grid::paper(),
        &PaperTable::bundled(),
        2,
    )
    .unwrap();
    assert!(markdown(&t).contains("| odd\\|task,x | RbRL | 3 | 2 | 2.00 ± 1.00 | — | — | — |\n"));
    assert!(table2_csv(&t).contains("\n\"odd|task,x\",rbrl,3,2,2,1,,,,,paper\n"));
    assert!(
        signed(Some(-0.001)) == Some("+0.00".into())
            && signed(Some(-0.006)) == Some("-0.01".into())
    );
}

#[test]
fn baselines_show_without_n() {
    let cells = [
        cell("walker-walk", Rbrl, 3, &[1.0, 3.0]),
        baseline("walker-walk", Ppo, &[900.0, 902.0]),
    ];
    let t = build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 3).unwrap();
    let md = markdown_table2(&t);
    assert!(
        md.contains("| walker-walk | PPO | — | 2 | 901.00 ± 1.00 | — | — | — |\n"),
        "{md}"
    );
    assert!(
        md.ends_with("PPO and Random are baselines: no rating classes (n —), no paper number.\n")
    );
    assert!(table2_csv(&t).ends_with("\nwalker-walk,ppo,,2,901,1,,,,,\n"));
    assert!(latex_table2(&t)
        .contains("walker-walk & PPO & --- & 2 & $901.00 \\pm 1.00$ & --- & --- & --- \\\\\n"));
    assert!(missing_csv(&t).contains("\nwalker-walk,ppo,,2,2 of 3 seeds,\n"));
    assert!(markdown_short_cells(&t).contains("- walker-walk PPO: 2 of 3 seeds\n"));
}

/// cartpole-balance n = 4: RbRL with the paper's rater (100, 200, 300: 200 ±
/// 100/√3), its floor (0, 50, 100: 50 ± 50/√3), RbRL-KL with the calibrated
/// rater (300, 400, 500) and no floor, PPO (490, 510: 500 ± 10).
fn with_floor() -> Tables {
    let tally = |classes: &[u64], learned_known, never_fitted| Tally {
        runs: 3,
        classes: classes.to_vec(),
        learned_known,
        never_fitted,
    };
    let cells = [
        Cell {
            ratings: tally(&[710, 200, 60, 30], 3, 0),
            ..cell("cartpole-balance", Rbrl, 4, &[100.0, 200.0, 300.0])
        },
        Cell {
            protocol: Some(Protocol::Floor),
            ratings: tally(&[250, 250, 250, 250], 3, 1),
            ..cell("cartpole-balance", Rbrl, 4, &[0.0, 50.0, 100.0])
        },
        Cell {
            protocol: Some(Protocol::Calibrated),
            ratings: tally(&[970, 30, 0, 0], 0, 0),
            ..cell("cartpole-balance", RbrlKl, 4, &[300.0, 400.0, 500.0])
        },
        baseline("cartpole-balance", Ppo, &[490.0, 510.0]),
    ];
    build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 3).unwrap()
}

#[test]
fn floor_and_ceiling_markdown_exact() {
    // Share (200 − 50) / (500 − 50) = 1/3; p: scipy.stats.ttest_ind([100, 200,
    // 300], [0, 50, 100], equal_var=False, alternative="greater").pvalue =
    // 0.05223944334236094.
    let want = "\
## Floor and ceiling, and the ratings given

| task | algorithm | n | seeds | ours | floor | ceiling (PPO) | share | p (> floor) | ratings (%) | flags |
|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|
| cartpole-balance | RbRL | 4 | 3 | 200.00 ± 57.74 | 50.00 ± 28.87 | 500.00 ± 10.00 | 33 % | 0.052 | 71/20/6/3 |  |
| cartpole-balance | RbRL (floor) | 4 | 3 | 50.00 ± 28.87 | — | 500.00 ± 10.00 | — | — | 25/25/25/25 | reward model never fitted (1 of 3 runs) |
| cartpole-balance | RbRL-KL (calibrated) | 4 | 3 | 400.00 ± 57.74 | — | 500.00 ± 10.00 | — | — | 97/3/0/0 | no multi-level information |
";
    let md = markdown_floor_ceiling(&with_floor());
    assert!(md.starts_with(want), "{md}");
    assert!(md.contains("Welch's one-sided p of ours above the floor."));
    let t2 = markdown_table2(&with_floor());
    for row in [
        "| cartpole-balance | RbRL | 4 | 3 | 200.00 ± 57.74 | 402.55 ± 60.65 | -202.55 | -2.42 |\n",
        "| cartpole-balance | RbRL (floor) | 4 | 3 | 50.00 ± 28.87 | — | — | — |\n",
        "| cartpole-balance | RbRL (calibrated) | 4 | 0 | — | 402.55 ± 60.65 | — | — |\n",
        "| cartpole-balance | RbRL-KL | 4 | 0 | — | 417.54 ± 58.89 | — | — |\n",
        "| cartpole-balance | RbRL-KL (calibrated) | 4 | 3 | 400.00 ± 57.74 | 417.54 ± 58.89 | -17.54 | -0.21 |\n",
    ] {
        assert!(t2.contains(row), "{row}{t2}");
    }
    assert!(t2.contains("(floor): the same algorithm rated by a simulated rater"));
    let t3 = markdown_table3(&with_floor());
    assert!(
        t3.contains("| cartpole-balance (calibrated) | 4 | — | — | 3.72 | — | 0.861 |\n"),
        "{t3}"
    );
    assert!(markdown_short_cells(&with_floor())
        .contains("- cartpole-balance RbRL (calibrated) n=4: absent\n"));
    let none = build(&[], &Grid::empty(), &PaperTable::bundled(), 1).unwrap();
    assert_eq!(
        markdown_floor_ceiling(&none),
        "## Floor and ceiling, and the ratings given\n\nNo RbRL or RbRL-KL cell has runs.\n"
    );
}

#[test]
fn floor_and_ceiling_csv_exact() {
    // 100/√3 and 50/√3 (within 1 ulp of Python's statistics.stdev / √3), the
    // Welch t of the floor test (scipy: 2.3237900077244498), its df 50/17 (1 ulp
    // below Python's 2.9411764705882355) and its one-sided p (scipy, as above).
    assert_eq!(
        floor_ceiling_csv(&with_floor()),
        "\
task,algorithm,n,protocol,seeds,mean,se,floor_seeds,floor_mean,floor_se,ceiling_seeds,ceiling_mean,\
ceiling_se,share,welch_t_vs_floor,welch_df_vs_floor,p_above_floor,rating_runs,ratings,class_counts,\
class_pct,classes_over_5pct,no_multi_level,learned_known,never_fitted
cartpole-balance,rbrl,4,paper,3,200,57.735026918962575,3,50,28.867513459481287,2,500,10,\
0.3333333333333333,2.32379000772445,2.941176470588235,5.223944e-2,3,1000,710/200/60/30,71/20/6/3,3,0,3,0
cartpole-balance,rbrl,4,floor,3,50,28.867513459481287,,,,2,500,10,,,,,3,1000,250/250/250/250,\
25/25/25/25,4,0,3,1
cartpole-balance,rbrl-kl,4,calibrated,3,400,57.735026918962575,,,,2,500,10,,,,,3,1000,970/30/0/0,\
97/3/0/0,1,1,0,
"
    );
}
