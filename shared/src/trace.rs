//! The replay trace: `mlrl replay --trace FILE`'s input, the fidelity interface
//! against dm_control.
//!
//! ```json
//! {"task": "walker-walk", "state": [...], "actions": [[...], ...]}
//! ```
//! `state` is MuJoCo's `mjSTATE_INTEGRATION` vector right after the task's reset.
//! Other fields (a reference trace also carries its expected outputs) are ignored.

use crate::{input_error, InputError};
use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
pub struct Trace {
    pub task: String,
    pub state: Vec<f64>,
    pub actions: Vec<Vec<f64>>,
}

impl Trace {
    /// Parses a trace, with errors that say what is wrong and where.
    pub fn parse(text: &str, source: &str) -> Result<Trace, InputError> {
        serde_json::from_str(text).map_err(|e| {
            if contains_non_finite_literal(text) {
                input_error!(
                    "{source}: the trace holds NaN or Infinity, which are not numbers in JSON and not valid physics values ({e})"
                )
            } else {
                input_error!("{source}: not a valid trace ({e}); expected {{\"task\": str, \"state\": [float], \"actions\": [[float]]}}")
            }
        })
    }

    /// Checks the trace against the task: state length, action dimension, and
    /// that every value is finite.
    pub fn validate(&self, state_size: usize, action_dim: usize) -> Result<(), InputError> {
        if self.state.len() != state_size {
            return Err(input_error!(
                "field \"state\" has {} values; {} needs {state_size} (mjSTATE_INTEGRATION)",
                self.state.len(),
                self.task
            ));
        }
        if let Some(i) = self.state.iter().position(|x| !x.is_finite()) {
            return Err(input_error!(
                "field \"state\"[{i}] is {}, expected a finite number",
                self.state[i]
            ));
        }
        if self.actions.is_empty() {
            return Err(input_error!(
                "field \"actions\" is empty; expected at least one action"
            ));
        }
        for (t, a) in self.actions.iter().enumerate() {
            if a.len() != action_dim {
                return Err(input_error!(
                    "field \"actions\"[{t}] has {} values; {} takes {action_dim}",
                    a.len(),
                    self.task
                ));
            }
            if let Some(i) = a.iter().position(|x| !x.is_finite()) {
                return Err(input_error!(
                    "field \"actions\"[{t}][{i}] is {}, expected a finite number",
                    a[i]
                ));
            }
        }
        Ok(())
    }
}

/// Whether the text has a bare NaN/Infinity token, as Python's json writes them.
fn contains_non_finite_literal(text: &str) -> bool {
    let mut in_string = false;
    let mut escaped = false;
    let bytes = text.as_bytes();
    for (i, &b) in bytes.iter().enumerate() {
        if in_string {
            match (escaped, b) {
                (true, _) => escaped = false,
                (false, b'\\') => escaped = true,
                (false, b'"') => in_string = false,
                _ => {}
            }
        } else if b == b'"' {
            in_string = true;
        } else if bytes[i..].starts_with(b"NaN") || bytes[i..].starts_with(b"Infinity") {
            return true;
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_and_validate() {
        let t = Trace::parse(
            r#"{"task":"x","state":[0.0,1.0],"actions":[[0.5]],"seed":3}"#,
            "t",
        )
        .unwrap();
        assert!(t.validate(2, 1).is_ok());
        assert!(t
            .validate(3, 1)
            .unwrap_err()
            .0
            .contains("\"state\" has 2 values"));
        assert!(t
            .validate(2, 2)
            .unwrap_err()
            .0
            .contains("\"actions\"[0] has 1 values"));
    }

    /// Found by fuzz_trace: the NaN scan of a malformed trace steps over
    /// multi-byte characters.
    #[test]
    fn malformed_non_ascii_text_is_an_error() {
        let e = Trace::parse("\u{79a} ޚNaN", "t").unwrap_err().to_string();
        assert!(e.contains("holds NaN"), "{e}");
        assert!(Trace::parse("ޚ", "t").is_err());
    }

    #[test]
    fn non_finite_and_malformed_inputs_are_named() {
        let e = Trace::parse(r#"{"task":"x","state":[NaN],"actions":[[0]]}"#, "t").unwrap_err();
        assert!(e.0.contains("NaN or Infinity"), "{e}");
        let e = Trace::parse(r#"{"task":"NaN","state":[1e999],"actions":[[0]]}"#, "t").unwrap_err();
        assert!(
            !e.0.contains("NaN or Infinity") && e.0.contains("not a valid trace"),
            "{e}"
        );
        let e = Trace::parse("{\"task\": ", "t").unwrap_err();
        assert!(e.0.contains("not a valid trace"), "{e}");
    }
}
