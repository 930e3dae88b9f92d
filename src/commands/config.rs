//! `mlrl config --config FILE [--set KEY=VALUE ...]`: load a run configuration
//! with its `base` files and the overrides, validate it, print it as TOML.

use mlrl_shared::config::Config;
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The run configuration, e.g. configs/walker-walk.toml.
    #[arg(long)]
    config: PathBuf,
    /// Override one value (repeatable, applied in order), e.g.
    /// --set ppo.clip_range=0.2 --set 'ppo.policy_hidden=[64, 64]'. The value is
    /// read as TOML, or else taken as a bare string (run.task=walker-walk).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let config = Config::load(&args.config, &args.set)?;
    std::io::stdout().write_all(config.to_toml_string().as_bytes())?;
    Ok(())
}
