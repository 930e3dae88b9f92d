//! The actor-side policy: the forward pass of the learner's networks, in f32,
//! batched over the E environments an actor steps at once. Actors never compute
//! gradients; the learner (PPO, libtorch) publishes its weights as one flat f32
//! vector, which [`Mlp::load_flat`] / [`GaussianPolicy::load_flat`] take.
//!
//! # Flat parameter layout
//!
//! **[`Mlp`]** with sizes `[n_0, n_1, ..., n_L]` is PyTorch's
//! `nn.Sequential(Linear(n_0, n_1), act, Linear(n_1, n_2), act, ..., Linear(n_{L-1}, n_L))`.
//! Its flat vector is the layers in order, each one's weight then its bias:
//!
//! ```text
//! layer 0 weight  [n_1, n_0]  row-major: w[o][i] at o * n_0 + i
//! layer 0 bias    [n_1]
//! layer 1 weight  [n_2, n_1]
//! layer 1 bias    [n_2]
//! ...
//! layer L-1 weight [n_L, n_{L-1}], layer L-1 bias [n_L]
//! ```
//!
//! — exactly `torch.cat([p.flatten() for p in seq.parameters()])` (`nn.Linear`
//! stores its weight as `[out_features, in_features]`, row-major, and registers
//! `weight` before `bias`; activation modules have no parameters). Length
//! `Σ_l n_{l+1}·(n_l + 1)`. Layer `l` computes `y[o] = bias[o] + Σ_i w[o][i]·x[i]`,
//! followed by the activation for every layer but the last.
//!
//! **[`GaussianPolicy`]** with observation size D and action size A:
//!
//! ```text
//! mean MLP [D, hidden..., A]   (the layout above)
//! log_std  [A]                 state-independent, natural log of the std;
//!          [H, A] with gSDE    row-major over the last hidden layer's H features
//! obs_mean [D]                 the observation normaliser's running mean
//! obs_var  [D]                 its running variance (≥ 0)
//! ```
//!
//! i.e. `torch.cat([mlp_flat, log_std, obs_rms.mean, obs_rms.var])` (the last two
//! cast to f32). Observations are normalised as SB3's `VecNormalize` does:
//! `clip((obs - mean) / sqrt(var + 1e-8), -10, 10)`.
//!
//! A value network is a plain [`Mlp`] `[D, hidden..., 1]` (fed the same
//! normalised observations, which [`GaussianPolicy::normalize`] gives).
//!
//! # Acting
//!
//! [`GaussianPolicy::act`] takes E observations (f64, as `Env` writes them) and
//! writes, per environment, the raw sample `a ~ N(mean(obs'), exp(log_std)²)` in
//! f32 (what PPO's buffer stores), the same action clipped to the task's bounds
//! in f64 (what `Env::step` takes), and the log-probability of the raw sample.
//! Its standard normals come from the caller's generator, environment-major, so a
//! seed fixes the actions.
//!
//! # Speed and reproducibility
//!
//! [`Mlp::forward_batch`] allocates nothing and runs a blocked, vectorised f32
//! kernel (`kernel.rs`): 4 batch rows × 2 weight rows per pass, 8-lane
//! accumulators, AVX where the CPU has it. Each output is summed in the same
//! order whatever the batch size, chunking or build (portable or AVX), so a
//! given observation, weights and seed give the same bits. `Mlp::forward_reference`
//! is the plain loop it is tested and benchmarked against
//! (`cargo run --release -p mlrl-bench --bin policy`).

mod gaussian;
mod kernel;
mod mlp;

pub use gaussian::{log_prob, GaussianPolicy, GSDE_EPS};
pub use mlp::{Activation, Mlp, Scratch};
