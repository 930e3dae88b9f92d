//! The rows of `mlrl report`'s tables, computed from in-memory results.
//!
//! For: turning [`Cell`]s (one per task × algorithm × n × rater protocol,
//! one final return per seed) into [`Tables`]: Table 2 (mean ± SE beside the
//! paper's), Table 3 (percentage improvement of RbRL-KL over RbRL and
//! Welch's p, beside the paper's), every rating cell beside its floor and
//! ceiling with its ratings' histogram ([`FloorCeilingRow`]) and the list of
//! missing runs. Pure; [`super::render`] formats.
//! Not for: reading run directories (the command gathers cells), or layout.
//!
//! The grid of rows is a [`Grid`] (tasks × n × the protocols other than the
//! floor, both of the paper's algorithms); every grid cell gets a row, and
//! after it the floor cell of its task, algorithm and n if there is one (a
//! floor is never expected, so never "absent"). Baselines (PPO, random) have
//! no n and no protocol: a task gets one row per baseline that has a cell,
//! after its RbRL and RbRL-KL rows, with no paper number; neither has a
//! floor row. A cell with fewer than two finite returns has no mean ± SE and
//! shows as missing; it and any cell with fewer seeds than expected are
//! listed in [`Tables::missing`], never an error. Non-finite returns are
//! dropped and counted there. Two cells with the same key, or an n or a
//! protocol on the wrong kind of algorithm, are an error.
//!
//! RbRL-KL against RbRL paired by seed ([`PairedRow`], for every task, n
//! and protocol where both have seeds in common): the per-seed difference
//! of the mean of the last evaluations, its mean with a bootstrap interval,
//! Wilcoxon's signed-rank p and that p Holm-corrected across the rows whose
//! verdict counts (both cells with multi-level ratings).
//!
//! The floor of a rating cell is the floor cell (`random_classes`) of its
//! task, algorithm and n; its ceiling is PPO (the true reward) of its task.
//! Its share of the way is `(mean − floor) / (ceiling − floor)` of the
//! means, and whether it is above its floor is Welch's one-sided test of
//! cell > floor ([`Welch::p_greater`]).

use super::paired;
use super::paper::PaperTable;
use super::ratings::Tally;
use super::stats::{welch, Summary, Welch};
use super::{Algorithm, Protocol, BASELINES, PAPER_ALGORITHMS};
use mlrl_shared::config::TASKS;
use mlrl_shared::{input_error, InputError};

/// One experiment's results: the final return of each seed.
#[derive(Clone, Debug, PartialEq)]
pub struct Cell {
    pub task: String,
    pub algorithm: Algorithm,
    /// Number of rating classes; `None` for a baseline, which has none.
    pub n: Option<u32>,
    /// The rater protocol; `None` for a baseline, which has none.
    pub protocol: Option<Protocol>,
    /// One final return per seed, in any order.
    pub final_returns: Vec<f64>,
    /// Per seed, in seed order: the mean of its last evaluations
    /// ([`super::gather::LAST_EVALS`]), the paired comparison's metric.
    pub last_evals: Vec<(u64, f64)>,
    /// The ratings of its finished seeds (empty for a baseline).
    pub ratings: Tally,
}

/// Which rows the tables have: every task × n × protocol, for both of the
/// paper's algorithms.
#[derive(Clone, Debug, PartialEq)]
pub struct Grid {
    pub tasks: Vec<String>,
    pub ns: Vec<u32>,
    /// The rater protocols of the rows, never the floor (floor rows come
    /// with the cells that exist); in [`Protocol`] order.
    pub protocols: Vec<Protocol>,
}

impl Grid {
    /// The paper's: the six tasks in its order (which is `TASKS`'), n = 3..6.
    #[cfg_attr(not(test), allow(dead_code))] // the tests use it; kept as API
    pub fn paper() -> Grid {
        Grid {
            tasks: TASKS.iter().map(|t| t.to_string()).collect(),
            ns: vec![3, 4, 5, 6],
            protocols: vec![Protocol::Paper],
        }
    }

    /// No rows.
    pub fn empty() -> Grid {
        Grid {
            tasks: vec![],
            ns: vec![],
            protocols: vec![],
        }
    }

