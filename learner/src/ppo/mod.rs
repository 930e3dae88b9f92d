//! PPO in tch with Stable-Baselines3's semantics: a diagonal Gaussian policy
//! (mean MLP, state-independent log-std) and a separate value MLP, trained on
//! one iteration's [`Batch`] by `epochs` passes of shuffled minibatches with the
//! clipped surrogate, an unclipped value loss, the entropy bonus, Adam (eps 1e-5)
//! and global gradient-norm clipping. The weights export to the actors' flat
//! layout (`mlrl_actors::policy`), and [`Ppo::update_with`] lets the caller add
//! a differentiable term to each minibatch's loss (RbRL-KL's push-away).
//!
//! Randomness: [`Ppo::new`] draws the initial weights from libtorch's default
//! generator (seed it first with `tch::manual_seed`, from
//! `Purpose::Torch`); [`Ppo::update`] draws only the minibatch permutations,
//! from the caller's generator (`Purpose::Minibatches`).

mod native;
mod nets;
#[cfg(test)]
mod tests;

use crate::adam::{fused_step, owned_cpu, Adam, StepArgs};
use crate::batch::Batch;
use anyhow::{anyhow, bail, Context};
use crossbeam_channel::{Receiver, Sender};
use mlrl_shared::config::{PpoConfig, Schedule};
use mlrl_shared::seeding::Rng;
use nets::{to_vec, MlpVars};
use rand::seq::SliceRandom;
use std::collections::HashMap;
use std::path::Path;
use tch::{nn, Device, Kind, Tensor};

/// ln √(2π).
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;
/// SB3's Adam epsilon (PyTorch's default is 1e-8).
const ADAM_EPS: f64 = 1e-5;
/// SB3's `normalize_advantage` epsilon.
const ADV_EPS: f64 = 1e-8;

/// A schedule's value at `progress_remaining` (1 at the start of training, 0
/// at the end): `initial · progress_remaining` when linear, else `initial`.
pub fn scheduled(initial: f64, schedule: Schedule, progress_remaining: f64) -> f64 {
    match schedule {
        Schedule::Linear => initial * progress_remaining,
        Schedule::Constant => initial,
    }
}

/// What the extra-loss hook of [`Ppo::update_with`] sees of one minibatch.
pub struct MinibatchCtx<'a> {
    /// The minibatch's normalised observations, `[n, obs_dim]`, on the device.
    pub obs: &'a Tensor,
    /// The policy's mean for them, `[n, action_dim]`, with grad.
    pub mean: &'a Tensor,
    /// The policy's log-std, with grad: the parameter `[action_dim]` (the same
    /// for every row), or with gSDE each row's `[n, action_dim]`.
    pub log_std: &'a Tensor,
    /// The minibatch's rows of the batch, in minibatch order.
    pub rows: &'a [i64],
    /// The epoch (from 0) and the minibatch within it (from 0).
    pub epoch: usize,
    pub minibatch: usize,
}

/// One update's statistics, as SB3's PPO logs them (`train/...`): means over
/// the minibatches of the update, unless said otherwise.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PpoStats {
    /// The clipped surrogate loss (`-min(r·A, clip(r)·A)`, averaged).
    pub policy_loss: f64,
    /// MSE(returns, V).
    pub value_loss: f64,
    /// The Gaussian's entropy (positive; SB3 logs its negative as entropy_loss).
    pub entropy: f64,
    /// `mean((r − 1) − ln r)`.
    pub approx_kl: f64,
    /// The fraction of rows with `|r − 1| > clip_range`.
    pub clip_fraction: f64,
    /// Of the batch's values for its returns: `1 − Var(R − V) / Var(R)` (NaN if
    /// Var(R) is 0).
    pub explained_variance: f64,
    pub learning_rate: f64,
    pub clip_range: f64,
    /// The last minibatch's total loss (the extra term included).
    pub loss: f64,
    /// `mean(exp(log_std))` after the update (with gSDE over the batch's rows).
    pub std: f64,
    /// The global gradient norm before clipping (not in SB3's log).
    pub grad_norm: f64,
    /// Minibatch steps taken.
    pub minibatches: usize,
    /// The extra hook's named scalars, each averaged over the minibatches that
    /// reported it, in first-reported order.
    pub extra: Vec<(String, f64)>,
}

/// The extra-loss hook: a scalar tensor added to the minibatch's loss and
/// named scalars to log, or nothing.
pub type ExtraLoss<'f> = dyn FnMut(&MinibatchCtx) -> Option<(Tensor, Vec<(String, f64)>)> + 'f;

/// What computes an update on the CPU ([`Ppo::set_kernel`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// Loss and gradients by hand over faer's matrix products (`native`'s
    /// module docs): about 2× libtorch's speed at the paper's sizes.
    Faer,
    /// libtorch's autograd: the reference, and the path on CUDA.
    Libtorch,
}

