//! The ensemble of reward MLPs: r̂(s, a) ∈ [−1, 1] per step, trained on the
//! rated segments with the RbRL likelihood ([`super::loss`]).
//!
//! Each member is an MLP on concat(obs, action) with LeakyReLU (slope 0.01)
//! hidden layers and a tanh output, with its own Adam. Weights start as
//! PyTorch's `nn.Linear` default, U(±1/√fan_in) for weights and biases, drawn
//! from the caller's generator rather than libtorch's global one, so that a
//! model is reproducible whatever else in the process seeds or draws from
//! libtorch. Training draws no libtorch randomness either.
//!
//! **Inputs** (`reward.inputs`, `reward.standardize_obs`,
//! `reward.clip_actions`): a member sees the step's observation, standardised
//! with the learner's observation statistics frozen at the last fit
//! ([`RewardModel::set_obs_stats`], clipped to ±10 as PPO's), or raw; and,
//! unless r̂ is a function of the observation only, the action, clipped to
//! the task's bounds ([`RewardModel::set_action_bounds`]) or the policy's raw
//! Gaussian sample. The prior feeds VecNormalize's observations and clipped
//! actions; it normalises each stored step with the statistics of the time it
//! was collected, where here one fit's statistics apply to every step, so
//! that r̂ is one function between two fits. The statistics and bounds are
//! part of the model: [`RewardModel::save`] writes them.
//!
//! **Stopping** (`reward.min_epochs`, `reward.stop_accuracy`,
//! `reward.stop_metric`): after at least `min_epochs`, a member stops once
//! its epoch's training accuracy reaches `stop_accuracy`: the plain accuracy
//! (the prior's), or the balanced one (per present class, averaged), which a
//! dominant class cannot pass alone. A rated set of fewer than two classes
//! has zero loss and zero gradient under the likelihood (absent classes take
//! no part, [`crate::likelihood`]): it is not fitted at all, and
//! [`RewardModel::learned`] stays false until a fit sees two classes.

use super::data::{RatedSet, SegmentRows};
use super::loss::{rating_terms, to_f64};
use crate::adam::{owned_cpu, Adam};
use mlrl_shared::config::{RewardConfig, RewardInputs, StopMetric};
use mlrl_shared::obs_norm;
use mlrl_shared::seeding::Rng;
use rand::seq::SliceRandom;
use rand::{Rng as _, SeedableRng};
use std::path::Path;
use tch::nn;
use tch::{Device, Kind, Tensor};

/// Rows per forward pass outside training, bounding activation memory.
const CHUNK_ROWS: usize = 32_768;

/// How one member's training went.
#[derive(Clone, Debug, PartialEq)]
pub struct MemberFit {
    /// Epochs run (0 when there was nothing to fit).
    pub epochs: usize,
    /// Mean minibatch loss of the last epoch.
    pub loss: f64,
    /// Training accuracy of the last epoch: the fraction of segments whose
    /// most probable class, in their minibatch, is their rating.
    pub accuracy: f64,
    /// That fraction per class present in the rated set, averaged over them.
    pub balanced_accuracy: f64,
}

/// One [`MemberFit`] per member.
#[derive(Clone, Debug, PartialEq)]
pub struct FitStats {
    pub members: Vec<MemberFit>,
}

struct Member {
    vs: nn::VarStore,
    layers: Vec<nn::Linear>,
    /// `torch.optim.Adam` (β 0.9/0.999, ε 1e-8) written out, so that a
    /// checkpoint can hold its moments.
    adam: Adam,
    lr: f64,
}

