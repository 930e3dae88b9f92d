//! Streaming first and second moments of k-dimensional vectors: count, mean
//! and the full co-moment matrix `M2 = Σ (x − mean)(x − mean)ᵀ`.
//!
//! For: the per-class (s, a) statistics of RbRL-KL, which grow as ratings
//! arrive and are saved with a run. Rows go in one at a time (Welford), a
//! batch at a time (two-pass, then merged), or whole accumulators merge
//! (Chan, Golub & LeVeque's parallel update) — all three agree to rounding.
//! Not for: the Gaussian and its ridge ([`super::gaussian`]); diagonal
//! running statistics ([`super::running`]).
//!
//! Every update keeps `M2` exactly symmetric (both triangles get the same
//! products) and rejects NaN and infinity before it changes anything.

use super::{check_finite, check_len, StatsError};
use serde::{Deserialize, Serialize};

/// Count, mean (length k) and co-moment matrix `M2` (k×k row-major) of the
/// vectors pushed so far. Empty: count 0, mean and `M2` zero.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "MomentsData")]
pub struct Moments {
    dim: usize,
    count: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

/// The saved form, checked on loading (lengths, finiteness, emptiness).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MomentsData {
    dim: usize,
    count: u64,
    mean: Vec<f64>,
    m2: Vec<f64>,
}

impl TryFrom<MomentsData> for Moments {
    type Error = StatsError;

    fn try_from(d: MomentsData) -> Result<Self, StatsError> {
        check_len("moments mean", d.dim, d.mean.len())?;
        check_len("moments m2", d.dim * d.dim, d.m2.len())?;
        check_finite("moments mean", &d.mean)?;
        check_finite("moments m2", &d.m2)?;
        let k = d.dim;
        for i in 0..k {
            if d.m2[i * k + i] < 0.0 {
                return Err(StatsError::Negative {
                    what: "moments m2 diagonal",
                    index: i * k + i,
                });
            }
            for j in 0..i {
                if d.m2[i * k + j] != d.m2[j * k + i] {
                    return Err(StatsError::NotSymmetric { row: i, col: j });
                }
            }
        }
        if d.count == 0 && (d.mean.iter().chain(&d.m2).any(|&v| v != 0.0)) {
            return Err(StatsError::TooFewSamples {
                count: 0,
                needed: 1,
            });
        }
        Ok(Moments {
            dim: d.dim,
            count: d.count,
            mean: d.mean,
            m2: d.m2,
        })
    }
}

impl Moments {
    /// Empty moments of dimension `dim`.
    pub fn new(dim: usize) -> Self {
        Moments {
            dim,
            count: 0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim * dim],
        }
    }

    /// The moments of `rows` (n×dim row-major) computed at once, in two passes
    /// (mean, then centred products): the reference the streaming updates match.
    pub fn from_rows(rows: &[f64], dim: usize) -> Result<Self, StatsError> {
        let n = check_rows(rows, dim)?;
        let mut m = Moments::new(dim);
        if n == 0 {
            return Ok(m);
        }
        for row in rows.chunks_exact(dim) {
            for (s, &x) in m.mean.iter_mut().zip(row) {
                *s += x;
            }
        }
        for s in &mut m.mean {
            *s /= n as f64;
        }
        let mut d = vec![0.0; dim];
        for row in rows.chunks_exact(dim) {
            for j in 0..dim {
                d[j] = row[j] - m.mean[j];
            }
            add_outer(&mut m.m2, &d, 1.0);
        }
        m.count = n as u64;
        Ok(m)
    }

    /// The dimension k.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// How many vectors went in.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// The mean (length k; zero when empty).
    pub fn mean(&self) -> &[f64] {
        &self.mean
    }

    /// The co-moment matrix `M2` (k×k row-major; zero when empty).
    pub fn m2(&self) -> &[f64] {
        &self.m2
    }

    /// Adds one vector `x` (length k), Welford's update:
    /// `δ = x − mean`, `mean += δ/n`, `M2 += δδᵀ·(n−1)/n`.
    pub fn push(&mut self, x: &[f64]) -> Result<(), StatsError> {
        check_len("vector", self.dim, x.len())?;
        check_finite("vector", x)?;
        self.count += 1;
        let n = self.count as f64;
        let delta: Vec<f64> = x.iter().zip(&self.mean).map(|(x, m)| x - m).collect();
        for (m, d) in self.mean.iter_mut().zip(&delta) {
            *m += d / n;
        }
        add_outer(&mut self.m2, &delta, (n - 1.0) / n);
        Ok(())
    }

    /// Adds the rows of `rows` (n×k row-major): their two-pass moments, merged.
    /// Nothing changes if any value is NaN or infinite.
    pub fn push_batch(&mut self, rows: &[f64]) -> Result<(), StatsError> {
        let batch = Moments::from_rows(rows, self.dim)?;
        self.merge(&batch)
    }

    /// Merges `other` in (Chan et al.): with `δ = mean_b − mean_a`, `n = n_a + n_b`,
    /// `mean = mean_a + δ·n_b/n` and `M2 = M2_a + M2_b + δδᵀ·n_a·n_b/n`.
    pub fn merge(&mut self, other: &Moments) -> Result<(), StatsError> {
        check_len("merged moments", self.dim, other.dim)?;
        if other.count == 0 {
            return Ok(());
        }
        if self.count == 0 {
            *self = other.clone();
            return Ok(());
        }
        let (na, nb) = (self.count as f64, other.count as f64);
        let n = na + nb;
        let delta: Vec<f64> = other
            .mean
            .iter()
            .zip(&self.mean)
            .map(|(b, a)| b - a)
            .collect();
        for (m, d) in self.mean.iter_mut().zip(&delta) {
            *m += d * (nb / n);
        }
        for (a, b) in self.m2.iter_mut().zip(&other.m2) {
            *a += b;
        }
        add_outer(&mut self.m2, &delta, na * nb / n);
        self.count += other.count;
        Ok(())
    }

    /// The covariance `M2 / (count − ddof)` (k×k row-major): `ddof = 1` is the
    /// unbiased sample covariance, `0` the population one. Needs `count > ddof`.
    pub fn covariance(&self, ddof: u64) -> Result<Vec<f64>, StatsError> {
        if self.count <= ddof {
            return Err(StatsError::TooFewSamples {
                count: self.count,
                needed: ddof + 1,
            });
        }
        let denom = (self.count - ddof) as f64;
        Ok(self.m2.iter().map(|v| v / denom).collect())
    }
}

/// `m2 += w·ddᵀ`; `(d_i·d_j)·w` is the same product in both triangles.
fn add_outer(m2: &mut [f64], d: &[f64], w: f64) {
    let k = d.len();
    for i in 0..k {
        for j in 0..k {
            m2[i * k + j] += d[i] * d[j] * w;
        }
    }
}

/// The number of rows in `rows` (n×dim), after checking length and finiteness.
pub(crate) fn check_rows(rows: &[f64], dim: usize) -> Result<usize, StatsError> {
    if dim == 0 || !rows.len().is_multiple_of(dim) {
        return Err(StatsError::RaggedBatch {
            dim,
            len: rows.len(),
        });
    }
    check_finite("batch of rows", rows)?;
    Ok(rows.len() / dim)
}

#[cfg(test)]
mod tests;