/// What a hook computed by hand ([`Ppo::update_by_hand`]) sees of one
/// minibatch: row-major f32 slices.
pub struct RowsCtx<'a> {
    /// Normalised observations, `[n, obs_dim]`.
    pub obs: &'a [f32],
    /// The policy's mean, `[n, action_dim]`.
    pub mean: &'a [f32],
    /// Each row's log-std, `[n, action_dim]` (without gSDE every row holds
    /// the parameter).
    pub log_std: &'a [f32],
    pub obs_dim: usize,
    pub action_dim: usize,
    /// The minibatch's rows of the batch, the epoch and the minibatch within it.
    pub rows: &'a [i64],
    pub epoch: usize,
    pub minibatch: usize,
}

/// A term computed by hand: given the minibatch, it adds its gradient with
/// respect to each row's mean and log-std into the two slices (`[n,
/// action_dim]` each) and returns its value and named scalars, or nothing.
/// It may draw from libtorch's default generator.
pub type ByHandLoss<'f> =
    dyn FnMut(&RowsCtx, &mut [f32], &mut [f32]) -> Option<(f64, Vec<(String, f64)>)> + 'f;

/// The PPO learner: networks, log-std, Adam state.
#[derive(Debug)]
pub struct Ppo {
    cfg: PpoConfig,
    obs_dim: usize,
    action_dim: usize,
    device: Device,
    vs: nn::VarStore,
    pi: MlpVars,
    vf: MlpVars,
    /// `[action_dim]`, or with gSDE the `[latent, action_dim]` matrix over
    /// the policy's last hidden layer (`mlrl_actors::policy`'s module docs).
    log_std: Tensor,
    gsde: bool,
    adam: Adam,
    /// libtorch threads of each branch when the value network's half of a
    /// minibatch runs on a thread of its own ([`Ppo::set_threads`]), or
    /// `None`: one thread drives both halves.
    split: Option<i32>,
    kernel: Kernel,
}

/// A batch's training columns on the device.
struct BatchTensors {
    obs: Tensor,
    actions: Tensor,
    log_probs: Tensor,
    advantages: Tensor,
    returns: Tensor,
}

impl BatchTensors {
    fn new(b: &Batch, device: Device) -> BatchTensors {
        let n = b.rows as i64;
        let t = |xs: &[f32], cols: usize| {
            Tensor::from_slice(xs)
                .view([n, cols as i64])
                .to_device(device)
        };
        BatchTensors {
            obs: t(&b.obs, b.obs_dim),
            actions: t(&b.actions, b.action_dim),
            log_probs: t(&b.log_probs, 1).view([-1]),
            advantages: t(&b.advantages, 1).view([-1]),
            returns: t(&b.returns, 1).view([-1]),
        }
    }

    fn select(&self, rows: &Tensor) -> BatchTensors {
        BatchTensors {
            obs: self.obs.index_select(0, rows),
            actions: self.actions.index_select(0, rows),
            log_probs: self.log_probs.index_select(0, rows),
            advantages: self.advantages.index_select(0, rows),
            returns: self.returns.index_select(0, rows),
        }
    }
}

/// `Σ_j log N(a_j; mean_j, exp(log_std_j)²)` per row; `log_std` `[A]` or
/// per row `[n, A]`.
fn gaussian_log_prob(mean: &Tensor, log_std: &Tensor, actions: &Tensor) -> Tensor {
    let z = (actions - mean) / log_std.exp();
    (z.square() * -0.5 - log_std - HALF_LN_2PI).sum_dim_intlist(1, false, Kind::Float)
}

/// The mean over rows of the entropy of N(mean, diag σ²), Σ_j (½ + ln √(2π)
/// + ln σ_j); `log_std` `[A]` or per row `[n, A]`.
fn gaussian_entropy(log_std: &Tensor) -> Tensor {
    (log_std + (0.5 + HALF_LN_2PI))
        .sum_dim_intlist(-1, false, Kind::Float)
        .mean(Kind::Float)
}

/// The places in the per-minibatch statistics vector (one tensor, summed
/// on the device over an update's minibatches, read back once): the policy
/// half's six ([`Ppo::policy_loss`]), then the value loss and the gradient norm.
mod stat {
    pub const POLICY_LOSS: usize = 0;
    pub const ENTROPY: usize = 1;
    pub const APPROX_KL: usize = 2;
    pub const CLIP_FRACTION: usize = 3;
    /// policy loss − entropy_coef · entropy.
    pub const POLICY_HALF: usize = 4;
    /// The hook's term (0 without one).
    pub const HOOK_TERM: usize = 5;
    pub const VALUE_LOSS: usize = 6;
    pub const GRAD_NORM: usize = 7;
    pub const LEN: usize = 8;
}

