//! The rows of `mlrl report`'s tables, computed from in-memory results.
//!
//! For: turning [`Cell`]s (one per task × algorithm × n, one final return per
//! seed) into [`Tables`]: Table 2 (mean ± SE beside the paper's), Table 3
//! (percentage improvement of RbRL-KL over RbRL and Welch's p, beside the
//! paper's) and the list of missing runs. Pure; [`super::render`] formats.
//! Not for: reading run directories (the command gathers cells), or layout.
//!
//! The grid of rows is a [`Grid`] (tasks × n, both of the paper's
//! algorithms); every grid cell gets a row. Baselines (PPO, random) have no
//! n: a task gets one row per baseline that has a cell, after its RbRL and
//! RbRL-KL rows, with no paper number. A cell with fewer than two finite
//! returns has no mean ± SE and shows as missing; it and any cell with fewer
//! seeds than expected are listed in [`Tables::missing`], never an error.
//! Non-finite returns are dropped and counted there. Two cells with the same
//! key, or an n on the wrong kind of algorithm, are an error.

use super::paper::PaperTable;
use super::stats::{welch, Summary, Welch};
use super::{Algorithm, BASELINES, PAPER_ALGORITHMS};
use mlrl_shared::config::TASKS;
use mlrl_shared::{input_error, InputError};

/// One experiment's results: the final return of each seed.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    pub task: String,
    pub algorithm: Algorithm,
    /// Number of rating classes; `None` for a baseline, which has none.
    pub n: Option<u32>,
    /// One final return per seed, in any order.
    pub final_returns: Vec<f64>,
}

/// Which rows the tables have: every task × n, for both of the paper's algorithms.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    pub tasks: Vec<String>,
    pub ns: Vec<u32>,
}

impl Grid {
    /// The paper's: the six tasks in its order (which is `TASKS`'), n = 3..6.
    #[cfg_attr(not(test), allow(dead_code))] // the tests use it; kept as API
    pub fn paper() -> Grid {
        Grid {
            tasks: TASKS.iter().map(|t| t.to_string()).collect(),
            ns: vec![3, 4, 5, 6],
        }
    }

    /// The tasks and n values that `cells` mention: tasks in `TASKS` order,
    /// then others alphabetically; n ascending.
    pub fn of(cells: &[Cell]) -> Grid {
        Grid::union(
            &Grid {
                tasks: vec![],
                ns: vec![],
            },
            cells,
        )
    }

    /// This grid with the tasks and n values of `cells` added, ordered as in [`Grid::of`].
    pub fn union(&self, cells: &[Cell]) -> Grid {
        let mut tasks: Vec<String> = self.tasks.clone();
        tasks.extend(cells.iter().map(|c| c.task.clone()));
        let rank = |t: &String| TASKS.iter().position(|k| k == t).unwrap_or(TASKS.len());
        tasks.sort_by(|a, b| (rank(a), a).cmp(&(rank(b), b)));
        tasks.dedup();
        let mut ns: Vec<u32> = self.ns.clone();
        ns.extend(cells.iter().filter_map(|c| c.n));
        ns.sort_unstable();
        ns.dedup();
        Grid { tasks, ns }
    }
}

/// One row of Table 2.
#[derive(Clone, Debug, PartialEq)]
pub struct Table2Row {
    pub task: String,
    pub algorithm: Algorithm,
    /// `None` for a baseline.
    pub n: Option<u32>,
    /// Finite final returns (seeds) we have.
    pub seeds: usize,
    /// Ours; `None` below two seeds.
    pub ours: Option<Summary>,
    /// The paper's Table 2; `None` if it has none (or it is unknown).
    pub paper: Option<Summary>,
}

impl Table2Row {
    /// Ours − paper, in return units.
    pub fn diff(&self) -> Option<f64> {
        Some(self.ours?.mean - self.paper?.mean)
    }

    /// The difference in units of its standard error `√(se_ours² + se_paper²)`;
    /// `None` if both standard errors are zero.
    pub fn z(&self) -> Option<f64> {
        let (o, p) = (self.ours?, self.paper?);
        let se = (o.se * o.se + p.se * p.se).sqrt();
        (se > 0.0).then(|| (o.mean - p.mean) / se)
    }
}

/// One row of Table 3: RbRL-KL against RbRL for one task and n.
#[derive(Clone, Debug, PartialEq)]
pub struct Table3Row {
    pub task: String,
    pub n: u32,
    /// `100 (mean_kl − mean_rbrl) / mean_rbrl` of ours; `None` if a side is
    /// missing or RbRL's mean is 0.
    pub ours_pct: Option<f64>,
    /// Welch's test of ours, RbRL-KL minus RbRL.
    pub ours_welch: Option<Welch>,
    /// Table 3 as printed.
    pub paper_pct: Option<f64>,
    /// Welch's test on the paper's Table 2 (mean ± SE, 10 seeds each).
    pub paper_welch: Option<Welch>,
}