impl Member {
    fn new(sizes: &[usize], lr: f64, init: &mut Rng) -> Member {
        let vs = nn::VarStore::new(Device::Cpu);
        let root = vs.root();
        let layers: Vec<nn::Linear> = sizes
            .windows(2)
            .enumerate()
            .map(|(l, w)| {
                // Zeros first: libtorch's generator is left untouched.
                let zeros = nn::LinearConfig {
                    ws_init: nn::Init::Const(0.0),
                    bs_init: Some(nn::Init::Const(0.0)),
                    bias: true,
                };
                let layer = nn::linear(&root / format!("l{l}"), w[0] as i64, w[1] as i64, zeros);
                let bound = 1.0 / (w[0] as f32).sqrt();
                let mut draw = |len: usize| -> Vec<f32> {
                    (0..len).map(|_| init.gen_range(-bound..bound)).collect()
                };
                let ws = Tensor::from_slice(&draw(w[0] * w[1])).view([w[1] as i64, w[0] as i64]);
                let bs = Tensor::from_slice(&draw(w[1]));
                tch::no_grad(|| {
                    layer.ws.shallow_clone().copy_(&ws);
                    layer.bs.as_ref().unwrap().shallow_clone().copy_(&bs);
                });
                layer
            })
            .collect();
        let params: Vec<Tensor> = Member::sorted_variables(&vs)
            .into_iter()
            .map(|(_, t)| t)
            .collect();
        let adam = Adam::new(&params, 0.9, 0.999, 1e-8);
        Member {
            vs,
            layers,
            adam,
            lr,
        }
    }

    /// The member's variables by name, in name order (the Adam state's order).
    fn sorted_variables(vs: &nn::VarStore) -> Vec<(String, Tensor)> {
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    }

    /// Per-row reward `[rows]` of inputs `[rows, O + A]`.
    fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (l, layer) in self.layers.iter().enumerate() {
            h = h.apply(layer);
            if l < last {
                h = h.leaky_relu();
            }
        }
        h.tanh().view([-1])
    }
}

/// The reward ensemble.
pub struct RewardModel {
    members: Vec<Member>,
    obs_dim: usize,
    act_dim: usize,
    classes: usize,
    sharpness: f64,
    batch: usize,
    max_epochs: usize,
    min_epochs: usize,
    stop_accuracy: f64,
    stop_metric: StopMetric,
    /// Whether the members see the action (`reward.inputs`).
    use_actions: bool,
    /// `reward.standardize_obs`, and the statistics of the last fit (mean 0,
    /// std 1 before it).
    standardize_obs: bool,
    obs_mean: Vec<f32>,
    obs_std: Vec<f32>,
    /// The task's action bounds with `reward.clip_actions` once set.
    clip_actions: bool,
    act_bounds: Option<(Vec<f32>, Vec<f32>)>,
    /// Whether a fit has seen two classes or more.
    learned: bool,
}

impl RewardModel {
    /// `cfg.ensemble` fresh members for inputs of `obs_dim + act_dim` and
    /// `classes` rating classes; weights drawn from `init` (e.g. the
    /// learner's `Purpose::Torch` generator).
    pub fn new(
        cfg: &RewardConfig,
        classes: usize,
        obs_dim: usize,
        act_dim: usize,
        init: &mut Rng,
    ) -> Result<RewardModel, String> {
        if cfg.ensemble == 0 || classes == 0 || cfg.batch == 0 || obs_dim + act_dim == 0 {
            return Err(format!(
                "reward model: ensemble {}, classes {classes}, batch {}, inputs {}; expected each ≥ 1",
                cfg.ensemble,
                cfg.batch,
                obs_dim + act_dim
            ));
        }
        if cfg.hidden.contains(&0) {
            return Err(format!(
                "reward.hidden {:?}: a layer of 0 units",
                cfg.hidden
            ));
        }
        let use_actions = cfg.inputs == RewardInputs::ObsAction;
        let mut sizes = vec![obs_dim + if use_actions { act_dim } else { 0 }];
        sizes.extend(&cfg.hidden);
        sizes.push(1);
        let members = (0..cfg.ensemble)
            .map(|_| Member::new(&sizes, cfg.learning_rate, init))
            .collect();
        Ok(RewardModel {
            members,
            obs_dim,
            act_dim,
            classes,
            sharpness: cfg.sharpness,
            batch: cfg.batch,
            max_epochs: cfg.max_epochs,
            min_epochs: cfg.min_epochs,
            stop_accuracy: cfg.stop_accuracy,
            stop_metric: cfg.stop_metric,
            use_actions,
            standardize_obs: cfg.standardize_obs,
            obs_mean: vec![0.0; obs_dim],
            obs_std: vec![1.0; obs_dim],
            clip_actions: cfg.clip_actions,
            act_bounds: None,
            learned: false,
        })
    }

