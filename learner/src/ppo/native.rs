//! PPO's minibatch on the CPU without autograd (`learner.update = "faer"`):
//! the loss of [`super::Ppo::update_with`] — clipped surrogate, entropy
//! bonus, value MSE, the hook's term — and its gradient written out by hand,
//! the networks' forward and backward passes as faer matrix products, and
//! Adam's step over the same flat buffers ([`crate::adam`]).
//!
//! Why by hand: at the paper's sizes (3×256 networks, minibatches of 64–128
//! rows) each network's half of a minibatch is about 0.7 ms of matrix
//! products on one core, and libtorch's autograd adds some 40 calls on the
//! policy's side and 15 on the value's, each allocating its result and
//! recording a graph node, which took the update to ~2.5× its matrix
//! products (`bench/src/bin/learner.rs`, the `faer` columns beside
//! `update`; `bench/README.md` has the profile). tch binds no fused or
//! graph-free alternative. faer's GEMM (private-gemm-x86) runs these shapes
//! at libtorch's MKL rate (the bench's `gemm GF/s` and `faer GF/s`), so the
//! work left is the element-wise code below, done in one pass per layer
//! into buffers kept for the whole update. Denormals are flushed while it
//! runs ([`FlushDenormals`]).
//!
//! The element-wise code is compiled twice, for the baseline x86-64 and for
//! AVX2 (picked at run time): IEEE f32 operations without FMA, so both give
//! the same bits; only the width of the vectors differs.
//!
//! What it computes is the libtorch path's loss and gradient to float
//! rounding (the products and reductions run in another order, tanh is a
//! rational approximation, [`tanh`]): `super::tests` compare one minibatch's
//! gradient between the two paths to 1e-4 of its scale, with and without
//! gSDE, each activation and a hook, and whole updates' parameters. The run
//! is deterministic on one machine; faer picks AVX-512 kernels where the CPU
//! has them, so across machines a seed reproduces on the libtorch path
//! pinned to AVX2 (`learner.cpu_kernels = "avx2"`, which selects it).
//!
//! An extra term comes in one of two ways. A tch hook
//! ([`super::Ppo::update_with`]) sees tch tensors: the minibatch's
//! observations, and the policy's mean and log-std as leaves that require
//! grad; its term's gradient with respect to them joins the hand-computed
//! one before the backward pass through the networks, so such a term may
//! depend on the parameters only through `ctx.mean` and `ctx.log_std`. A
//! term by hand ([`super::Ppo::update_by_hand`], RbRL-KL's in the engine:
//! `crate::kl::grad`) sees row-major slices and adds its own gradient.

use super::nets::MlpVars;
use super::{MinibatchCtx, ADV_EPS, HALF_LN_2PI};
use crate::adam::{step_slices, StepArgs};
use crate::batch::Batch;
use crossbeam_channel::{Receiver, Sender};
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use mlrl_shared::config::Activation;
use tch::Tensor;

/// The extra term of a minibatch, if any: a tch hook
/// ([`super::Ppo::update_with`]) or one computed by hand
/// ([`super::Ppo::update_by_hand`]).
pub(crate) enum Hook<'h, 'f> {
    None,
    Torch(&'h mut super::ExtraLoss<'f>),
    ByHand(&'h mut super::ByHandLoss<'f>),
}

impl Hook<'_, '_> {
    pub(crate) fn is_some(&self) -> bool {
        !matches!(self, Hook::None)
    }
}

