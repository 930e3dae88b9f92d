//! [`Mlp`]: dense layers in `nn.Linear`'s layout (see the module above for the
//! flat layout), with a batched f32 forward pass whose kernel is in `kernel.rs`.

use super::kernel::{dense, packed_len, Layer};
use rand::Rng;

/// The nonlinearity between layers (none after the last): the run config's
/// `ppo.activation`, one type for both. Here `Tanh` is `nn.Tanh` as a
/// branch-free rational approximation (`kernel.rs`, within 7 ulp, 4.4e-7, of
/// the exact value) and `LeakyRelu` has `nn.LeakyReLU()`'s default slope, 0.01.
pub use mlrl_shared::config::Activation;

/// A multilayer perceptron; its parameters in the module's flat layout.
#[derive(Clone, Debug)]
pub struct Mlp {
    sizes: Vec<usize>,
    activation: Activation,
    params: Vec<f32>,
    layers: Vec<Layer>,
}

/// Preallocated buffers for [`Mlp::forward_batch`]: two `max_batch × width`
/// activation buffers that the hidden layers alternate between, and the packed
/// block of batch rows.
#[derive(Clone, Debug)]
pub struct Scratch {
    max_batch: usize,
    width: usize,
    a: Vec<f32>,
    b: Vec<f32>,
    packed: Vec<f32>,
}

impl Scratch {
    /// Room for batches up to `max_batch` rows through layers up to `width` wide
    /// (inputs included).
    pub fn new(max_batch: usize, width: usize) -> Scratch {
        Scratch {
            max_batch,
            width,
            a: vec![0.0; max_batch * width],
            b: vec![0.0; max_batch * width],
            packed: vec![0.0; packed_len(width)],
        }
    }
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }
}

impl Mlp {
    /// Layer sizes `[in, hidden..., out]` (at least two, none zero); the
    /// parameters start at zero.
    pub fn new(sizes: &[usize], activation: Activation) -> Mlp {
        assert!(sizes.len() >= 2, "an MLP needs input and output sizes");
        assert!(sizes.iter().all(|&n| n > 0), "layer sizes must be positive");
        let n = sizes.windows(2).map(|w| w[1] * w[0] + w[1]).sum();
        let mut mlp = Mlp {
            sizes: sizes.to_vec(),
            activation,
            params: vec![0.0; n],
            layers: Vec::new(),
        };
        mlp.rebuild_layers();
        mlp
    }

    pub fn sizes(&self) -> &[usize] {
        &self.sizes
    }
    pub fn activation(&self) -> Activation {
        self.activation
    }
    pub fn input_dim(&self) -> usize {
        self.sizes[0]
    }
    pub fn output_dim(&self) -> usize {
        self.sizes[self.sizes.len() - 1]
    }
    pub fn num_params(&self) -> usize {
        self.params.len()
    }
    /// The flat parameters (the module's layout).
    pub fn params(&self) -> &[f32] {
        &self.params
    }

    /// Replaces all parameters with `flat` (the module's layout). Checks the
    /// length and that every value is finite; on error nothing changes.
    pub fn load_flat(&mut self, flat: &[f32]) -> Result<(), String> {
        if flat.len() != self.params.len() {
            return Err(format!(
                "MLP {:?} has {} parameters, got {}",
                self.sizes,
                self.params.len(),
                flat.len()
            ));
        }
        if let Some(i) = flat.iter().position(|x| !x.is_finite()) {
            return Err(format!(
                "MLP parameter {i} ({}) is {}",
                self.describe(i),
                flat[i]
            ));
        }
        self.params.copy_from_slice(flat);
        self.rebuild_layers();
        Ok(())
    }

