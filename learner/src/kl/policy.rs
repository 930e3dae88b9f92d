//! The policy side `Dπ`: a minibatch's state-action rows with actions drawn
//! from πθ by reparameterisation, and their Gaussian, differentiably.
//!
//! `a = μθ(s) + exp(log_std)·ε`, ε ~ N(0, I) from libtorch's default
//! generator (the caller seeds it: `tch::manual_seed` with a draw from
//! `rng(seed, Purpose::Torch)`), rows `x = concat(s_norm, a)` `[B, O+A]` in
//! f64, and `Dπ = N(mean(x), cov(x) + ridge·I)` with the unbiased covariance
//! (ddof 1), the same estimator and ridge as the class side
//! ([`super::classes`]). The gradient reaches θ through `a` only: the
//! observations are data. With B < k + 1 rows `cov(x)` is singular and the
//! ridge alone keeps `Dπ` definite; the bound then keeps the term finite.

use super::divergence::TorchGaussian;
use tch::{Kind, Tensor};

/// What the PPO update hands over for one minibatch.
#[derive(Debug)]
pub struct PolicyBatch<'a> {
    /// The minibatch's observations, normalised as the policy sees them, `[B, O]`.
    pub obs: &'a Tensor,
    /// The policy's mean action `μθ(s)`, `[B, A]`, with grad.
    pub mean: &'a Tensor,
    /// The policy's log standard deviation, with grad: state-independent
    /// `[A]`, or each row's `[B, A]` (gSDE).
    pub log_std: &'a Tensor,
}

/// `concat(s_norm, μ + exp(log_std)·ε)` as Double, `[B, O+A]`; ε is drawn here.
pub fn policy_rows(b: &PolicyBatch) -> Tensor {
    let eps = b.mean.randn_like();
    let a = b.mean + b.log_std.exp() * eps;
    Tensor::cat(&[b.obs.to_kind(Kind::Double), a.to_kind(Kind::Double)], 1)
}

/// `N(mean(x), cov(x) + ridge·I)` of rows `x` `[B, k]` (Double), factored.
pub fn rows_gaussian(x: &Tensor, ridge: f64) -> TorchGaussian {
    let (n, k) = (x.size()[0], x.size()[1]);
    let mean = x.mean_dim(0, false, Kind::Double);
    let xc = x - &mean;
    let cov = xc.tr().matmul(&xc) / (n - 1).max(1) as f64
        + Tensor::eye(k, (Kind::Double, x.device())) * ridge;
    TorchGaussian::from_cov(mean, &cov)
}