    /// Freezes the observation statistics the members standardise with
    /// (`reward.standardize_obs`; a no-op without it): the learner's running
    /// mean and variance, std = √(var + 1e-8) as PPO's. Set before each fit.
    pub fn set_obs_stats(&mut self, mean: &[f64], var: &[f64]) {
        assert_eq!((mean.len(), var.len()), (self.obs_dim, self.obs_dim));
        if self.standardize_obs {
            self.obs_mean = mean.iter().map(|&m| m as f32).collect();
            self.obs_std = var.iter().map(|&v| obs_norm::std(v) as f32).collect();
        }
    }

    /// The task's action bounds, which actions are clipped to with
    /// `reward.clip_actions` (a no-op without it).
    pub fn set_action_bounds(&mut self, low: &[f64], high: &[f64]) {
        assert_eq!((low.len(), high.len()), (self.act_dim, self.act_dim));
        if self.clip_actions {
            let f = |v: &[f64]| v.iter().map(|&x| x as f32).collect();
            self.act_bounds = Some((f(low), f(high)));
        }
    }

    /// Whether a fit has seen ratings of two classes or more: before that the
    /// model is its random initialisation.
    pub fn learned(&self) -> bool {
        self.learned
    }

    /// Whether the members see the action.
    pub fn uses_actions(&self) -> bool {
        self.use_actions
    }

    pub fn ensemble(&self) -> usize {
        self.members.len()
    }
    pub fn classes(&self) -> usize {
        self.classes
    }
    pub fn sharpness(&self) -> f64 {
        self.sharpness
    }

    /// Trains every member on all of `data`: per epoch a fresh shuffle into
    /// minibatches of `batch` segments (the last may be smaller), one Adam
    /// step each, until `max_epochs` or the epoch's training accuracy reaches
    /// `stop_accuracy`. Each member shuffles with its own generator, seeded by
    /// one draw from `rng`, so members do not depend on each other's epochs.
    pub fn fit(&mut self, data: &RatedSet, rng: &mut Rng) -> FitStats {
        let seeds: Vec<u64> = self.members.iter().map(|_| rng.gen()).collect();
        let n = data.len();
        let present = data.class_counts().iter().filter(|&&c| c > 0).count();
        if present < 2 {
            // Zero loss and zero gradient: nothing to fit (module doc).
            let none = MemberFit {
                epochs: 0,
                loss: 0.0,
                accuracy: if n == 0 { 0.0 } else { 1.0 },
                balanced_accuracy: if n == 0 { 0.0 } else { 1.0 },
            };
            return FitStats {
                members: vec![none; self.members.len()],
            };
        }
        let steps = data.rows().steps() as i64;
        let inputs = self.inputs(data.rows()).view([n as i64, steps, -1]);
        let (classes, k) = (self.classes, self.sharpness);
        let (batch, max_epochs, stop) = (self.batch, self.max_epochs, self.stop_accuracy);
        let (min_epochs, metric) = (self.min_epochs, self.stop_metric);
        let counts = data.class_counts().to_vec();
        let members = self.members.iter_mut().zip(seeds).map(|(member, seed)| {
            let mut order_rng = Rng::seed_from_u64(seed);
            let mut order: Vec<usize> = (0..n).collect();
            let mut fit = MemberFit {
                epochs: 0,
                loss: 0.0,
                accuracy: 0.0,
                balanced_accuracy: 0.0,
            };
            while fit.epochs < max_epochs {
                order.shuffle(&mut order_rng);
                let (mut loss, mut correct) = (0.0, 0.0);
                let mut correct_of = vec![0usize; classes];
                for chunk in order.chunks(batch) {
                    let idx: Vec<i64> = chunk.iter().map(|&j| j as i64).collect();
                    let labels: Vec<u32> = chunk.iter().map(|&j| data.classes()[j]).collect();
                    let x = inputs
                        .index_select(0, &Tensor::from_slice(&idx))
                        .view([-1, inputs.size()[2]]);
                    let returns = member
                        .forward(&x)
                        .view([chunk.len() as i64, steps])
                        .sum_dim_intlist(1i64, false, Kind::Float);
                    let terms = rating_terms(&returns, &labels, classes, k);
                    member.adam.zero_grad();
                    terms.loss.backward();
                    member.adam.step(member.lr);
                    loss += terms.loss.double_value(&[]) * chunk.len() as f64;
                    correct += terms.accuracy * chunk.len() as f64;
                    for (&c, &ok) in labels.iter().zip(&terms.correct) {
                        correct_of[c as usize] += ok as usize;
                    }
                }
                fit.epochs += 1;
                fit.loss = loss / n as f64;
                fit.accuracy = correct / n as f64;
                fit.balanced_accuracy = balanced(&correct_of, &counts);
                let reached = match metric {
                    StopMetric::Plain => fit.accuracy,
                    StopMetric::Balanced => fit.balanced_accuracy,
                };
                if fit.epochs >= min_epochs && reached >= stop {
                    break;
                }
            }
            fit
        });
        let members = members.collect();
        self.learned = true;
        FitStats { members }
    }

