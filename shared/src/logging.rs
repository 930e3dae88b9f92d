//! The logger of every mlrl process (`mlrl`, `mlrl-learner`, `mlrl-actor`,
//! `mlrl-rater`): `tracing` events to stderr as `LEVEL message` lines,
//! filtered by `RUST_LOG` (`info` when it is unset: errors, warnings and
//! progress), with the `log` records of dependencies (mujoco-rs, iceoryx2's
//! through `log`) forwarded into it. `mlrl -q`, `-v` and `-vv` set
//! `RUST_LOG` to `warn`, `debug` and `trace` for the command and for the
//! processes it starts, which inherit it.
//!
//! A process's last error before it exits is printed whatever the filter
//! (its `main` writes it), so `RUST_LOG=off` hides everything else.

use crate::{input_error, InputError};
use tracing_subscriber::EnvFilter;

/// Installs the logger; a second call is a no-op. A `RUST_LOG` that does not
/// parse is an input error naming it.
pub fn init() -> Result<(), InputError> {
    let filter = match std::env::var("RUST_LOG") {
        Ok(text) if !text.trim().is_empty() => EnvFilter::try_new(&text).map_err(|e| {
            input_error!(
                "RUST_LOG={text:?}: {e} (expected e.g. warn, info, debug or mlrl_learner=debug)"
            )
        })?,
        _ => EnvFilter::new("info"),
    };
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .without_time()
        .with_target(false)
        .with_ansi(false)
        .try_init();
    Ok(())
}
