//! `mlrl rollout --task T --policy random --episodes N --seed S`: one JSON line
//! per episode with its return and length.

use super::make_env;
use mlrl_shared::seeding::{rng, Purpose};
use rand::Rng;
use std::io::Write;

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Policy {
    /// Actions uniform in the task's action bounds.
    Random,
    /// All-zero actions.
    Zero,
}

#[derive(clap::Args)]
pub struct Args {
    /// Task name (see `mlrl tasks`).
    #[arg(long)]
    task: String,
    #[arg(long, value_enum, default_value = "random")]
    policy: Policy,
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut env = make_env(&args.task)?;
    let mut init_rng = rng(args.seed, Purpose::EnvInit(0));
    let mut action_rng = rng(args.seed, Purpose::Actions(0));
    let (low, high) = env.action_bounds();
    let (low, high) = (low.to_vec(), high.to_vec());
    let mut obs = vec![0.0; env.obs_dim()];
    let mut action = vec![0.0; env.action_dim()];
    let stdout = std::io::stdout();
    for episode in 0..args.episodes {
        env.reset(&mut init_rng, &mut obs);
        let (mut ret, mut len) = (0.0, 0usize);
        loop {
            if let Policy::Random = args.policy {
                for (a, (&lo, &hi)) in action.iter_mut().zip(low.iter().zip(&high)) {
                    *a = lo + (hi - lo) * action_rng.gen::<f64>();
                }
            }
            let step = env.step(&action, &mut obs);
            ret += step.reward;
            len += 1;
            if step.last {
                break;
            }
        }
        let line = serde_json::json!({"episode": episode, "return": ret, "length": len});
        writeln!(stdout.lock(), "{line}")?;
    }
    Ok(())
}