    /// The tasks, n values and protocols that `cells` mention: tasks in
    /// `TASKS` order, then others alphabetically; n ascending; protocols
    /// other than the floor, the paper's alone if there are none.
    pub fn of(cells: &[Cell]) -> Grid {
        Grid::union(&Grid::empty(), cells)
    }

    /// This grid with the tasks, n values and protocols of `cells` added,
    /// ordered as in [`Grid::of`].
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
        let mut protocols: Vec<Protocol> = self.protocols.clone();
        protocols.extend(cells.iter().filter_map(|c| c.protocol));
        protocols.retain(|&p| p != Protocol::Floor);
        protocols.sort_unstable();
        protocols.dedup();
        if protocols.is_empty() {
            protocols.push(Protocol::Paper);
        }
        Grid {
            tasks,
            ns,
            protocols,
        }
    }
}

/// One row of Table 2.
#[derive(Clone, Debug, PartialEq)]
pub struct Table2Row {
    pub task: String,
    pub algorithm: Algorithm,
    /// `None` for a baseline.
    pub n: Option<u32>,
    /// `None` for a baseline.
    pub protocol: Option<Protocol>,
    /// Finite final returns (seeds) we have.
    pub seeds: usize,
    /// Ours; `None` below two seeds.
    pub ours: Option<Summary>,
    /// The paper's Table 2; `None` if it has none (or it is unknown, or
    /// this is a floor row: the paper has no floor).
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
    /// Never the floor.
    pub protocol: Protocol,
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

/// RbRL-KL against RbRL for one task, n and protocol, seed by seed: the
/// metric is each run's mean of its last evaluations, the difference
/// RbRL-KL − RbRL of the same seed.
#[derive(Clone, Debug, PartialEq)]
pub struct PairedRow {
    pub task: String,
    pub n: u32,
    /// Never the floor.
    pub protocol: Protocol,
    /// Seeds finished in both cells.
    pub pairs: usize,
    /// The metric's mean over those seeds, RbRL and RbRL-KL.
    pub rbrl_mean: Option<f64>,
    pub kl_mean: Option<f64>,
    /// Mean difference and its 95 % bootstrap interval ([`paired::bootstrap_ci`]).
    pub diff: Option<(f64, f64, f64)>,
    /// Exact Wilcoxon signed-rank test of the differences.
    pub wilcoxon: Option<paired::Wilcoxon>,
    /// Its p after Holm's correction across the table's counted rows.
    pub holm_p: Option<f64>,
    /// Whether the verdict counts: both cells' ratings have multi-level
    /// information (two classes or more with ≥ 5 % each); rows without
    /// ratings known count.
    pub counted: bool,
    /// The mean difference as a percentage of RbRL's mean.
    pub pct: Option<f64>,
    /// The paper's Table 3 figure.
    pub paper_pct: Option<f64>,
}

/// A rating cell beside its floor and ceiling, with its ratings.
#[derive(Clone, Debug, PartialEq)]
pub struct FloorCeilingRow {
    pub task: String,
    pub algorithm: Algorithm,
    pub n: u32,
    pub protocol: Protocol,
    /// Finite final returns (seeds) we have.
    pub seeds: usize,
    /// Ours; `None` below two seeds.
    pub ours: Option<Summary>,
    /// The floor cell's mean ± SE (same task, algorithm and n); `None` if
    /// there is none, it has fewer than two seeds, or this is the floor.
    pub floor: Option<Summary>,
    /// PPO's mean ± SE on the task; `None` below two seeds.
    pub ceiling: Option<Summary>,
    /// Welch's test of this cell against its floor (cell − floor).
    pub vs_floor: Option<Welch>,
    /// The class histogram of its finished seeds' ratings.
    pub ratings: Tally,
}

impl FloorCeilingRow {
    /// `(mean − floor) / (ceiling − floor)`; `None` if one is missing or
    /// the ceiling equals the floor.
    pub fn share(&self) -> Option<f64> {
        let (x, f, c) = (self.ours?.mean, self.floor?.mean, self.ceiling?.mean);
        (c != f).then(|| (x - f) / (c - f))
    }

