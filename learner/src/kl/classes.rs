//! The class side of the KL term: per rating class, the f64 moments of the
//! per-step `(s, a)` rows of every segment rated in that class (the paper's
//! buffer Rᵢ, kept as sufficient statistics), and the class Gaussians `Dᵢ`
//! built from them for the loss.
//!
//! **Raw storage, standardised Gaussians.** Rows go in raw: the environment's
//! observation and the sampled (unclipped) action, as the chunks carry them.
//! When the loss needs the Gaussians, the observation part is standardised with
//! the learner's *current* observation normaliser, `z = (s − m)/√(v + 1e-8)`
//! (the actors' formula; their ±10 clip is not applied, since moments cannot
//! be clipped), actions stay as they are — the policy side uses the same
//! space, the minibatch's normalised observations and raw actions. The
//! affine map is applied to the moments exactly (`μ' = D⁻¹(μ − m)`,
//! `M2' = D⁻¹ M2 D⁻¹`), so a change of normaliser needs no rows.
//!
//! **The ridge lives in that standardised space:** `Σᵢ = M2'/(n − 1) + ridge·I`.
//! KL is invariant under a common invertible affine map, the ridge is not:
//! in standardised units a ridge of 1e-3 is a thousandth of an observation's
//! running variance in every direction, whatever the task's raw scales.
//!
//! **Presence.** A class is present (it has a term) once it holds at least
//! `k + 1` rows, k = O + A: with fewer, its sample covariance is singular and
//! `Dᵢ` would be shaped by the ridge alone in the missing directions, so that
//! `−ln det Σᵢ` and not the policy decides its KL. A 50-step segment is
//! enough for every task but quadruped (k = 90), which needs two.
//!
//! **Laziness.** Each class has a version, bumped by every segment; a class's
//! Gaussian (covariance, Cholesky factor through faer, log-determinant) and
//! the stacked libtorch tensors are rebuilt only when its version, the
//! normaliser or the ridge changed since the last build.

use crate::stats::{Gaussian, Moments};
use anyhow::{bail, ensure, Context, Result};
use serde::{Deserialize, Serialize};
use tch::{Kind, Tensor};

/// Per rating class, the moments of concat(obs, action) rows; checkpointable.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassStats {
    obs_dim: usize,
    act_dim: usize,
    classes: Vec<Moments>,
    /// Bumped by each segment added to the class; keys the cache.
    versions: Vec<u64>,
    #[serde(skip)]
    cache: Cache,
}

/// What the last [`ClassStats::gaussians`] built, and from what.
#[derive(Debug, Default)]
struct Cache {
    /// Per class: the version it was built from and its Gaussian (None: absent).
    per_class: Vec<Option<(u64, Option<Gaussian>)>>,
    /// The normaliser mean, variance and ridge it was built with.
    key: Option<(Vec<f64>, Vec<f64>, f64)>,
    /// The stacked tensors and the `upto` they were stacked for.
    stacked: Option<(usize, ClassGaussians)>,
}

/// The present non-top classes' Gaussians in the standardised space, stacked
/// for libtorch (Kind::Double, CPU): C present classes of dimension k.
#[derive(Debug)]
pub struct ClassGaussians {
    /// The class index of each stacked row, ascending.
    pub present: Vec<usize>,
    /// Means, [C, k].
    pub mean: Tensor,
    /// Lower Cholesky factors of the covariances, [C, k, k].
    pub chol: Tensor,
    /// `ln det Σᵢ`, [C].
    pub log_det: Tensor,
    /// The f64 Gaussians themselves, in the order of `present`.
    pub gaussians: Vec<Gaussian>,
}

impl ClassGaussians {
    fn shallow_clone(&self) -> Self {
        ClassGaussians {
            present: self.present.clone(),
            mean: self.mean.shallow_clone(),
            chol: self.chol.shallow_clone(),
            log_det: self.log_det.shallow_clone(),
            gaussians: self.gaussians.clone(),
        }
    }
}

