//! [`GaussianPolicy`]: observation normaliser, mean MLP and a state-independent
//! log-std — PPO's diagonal Gaussian policy, sampled for E environments at once —
//! or, with [`GaussianPolicy::with_gsde`], generalised state-dependent
//! exploration (gSDE, Raffin et al. 2022, as Stable-Baselines3's
//! `StateDependentNoiseDistribution` with `full_std`, no `expln`, features not
//! learned): a log-std matrix σ `[latent, A]` over the mean MLP's last hidden
//! layer h, an exploration matrix `M ~ N(0, exp(σ)²)` per environment, drawn by
//! [`GaussianPolicy::resample_noise`] (every `ppo.gsde_sample_freq` steps), the
//! action `mean + hᵀM` and its log-density under `N(mean, Σ_i h_i² exp(σ_ij)² + 1e-6)`.

use super::mlp::{Activation, Mlp, Scratch};
use crate::tasks::Env;
use mlrl_shared::obs_norm::{self, normalise};
use mlrl_shared::seeding::Rng;
use rand::Rng as _;
use rand_distr::StandardNormal;

/// ln √(2π).
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// SB3's `StateDependentNoiseDistribution.epsilon`, added to gSDE's variance.
pub const GSDE_EPS: f64 = 1e-6;

/// The log-density of `action` under N(mean, diag(exp(log_std))²), summed over
/// the action dimensions (what `Normal(mean, log_std.exp()).log_prob(a).sum(-1)`
/// gives), computed in f64.
pub fn log_prob(mean: &[f32], log_std: &[f32], action: &[f32]) -> f64 {
    assert!(mean.len() == log_std.len() && mean.len() == action.len());
    let mut sum = 0.0;
    for ((&m, &s), &a) in mean.iter().zip(log_std).zip(action) {
        let z = (a as f64 - m as f64) / (s as f64).exp();
        sum += -0.5 * z * z - s as f64 - HALF_LN_2PI;
    }
    sum
}

/// A diagonal Gaussian policy. Its parameters follow the flat layout of the
/// module docs; they start as a zero MLP (mean 0), log_std 0, obs mean 0, var 1.
#[derive(Clone, Debug)]
pub struct GaussianPolicy {
    mlp: Mlp,
    log_std: Vec<f32>,
    obs_mean: Vec<f32>,
    obs_var: Vec<f32>,
    /// exp(log_std) and √(obs_var + 1e-8), kept current by `load_flat`.
    std: Vec<f64>,
    /// gSDE: the width of the latent features (the last hidden layer); then
    /// `log_std` and `std` are `[latent, A]` row-major.
    gsde_latent: Option<usize>,
    /// gSDE: one exploration matrix `[latent, A]` per environment.
    noise: Vec<f64>,
    obs_std: Vec<f64>,
    low: Vec<f64>,
    high: Vec<f64>,
    /// Buffers for one chunk of at most `max_batch` observations.
    scratch: Scratch,
    norm: Vec<f32>,
    mean: Vec<f32>,
}

impl GaussianPolicy {
    /// A policy for observations of `obs_dim` and actions bounded by
    /// `action_low`/`action_high` (infinite for unbounded), with the given hidden
    /// layers. `act` handles any number of environments, in chunks of `max_batch`.
    pub fn new(
        obs_dim: usize,
        hidden: &[usize],
        activation: Activation,
        action_low: &[f64],
        action_high: &[f64],
        max_batch: usize,
    ) -> GaussianPolicy {
        let a = action_low.len();
        assert_eq!(action_high.len(), a, "action bounds differ in length");
        assert!(
            action_low.iter().zip(action_high).all(|(l, h)| l <= h),
            "action bounds must satisfy low <= high"
        );
        assert!(max_batch > 0, "max_batch must be positive");
        let sizes: Vec<usize> = [obs_dim]
            .iter()
            .chain(hidden)
            .chain([a].iter())
            .copied()
            .collect();
        let mlp = Mlp::new(&sizes, activation);
        GaussianPolicy {
            scratch: mlp.scratch(max_batch),
            mlp,
            log_std: vec![0.0; a],
            obs_mean: vec![0.0; obs_dim],
            obs_var: vec![1.0; obs_dim],
            std: vec![1.0; a],
            gsde_latent: None,
            noise: Vec::new(),
            obs_std: vec![obs_norm::std(1.0); obs_dim],
            low: action_low.to_vec(),
            high: action_high.to_vec(),
            norm: vec![0.0; max_batch * obs_dim],
            mean: vec![0.0; max_batch * a],
        }
    }