    /// One-sided p of "above its floor" (Welch, cell > floor).
    pub fn p_above_floor(&self) -> Option<f64> {
        self.vs_floor.map(|w| w.p_greater())
    }
}

/// A grid cell without the expected number of seeds.
#[derive(Clone, Debug, PartialEq)]
pub struct MissingRun {
    pub task: String,
    pub algorithm: Algorithm,
    /// `None` for a baseline.
    pub n: Option<u32>,
    /// `None` for a baseline.
    pub protocol: Option<Protocol>,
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
    /// Every rating row of Table 2 with a cell, in its order.
    pub floor_ceiling: Vec<FloorCeilingRow>,
    /// RbRL-KL against RbRL paired by seed, one row per task × n × protocol
    /// where both cells have a pair.
    pub paired: Vec<PairedRow>,
    pub missing: Vec<MissingRun>,
}

/// Builds the tables for `grid ∪ cells` ([`Grid::union`]) from `cells`, with
/// `paper` beside them. Error only for two cells with the same task,
/// algorithm, n and protocol, and for a cell of RbRL or RbRL-KL without an
/// n or a protocol or of a baseline with one.
pub fn build(
    cells: &[Cell],
    grid: &Grid,
    paper: &PaperTable,
    expected_seeds: usize,
) -> Result<Tables, InputError> {
    for (i, c) in cells.iter().enumerate() {
        let n = match (c.n, c.protocol) {
            (Some(n), Some(p)) if p != Protocol::Paper => format!(" n={n} ({p} rater)"),
            (Some(n), _) => format!(" n={n}"),
            (None, _) => String::new(),
        };
        if c.n.is_some() != c.algorithm.uses_ratings()
            || c.protocol.is_some() != c.algorithm.uses_ratings()
        {
            let why = if c.algorithm.uses_ratings() {
                "learns from ratings and needs a number of classes and a rater protocol"
            } else {
                "is a baseline without rating classes or rater"
            };
            return Err(input_error!(
                "result set for {} {}{n}: {} {why}",
                c.task,
                c.algorithm,
                c.algorithm.label()
            ));
        }
        if cells[..i].iter().any(|d| {
            d.task == c.task && d.algorithm == c.algorithm && d.n == c.n && d.protocol == c.protocol
        }) {
            return Err(input_error!(
                "two result sets for {} {}{n}: one per task, algorithm, n and rater protocol \
                 expected",
                c.task,
                c.algorithm,
            ));
        }
    }
    let grid = grid.union(cells);
    let find = |task: &str, a: Algorithm, n: Option<u32>, p: Option<Protocol>| {
        cells
            .iter()
            .find(|c| c.task == task && c.algorithm == a && c.n == n && c.protocol == p)
    };
    let mut tables = Tables {
        expected_seeds,
        table2: Vec::new(),
        table3: Vec::new(),
        floor_ceiling: Vec::new(),
        paired: Vec::new(),
        missing: Vec::new(),
    };
    let floor = Some(Protocol::Floor);
    for task in &grid.tasks {
        let mut rows: Vec<(Algorithm, Option<u32>, Option<Protocol>)> = Vec::new();
        for a in PAPER_ALGORITHMS {
            for &n in &grid.ns {
                rows.extend(grid.protocols.iter().map(|&p| (a, Some(n), Some(p))));
                if find(task, a, Some(n), floor).is_some() {
                    rows.push((a, Some(n), floor));
                }
            }
        }
        rows.extend(
            BASELINES
                .into_iter()
                .filter(|&b| find(task, b, None, None).is_some())
                .map(|b| (b, None, None)),
        );
        for (a, n, p) in rows {
            let (seeds, ours, reason) = summarise(find(task, a, n, p), expected_seeds);
            if let Some(reason) = reason {
                tables.missing.push(MissingRun {
                    task: task.clone(),
                    algorithm: a,
                    n,
                    protocol: p,
                    seeds,
                    reason,
                });
            }
            tables.table2.push(Table2Row {
                task: task.clone(),
                algorithm: a,
                n,
                protocol: p,
                seeds,
                ours,
                paper: n
                    .filter(|_| p != floor)
                    .and_then(|n| paper.result(task, a, n)),
            });
        }
        let ours_of = |a: Algorithm, n: Option<u32>, p: Option<Protocol>| {
            tables
                .table2
                .iter()
                .find(|r| &r.task == task && r.algorithm == a && r.n == n && r.protocol == p)
                .and_then(|r| r.ours)
        };
        let ceiling = ours_of(Algorithm::Ppo, None, None);
        for r in tables.table2.iter().filter(|r| &r.task == task) {
            let (Some(n), Some(p)) = (r.n, r.protocol) else {
                continue;
            };
            let Some(cell) = find(task, r.algorithm, r.n, r.protocol) else {
                continue;
            };
            let floor_of = (p != Protocol::Floor)
                .then(|| ours_of(r.algorithm, r.n, floor))
                .flatten();
            tables.floor_ceiling.push(FloorCeilingRow {
                task: task.clone(),
                algorithm: r.algorithm,
                n,
                protocol: p,
                seeds: r.seeds,
                ours: r.ours,
                floor: floor_of,
                ceiling,
                vs_floor: r.ours.zip(floor_of).and_then(|(x, f)| welch(&x, &f)),
                ratings: cell.ratings.clone(),
            });
        }
        for &n in &grid.ns {
            for &p in &grid.protocols {
                let (rb, kl) = (
                    ours_of(Algorithm::Rbrl, Some(n), Some(p)),
                    ours_of(Algorithm::RbrlKl, Some(n), Some(p)),
                );
                let (prb, pkl) = (
                    paper.result(task, Algorithm::Rbrl, n),
                    paper.result(task, Algorithm::RbrlKl, n),
                );
                tables.table3.push(Table3Row {
                    task: task.clone(),
                    n,
                    protocol: p,
                    ours_pct: improvement_pct(rb, kl),
                    ours_welch: kl.zip(rb).and_then(|(k, r)| welch(&k, &r)),
                    paper_pct: paper.improvement_pct(task, n),
                    paper_welch: pkl.zip(prb).and_then(|(k, r)| welch(&k, &r)),
                });
                let (Some(rb), Some(kl)) = (
                    find(task, Algorithm::Rbrl, Some(n), Some(p)),
                    find(task, Algorithm::RbrlKl, Some(n), Some(p)),
                ) else {
                    continue;
                };
                if let Some(row) = paired_row(rb, kl, paper.improvement_pct(task, n)) {
                    tables.paired.push(row);
                }
            }
        }
    }
    let ps: Vec<Option<f64>> = tables
        .paired
        .iter()
        .map(|r| r.wilcoxon.filter(|_| r.counted).map(|w| w.p))
        .collect();
    for (r, adj) in tables.paired.iter_mut().zip(paired::holm(&ps)) {
        r.holm_p = adj;
    }
    Ok(tables)
}

/// The paired row of `rb` and `kl` (one task, n and protocol); `None` when
/// no seed finished in both.
fn paired_row(rb: &Cell, kl: &Cell, paper_pct: Option<f64>) -> Option<PairedRow> {
    let pairs: Vec<(f64, f64)> = rb
        .last_evals
        .iter()
        .filter(|(_, x)| x.is_finite())
        .filter_map(|(seed, x)| {
            kl.last_evals
                .iter()
                .find(|(s, y)| s == seed && y.is_finite())
                .map(|(_, y)| (*x, *y))
        })
        .collect();
    if pairs.is_empty() {
        return None;
    }
    let n = pairs.len() as f64;
    let rbrl_mean = pairs.iter().map(|p| p.0).sum::<f64>() / n;
    let kl_mean = pairs.iter().map(|p| p.1).sum::<f64>() / n;
    let d: Vec<f64> = pairs.iter().map(|(x, y)| y - x).collect();
    let diff = paired::bootstrap_ci(&d, paired::BOOTSTRAP_SEED);
    let informative = |t: &Tally| t.runs == 0 || !t.no_multi_level();
    Some(PairedRow {
        task: rb.task.clone(),
        n: rb.n.expect("a rating cell has an n"),
        protocol: rb.protocol.expect("a rating cell has a protocol"),
        pairs: pairs.len(),
        rbrl_mean: Some(rbrl_mean),
        kl_mean: Some(kl_mean),
        diff,
        wilcoxon: paired::wilcoxon(&d),
        holm_p: None,
        counted: informative(&rb.ratings) && informative(&kl.ratings),
        pct: (rbrl_mean != 0.0).then(|| 100.0 * (kl_mean - rbrl_mean) / rbrl_mean),
        paper_pct,
    })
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

/// A rated cell (n given, the paper's protocol, no ratings) of
/// `final_returns`, for tests here and in render.
#[cfg(test)]
pub(crate) fn cell(task: &str, algorithm: Algorithm, n: u32, final_returns: &[f64]) -> Cell {
    Cell {
        task: task.into(),
        algorithm,
        n: Some(n),
        protocol: Some(Protocol::Paper),
        final_returns: final_returns.to_vec(),
        last_evals: final_returns
            .iter()
            .enumerate()
            .map(|(i, &x)| (i as u64, x))
            .collect(),
        ratings: Tally::default(),
    }
}

/// A baseline cell (no n, no protocol), for tests here and in render.
#[cfg(test)]
pub(crate) fn baseline(task: &str, algorithm: Algorithm, final_returns: &[f64]) -> Cell {
    Cell {
        n: None,
        protocol: None,
        ..cell(task, algorithm, 0, final_returns)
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
            "two result sets for walker-walk rbrl n=3: one per task, algorithm, n and rater \
             protocol expected"
        );
        // The same task, algorithm and n with two protocols are two cells.
        let floor = Cell {
            protocol: Some(Protocol::Floor),
            ..cell("walker-walk", Rbrl, 3, &[3.0, 4.0])
        };
        assert!(build(
            &[cells[0].clone(), floor.clone()],
            &Grid::empty(),
            &PaperTable::bundled(),
            2
        )
        .is_ok());
        let e = build(
            &[floor.clone(), floor],
            &Grid::empty(),
            &PaperTable::bundled(),
            2,
        )
        .unwrap_err();
        assert!(e
            .0
            .starts_with("two result sets for walker-walk rbrl n=3 (floor rater): "));
    }

    #[test]
    fn baselines_get_one_row_per_task_without_paper_numbers() {
        use Algorithm::{Ppo, Random};
        let baseline = |a, xs: &[f64]| baseline("walker-walk", a, xs);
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
            "result set for walker-walk ppo n=3: PPO is a baseline without rating classes or rater"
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
        assert!(e.0.ends_with(
            "RbRL-KL learns from ratings and needs a number of classes and a rater protocol"
        ));
        let e = build(
            &[Cell {
                protocol: None,
                ..cell("walker-walk", RbrlKl, 3, &[1.0])
            }],
            &Grid::paper(),
            &PaperTable::bundled(),
            2,
        )
        .unwrap_err();
        assert!(e.0.starts_with("result set for walker-walk rbrl-kl n=3: "));
    }

    fn with(protocol: Protocol, c: Cell) -> Cell {
        Cell {
            protocol: Some(protocol),
            ..c
        }
    }

    #[test]
    fn floor_cells_are_rows_of_their_own_after_their_cell() {
        use Algorithm::Ppo;
        let cells = [
            cell("walker-walk", Rbrl, 3, &[390.0, 400.0, 410.0]),
            with(Protocol::Floor, cell("walker-walk", Rbrl, 3, &[10.0, 30.0])),
            with(
                Protocol::Calibrated,
                cell("walker-walk", RbrlKl, 3, &[500.0, 600.0]),
            ),
            baseline("walker-walk", Ppo, &[900.0, 1000.0]),
        ];
        let g = Grid::of(&cells);
        assert_eq!(g.protocols, [Protocol::Paper, Protocol::Calibrated]);
        let t = build(&cells, &g, &PaperTable::bundled(), 2).unwrap();
        let keys: Vec<(Algorithm, Option<Protocol>, usize)> = t
            .table2
            .iter()
            .map(|r| (r.algorithm, r.protocol, r.seeds))
            .collect();
        use Protocol::{Calibrated, Floor, Paper};
        assert_eq!(
            keys,
            [
                (Rbrl, Some(Paper), 3),
                (Rbrl, Some(Calibrated), 0),
                (Rbrl, Some(Floor), 2),
                (RbrlKl, Some(Paper), 0),
                (RbrlKl, Some(Calibrated), 2),
                (Ppo, None, 2),
            ]
        );
        // The paper cell keeps its own seeds (mean 400), the floor its own
        // (mean 20), and the floor has no paper number.
        assert_eq!(t.table2[0].ours.unwrap().mean, 400.0);
        assert_eq!(t.table2[2].ours.unwrap().mean, 20.0);
        assert_eq!(t.table2[2].paper, None);
        assert!(
            t.table2[4].paper.is_some(),
            "calibrated: the paper beside it"
        );
        let absent: Vec<(Algorithm, Option<Protocol>)> = t
            .missing
            .iter()
            .map(|m| (m.algorithm, m.protocol))
            .collect();
        assert_eq!(
            absent,
            [(Rbrl, Some(Calibrated)), (RbrlKl, Some(Paper))],
            "a floor is never expected"
        );
        let t3: Vec<Protocol> = t.table3.iter().map(|r| r.protocol).collect();
        assert_eq!(t3, [Paper, Calibrated]);
        let fc: Vec<(Algorithm, Protocol)> = t
            .floor_ceiling
            .iter()
            .map(|r| (r.algorithm, r.protocol))
            .collect();
        assert_eq!(fc, [(Rbrl, Paper), (Rbrl, Floor), (RbrlKl, Calibrated)]);
        // RbRL paper against its floor and PPO: (400 − 20) / (950 − 20).
        let r = &t.floor_ceiling[0];
        assert_eq!(r.floor.unwrap().mean, 20.0);
        assert_eq!(r.ceiling.unwrap().mean, 950.0);
        assert_eq!(r.share(), Some(380.0 / 930.0));
        assert!(r.p_above_floor().unwrap() < 0.05);
        // The floor row has no floor of its own; RbRL-KL has no floor cell.
        assert_eq!(
            (t.floor_ceiling[1].floor, t.floor_ceiling[1].share()),
            (None, None)
        );
        let kl = &t.floor_ceiling[2];
        assert_eq!((kl.floor, kl.vs_floor, kl.share()), (None, None, None));
        assert_eq!(kl.ceiling.unwrap().mean, 950.0);
    }

    #[test]
    fn share_and_one_sided_p_by_hand() {
        use Algorithm::Ppo;
        // Cell 100, 200, 300 (200 ± 100/√3); floor 0, 50, 100 (50 ± 50/√3);
        // PPO 490, 510 (500 ± 10). Share (200 − 50) / (500 − 50) = 1/3.
        // Welch: se² = 10⁴/3 + 2500/3 = 12500/3, t = 150/√(12500/3) = 3/√(5/3)
        // = 2.32379000772445; df = (12500/3)² / ((10⁴/3)²/2 + (2500/3)²/2)
        // = 2·12500² / (10⁸ + 2500²) = 2.9411764705882355.
        // scipy.stats.ttest_ind(cell, floor, equal_var=False,
        // alternative="greater"): statistic 2.3237900077244498, pvalue
        // 0.05223944334236094.
        let cells = [
            cell("cheetah-run", Rbrl, 4, &[100.0, 200.0, 300.0]),
            with(
                Protocol::Floor,
                cell("cheetah-run", Rbrl, 4, &[0.0, 50.0, 100.0]),
            ),
            baseline("cheetah-run", Ppo, &[490.0, 510.0]),
        ];
        let t = build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 3).unwrap();
        let r = &t.floor_ceiling[0];
        assert_eq!((r.algorithm, r.protocol), (Rbrl, Protocol::Paper));
        assert!((r.share().unwrap() - 1.0 / 3.0).abs() < 1e-15);
        let w = r.vs_floor.unwrap();
        assert!((w.t - 2.3237900077244498).abs() < 1e-12, "{w:?}");
        assert!((w.df - 2.9411764705882355).abs() < 1e-12, "{w:?}");
        assert!((r.p_above_floor().unwrap() - 0.05223944334236094).abs() < 1e-8);
        // Ceiling equal to the floor: no share.
        let flat = [
            cell("cheetah-run", Rbrl, 4, &[100.0, 200.0]),
            with(Protocol::Floor, cell("cheetah-run", Rbrl, 4, &[40.0, 60.0])),
            baseline("cheetah-run", Ppo, &[50.0, 50.0]),
        ];
        let t = build(&flat, &Grid::of(&flat), &PaperTable::bundled(), 2).unwrap();
        assert_eq!(t.floor_ceiling[0].share(), None);
        assert!(t.floor_ceiling[0].p_above_floor().is_some());
    }