impl Ppo {
    /// The networks for `obs_dim` → `action_dim` with `cfg`'s hidden sizes and
    /// activation on `device`: policy mean MLP `[obs_dim, policy_hidden...,
    /// action_dim]` (output gain 0.01), value MLP `[obs_dim, value_hidden..., 1]`
    /// (output gain 1), hidden gains √2, zero biases, log-std `log_std_init`.
    ///
    /// Draws the orthogonal weights from libtorch's default CPU generator —
    /// policy layers first, then value layers — so `tch::manual_seed` just
    /// before fixes them (whatever the device). Not safe to interleave with
    /// other threads' libtorch draws if reproducibility matters.
    pub fn new(obs_dim: usize, action_dim: usize, cfg: &PpoConfig, device: Device) -> Ppo {
        assert!(obs_dim > 0 && action_dim > 0, "dimensions must be positive");
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let sizes = |hidden: &[usize], out: usize| -> Vec<usize> {
            std::iter::once(obs_dim)
                .chain(hidden.iter().copied())
                .chain(std::iter::once(out))
                .collect()
        };
        let pi = MlpVars::new(
            &(&root / "pi"),
            &sizes(&cfg.policy_hidden, action_dim),
            cfg.activation,
            0.01,
        );
        let vf = MlpVars::new(
            &(&root / "vf"),
            &sizes(&cfg.value_hidden, 1),
            cfg.activation,
            1.0,
        );
        // gSDE (SB3's full_std): one log-std per latent feature and action.
        let shape: Vec<i64> = match (cfg.gsde, cfg.policy_hidden.last()) {
            (true, Some(&latent)) => vec![latent as i64, action_dim as i64],
            _ => vec![action_dim as i64],
        };
        let log_std = root.var_copy(
            "log_std",
            &Tensor::full(
                shape.as_slice(),
                cfg.log_std_init,
                (Kind::Float, Device::Cpu),
            ),
        );
        let mut ppo = Ppo {
            cfg: cfg.clone(),
            obs_dim,
            action_dim,
            device,
            vs,
            pi,
            vf,
            log_std,
            gsde: cfg.gsde,
            adam: Adam::new(&[], 0.9, 0.999, ADAM_EPS),
            split: None,
            kernel: Kernel::Faer,
        };
        let params: Vec<Tensor> = ppo.named_params().into_iter().map(|(_, t)| t).collect();
        ppo.adam = Adam::new(&params, 0.9, 0.999, ADAM_EPS);
        ppo
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }
    pub fn device(&self) -> Device {
        self.device
    }
    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }
    /// The VarStore holding every trainable tensor (policy, value, log-std).
    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }
    /// Adam steps taken so far.
    pub fn optimizer_steps(&self) -> i64 {
        self.adam.step
    }

    /// How many CPU cores an update may use. With 2 or more on the CPU, each
    /// minibatch's value-network half (forward, loss, backward) runs on a
    /// thread of its own beside the policy half, each with `threads / 2`
    /// libtorch threads: the two networks share no parameter, so their
    /// gradients are the same bits as from one thread, and at the paper's
    /// sizes (minibatches of 64–128 rows, 256-wide layers) two branches use
    /// two cores far better than libtorch's intra-op threads, which gain
    /// little on matrices this small. With 1, or on CUDA, one thread drives
    /// both halves (the default).
    pub fn set_threads(&mut self, threads: usize) {
        self.split = (threads >= 2 && self.device == Device::Cpu).then_some((threads / 2) as i32);
    }

    /// What computes the updates: [`Kernel::Faer`] (the default) or
    /// [`Kernel::Libtorch`]; on CUDA always libtorch.
    pub fn set_kernel(&mut self, kernel: Kernel) {
        self.kernel = kernel;
    }

    /// The kernel the updates run on (libtorch on CUDA whatever was set).
    pub fn kernel(&self) -> Kernel {
        match self.device {
            Device::Cpu => self.kernel,
            _ => Kernel::Libtorch,
        }
    }

    /// The index in [`Ppo::named_params`] of the value network's first tensor.
    fn value_param_index(&self) -> usize {
        2 * self.pi.layers.len() + 1
    }

    /// Every trainable tensor with its checkpoint name, in a fixed order:
    /// policy layers, log-std, value layers.
    fn named_params(&self) -> Vec<(String, Tensor)> {
        let mut out = Vec::new();
        for (net, tag) in [(&self.pi, "pi"), (&self.vf, "vf")] {
            for (l, (w, b)) in net.layers.iter().enumerate() {
                out.push((format!("{tag}_w{l}"), w.shallow_clone()));
                out.push((format!("{tag}_b{l}"), b.shallow_clone()));
            }
            if tag == "pi" {
                out.push(("log_std".to_string(), self.log_std.shallow_clone()));
            }
        }
        out
    }

    /// The policy mean for normalised observations `[n, obs_dim]` on the
    /// device, with grad (for terms computed outside [`Ppo::update_with`]).
    pub fn mean_tensor(&self, obs: &Tensor) -> Tensor {
        self.pi.forward(obs)
    }
    /// The log-std parameter `[action_dim]` (gSDE: `[latent, action_dim]`), with grad.
    pub fn log_std_tensor(&self) -> &Tensor {
        &self.log_std
    }

    /// The policy's mean and log-std at normalised observations `[n,
    /// obs_dim]`, with grad: the log-std parameter `[action_dim]`, or with
    /// gSDE each row's `½ ln(Σ_i h_i² exp(σ_ij)² + 1e-6)` `[n, action_dim]`
    /// over the last hidden layer h, detached as SB3's (features not learned
    /// through the noise).
    fn distribution(&self, obs: &Tensor) -> (Tensor, Tensor) {
        if !self.gsde {
            return (self.pi.forward(obs), self.log_std.shallow_clone());
        }
        let (mean, latent) = self.pi.forward_latent(obs);
        let variance = latent
            .detach()
            .square()
            .matmul(&(&self.log_std * 2.0).exp())
            + mlrl_actors::policy::GSDE_EPS;
        (mean, variance.log() * 0.5)
    }

    /// One PPO update on `batch` (SB3's `PPO.train`), at `progress_remaining`
    /// (1 → 0 over training) for the schedules, minibatch order from `rng`.
    pub fn update(&mut self, batch: &Batch, progress_remaining: f64, rng: &mut Rng) -> PpoStats {
        if self.kernel() == Kernel::Faer {
            self.check_batch(batch);
            return self.update_faer(batch, progress_remaining, rng, native::Hook::None);
        }
        self.update_with(batch, progress_remaining, rng, &mut |_| None)
    }

    /// [`Ppo::update`] with `extra` called on every minibatch after the policy's
    /// forward pass: a returned scalar tensor (on the device) is added to that
    /// minibatch's loss before the backward pass, and its named scalars are
    /// averaged into [`PpoStats::extra`].
    pub fn update_with(
        &mut self,
        batch: &Batch,
        progress_remaining: f64,
        rng: &mut Rng,
        extra: &mut ExtraLoss,
    ) -> PpoStats {
        self.check_batch(batch);
        if self.kernel() == Kernel::Faer {
            return self.update_faer(batch, progress_remaining, rng, native::Hook::Torch(extra));
        }
        let cfg = &self.cfg;
        let lr = scheduled(cfg.learning_rate, cfg.lr_schedule, progress_remaining);
        let clip = scheduled(cfg.clip_range, cfg.clip_schedule, progress_remaining);
        let minibatch = cfg.minibatch.max(1);
        let epochs = cfg.epochs;
        let data = BatchTensors::new(batch, self.device);

        // Sums over minibatches, kept on the device (one sync at the end):
        // `policy_loss`'s six statistics, the value loss, the grad norm.
        let mut sums = Tensor::zeros([stat::LEN as i64], (Kind::Float, self.device));
        let mut last = None;
        let mut extra_sums: Vec<(String, f64, usize)> = Vec::new();
        let mut steps = 0;
        let mut order: Vec<i64> = (0..batch.rows as i64).collect();
        let value_coef = self.cfg.value_coef;
        let threads_before = tch::get_num_threads();
        std::thread::scope(|scope| {
            // The value parameters are the last in Adam's flat buffers.
            let value_from = self.adam.offset(self.value_param_index());
            let value_to = self.adam.offset(usize::MAX);
            debug_assert_eq!((value_to - value_from) as usize, self.vf.num_params());
            // Views of the flat buffers, which never move: made once per update.
            let policy_range = self.adam.range(0, value_from);
            let mut value_half = match self.split {
                Some(threads) => {
                    tch::set_num_threads(threads);
                    let range = self.adam.range(value_from, value_to);
                    ValueHalf::spawn(scope, &self.vf, value_coef, threads, range)
                }
                None => ValueHalf::inline(&self.vf, value_coef),
            };
            for epoch in 0..epochs {
                order.shuffle(rng);
                for (k, rows) in order.chunks(minibatch).enumerate() {
                    let index = Tensor::from_slice(rows).to_device(self.device);
                    let mb = data.select(&index);
                    self.adam.zero_grad();
                    // The value half's backward fills the value network's
                    // gradients while this thread does the policy's.
                    value_half.start(&mb.obs, &mb.returns);
                    let (loss, stats, named) = self.policy_loss(&mb, clip, rows, epoch, k, extra);
                    loss.backward();
                    let value_loss = value_half.finish();
                    let norm = self.clip_grad_norm();
                    if self.split.is_some() {
                        // Adam's step in two parts, each thread its network's.
                        let args = self.adam.begin_step(lr);
                        value_half.step(&args);
                        // SAFETY: the policy's range; the value thread steps
                        // only the value range, and no libtorch call runs on
                        // either until `wait_step` returns.
                        unsafe { fused_step(&policy_range, &args) };
                        value_half.wait_step();
                    } else {
                        self.adam.step(lr);
                    }
                    tch::no_grad(|| {
                        // stat::VALUE_LOSS and stat::GRAD_NORM after the policy half's.
                        sums += Tensor::cat(&[&stats, &value_loss.view([1]), &norm.view([1])], 0);
                    });
                    last = Some((stats, value_loss));
                    add_named(&mut extra_sums, named);
                    steps += 1;
                }
            }
        });
        if self.split.is_some() {
            tch::set_num_threads(threads_before);
        }
        let sums: Vec<f64> = to_vec(&sums).into_iter().map(f64::from).collect();
        // The last minibatch's loss: policy half + value_coef · MSE + the hook's term.
        let loss = last.map_or(f64::NAN, |(stats, mse): (Tensor, Tensor)| {
            let stats = to_vec(&stats);
            let mse = f64::try_from(&mse).expect("a scalar");
            stats[stat::POLICY_HALF] as f64 + value_coef * mse + stats[stat::HOOK_TERM] as f64
        });
        self.finish_stats(batch, &sums, steps, (lr, clip), loss, extra_sums)
    }

    /// [`Ppo::update_with`] with a term computed by hand (RbRL-KL's
    /// `KlPush::terms_by_hand`): on [`Kernel::Faer`] only.
    pub fn update_by_hand(
        &mut self,
        batch: &Batch,
        progress_remaining: f64,
        rng: &mut Rng,
        extra: &mut ByHandLoss,
    ) -> PpoStats {
        assert_eq!(
            self.kernel(),
            Kernel::Faer,
            "a term by hand needs the faer update"
        );
        self.check_batch(batch);
        self.update_faer(batch, progress_remaining, rng, native::Hook::ByHand(extra))
    }

    /// [`Ppo::update_with`] on [`Kernel::Faer`]: the same minibatches in the
    /// same order, each one's loss and gradient by hand (`native`), the
    /// value side on a thread of its own when [`Ppo::set_threads`] split it.
    fn update_faer(
        &mut self,
        batch: &Batch,
        progress_remaining: f64,
        rng: &mut Rng,
        mut hook: native::Hook,
    ) -> PpoStats {
        let cfg = self.cfg.clone();
        let lr = scheduled(cfg.learning_rate, cfg.lr_schedule, progress_remaining);
        let clip = scheduled(cfg.clip_range, cfg.clip_schedule, progress_remaining);
        let minibatch = cfg.minibatch.max(1);
        let per_epoch = batch.rows.div_ceil(minibatch);
        let first = self.adam.step + 1;
        let args: Vec<StepArgs> = (0..(cfg.epochs * per_epoch) as i64)
            .map(|i| self.adam.args_at(first + i, lr))
            .collect();
        let value_from = self.adam.offset(self.value_param_index()) as usize;
        let split = self.split.is_some();
        let threads_before = tch::get_num_threads();
        let _flush = native::FlushDenormals::new();
        if split && hook.is_some() {
            // The hook's libtorch calls beside the value thread.
            tch::set_num_threads(1);
        }
        let mut sums = [0.0f64; stat::LEN];
        let mut last = None;
        let mut extra_sums: Vec<(String, f64, usize)> = Vec::new();
        let mut steps = 0;
        let mut order: Vec<i64> = (0..batch.rows as i64).collect();
        {
            // SAFETY: until these slices drop, nothing calls libtorch on a
            // parameter or gradient: the sides read and write only the
            // slices, and the hook sees copies (`native`'s module docs).
            let [values, grads, m, v] = unsafe { self.adam.slices() };
            let (pv, vv) = values.split_at_mut(value_from);
            let (pg, vg) = grads.split_at_mut(value_from);
            let (pm, vm) = m.split_at_mut(value_from);
            let (p2, v2) = v.split_at_mut(value_from);
            let policy_flat = native::Flat {
                values: pv,
                grads: pg,
                m: pm,
                v: p2,
            };
            let value_flat = native::Flat {
                values: vv,
                grads: vg,
                m: vm,
                v: v2,
            };
            let mut policy = native::PolicySide::new(
                &self.pi,
                self.action_dim,
                self.gsde,
                (clip, cfg.entropy_coef),
                policy_flat,
            );
            let value_side = native::ValueSide::new(&self.vf, cfg.value_coef, value_flat);
            std::thread::scope(|scope| {
                let mut value = native::ValueRunner::new(scope, value_side, batch, split);
                for epoch in 0..cfg.epochs {
                    order.shuffle(rng);
                    for (k, rows) in order.chunks(minibatch).enumerate() {
                        value.start(rows);
                        let (stats, named, policy_sq) =
                            policy.minibatch(batch, rows, (epoch, k), &mut hook);
                        let (mse, value_sq) = value.finish();
                        // clip_grad_norm_ over both networks together.
                        let norm = (policy_sq + value_sq).sqrt();
                        let coef = (cfg.max_grad_norm / (norm + 1e-6)).min(1.0) as f32;
                        let step = &args[steps];
                        value.step(coef, step);
                        policy.flat.step(coef, step);
                        value.wait_step();
                        for (sum, x) in sums.iter_mut().zip(stats) {
                            *sum += x;
                        }
                        sums[stat::VALUE_LOSS] += mse;
                        sums[stat::GRAD_NORM] += norm;
                        last = Some(
                            stats[stat::POLICY_HALF]
                                + cfg.value_coef * mse
                                + stats[stat::HOOK_TERM],
                        );
                        add_named(&mut extra_sums, named);
                        steps += 1;
                    }
                }
            });
        }
        self.adam.count_steps(steps as i64);
        tch::set_num_threads(threads_before);
        let loss = last.unwrap_or(f64::NAN);
        self.finish_stats(batch, &sums, steps, (lr, clip), loss, extra_sums)
    }

    /// An update's [`PpoStats`] from its per-minibatch sums (`stat`'s
    /// places), its step count, the last minibatch's loss and the hook's
    /// named scalars ([`add_named`]).
    fn finish_stats(
        &self,
        batch: &Batch,
        sums: &[f64],
        steps: usize,
        (learning_rate, clip_range): (f64, f64),
        loss: f64,
        extra_sums: Vec<(String, f64, usize)>,
    ) -> PpoStats {
        let mean = |i: usize| {
            if steps == 0 {
                f64::NAN
            } else {
                sums[i] / steps as f64
            }
        };
        PpoStats {
            policy_loss: mean(stat::POLICY_LOSS),
            value_loss: mean(stat::VALUE_LOSS),
            entropy: mean(stat::ENTROPY),
            approx_kl: mean(stat::APPROX_KL),
            clip_fraction: mean(stat::CLIP_FRACTION),
            grad_norm: mean(stat::GRAD_NORM),
            explained_variance: explained_variance(&batch.values, &batch.returns),
            learning_rate,
            clip_range,
            loss,
            std: self.std_after(batch),
            minibatches: steps,
            extra: extra_sums
                .into_iter()
                .map(|(n, s, c)| (n, s / c as f64))
                .collect(),
        }
    }

    /// `mean(exp(log_std))` after an update: over the batch's rows with gSDE.
    fn std_after(&self, batch: &Batch) -> f64 {
        if self.gsde {
            let obs = self.rows_tensor(&batch.obs, batch.rows, self.obs_dim);
            tch::no_grad(|| {
                let (_, log_std) = self.distribution(&obs);
                log_std.exp().mean(Kind::Double).double_value(&[])
            })
        } else {
            let log_std = to_vec(&self.log_std);
            log_std.iter().map(|&l| (l as f64).exp()).sum::<f64>() / log_std.len() as f64
        }
    }

    fn check_batch(&self, b: &Batch) {
        assert_eq!(b.obs_dim, self.obs_dim, "batch obs_dim");
        assert_eq!(b.action_dim, self.action_dim, "batch action_dim");
        let n = b.rows;
        for (name, len, want) in [
            ("obs", b.obs.len(), n * self.obs_dim),
            ("actions", b.actions.len(), n * self.action_dim),
            ("log_probs", b.log_probs.len(), n),
            ("values", b.values.len(), n),
            ("advantages", b.advantages.len(), n),
            ("returns", b.returns.len(), n),
        ] {
            assert_eq!(
                len, want,
                "batch column {name} has {len} values for {n} rows"
            );
        }
    }

    /// One minibatch's policy half of the loss (with grad): the clipped
    /// surrogate, the entropy bonus and the hook's term; its detached
    /// statistics (places `stat::POLICY_LOSS ..= stat::HOOK_TERM`); and the
    /// hook's scalars. The value half is [`ValueHalf`]'s.
    fn policy_loss(
        &self,
        mb: &BatchTensors,
        clip: f64,
        rows: &[i64],
        epoch: usize,
        minibatch: usize,
        extra: &mut ExtraLoss,
    ) -> (Tensor, Tensor, Vec<(String, f64)>) {
        let (mean, log_std) = self.distribution(&mb.obs);
        let log_prob = gaussian_log_prob(&mean, &log_std, &mb.actions);
        let entropy = gaussian_entropy(&log_std);

        let adv = &mb.advantages;
        let adv = if rows.len() > 1 {
            (adv - adv.mean(Kind::Float)) / (adv.std(true) + ADV_EPS)
        } else {
            adv.shallow_clone()
        };
        let log_ratio = &log_prob - &mb.log_probs;
        let ratio = log_ratio.exp();
        let surrogate = (&adv * &ratio).min_other(&(&adv * ratio.clamp(1.0 - clip, 1.0 + clip)));
        let policy_loss = -surrogate.mean(Kind::Float);

        let base = &policy_loss - entropy.shallow_clone() * self.cfg.entropy_coef;
        let ctx = MinibatchCtx {
            obs: &mb.obs,
            mean: &mean,
            log_std: &log_std,
            rows,
            epoch,
            minibatch,
        };
        let (loss, term, named) = match extra(&ctx) {
            Some((term, scalars)) => (&base + &term, term.detach(), scalars),
            None => (
                base.shallow_clone(),
                Tensor::zeros([], (Kind::Float, self.device)),
                Vec::new(),
            ),
        };
        let stats = tch::no_grad(|| {
            let clip_fraction = (&ratio - 1.0)
                .abs()
                .gt(clip)
                .to_kind(Kind::Float)
                .mean(Kind::Float);
            let approx_kl = ((&ratio - 1.0) - &log_ratio).mean(Kind::Float);
            // In `stat`'s order.
            Tensor::stack(
                &[
                    policy_loss.detach(),
                    entropy.detach(),
                    approx_kl,
                    clip_fraction,
                    base.detach(),
                    term,
                ],
                0,
            )
        });
        (loss, stats, named)
    }

    /// `torch.nn.utils.clip_grad_norm_` over every parameter together, to
    /// `max_grad_norm`, on the device; returns the norm before clipping. The
    /// norm of the flat gradient buffer: the same global norm as torch's norm
    /// of per-tensor norms, up to rounding.
    fn clip_grad_norm(&mut self) -> Tensor {
        let max = self.cfg.max_grad_norm;
        let grads = self.adam.flat_grads().shallow_clone();
        tch::no_grad(|| {
            let total = grads.norm();
            let coef = ((&total + 1e-6).reciprocal() * max).clamp_max(1.0);
            let _ = grads.shallow_clone().g_mul_(&coef);
            total
        })
    }

    fn rows_tensor(&self, xs: &[f32], rows: usize, cols: usize) -> Tensor {
        assert_eq!(xs.len(), rows * cols, "expected {rows} rows of {cols}");
        Tensor::from_slice(xs)
            .view([rows as i64, cols as i64])
            .to_device(self.device)
    }

    /// The policy mean (rows × action_dim) for normalised observations
    /// (rows × obs_dim).
    pub fn forward_mean(&self, obs_norm: &[f32], rows: usize) -> Vec<f32> {
        let x = self.rows_tensor(obs_norm, rows, self.obs_dim);
        tch::no_grad(|| to_vec(&self.pi.forward(&x)))
    }

    /// The value (rows) of normalised observations (rows × obs_dim).
    pub fn value(&self, obs_norm: &[f32], rows: usize) -> Vec<f32> {
        let x = self.rows_tensor(obs_norm, rows, self.obs_dim);
        tch::no_grad(|| to_vec(&self.vf.forward(&x)))
    }

    /// The log-probability (rows) of raw actions (rows × action_dim) under the
    /// policy at normalised observations (rows × obs_dim).
    pub fn log_prob(&self, obs_norm: &[f32], actions: &[f32], rows: usize) -> Vec<f32> {
        let x = self.rows_tensor(obs_norm, rows, self.obs_dim);
        let a = self.rows_tensor(actions, rows, self.action_dim);
        tch::no_grad(|| {
            let (mean, log_std) = self.distribution(&x);
            to_vec(&gaussian_log_prob(&mean, &log_std, &a))
        })
    }

    pub fn log_std(&self) -> Vec<f32> {
        to_vec(&self.log_std)
    }

    /// The policy in `GaussianPolicy::load_flat`'s layout: mean MLP, log-std,
    /// then the given normaliser statistics (obs_dim each).
    pub fn policy_flat(&self, obs_mean: &[f32], obs_var: &[f32]) -> Vec<f32> {
        assert_eq!(obs_mean.len(), self.obs_dim, "obs_mean length");
        assert_eq!(obs_var.len(), self.obs_dim, "obs_var length");
        let mut flat = self.pi.flat();
        flat.extend(self.log_std());
        flat.extend_from_slice(obs_mean);
        flat.extend_from_slice(obs_var);
        flat
    }

    /// The value MLP in `Mlp::load_flat`'s layout (sizes `[obs_dim,
    /// value_hidden..., 1]`).
    pub fn value_flat(&self) -> Vec<f32> {
        self.vf.flat()
    }

    /// Every parameter in one vector (policy MLP, log-std, value MLP): for
    /// comparisons.
    pub fn all_params_flat(&self) -> Vec<f32> {
        self.named_params()
            .iter()
            .flat_map(|(_, t)| to_vec(t))
            .collect()
    }

    /// Writes the learner's state — every parameter and Adam's moments and step
    /// count — to one file (libtorch's named-tensor format, on the CPU).
    pub fn save(&self, path: impl AsRef<Path>) -> anyhow::Result<()> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (i, (name, p)) in self.named_params().into_iter().enumerate() {
            named.push((format!("adam_m_{name}"), owned_cpu(&self.adam.m[i])));
            named.push((format!("adam_v_{name}"), owned_cpu(&self.adam.v[i])));
            named.push((name, owned_cpu(&p)));
        }
        named.push(("adam_step".to_string(), self.adam.step_tensor()));
        let path = path.as_ref();
        Tensor::save_multi(&named, path).with_context(|| format!("saving {}", path.display()))
    }

    /// Reads a state written by [`Ppo::save`] for the same sizes. Checks every
    /// name and shape before changing anything.
    pub fn load(&mut self, path: impl AsRef<Path>) -> anyhow::Result<()> {
        let path = path.as_ref();
        let loaded: HashMap<String, Tensor> = Tensor::load_multi(path)
            .with_context(|| format!("loading {}", path.display()))?
            .into_iter()
            .collect();
        let get = |name: &str, like: &Tensor| -> anyhow::Result<&Tensor> {
            let t = loaded
                .get(name)
                .ok_or_else(|| anyhow!("{}: no tensor {name}", path.display()))?;
            if t.size() != like.size() {
                bail!(
                    "{}: {name} has shape {:?}, expected {:?}",
                    path.display(),
                    t.size(),
                    like.size()
                );
            }
            Ok(t)
        };
        let named = self.named_params();
        for (i, (name, p)) in named.iter().enumerate() {
            get(name, p)?;
            get(&format!("adam_m_{name}"), &self.adam.m[i])?;
            get(&format!("adam_v_{name}"), &self.adam.v[i])?;
        }
        let step = loaded
            .get("adam_step")
            .ok_or_else(|| anyhow!("{}: no tensor adam_step", path.display()))?;
        let step =
            i64::try_from(step).map_err(|e| anyhow!("{}: adam_step: {e}", path.display()))?;
        tch::no_grad(|| -> anyhow::Result<()> {
            for (i, (name, p)) in named.iter().enumerate() {
                p.shallow_clone().copy_(get(name, p)?);
                self.adam.m[i].copy_(get(&format!("adam_m_{name}"), p)?);
                self.adam.v[i].copy_(get(&format!("adam_v_{name}"), p)?);
            }
            Ok(())
        })?;
        self.adam.step = step;
        Ok(())
    }
}