    /// The ensemble mean of r̂ for each of `rows` (observation, action) rows.
    pub fn predict(&self, obs: &[f32], actions: &[f32], rows: usize) -> Vec<f32> {
        assert_eq!(obs.len(), rows * self.obs_dim, "observation rows");
        assert_eq!(actions.len(), rows * self.act_dim, "action rows");
        let mut out = Vec::with_capacity(rows);
        let e = self.members.len() as f64;
        tch::no_grad(|| {
            for start in (0..rows).step_by(CHUNK_ROWS) {
                let end = (start + CHUNK_ROWS).min(rows);
                let x = self.rows_input(
                    &obs[start * self.obs_dim..end * self.obs_dim],
                    &actions[start * self.act_dim..end * self.act_dim],
                    end - start,
                );
                let mut sum = self.members[0].forward(&x);
                for m in &self.members[1..] {
                    sum += m.forward(&x);
                }
                let mean = sum / e;
                out.extend(Vec::<f32>::try_from(mean).expect("f32 rewards"));
            }
        });
        out
    }

    /// Each member's predicted return (sum of r̂) of each segment:
    /// `[member][segment]`.
    pub fn member_returns(&self, segments: &SegmentRows) -> Vec<Vec<f64>> {
        self.check_width(segments);
        let (steps, n) = (segments.steps(), segments.len());
        let per_chunk = (CHUNK_ROWS / steps).max(1);
        let mut out = vec![Vec::with_capacity(n); self.members.len()];
        tch::no_grad(|| {
            for start in (0..n).step_by(per_chunk) {
                let end = (start + per_chunk).min(n);
                let (o, a) = (steps * self.obs_dim, steps * self.act_dim);
                let x = self.rows_input(
                    &segments.obs()[start * o..end * o],
                    &segments.actions()[start * a..end * a],
                    (end - start) * steps,
                );
                for (m, returns) in self.members.iter().zip(&mut out) {
                    let r = m
                        .forward(&x)
                        .view([(end - start) as i64, steps as i64])
                        .sum_dim_intlist(1i64, false, Kind::Double);
                    returns.extend(to_f64(&r));
                }
            }
        });
        out
    }

    /// Mean and (population) standard deviation over members of each
    /// segment's predicted return.
    pub fn segment_returns(&self, segments: &SegmentRows) -> (Vec<f32>, Vec<f32>) {
        let per = self.member_returns(segments);
        let e = per.len() as f64;
        (0..segments.len())
            .map(|j| {
                let mean = per.iter().map(|r| r[j]).sum::<f64>() / e;
                let var = per.iter().map(|r| (r[j] - mean).powi(2)).sum::<f64>() / e;
                (mean as f32, var.sqrt() as f32)
            })
            .unzip()
    }