    #[test]
    fn rbrl_kl_and_rbrl_are_paired_by_seed() {
        // KL beats RbRL by 10 % on each of five seeds: the mean difference
        // is 30, every difference positive (exact Wilcoxon p = 2/32).
        let cells = [
            cell("walker-walk", Rbrl, 4, &[100.0, 200.0, 300.0, 400.0, 500.0]),
            cell(
                "walker-walk",
                RbrlKl,
                4,
                &[110.0, 220.0, 330.0, 440.0, 550.0],
            ),
        ];
        let t = build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 5).unwrap();
        assert_eq!(t.paired.len(), 1);
        let r = &t.paired[0];
        assert_eq!((r.task.as_str(), r.n, r.pairs), ("walker-walk", 4, 5));
        assert_eq!((r.rbrl_mean, r.kl_mean), (Some(300.0), Some(330.0)));
        let (m, lo, hi) = r.diff.unwrap();
        assert_eq!(m, 30.0);
        assert!(
            (10.0..30.0).contains(&lo) && (30.0..=50.0).contains(&hi),
            "{lo} {hi}"
        );
        assert!((r.pct.unwrap() - 10.0).abs() < 1e-12);
        assert!((r.wilcoxon.unwrap().p - 0.0625).abs() < 1e-12);
        assert_eq!(r.holm_p, Some(r.wilcoxon.unwrap().p)); // a family of one
        assert!(r.counted);
        assert_eq!(
            r.paper_pct,
            PaperTable::bundled().improvement_pct("walker-walk", 4)
        );

