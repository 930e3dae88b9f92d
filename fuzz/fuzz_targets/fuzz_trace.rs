//! The fuzz target of `checks/trace.rs` (also run over the committed
//! inputs by the workspace's `tests/fuzz_regressions.rs`).
#![no_main]

#[path = "../checks/trace.rs"]
mod check;

libfuzzer_sys::fuzz_target!(|data: &[u8]| check::check(data));
