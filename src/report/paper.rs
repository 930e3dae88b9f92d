//! The paper's numbers: Table 2 (final return, mean ± SE over 10 seeds, per
//! task × algorithm × n) and Table 3 (improvement of RbRL-KL over RbRL, %),
//! transcribed in `configs/paper/results.csv` and loaded here.
//!
//! For: the "paper" columns of `mlrl report`, and checking the transcription
//! (Table 3 recomputed from Table 2, [`PaperTable::table3_checks`]).
//! Not for: our own results ([`super::tables`]).
//!
//! The file is CSV with `#` comment lines and the header
//! `task,algorithm,n,mean,se,improvement_pct,note`. Tasks are our names
//! (`mlrl_shared::config::TASKS`), algorithms `rbrl` | `rbrl-kl` (the
//! baselines `ppo` and `random` are not in the paper's tables); an empty
//! `mean` and `se` is an unknown cell and needs a note; `improvement_pct`
//! (Table 3) belongs on `rbrl-kl` rows only. The note is the last field and
//! may hold commas. Errors name `file:line`, the field and what was expected.

use super::stats::Summary;
use super::{Algorithm, PAPER_ALGORITHMS};
use mlrl_shared::config::TASKS;
use mlrl_shared::{input_error, InputError};
use std::path::Path;

/// Seeds behind every number of the paper's Table 2 (`docs/paper.md`, item 7).
pub const PAPER_SEEDS: usize = 10;

/// Where the transcription lives, relative to the repository root.
pub const SOURCE: &str = "configs/paper/results.csv";

const HEADER: &str = "task,algorithm,n,mean,se,improvement_pct,note";
const FIELDS: [&str; 7] = [
    "task",
    "algorithm",
    "n",
    "mean",
    "se",
    "improvement_pct",
    "note",
];

/// One row of the file.
#[derive(Clone, Debug, PartialEq)]
pub struct PaperCell {
    pub task: String,
    pub algorithm: Algorithm,
    pub n: u32,
    /// Table 2's mean ± SE, with `count` [`PAPER_SEEDS`]; `None`: unknown.
    pub result: Option<Summary>,
    /// Table 3's printed percentage (rbrl-kl rows); `None`: not printed or unknown.
    pub improvement_pct: Option<f64>,
    pub note: String,
}

/// Table 3 as printed against Table 3 recomputed from Table 2's means.
#[derive(Clone, Debug, PartialEq)]
pub struct Table3Check {
    pub task: String,
    pub n: u32,
    pub printed: f64,
    /// `100 (mean_kl − mean_rbrl) / mean_rbrl` from the printed means.
    pub recomputed: f64,
    /// Whether some true means that round to Table 2's (±0.005) give a
    /// percentage that rounds to the printed one (±0.005).
    pub consistent: bool,
}

/// The whole transcription, rows in file order.
#[derive(Clone, Debug, PartialEq)]
pub struct PaperTable {
    cells: Vec<PaperCell>,
}

impl PaperTable {
    /// The transcription compiled into the binary.
    pub fn bundled() -> PaperTable {
        let text = include_str!("../../configs/paper/results.csv");
        // The file is in the repository; the tests below load it.
        PaperTable::parse(text, SOURCE).expect("configs/paper/results.csv is valid")
    }

