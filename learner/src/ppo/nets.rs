//! The learner's networks in tch: MLPs in `nn.Linear`'s layout with SB3's
//! orthogonal initialisation, and their export to the actors' flat layout
//! (`mlrl_actors::policy`'s module docs).

use mlrl_shared::config::Activation;
use tch::{nn, Device, Kind, Tensor};

/// An MLP `[n_0, ..., n_L]`: layer `l` has weight `[n_{l+1}, n_l]` and bias
/// `[n_{l+1}]`, the activation after every layer but the last.
#[derive(Debug)]
pub(crate) struct MlpVars {
    pub(crate) sizes: Vec<usize>,
    pub(crate) activation: Activation,
    /// (weight, bias) per layer: the VarStore's tensors (shallow clones).
    pub(crate) layers: Vec<(Tensor, Tensor)>,
}

impl MlpVars {
    /// Creates the layers under `path` (`w0`, `b0`, `w1`, ...), weights
    /// orthogonal with gain √2 for the hidden layers and `out_gain` for the
    /// last, biases zero (SB3's `ortho_init`). The orthogonal matrices are drawn
    /// on the CPU from libtorch's default generator, layer by layer, weight by
    /// weight, then copied to the VarStore's device: one `tch::manual_seed` gives
    /// the same networks on every device.
    pub(crate) fn new(
        path: &nn::Path,
        sizes: &[usize],
        activation: Activation,
        out_gain: f64,
    ) -> Self {
        assert!(sizes.len() >= 2, "an MLP needs input and output sizes");
        assert!(sizes.iter().all(|&n| n > 0), "layer sizes must be positive");
        let last = sizes.len() - 2;
        let layers = sizes
            .windows(2)
            .enumerate()
            .map(|(l, s)| {
                let (n_in, n_out) = (s[0] as i64, s[1] as i64);
                let gain = if l == last { out_gain } else { 2f64.sqrt() };
                let w = orthogonal(n_out, n_in, gain);
                let w = path.var_copy(&format!("w{l}"), &w);
                let b = path.var_copy(
                    &format!("b{l}"),
                    &Tensor::zeros([n_out], (Kind::Float, Device::Cpu)),
                );
                (w, b)
            })
            .collect();
        MlpVars {
            sizes: sizes.to_vec(),
            activation,
            layers,
        }
    }

    /// The same network: its tensors shallow-cloned (shared, not copied),
    /// so that another thread may own a handle on it.
    pub(crate) fn shallow_clone(&self) -> Self {
        MlpVars {
            sizes: self.sizes.clone(),
            activation: self.activation,
            layers: self
                .layers
                .iter()
                .map(|(w, b)| (w.shallow_clone(), b.shallow_clone()))
                .collect(),
        }
    }

    pub(crate) fn forward(&self, x: &Tensor) -> Tensor {
        self.forward_latent(x).0
    }

    /// The output and the last hidden layer's activations (gSDE's latent
    /// features; the input for an MLP without hidden layers).
    pub(crate) fn forward_latent(&self, x: &Tensor) -> (Tensor, Tensor) {
        let last = self.layers.len() - 1;
        let mut y = x.shallow_clone();
        let mut latent = x.shallow_clone();
        for (l, (w, b)) in self.layers.iter().enumerate() {
            if l == last {
                latent = y.shallow_clone();
            }
            y = y.linear(w, Some(b));
            if l < last {
                y = match self.activation {
                    Activation::Tanh => y.tanh(),
                    Activation::Relu => y.relu(),
                    Activation::LeakyRelu => y.leaky_relu(), // slope 0.01
                };
            }
        }
        (y, latent)
    }

    /// The parameters as `Mlp::load_flat` takes them: per layer the weight
    /// (row-major `[out, in]`) then the bias.
    pub(crate) fn flat(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.num_params());
        for (w, b) in &self.layers {
            out.extend(to_vec(w));
            out.extend(to_vec(b));
        }
        out
    }

    pub(crate) fn num_params(&self) -> usize {
        self.sizes.windows(2).map(|s| s[1] * (s[0] + 1)).sum()
    }
}

/// A `[rows, cols]` matrix with orthonormal rows or columns times `gain`:
/// `torch.nn.init.orthogonal_` (QR of a standard normal matrix, signs fixed by
/// R's diagonal), which tch's `Init::Orthogonal` implements; drawn on the CPU.
pub(crate) fn orthogonal(rows: i64, cols: i64, gain: f64) -> Tensor {
    nn::init::init(nn::Init::Orthogonal { gain }, &[rows, cols], Device::Cpu)
}

/// Any tensor's values, flattened row-major, as f32 on the host.
pub(crate) fn to_vec(t: &Tensor) -> Vec<f32> {
    let t = t
        .detach()
        .to_device(Device::Cpu)
        .to_kind(Kind::Float)
        .contiguous()
        .view([-1]);
    Vec::<f32>::try_from(&t).expect("a 1-d float tensor converts")
}
