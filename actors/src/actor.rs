//! One rollout actor: E environments of one task stepped together, the policy
//! run on all E observations at once, each rollout written into a chunk
//! ([`mlrl_shared::wire`]) — the payload an actor process publishes.
//!
//! The transport (iceoryx2 shared memory, per the design) is not here: an actor
//! fills whatever `&mut [f64]` it is given, so the same code writes into a
//! loaned shared-memory sample or, in tests and benchmarks, into a `Vec`.
//!
//! Seeding: environment `i` of actor `k` (global index `k·E + i`) draws its
//! initial states from `Purpose::EnvInit(k·E + i)`; actor `k` draws its action
//! noise from `Purpose::Actions(k)`. A run is reproducible for a fixed K and E.
//!
//! A step that MuJoCo flags unstable (dm_control would raise `PhysicsError`)
//! ends its episode as terminal — no bootstrap from a state MuJoCo may have
//! reset — and is counted in [`Actor::unstable_episodes`] for the metrics.

use crate::policy::{Activation, GaussianPolicy, Mlp, Scratch};
use crate::tasks::{Env, EnvError, EnvSnapshot};
use mlrl_shared::seeding::{rng, Purpose, Rng};
use mlrl_shared::wire::{ChunkHeader, ChunkLayout, ChunkViewMut, EpisodeEnd, CHUNK_VERSION};
#[cfg(test)]
use mlrl_shared::wire::{END_CONTINUE, END_TRUNCATED};

/// What an actor is.
#[derive(Clone, Debug)]
pub struct ActorSpec {
    pub task: String,
    /// This actor's index among the run's K actors.
    pub index: u32,
    pub envs: usize,
    /// Steps per environment per chunk.
    pub steps: usize,
    pub seed: u64,
    pub policy_hidden: Vec<usize>,
    pub value_hidden: Vec<usize>,
    pub activation: Activation,
    /// gSDE's exploration (`ppo.gsde`): its matrices are drawn anew every
    /// this many steps of a chunk, from its first; `None`: the plain Gaussian.
    pub gsde_sample_freq: Option<usize>,
}

/// An actor between two chunks ([`Actor::snapshot`]): what a checkpoint
/// keeps of it.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ActorSnapshot {
    pub task: String,
    pub index: u32,
    /// The weights' version it last loaded.
    pub policy_version: u64,
    /// The sequence number of its next chunk.
    pub sequence: u64,
    pub envs: Vec<EnvSnapshot>,
    pub init_rngs: Vec<Rng>,
    pub action_rng: Rng,
    pub obs: Vec<f64>,
    pub returns: Vec<f64>,
    pub unstable_episodes: u64,
}

impl ActorSnapshot {
    pub fn to_bytes(&self) -> Vec<u8> {
        postcard::to_stdvec(self).expect("an actor snapshot serialises")
    }
    pub fn from_bytes(bytes: &[u8]) -> Result<ActorSnapshot, String> {
        postcard::from_bytes(bytes).map_err(|e| format!("an actor snapshot: {e}"))
    }
}

pub struct Actor {
    spec: ActorSpec,
    envs: Vec<Env>,
    init_rngs: Vec<Rng>,
    action_rng: Rng,
    policy: GaussianPolicy,
    value: Mlp,
    value_scratch: Scratch,
    policy_version: u64,
    sequence: u64,
    layout: ChunkLayout,
    /// Per-step buffers for the E environments (row-major, env by env).
    obs: Vec<f64>,
    norm_obs: Vec<f32>,
    actions: Vec<f64>,
    raw_actions: Vec<f32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    /// Running returns of the episodes in progress, and those finished.
    returns: Vec<f64>,
    finished: Vec<f64>,
    unstable_episodes: u64,
}

impl ActorSpec {
    /// Actor `index` of the run that `config` describes.
    pub fn from_config(config: &mlrl_shared::config::Config, index: u32) -> ActorSpec {
        ActorSpec {
            task: config.run.task.clone(),
            index,
            envs: config.actors.envs_per_process,
            steps: config.ppo.steps_per_env,
            seed: config.run.seed,
            policy_hidden: config.ppo.policy_hidden.clone(),
            value_hidden: config.ppo.value_hidden.clone(),
            activation: config.ppo.activation,
            gsde_sample_freq: config.ppo.gsde.then_some(config.ppo.gsde_sample_freq),
        }
    }
}

