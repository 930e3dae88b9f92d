//! RbRL-KL's term and its gradient by hand, in f64, for the faer update
//! (`learner.update = "faer"`): what [`KlPush::terms`] computes through
//! libtorch's autograd, written out so that the update needs no tensor per
//! minibatch (the autograd term was ~80 small libtorch calls a minibatch,
//! as much as the rest of the faer update at the quick settings).
//!
//! With the policy's rows `x_r = concat(s_r, a_r)`, `a = μ + σ·ε`,
//! `Dπ = N(m, S)`, `m = mean(x)`, `S = cov(x) + ridge·I` (ddof 1), and a
//! class `Dᵢ = N(μᵢ, Σᵢ)`:
//!
//! ```text
//! KLᵢ = ½ [tr(S⁻¹Σᵢ) + δᵢᵀS⁻¹δᵢ − k + ln det S − ln det Σᵢ],  δᵢ = m − μᵢ
//! ∂KLᵢ/∂m = uᵢ = S⁻¹δᵢ,   ∂KLᵢ/∂S = ½ (S⁻¹ − S⁻¹ΣᵢS⁻¹ − uᵢuᵢᵀ)
//! L = s·coef·Σᵢ ωᵢ B(KLᵢ)  ⇒  with cᵢ = s·coef·ωᵢ·B′(KLᵢ):
//!   G = Σᵢ cᵢ ∂KLᵢ/∂S = ½ [(Σcᵢ) S⁻¹ − S⁻¹(Σᵢ cᵢΣᵢ)S⁻¹ − Σᵢ cᵢ uᵢuᵢᵀ],  g = Σᵢ cᵢ uᵢ
//!   ∂L/∂x_r = 2/(B−1) · G (x_r − m) + g / B
//! ```
//!
//! (the centring's own term vanishes because the centred rows sum to 0),
//! then `∂L/∂μ_r = ∂L/∂a_r` and `∂L/∂ln σ_r = ∂L/∂a_r ⊙ σ_r ⊙ ε_r`. One
//! pair of k×k products a minibatch whatever the number of classes. The
//! module's tests compare value and gradient with the autograd term's.

use super::{divergence, ClassGaussians, KlPush, KlTerms};
use crate::stats::linalg::Cholesky;
use anyhow::{ensure, Context, Result};
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use mlrl_shared::config::{KlBound, KlDirection};
use tch::{Kind, Tensor};

/// One minibatch of the policy as the faer update holds it (row-major f32).
#[derive(Debug)]
pub struct PolicyRows<'a> {
    /// Normalised observations, `n × obs_dim`.
    pub obs: &'a [f32],
    /// The policy's mean, `n × action_dim`.
    pub mean: &'a [f32],
    /// Each row's log σ, `n × action_dim`.
    pub log_std: &'a [f32],
    pub obs_dim: usize,
    pub action_dim: usize,
}

/// `B′(KL)`: the bound's slope, as libtorch's backward gives it (`clamp`
/// passes the gradient on the closed interval).
fn bound_slope(kl: f64, bound: KlBound, target: f64) -> f64 {
    match bound {
        KlBound::Hinge => (kl <= target) as u8 as f64,
        KlBound::Clip => ((0.0..=target).contains(&kl)) as u8 as f64,
        KlBound::Tanh => {
            let t = (kl / target).tanh();
            1.0 - t * t
        }
        KlBound::None => 1.0,
    }
}

/// `B(KL)`.
fn bounded(kl: f64, bound: KlBound, target: f64) -> f64 {
    match bound {
        KlBound::Hinge => kl.min(target),
        KlBound::Clip => kl.clamp(0.0, target),
        KlBound::Tanh => (kl / target).tanh() * target,
        KlBound::None => kl,
    }
}