    /// Names flat index `i`, e.g. `layer 1 weight [3, 7]` (layers count from 0).
    fn describe(&self, mut i: usize) -> String {
        for (l, w) in self.sizes.windows(2).enumerate() {
            let (n_in, n_out) = (w[0], w[1]);
            if i < n_out * n_in {
                return format!("layer {l} weight [{}, {}]", i / n_in, i % n_in);
            }
            i -= n_out * n_in;
            if i < n_out {
                return format!("layer {l} bias [{i}]");
            }
            i -= n_out;
        }
        unreachable!("index checked against num_params")
    }

    /// PyTorch's default `nn.Linear` initialisation: weights and biases uniform
    /// in ±1/√in. (The learner publishes its own; this is for tests and benches.)
    pub fn init_uniform(&mut self, rng: &mut impl Rng) {
        let mut at = 0;
        for w in self.sizes.windows(2) {
            let (n_in, n_out) = (w[0], w[1]);
            let k = 1.0 / (n_in as f32).sqrt();
            for p in &mut self.params[at..at + n_out * (n_in + 1)] {
                *p = rng.gen_range(-k..k);
            }
            at += n_out * (n_in + 1);
        }
        self.rebuild_layers();
    }

    /// Copies `params` into the kernel's padded layers.
    fn rebuild_layers(&mut self) {
        let mut rest = &self.params[..];
        self.layers = self
            .sizes
            .windows(2)
            .map(|s| {
                let (n_in, n_out) = (s[0], s[1]);
                let (weight, tail) = rest.split_at(n_out * n_in);
                let (bias, tail) = tail.split_at(n_out);
                rest = tail;
                Layer::new(n_in, n_out, weight, bias)
            })
            .collect();
    }

    /// Scratch space for this MLP and batches up to `max_batch`.
    pub fn scratch(&self, max_batch: usize) -> Scratch {
        Scratch::new(max_batch, self.sizes.iter().copied().max().unwrap_or(0))
    }

