//! `mlrl train`: one training run into its run directory
//! (`mlrl_shared::run_dir` has the layout).
//!
//! ```text
//! mlrl train --config configs/cartpole-balance.toml [--set K=V ...] [--runs runs]
//! mlrl train --task walker-walk --algo rbrl-kl --seed 3  # configs/walker-walk.toml
//! mlrl train --run-dir runs/cartpole-balance-rbrl-kl-seed0  # the run's own config.toml
//! ```
//!
//! `--task`, `--algo` and `--seed` are `--set run.task=...`, `run.algorithm`
//! and `run.seed` (before the other `--set`s); `--task` without `--config`
//! takes `configs/<task>.toml` from the current directory.
//!
//! With `--config`, the resolved config is written to `RUNS/<run.name>/config.toml`
//! (or `--run-dir`); a directory that already holds a different config is
//! refused, so two runs never share one. With `--run-dir` alone, the config is
//! the directory's `config.toml` (how `mlrl sweep` starts its runs). A run
//! whose status is `done` is not run again (`--force` reruns it). Each attempt
//! marks the status `running` and ends `done`, `interrupted` or `failed`. A
//! learned run that has a checkpoint (`checkpoints/`, taken at every
//! evaluation and on SIGINT/SIGTERM) resumes from it: its files keep the
//! rows up to the checkpoint and go on, and the synchronous engine writes
//! the same rows as a run never interrupted. Without one (or with `--force`)
//! an attempt starts from zero: `eval.csv` afresh and the previous
//! attempt's ratings set aside.
//!
//! What runs depends on `run.algorithm`:
//! - `random`: the lower reference. Nothing is trained: at every evaluation
//!   point (env steps 0, `eval.every_steps`, ... up to `run.total_steps`) it
//!   runs `eval.episodes` episodes with actions uniform in the task's bounds.
//!   Real physics and rewards; the steps between evaluation points are not
//!   simulated, since nothing would learn from them.
//! - `rbrl`, `rbrl-kl`, `ppo`: the `mlrl-learner` process trains the run
//!   (PPO in tch, actor processes over iceoryx2; the reward model and the KL
//!   push-away for the rating algorithms) and ends its status: `done`,
//!   `interrupted` (SIGINT/SIGTERM; exit status 130, as `mlrl sweep`) or `failed`.

use super::make_env;
use anyhow::Context;
use mlrl_shared::config::{Algorithm, Config, CpuKernels};
use mlrl_shared::run_dir::{self, mean_se, now_unix, EvalRow, RunDir, State, Status};
use mlrl_shared::seeding::{rng, Purpose};
use mlrl_shared::{input_error, InputError};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The run's config file (with its `base` files); writes the run
    /// directory. Default with --task: configs/<task>.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// The task: `--set run.task=TASK` (`mlrl tasks` lists them).
    #[arg(long)]
    task: Option<String>,
    /// The algorithm: `--set run.algorithm=ALGO` (ppo, rbrl, rbrl-kl, random).
    #[arg(long)]
    algo: Option<String>,
    /// The seed: `--set run.seed=SEED`.
    #[arg(long)]
    seed: Option<u64>,
    /// Override a config value, e.g. `--set run.seed=3` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Where run directories go with --config: RUNS/<run.name>.
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
    /// The run directory: with --config, instead of RUNS/<run.name>; alone,
    /// the run whose config.toml to train.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Train from the start even if the status says done or a checkpoint
    /// could resume the run.
    #[arg(long)]
    force: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (run, config) = prepare(&args)?;
    if run.is_done() && !args.force {
        println!(
            "{}: already done (status.json); --force trains it again",
            run.path.display()
        );
        return Ok(());
    }
    let attempt = match run.status()? {
        Some(s) => s.attempt + 1,
        None => 1,
    };
    if args.force {
        run.clear_checkpoints()
            .with_context(|| format!("removing the checkpoints of {}", run.path.display()))?;
    }
    let resume = config.run.algorithm != Algorithm::Random && run.has_checkpoint();
    let mut status = Status {
        state: State::Running,
        started_unix: now_unix(),
        finished_unix: None,
        error: None,
        attempt,
    };
    run.write_status(&status)
        .with_context(|| format!("writing {}", run.file(run_dir::STATUS).display()))?;
    if !resume {
        run.reset_eval()
            .with_context(|| format!("writing {}", run.file(run_dir::EVAL).display()))?;
    }
    tracing::info!(
        "mlrl train: {} ({} on {}, seed {}, attempt {attempt}{}) in {}",
        config.run.name.as_deref().unwrap_or(""),
        config.run.algorithm,
        config.run.task,
        config.run.seed,
        if resume { ", resuming" } else { "" },
        run.path.display()
    );
    if config.run.algorithm != Algorithm::Random {
        if attempt > 1 && !resume {
            set_aside_ratings(&run, attempt - 1)?;
        }
        return learner(&run, &config);
    }
    let result = random_baseline(&run, &config);
    status.finished_unix = Some(now_unix());
    match &result {
        Ok(()) => status.state = State::Done,
        Err(e) => {
            status.state = State::Failed;
            status.error = Some(format!("{e:#}"));
        }
    }
    run.write_status(&status)
        .with_context(|| format!("writing {}", run.file(run_dir::STATUS).display()))?;
    result
}

