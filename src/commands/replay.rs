//! `mlrl replay --trace FILE`: set the trace's post-reset state, run its actions
//! through the task's step, print every observation and reward as JSON.

use super::{make_env, read_input_file};
use mlrl_actors::Env;
use mlrl_shared::input_error;
use mlrl_shared::trace::Trace;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// JSON: {"task": NAME, "state": [mjSTATE_INTEGRATION after reset], "actions": [[...], ...]}
    #[arg(long)]
    trace: PathBuf,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let text = read_input_file(&args.trace)?;
    let trace = Trace::parse(&text, &args.trace.display().to_string())?;
    let mut env = make_env(&trace.task)?;
    trace.validate(env.physics().state_size(), env.action_dim())?;

    let mut obs = vec![0.0; env.obs_dim()];
    let mut out = String::with_capacity(64 * 1024);
    env.restore_reset_state(&trace.state, &mut obs);
    if env.physics().warnings() > 0 || obs.iter().any(|x| !x.is_finite()) {
        return Err(input_error!(
            "{}: field \"state\" is not a valid state of {} (MuJoCo warned, see above)",
            args.trace.display(),
            trace.task
        )
        .into());
    }
    out.push_str("{\"initial_observation\": ");
    write_obs(&mut out, &env, &obs);
    out.push_str(", \"observations\": [");
    let mut rewards = Vec::with_capacity(trace.actions.len());
    for (t, action) in trace.actions.iter().enumerate() {
        let step = env.step(action, &mut obs);
        if step.unstable || !step.reward.is_finite() || obs.iter().any(|x| !x.is_finite()) {
            return Err(input_error!(
                "{}: the simulation became unstable (MuJoCo warned, see above) or non-finite at step {t}; the trace's state or actions are not physical",
                args.trace.display()
            )
            .into());
        }
        rewards.push(step.reward);
        if t > 0 {
            out.push_str(", ");
        }
        write_obs(&mut out, &env, &obs);
    }
    out.push_str("], \"rewards\": ");
    out.push_str(&serde_json::to_string(&rewards)?);
    out.push_str("}\n");
    std::io::stdout().lock().write_all(out.as_bytes())?;
    Ok(())
}

/// `{key: [floats], ...}` in the task's key order (serde_json's maps would sort).
fn write_obs(out: &mut String, env: &Env, obs: &[f64]) {
    out.push('{');
    for (i, (key, values)) in env.split_obs(obs).into_iter().enumerate() {
        if i > 0 {
            out.push_str(", ");
        }
        let values = serde_json::to_string(values).expect("finite floats serialise");
        let _ = write!(out, "\"{key}\": {values}");
    }
    out.push('}');
}