/// `tanh(x)` for f32 as Eigen's `generic_fast_tanh_float` (also XLA's): a
/// 13/6 rational approximation on [−9, 9], outside which tanh is ±1 in f32;
/// within a few ulp of `f32::tanh` (test) and branch-free, so the compiler
/// vectorises the per-layer loop, where libm's scalar tanh would cost more
/// than the matrix products.
#[inline(always)]
pub(crate) fn tanh(x: f32) -> f32 {
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347_1e-4;
    const B6: f32 = 1.198_258_4e-6;
    let x = x.clamp(-9.0, 9.0);
    let x2 = x * x;
    let mut p = x2 * A13 + A11;
    p = x2 * p + A9;
    p = x2 * p + A7;
    p = x2 * p + A5;
    p = x2 * p + A3;
    p = x2 * p + A1;
    p *= x;
    let mut q = x2 * B6 + B4;
    q = x2 * q + B2;
    q = x2 * q + B0;
    (p / q).clamp(-1.0, 1.0)
}

/// Flush-to-zero and denormals-are-zero on this thread (x86-64's MXCSR)
/// while it lives; the previous mode comes back on drop. Adam's second
/// moments and the gradients of units that barely move fall below f32's
/// normal range (1.2e-38) in long runs, and x86 computes on such values
/// many times slower; flushed, they are 0, which changes nothing a float
/// tolerance can see.
pub(crate) struct FlushDenormals {
    #[cfg(target_arch = "x86_64")]
    saved: u32,
}

impl FlushDenormals {
    pub(crate) fn new() -> FlushDenormals {
        #[cfg(target_arch = "x86_64")]
        #[allow(deprecated)] // _mm_getcsr/_mm_setcsr: the documented way to set MXCSR
        {
            use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
            // SAFETY: reads and sets this thread's SSE control register; FTZ
            // (bit 15) and DAZ (bit 6) change only how denormals round.
            let saved = unsafe { _mm_getcsr() };
            unsafe { _mm_setcsr(saved | 0x8040) };
            FlushDenormals { saved }
        }
        #[cfg(not(target_arch = "x86_64"))]
        FlushDenormals {}
    }
}

impl Drop for FlushDenormals {
    fn drop(&mut self) {
        #[cfg(target_arch = "x86_64")]
        #[allow(deprecated)]
        // SAFETY: restores the mode `new` found.
        unsafe {
            std::arch::x86_64::_mm_setcsr(self.saved)
        };
    }
}

/// An MLP `[n_0, ..., n_L]` in a flat buffer as [`super::nets::MlpVars`]
/// exports it: per layer the weight `[n_{l+1}, n_l]` row-major, then the
/// bias; the activation after every layer but the last.
#[derive(Clone, Debug)]
pub(crate) struct Net {
    sizes: Vec<usize>,
    activation: Activation,
    /// (weight, bias) offsets of each layer in the network's slice.
    offsets: Vec<(usize, usize)>,
}

impl Net {
    pub(crate) fn new(sizes: &[usize], activation: Activation) -> Net {
        let mut offsets = Vec::new();
        let mut at = 0;
        for s in sizes.windows(2) {
            offsets.push((at, at + s[0] * s[1]));
            at += s[1] * (s[0] + 1);
        }
        Net {
            sizes: sizes.to_vec(),
            activation,
            offsets,
        }
    }

    /// Parameters in all.
    pub(crate) fn len(&self) -> usize {
        self.sizes.windows(2).map(|s| s[1] * (s[0] + 1)).sum()
    }

    fn layers(&self) -> usize {
        self.sizes.len() - 1
    }