/// A new attempt without a checkpoint trains from the start, so the ratings
/// of the previous one — its queries' segments are gone — are set aside as
/// `<file>.attempt<N>` rather than delivered to the new learner, whose
/// sequence numbers start again at 1.
fn set_aside_ratings(run: &RunDir, previous: u32) -> anyhow::Result<()> {
    for name in [
        run_dir::RATINGS_DB,
        "ratings.sqlite-wal",
        "ratings.sqlite-shm",
        "ratings.jsonl",
        "rating_metrics.csv",
    ] {
        let from = run.file(name);
        if from.exists() {
            let to = run.file(&format!("{name}.attempt{previous}"));
            std::fs::rename(&from, &to)
                .with_context(|| format!("moving {} to {}", from.display(), to.display()))?;
        }
    }
    Ok(())
}

fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx2");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// Exit status of `mlrl-learner` for an interrupted run.
const LEARNER_INTERRUPTED: i32 = 3;
/// Exit status of `mlrl train` (and `mlrl sweep`) for an interrupted run:
/// 128 + SIGINT, the shell's convention.
pub const EXIT_INTERRUPTED: i32 = 130;

/// `rbrl`, `rbrl-kl`, `ppo`: the `mlrl-learner` binary beside this one trains
/// the run (it links libtorch, which this binary does not) and ends its
/// status. SIGINT and SIGTERM reach it (a terminal's Ctrl-C reaches the whole
/// process group; a SIGTERM to this process is passed on), and it stops its
/// actors and marks the run interrupted. If it dies without ending the status
/// (SIGKILL, a crash), the run is marked failed here.
fn learner(run: &RunDir, config: &Config) -> anyhow::Result<()> {
    let kernels = config.learner.cpu_kernels;
    if kernels == CpuKernels::Avx2 && !has_avx2() {
        return Err(input_error!(
            "learner.cpu_kernels = \"avx2\": this CPU has no AVX2; use \"native\""
        )
        .into());
    }
    let exe = super::sibling("mlrl-learner")?;
    if std::env::var_os("MLRL_ACTOR_BIN").is_none() {
        super::sibling("mlrl-actor")?; // the learner starts it from the same folder
    }
    let mut child = std::process::Command::new(&exe)
        .arg("--run-dir")
        .arg(&run.path)
        .envs(kernels.env().iter().copied())
        .spawn()
        .with_context(|| format!("starting {}", exe.display()))?;
    let pid = child.id() as libc::pid_t;
    let mut signals = signal_hook::iterator::Signals::new([
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ])?;
    let handle = signals.handle();
    let forward = std::thread::spawn(move || {
        for signal in signals.forever() {
            // SAFETY: kill(2) on our own child's pid.
            unsafe {
                libc::kill(
                    pid,
                    if signal == signal_hook::consts::SIGINT {
                        libc::SIGINT
                    } else {
                        libc::SIGTERM
                    },
                );
            }
        }
    });
    let exit = child.wait()?;
    handle.close();
    let _ = forward.join();
    match exit.code() {
        Some(0) => Ok(()),
        Some(2) => Err(InputError(format!(
            "{}: the learner refused the run's config (see its message above)",
            run.path.display()
        ))
        .into()),
        Some(LEARNER_INTERRUPTED) => {
            tracing::info!(
                "mlrl train: {} interrupted; train it again to rerun it",
                run.path.display()
            );
            std::process::exit(EXIT_INTERRUPTED);
        }
        _ => {
            if let Ok(Some(s)) = run.status() {
                if s.state == State::Running {
                    let failed = Status {
                        state: State::Failed,
                        finished_unix: Some(now_unix()),
                        error: Some(format!(
                            "mlrl-learner ended ({exit}) without ending the run"
                        )),
                        ..s
                    };
                    run.write_status(&failed)?;
                }
            }
            anyhow::bail!("mlrl-learner ended ({exit}); see its messages above")
        }
    }
}