impl Table3Row {
    /// Ours − paper, in percentage points.
    pub fn diff_pp(&self) -> Option<f64> {
        Some(self.ours_pct? - self.paper_pct?)
    }
}

/// A grid cell without the expected number of seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct MissingRun {
    pub task: String,
    pub algorithm: Algorithm,
    /// `None` for a baseline.
    pub n: Option<u32>,
    /// Finite final returns we have.
    pub seeds: usize,
    /// Why it is listed, e.g. `absent`, `1 of 10 seeds (at least 2 needed)`,
    /// `7 of 10 seeds`, with `; 2 non-finite returns dropped` where that applies.
    pub reason: String,
}

/// Everything `mlrl report` shows, rows in grid order (task, then algorithm
/// for Table 2, then n; baselines after the paper's two).
#[derive(Clone, Debug, PartialEq)]
pub struct Tables {
    /// The seeds each cell should have (the paper's 10, usually).
    pub expected_seeds: usize,
    pub table2: Vec<Table2Row>,
    pub table3: Vec<Table3Row>,
    pub missing: Vec<MissingRun>,
}

/// Builds the tables for `grid ∪ cells` ([`Grid::union`]) from `cells`, with
/// `paper` beside them. Error only for two cells with the same task,
/// algorithm and n, and for a cell of RbRL or RbRL-KL without an n or of a
/// baseline with one.
pub fn build(
    cells: &[Cell],
    grid: &Grid,
    paper: &PaperTable,
    expected_seeds: usize,
) -> Result<Tables, InputError> {
    for (i, c) in cells.iter().enumerate() {
        let n = match c.n {
            Some(n) => format!(" n={n}"),
            None => String::new(),
        };
        if c.n.is_some() != c.algorithm.uses_ratings() {
            let why = if c.algorithm.uses_ratings() {
                "learns from ratings and needs a number of classes"
            } else {
                "is a baseline without rating classes"
            };
            return Err(input_error!(
                "result set for {} {}{n}: {} {why}",
                c.task,
                c.algorithm,
                c.algorithm.label()
            ));
        }
        if cells[..i]
            .iter()
            .any(|d| d.task == c.task && d.algorithm == c.algorithm && d.n == c.n)
        {
            return Err(input_error!(
                "two result sets for {} {}{n}: one per task, algorithm and n expected",
                c.task,
                c.algorithm,
            ));
        }
    }
    let grid = grid.union(cells);
    let find = |task: &str, a: Algorithm, n: Option<u32>| {
        cells
            .iter()
            .find(|c| c.task == task && c.algorithm == a && c.n == n)
    };
    let mut tables = Tables {
        expected_seeds,
        table2: Vec::new(),
        table3: Vec::new(),
        missing: Vec::new(),
    };
    for task in &grid.tasks {
        let paper_rows = PAPER_ALGORITHMS
            .into_iter()
            .flat_map(|a| grid.ns.iter().map(move |&n| (a, Some(n))));
        let baseline_rows = BASELINES
            .into_iter()
            .filter(|&b| find(task, b, None).is_some())
            .map(|b| (b, None));
        for (a, n) in paper_rows.chain(baseline_rows) {
            let (seeds, ours, reason) = summarise(find(task, a, n), expected_seeds);
            if let Some(reason) = reason {
                tables.missing.push(MissingRun {
                    task: task.clone(),
                    algorithm: a,
                    n,
                    seeds,
                    reason,
                });
            }
            tables.table2.push(Table2Row {
                task: task.clone(),
                algorithm: a,
                n,
                seeds,
                ours,
                paper: n.and_then(|n| paper.result(task, a, n)),
            });
        }
        for &n in &grid.ns {
            let ours_of = |a: Algorithm| {
                tables
                    .table2
                    .iter()
                    .find(|r| &r.task == task && r.algorithm == a && r.n == Some(n))
                    .and_then(|r| r.ours)
            };
            let (rb, kl) = (ours_of(Algorithm::Rbrl), ours_of(Algorithm::RbrlKl));
            let (prb, pkl) = (
                paper.result(task, Algorithm::Rbrl, n),
                paper.result(task, Algorithm::RbrlKl, n),
            );
            tables.table3.push(Table3Row {
                task: task.clone(),
                n,
                ours_pct: improvement_pct(rb, kl),
                ours_welch: kl.zip(rb).and_then(|(k, r)| welch(&k, &r)),
                paper_pct: paper.improvement_pct(task, n),
                paper_welch: pkl.zip(prb).and_then(|(k, r)| welch(&k, &r)),
            });
        }
    }
    Ok(tables)
}