    /// The output for `n` rows `x` (`n × n_0`), kept in `tape` with every
    /// layer's input for [`Net::backward`] (the output: [`Tape::output`]).
    #[inline(always)]
    fn forward(&self, params: &[f32], x: &[f32], n: usize, tape: &mut Tape) {
        let last = self.layers() - 1;
        tape.acts.resize_with(self.layers() + 1, Vec::new);
        tape.acts[0].clear();
        tape.acts[0].extend_from_slice(x);
        for (l, &(w_at, b_at)) in self.offsets.iter().enumerate() {
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let (done, rest) = tape.acts.split_at_mut(l + 1);
            let input = &done[l];
            let out = &mut rest[0];
            out.resize(n * n_out, 0.0);
            let w = MatRef::from_row_major_slice(&params[w_at..b_at], n_out, n_in);
            matmul(
                MatMut::from_row_major_slice_mut(out.as_mut_slice(), n, n_out),
                Accum::Replace,
                MatRef::from_row_major_slice(input.as_slice(), n, n_in),
                w.transpose(),
                1.0f32,
                Par::Seq,
            );
            let bias = &params[b_at..b_at + n_out];
            let hidden = l < last;
            for row in out.chunks_exact_mut(n_out) {
                for (y, &b) in row.iter_mut().zip(bias) {
                    *y += b;
                }
                if hidden {
                    match self.activation {
                        Activation::Tanh => row.iter_mut().for_each(|y| *y = tanh(*y)),
                        Activation::Relu => row.iter_mut().for_each(|y| *y = y.max(0.0)),
                        Activation::LeakyRelu => row
                            .iter_mut()
                            .for_each(|y| *y = if *y > 0.0 { *y } else { *y * 0.01 }),
                    }
                }
            }
        }
    }

    /// Backward from the output's gradient, which the caller has written
    /// into [`Tape::out_grad`], after [`Net::forward`] on the same tape:
    /// writes (replaces) every parameter's gradient into `grads`.
    #[inline(always)]
    fn backward(&self, params: &[f32], grads: &mut [f32], n: usize, tape: &mut Tape) {
        let Tape { acts, delta, next } = tape;
        for l in (0..self.layers()).rev() {
            let (w_at, b_at) = self.offsets[l];
            let (n_in, n_out) = (self.sizes[l], self.sizes[l + 1]);
            let input = acts[l].as_slice();
            let d = MatRef::from_row_major_slice(&delta[..n * n_out], n, n_out);
            let (g_w, g_b) = grads[w_at..b_at + n_out].split_at_mut(b_at - w_at);
            matmul(
                MatMut::from_row_major_slice_mut(g_w, n_out, n_in),
                Accum::Replace,
                d.transpose(),
                MatRef::from_row_major_slice(input, n, n_in),
                1.0f32,
                Par::Seq,
            );
            g_b.fill(0.0);
            for row in delta[..n * n_out].chunks_exact(n_out) {
                for (g, &x) in g_b.iter_mut().zip(row) {
                    *g += x;
                }
            }
            if l == 0 {
                break;
            }
            next.resize(n * n_in, 0.0);
            matmul(
                MatMut::from_row_major_slice_mut(&mut next[..n * n_in], n, n_in),
                Accum::Replace,
                d,
                MatRef::from_row_major_slice(&params[w_at..b_at], n_out, n_in),
                1.0f32,
                Par::Seq,
            );
            // Through the activation, from its output (the layer's input).
            let a = input;
            match self.activation {
                Activation::Tanh => next.iter_mut().zip(a).for_each(|(g, &y)| *g *= 1.0 - y * y),
                Activation::Relu => next.iter_mut().zip(a).for_each(|(g, &y)| {
                    if y <= 0.0 {
                        *g = 0.0
                    }
                }),
                Activation::LeakyRelu => next.iter_mut().zip(a).for_each(|(g, &y)| {
                    if y <= 0.0 {
                        *g *= 0.01
                    }
                }),
            }
            std::mem::swap(delta, next);
        }
    }
}

/// One network's activations and gradient buffers, kept across minibatches.
#[derive(Debug, Default)]
pub(crate) struct Tape {
    /// Each layer's input (`acts[0]` the observations), then the output.
    acts: Vec<Vec<f32>>,
    delta: Vec<f32>,
    next: Vec<f32>,
}

impl Tape {
    /// The last forward pass's output.
    fn output(&self) -> &[f32] {
        self.acts.last().map_or(&[], Vec::as_slice)
    }

    /// The buffer for the output's gradient (`len` values), to fill before
    /// [`Net::backward`].
    fn out_grad(&mut self, len: usize) -> &mut [f32] {
        self.delta.resize(len, 0.0);
        &mut self.delta[..len]
    }
}

