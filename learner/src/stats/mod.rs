//! The f64 statistics of RbRL-KL and of the observation normaliser.
//!
//! For: the per-class state-action Gaussians `Dᵢ` of the KL push-away
//! (`docs/paper.md` §1.1, §1.4) — streaming moments over the (s, a) rows of rating class i
//! ([`moments`]), each class's Gaussian with a ridge that keeps it positive
//! definite however degenerate its rows, and the closed-form Gaussian KL
//! ([`gaussian`]) on faer's
//! dense linear algebra ([`linalg`]) — and SB3's `RunningMeanStd` for the
//! observation normaliser ([`running`]).
//!
//! Not for: the policy side `Dπ` with gradients (computed on the minibatch
//! in libtorch, `kl/policy.rs`, with the same ridge), nor the bound on the
//! push (`kl/`).
//!
//! Shapes: a vector of dimension k is a `&[f64]` of length k; a matrix is a
//! k×k row-major `&[f64]`/`Vec<f64>` of length k·k; a batch of n rows is an
//! n×k row-major `&[f64]` of length n·k.

pub mod gaussian;
pub mod linalg;
pub mod moments;
pub mod running;

pub use gaussian::{kl, Gaussian};
pub use linalg::Cholesky;
pub use moments::Moments;
pub use running::RunningMeanVar;

/// Why a statistic could not be computed or taken in.
#[derive(Clone, Debug, PartialEq)]
pub enum StatsError {
    /// A NaN or infinity in the input or the result: `what` names the
    /// quantity, `index` the flat position of the first bad value.
    NonFinite { what: &'static str, index: usize },
    /// A vector, matrix or batch of the wrong length.
    Dimension {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// A batch whose length `len` is not a multiple of the dimension `dim`
    /// (or whose dimension is 0).
    RaggedBatch { dim: usize, len: usize },
    /// Cholesky met a pivot at or below its tolerance: the matrix is not
    /// (numerically) positive definite.
    NotPositiveDefinite { pivot: usize, value: f64 },
    /// A matrix that should be symmetric is not: `(row, col)` differ.
    NotSymmetric { row: usize, col: usize },
    /// Fewer samples than the statistic needs.
    TooFewSamples { count: u64, needed: u64 },
    /// A variance or count that must not be negative.
    Negative { what: &'static str, index: usize },
}

impl std::fmt::Display for StatsError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StatsError::NonFinite { what, index } => {
                write!(
                    f,
                    "{what}: non-finite value (NaN or infinity) at index {index}"
                )
            }
            StatsError::Dimension {
                what,
                expected,
                got,
            } => write!(f, "{what}: length {got}, expected {expected}"),
            StatsError::RaggedBatch { dim, len } => write!(
                f,
                "batch of rows: length {len} is not a multiple of the dimension {dim}"
            ),
            StatsError::NotPositiveDefinite { pivot, value } => write!(
                f,
                "matrix is not positive definite: Cholesky pivot {pivot} is {value:e}"
            ),
            StatsError::NotSymmetric { row, col } => {
                write!(
                    f,
                    "matrix is not symmetric: entries ({row}, {col}) and ({col}, {row}) differ"
                )
            }
            StatsError::TooFewSamples { count, needed } => {
                write!(f, "{count} samples, at least {needed} needed")
            }
            StatsError::Negative { what, index } => {
                write!(f, "{what}: negative value at index {index}")
            }
        }
    }
}

impl std::error::Error for StatsError {}

/// `Err(NonFinite)` naming the first NaN or infinity in `values`.
pub(crate) fn check_finite(what: &'static str, values: &[f64]) -> Result<(), StatsError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(StatsError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// `Err(Dimension)` unless `got == expected`.
pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), StatsError> {
    if got == expected {
        Ok(())
    } else {
        Err(StatsError::Dimension {
            what,
            expected,
            got,
        })
    }
}

/// Deterministic test data: the seeding rule's generator and Box–Muller normals.
#[cfg(test)]
pub(crate) mod testdata {
    use mlrl_shared::seeding::{rng, Purpose, Rng};
    use rand::Rng as _;

    /// The generator for test data with this seed.
    pub fn gen(seed: u64) -> Rng {
        rng(seed, Purpose::Actions(0))
    }

    /// One standard normal draw (Box–Muller, cosine branch).
    pub fn normal(r: &mut Rng) -> f64 {
        let u1: f64 = 1.0 - r.gen::<f64>(); // (0, 1]
        let u2: f64 = r.gen::<f64>();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// n rows of dimension k, row-major: column j is `offset[j] + scale[j]·z`
    /// plus `mix` times column 0 (so the columns correlate).
    pub fn rows(r: &mut Rng, n: usize, k: usize, mix: f64) -> Vec<f64> {
        let mut out = Vec::with_capacity(n * k);
        for _ in 0..n {
            let z0 = normal(r);
            for j in 0..k {
                let (offset, scale) = (j as f64 - 2.0, 0.5 + 0.3 * j as f64);
                let z = if j == 0 { z0 } else { normal(r) + mix * z0 };
                out.push(offset + scale * z);
            }
        }
        out
    }
}
