//! Segments on disk: what a rater needs to show a segment to a person
//! without the training that made it (`mlrl rater web --segments FILE`,
//! offline collection), and what `mlrl segments record` writes.
//!
//! A segments file is JSON Lines, one segment a line:
//!
//! ```json
//! {"id":"a0-e3-s12050","task":"walker-walk","state_size":18,"states":[...],"rewards":[...]}
//! ```
//!
//! - `id`: unique within the file; 1 to 100 ASCII letters, digits, `.`, `_`, `-`,
//!   not starting with `.` ([`crate::name`]; it names the segment's video file);
//! - `task`: one of [`crate::config::TASKS`];
//! - `states`: L × `state_size` numbers, row-major, the MuJoCo
//!   `mjSTATE_INTEGRATION` state before each of the segment's L steps (what
//!   the renderer restores);
//! - `rewards`: the L true rewards (for the simulated rater and for checks;
//!   a person never sees them).
//!
//! Every error names the file, the line and the field.

use crate::config::TASKS;
use crate::{input_error, InputError};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;
use std::io::Write;
use std::path::Path;

/// One segment of a segments file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentRecord {
    pub id: String,
    pub task: String,
    pub state_size: usize,
    pub states: Vec<f64>,
    pub rewards: Vec<f64>,
}

impl SegmentRecord {
    /// L: the number of steps.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// The true (undiscounted) return.
    pub fn true_return(&self) -> f64 {
        self.rewards.iter().sum()
    }

    /// Checks the fields; the error names the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        if !valid_id(&self.id) {
            return Err(format!(
                "id = {:?}: expected 1 to 100 {}",
                self.id,
                crate::name::NAME_RULE
            ));
        }
        if !TASKS.contains(&self.task.as_str()) {
            return Err(format!(
                "task = {:?}: expected one of {}",
                self.task,
                TASKS.join(", ")
            ));
        }
        if self.rewards.is_empty() || self.rewards.len() > 1000 {
            return Err(format!(
                "rewards: {} values: expected 1 to 1000 (one per step)",
                self.rewards.len()
            ));
        }
        // Checked: any state_size may come from a file.
        let expected = self.state_size.checked_mul(self.rewards.len());
        if self.state_size == 0 || expected != Some(self.states.len()) {
            return Err(format!(
                "states: {} values: expected state_size × steps = {} × {}",
                self.states.len(),
                self.state_size,
                self.rewards.len()
            ));
        }
        if let Some(i) = self.states.iter().position(|v| !v.is_finite()) {
            return Err(format!("states[{i}] is not finite"));
        }
        if let Some(i) = self.rewards.iter().position(|v| !v.is_finite()) {
            return Err(format!("rewards[{i}] is not finite"));
        }
        Ok(())
    }
}

/// Whether `id` may name a segment (and its video file): the name rule
/// ([`crate::name::is_name`]), at most 100 characters.
pub fn valid_id(id: &str) -> bool {
    id.len() <= 100 && crate::name::is_name(id)
}

/// Parses a segments file's text; `source` names it in errors. Ids must be
/// unique; blank lines are skipped.
pub fn parse(text: &str, source: &str) -> Result<Vec<SegmentRecord>, InputError> {
    let mut out = Vec::new();
    let mut seen = HashSet::new();
    for (i, line) in text.lines().enumerate() {
        let at = format!("{source}: line {}", i + 1);
        let Some(seg) = parse_line(line, &at)? else {
            continue;
        };
        if !seen.insert(seg.id.clone()) {
            return Err(input_error!(
                "{at}: id = {:?} appears twice: expected unique ids",
                seg.id
            ));
        }
        out.push(seg);
    }
    if out.is_empty() {
        return Err(input_error!(
            "{source}: no segments: expected one JSON object a line"
        ));
    }
    Ok(out)
}

/// Parses and checks one line (`None`: a blank line); `at` names it in the
/// error (`FILE: line N`). For readers that follow a file as it grows.
pub fn parse_line(line: &str, at: &str) -> Result<Option<SegmentRecord>, InputError> {
    if line.trim().is_empty() {
        return Ok(None);
    }
    let seg: SegmentRecord = serde_json::from_str(line).map_err(|e| input_error!("{at}: {e}"))?;
    seg.validate().map_err(|e| input_error!("{at}: {e}"))?;
    Ok(Some(seg))
}

/// Reads and checks a segments file.
pub fn read(path: &Path) -> Result<Vec<SegmentRecord>, InputError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| input_error!("cannot read segments file {}: {e}", path.display()))?;
    parse(&text, &path.display().to_string())
}

/// Writes segments as JSON Lines (floats as their shortest exact text).
pub fn write(path: &Path, segments: &[SegmentRecord]) -> std::io::Result<()> {
    let mut out = Vec::new();
    for s in segments {
        serde_json::to_writer(&mut out, s).expect("a segment serialises");
        out.push(b'\n');
    }
    let mut f = std::fs::File::create(path)?;
    f.write_all(&out)?;
    f.sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seg(id: &str) -> SegmentRecord {
        SegmentRecord {
            id: id.into(),
            task: "cartpole-balance".into(),
            state_size: 2,
            states: vec![0.1, 0.2, 0.3, 0.4],
            rewards: vec![0.5, 0.25],
        }
    }

    #[test]
    fn round_trip_and_return() {
        let dir = std::env::temp_dir().join(format!("mlrl-segfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("s.jsonl");
        let segs = vec![seg("a"), seg("b-1.x_2")];
        write(&path, &segs).unwrap();
        assert_eq!(read(&path).unwrap(), segs);
        assert_eq!(segs[0].true_return(), 0.75);
    }

    /// Found by fuzz_segments: a `state_size` whose product with the steps
    /// overflows is an error, not a panic.
    #[test]
    fn huge_state_size_is_an_error() {
        let mut s = seg("a");
        s.state_size = usize::MAX;
        assert!(s.validate().unwrap_err().starts_with("states: 4 values"));
    }

    #[test]
    fn errors_name_line_and_field() {
        let line = |s: &SegmentRecord| serde_json::to_string(s).unwrap();
        let ok = line(&seg("a"));
        let cases = [
            (format!("{ok}\n{ok}"), "line 2: id = \"a\" appears twice"),
            (line(&seg("../etc")), "line 1: id = \"../etc\""),
            (line(&seg("")), "id = \"\""),
            (
                line(&SegmentRecord {
                    task: "walker-run".into(),
                    ..seg("a")
                }),
                "task = \"walker-run\"",
            ),
            (
                line(&SegmentRecord {
                    states: vec![0.0; 3],
                    ..seg("a")
                }),
                "states: 3 values: expected state_size × steps = 2 × 2",
            ),
            (ok.replace("0.5", "NaN"), "line 1:"),
            (String::new(), "no segments"),
            ("{\"id\":\"a\"}".into(), "missing field"),
        ];
        for (text, want) in cases {
            let err = parse(&text, "f.jsonl").unwrap_err().0;
            assert!(
                err.contains(want) && err.starts_with("f.jsonl"),
                "{want}: {err}"
            );
        }
    }
}
