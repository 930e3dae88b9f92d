//! The ensemble of reward MLPs: r̂(s, a) ∈ [−1, 1] per step, trained on the
//! rated segments with the RbRL likelihood ([`super::loss`]).
//!
//! Each member is an MLP on concat(obs, action) with LeakyReLU (slope 0.01)
//! hidden layers and a tanh output, with its own Adam. Weights start as
//! PyTorch's `nn.Linear` default, U(±1/√fan_in) for weights and biases, drawn
//! from the caller's generator rather than libtorch's global one, so that a
//! model is reproducible whatever else in the process seeds or draws from
//! libtorch. Training draws no libtorch randomness either.

use super::data::{RatedSet, SegmentRows};
use super::loss::{rating_terms, to_f64};
use crate::adam::{owned_cpu, Adam};
use mlrl_shared::config::RewardConfig;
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
    stop_accuracy: f64,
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
        let mut sizes = vec![obs_dim + act_dim];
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
            stop_accuracy: cfg.stop_accuracy,
        })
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
        if n == 0 {
            let none = MemberFit {
                epochs: 0,
                loss: 0.0,
                accuracy: 0.0,
            };
            return FitStats {
                members: vec![none; self.members.len()],
            };
        }
        let steps = data.rows().steps() as i64;
        let inputs = self.inputs(data.rows()).view([n as i64, steps, -1]);
        let (classes, k) = (self.classes, self.sharpness);
        let (batch, max_epochs, stop) = (self.batch, self.max_epochs, self.stop_accuracy);
        let members = self.members.iter_mut().zip(seeds).map(|(member, seed)| {
            let mut order_rng = Rng::seed_from_u64(seed);
            let mut order: Vec<usize> = (0..n).collect();
            let mut fit = MemberFit {
                epochs: 0,
                loss: 0.0,
                accuracy: 0.0,
            };
            while fit.epochs < max_epochs {
                order.shuffle(&mut order_rng);
                let (mut loss, mut correct) = (0.0, 0.0);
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
                }
                fit.epochs += 1;
                fit.loss = loss / n as f64;
                fit.accuracy = correct / n as f64;
                if fit.accuracy >= stop {
                    break;
                }
            }
            fit
        });
        FitStats {
            members: members.collect(),
        }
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
        for (i, m) in self.members.iter_mut().enumerate() {
            m.adam
                .load_named_state(&stored, &format!("adam{i}."))
                .map_err(at)?;
        }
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

    fn rows_input(&self, obs: &[f32], actions: &[f32], rows: usize) -> Tensor {
        let o = Tensor::from_slice(obs).view([rows as i64, self.obs_dim as i64]);
        let a = Tensor::from_slice(actions).view([rows as i64, self.act_dim as i64]);
        Tensor::cat(&[o, a], 1)
    }
}