impl KlPush {
    /// [`KlPush::terms`] by hand: draws ε (`n × action_dim`, from libtorch's
    /// default generator, as [`super::policy::policy_rows`] does), and adds
    /// the term's gradient with respect to each row's mean and log σ into
    /// `d_mean` and `d_log_std` (`n × action_dim` each). The returned
    /// [`KlTerms`]' `loss` is the term's value as a tensor without a graph.
    pub fn terms_by_hand(
        &self,
        classes: &ClassGaussians,
        p: &PolicyRows,
        d_mean: &mut [f32],
        d_log_std: &mut [f32],
    ) -> Result<KlTerms> {
        let (o, a) = (p.obs_dim, p.action_dim);
        let k = o + a;
        let n = p.mean.len() / a;
        ensure!(
            p.obs.len() == n * o && p.log_std.len() == n * a && d_mean.len() == n * a,
            "policy rows: {n} rows of obs {o} and actions {a} expected"
        );
        if let Some(g) = classes.gaussians.first() {
            ensure!(
                g.dim() == k,
                "policy rows have dimension {k}, class Gaussians {}",
                g.dim()
            );
        }
        let eps = Tensor::randn([n as i64, a as i64], (Kind::Float, tch::Device::Cpu));
        let eps = Vec::<f32>::try_from(&eps.view([-1])).expect("a float tensor");

        // The rows, their mean and covariance.
        let mut x = vec![0f64; n * k];
        let mut sd = vec![0f32; n * a];
        for r in 0..n {
            for j in 0..o {
                x[r * k + j] = p.obs[r * o + j] as f64;
            }
            for j in 0..a {
                let i = r * a + j;
                sd[i] = p.log_std[i].exp();
                x[r * k + o + j] = (p.mean[i] + sd[i] * eps[i]) as f64;
            }
        }
        let mut m = vec![0f64; k];
        for row in x.chunks_exact(k) {
            m.iter_mut().zip(row).for_each(|(m, x)| *m += x);
        }
        m.iter_mut().for_each(|m| *m /= n as f64);
        for row in x.chunks_exact_mut(k) {
            row.iter_mut().zip(&m).for_each(|(x, m)| *x -= m);
        }
        let ddof = (n - 1).max(1) as f64;
        let mut s = vec![0f64; k * k];
        matmul(
            MatMut::from_row_major_slice_mut(&mut s, k, k),
            Accum::Replace,
            MatRef::from_row_major_slice(&x, n, k).transpose(),
            MatRef::from_row_major_slice(&x, n, k),
            1.0 / ddof,
            Par::Seq,
        );
        for i in 0..k {
            for j in 0..i {
                // Exactly symmetric (the product's two triangles may round apart).
                let v = 0.5 * (s[i * k + j] + s[j * k + i]);
                s[i * k + j] = v;
                s[j * k + i] = v;
            }
            s[i * k + i] += self.ridge;
        }
        let chol = Cholesky::new(&s, k).context("the policy rows' covariance")?;
        let log_det_s = chol.log_det();
        let mut identity = vec![0f64; k * k];
        (0..k).for_each(|i| identity[i * k + i] = 1.0);
        let s_inv = chol.solve_mat(&identity, k);

        // Each present class below the top: KL, its slope, the sums of G and g.
        let sign = match self.direction {
            KlDirection::Push => -1.0,
            KlDirection::Pull => 1.0,
        };
        let classes_n = self.weights.len();
        let mut per_class = vec![None; classes_n];
        let mut term = 0.0;
        let mut active = 0usize;
        let mut present = 0usize;
        let mut c_sum = 0.0;
        let mut w_cov = vec![0f64; k * k]; // Σᵢ cᵢ Σᵢ
        let mut uu = vec![0f64; k * k]; // Σᵢ cᵢ uᵢuᵢᵀ
        let mut g = vec![0f64; k]; // Σᵢ cᵢ uᵢ
        for (&class, gauss) in classes.present.iter().zip(&classes.gaussians) {
            if class >= classes_n {
                continue;
            }
            present += 1;
            let delta: Vec<f64> = m.iter().zip(gauss.mean()).map(|(m, mu)| m - mu).collect();
            let u = chol.solve(&delta);
            let cov = gauss.cov();
            let trace: f64 = (0..k * k).map(|i| s_inv[i] * cov[i]).sum(); // both symmetric
            let maha: f64 = delta.iter().zip(&u).map(|(d, u)| d * u).sum();
            let kl = 0.5 * (trace + maha - k as f64 + log_det_s - gauss.log_det());
            per_class[class] = Some(kl);
            if !divergence::saturated(kl, self.bound, self.target) {
                active += 1;
            }
            let w = sign * self.coef * self.weights[class];
            term += w * bounded(kl, self.bound, self.target);
            let c = w * bound_slope(kl, self.bound, self.target);
            if c == 0.0 {
                continue;
            }
            c_sum += c;
            for i in 0..k * k {
                w_cov[i] += c * cov[i];
            }
            for i in 0..k {
                g[i] += c * u[i];
                for j in 0..k {
                    uu[i * k + j] += c * u[i] * u[j];
                }
            }
        }
        if present == 0 {
            return Ok(KlTerms {
                loss: Tensor::from(0.0f64),
                per_class,
                term: 0.0,
                active_fraction: 0.0,
            });
        }

        // G = ½ [(Σc) S⁻¹ − S⁻¹ W S⁻¹ − Σ c uuᵀ]; only its action rows are needed.
        if c_sum != 0.0 || g.iter().any(|&x| x != 0.0) {
            let sws = mat_mul(&mat_mul(&s_inv, &w_cov, k), &s_inv, k);

            let grad_s: Vec<f64> = (0..k * k)
                .map(|i| 0.5 * (c_sum * s_inv[i] - sws[i] - uu[i]))
                .collect();
            // ∂L/∂a_r = 2/(B−1) · G[actions, :] x_r + g[actions] / B, all rows
            // at once: [n, k] × [k, A].
            let mut dx = vec![0f64; n * a];
            matmul(
                MatMut::from_row_major_slice_mut(&mut dx, n, a),
                Accum::Replace,
                MatRef::from_row_major_slice(&x, n, k),
                MatRef::from_row_major_slice(&grad_s[o * k..], a, k).transpose(),
                2.0 / ddof,
                Par::Seq,
            );
            for r in 0..n {
                for j in 0..a {
                    let i = r * a + j;
                    let d = dx[i] + g[o + j] / n as f64;
                    d_mean[i] += d as f32;
                    d_log_std[i] += (d * (sd[i] * eps[i]) as f64) as f32;
                }
            }
        }
        Ok(KlTerms {
            loss: Tensor::from(term),
            per_class,
            term,
            active_fraction: active as f64 / present as f64,
        })
    }
}

/// `A B` for k×k row-major matrices (faer).
fn mat_mul(a: &[f64], b: &[f64], k: usize) -> Vec<f64> {
    let mut out = vec![0f64; k * k];
    matmul(
        MatMut::from_row_major_slice_mut(&mut out, k, k),
        Accum::Replace,
        MatRef::from_row_major_slice(a, k, k),
        MatRef::from_row_major_slice(b, k, k),
        1.0,
        Par::Seq,
    );
    out
}