/// One grid cell's finite seed count, summary (two seeds or more) and, if it
/// is to be listed as missing, why.
fn summarise(cell: Option<&Cell>, expected: usize) -> (usize, Option<Summary>, Option<String>) {
    let Some(cell) = cell else {
        return (0, None, Some("absent".into()));
    };
    let finite: Vec<f64> = cell
        .final_returns
        .iter()
        .copied()
        .filter(|x| x.is_finite())
        .collect();
    let (seeds, dropped) = (finite.len(), cell.final_returns.len() - finite.len());
    let ours = Summary::of(&finite);
    let mut reasons = Vec::new();
    if ours.is_none() {
        reasons.push(format!("{seeds} of {expected} seeds (at least 2 needed)"));
    } else if seeds < expected {
        reasons.push(format!("{seeds} of {expected} seeds"));
    }
    if dropped > 0 {
        let s = if dropped == 1 { "" } else { "s" };
        reasons.push(format!("{dropped} non-finite return{s} dropped"));
    }
    (
        seeds,
        ours,
        (!reasons.is_empty()).then(|| reasons.join("; ")),
    )
}

/// `100 (kl − rbrl) / rbrl` of the means; `None` if either is missing or
/// RbRL's mean is 0.
fn improvement_pct(rbrl: Option<Summary>, kl: Option<Summary>) -> Option<f64> {
    let (r, k) = (rbrl?.mean, kl?.mean);
    (r != 0.0).then(|| 100.0 * (k - r) / r)
}

