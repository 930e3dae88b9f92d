//! Adam written out over tch tensors, so that its state (moments and step
//! count) can be saved in checkpoints: tch 0.26's `COptimizer` keeps libtorch's
//! state out of reach. The update is `torch.optim.Adam`'s (no weight decay, no
//! amsgrad), step for step.

use tch::{Device, Kind, Tensor};

#[derive(Debug)]
pub(crate) struct Adam {
    params: Vec<Tensor>,
    /// First and second moments, one per parameter, on its device.
    pub(crate) m: Vec<Tensor>,
    pub(crate) v: Vec<Tensor>,
    /// Steps taken (torch's `state_steps`, shared by every parameter here).
    pub(crate) step: i64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl Adam {
    pub(crate) fn new(params: &[Tensor], beta1: f64, beta2: f64, eps: f64) -> Adam {
        Adam {
            params: params.iter().map(Tensor::shallow_clone).collect(),
            m: params.iter().map(Tensor::zeros_like).collect(),
            v: params.iter().map(Tensor::zeros_like).collect(),
            step: 0,
            beta1,
            beta2,
            eps,
        }
    }

    pub(crate) fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    /// One step with learning rate `lr` over every parameter's `.grad()`.
    /// A parameter whose gradient is zero does not move (its moments decay).
    pub(crate) fn step(&mut self, lr: f64) {
        self.step += 1;
        let t = self.step as f64;
        let (b1, b2) = (self.beta1, self.beta2);
        let bias1 = 1.0 - b1.powf(t);
        let bias2_sqrt = (1.0 - b2.powf(t)).sqrt();
        let step_size = lr / bias1;
        tch::no_grad(|| {
            for ((p, m), v) in self.params.iter_mut().zip(&mut self.m).zip(&mut self.v) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = m.lerp_(&g, 1.0 - b1);
                let _ = v.g_mul_scalar_(b2);
                let _ = v.addcmul_(&(&g * (1.0 - b2)), &g);
                let denom = v.sqrt() / bias2_sqrt + self.eps;
                let _ = p.addcdiv_(&(&*m * -step_size), &denom);
            }
        });
    }

    /// The step count as a tensor (for saving).
    pub(crate) fn step_tensor(&self) -> Tensor {
        Tensor::from_slice(&[self.step])
            .to_kind(Kind::Int64)
            .to_device(Device::Cpu)
    }
}
