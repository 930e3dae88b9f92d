//! Replay traces (`mlrl replay --trace FILE`): `Trace::parse` on any text,
//! then `validate` against the sizes the trace itself suggests and others.

use mlrl_shared::trace::Trace;

/// Panics on a finding.
pub fn check(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(trace) = Trace::parse(text, "fuzz.json") {
        let a = trace.actions.first().map_or(0, Vec::len);
        let _ = trace.validate(trace.state.len(), a);
        let _ = trace.validate(18, 6);
    }
}