    /// Writes every member's weights and Adam state to one file (libtorch's
    /// named-tensor format): what a checkpoint keeps of the model.
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let mut named: Vec<(String, Tensor)> = self
            .named_variables()
            .into_iter()
            .map(|(name, t)| (name, owned_cpu(&t)))
            .collect();
        for (i, m) in self.members.iter().enumerate() {
            named.extend(m.adam.named_state(&format!("adam{i}.")));
        }
        named.push(("input.obs_mean".into(), Tensor::from_slice(&self.obs_mean)));
        named.push(("input.obs_std".into(), Tensor::from_slice(&self.obs_std)));
        named.push((
            "input.learned".into(),
            Tensor::from_slice(&[self.learned as u8 as f32]),
        ));
        Tensor::save_multi(&named, path).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Reads a file written by [`RewardModel::save`] of a model of the same
    /// shape into this one: weights and optimiser state. Checks every name
    /// and shape before changing anything.
    pub fn load(&mut self, path: &Path) -> Result<(), String> {
        let at = |e: String| format!("{}: {e}", path.display());
        let stored: std::collections::HashMap<String, Tensor> = Tensor::load_multi(path)
            .map_err(|e| at(e.to_string()))?
            .into_iter()
            .collect();
        let named = self.named_variables();
        for (name, var) in &named {
            let src = stored
                .get(name)
                .ok_or_else(|| at(format!("no tensor {name}")))?;
            if src.size() != var.size() {
                return Err(at(format!(
                    "{name} is {:?}, expected {:?}",
                    src.size(),
                    var.size()
                )));
            }
        }
        let vector = |name: &str, len: usize| -> Result<Vec<f32>, String> {
            let t = stored
                .get(name)
                .ok_or_else(|| at(format!("no tensor {name}")))?;
            let v = Vec::<f32>::try_from(t.to_kind(Kind::Float).view([-1]))
                .map_err(|e| at(format!("{name}: {e}")))?;
            if v.len() != len {
                return Err(at(format!("{name} has {} values, expected {len}", v.len())));
            }
            Ok(v)
        };
        let obs_mean = vector("input.obs_mean", self.obs_dim)?;
        let obs_std = vector("input.obs_std", self.obs_dim)?;
        let learned = vector("input.learned", 1)?[0] != 0.0;
        for (i, m) in self.members.iter_mut().enumerate() {
            m.adam
                .load_named_state(&stored, &format!("adam{i}."))
                .map_err(at)?;
        }
        (self.obs_mean, self.obs_std, self.learned) = (obs_mean, obs_std, learned);
        tch::no_grad(|| {
            for (name, var) in &named {
                var.shallow_clone().copy_(&stored[name]);
            }
        });
        Ok(())
    }

    fn named_variables(&self) -> Vec<(String, Tensor)> {
        let mut named: Vec<(String, Tensor)> = self
            .members
            .iter()
            .enumerate()
            .flat_map(|(i, m)| {
                m.vs.variables()
                    .into_iter()
                    .map(move |(name, t)| (format!("m{i}.{name}"), t))
            })
            .collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        named
    }

    fn check_width(&self, segments: &SegmentRows) {
        assert_eq!(
            (segments.obs_dim(), segments.act_dim()),
            (self.obs_dim, self.act_dim),
            "segment widths"
        );
    }

    /// All rows of `segments` as one `[rows, O + A]` input.
    fn inputs(&self, segments: &SegmentRows) -> Tensor {
        self.check_width(segments);
        let rows = segments.len() * segments.steps();
        self.rows_input(segments.obs(), segments.actions(), rows)
    }

    /// Inputs `[rows, width]` as the module doc says: observations
    /// standardised or raw, then (unless r̂ is r̂(s)) actions clipped or raw.
    fn rows_input(&self, obs: &[f32], actions: &[f32], rows: usize) -> Tensor {
        let (o, a) = (self.obs_dim, self.act_dim);
        let width = o + if self.use_actions { a } else { 0 };
        let mut x = Vec::with_capacity(rows * width);
        for r in 0..rows {
            let ob = &obs[r * o..(r + 1) * o];
            if self.standardize_obs {
                obs_norm::normalise_f32(&self.obs_mean, &self.obs_std, ob, &mut x);
            } else {
                x.extend_from_slice(ob);
            }
            if self.use_actions {
                let ac = &actions[r * a..(r + 1) * a];
                match &self.act_bounds {
                    Some((lo, hi)) => x.extend(
                        ac.iter()
                            .zip(lo.iter().zip(hi))
                            .map(|(&v, (&l, &h))| v.clamp(l, h)),
                    ),
                    None => x.extend_from_slice(ac),
                }
            }
        }
        Tensor::from_slice(&x).view([rows as i64, width as i64])
    }
}

/// Per-class accuracy averaged over the classes with a segment: `correct[i]`
/// of `counts[i]` right for each class i.
fn balanced(correct: &[usize], counts: &[usize]) -> f64 {
    let (sum, present) = correct
        .iter()
        .zip(counts)
        .filter(|(_, &m)| m > 0)
        .fold((0.0, 0), |(s, p), (&c, &m)| {
            (s + c as f64 / m as f64, p + 1)
        });
    if present == 0 {
        0.0
    } else {
        sum / present as f64
    }
}