impl Actor {
    /// Builds the environments and resets each one.
    pub fn new(spec: ActorSpec) -> Result<Actor, EnvError> {
        assert!(
            spec.envs > 0 && spec.steps > 0,
            "an actor needs environments and steps"
        );
        let envs: Vec<Env> = (0..spec.envs)
            .map(|_| Env::new(&spec.task))
            .collect::<Result<_, _>>()?;
        let first = spec.index as usize * spec.envs;
        let init_rngs = (0..spec.envs)
            .map(|i| rng(spec.seed, Purpose::EnvInit((first + i) as u32)))
            .collect();
        let (o, a) = (envs[0].obs_dim(), envs[0].action_dim());
        let mut policy =
            GaussianPolicy::for_env(&envs[0], &spec.policy_hidden, spec.activation, spec.envs);
        if spec.gsde_sample_freq.is_some() {
            policy = policy.with_gsde();
        }
        let value_sizes: Vec<usize> = [o]
            .iter()
            .chain(&spec.value_hidden)
            .chain(&[1])
            .copied()
            .collect();
        let value = Mlp::new(&value_sizes, spec.activation);
        let layout = ChunkLayout {
            envs: spec.envs,
            steps: spec.steps,
            obs_dim: o,
            action_dim: a,
            state_dim: envs[0].physics().state_size(),
        };
        let e = spec.envs;
        let mut actor = Actor {
            action_rng: rng(spec.seed, Purpose::Actions(spec.index)),
            value_scratch: value.scratch(e),
            policy,
            value,
            envs,
            init_rngs,
            policy_version: 0,
            sequence: 0,
            layout,
            obs: vec![0.0; e * o],
            norm_obs: vec![0.0; e * o],
            actions: vec![0.0; e * a],
            raw_actions: vec![0.0; e * a],
            log_probs: vec![0.0; e],
            values: vec![0.0; e],
            returns: vec![0.0; e],
            finished: Vec::new(),
            unstable_episodes: 0,
            spec,
        };
        for i in 0..e {
            let obs = &mut actor.obs[i * o..(i + 1) * o];
            actor.envs[i].reset(&mut actor.init_rngs[i], obs);
        }
        Ok(actor)
    }

    /// The chunk layout this actor writes.
    pub fn layout(&self) -> ChunkLayout {
        self.layout
    }
    pub fn spec(&self) -> &ActorSpec {
        &self.spec
    }
    /// Parameter counts of the policy and value flat vectors.
    pub fn num_params(&self) -> (usize, usize) {
        (self.policy.num_params(), self.value.num_params())
    }

    /// Takes new weights from the learner (between chunks).
    pub fn load_weights(
        &mut self,
        version: u64,
        policy: &[f32],
        value: &[f32],
    ) -> Result<(), String> {
        self.policy.load_flat(policy)?;
        self.value.load_flat(value)?;
        self.policy_version = version;
        Ok(())
    }

    /// Returns of the episodes finished since the last call.
    pub fn take_finished_returns(&mut self) -> Vec<f64> {
        std::mem::take(&mut self.finished)
    }
    /// Episodes ended early because MuJoCo flagged the simulation unstable.
    pub fn unstable_episodes(&self) -> u64 {
        self.unstable_episodes
    }

    /// Everything that decides this actor's next chunks apart from the
    /// weights: each environment's place in its episode, its reset
    /// generator, the current observations and episode returns, the action
    /// generator, the chunk sequence. Taken between chunks.
    pub fn snapshot(&self) -> ActorSnapshot {
        ActorSnapshot {
            task: self.spec.task.clone(),
            index: self.spec.index,
            policy_version: self.policy_version,
            sequence: self.sequence,
            envs: self.envs.iter().map(Env::snapshot).collect(),
            init_rngs: self.init_rngs.clone(),
            action_rng: self.action_rng.clone(),
            obs: self.obs.clone(),
            returns: self.returns.clone(),
            unstable_episodes: self.unstable_episodes,
        }
    }