    /// A policy sized and bounded for `env`'s task.
    pub fn for_env(
        env: &Env,
        hidden: &[usize],
        activation: Activation,
        max_batch: usize,
    ) -> GaussianPolicy {
        let (low, high) = env.action_bounds();
        GaussianPolicy::new(env.obs_dim(), hidden, activation, low, high, max_batch)
    }

    /// This policy with gSDE's exploration (module docs): its log-std becomes
    /// a `[latent, A]` matrix of zeros over the last hidden layer of width
    /// `latent`. Panics without a hidden layer.
    pub fn with_gsde(mut self) -> GaussianPolicy {
        let sizes = self.mlp.sizes();
        assert!(sizes.len() >= 3, "gSDE needs a hidden layer");
        let latent = sizes[sizes.len() - 2];
        let a = self.action_dim();
        self.gsde_latent = Some(latent);
        self.log_std = vec![0.0; latent * a];
        self.std = vec![1.0; latent * a];
        self
    }

    /// The width of gSDE's latent features, or `None` without gSDE.
    pub fn gsde_latent(&self) -> Option<usize> {
        self.gsde_latent
    }

    pub fn obs_dim(&self) -> usize {
        self.obs_mean.len()
    }
    pub fn action_dim(&self) -> usize {
        self.mlp.output_dim()
    }
    /// Length of the flat parameter vector.
    pub fn num_params(&self) -> usize {
        self.mlp.num_params() + self.log_std.len() + 2 * self.obs_dim()
    }
    pub fn mlp(&self) -> &Mlp {
        &self.mlp
    }
    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// The flat parameters, in the layout `load_flat` takes.
    pub fn flat_params(&self) -> Vec<f32> {
        [
            self.mlp.params(),
            &self.log_std,
            &self.obs_mean,
            &self.obs_var,
        ]
        .concat()
    }

    /// Replaces all parameters with `flat` (layout in the module docs). Checks the
    /// length, that every value is finite and that variances are ≥ 0; on error
    /// nothing changes.
    pub fn load_flat(&mut self, flat: &[f32]) -> Result<(), String> {
        if flat.len() != self.num_params() {
            return Err(format!(
                "Gaussian policy (MLP {:?}) has {} parameters, got {}",
                self.mlp.sizes(),
                self.num_params(),
                flat.len()
            ));
        }
        let (mlp, rest) = flat.split_at(self.mlp.num_params());
        let (log_std, rest) = rest.split_at(self.log_std.len());
        let (obs_mean, obs_var) = rest.split_at(self.obs_dim());
        for (name, part) in [
            ("log_std", log_std),
            ("obs_mean", obs_mean),
            ("obs_var", obs_var),
        ] {
            if let Some(i) = part.iter().position(|x| !x.is_finite()) {
                return Err(format!("{name}[{i}] is {}", part[i]));
            }
        }
        if let Some(i) = obs_var.iter().position(|&v| v < 0.0) {
            return Err(format!("obs_var[{i}] is negative ({})", obs_var[i]));
        }
        self.mlp.load_flat(mlp)?; // last: it checks before it changes anything
        self.log_std.copy_from_slice(log_std);
        self.obs_mean.copy_from_slice(obs_mean);
        self.obs_var.copy_from_slice(obs_var);
        for (s, &l) in self.std.iter_mut().zip(log_std) {
            *s = (l as f64).exp();
        }
        for (s, &v) in self.obs_std.iter_mut().zip(obs_var) {
            *s = obs_norm::std(v as f64);
        }
        Ok(())
    }

