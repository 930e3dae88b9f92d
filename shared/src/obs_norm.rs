//! The observation normaliser's arithmetic, Stable-Baselines3's
//! `VecNormalize`: `clip((obs − mean) / √(var + 1e-8), ±10)`.
//!
//! One copy for every process that normalises: the actors (what the policy
//! acts on), the learner (the rollout PPO trains on — the same numbers as
//! the actors', bit for bit, since both compute in f64 from the raw f64
//! observation and the published f32 statistics), the reward model (its
//! inputs, in f32) and RbRL-KL's class Gaussians (their scale). The running
//! statistics themselves are the learner's (`mlrl_learner::stats::running`).

/// `VecNormalize`'s epsilon under the square root.
pub const EPS: f64 = 1e-8;
/// `VecNormalize`'s `clip_obs`: normalised observations are clipped to ±this.
pub const CLIP: f64 = 10.0;
/// The variance published when normalisation is off (`ppo.normalize_obs =
/// false`): with mean 0 it makes the normaliser the identity.
pub const IDENTITY_VAR: f64 = 1.0 - EPS;

/// The standard deviation the normaliser divides by: `√(var + 1e-8)`.
pub fn std(var: f64) -> f64 {
    (var + EPS).sqrt()
}

/// `clip((obs − mean) / std, ±CLIP)` of `obs` (rows of `mean.len()`) into
/// `out`, computed in f64.
pub fn normalise(mean: &[f32], std: &[f64], obs: &[f64], out: &mut [f32]) {
    let d = mean.len();
    debug_assert_eq!(std.len(), d);
    for (o, y) in obs.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        for j in 0..d {
            let z = (o[j] - mean[j] as f64) / std[j];
            y[j] = z.clamp(-CLIP, CLIP) as f32;
        }
    }
}

/// The same for one row in f32 (the reward model's inputs), appended to `out`.
pub fn normalise_f32(mean: &[f32], std: &[f32], obs: &[f32], out: &mut Vec<f32>) {
    let clip = CLIP as f32;
    out.extend(
        obs.iter()
            .zip(mean.iter().zip(std))
            .map(|(&v, (&m, &s))| ((v - m) / s).clamp(-clip, clip)),
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalises_and_clips_like_vecnormalize() {
        let mean = [1.0f32, -2.0];
        let std = [std(4.0), std(0.0)];
        let obs = [3.0, -2.0, 1.0, 1.0];
        let mut out = [0.0f32; 4];
        normalise(&mean, &std, &obs, &mut out);
        assert!(
            (out[0] - 1.0).abs() < 1e-6,
            "(3 − 1) / 2 = 1, got {}",
            out[0]
        );
        assert_eq!(out[1], 0.0);
        assert_eq!(out[2], 0.0);
        assert_eq!(out[3], CLIP as f32, "3 / 1e-4 clipped to 10");
        let mut row = Vec::new();
        normalise_f32(&mean, &[2.0, 1.0], &[3.0, -40.0], &mut row);
        assert_eq!(row, vec![1.0, -10.0]);
    }
}