    /// Puts the actor where [`Actor::snapshot`] found it (an actor built from
    /// the same spec). The next [`Actor::collect`] writes the chunk the
    /// snapshotted actor would have written next.
    pub fn restore(&mut self, snap: &ActorSnapshot) -> Result<(), String> {
        let e = self.spec.envs;
        if snap.task != self.spec.task
            || snap.index != self.spec.index
            || snap.envs.len() != e
            || snap.init_rngs.len() != e
            || snap.obs.len() != self.obs.len()
            || snap.returns.len() != e
        {
            return Err(format!(
                "a snapshot of actor {} of {} with {} environments, but this is actor {} of {} with {e}",
                snap.index,
                snap.task,
                snap.envs.len(),
                self.spec.index,
                self.spec.task
            ));
        }
        let o = self.layout.obs_dim;
        for (i, env) in self.envs.iter_mut().enumerate() {
            env.restore(&snap.envs[i], &mut self.obs[i * o..(i + 1) * o])?;
        }
        // The observation recomputed from the state is the one stored; keep
        // the stored one all the same (it is what the chunk records).
        self.obs.copy_from_slice(&snap.obs);
        self.init_rngs = snap.init_rngs.clone();
        self.action_rng = snap.action_rng.clone();
        self.returns = snap.returns.clone();
        self.policy_version = snap.policy_version;
        self.sequence = snap.sequence;
        self.unstable_episodes = snap.unstable_episodes;
        Ok(())
    }

    /// V(s) for the first `n` rows of `self.obs` → `self.values`.
    fn values_of_current_obs(&mut self) {
        let e = self.spec.envs;
        self.policy.normalize(&self.obs, &mut self.norm_obs);
        self.value
            .forward_batch(&self.norm_obs, e, &mut self.values, &mut self.value_scratch);
    }

    /// V(s) of one observation.
    fn value_of(&mut self, obs: &[f64]) -> f32 {
        let o = self.layout.obs_dim;
        let mut v = [0.0f32];
        self.policy.normalize(obs, &mut self.norm_obs[..o]);
        self.value
            .forward_batch(&self.norm_obs[..o], 1, &mut v, &mut self.value_scratch);
        v[0]
    }