    /// Reads and parses a file in this format.
    pub fn load(path: &Path) -> Result<PaperTable, InputError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| input_error!("cannot read {}: {e}", path.display()))?;
        PaperTable::parse(&text, &path.display().to_string())
    }

    /// Parses the file's text; `source` names it in error messages.
    pub fn parse(text: &str, source: &str) -> Result<PaperTable, InputError> {
        let mut cells: Vec<PaperCell> = Vec::new();
        let mut lines_of: Vec<usize> = Vec::new();
        let mut header_seen = false;
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let at =
                |field: &str, msg: String| input_error!("{source}:{line}: field `{field}`: {msg}");
            if raw.trim().is_empty() || raw.trim_start().starts_with('#') {
                continue;
            }
            if !header_seen {
                if raw.trim() != HEADER {
                    return Err(input_error!(
                        "{source}:{line}: expected the header `{HEADER}`, found `{}`",
                        raw.trim()
                    ));
                }
                header_seen = true;
                continue;
            }
            let f: Vec<&str> = raw.splitn(FIELDS.len(), ',').map(str::trim).collect();
            if f.len() < FIELDS.len() {
                return Err(input_error!(
                    "{source}:{line}: expected {} fields ({HEADER}), found {}",
                    FIELDS.len(),
                    f.len()
                ));
            }
            let cell = parse_row(&f, &at)?;
            let (task, algorithm, n) = (cell.task.as_str(), cell.algorithm, cell.n);
            if let Some(j) = cells
                .iter()
                .position(|c| c.task == task && c.algorithm == algorithm && c.n == n)
            {
                return Err(input_error!(
                    "{source}:{line}: {task} {algorithm} n={n} is already on line {}",
                    lines_of[j]
                ));
            }
            cells.push(cell);
            lines_of.push(line);
        }
        if !header_seen {
            return Err(input_error!("{source}: no header `{HEADER}`"));
        }
        Ok(PaperTable { cells })
    }

    #[cfg_attr(not(test), allow(dead_code))] // the tests use it; kept as API
    pub fn cells(&self) -> &[PaperCell] {
        &self.cells
    }

    pub fn cell(&self, task: &str, algorithm: Algorithm, n: u32) -> Option<&PaperCell> {
        self.cells
            .iter()
            .find(|c| c.task == task && c.algorithm == algorithm && c.n == n)
    }

    /// Table 2's mean ± SE (count [`PAPER_SEEDS`]); `None` if absent or unknown.
    pub fn result(&self, task: &str, algorithm: Algorithm, n: u32) -> Option<Summary> {
        self.cell(task, algorithm, n)?.result
    }

    /// Table 3's printed percentage; `None` if absent or unknown.
    pub fn improvement_pct(&self, task: &str, n: u32) -> Option<f64> {
        self.cell(task, Algorithm::RbrlKl, n)?.improvement_pct
    }

    /// Every printed Table 3 percentage whose two Table 2 means are known,
    /// recomputed from them, in file order.
    pub fn table3_checks(&self) -> Vec<Table3Check> {
        const HALF: f64 = 0.005; // half the printed precision of both tables
        let pct = |kl: f64, rb: f64| 100.0 * (kl - rb) / rb;
        let mut out = Vec::new();
        for c in &self.cells {
            let (Some(printed), Some(kl)) = (c.improvement_pct, c.result) else {
                continue;
            };
            let Some(rb) = self.result(&c.task, Algorithm::Rbrl, c.n) else {
                continue;
            };
            // The percentage rises with the RbRL-KL mean and falls with the RbRL
            // mean (RbRL's is positive), so its range is at the corners.
            let lo = pct(kl.mean - HALF, rb.mean + HALF);
            let hi = pct(kl.mean + HALF, rb.mean - HALF);
            out.push(Table3Check {
                task: c.task.clone(),
                n: c.n,
                printed,
                recomputed: pct(kl.mean, rb.mean),
                consistent: hi >= printed - HALF && lo <= printed + HALF,
            });
        }
        out
    }
}

