//! The closed-form Gaussian KL in libtorch, differentiable, and the bounds B.
//!
//! `KL(P‖Q) = ½ [ ‖Lq⁻¹Lp‖²_F + ‖Lq⁻¹(μq−μp)‖² − k + ln det Σq − ln det Σp ]`
//! (`docs/paper.md` §1.1's corrected form; [`crate::stats::kl`] is its f64 reference),
//! from the means and lower Cholesky factors, batched over leading
//! dimensions with broadcasting: one policy Gaussian against C classes is one
//! triangular solve.

use mlrl_shared::config::KlBound;
use tch::Tensor;

/// A Gaussian as libtorch tensors: mean `[.., k]`, lower Cholesky factor
/// `[.., k, k]` and `ln det Σ` `[..]` (leading dimensions broadcast).
#[derive(Debug)]
pub struct TorchGaussian {
    pub mean: Tensor,
    pub chol: Tensor,
    pub log_det: Tensor,
}

impl TorchGaussian {
    /// From a mean and a symmetric positive-definite covariance: factors it
    /// (differentiably, `linalg_cholesky`).
    pub fn from_cov(mean: Tensor, cov: &Tensor) -> Self {
        let chol = cov.linalg_cholesky(false);
        let log_det = log_det_of_factor(&chol);
        TorchGaussian {
            mean,
            chol,
            log_det,
        }
    }
}

/// `2 Σⱼ ln L_jj` over the last two dimensions.
pub fn log_det_of_factor(chol: &Tensor) -> Tensor {
    chol.diagonal(0, -2, -1)
        .log()
        .sum_dim_intlist(-1, false, None::<tch::Kind>)
        * 2.0
}

/// `KL(p‖q)` in nats, in the kind of the inputs (use Double), shape the
/// broadcast of the leading dimensions. Not floored at zero (rounding may
/// leave it a hair below for identical arguments), so the gradient is exact.
pub fn kl(p: &TorchGaussian, q: &TorchGaussian) -> Tensor {
    let k = p.mean.size().last().copied().unwrap_or(0) as f64;
    // ‖Lq⁻¹ Lp‖²_F = tr(Σq⁻¹ Σp).
    let a = q.chol.linalg_solve_triangular(&p.chol, false, true, false);
    let trace = a
        .square()
        .sum_dim_intlist([-2, -1].as_slice(), false, None::<tch::Kind>);
    // ‖Lq⁻¹ (μq − μp)‖² = (μq−μp)ᵀ Σq⁻¹ (μq−μp).
    let d = (&q.mean - &p.mean).unsqueeze(-1);
    let y = q.chol.linalg_solve_triangular(&d, false, true, false);
    let maha = y
        .square()
        .sum_dim_intlist([-2, -1].as_slice(), false, None::<tch::Kind>);
    (trace + maha - k + &q.log_det - &p.log_det) * 0.5
}

/// `B(KL)` elementwise: hinge `min(KL, target)` (no gradient above the
/// target), clip `clamp(KL, 0, target)` (the same for KL ≥ 0; it also floors
/// rounding below 0), tanh `target·tanh(KL/target)` (smooth, never flat),
/// none `KL` (unbounded: the ablation that shows why a bound is needed).
pub fn bound(kl: &Tensor, bound: KlBound, target: f64) -> Tensor {
    match bound {
        KlBound::Hinge => kl.clamp_max(target),
        KlBound::Clip => kl.clamp(0.0, target),
        KlBound::Tanh => (kl / target).tanh() * target,
        KlBound::None => kl.shallow_clone(),
    }
}

/// Whether the bound is saturated at this KL (its gradient gone or, for
/// tanh, below 42% of the unbounded one: KL ≥ target); never for none.
pub fn saturated(kl: f64, bound: KlBound, target: f64) -> bool {
    match bound {
        KlBound::None => false,
        _ => kl >= target,
    }
}
