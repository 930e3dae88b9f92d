//! PEBBLE's unsupervised pre-training reward: state entropy by k-nearest
//! neighbours, r = ln(1 + ‖s − s_kNN‖), divided by a running std.
//!
//! For: the reward PPO trains on before the first rating query
//! (`rating.pretrain_steps`, `reward.pretrain_entropy`).
//!
//! PEBBLE (Lee et al. 2021) measures each sampled state's distance to its
//! k-th nearest neighbour among the observations in its replay buffer. PPO
//! has no replay buffer, so here the neighbours are the observations of the
//! current rollout batch itself (16000 rows at walker's 32 × 500): a state is
//! rewarded for being far from what the current policy visits, which is the
//! same particle estimate of the state distribution's entropy, renewed every
//! rollout. As in PEBBLE's `kthvalue(k + 1)`, the point itself counts as the
//! nearest (distance 0), so the k-th neighbour is the (k+1)-th smallest
//! distance; a batch of at most k rows uses its farthest point.
//!
//! The distances are computed as ‖a‖² + ‖b‖² − 2a·b in f32 through libtorch's
//! matrix product, in chunks of rows, after centring the batch (which keeps
//! the cancellation small), then `topk`. [`knn_distances_exact`] is the
//! plain f64 loop it is tested against.
//!
//! Normalisation follows PEBBLE's `TorchRunningMeanStd` (mean 0, variance 1,
//! count 1e-4 to start; each batch's mean and variance merged in): the
//! reward is r / std, with std over all rewards so far.

use tch::{Kind, Tensor};

/// Rows of the distance matrix per chunk (× batch rows × 4 bytes).
const CHUNK: usize = 1024;

/// The running moments of the rewards, as PEBBLE's `TorchRunningMeanStd`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StateEntropy {
    k: usize,
    mean: f64,
    var: f64,
    count: f64,
}

impl StateEntropy {
    /// k ≥ 1: which neighbour.
    pub fn new(k: usize) -> StateEntropy {
        assert!(k >= 1, "kNN with k = 0");
        StateEntropy {
            k,
            mean: 0.0,
            var: 1.0,
            count: 1e-4,
        }
    }

    /// The normalised reward of each of `rows` observations (`obs` row-major,
    /// `rows × dim`); updates the running std with this batch first.
    pub fn reward(&mut self, obs: &[f32], rows: usize, dim: usize) -> Vec<f32> {
        let r: Vec<f64> = knn_distances(obs, rows, dim, self.k)
            .iter()
            .map(|&d| (d as f64).ln_1p())
            .collect();
        self.update(&r);
        let std = self.std();
        r.iter().map(|&v| (v / std) as f32).collect()
    }

    /// The running standard deviation the rewards are divided by.
    pub fn std(&self) -> f64 {
        self.var.sqrt()
    }

    fn update(&mut self, batch: &[f64]) {
        if batch.is_empty() {
            return;
        }
        let n = batch.len() as f64;
        let mean = batch.iter().sum::<f64>() / n;
        let var = batch.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
        let delta = mean - self.mean;
        let total = self.count + n;
        let m2 = self.var * self.count + var * n + delta * delta * self.count * n / total;
        self.mean += delta * n / total;
        self.var = m2 / total;
        self.count = total;
    }
}

/// Each row's distance to its k-th nearest other row (see the module doc).
pub fn knn_distances(obs: &[f32], rows: usize, dim: usize, k: usize) -> Vec<f32> {
    assert_eq!(obs.len(), rows * dim, "observation rows");
    if rows <= 1 || dim == 0 {
        return vec![0.0; rows];
    }
    let kth = (k + 1).min(rows) as i64;
    tch::no_grad(|| {
        let x = Tensor::from_slice(obs).view([rows as i64, dim as i64]);
        let x = &x - x.mean_dim(0i64, true, Kind::Float);
        let sq = (&x * &x).sum_dim_intlist(1i64, false, Kind::Float);
        let xt_m2 = (x.transpose(0, 1) * -2.0).contiguous();
        let mut out = Vec::with_capacity(rows);
        for start in (0..rows).step_by(CHUNK) {
            let len = CHUNK.min(rows - start) as i64;
            let xc = x.narrow(0, start as i64, len);
            let sqc = sq.narrow(0, start as i64, len).view([-1, 1]);
            // ‖a‖² + ‖b‖² − 2 a·b, as one fused addmm.
            let d2 = (sq.view([1, -1]) + sqc).addmm_(&xc, &xt_m2);
            // The kth smallest: the largest of the kth smallest (topk is
            // several times faster than kthvalue here).
            let (v, _) = d2.topk(kth, 1, false, false);
            let (v, _) = v.max_dim(1, false);
            out.extend(Vec::<f32>::try_from(v.clamp_min(0.0).sqrt()).expect("f32"));
        }
        out
    })
}