/// `Σ x²` in f64, over 8 lanes so that the loop vectorises (a fixed order:
/// the same bits every time).
#[inline(always)]
fn sum_squares(xs: &[f32]) -> f64 {
    let mut lanes = [0f64; 8];
    let chunks = xs.chunks_exact(8);
    let tail = chunks.remainder();
    for c in chunks {
        for (l, &x) in lanes.iter_mut().zip(c) {
            *l += (x as f64) * (x as f64);
        }
    }
    let tail: f64 = tail.iter().map(|&x| (x as f64) * (x as f64)).sum();
    lanes.iter().sum::<f64>() + tail
}

/// One side of the update (the policy's or the value's): its slices of
/// Adam's flat buffers, which no one else touches during the update.
pub(crate) struct Flat<'a> {
    pub(crate) values: &'a mut [f32],
    pub(crate) grads: &'a mut [f32],
    pub(crate) m: &'a mut [f32],
    pub(crate) v: &'a mut [f32],
}

impl Flat<'_> {
    /// Scales the gradients by `coef` (the clipping) and takes Adam's step.
    pub(crate) fn step(&mut self, coef: f32, args: &StepArgs) {
        step_slices(self.values, self.grads, self.m, self.v, Some(coef), args);
    }
}

/// The value network's side: `value_coef · MSE(returns, V(obs))`.
pub(crate) struct ValueSide<'a> {
    pub(crate) net: Net,
    pub(crate) coef: f64,
    pub(crate) flat: Flat<'a>,
    pub(crate) tape: Tape,
    pub(crate) obs: Vec<f32>,
    /// d loss / d V per row.
    pub(crate) grad: Vec<f32>,
}

impl<'a> ValueSide<'a> {
    pub(crate) fn new(vf: &MlpVars, coef: f64, flat: Flat<'a>) -> ValueSide<'a> {
        let net = Net::new(&vf.sizes, vf.activation);
        assert_eq!(flat.values.len(), net.len(), "the value network's slice");
        ValueSide {
            net,
            coef,
            flat,
            tape: Tape::default(),
            obs: Vec::new(),
            grad: Vec::new(),
        }
    }

    /// Forward and backward on `rows` of `batch`: the MSE and the sum of the
    /// value gradients' squares.
    pub(crate) fn minibatch(&mut self, batch: &Batch, rows: &[i64]) -> (f64, f64) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { self.minibatch_avx2(batch, rows) };
        }
        self.minibatch_body(batch, rows)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn minibatch_avx2(&mut self, batch: &Batch, rows: &[i64]) -> (f64, f64) {
        self.minibatch_body(batch, rows)
    }

    #[inline(always)]
    fn minibatch_body(&mut self, batch: &Batch, rows: &[i64]) -> (f64, f64) {
        let n = rows.len();
        gather(&batch.obs, batch.obs_dim, rows, &mut self.obs);
        self.net
            .forward(self.flat.values, &self.obs, n, &mut self.tape);
        let values = self.tape.output();
        let mut mse = 0.0;
        let scale = (2.0 * self.coef / n as f64) as f32;
        self.grad.clear();
        for (&r, &v) in rows.iter().zip(values) {
            let diff = v - batch.returns[r as usize];
            mse += (diff as f64) * (diff as f64);
            self.grad.push(scale * diff);
        }
        self.tape.out_grad(n).copy_from_slice(&self.grad);
        self.net
            .backward(self.flat.values, self.flat.grads, n, &mut self.tape);
        (mse / n as f64, sum_squares(self.flat.grads))
    }
}

/// The policy's side: the clipped surrogate, the entropy bonus and the
/// hook's term, through the mean MLP and the log-std (or gSDE's matrix).
pub(crate) struct PolicySide<'a> {
    pub(crate) net: Net,
    pub(crate) action_dim: usize,
    /// gSDE: the `[latent, action_dim]` log-σ matrix follows the network;
    /// else the `[action_dim]` log-std.
    pub(crate) gsde: bool,
    pub(crate) clip: f64,
    pub(crate) entropy_coef: f64,
    pub(crate) flat: Flat<'a>,
    pub(crate) tape: Tape,
    pub(crate) s: Scratch,
}

