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

    /// The state under names `{prefix}m{i}`, `{prefix}v{i}` and
    /// `{prefix}step`, on the CPU (libtorch's named-tensor format).
    pub(crate) fn named_state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.m.len() + 1);
        for (i, (m, v)) in self.m.iter().zip(&self.v).enumerate() {
            out.push((format!("{prefix}m{i}"), m.to_device(Device::Cpu)));
            out.push((format!("{prefix}v{i}"), v.to_device(Device::Cpu)));
        }
        out.push((format!("{prefix}step"), self.step_tensor()));
        out
    }

    /// Takes back a state written by [`Adam::named_state`] with the same
    /// prefix, checking every name and shape before changing anything.
    pub(crate) fn load_named_state(
        &mut self,
        stored: &std::collections::HashMap<String, Tensor>,
        prefix: &str,
    ) -> Result<(), String> {
        let get = |name: String, like: &Tensor| -> Result<&Tensor, String> {
            let t = stored
                .get(&name)
                .ok_or_else(|| format!("no tensor {name}"))?;
            if t.size() != like.size() {
                return Err(format!(
                    "{name} has shape {:?}, expected {:?}",
                    t.size(),
                    like.size()
                ));
            }
            Ok(t)
        };
        for (i, (m, v)) in self.m.iter().zip(&self.v).enumerate() {
            get(format!("{prefix}m{i}"), m)?;
            get(format!("{prefix}v{i}"), v)?;
        }
        let step = stored
            .get(&format!("{prefix}step"))
            .ok_or_else(|| format!("no tensor {prefix}step"))?;
        let step = i64::try_from(step).map_err(|e| format!("{prefix}step: {e}"))?;
        tch::no_grad(|| -> Result<(), String> {
            for i in 0..self.m.len() {
                let m = get(format!("{prefix}m{i}"), &self.m[i])?.shallow_clone();
                let v = get(format!("{prefix}v{i}"), &self.v[i])?.shallow_clone();
                self.m[i].copy_(&m);
                self.v[i].copy_(&v);
            }
            Ok(())
        })?;
        self.step = step;
        Ok(())
    }
}