/// [`knn_distances`] by a plain loop in f64: the reference.
pub fn knn_distances_exact(obs: &[f32], rows: usize, dim: usize, k: usize) -> Vec<f64> {
    let row = |i: usize| &obs[i * dim..(i + 1) * dim];
    (0..rows)
        .map(|i| {
            let mut d: Vec<f64> = (0..rows)
                .map(|j| {
                    row(i)
                        .iter()
                        .zip(row(j))
                        .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
                        .sum::<f64>()
                })
                .collect();
            d.sort_by(f64::total_cmp);
            d[k.min(rows - 1)].sqrt()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use mlrl_shared::seeding::{rng, Purpose};
    use rand::Rng as _;

    #[test]
    fn knn_distance_of_a_hand_computed_case() {
        // Points on a line at 0, 1, 3, 7 (2-D, second coordinate 0).
        let obs = [0.0, 0.0, 1.0, 0.0, 3.0, 0.0, 7.0, 0.0];
        // k = 1: nearest other point; k = 2: second nearest.
        assert_eq!(knn_distances_exact(&obs, 4, 2, 1), [1.0, 1.0, 2.0, 4.0]);
        assert_eq!(knn_distances_exact(&obs, 4, 2, 2), [3.0, 2.0, 3.0, 6.0]);
        for (k, want) in [(1, [1.0, 1.0, 2.0, 4.0]), (2, [3.0, 2.0, 3.0, 6.0])] {
            let got = knn_distances(&obs, 4, 2, k);
            for (g, w) in got.iter().zip(want) {
                assert!((*g as f64 - w).abs() < 1e-5, "k {k}: {got:?}");
            }
        }
        // k beyond the batch: the farthest point.
        assert!((knn_distances(&obs, 4, 2, 9)[0] - 7.0).abs() < 1e-5);
        assert_eq!(knn_distances(&obs[..2], 1, 2, 3), [0.0]);
    }

    #[test]
    fn chunked_matrix_distances_match_the_plain_loop() {
        let mut r = rng(3, Purpose::Queries);
        let (rows, dim) = (1500, 7); // more than one chunk
        let obs: Vec<f32> = (0..rows * dim)
            .map(|_| 5.0 + r.gen_range(-1.0..1.0))
            .collect();
        let fast = knn_distances(&obs, rows, dim, 5);
        let exact = knn_distances_exact(&obs, rows, dim, 5);
        for (f, e) in fast.iter().zip(&exact) {
            assert!((*f as f64 - e).abs() < 1e-4, "{f} vs {e}");
        }
    }

    #[test]
    fn an_isolated_point_earns_more_than_a_clustered_one_and_std_normalises() {
        // A tight cluster of 9 points around the origin and one far away.
        let mut obs = Vec::new();
        for i in 0..9 {
            obs.extend([0.01 * i as f32, 0.02 * (i % 3) as f32]);
        }
        obs.extend([10.0, 10.0]);
        let mut ent = StateEntropy::new(3);
        let r = ent.reward(&obs, 10, 2);
        assert!(r[9] > 10.0 * r[0], "{r:?}");
        // One batch: running var = (count₀·1 + n·var + δ²·count₀·n/total)/total.
        let raw: Vec<f64> = knn_distances(&obs, 10, 2, 3)
            .iter()
            .map(|&d| (d as f64).ln_1p())
            .collect();
        let mean = raw.iter().sum::<f64>() / 10.0;
        let var = raw.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 10.0;
        let total = 10.0 + 1e-4;
        let want = ((1e-4 + 10.0 * var + mean * mean * 1e-4 * 10.0 / total) / total).sqrt();
        assert!((ent.std() - want).abs() < 1e-12);
        assert!((r[9] as f64 - raw[9] / want).abs() < 1e-5);
    }
}