/// The policy side's per-minibatch buffers.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    obs: Vec<f32>,
    /// Per row and action: log σ, then its gradient.
    log_std: Vec<f32>,
    d_log_std: Vec<f32>,
    /// gSDE: the latent features squared, the variance, exp(2·log σ).
    latent_sq: Vec<f32>,
    variance: Vec<f32>,
    exp2: Vec<f32>,
    d_mean: Vec<f32>,
}

/// One minibatch's policy statistics in `super::stat`'s first six places.
pub(crate) type PolicyStats = [f64; 6];

impl<'a> PolicySide<'a> {
    /// The policy side over its flat slice (the mean MLP, then log σ), for
    /// one update at `clip` with `entropy_coef`.
    pub(crate) fn new(
        pi: &MlpVars,
        action_dim: usize,
        gsde: bool,
        (clip, entropy_coef): (f64, f64),
        flat: Flat<'a>,
    ) -> PolicySide<'a> {
        let net = Net::new(&pi.sizes, pi.activation);
        let sigma = match gsde {
            true => pi.sizes[pi.sizes.len() - 2] * action_dim,
            false => action_dim,
        };
        assert_eq!(flat.values.len(), net.len() + sigma, "the policy's slice");
        PolicySide {
            net,
            action_dim,
            gsde,
            clip,
            entropy_coef,
            flat,
            tape: Tape::default(),
            s: Scratch::default(),
        }
    }

    /// Forward, loss, hook and backward on `rows` of `batch`: the
    /// statistics, the hook's scalars and the sum of the policy gradients'
    /// squares.
    pub(crate) fn minibatch(
        &mut self,
        batch: &Batch,
        rows: &[i64],
        at: (usize, usize),
        hook: &mut Hook,
    ) -> (PolicyStats, Vec<(String, f64)>, f64) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { self.minibatch_avx2(batch, rows, at, hook) };
        }
        self.minibatch_body(batch, rows, at, hook)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn minibatch_avx2(
        &mut self,
        batch: &Batch,
        rows: &[i64],
        at: (usize, usize),
        hook: &mut Hook,
    ) -> (PolicyStats, Vec<(String, f64)>, f64) {
        self.minibatch_body(batch, rows, at, hook)
    }

    #[inline(always)]
    fn minibatch_body(
        &mut self,
        batch: &Batch,
        rows: &[i64],
        (epoch, minibatch): (usize, usize),
        hook: &mut Hook,
    ) -> (PolicyStats, Vec<(String, f64)>, f64) {
        let n = rows.len();
        let a_dim = self.action_dim;
        let net_len = self.net.len();
        let s = &mut self.s;
        gather(&batch.obs, batch.obs_dim, rows, &mut s.obs);
        let (net_params, sigma) = self.flat.values.split_at(net_len);
        self.net.forward(net_params, &s.obs, n, &mut self.tape);
        let mean = self.tape.output();

        // log σ per row and action.
        s.log_std.resize(n * a_dim, 0.0);
        if self.gsde {
            let latent_dim = self.net.sizes[self.net.layers() - 1];
            let latent = &self.tape.acts[self.net.layers() - 1];
            s.latent_sq.clear();
            s.latent_sq.extend(latent.iter().map(|h| h * h));
            s.exp2.clear();
            s.exp2.extend(sigma.iter().map(|x| (x * 2.0).exp()));
            s.variance.resize(n * a_dim, 0.0);
            matmul(
                MatMut::from_row_major_slice_mut(&mut s.variance, n, a_dim),
                Accum::Replace,
                MatRef::from_row_major_slice(&s.latent_sq, n, latent_dim),
                MatRef::from_row_major_slice(&s.exp2, latent_dim, a_dim),
                1.0f32,
                Par::Seq,
            );
            for (ls, var) in s.log_std.iter_mut().zip(s.variance.iter_mut()) {
                *var += mlrl_actors::policy::GSDE_EPS as f32;
                *ls = var.ln() * 0.5;
            }
        } else {
            for row in s.log_std.chunks_exact_mut(a_dim) {
                row.copy_from_slice(sigma);
            }
        }

        // Advantages normalised as SB3's (unbiased std).
        let adv_of = |i: usize| batch.advantages[rows[i] as usize] as f64;
        let (adv_mean, adv_std) = if n > 1 {
            let m = (0..n).map(adv_of).sum::<f64>() / n as f64;
            let var = (0..n).map(|i| (adv_of(i) - m).powi(2)).sum::<f64>() / (n - 1) as f64;
            (m, var.sqrt() + ADV_EPS)
        } else {
            (0.0, 1.0)
        };

        // Loss and its gradient with respect to the mean and log σ.
        let clip = self.clip;
        let mut sums = [0.0f64; 4]; // surrogate, approx_kl, clipped, entropy
        s.d_mean.resize(n * a_dim, 0.0);
        s.d_log_std.resize(n * a_dim, 0.0);
        let d_surrogate = -1.0 / n as f64;
        for (i, &row) in rows.iter().enumerate() {
            let r = row as usize;
            let actions = &batch.actions[r * a_dim..(r + 1) * a_dim];
            let at = i * a_dim..(i + 1) * a_dim;
            let (mu, ls) = (&mean[at.clone()], &s.log_std[at.clone()]);
            let mut log_prob = 0.0f64;
            for j in 0..a_dim {
                let z = ((actions[j] - mu[j]) / ls[j].exp()) as f64;
                log_prob += -0.5 * z * z - ls[j] as f64 - HALF_LN_2PI;
                sums[3] += ls[j] as f64 + 0.5 + HALF_LN_2PI;
            }
            let adv = (adv_of(i) - adv_mean) / adv_std;
            let log_ratio = log_prob - batch.log_probs[r] as f64;
            let ratio = log_ratio.exp();
            let clipped = ratio.clamp(1.0 - clip, 1.0 + clip);
            let (s1, s2) = (adv * ratio, adv * clipped);
            sums[0] += s1.min(s2);
            sums[1] += (ratio - 1.0) - log_ratio;
            sums[2] += ((ratio - 1.0).abs() > clip) as u8 as f64;
            // torch.minimum's gradient: to the smaller, halved on a tie;
            // clamp's passes inside [min, max].
            let (g1, g2) = if s1 < s2 {
                (1.0, 0.0)
            } else if s1 > s2 {
                (0.0, 1.0)
            } else {
                (0.5, 0.5)
            };
            let inside = ((1.0 - clip..=1.0 + clip).contains(&ratio)) as u8 as f64;
            let d_ratio = d_surrogate * (g1 * adv + g2 * adv * inside);
            let d_log_prob = d_ratio * ratio;
            for j in 0..a_dim {
                let sd = ls[j].exp() as f64;
                let z = (actions[j] - mu[j]) as f64 / sd;
                s.d_mean[i * a_dim + j] = (d_log_prob * z / sd) as f32;
                s.d_log_std[i * a_dim + j] = (d_log_prob * (z * z - 1.0)) as f32;
            }
        }
        let policy_loss = -sums[0] / n as f64;
        // The entropy: its mean over rows (without gSDE every row's is the same).
        let entropy = sums[3] / n as f64;
        let base = policy_loss - self.entropy_coef * entropy;
        // d(−c·entropy)/d log σ: −c/n for each row's (gSDE), −c for the
        // shared parameter (added below).
        if self.gsde {
            let d_entropy = (-self.entropy_coef / n as f64) as f32;
            s.d_log_std.iter_mut().for_each(|d| *d += d_entropy);
        }
        // Without gSDE, the hook's gradient for the shared log-std.
        let mut hook_sigma: Option<Vec<f32>> = None;
        let (term, named) = match hook {
            Hook::ByHand(extra) => {
                let ctx = super::RowsCtx {
                    obs: &s.obs,
                    mean,
                    log_std: &s.log_std,
                    obs_dim: batch.obs_dim,
                    action_dim: a_dim,
                    rows,
                    epoch,
                    minibatch,
                };
                extra(&ctx, &mut s.d_mean, &mut s.d_log_std).unwrap_or((0.0, Vec::new()))
            }
            Hook::Torch(extra) => {
                let obs = Tensor::from_slice(&s.obs).view([n as i64, batch.obs_dim as i64]);
                let mean_t = Tensor::from_slice(mean)
                    .view([n as i64, a_dim as i64])
                    .set_requires_grad(true);
                let log_std_t = if self.gsde {
                    Tensor::from_slice(&s.log_std).view([n as i64, a_dim as i64])
                } else {
                    Tensor::from_slice(sigma)
                }
                .set_requires_grad(true);
                let ctx = MinibatchCtx {
                    obs: &obs,
                    mean: &mean_t,
                    log_std: &log_std_t,
                    rows,
                    epoch,
                    minibatch,
                };
                match extra(&ctx) {
                    Some((t, named)) => {
                        let value =
                            f64::try_from(&t.detach()).expect("the hook's term is a scalar");
                        if t.requires_grad() {
                            t.backward();
                        }
                        add_grad(&mean_t, &mut s.d_mean);
                        if self.gsde {
                            add_grad(&log_std_t, &mut s.d_log_std);
                        } else {
                            hook_sigma = leaf_grad(&log_std_t);
                        }
                        (value, named)
                    }
                    None => (0.0, Vec::new()),
                }
            }
            Hook::None => (0.0, Vec::new()),
        };

        // log σ's gradient into its parameter.
        let (net_grads, sigma_grads) = self.flat.grads.split_at_mut(net_len);
        if self.gsde {
            // d/dσ_kj = exp(2σ_kj) Σ_i h_ik² · g_ij / var_ij.
            let latent_dim = self.net.sizes[self.net.layers() - 1];
            for (g, var) in s.d_log_std.iter_mut().zip(&s.variance) {
                *g /= var;
            }
            matmul(
                MatMut::from_row_major_slice_mut(sigma_grads, latent_dim, a_dim),
                Accum::Replace,
                MatRef::from_row_major_slice(&s.latent_sq, n, latent_dim).transpose(),
                MatRef::from_row_major_slice(&s.d_log_std, n, a_dim),
                1.0f32,
                Par::Seq,
            );
            for (g, e) in sigma_grads.iter_mut().zip(&s.exp2) {
                *g *= e;
            }
        } else {
            sigma_grads.fill(0.0);
            for row in s.d_log_std.chunks_exact(a_dim) {
                for (g, d) in sigma_grads.iter_mut().zip(row) {
                    *g += d;
                }
            }
            let d_entropy = -self.entropy_coef as f32;
            for (j, g) in sigma_grads.iter_mut().enumerate() {
                *g += d_entropy + hook_sigma.as_ref().map_or(0.0, |h| h[j]);
            }
        }
        self.tape.out_grad(n * a_dim).copy_from_slice(&s.d_mean);
        self.net.backward(net_params, net_grads, n, &mut self.tape);
        let stats = [
            policy_loss,
            entropy,
            sums[1] / n as f64,
            sums[2] / n as f64,
            base,
            term,
        ];
        (stats, named, sum_squares(self.flat.grads))
    }
}