        // Only seeds in both cells pair, whatever the order of the returns.
        let rb = Cell {
            last_evals: vec![(0, 10.0), (1, 20.0), (2, 30.0)],
            ..cell("walker-walk", Rbrl, 4, &[10.0, 20.0, 30.0])
        };
        let kl = Cell {
            last_evals: vec![(1, 25.0), (2, 50.0), (3, 0.0)],
            ..cell("walker-walk", RbrlKl, 4, &[25.0, 50.0, 0.0])
        };
        let t = build(&[rb, kl], &Grid::empty(), &PaperTable::bundled(), 3).unwrap();
        let r = &t.paired[0];
        assert_eq!(r.pairs, 2);
        assert_eq!(r.diff.map(|d| d.0), Some(12.5)); // (5 + 20) / 2
    }

    #[test]
    fn holm_runs_over_the_counted_rows_only() {
        let tally = |classes: &[u64]| Tally {
            runs: 5,
            classes: classes.to_vec(),
            learned_known: 0,
            never_fitted: 0,
        };
        let up = [1.0, 2.0, 3.0, 4.0, 5.0];
        let up2 = [2.0, 4.0, 6.0, 8.0, 10.0];
        let cells = [
            cell("cartpole-balance", Rbrl, 4, &up),
            cell("cartpole-balance", RbrlKl, 4, &up2),
            cell("walker-walk", Rbrl, 4, &up),
            cell("walker-walk", RbrlKl, 4, &up2),
            // One class holds every rating: reported, not counted.
            Cell {
                ratings: tally(&[1000, 0, 0, 0]),
                ..cell("cheetah-run", Rbrl, 4, &up)
            },
            cell("cheetah-run", RbrlKl, 4, &up2),
        ];
        let t = build(&cells, &Grid::of(&cells), &PaperTable::bundled(), 5).unwrap();
        let by = |task: &str| t.paired.iter().find(|r| r.task == task).unwrap();
        let p = by("cartpole-balance").wilcoxon.unwrap().p;
        assert!((by("cartpole-balance").holm_p.unwrap() - 2.0 * p).abs() < 1e-12);
        assert!((by("walker-walk").holm_p.unwrap() - 2.0 * p).abs() < 1e-12);
        let cheetah = by("cheetah-run");
        assert!(!cheetah.counted);
        assert!(cheetah.wilcoxon.is_some() && cheetah.holm_p.is_none());
    }
}