impl ClassStats {
    /// Empty statistics for `classes` rating classes (the top one included;
    /// it gets no term) over observations of `obs_dim` and actions of `act_dim`.
    pub fn new(classes: usize, obs_dim: usize, act_dim: usize) -> Self {
        let k = obs_dim + act_dim;
        ClassStats {
            obs_dim,
            act_dim,
            classes: (0..classes).map(|_| Moments::new(k)).collect(),
            versions: vec![0; classes],
            cache: Cache::default(),
        }
    }

    /// The row dimension k = O + A.
    pub fn dim(&self) -> usize {
        self.obs_dim + self.act_dim
    }

    /// The number of rating classes.
    pub fn num_classes(&self) -> usize {
        self.classes.len()
    }

    /// The moments of class `class` (raw space).
    pub fn moments(&self, class: usize) -> &Moments {
        &self.classes[class]
    }

    /// Takes in one rated segment: `rows` is L×dim row-major, each row
    /// concat(obs, action) raw, `dim` = O + A. Its two-pass moments are merged
    /// into the class's (Chan et al.); nothing is recomputed from earlier
    /// segments. Rejects a wrong class or dimension and NaN/infinity without
    /// changing anything.
    pub fn add_segment<T: Copy + Into<f64>>(
        &mut self,
        class: usize,
        rows: &[T],
        dim: usize,
    ) -> Result<()> {
        let n = self.classes.len();
        ensure!(class < n, "rating class {class}: expected < {n}");
        ensure!(
            dim == self.dim(),
            "segment rows of dimension {dim}: expected obs {} + action {} = {}",
            self.obs_dim,
            self.act_dim,
            self.dim()
        );
        let rows: Vec<f64> = rows.iter().map(|&v| v.into()).collect();
        let seg = Moments::from_rows(&rows, dim).context("rated segment")?;
        if seg.count() == 0 {
            return Ok(());
        }
        self.classes[class].merge(&seg).context("rated segment")?;
        self.versions[class] += 1;
        Ok(())
    }

    /// [`Self::add_segment`] from a segment's separate `obs` (L×O) and
    /// `actions` (L×A), as [`crate::segments::Segment`] holds them.
    pub fn add_obs_actions(&mut self, class: usize, obs: &[f64], actions: &[f64]) -> Result<()> {
        let (o, a) = (self.obs_dim, self.act_dim);
        ensure!(
            o > 0 && obs.len().is_multiple_of(o) && a > 0 && actions.len().is_multiple_of(a),
            "segment: obs length {} / actions length {} not multiples of {o} / {a}",
            obs.len(),
            actions.len()
        );
        ensure!(
            obs.len() / o == actions.len() / a,
            "segment: {} observation rows but {} action rows",
            obs.len() / o,
            actions.len() / a
        );
        let rows: Vec<f64> = obs
            .chunks_exact(o)
            .zip(actions.chunks_exact(a))
            .flat_map(|(s, u)| s.iter().chain(u).copied())
            .collect();
        self.add_segment(class, &rows, o + a)
    }

