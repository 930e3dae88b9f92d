//! Bad input gives a clear message on stderr and exit status 2, never a panic.

mod common;
use common::*;

/// Runs mlrl, expects exit 2 and a stderr that contains every `needle`.
fn expect_input_error(args: &[&str], needles: &[&str]) {
    let out = mlrl(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{args:?}: expected exit 2, got {:?}; stderr: {stderr}",
        out.status
    );
    assert!(!stderr.contains("panicked"), "{args:?} panicked: {stderr}");
    for n in needles {
        assert!(
            stderr.contains(n),
            "{args:?}: stderr should mention {n:?}: {stderr}"
        );
    }
    assert!(
        out.stdout.is_empty(),
        "{args:?}: nothing on stdout on error"
    );
}

fn trace_file(name: &str, text: &str) -> String {
    let path = scratch(&format!("bad-input-{name}")).join("trace.json");
    std::fs::write(&path, text).unwrap();
    path.display().to_string()
}

/// A valid walker-walk trace: state size and action dimension from `mlrl tasks`.
fn walker_trace(state_len: usize, actions: &str) -> String {
    let state = vec!["0.0"; state_len].join(",");
    format!(r#"{{"task": "walker-walk", "state": [{state}], "actions": {actions}}}"#)
}

const WALKER_STATE: usize = 91;

#[test]
fn unknown_task_lists_the_valid_ones() {
    let all = mlrl_shared::config::TASKS;
    expect_input_error(
        &["rollout", "--task", "walker-run"],
        &[&["\"walker-run\""][..], &all].concat(),
    );
    let t = trace_file(
        "unknown-task",
        r#"{"task": "hopper-hop", "state": [0], "actions": [[0]]}"#,
    );
    expect_input_error(
        &["replay", "--trace", &t],
        &["\"hopper-hop\"", "walker-walk"],
    );
}

#[test]
fn a_valid_trace_is_accepted() {
    // The bad cases below differ from this one in one thing each.
    let t = trace_file("valid", &walker_trace(WALKER_STATE, "[[0,0,0,0,0,0]]"));
    let out = mlrl(&["replay", "--trace", &t]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn wrong_state_length() {
    let t = trace_file(
        "state-length",
        &walker_trace(WALKER_STATE - 1, "[[0,0,0,0,0,0]]"),
    );
    expect_input_error(&["replay", "--trace", &t], &["\"state\"", "90", "91"]);
}

#[test]
fn wrong_action_dimension_and_count() {
    let t = trace_file(
        "action-dim",
        &walker_trace(WALKER_STATE, "[[0,0,0,0,0,0],[0,0,0]]"),
    );
    expect_input_error(
        &["replay", "--trace", &t],
        &["\"actions\"[1]", "has 3 values", "6"],
    );
    let t = trace_file("action-count", &walker_trace(WALKER_STATE, "[]"));
    expect_input_error(&["replay", "--trace", &t], &["\"actions\" is empty"]);
}

#[test]
fn non_finite_values() {
    let t = trace_file("nan", &walker_trace(WALKER_STATE, "[[0,0,NaN,0,0,0]]"));
    expect_input_error(&["replay", "--trace", &t], &["NaN or Infinity"]);
    let t = trace_file("inf", &walker_trace(WALKER_STATE, "[[0,0,Infinity,0,0,0]]"));
    expect_input_error(&["replay", "--trace", &t], &["NaN or Infinity"]);
    let t = trace_file(
        "overflow",
        &walker_trace(WALKER_STATE, "[[0,0,1e999,0,0,0]]"),
    );
    expect_input_error(&["replay", "--trace", &t], &["not a valid trace"]);
}

#[test]
fn unphysical_state_is_an_input_error_not_garbage_output() {
    let t = trace_file(
        "unphysical",
        &walker_trace(WALKER_STATE, "[[0,0,0,0,0,0]]").replace("[0.0,", "[0.0,1e300,"),
    );
    let t = trace_file(
        "unphysical",
        &std::fs::read_to_string(&t)
            .unwrap()
            .replacen(",0.0]", "]", 1),
    );
    expect_input_error(&["replay", "--trace", &t], &["unstable", "at step 0"]);
}

#[test]
fn invalid_json_and_missing_fields() {
    let t = trace_file("truncated", r#"{"task": "walker-walk", "state": [0.0,"#);
    expect_input_error(&["replay", "--trace", &t], &["not a valid trace", "line 1"]);
    let t = trace_file(
        "missing-field",
        r#"{"task": "walker-walk", "state": [0.0]}"#,
    );
    expect_input_error(&["replay", "--trace", &t], &["missing field `actions`"]);
    let t = trace_file(
        "wrong-type",
        r#"{"task": "walker-walk", "state": "zero", "actions": [[0]]}"#,
    );
    expect_input_error(
        &["replay", "--trace", &t],
        &["not a valid trace", "invalid type"],
    );
}

#[test]
fn missing_file() {
    expect_input_error(
        &["replay", "--trace", "/nonexistent/trace.json"],
        &["cannot read /nonexistent/trace.json"],
    );
}

#[test]
fn bad_flags_exit_2() {
    expect_input_error(
        &["rollout", "--task", "walker-walk", "--episodes", "many"],
        &["--episodes"],
    );
    expect_input_error(
        &["rollout", "--task", "walker-walk", "--policy", "clever"],
        &["clever"],
    );
}