    /// Normalises observations (n × obs_dim) into `out`:
    /// `clip((obs - mean) / sqrt(var + 1e-8), -10, 10)`, computed in f64.
    pub fn normalize(&self, obs: &[f64], out: &mut [f32]) {
        assert_eq!(obs.len(), out.len(), "observation buffers differ in length");
        assert_eq!(
            obs.len() % self.obs_dim(),
            0,
            "observations are not a multiple of obs_dim"
        );
        normalise(&self.obs_mean, &self.obs_std, obs, out);
    }

    /// gSDE: draws a fresh exploration matrix `M ~ N(0, exp(log_std)²)`
    /// (`[latent, A]`) for each of `envs` environments, environment by
    /// environment, row by row. A no-op without gSDE.
    pub fn resample_noise(&mut self, envs: usize, rng: &mut Rng) {
        if self.gsde_latent.is_none() {
            return;
        }
        self.noise.clear();
        for _ in 0..envs {
            for &s in &self.std {
                let z: f64 = rng.sample(StandardNormal);
                self.noise.push(s * z);
            }
        }
    }

    /// One action per environment for `obs` (E × obs_dim, row-major). Writes, per
    /// environment (E × action_dim, row-major for the actions):
    /// - `raw_actions_out`: the sample a ~ N(mean, exp(log_std)²), or the mean
    ///   when `deterministic` — what PPO's buffer stores for its ratio;
    /// - `actions_out`: that action clipped to the action bounds, for `Env::step`;
    /// - `log_probs_out`: [`log_prob`] of the raw (unclipped) action.
    ///
    /// Draws E × action_dim standard normals from `rng`, environment by
    /// environment (none when deterministic). With gSDE the sample is
    /// `mean + hᵀM` with each environment's matrix from the last
    /// [`Self::resample_noise`] (which must have covered E environments) and
    /// `rng` is not used. NaN observations give NaN actions.
    pub fn act(
        &mut self,
        obs: &[f64],
        rng: &mut Rng,
        deterministic: bool,
        actions_out: &mut [f64],
        raw_actions_out: &mut [f32],
        log_probs_out: &mut [f32],
    ) {
        let (d, a) = (self.obs_dim(), self.action_dim());
        assert_eq!(
            obs.len() % d,
            0,
            "observations are not a multiple of obs_dim"
        );
        let e = obs.len() / d;
        assert_eq!(actions_out.len(), e * a, "actions_out length");
        assert_eq!(raw_actions_out.len(), e * a, "raw_actions_out length");
        assert_eq!(log_probs_out.len(), e, "log_probs_out length");
        if let Some(latent) = self.gsde_latent {
            assert!(
                deterministic || self.noise.len() >= e * latent * a,
                "gSDE: resample_noise for {e} environments first"
            );
        }
        let max_batch = self.scratch.max_batch();
        for start in (0..e).step_by(max_batch) {
            let n = max_batch.min(e - start);
            let (norm, mean) = (&mut self.norm[..n * d], &mut self.mean[..n * a]);
            normalise(
                &self.obs_mean,
                &self.obs_std,
                &obs[start * d..(start + n) * d],
                norm,
            );
            self.mlp.forward_batch(norm, n, mean, &mut self.scratch);
            if let Some(latent) = self.gsde_latent {
                let h = self.mlp.last_hidden(&self.scratch, n);
                for (k, m) in mean.chunks_exact(a).enumerate() {
                    let env = start + k;
                    let h = &h[k * latent..(k + 1) * latent];
                    let noise = &self.noise[..];
                    let raw = &mut raw_actions_out[env * a..(env + 1) * a];
                    let mut lp = 0.0;
                    for j in 0..a {
                        let (mut x, mut var) = (0.0f64, GSDE_EPS);
                        for (i, &hi) in h.iter().enumerate() {
                            let hi = hi as f64;
                            if !deterministic {
                                x += hi * noise[(env * latent + i) * a + j];
                            }
                            var += hi * hi * self.std[i * a + j] * self.std[i * a + j];
                        }
                        raw[j] = (m[j] as f64 + x) as f32;
                        let d = raw[j] as f64 - m[j] as f64;
                        lp += -0.5 * d * d / var - 0.5 * var.ln() - HALF_LN_2PI;
                        actions_out[env * a + j] = (raw[j] as f64).clamp(self.low[j], self.high[j]);
                    }
                    log_probs_out[env] = lp as f32;
                }
                continue;
            }
            for (k, m) in mean.chunks_exact(a).enumerate() {
                let env = start + k;
                let raw = &mut raw_actions_out[env * a..(env + 1) * a];
                let clipped = &mut actions_out[env * a..(env + 1) * a];
                for j in 0..a {
                    raw[j] = if deterministic {
                        m[j]
                    } else {
                        let eps: f64 = rng.sample(StandardNormal);
                        (m[j] as f64 + self.std[j] * eps) as f32
                    };
                    clipped[j] = (raw[j] as f64).clamp(self.low[j], self.high[j]);
                }
                log_probs_out[env] = log_prob(m, &self.log_std, raw) as f32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mlrl_shared::seeding::{rng, Purpose};

    const INF: f64 = f64::INFINITY;

    /// Obs 3 → hidden 4 → action 2, zero weights: the mean is the last bias.
    fn constant_policy(
        mean: [f32; 2],
        log_std: [f32; 2],
        low: [f64; 2],
        high: [f64; 2],
    ) -> GaussianPolicy {
        let mut p = GaussianPolicy::new(3, &[4], Activation::Tanh, &low, &high, 64);
        let mut flat = vec![0.0; p.num_params()];
        let n = p.mlp().num_params();
        flat[n - 2..n].copy_from_slice(&mean);
        flat[n..n + 2].copy_from_slice(&log_std);
        flat[n + 2 + 3..].fill(1.0); // obs_var
        p.load_flat(&flat).unwrap();
        p
    }

    /// A random 24 → 64 → 64 → 6 policy with a random normaliser.
    fn random_policy(max_batch: usize) -> GaussianPolicy {
        let mut p = GaussianPolicy::new(
            24,
            &[64, 64],
            Activation::Tanh,
            &[-1.0; 6],
            &[1.0; 6],
            max_batch,
        );
        let mut r = rng(11, Purpose::Actions(0));
        let mut mlp = p.mlp().clone();
        mlp.init_uniform(&mut r);
        let mut flat = mlp.params().to_vec();
        flat.extend((0..6).map(|_| r.gen_range(-1.5..0.0f32)));
        flat.extend((0..24).map(|_| r.gen_range(-1.0..1.0f32)));
        flat.extend((0..24).map(|_| r.gen_range(0.1..3.0f32)));
        p.load_flat(&flat).unwrap();
        p
    }

    fn random_obs(e: usize, d: usize) -> Vec<f64> {
        let mut r = rng(12, Purpose::EnvInit(0));
        (0..e * d).map(|_| r.gen_range(-3.0..3.0)).collect()
    }

    /// `act` into fresh buffers: (clipped, raw, log-probs).
    fn act(
        p: &mut GaussianPolicy,
        obs: &[f64],
        r: &mut Rng,
        deterministic: bool,
    ) -> (Vec<f64>, Vec<f32>, Vec<f32>) {
        let e = obs.len() / p.obs_dim();
        let (mut a, mut raw, mut lp) = (
            vec![0.0; e * p.action_dim()],
            vec![0.0; e * p.action_dim()],
            vec![0.0; e],
        );
        p.act(obs, r, deterministic, &mut a, &mut raw, &mut lp);
        (a, raw, lp)
    }

    #[test]
    fn log_prob_matches_a_2d_gaussian_by_hand() {
        // mean (0.5, -1), std (1, 0.5), a = (1.5, -1.25): z = (1, -0.5), so
        // log p = -(1 + 0.25)/2 - (ln 1 + ln 0.5) - ln 2π = -0.625 + ln 2 - ln 2π.
        let (mean, log_std, a) = ([0.5, -1.0], [0.0, 0.5f32.ln()], [1.5, -1.25]);
        let by_hand = -0.625 + std::f64::consts::LN_2 - (2.0 * std::f64::consts::PI).ln();
        assert!((log_prob(&mean, &log_std, &a) - by_hand).abs() < 1e-7);
        // The same as the product of the two densities.
        let density = |x: f64, m: f64, s: f64| {
            (-0.5 * ((x - m) / s).powi(2)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())
        };
        let product = density(1.5, 0.5, 1.0) * density(-1.25, -1.0, 0.5);
        assert!((log_prob(&mean, &log_std, &a) - product.ln()).abs() < 1e-7);
    }

    #[test]
    fn samples_have_the_policys_mean_and_std() {
        let (mean, std) = ([0.3f32, -0.7], [0.5f32, 2.0]);
        let mut p = constant_policy(mean, [std[0].ln(), std[1].ln()], [-INF; 2], [INF; 2]);
        let obs = random_obs(100, 3);
        let mut r = rng(0, Purpose::Actions(0));
        let mut samples = [Vec::new(), Vec::new()];
        for _ in 0..200 {
            let (clipped, raw, lp) = act(&mut p, &obs, &mut r, false);
            assert_eq!(clipped, raw.iter().map(|&x| x as f64).collect::<Vec<_>>());
            for (a, l) in raw.chunks_exact(2).zip(&lp) {
                assert_eq!(*l, log_prob(&mean, p.log_std(), a) as f32);
                samples[0].push(a[0] as f64);
                samples[1].push(a[1] as f64);
            }
        }
        for j in 0..2 {
            let n = samples[j].len() as f64;
            assert_eq!(n, 20_000.0);
            let m = samples[j].iter().sum::<f64>() / n;
            let sd = (samples[j].iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            let (target_m, target_sd) = (mean[j] as f64, std[j] as f64);
            assert!(
                (m - target_m).abs() < 3.0 * target_sd / n.sqrt(),
                "dim {j}: mean {m}"
            );
            assert!(
                (sd - target_sd).abs() < 3.0 * target_sd / (2.0 * n).sqrt(),
                "dim {j}: std {sd}"
            );
        }
    }

    #[test]
    fn deterministic_mode_returns_the_mean_and_draws_nothing() {
        let mut p = random_policy(64);
        let obs = random_obs(5, 24);
        let mut norm = vec![0.0; obs.len()];
        p.normalize(&obs, &mut norm);
        let mean = p.mlp().forward_reference(&norm, 5);
        let mut r = rng(0, Purpose::Actions(0));
        let (clipped, raw, lp) = act(&mut p, &obs, &mut r, true);
        let peak = -p.log_std().iter().map(|&s| s as f64).sum::<f64>() - 6.0 * HALF_LN_2PI;
        for (k, (&got, want)) in raw.iter().zip(&mean).enumerate() {
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
            assert_eq!(clipped[k], (got as f64).clamp(-1.0, 1.0));
        }
        assert!(lp.iter().all(|&l| (l as f64 - peak).abs() < 1e-5));
        assert_eq!(r.gen::<u64>(), rng(0, Purpose::Actions(0)).gen::<u64>());
    }

    #[test]
    fn actions_are_clipped_to_the_bounds_and_log_probs_use_the_raw_sample() {
        let log_std = [0.1f32.ln(); 2];
        let mut p = constant_policy([5.0, -5.0], log_std, [-1.0, 0.0], [1.0, 0.5]);
        let mut r = rng(1, Purpose::Actions(0));
        let (clipped, raw, lp) = act(&mut p, &random_obs(8, 3), &mut r, false);
        for ((c, a), l) in clipped.chunks_exact(2).zip(raw.chunks_exact(2)).zip(&lp) {
            assert_eq!(c, [1.0, 0.0]);
            assert!(
                (a[0] - 5.0).abs() < 1.0 && (a[1] + 5.0).abs() < 1.0,
                "{a:?}"
            );
            assert_eq!(*l, log_prob(&[5.0, -5.0], &log_std, a) as f32);
        }
        // Unbounded on one side only.
        let mut p = constant_policy([5.0, -5.0], log_std, [-INF, -1.0], [1.0, INF]);
        let (clipped, raw, _) = act(&mut p, &random_obs(8, 3), &mut r, false);
        for (c, a) in clipped.chunks_exact(2).zip(raw.chunks_exact(2)) {
            assert_eq!(c, [1.0, -1.0]);
            assert!(a[0] > 1.0 && a[1] < -1.0);
        }
    }

    #[test]
    fn same_seed_same_actions_whatever_the_chunking() {
        let obs = random_obs(10, 24);
        let run = |max_batch, seed, purpose| {
            act(
                &mut random_policy(max_batch),
                &obs,
                &mut rng(seed, purpose),
                false,
            )
        };
        let a = run(16, 3, Purpose::Actions(0));
        assert_eq!(a, run(16, 3, Purpose::Actions(0)));
        assert_eq!(
            a,
            run(4, 3, Purpose::Actions(0)),
            "chunks of 4 and one chunk of 10 agree"
        );
        assert_ne!(a.1, run(16, 4, Purpose::Actions(0)).1);
        assert_ne!(a.1, run(16, 3, Purpose::Actions(1)).1);
    }

    #[test]
    fn observations_are_normalised_and_clipped_like_vecnormalize() {
        // Obs 2 → action 2 through the identity: the mean action is the normalised obs.
        let mut p = GaussianPolicy::new(2, &[], Activation::Relu, &[-INF; 2], &[INF; 2], 8);
        let flat = [
            1.0, 0.0, 0.0, 1.0, 0.0, 0.0, /* log_std */ 0.0, 0.0, /* mean */ 1.0, -2.0,
            /* var */ 4.0, 0.0,
        ];
        p.load_flat(&flat).unwrap();
        let obs = [3.0, -2.0, 100.0, -1.0, -100.0, -3.0, 1.5, -2.0 + 2e-4];
        let (_, raw, _) = act(&mut p, &obs, &mut rng(0, Purpose::Actions(0)), true);
        let z = |x: f64, m: f64, v: f64| ((x - m) / (v + 1e-8).sqrt()).clamp(-10.0, 10.0) as f32;
        let want = [
            z(3.0, 1.0, 4.0),
            0.0,
            10.0,
            10.0,
            -10.0,
            -10.0,
            z(1.5, 1.0, 4.0),
            z(-2.0 + 2e-4, -2.0, 0.0),
        ];
        assert_eq!(raw, want);
        assert_eq!(want[7], 2.0);
        let mut norm = [0.0; 8];
        p.normalize(&obs, &mut norm);
        assert_eq!(norm, want);
    }

    #[test]
    fn flat_layout_round_trips_and_bad_vectors_change_nothing() {
        let mut p = random_policy(4);
        let flat = p.flat_params();
        assert_eq!(flat.len(), p.mlp().num_params() + 6 + 2 * 24);
        assert_eq!(flat.len(), p.num_params());
        let mut q = GaussianPolicy::new(24, &[64, 64], Activation::Tanh, &[-1.0; 6], &[1.0; 6], 4);
        q.load_flat(&flat).unwrap();
        assert_eq!(q.flat_params(), flat);
        let n = p.mlp().num_params();
        let bad = |i: usize, v: f32| {
            let mut f = flat.clone();
            f[i] = v;
            f
        };
        let short = format!("has {} parameters, got {}", flat.len(), flat.len() - 1);
        let cases = [
            (flat[..flat.len() - 1].to_vec(), short.as_str()),
            (bad(3, f32::NAN), "layer 0 weight [0, 3]) is NaN"),
            (bad(n + 5, f32::INFINITY), "log_std[5] is inf"),
            (bad(n + 6, f32::NEG_INFINITY), "obs_mean[0] is -inf"),
            (bad(n + 6 + 24 + 2, f32::NAN), "obs_var[2] is NaN"),
            (bad(n + 6 + 24 + 3, -0.5), "obs_var[3] is negative"),
        ];
        for (f, message) in cases {
            let err = p.load_flat(&f).unwrap_err();
            assert!(err.contains(message), "{err}");
            assert_eq!(p.flat_params(), flat);
        }
    }
}
