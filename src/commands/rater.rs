//! `mlrl rater ...` and `mlrl ratings ...`: handed to the `mlrl-rater` binary
//! beside this one (the raters crate). Raters render with EGL/Mesa, which must
//! not share a process with libtorch (the learner's), so they are a binary of
//! their own; these subcommands exist so that users need to know only `mlrl`.

use std::ffi::OsString;
use std::os::unix::process::CommandExt;
use std::path::PathBuf;

/// The arguments after `mlrl rater` / `mlrl ratings`, passed on unchanged.
#[derive(clap::Args)]
pub struct Args {
    #[arg(
        trailing_var_arg = true,
        allow_hyphen_values = true,
        value_name = "ARGS"
    )]
    args: Vec<OsString>,
}

/// The `mlrl-rater` binary next to the running `mlrl`.
fn rater_binary() -> anyhow::Result<PathBuf> {
    super::sibling("mlrl-rater")
}

/// Replaces this process with `mlrl-rater <first...> <args...>`.
pub fn exec(first: &[&str], args: Args) -> anyhow::Result<()> {
    let err = std::process::Command::new(rater_binary()?)
        .args(first)
        .args(args.args)
        .exec();
    Err(anyhow::anyhow!("cannot start mlrl-rater: {err}"))
}
