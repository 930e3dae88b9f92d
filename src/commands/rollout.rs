//! `mlrl rollout --policy random|zero|RUN_DIR [--task T] --episodes N --seed S
//! [--max-steps N] [--video FILE]`: one JSON line per episode with its return
//! and length.
//!
//! `--policy RUN_DIR` (or a `policy.json` / `policy_best.json` path) runs a
//! trained policy as the actors run it (plain Rust, no libtorch), acting
//! with its mean unless `--stochastic`; the task is the policy's own.
//! `--video FILE` renders the first episode (`mlrl_actors::render`, headless,
//! the raters' camera and 320×240, one frame per step at the task's control
//! rate) and encodes it with ffmpeg: MP4 (H.264), or WebM for a `.webm` name.
//! This process never loads libtorch, so rendering with Mesa is safe here.

use super::make_env;
use mlrl_actors::policy::GaussianPolicy;
use mlrl_actors::render::{default_camera, encode_video, Renderer, VideoFormat, HEIGHT, WIDTH};
use mlrl_shared::policy_file::{PolicyFile, POLICY_FILE};
use mlrl_shared::seeding::{rng, Purpose};
use mlrl_shared::{input_error, InputError};
use std::io::Write;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Task name (see `mlrl tasks`); a trained policy brings its own.
    #[arg(long)]
    task: Option<String>,
    /// `random` (uniform in the action bounds), `zero`, or a run directory
    /// (its policy.json) / a policy.json file.
    #[arg(long, default_value = "random")]
    policy: String,
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Sample the trained policy's actions instead of acting with its mean.
    #[arg(long)]
    stochastic: bool,
    /// End each episode after this many steps (the task's time limit
    /// otherwise).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Write a video of the first episode to FILE: MP4 (H.264), or WebM
    /// when FILE ends in `.webm`.
    #[arg(long, value_name = "FILE")]
    video: Option<PathBuf>,
}

enum Actor {
    Random,
    Zero,
    Trained(Box<GaussianPolicy>),
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let (task, trained) = match args.policy.as_str() {
        "random" | "zero" => (
            args.task
                .clone()
                .ok_or_else(|| input_error!("--task is required with --policy {}", args.policy))?,
            None,
        ),
        path => {
            let mut file = PathBuf::from(path);
            if file.is_dir() {
                file = file.join(POLICY_FILE);
            }
            let policy = PolicyFile::read(&file)?;
            if let Some(t) = &args.task {
                if *t != policy.task {
                    return Err(InputError(format!(
                        "--task {t}: the policy {} was trained on {}",
                        file.display(),
                        policy.task
                    ))
                    .into());
                }
            }
            (policy.task.clone(), Some(policy))
        }
    };
    if args.max_steps == Some(0) {
        return Err(input_error!("--max-steps 0: expected at least 1").into());
    }
    let format = match &args.video {
        Some(path) if path.extension().is_some_and(|e| e == "webm") => Some(VideoFormat::WebM),
        Some(path) if path.extension().is_some_and(|e| e == "mp4") => Some(VideoFormat::Mp4),
        Some(path) => {
            return Err(input_error!(
                "--video {}: expected a file name ending in .mp4 or .webm",
                path.display()
            )
            .into())
        }
        None => None,
    };
    let mut env = make_env(&task)?;
    let gsde_freq = trained.as_ref().and_then(|p| p.gsde_sample_freq);
    let actor = match (args.policy.as_str(), trained) {
        ("random", _) => Actor::Random,
        ("zero", _) => Actor::Zero,
        (_, Some(p)) => {
            let mut g = GaussianPolicy::for_env(&env, &p.policy_hidden, p.activation, 1);
            if p.gsde_sample_freq.is_some() {
                g = g.with_gsde();
            }
            g.load_flat(&p.policy)
                .map_err(|e| input_error!("policy of {}: {e}", args.policy))?;
            Actor::Trained(Box::new(g))
        }
        _ => unreachable!("a trained policy was read"),
    };
    let mut actor = actor;
    let mut init_rng = rng(args.seed, Purpose::EnvInit(0));
    let mut action_rng = rng(args.seed, Purpose::Actions(0));
    let mut obs = vec![0.0; env.obs_dim()];
    let mut action = vec![0.0; env.action_dim()];
    let mut raw = vec![0.0f32; env.action_dim()];
    let mut log_prob = [0.0f32];
    let stdout = std::io::stdout();
    let mut video = match format {
        Some(_) => Some((
            Renderer::new(env.physics(), WIDTH, HEIGHT).map_err(anyhow::Error::msg)?,
            Vec::new(),
        )),
        None => None,
    };
    let camera = default_camera(&task);
    for episode in 0..args.episodes {
        env.reset(&mut init_rng, &mut obs);
        let (mut ret, mut len) = (0.0, 0usize);
        loop {
            if let (0, Some((renderer, frames))) = (episode, video.as_mut()) {
                // The state the step's action is taken in.
                let frame = renderer
                    .render(env.physics_mut(), camera)
                    .map_err(anyhow::Error::msg)?;
                frames.push(frame.to_vec());
            }
            match &mut actor {
                Actor::Random => {
                    env.random_action(&mut action_rng, &mut action);
                }
                Actor::Zero => {}
                Actor::Trained(p) => {
                    if let Some(freq) = gsde_freq.filter(|_| args.stochastic) {
                        if len % freq == 0 {
                            p.resample_noise(1, &mut action_rng);
                        }
                    }
                    p.act(
                        &obs,
                        &mut action_rng,
                        !args.stochastic,
                        &mut action,
                        &mut raw,
                        &mut log_prob,
                    )
                }
            }
            let step = env.step(&action, &mut obs);
            ret += step.reward;
            len += 1;
            if step.last || args.max_steps == Some(len) {
                break;
            }
        }
        let line = serde_json::json!({"episode": episode, "return": ret, "length": len});
        writeln!(stdout.lock(), "{line}")?;
    }
    if let (Some((_, frames)), Some(path), Some(format)) = (video, &args.video, format) {
        let fps = 1.0 / (env.n_sub_steps() as f64 * env.physics().timestep());
        encode_video(&frames, WIDTH, HEIGHT, fps, path, format)
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))?;
        tracing::info!(
            "{} frames of episode 0 at {fps} fps in {}",
            frames.len(),
            path.display()
        );
    }
    Ok(())
}