/// The value network's half of a minibatch: `value_coef · MSE(returns,
/// V(obs))`, forward and backward (its gradients accumulate into the value
/// parameters' `.grad`, views of Adam's flat buffer that the policy half
/// never touches). [`ValueHalf::start`] hands it the minibatch and
/// [`ValueHalf::finish`] returns the detached MSE once its backward is done.
/// On its own thread it also takes the value parameters' part of Adam's step
/// ([`ValueHalf::step`]).
enum ValueHalf {
    /// On the calling thread, in `start`.
    Inline {
        vf: MlpVars,
        coef: f64,
        mse: Option<Tensor>,
    },
    /// On a thread of its own (scoped to one update), fed through channels.
    Thread {
        jobs: Sender<ValueJob>,
        done: Receiver<Option<Tensor>>,
    },
}

enum ValueJob {
    /// A minibatch's observations and returns: answered with the MSE.
    Minibatch(Tensor, Tensor),
    /// Adam's step over the value parameters' flat range: answered with `None`.
    Step(StepArgs),
}

impl ValueHalf {
    fn inline(vf: &MlpVars, coef: f64) -> ValueHalf {
        ValueHalf::Inline {
            vf: vf.shallow_clone(),
            coef,
            mse: None,
        }
    }

    /// A thread that computes each minibatch it is sent with `threads`
    /// libtorch threads and steps Adam over `adam_range` (the value
    /// parameters' flat elements) when told, until the update's end drops its
    /// channel.
    fn spawn<'s>(
        scope: &'s std::thread::Scope<'s, '_>,
        vf: &MlpVars,
        coef: f64,
        threads: i32,
        adam_range: [Tensor; 4],
    ) -> ValueHalf {
        let (jobs, job_rx) = crossbeam_channel::bounded::<ValueJob>(1);
        let (done_tx, done) = crossbeam_channel::bounded(1);
        let vf = vf.shallow_clone();
        scope.spawn(move || {
            tch::set_num_threads(threads);
            for job in job_rx {
                let answer = match job {
                    ValueJob::Minibatch(obs, returns) => {
                        Some(Self::compute(&vf, coef, &obs, &returns))
                    }
                    ValueJob::Step(args) => {
                        // SAFETY: the value range; the update's thread steps
                        // only the policy's and waits for this answer before
                        // any libtorch call.
                        unsafe { fused_step(&adam_range, &args) };
                        None
                    }
                };
                if done_tx.send(answer).is_err() {
                    return;
                }
            }
        });
        ValueHalf::Thread { jobs, done }
    }

    fn compute(vf: &MlpVars, coef: f64, obs: &Tensor, returns: &Tensor) -> Tensor {
        let values = vf.forward(obs).view([-1]);
        let mse = (returns - values).square().mean(Kind::Float);
        (&mse * coef).backward();
        mse.detach()
    }

    fn start(&mut self, obs: &Tensor, returns: &Tensor) {
        match self {
            ValueHalf::Inline { vf, coef, mse } => {
                *mse = Some(Self::compute(vf, *coef, obs, returns));
            }
            ValueHalf::Thread { jobs, .. } => jobs
                .send(ValueJob::Minibatch(
                    obs.shallow_clone(),
                    returns.shallow_clone(),
                ))
                .expect("the value thread takes jobs until the update ends"),
        }
    }

    fn finish(&mut self) -> Tensor {
        match self {
            ValueHalf::Inline { mse, .. } => mse.take().expect("a value half started first"),
            ValueHalf::Thread { done, .. } => done
                .recv()
                .expect("the value thread ended before its minibatch (it panicked)")
                .expect("the value thread answers a minibatch with its MSE"),
        }
    }

    /// Starts Adam's step over the value parameters (thread only).
    fn step(&mut self, args: &StepArgs) {
        if let ValueHalf::Thread { jobs, .. } = self {
            jobs.send(ValueJob::Step(*args))
                .expect("the value thread takes jobs until the update ends");
        }
    }

    /// Waits for the step that [`ValueHalf::step`] started (thread only).
    fn wait_step(&mut self) {
        if let ValueHalf::Thread { done, .. } = self {
            let answer = done
                .recv()
                .expect("the value thread ended before its step (it panicked)");
            assert!(
                answer.is_none(),
                "the value thread answers a step with nothing"
            );
        }
    }
}

/// Adds one minibatch's named scalars to the update's (name, sum, count),
/// in first-reported order.
fn add_named(acc: &mut Vec<(String, f64, usize)>, named: Vec<(String, f64)>) {
    for (name, value) in named {
        match acc.iter_mut().find(|(n, _, _)| *n == name) {
            Some((_, s, c)) => {
                *s += value;
                *c += 1;
            }
            None => acc.push((name, value, 1)),
        }
    }
}

/// SB3's `explained_variance(y_pred = values, y_true = returns)`:
/// `1 − Var(y_true − y_pred) / Var(y_true)`, NaN when Var(y_true) is 0.
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    assert_eq!(values.len(), returns.len());
    let n = returns.len() as f64;
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = xs.collect();
        let m = v.iter().sum::<f64>() / n;
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n
    };
    let var_y = var(&mut returns.iter().map(|&r| r as f64));
    if var_y == 0.0 || returns.is_empty() {
        return f64::NAN;
    }
    let var_diff = var(&mut returns
        .iter()
        .zip(values)
        .map(|(&r, &v)| r as f64 - v as f64));
    1.0 - var_diff / var_y
}
