//! Evaluation episodes with the true reward: the current policy (as the
//! actors run it, in plain Rust) on fresh episodes of the task, acting with
//! its mean when `eval.deterministic`. Initial states come from
//! `Purpose::EvalInit(0)` and action noise from `Purpose::EvalActions(0)`, one
//! stream each over the whole run, as the random baseline's.

use mlrl_actors::policy::GaussianPolicy;
use mlrl_actors::Env;
use mlrl_shared::config::Config;
use mlrl_shared::seeding::{rng, Purpose, Rng};

pub use mlrl_shared::run_dir::mean_se;

/// Runs the evaluation episodes of a run.
pub struct Evaluator {
    env: Env,
    policy: GaussianPolicy,
    init_rng: Rng,
    action_rng: Rng,
    episodes: usize,
    deterministic: bool,
    /// gSDE's resampling period (stochastic evaluation only).
    gsde_freq: Option<usize>,
}

impl Evaluator {
    pub fn new(config: &Config) -> anyhow::Result<Evaluator> {
        let env = Env::new(&config.run.task)?;
        let mut policy =
            GaussianPolicy::for_env(&env, &config.ppo.policy_hidden, config.ppo.activation, 1);
        if config.ppo.gsde {
            policy = policy.with_gsde();
        }
        Ok(Evaluator {
            env,
            policy,
            gsde_freq: config.ppo.gsde.then_some(config.ppo.gsde_sample_freq),
            init_rng: rng(config.run.seed, Purpose::EvalInit(0)),
            action_rng: rng(config.run.seed, Purpose::EvalActions(0)),
            episodes: config.eval.episodes,
            deterministic: config.eval.deterministic,
        })
    }

    /// Its generators (initial states, actions), for a checkpoint.
    pub fn rngs(&self) -> (Rng, Rng) {
        (self.init_rng.clone(), self.action_rng.clone())
    }
    /// Takes back generators from [`Evaluator::rngs`].
    pub fn set_rngs(&mut self, (init, action): (Rng, Rng)) {
        self.init_rng = init;
        self.action_rng = action;
    }

    /// The returns of `eval.episodes` episodes of the policy `flat`
    /// (`GaussianPolicy::load_flat`'s layout).
    pub fn run(&mut self, flat: &[f32]) -> anyhow::Result<Vec<f64>> {
        self.policy.load_flat(flat).map_err(anyhow::Error::msg)?;
        let (o, a) = (self.env.obs_dim(), self.env.action_dim());
        let mut obs = vec![0.0; o];
        let mut action = vec![0.0; a];
        let mut raw = vec![0.0f32; a];
        let mut log_prob = [0.0f32];
        let mut returns = Vec::with_capacity(self.episodes);
        for _ in 0..self.episodes {
            self.env.reset(&mut self.init_rng, &mut obs);
            let mut ret = 0.0;
            for t in 0.. {
                if let Some(freq) = self.gsde_freq.filter(|_| !self.deterministic) {
                    if t % freq == 0 {
                        self.policy.resample_noise(1, &mut self.action_rng);
                    }
                }
                self.policy.act(
                    &obs,
                    &mut self.action_rng,
                    self.deterministic,
                    &mut action,
                    &mut raw,
                    &mut log_prob,
                );
                let step = self.env.step(&action, &mut obs);
                ret += step.reward;
                if step.last || step.unstable {
                    break;
                }
            }
            returns.push(ret);
        }
        Ok(returns)
    }
}