/// The run directory and its config, written or read as the flags say.
fn prepare(args: &Args) -> anyhow::Result<(RunDir, Config)> {
    let shortcuts = args.task.is_some() || args.algo.is_some() || args.seed.is_some();
    let default_config = args
        .task
        .as_ref()
        .map(|t| PathBuf::from("configs").join(format!("{t}.toml")));
    let Some(config_path) = args.config.clone().or(default_config) else {
        if shortcuts || !args.set.is_empty() {
            return Err(input_error!(
                "--algo, --seed and --set need a config: give --config FILE or --task TASK \
                 (which takes configs/<task>.toml)"
            )
            .into());
        }
        let Some(dir) = &args.run_dir else {
            return Err(input_error!("give --config FILE, --task TASK or --run-dir DIR").into());
        };
        let run = RunDir::new(dir);
        let config = Config::load(run.file(run_dir::CONFIG), &[])?;
        return Ok((run, config));
    };
    if args.config.is_none() && !config_path.is_file() {
        return Err(input_error!(
            "--task {}: no {} here (run from the checkout, or give --config FILE)",
            args.task.as_deref().unwrap_or_default(),
            config_path.display()
        )
        .into());
    }
    let mut sets: Vec<String> = Vec::new();
    if let Some(t) = &args.task {
        sets.push(format!("run.task={t}"));
    }
    if let Some(a) = &args.algo {
        sets.push(format!("run.algorithm={a}"));
    }
    if let Some(s) = args.seed {
        sets.push(format!("run.seed={s}"));
    }
    sets.extend(args.set.iter().cloned());
    let config = Config::load(&config_path, &sets)?;
    let name = config.run.name.clone().expect("load fills in run.name");
    let run = RunDir::new(
        args.run_dir
            .clone()
            .unwrap_or_else(|| args.runs.join(&name)),
    );
    std::fs::create_dir_all(&run.path)
        .with_context(|| format!("creating {}", run.path.display()))?;
    let text = config.to_toml_string();
    let existing = run.file(run_dir::CONFIG);
    match std::fs::read_to_string(&existing) {
        Ok(old) if old == text => {}
        Ok(_) => {
            let what = match Config::load(&existing, &[]) {
                Ok(there) => format!(
                    "it differs in {}",
                    crate::sweep::plan::differences(&there, &config)
                ),
                Err(e) => format!("it does not load ({e})"),
            };
            return Err(InputError(format!(
                "{} holds another run's config: {what} (there → this run). Pick another \
                 --set run.name=NAME or --run-dir, or remove that directory",
                existing.display(),
            ))
            .into());
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            run_dir::write_atomic(&existing, text.as_bytes())
                .with_context(|| format!("writing {}", existing.display()))?;
        }
        Err(e) => return Err(e).with_context(|| format!("reading {}", existing.display())),
    }
    Ok((run, config))
}

/// The evaluation points: 0, every, 2·every, ... and `total` itself.
pub fn eval_points(total: u64, every: u64) -> Vec<u64> {
    let mut points: Vec<u64> = (0..=total / every).map(|k| k * every).collect();
    if points.last() != Some(&total) {
        points.push(total);
    }
    points
}

/// `run.algorithm = "random"`: evaluations of uniform random actions.
fn random_baseline(run: &RunDir, config: &Config) -> anyhow::Result<()> {
    let mut env = make_env(&config.run.task)?;
    let seed = config.run.seed;
    let mut init_rng = rng(seed, Purpose::EvalInit(0));
    let mut action_rng = rng(seed, Purpose::EvalActions(0));
    let mut obs = vec![0.0; env.obs_dim()];
    let mut action = vec![0.0; env.action_dim()];
    for env_steps in eval_points(config.run.total_steps, config.eval.every_steps) {
        let mut returns = Vec::with_capacity(config.eval.episodes);
        for _ in 0..config.eval.episodes {
            env.reset(&mut init_rng, &mut obs);
            let mut ret = 0.0;
            loop {
                env.random_action(&mut action_rng, &mut action);
                let step = env.step(&action, &mut obs);
                ret += step.reward;
                if step.last {
                    break;
                }
            }
            returns.push(ret);
        }
        let (mean, se) = mean_se(&returns);
        run.append_eval(&EvalRow {
            env_steps,
            episodes: returns.len(),
            return_mean: mean,
            return_se: se,
        })
        .with_context(|| format!("writing {}", run.file(run_dir::EVAL).display()))?;
        tracing::info!("mlrl train: {env_steps} steps: return {mean:.2} ± {se:.2}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaluation_points_include_zero_and_the_end() {
        assert_eq!(eval_points(300, 100), [0, 100, 200, 300]);
        assert_eq!(eval_points(250, 100), [0, 100, 200, 250]);
        assert_eq!(eval_points(50, 100), [0, 50]);
    }
}
