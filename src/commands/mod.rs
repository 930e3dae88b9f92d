//! One module per subcommand; each has `Args` (clap) and `run`.

pub mod config;
pub mod rater;
pub mod replay;
pub mod report;
pub mod rollout;
pub mod segments;
pub mod sweep;
pub mod train;

use mlrl_actors::{Env, EnvError, TASK_NAMES};
use mlrl_shared::{input_error, InputError};
use std::path::PathBuf;

/// The binaries `mlrl` runs, each from the workspace member that builds it.
pub const SIBLINGS: [(&str, &str); 3] = [
    ("mlrl-learner", "learner"),
    ("mlrl-actor", "actors"),
    ("mlrl-rater", "raters"),
];

/// `name` (one of [`SIBLINGS`]) in the folder of the running `mlrl`, where
/// `cargo build` and `cargo install` put it. Missing, the error names it and
/// how to get it: `cargo install --path .` installs only `mlrl`, since each
/// binary belongs to its own package.
pub fn sibling(name: &str) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe()?;
    let path = exe.with_file_name(name);
    if path.is_file() {
        return Ok(path);
    }
    let member = SIBLINGS
        .iter()
        .find(|(n, _)| *n == name)
        .map_or(".", |(_, m)| m);
    anyhow::bail!(
        "{name} is missing: mlrl runs it from its own folder ({}). From the checkout, \
         build it with `cargo build --release -p mlrl-{member} --bins` (./dev run builds \
         every binary), or install it beside an installed mlrl with \
         `cargo install --locked --path {member}` (`cargo install --path .` installs only \
         mlrl; the others are `--path learner`, `--path actors`, `--path raters`)",
        path.display()
    )
}

/// Builds a task, turning a bad task name into an input error (exit 2).
pub fn make_env(task: &str) -> anyhow::Result<Env> {
    Env::new(task).map_err(|e| match e {
        EnvError::UnknownTask(_) => InputError(e.to_string()).into(),
        other => anyhow::Error::new(other),
    })
}

/// `mlrl tasks`.
pub fn tasks() -> anyhow::Result<()> {
    for name in TASK_NAMES {
        let env = make_env(name)?;
        let keys: Vec<String> = env
            .obs_keys()
            .iter()
            .map(|k| format!("{}:{}", k.name, k.size))
            .collect();
        println!(
            "{name:<18} obs {:>3} ({})  action {:>2}  substeps {:>2}  steps/episode {}",
            env.obs_dim(),
            keys.join(" "),
            env.action_dim(),
            env.n_sub_steps(),
            env.episode_steps()
        );
    }
    Ok(())
}

/// Reads a file the user named, as an input error if it cannot be read.
pub fn read_input_file(path: &std::path::Path) -> Result<String, InputError> {
    std::fs::read_to_string(path).map_err(|e| input_error!("cannot read {}: {e}", path.display()))
}