/// Adds a leaf's gradient (if the term reached it) into `into`.
fn add_grad(leaf: &Tensor, into: &mut [f32]) {
    if let Some(g) = leaf_grad(leaf) {
        into.iter_mut().zip(&g).for_each(|(d, g)| *d += g);
    }
}

/// A leaf's gradient as a flat vector, or `None` if the term did not reach it.
fn leaf_grad(leaf: &Tensor) -> Option<Vec<f32>> {
    let g = leaf.grad();
    g.defined().then(|| super::nets::to_vec(&g))
}

/// `rows` of a row-major `[_, cols]` column into `out`.
#[inline(always)]
fn gather(xs: &[f32], cols: usize, rows: &[i64], out: &mut Vec<f32>) {
    out.clear();
    for &r in rows {
        let r = r as usize;
        out.extend_from_slice(&xs[r * cols..(r + 1) * cols]);
    }
}

/// The value side, run on the update's thread or on one of its own.
pub(crate) enum ValueRunner<'a> {
    /// Computed in [`ValueRunner::start`]; the answer kept for `finish`.
    Inline {
        side: Box<ValueSide<'a>>,
        batch: &'a Batch,
        answer: Option<(f64, f64)>,
    },
    /// A thread scoped to the update, fed through channels.
    Thread {
        jobs: Sender<ValueJob>,
        done: Receiver<(f64, f64)>,
    },
}