    /// The Gaussians of the present classes among `0 .. upto` (the non-top
    /// ones: `upto = classes − 1`) in the space standardised by the
    /// normaliser `obs_mean`, `obs_var` (length O), each with covariance
    /// `M2'/(n−1) + ridge·I` (module docs). Rebuilt only for classes that
    /// changed, unless the normaliser or the ridge changed.
    pub fn gaussians(
        &mut self,
        obs_mean: &[f64],
        obs_var: &[f64],
        ridge: f64,
        upto: usize,
    ) -> Result<ClassGaussians> {
        let (o, k) = (self.obs_dim, self.dim());
        ensure!(
            obs_mean.len() == o && obs_var.len() == o,
            "normaliser of dimension {}/{}: expected {o}",
            obs_mean.len(),
            obs_var.len()
        );
        ensure!(
            obs_mean.iter().chain(obs_var).all(|v| v.is_finite())
                && obs_var.iter().all(|&v| v >= 0.0),
            "normaliser: non-finite mean or variance, or a negative variance"
        );
        ensure!(
            ridge > 0.0 && ridge.is_finite(),
            "ridge = {ridge}: expected > 0"
        );
        let upto = upto.min(self.classes.len());
        let key = (obs_mean.to_vec(), obs_var.to_vec(), ridge);
        if self.cache.key.as_ref() != Some(&key) {
            self.cache.per_class.clear();
            self.cache.key = Some(key);
            self.cache.stacked = None;
        }
        self.cache.per_class.resize(self.classes.len(), None);
        let scale: Vec<f64> = obs_var
            .iter()
            .map(|&v| mlrl_shared::obs_norm::std(v))
            .chain(std::iter::repeat_n(1.0, self.act_dim))
            .collect();
        let shift: Vec<f64> = obs_mean
            .iter()
            .copied()
            .chain(std::iter::repeat_n(0.0, self.act_dim))
            .collect();
        let mut changed = false;
        for c in 0..upto {
            let version = self.versions[c];
            if matches!(self.cache.per_class[c], Some((v, _)) if v == version) {
                continue;
            }
            let g = Gaussian::from_moments(&self.classes[c], &shift, &scale, ridge)
                .with_context(|| format!("class {c} Gaussian"))?;
            self.cache.per_class[c] = Some((version, g));
            changed = true;
        }
        let stale = !matches!(&self.cache.stacked, Some((u, _)) if *u == upto);
        if changed || stale {
            let mut present = Vec::new();
            let mut gs = Vec::new();
            for c in 0..upto {
                if let Some((_, Some(g))) = &self.cache.per_class[c] {
                    present.push(c);
                    gs.push(g.clone());
                }
            }
            self.cache.stacked = Some((upto, stack(present, gs, k)));
        }
        Ok(self.cache.stacked.as_ref().unwrap().1.shallow_clone())
    }

    /// The statistics as JSON (the cache is not saved).
    pub fn to_json(&self) -> Result<String> {
        Ok(serde_json::to_string(self)?)
    }

    /// Statistics saved by [`Self::to_json`], checked.
    pub fn from_json(s: &str) -> Result<Self> {
        let me: ClassStats = serde_json::from_str(s).context("class statistics")?;
        me.check()?;
        Ok(me)
    }

    /// The statistics as bytes (UTF-8 JSON, f64 exact).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        Ok(serde_json::to_vec(self)?)
    }

    /// Statistics saved by [`Self::to_bytes`], checked.
    pub fn from_bytes(b: &[u8]) -> Result<Self> {
        let me: ClassStats = serde_json::from_slice(b).context("class statistics")?;
        me.check()?;
        Ok(me)
    }

    fn check(&self) -> Result<()> {
        if self.versions.len() != self.classes.len() {
            bail!(
                "class statistics: {} versions for {} classes",
                self.versions.len(),
                self.classes.len()
            );
        }
        for (i, m) in self.classes.iter().enumerate() {
            ensure!(
                m.dim() == self.dim(),
                "class statistics: class {i} has dimension {}, expected {}",
                m.dim(),
                self.dim()
            );
        }
        Ok(())
    }
}

impl PartialEq for ClassStats {
    /// Equal statistics (the cache is not compared).
    fn eq(&self, other: &Self) -> bool {
        self.obs_dim == other.obs_dim
            && self.act_dim == other.act_dim
            && self.classes == other.classes
            && self.versions == other.versions
    }
}

/// Stacks the Gaussians into Double tensors.
fn stack(present: Vec<usize>, gs: Vec<Gaussian>, k: usize) -> ClassGaussians {
    let c = gs.len() as i64;
    let k64 = k as i64;
    let means: Vec<f64> = gs.iter().flat_map(|g| g.mean().iter().copied()).collect();
    let chols: Vec<f64> = gs
        .iter()
        .flat_map(|g| g.cholesky().factor().iter().copied())
        .collect();
    let log_dets: Vec<f64> = gs.iter().map(|g| g.log_det()).collect();
    ClassGaussians {
        present,
        mean: Tensor::from_slice(&means).reshape([c, k64]),
        chol: Tensor::from_slice(&chols).reshape([c, k64, k64]),
        log_det: Tensor::from_slice(&log_dets).to_kind(Kind::Double),
        gaussians: gs,
    }
}