    /// Runs `steps` steps of every environment, writing one chunk. `payload`
    /// must have `layout().len()` values.
    pub fn collect(&mut self, header: &mut ChunkHeader, payload: &mut [f64]) {
        let l = self.layout;
        assert_eq!(payload.len(), l.len(), "payload length");
        *header = ChunkHeader {
            version: CHUNK_VERSION,
            actor: self.spec.index,
            sequence: self.sequence,
            policy_version: self.policy_version,
            envs: l.envs as u32,
            steps: l.steps as u32,
            obs_dim: l.obs_dim as u32,
            action_dim: l.action_dim as u32,
            state_dim: l.state_dim as u32,
            _pad: 0,
        };
        self.sequence += 1;
        let mut chunk = ChunkViewMut::new(l, payload).expect("length checked above");
        let (o, a) = (l.obs_dim, l.action_dim);
        let mut final_obs = vec![0.0; o];
        for t in 0..l.steps {
            if let Some(freq) = self.spec.gsde_sample_freq {
                // SB3: at the rollout's start and every `freq` steps of it.
                if t % freq == 0 {
                    self.policy.resample_noise(l.envs, &mut self.action_rng);
                }
            }
            self.policy.act(
                &self.obs,
                &mut self.action_rng,
                false,
                &mut self.actions,
                &mut self.raw_actions,
                &mut self.log_probs,
            );
            self.values_of_current_obs();
            for i in 0..l.envs {
                chunk
                    .obs_mut(i, t)
                    .copy_from_slice(&self.obs[i * o..(i + 1) * o]);
                for (dst, &src) in chunk
                    .action_mut(i, t)
                    .iter_mut()
                    .zip(&self.raw_actions[i * a..])
                {
                    *dst = src as f64;
                }
                chunk.set_log_prob(i, t, self.log_probs[i] as f64);
                chunk.set_value(i, t, self.values[i] as f64);
                self.envs[i].physics().state_into(chunk.state_mut(i, t));

                let step = self.envs[i].step(&self.actions[i * a..(i + 1) * a], &mut final_obs);
                chunk.set_reward(i, t, step.reward);
                self.returns[i] += step.reward;
                let end = if step.unstable {
                    self.unstable_episodes += 1;
                    EpisodeEnd::Terminated
                } else if step.last {
                    EpisodeEnd::Truncated {
                        final_value: self.value_of(&final_obs) as f64,
                    }
                } else {
                    EpisodeEnd::Continue
                };
                chunk.set_end(i, t, end);
                let obs = &mut self.obs[i * o..(i + 1) * o];
                if !end.ends_episode() {
                    obs.copy_from_slice(&final_obs);
                } else {
                    if let EpisodeEnd::Truncated { .. } = end {
                        self.finished.push(self.returns[i]);
                    }
                    self.returns[i] = 0.0;
                    self.envs[i].reset(&mut self.init_rngs[i], obs);
                }
            }
        }
        self.values_of_current_obs();
        for i in 0..l.envs {
            chunk.set_bootstrap_value(i, self.values[i] as f64);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(task: &str, envs: usize, steps: usize, seed: u64) -> ActorSpec {
        ActorSpec {
            task: task.into(),
            index: 0,
            envs,
            steps,
            seed,
            policy_hidden: vec![16, 16],
            value_hidden: vec![16],
            activation: Activation::Tanh,
            gsde_sample_freq: None,
        }
    }

    fn random_weights(actor: &mut Actor, seed: u64) {
        use rand::Rng as _;
        let mut r = rng(seed, Purpose::Actions(99));
        let (p, v) = actor.num_params();
        let mut policy: Vec<f32> = (0..p).map(|_| r.gen_range(-0.3..0.3)).collect();
        // The normaliser: mean 0, var 1 (the last 2·O entries).
        let o = actor.layout().obs_dim;
        for (k, x) in policy[p - 2 * o..].iter_mut().enumerate() {
            *x = if k < o { 0.0 } else { 1.0 };
        }
        let value: Vec<f32> = (0..v).map(|_| r.gen_range(-0.3..0.3)).collect();
        actor.load_weights(7, &policy, &value).unwrap();
    }

    #[test]
    fn the_spec_comes_from_the_run_config() {
        let file =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/walker-walk.toml");
        let set = [
            "run.seed=9".to_string(),
            "ppo.activation=\"relu\"".to_string(),
        ];
        let config = mlrl_shared::config::Config::load(&file, &set).unwrap();
        let s = ActorSpec::from_config(&config, 1);
        assert_eq!((s.task.as_str(), s.index, s.seed), ("walker-walk", 1, 9));
        assert_eq!((s.envs, s.steps), (16, 500));
        assert_eq!(
            (s.policy_hidden, s.value_hidden),
            (vec![256; 3], vec![256; 3])
        );
        assert_eq!(s.activation, Activation::Relu);
    }

    #[test]
    fn chunks_are_reproducible_and_ordered() {
        let run = |seed| {
            let mut actor = Actor::new(spec("cartpole-balance", 2, 50, seed)).unwrap();
            random_weights(&mut actor, 1);
            let mut h = ChunkHeader::default();
            let mut p = vec![0.0; actor.layout().len()];
            actor.collect(&mut h, &mut p);
            actor.collect(&mut h, &mut p);
            (h, p)
        };
        let (h, p) = run(3);
        assert_eq!(
            (h.sequence, h.policy_version, h.envs, h.steps),
            (1, 7, 2, 50)
        );
        assert_eq!(p, run(3).1, "same seed, same chunk");
        assert_ne!(p, run(4).1, "another seed, another chunk");
    }

    /// Each step's stored state, replayed with the stored action (clipped as the
    /// env was given it), reproduces the stored reward and the next stored
    /// observation: the chunk is a faithful record of what the env did.
    #[test]
    fn stored_states_and_actions_replay_to_the_stored_rewards() {
        let mut actor = Actor::new(spec("walker-walk", 2, 40, 0)).unwrap();
        random_weights(&mut actor, 2);
        let l = actor.layout();
        let mut h = ChunkHeader::default();
        let mut p = vec![0.0; l.len()];
        actor.collect(&mut h, &mut p);
        let mut env = Env::new("walker-walk").unwrap();
        let (low, high) = env.action_bounds();
        let (low, high) = (low.to_vec(), high.to_vec());
        let mut obs = vec![0.0; l.obs_dim];
        for i in 0..l.envs {
            for t in [0, 17, 38] {
                let at = l.at(i, t);
                env.restore_reset_state(
                    &p[l.states().start + at * l.state_dim..][..l.state_dim],
                    &mut obs,
                );
                assert_eq!(
                    obs,
                    p[l.obs().start + at * l.obs_dim..][..l.obs_dim],
                    "obs at ({i}, {t})"
                );
                let action: Vec<f64> = p[l.actions().start + at * l.action_dim..][..l.action_dim]
                    .iter()
                    .zip(low.iter().zip(&high))
                    .map(|(&x, (&lo, &hi))| x.clamp(lo, hi))
                    .collect();
                let step = env.step(&action, &mut obs);
                assert_eq!(
                    step.reward,
                    p[l.rewards().start + at],
                    "reward at ({i}, {t})"
                );
                assert_eq!(
                    obs,
                    p[l.obs().start + l.at(i, t + 1) * l.obs_dim..][..l.obs_dim]
                );
            }
        }
    }

    /// An actor restored from a snapshot in a fresh process (here: a fresh
    /// actor) writes exactly the chunks the original writes next, on every
    /// task, from the middle of an episode.
    #[test]
    fn a_restored_actor_goes_on_bit_for_bit() {
        for task in crate::TASK_NAMES {
            let mut a = Actor::new(spec(task, 2, 30, 5)).unwrap();
            random_weights(&mut a, 4);
            let l = a.layout();
            let mut h = ChunkHeader::default();
            let mut p = vec![0.0; l.len()];
            a.collect(&mut h, &mut p);
            let snap = ActorSnapshot::from_bytes(&a.snapshot().to_bytes()).unwrap();
            let mut b = Actor::new(spec(task, 2, 30, 99)).unwrap();
            random_weights(&mut b, 4);
            b.restore(&snap).unwrap();
            for round in 0..3 {
                let (mut ha, mut hb) = (ChunkHeader::default(), ChunkHeader::default());
                let (mut pa, mut pb) = (vec![0.0; l.len()], vec![0.0; l.len()]);
                a.collect(&mut ha, &mut pa);
                b.collect(&mut hb, &mut pb);
                assert_eq!(ha, hb, "{task}: header of chunk {round}");
                let same = pa.iter().zip(&pb).all(|(x, y)| x.to_bits() == y.to_bits());
                assert!(same, "{task}: chunk {round} differs after the restore");
            }
        }
        let a = Actor::new(spec("walker-walk", 2, 30, 5)).unwrap();
        let mut other = Actor::new(spec("walker-walk", 3, 30, 5)).unwrap();
        let err = other.restore(&a.snapshot()).unwrap_err();
        assert!(err.contains("2 environments"), "{err}");
    }

    #[test]
    fn episodes_end_at_the_time_limit_with_a_final_value_and_restart() {
        // Cartpole episodes are 1000 steps: with chunks of 300, the boundary is
        // step 99 of the fourth chunk.
        let mut actor = Actor::new(spec("cartpole-balance", 2, 300, 0)).unwrap();
        random_weights(&mut actor, 3);
        let l = actor.layout();
        let mut h = ChunkHeader::default();
        let mut p = vec![0.0; l.len()];
        for _ in 0..4 {
            actor.collect(&mut h, &mut p);
        }
        for i in 0..2 {
            for t in 0..300 {
                let end = p[l.ends().start + l.at(i, t)];
                let fv = p[l.final_values().start + l.at(i, t)];
                if t == 99 {
                    assert_eq!(end, END_TRUNCATED);
                    assert!(fv != 0.0 && fv.is_finite());
                } else {
                    assert_eq!((end, fv), (END_CONTINUE, 0.0), "step {t}");
                }
            }
        }
        let returns = actor.take_finished_returns();
        assert_eq!(returns.len(), 2);
        assert!(returns.iter().all(|r| (0.0..=1000.0).contains(r)));
        assert!(actor.take_finished_returns().is_empty());
    }
}