pub(crate) enum ValueJob {
    /// A minibatch's rows: answered with (MSE, Σ gradient²).
    Minibatch(Vec<i64>),
    /// The clipping coefficient and Adam's step: answered with zeros.
    Step(f32, StepArgs),
}

impl<'a> ValueRunner<'a> {
    pub(crate) fn new<'s>(
        scope: &'s std::thread::Scope<'s, '_>,
        mut side: ValueSide<'a>,
        batch: &'a Batch,
        thread: bool,
    ) -> ValueRunner<'a>
    where
        'a: 's,
    {
        if !thread {
            return ValueRunner::Inline {
                side: Box::new(side),
                batch,
                answer: None,
            };
        }
        let (jobs, job_rx) = crossbeam_channel::bounded::<ValueJob>(1);
        let (done_tx, done) = crossbeam_channel::bounded(1);
        scope.spawn(move || {
            let _flush = FlushDenormals::new();
            for job in job_rx {
                let answer = match job {
                    ValueJob::Minibatch(rows) => side.minibatch(batch, &rows),
                    ValueJob::Step(coef, args) => {
                        side.flat.step(coef, &args);
                        (0.0, 0.0)
                    }
                };
                if done_tx.send(answer).is_err() {
                    return;
                }
            }
        });
        ValueRunner::Thread { jobs, done }
    }

    pub(crate) fn start(&mut self, rows: &[i64]) {
        match self {
            ValueRunner::Inline {
                side,
                batch,
                answer,
            } => *answer = Some(side.minibatch(batch, rows)),
            ValueRunner::Thread { jobs, .. } => jobs
                .send(ValueJob::Minibatch(rows.to_vec()))
                .expect("the value thread takes jobs until the update ends"),
        }
    }

    /// (MSE, Σ gradient²) of the minibatch `start` was given.
    pub(crate) fn finish(&mut self) -> (f64, f64) {
        match self {
            ValueRunner::Inline { answer, .. } => answer.take().expect("a minibatch started first"),
            ValueRunner::Thread { done, .. } => done
                .recv()
                .expect("the value thread ended before its minibatch (it panicked)"),
        }
    }

    /// Starts the value side's clipping and Adam step.
    pub(crate) fn step(&mut self, coef: f32, args: &StepArgs) {
        match self {
            ValueRunner::Inline { side, .. } => side.flat.step(coef, args),
            ValueRunner::Thread { jobs, .. } => jobs
                .send(ValueJob::Step(coef, *args))
                .expect("the value thread takes jobs until the update ends"),
        }
    }

    /// Waits for the step (thread only).
    pub(crate) fn wait_step(&mut self) {
        if let ValueRunner::Thread { done, .. } = self {
            done.recv()
                .expect("the value thread ended before its step (it panicked)");
        }
    }
}