/// One data row's fields (already split and trimmed) as a cell; `at(field,
/// message)` makes the error that names the file, line and field.
fn parse_row(f: &[&str], at: &dyn Fn(&str, String) -> InputError) -> Result<PaperCell, InputError> {
    let task = f[0];
    if !TASKS.contains(&task) {
        return Err(at(
            "task",
            format!(
                "unknown task `{task}` (expected one of {})",
                TASKS.join(", ")
            ),
        ));
    }
    let algorithm = match PAPER_ALGORITHMS.into_iter().find(|a| a.name() == f[1]) {
        Some(a) => a,
        None => {
            return Err(at(
                "algorithm",
                format!(
                    "`{}` is not in the paper's tables (expected `rbrl` or `rbrl-kl`)",
                    f[1]
                ),
            ))
        }
    };
    let n: u32 = match f[2].parse() {
        Ok(n) if n >= 2 => n,
        _ => {
            return Err(at(
                "n",
                format!("`{}` is not a number of classes (an integer ≥ 2)", f[2]),
            ))
        }
    };
    let number = |k: usize| -> Result<Option<f64>, InputError> {
        if f[k].is_empty() {
            return Ok(None);
        }
        match f[k].parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(Some(v)),
            _ => Err(at(
                FIELDS[k],
                format!("`{}` is not a finite number (or empty for unknown)", f[k]),
            )),
        }
    };
    let result = match (number(3)?, number(4)?) {
        (Some(mean), Some(se)) if se >= 0.0 => Some(Summary {
            count: PAPER_SEEDS,
            mean,
            se,
        }),
        (Some(_), Some(se)) => return Err(at("se", format!("{se} is negative"))),
        (None, None) => None,
        _ => return Err(at("se", "mean and se are both given or both empty".into())),
    };
    let improvement_pct = number(5)?;
    if improvement_pct.is_some() && algorithm != Algorithm::RbrlKl {
        return Err(at(
            "improvement_pct",
            "Table 3's percentage belongs on rbrl-kl rows only".into(),
        ));
    }
    let note = f[6].to_string();
    if result.is_none() && note.is_empty() {
        return Err(at(
            "note",
            "an unknown cell (empty mean and se) needs a note saying why".into(),
        ));
    }
    Ok(PaperCell {
        task: task.to_string(),
        algorithm,
        n,
        result,
        improvement_pct,
        note,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(body: &str) -> Result<PaperTable, InputError> {
        PaperTable::parse(&format!("# comment\n{HEADER}\n{body}"), "t.csv")
    }

    fn err(body: &str) -> String {
        parse(body).unwrap_err().0
    }

    #[test]
    fn bundled_file_has_every_cell_of_table_2() {
        let loaded = PaperTable::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(SOURCE)).unwrap();
        let paper = PaperTable::bundled();
        assert_eq!(loaded, paper);
        assert_eq!(paper.cells().len(), 6 * 2 * 4);
        let mut unknown = Vec::new();
        for task in TASKS {
            for a in PAPER_ALGORITHMS {
                for n in 3..=6 {
                    let c = paper
                        .cell(task, a, n)
                        .unwrap_or_else(|| panic!("{task} {a} {n}"));
                    if c.result.is_none() {
                        unknown.push((task, a, n, c.improvement_pct));
                    }
                    assert_eq!(
                        c.improvement_pct.is_some(),
                        a == Algorithm::RbrlKl && c.result.is_some()
                    );
                }
            }
        }
        assert_eq!(unknown, [("quadruped-walk", Algorithm::RbrlKl, 5, None)]);
        let s = |mean, se| {
            Some(Summary {
                count: 10,
                mean,
                se,
            })
        };
        assert_eq!(
            paper.result("cartpole-balance", Algorithm::Rbrl, 3),
            s(341.50, 47.77)
        );
        assert_eq!(
            paper.result("walker-walk", Algorithm::RbrlKl, 4),
            s(742.05, 50.99)
        );
        assert_eq!(
            paper.result("quadruped-walk", Algorithm::RbrlKl, 6),
            s(306.78, 75.69)
        );
        assert_eq!(paper.improvement_pct("finger-spin", 3), Some(-2.32));
        assert_eq!(paper.improvement_pct("quadruped-walk", 5), None);
    }

    #[test]
    fn table_3_against_table_2() {
        let checks = PaperTable::bundled().table3_checks();
        assert_eq!(checks.len(), 23, "24 cells less the unknown quadruped n=5");
        // Recomputed by hand: (394.62 − 341.50)/341.50 and (420.27 − 454.39)/454.39.
        assert!(
            (checks[0].recomputed - 15.554905).abs() < 1e-6,
            "{:?}",
            checks[0]
        );
        let quad3 = checks
            .iter()
            .find(|c| c.task == "quadruped-walk" && c.n == 3)
            .unwrap();
        assert!((quad3.recomputed + 7.508968).abs() < 1e-6, "{quad3:?}");
        // The cells where no rounding of Table 2 gives Table 3's number: the
        // paper's Table 3 cannot have come from its printed Table 2 there (off
        // by 0.009 to 0.06 percentage points).
        let inconsistent: Vec<(&str, u32)> = checks
            .iter()
            .filter(|c| !c.consistent)
            .map(|c| (c.task.as_str(), c.n))
            .collect();
        let expected = [
            ("cartpole-balance", 3),
            ("cartpole-balance", 5),
            ("cartpole-balance", 6),
            ("ball_in_cup-catch", 3),
            ("ball_in_cup-catch", 5),
            ("finger-spin", 6),
            ("cheetah-run", 3),
            ("cheetah-run", 4),
            ("cheetah-run", 5),
            ("walker-walk", 4),
            ("quadruped-walk", 4),
            ("quadruped-walk", 6),
        ];
        assert_eq!(inconsistent, expected);
        for c in &checks {
            let off = (c.recomputed - c.printed).abs();
            // Half a printed unit plus the ≤ 0.002 that Table 2's rounding moves
            // a percentage here; the inconsistent ones are all further off.
            if c.consistent {
                assert!(off < 0.007, "{c:?}");
            } else {
                assert!((0.008..0.07).contains(&off), "{c:?}");
            }
        }
    }

    #[test]
    fn unknown_cells_and_notes_with_commas() {
        let t = parse("walker-walk,rbrl-kl,5,,,,lost, see NOTES\nwalker-walk,rbrl,5,1.5,0.25,,\n")
            .unwrap();
        let c = t.cell("walker-walk", Algorithm::RbrlKl, 5).unwrap();
        assert_eq!((c.result, c.note.as_str()), (None, "lost, see NOTES"));
        assert_eq!(
            t.result("walker-walk", Algorithm::Rbrl, 5),
            Some(Summary {
                count: 10,
                mean: 1.5,
                se: 0.25
            })
        );
        assert_eq!(t.result("walker-walk", Algorithm::Rbrl, 4), None);
    }

    #[test]
    fn bad_rows_name_file_line_and_field() {
        assert_eq!(
            err("walker,rbrl,3,1,1,,\n"),
            "t.csv:3: field `task`: unknown task `walker` (expected one of cartpole-balance, \
             ball_in_cup-catch, finger-spin, cheetah-run, walker-walk, quadruped-walk)"
        );
        assert_eq!(
            err("walker-walk,ppo,3,1,1,,\n"),
            "t.csv:3: field `algorithm`: `ppo` is not in the paper's tables \
             (expected `rbrl` or `rbrl-kl`)"
        );
        assert!(err("walker-walk,rbrl,1,1,1,,\n").starts_with("t.csv:3: field `n`: `1` is not"));
        assert!(err("walker-walk,rbrl,3,abc,1,,\n")
            .starts_with("t.csv:3: field `mean`: `abc` is not a finite number"));
        assert!(err("walker-walk,rbrl,3,1,NaN,,\n").starts_with("t.csv:3: field `se`: `NaN`"));
        assert_eq!(
            err("walker-walk,rbrl,3,1,-1,,\n"),
            "t.csv:3: field `se`: -1 is negative"
        );
        assert!(err("walker-walk,rbrl,3,1,,,x\n")
            .contains("field `se`: mean and se are both given or both empty"));
        assert!(err("walker-walk,rbrl,3,1,1,5,\n")
            .starts_with("t.csv:3: field `improvement_pct`: Table 3's"));
        assert!(
            err("walker-walk,rbrl,3,,,,\n").starts_with("t.csv:3: field `note`: an unknown cell")
        );
        assert_eq!(
            err("walker-walk,rbrl,3,1,1\n"),
            format!("t.csv:3: expected 7 fields ({HEADER}), found 5")
        );
        assert_eq!(
            err("walker-walk,rbrl,3,1,1,,\n\nwalker-walk,rbrl,3,2,1,,\n"),
            "t.csv:5: walker-walk rbrl n=3 is already on line 3"
        );
        assert_eq!(
            PaperTable::parse("task,algo\n", "t.csv").unwrap_err().0,
            format!("t.csv:1: expected the header `{HEADER}`, found `task,algo`")
        );
        assert_eq!(
            PaperTable::parse("# only\n", "t.csv").unwrap_err().0,
            format!("t.csv: no header `{HEADER}`")
        );
        let missing = PaperTable::load(Path::new("/nonexistent/paper.csv"))
            .unwrap_err()
            .0;
        assert!(
            missing.starts_with("cannot read /nonexistent/paper.csv: "),
            "{missing}"
        );
    }
}