/// A rated cell (n given) of `final_returns`, for tests here and in render.
#[cfg(test)]
pub(crate) fn cell(task: &str, algorithm: Algorithm, n: u32, final_returns: &[f64]) -> Cell {
    Cell {
        task: task.into(),
        algorithm,
        n: Some(n),
        final_returns: final_returns.to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Algorithm::{Rbrl, RbrlKl};

    #[test]
    fn grid_orders_tasks_as_the_paper_then_by_name() {
        let cells = [
            cell("zeta-task", Rbrl, 5, &[]),
            cell("walker-walk", Rbrl, 3, &[]),
            cell("alpha-task", RbrlKl, 3, &[]),
            cell("cartpole-balance", Rbrl, 4, &[]),
        ];
        let g = Grid::of(&cells);
        assert_eq!(
            g.tasks,
            ["cartpole-balance", "walker-walk", "alpha-task", "zeta-task"]
        );
        assert_eq!(g.ns, [3, 4, 5]);
        let g = Grid::paper().union(&cells);
        assert_eq!(g.tasks.len(), 8);
        assert_eq!(g.tasks[..6], TASKS);
        assert_eq!(g.ns, [3, 4, 5, 6]);
    }

    #[test]
    fn rows_statistics_and_missing_runs() {
        let paper = PaperTable::bundled();
        let cells = [
            // RbRL n=3: mean 400, s² = 200/2 = 100, SE = 10/√3.
            cell("walker-walk", Rbrl, 3, &[390.0, 400.0, 410.0]),
            cell("walker-walk", RbrlKl, 3, &[500.0, 520.0, f64::NAN]),
            cell("walker-walk", RbrlKl, 4, &[700.0]),
        ];
        let t = build(&cells, &Grid::of(&cells), &paper, 3).unwrap();
        let keys: Vec<(Algorithm, Option<u32>)> =
            t.table2.iter().map(|r| (r.algorithm, r.n)).collect();
        let keys_want = [(Rbrl, 3), (Rbrl, 4), (RbrlKl, 3), (RbrlKl, 4)].map(|(a, n)| (a, Some(n)));
        assert_eq!(keys, keys_want);
        let r = &t.table2[0];
        assert_eq!((r.seeds, r.ours.unwrap().mean), (3, 400.0));
        assert!((r.ours.unwrap().se - 10.0 / 3f64.sqrt()).abs() < 1e-12);
        assert_eq!(r.paper, paper.result("walker-walk", Rbrl, 3));
        assert!((r.diff().unwrap() - (400.0 - 633.34)).abs() < 1e-9);
        let z = (400.0 - 633.34) / (100.0 / 3.0 + 49.35f64 * 49.35).sqrt();
        assert!((r.z().unwrap() - z).abs() < 1e-12);
        assert_eq!(t.table2[3].ours, None); // one seed
        let names: Vec<(Algorithm, u32, &str)> = t
            .missing
            .iter()
            .map(|m| (m.algorithm, m.n.unwrap(), m.reason.as_str()))
            .collect();
        assert_eq!(
            names,
            [
                (Rbrl, 4, "absent"),
                (RbrlKl, 3, "2 of 3 seeds; 1 non-finite return dropped"),
                (RbrlKl, 4, "1 of 3 seeds (at least 2 needed)"),
            ]
        );
        let r3 = &t.table3[0];
        assert_eq!(r3.ours_pct, Some(27.5)); // (510 − 400)/400
        let w = r3.ours_welch.unwrap();
        // KL: mean 510, s² = 200, SE² = 100; RbRL: SE² = 100/3.
        assert!((w.t - 110.0 / (100.0f64 + 100.0 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(r3.paper_pct, Some(14.35));
        assert!((r3.diff_pp().unwrap() - (27.5 - 14.35)).abs() < 1e-12);
        let pw = r3.paper_welch.unwrap();
        assert!(
            (pw.t - (724.21 - 633.34) / (31.04f64.powi(2) + 49.35f64.powi(2)).sqrt()).abs() < 1e-12
        );
        assert_eq!((t.table3[1].ours_pct, t.table3[1].ours_welch), (None, None));
    }

    #[test]
    fn zero_baseline_and_unknown_paper_cell() {
        let cells = [
            cell("quadruped-walk", Rbrl, 5, &[0.0, 0.0]),
            cell("quadruped-walk", RbrlKl, 5, &[1.0, 3.0]),
        ];
        let t = build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 2).unwrap();
        assert!(t.missing.is_empty());
        let r = &t.table3[0];
        assert_eq!((r.ours_pct, r.paper_pct, r.paper_welch), (None, None, None));
        assert_eq!(r.ours_welch.unwrap().t, 2.0); // (2 − 0) / 1
        assert_eq!(t.table2[1].paper, None);
    }

    #[test]
    fn duplicate_cells_are_an_error() {
        let cells = [
            cell("walker-walk", Rbrl, 3, &[1.0, 2.0]),
            cell("walker-walk", Rbrl, 3, &[3.0]),
        ];
        let e = build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 10).unwrap_err();
        assert_eq!(
            e.0,
            "two result sets for walker-walk rbrl n=3: one per task, algorithm and n expected"
        );
    }

    #[test]
    fn baselines_get_one_row_per_task_without_paper_numbers() {
        use Algorithm::{Ppo, Random};
        let baseline = |a, xs: &[f64]| Cell {
            n: None,
            ..cell("walker-walk", a, 0, xs)
        };
        let cells = [
            baseline(Random, &[40.0, 44.0]),
            cell("walker-walk", Rbrl, 3, &[390.0, 400.0, 410.0]),
            baseline(Ppo, &[900.0]),
        ];
        let t = build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 2).unwrap();
        let keys: Vec<(Algorithm, Option<u32>)> =
            t.table2.iter().map(|r| (r.algorithm, r.n)).collect();
        assert_eq!(
            keys,
            [
                (Rbrl, Some(3)),
                (RbrlKl, Some(3)),
                (Ppo, None),
                (Random, None)
            ]
        );
        let random = &t.table2[3];
        assert_eq!((random.seeds, random.paper), (2, None));
        assert_eq!(random.ours.unwrap().mean, 42.0);
        assert_eq!(random.diff(), None);
        let missing: Vec<(Algorithm, Option<u32>, &str)> = t
            .missing
            .iter()
            .map(|m| (m.algorithm, m.n, m.reason.as_str()))
            .collect();
        assert_eq!(
            missing,
            [
                (RbrlKl, Some(3), "absent"),
                (Ppo, None, "1 of 2 seeds (at least 2 needed)")
            ]
        );
        assert_eq!(t.table3.len(), 1, "Table 3 compares the paper's two only");
        // An n on a baseline, or none on RbRL, is a caller's mistake.
        let e = build(
            &[cell("walker-walk", Ppo, 3, &[1.0])],
            &Grid::paper(),
            &PaperTable::bundled(),
            2,
        )
        .unwrap_err();
        assert_eq!(
            e.0,
            "result set for walker-walk ppo n=3: PPO is a baseline without rating classes"
        );
        let e = build(
            &[Cell {
                n: None,
                ..cell("walker-walk", RbrlKl, 0, &[1.0])
            }],
            &Grid::paper(),
            &PaperTable::bundled(),
            2,
        )
        .unwrap_err();
        assert!(e
            .0
            .ends_with("RbRL-KL learns from ratings and needs a number of classes"));
    }
}