    /// The forward pass of `batch` inputs (`input`: batch × in, row-major) into
    /// `out` (batch × out). Allocates nothing; `scratch` must hold the batch.
    pub fn forward_batch(
        &self,
        input: &[f32],
        batch: usize,
        out: &mut [f32],
        scratch: &mut Scratch,
    ) {
        assert_eq!(input.len(), batch * self.input_dim(), "input length");
        assert_eq!(out.len(), batch * self.output_dim(), "output length");
        let width = self.sizes.iter().copied().max().unwrap_or(0);
        assert!(
            batch <= scratch.max_batch && width <= scratch.width,
            "scratch for {} rows of width {} cannot hold {batch} rows of width {width}",
            scratch.max_batch,
            scratch.width,
        );
        let packed = &mut scratch.packed[..];
        let (mut a, mut b) = (&mut scratch.a[..], &mut scratch.b[..]);
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            // Layer l reads `input` or the previous layer's output (now in `b`)
            // and writes `out` or `a`; then the two buffers swap roles.
            let x = if l == 0 {
                input
            } else {
                &b[..batch * layer.n_in]
            };
            if l == last {
                dense(layer, None, x, out, packed);
            } else {
                dense(
                    layer,
                    Some(self.activation),
                    x,
                    &mut a[..batch * layer.n_out],
                    packed,
                );
                std::mem::swap(&mut a, &mut b);
            }
        }
    }

    /// The last hidden layer's activations (`batch` × its width) of the
    /// latest [`Mlp::forward_batch`] of `batch` rows with `scratch`: gSDE's
    /// latent features. The hidden layers alternate between the two buffers,
    /// so with H hidden layers the last one wrote the first buffer when H is
    /// odd. Panics for an MLP without hidden layers.
    pub fn last_hidden<'s>(&self, scratch: &'s Scratch, batch: usize) -> &'s [f32] {
        let hidden = self.sizes.len() - 2;
        assert!(
            hidden >= 1,
            "an MLP without hidden layers has no latent features"
        );
        let width = self.sizes[self.sizes.len() - 2];
        let buffer = if hidden % 2 == 1 {
            &scratch.a
        } else {
            &scratch.b
        };
        &buffer[..batch * width]
    }

    /// The plain textbook forward pass, one output at a time, accumulating in
    /// f64, with libm's tanh: the reference the tests and the benchmark compare
    /// against.
    pub fn forward_reference(&self, input: &[f32], batch: usize) -> Vec<f32> {
        assert_eq!(input.len(), batch * self.input_dim(), "input length");
        let mut x = input.to_vec();
        let mut rest = &self.params[..];
        for (l, s) in self.sizes.windows(2).enumerate() {
            let (n_in, n_out) = (s[0], s[1]);
            let (weight, tail) = rest.split_at(n_out * n_in);
            let (bias, tail) = tail.split_at(n_out);
            rest = tail;
            let mut y = vec![0.0f32; batch * n_out];
            for b in 0..batch {
                for o in 0..n_out {
                    let mut s = bias[o] as f64;
                    for i in 0..n_in {
                        s += weight[o * n_in + i] as f64 * x[b * n_in + i] as f64;
                    }
                    y[b * n_out + o] = match self.activation {
                        _ if l + 2 == self.sizes.len() => s as f32,
                        Activation::Tanh => s.tanh() as f32,
                        Activation::Relu => s.max(0.0) as f32,
                        Activation::LeakyRelu => (if s > 0.0 { s } else { 0.01 * s }) as f32,
                    };
                }
            }
            x = y;
        }
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mlrl_shared::seeding::{rng, Purpose};

    /// 2 → 3 → 1 with weights chosen by hand.
    fn small(activation: Activation) -> Mlp {
        let mut mlp = Mlp::new(&[2, 3, 1], activation);
        #[rustfmt::skip]
        let flat = [
            1.0, -1.0,   0.5, 2.0,   -2.0, 0.25, // layer 0 weight [3, 2]
            0.0, -1.0, 0.5,                      // layer 0 bias
            1.0, -2.0, 0.5,                      // layer 1 weight [1, 3]
            0.1,                                 // layer 1 bias
        ];
        mlp.load_flat(&flat).unwrap();
        mlp
    }

    fn forward(mlp: &Mlp, x: &[f32], batch: usize) -> Vec<f32> {
        let mut out = vec![0.0; batch * mlp.output_dim()];
        mlp.forward_batch(x, batch, &mut out, &mut mlp.scratch(batch));
        out
    }

    fn random_mlp(sizes: &[usize], activation: Activation, seed: u64) -> Mlp {
        let mut mlp = Mlp::new(sizes, activation);
        mlp.init_uniform(&mut rng(seed, Purpose::Actions(0)));
        mlp
    }

    fn random_input(n: usize, seed: u64) -> Vec<f32> {
        let mut r = rng(seed, Purpose::EnvInit(0));
        (0..n).map(|_| r.gen_range(-2.0..2.0)).collect()
    }

    #[test]
    fn small_network_matches_hand_computation() {
        // x = [1, 2]: pre-activations [1 - 2, 0.5 + 4 - 1, -2 + 0.5 + 0.5] = [-1, 3.5, -1];
        // x = [0, 0]: the biases [0, -1, 0.5]. Output 0.1 + h0 - 2 h1 + 0.5 h2.
        let (t1, t35, t05) = (1.0f64.tanh(), 3.5f64.tanh(), 0.5f64.tanh());
        let cases = [
            (Activation::Relu, [0.1 - 7.0, 0.1 + 0.25]),
            (
                Activation::LeakyRelu,
                [0.1 - 0.01 - 7.0 - 0.005, 0.1 + 0.02 + 0.25],
            ),
            (
                Activation::Tanh,
                [0.1 - 1.5 * t1 - 2.0 * t35, 0.1 + 2.0 * t1 + 0.5 * t05],
            ),
        ];
        for (activation, expected) in cases {
            let mlp = small(activation);
            let out = forward(&mlp, &[1.0, 2.0, 0.0, 0.0], 2);
            for (got, want) in out.iter().zip(expected) {
                assert!(
                    (*got as f64 - want).abs() < 3e-6,
                    "{activation:?}: {got} vs {want}"
                );
            }
            assert_eq!(mlp.forward_reference(&[1.0, 2.0, 0.0, 0.0], 2).len(), 2);
        }
        assert_eq!(small(Activation::Relu).num_params(), 3 * 2 + 3 + 3 + 1);
    }

    #[test]
    fn flat_layout_is_torchs_weight_out_by_in_then_bias() {
        // One Linear(3, 2): flat = w[0][0..3], w[1][0..3], b[0], b[1].
        let mut mlp = Mlp::new(&[3, 2], Activation::Relu);
        let flat = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 0.5, -0.5];
        mlp.load_flat(&flat).unwrap();
        assert_eq!(mlp.params(), &flat);
        // Input e_i picks column i of the weight, plus the bias.
        let x = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        assert_eq!(forward(&mlp, &x, 3), [1.5, 3.5, 2.5, 4.5, 3.5, 5.5]);
    }

    #[test]
    fn load_flat_checks_length_and_finiteness_and_changes_nothing_on_error() {
        let mut mlp = small(Activation::Tanh);
        let before = mlp.params().to_vec();
        let err = mlp.load_flat(&[0.0; 12]).unwrap_err();
        assert!(err.contains("13 parameters, got 12"), "{err}");
        assert!(mlp.load_flat(&[0.0; 14]).is_err());
        let mut bad = before.clone();
        bad[5] = f32::NAN;
        let err = mlp.load_flat(&bad).unwrap_err();
        assert!(
            err.contains("parameter 5 (layer 0 weight [2, 1]) is NaN"),
            "{err}"
        );
        bad[5] = 0.0;
        bad[12] = f32::INFINITY;
        let err = mlp.load_flat(&bad).unwrap_err();
        assert!(err.contains("layer 1 bias [0]) is inf"), "{err}");
        assert_eq!(mlp.params(), &before[..]);
        assert_eq!(
            forward(&mlp, &[1.0, 2.0], 1),
            forward(&small(Activation::Tanh), &[1.0, 2.0], 1)
        );
    }

    #[test]
    fn kernel_matches_reference_on_awkward_sizes_and_batches() {
        // Inputs not a multiple of 8, odd output counts, batches around the blocks.
        for activation in [Activation::Tanh, Activation::Relu, Activation::LeakyRelu] {
            let mlp = random_mlp(&[78, 37, 13, 12, 5], activation, 7);
            for batch in (0..=10).chain([63, 64]) {
                let x = random_input(batch * 78, batch as u64);
                let (fast, slow) = (forward(&mlp, &x, batch), mlp.forward_reference(&x, batch));
                for (f, s) in fast.iter().zip(&slow) {
                    assert!(
                        (f - s).abs() < 2e-5 * (1.0 + s.abs()),
                        "{activation:?} batch {batch}: {f} vs {s}"
                    );
                }
            }
        }
    }

    #[test]
    fn every_row_gives_the_same_bits_whatever_the_batch() {
        let mlp = random_mlp(&[24, 256, 256, 6], Activation::Tanh, 3);
        let x = random_input(11 * 24, 1);
        let batched = forward(&mlp, &x, 11);
        for b in 0..11 {
            let one = forward(&mlp, &x[b * 24..(b + 1) * 24], 1);
            assert_eq!(
                one.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                batched[b * 6..(b + 1) * 6]
                    .iter()
                    .map(|v| v.to_bits())
                    .collect::<Vec<_>>()
            );
        }
    }

    #[test]
    #[should_panic(expected = "cannot hold 5 rows")]
    fn scratch_too_small_panics() {
        let mlp = small(Activation::Relu);
        let mut out = vec![0.0; 5];
        mlp.forward_batch(&[0.0; 10], 5, &mut out, &mut mlp.scratch(4));
    }
}
