//! Adam over one flat buffer, written out by hand: its state (moments and step
//! count) must go into checkpoints, which tch 0.26's `COptimizer` keeps out of
//! reach, and tch binds neither libtorch's fused Adam (`_fused_adam_`) nor its
//! multi-tensor `_foreach_*` kernels. The update is `torch.optim.Adam`'s (no
//! weight decay, no amsgrad), step for step.
//!
//! Why flat: a minibatch of the learner's 3×256 networks is a few milliseconds
//! of matrix products, and Adam written per parameter tensor adds ~9 libtorch
//! calls per tensor (17 tensors for PPO), each allocating and sweeping its
//! tensor, plus the per-tensor norms of gradient clipping and the per-tensor
//! zeroing: about as much time again as the networks' forward and backward
//! (`bench/src/bin/learner.rs`). So [`Adam::new`] moves every parameter into
//! one contiguous buffer (each parameter's data becomes a view of it) and
//! makes each parameter's `.grad` a view of a second one; autograd then
//! accumulates into those views in place, zeroing is one call, the global
//! gradient norm is one call, and on the CPU the step is one fused pass over
//! parameters, gradients and moments in plain Rust (IEEE f32, no FMA: the same
//! bits on every x86-64). On CUDA the step is the same formula in a handful
//! of whole-buffer libtorch calls.
//!
//! The views are checked before each use: anything that gives a parameter a
//! new gradient tensor (or new data) is noticed and the view restored, its
//! values kept, so the flat buffers never silently go stale.

use tch::{Device, Kind, Tensor};

#[derive(Debug)]
pub(crate) struct Adam {
    params: Vec<Tensor>,
    /// Every parameter's values, concatenated; parameter i is
    /// `values[spans[i]]` viewed in its shape.
    values: Tensor,
    /// Every parameter's gradient, laid out as `values`.
    grads: Tensor,
    m_flat: Tensor,
    v_flat: Tensor,
    /// First and second moments per parameter: views of the flat moments.
    pub(crate) m: Vec<Tensor>,
    pub(crate) v: Vec<Tensor>,
    /// (offset, length) of each parameter in the flat buffers.
    spans: Vec<(i64, i64)>,
    /// Steps taken (torch's `state_steps`, shared by every parameter here).
    pub(crate) step: i64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

/// One step's arguments ([`Adam::begin_step`]).
#[derive(Clone, Copy, Debug)]
pub(crate) struct StepArgs {
    /// `lr / (1 − β1^t)`.
    step_size: f64,
    /// `√(1 − β2^t)`.
    bias2_sqrt: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

/// Adam's step over CPU buffers `[values, grads, m, v]` ([`Adam::range`]) as
/// one pass, element by element as the CUDA path's libtorch calls compute it.
///
/// # Safety
/// `bufs` must be one [`Adam::range`] of live flat buffers, and nothing may
/// read or write those elements during the call: no libtorch call on them
/// and no other `fused_step` over an overlapping range (ranges that do not
/// overlap may be stepped on different threads at once).
pub(crate) unsafe fn fused_step(bufs: &[Tensor; 4], args: &StepArgs) {
    let n = bufs[0].numel();
    for t in bufs {
        assert!(
            t.device() == Device::Cpu
                && t.is_contiguous()
                && t.kind() == Kind::Float
                && t.numel() == n,
            "Adam's flat buffers are contiguous f32 of one length on the CPU"
        );
    }
    // SAFETY: the four tensors are views of distinct allocations made by
    // `Adam::new` (never resized or re-pointed: only their contents change),
    // each contiguous f32 of `n` elements on the CPU (checked above); the
    // caller guarantees that nothing else touches these elements meanwhile.
    let (p, g, m, v) = unsafe {
        (
            std::slice::from_raw_parts_mut(bufs[0].data_ptr() as *mut f32, n),
            std::slice::from_raw_parts_mut(bufs[1].data_ptr() as *mut f32, n),
            std::slice::from_raw_parts_mut(bufs[2].data_ptr() as *mut f32, n),
            std::slice::from_raw_parts_mut(bufs[3].data_ptr() as *mut f32, n),
        )
    };
    step_slices(p, g, m, v, None, args);
}

/// Adam's step over slices of the flat buffers (values, gradients, first and
/// second moments; one length): [`fused_step`]'s pass, for a caller that
/// holds the buffers' elements as slices (`crate::ppo::native`). With
/// `scale`, each gradient is first multiplied by it in place (gradient
/// clipping's `g *= coef`, the same product as a separate pass).
///
/// Element-wise IEEE f32 without FMA, so the AVX2 copy that runs where the
/// CPU has it gives the same bits as the baseline one.
pub(crate) fn step_slices(
    p: &mut [f32],
    g: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    scale: Option<f32>,
    args: &StepArgs,
) {
    assert!(
        g.len() == p.len() && m.len() == p.len() && v.len() == p.len(),
        "Adam's slices have one length"
    );
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        unsafe { step_avx2(p, g, m, v, scale, args) };
        return;
    }
    step_body(p, g, m, v, scale, args);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn step_avx2(
    p: &mut [f32],
    g: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    scale: Option<f32>,
    args: &StepArgs,
) {
    step_body(p, g, m, v, scale, args);
}

#[inline(always)]
fn step_body(
    p: &mut [f32],
    g: &mut [f32],
    m: &mut [f32],
    v: &mut [f32],
    scale: Option<f32>,
    args: &StepArgs,
) {
    let w1 = (1.0 - args.beta1) as f32;
    let b2 = args.beta2 as f32;
    let w2 = (1.0 - args.beta2) as f32;
    let bias2_sqrt = args.bias2_sqrt as f32;
    let eps = args.eps as f32;
    let neg_step = -args.step_size as f32;
    let update = |p: &mut f32, g: f32, m: &mut f32, v: &mut f32| {
        *m += w1 * (g - *m); // lerp(m, g, 1 − β1), weight below ½
        *v = *v * b2 + (g * w2) * g;
        let denom = v.sqrt() / bias2_sqrt + eps;
        *p += (*m * neg_step) / denom;
    };
    let it = p
        .iter_mut()
        .zip(g.iter_mut())
        .zip(m.iter_mut())
        .zip(v.iter_mut());
    match scale {
        Some(c) => it.for_each(|(((p, g), m), v)| {
            *g *= c;
            update(p, *g, m, v)
        }),
        None => it.for_each(|(((p, g), m), v)| update(p, *g, m, v)),
    }
}

/// `flat[off..off + len]` viewed in `like`'s shape.
fn view_of(flat: &Tensor, (off, len): (i64, i64), like: &Tensor) -> Tensor {
    flat.narrow(0, off, len).view(like.size().as_slice())
}

impl Adam {
    /// Adam over `params` (float tensors on one device, each requiring grad):
    /// moves their values into one flat buffer and their gradients into
    /// another (values unchanged; gradients accumulated so far are dropped).
    pub(crate) fn new(params: &[Tensor], beta1: f64, beta2: f64, eps: f64) -> Adam {
        let device = params.first().map_or(Device::Cpu, Tensor::device);
        let mut spans = Vec::with_capacity(params.len());
        let mut total = 0i64;
        for p in params {
            assert_eq!(p.kind(), Kind::Float, "Adam takes f32 parameters");
            assert_eq!(p.device(), device, "Adam's parameters share one device");
            assert!(p.requires_grad(), "Adam's parameters require grad");
            spans.push((total, p.numel() as i64));
            total += p.numel() as i64;
        }
        let zeros = || Tensor::zeros([total], (Kind::Float, device));
        let (values, grads, m_flat, v_flat) = (zeros(), zeros(), zeros(), zeros());
        let params: Vec<Tensor> = params.iter().map(Tensor::shallow_clone).collect();
        tch::no_grad(|| {
            for (p, &span) in params.iter().zip(&spans) {
                let view = view_of(&values, span, p);
                view.shallow_clone().copy_(p);
                p.shallow_clone().set_data(&view);
            }
        });
        let m = params
            .iter()
            .zip(&spans)
            .map(|(p, &s)| view_of(&m_flat, s, p))
            .collect();
        let v = params
            .iter()
            .zip(&spans)
            .map(|(p, &s)| view_of(&v_flat, s, p))
            .collect();
        let mut adam = Adam {
            params,
            values,
            grads,
            m_flat,
            v_flat,
            m,
            v,
            spans,
            step: 0,
            beta1,
            beta2,
            eps,
        };
        adam.give_grads();
        adam
    }

    /// Makes every parameter's `.grad` a view of `grads` (zero): a backward
    /// pass of zero through every parameter defines the gradients that are
    /// not yet defined, then each is re-pointed at its span.
    fn give_grads(&mut self) {
        if self.params.is_empty() {
            return;
        }
        let zero = self
            .params
            .iter()
            .map(|p| p.sum(Kind::Float) * 0.0)
            .reduce(|a, b| a + b)
            .expect("at least one parameter");
        zero.backward();
        tch::no_grad(|| {
            let _ = self.grads.zero_();
            for (p, &span) in self.params.iter().zip(&self.spans) {
                p.grad().set_data(&view_of(&self.grads, span, p));
            }
        });
    }

    /// Restores any view that something else replaced, keeping its values:
    /// a parameter's data (e.g. a `set_data` elsewhere) or gradient (e.g. a
    /// gradient set to undefined and recreated by the next backward pass).
    fn check_views(&mut self) {
        let elem = std::mem::size_of::<f32>();
        let base_values = self.values.data_ptr() as usize;
        let base_grads = self.grads.data_ptr() as usize;
        let mut regive = false;
        for (p, &(off, _)) in self.params.iter().zip(&self.spans) {
            let at = off as usize * elem;
            if p.data_ptr() as usize != base_values + at {
                tch::no_grad(|| {
                    let view = view_of(&self.values, (off, p.numel() as i64), p);
                    view.shallow_clone().copy_(p);
                    p.shallow_clone().set_data(&view);
                });
            }
            let g = p.grad();
            if !g.defined() || g.data_ptr() as usize != base_grads + at {
                regive = true;
            }
        }
        if regive {
            // Keep the gradients that are there: copy them into their spans.
            let kept: Vec<Option<Tensor>> = self
                .params
                .iter()
                .map(|p| {
                    let g = p.grad();
                    g.defined().then(|| g.detach().copy())
                })
                .collect();
            self.give_grads();
            tch::no_grad(|| {
                for ((p, &span), g) in self.params.iter().zip(&self.spans).zip(kept) {
                    if let Some(g) = g {
                        view_of(&self.grads, span, p).copy_(&g);
                    }
                }
            });
        }
    }

    /// Zeroes every gradient (one call over the flat buffer).
    pub(crate) fn zero_grad(&mut self) {
        self.check_views();
        let _ = self.grads.zero_();
    }

    /// Every gradient, flat: the buffer the parameters' `.grad` views share
    /// (scale it in place to scale them all).
    pub(crate) fn flat_grads(&mut self) -> &Tensor {
        self.check_views();
        &self.grads
    }

    /// One step with learning rate `lr` over every parameter's `.grad()`.
    /// A parameter whose gradient is zero does not move (its moments decay).
    pub(crate) fn step(&mut self, lr: f64) {
        let args = self.begin_step(lr);
        if self.params.is_empty() {
            return;
        }
        if self.values.device() == Device::Cpu {
            // SAFETY: the whole buffers, on this thread, between libtorch calls.
            unsafe { fused_step(&self.range(0, self.values.numel() as i64), &args) };
            return;
        }
        let (b1, b2) = (self.beta1, self.beta2);
        tch::no_grad(|| {
            let g = &self.grads;
            let _ = self.m_flat.lerp_(g, 1.0 - b1);
            let _ = self.v_flat.g_mul_scalar_(b2);
            let _ = self.v_flat.addcmul_(&(g * (1.0 - b2)), g);
            let mut denom = self.v_flat.sqrt();
            let _ = denom.g_div_scalar_(args.bias2_sqrt).g_add_scalar_(self.eps);
            let _ = self
                .values
                .addcdiv_(&(&self.m_flat * -args.step_size), &denom);
        });
    }

    /// Counts a step and returns its arguments, for a step taken in parts
    /// ([`Adam::range`], [`fused_step`]) on several threads.
    pub(crate) fn begin_step(&mut self, lr: f64) -> StepArgs {
        self.check_views();
        self.step += 1;
        self.args_at(self.step, lr)
    }

    /// Values, gradients and moments of the flat elements `[from, to)`
    /// (views of the flat buffers): a part of a step for [`fused_step`].
    pub(crate) fn range(&self, from: i64, to: i64) -> [Tensor; 4] {
        [&self.values, &self.grads, &self.m_flat, &self.v_flat]
            .map(|t| t.narrow(0, from, to - from))
    }

    /// The four flat buffers as slices `[values, grads, m, v]`, after the
    /// views are checked, for a step computed outside libtorch
    /// (`crate::ppo::native`).
    ///
    /// # Safety
    /// The parameters' tensors (the VarStore's, the networks' handles) alias
    /// the values, and their `.grad`s the gradients: while the slices live,
    /// no libtorch call may read or write any parameter or its gradient.
    pub(crate) unsafe fn slices(&mut self) -> [&mut [f32]; 4] {
        self.check_views();
        let n = self.values.numel();
        [&self.values, &self.grads, &self.m_flat, &self.v_flat].map(|t| {
            assert!(
                t.device() == Device::Cpu
                    && t.is_contiguous()
                    && t.kind() == Kind::Float
                    && t.numel() == n,
                "Adam's flat buffers are contiguous f32 of one length on the CPU"
            );
            // SAFETY: four distinct allocations made by `Adam::new`, each
            // contiguous f32 of `n` elements on the CPU (checked), borrowed
            // mutably through `self` for the slices' life; the caller keeps
            // libtorch off them meanwhile.
            unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
        })
    }

    /// Counts `steps` steps taken outside [`Adam::begin_step`] (their
    /// arguments from [`Adam::args_at`]).
    pub(crate) fn count_steps(&mut self, steps: i64) {
        self.step += steps;
    }

    /// The arguments of step number `t` (from 1) at learning rate `lr`.
    pub(crate) fn args_at(&self, t: i64, lr: f64) -> StepArgs {
        let t = t as f64;
        StepArgs {
            step_size: lr / (1.0 - self.beta1.powf(t)),
            bias2_sqrt: (1.0 - self.beta2.powf(t)).sqrt(),
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
        }
    }

    /// The flat offset where parameter `i` starts (the total for `i` = the
    /// number of parameters).
    pub(crate) fn offset(&self, i: usize) -> i64 {
        self.spans
            .get(i)
            .map_or(self.values.numel() as i64, |s| s.0)
    }
    /// The step count as a tensor (for saving).
    pub(crate) fn step_tensor(&self) -> Tensor {
        Tensor::from_slice(&[self.step])
            .to_kind(Kind::Int64)
            .to_device(Device::Cpu)
    }

    /// The state under names `{prefix}m{i}`, `{prefix}v{i}` and
    /// `{prefix}step`, on the CPU (libtorch's named-tensor format), each a
    /// tensor of its own (not a view of the flat buffers).
    pub(crate) fn named_state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.m.len() + 1);
        for (i, (m, v)) in self.m.iter().zip(&self.v).enumerate() {
            out.push((format!("{prefix}m{i}"), owned_cpu(m)));
            out.push((format!("{prefix}v{i}"), owned_cpu(v)));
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

/// `t`'s values in a CPU tensor of their own: a view of a flat buffer would
/// take the whole buffer into a saved file.
pub(crate) fn owned_cpu(t: &Tensor) -> Tensor {
    t.detach().to_device(Device::Cpu).copy()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `torch.optim.Adam`'s step per tensor, in libtorch calls: the reference
    /// the fused pass must agree with.
    fn reference_step(p: &Tensor, g: &Tensor, m: &mut Tensor, v: &mut Tensor, t: i64, lr: f64) {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-5);
        let step_size = lr / (1.0 - b1.powf(t as f64));
        let bias2_sqrt = (1.0 - b2.powf(t as f64)).sqrt();
        tch::no_grad(|| {
            let _ = m.lerp_(g, 1.0 - b1);
            let _ = v.g_mul_scalar_(b2);
            let _ = v.addcmul_(&(g * (1.0 - b2)), g);
            let denom = v.sqrt() / bias2_sqrt + eps;
            let _ = p.shallow_clone().addcdiv_(&(&*m * -step_size), &denom);
        });
    }

    fn params() -> Vec<Tensor> {
        tch::manual_seed(3);
        [vec![7, 5], vec![7], vec![3, 7], vec![1]]
            .iter()
            .map(|s| {
                Tensor::randn(s.as_slice(), (Kind::Float, Device::Cpu)).set_requires_grad(true)
            })
            .collect()
    }

    fn loss(ps: &[Tensor], x: &Tensor) -> Tensor {
        let h = x.linear(&ps[0], Some(&ps[1])).tanh();
        (h.linear(&ps[2], None::<&Tensor>) * &ps[3])
            .square()
            .mean(Kind::Float)
    }

    #[test]
    fn the_fused_step_agrees_with_torchs_adam_per_tensor() {
        let ps = params();
        let reference: Vec<Tensor> = ps.iter().map(|p| p.detach().copy()).collect();
        let mut m: Vec<Tensor> = ps.iter().map(Tensor::zeros_like).collect();
        let mut v: Vec<Tensor> = ps.iter().map(Tensor::zeros_like).collect();
        let mut adam = Adam::new(&ps, 0.9, 0.999, 1e-5);
        for (p, r) in ps.iter().zip(&reference) {
            assert_eq!(
                Vec::<f32>::try_from(&p.detach().view([-1])).unwrap(),
                Vec::<f32>::try_from(&r.view([-1])).unwrap(),
                "values kept"
            );
        }
        for t in 1..=5 {
            let x = Tensor::randn([4, 5], (Kind::Float, Device::Cpu));
            adam.zero_grad();
            loss(&ps, &x).backward();
            // The reference's gradients, from its own copy of the parameters.
            let rs: Vec<Tensor> = reference
                .iter()
                .map(|r| r.detach().set_requires_grad(true))
                .collect();
            loss(&rs, &x).backward();
            let flat: Vec<f32> = Vec::try_from(adam.flat_grads()).unwrap();
            let cat: Vec<f32> = rs
                .iter()
                .flat_map(|r| Vec::<f32>::try_from(&r.grad().view([-1])).unwrap())
                .collect();
            let d = flat
                .iter()
                .zip(&cat)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            // Bit for bit at step 1; later the parameters differ by rounding.
            assert!(
                flat.len() == cat.len() && (d == 0.0 || t > 1 && d < 1e-5),
                "step {t}: the flat buffer holds every gradient (off by {d})"
            );
            adam.step(0.05);
            for i in 0..ps.len() {
                reference_step(&reference[i], &rs[i].grad(), &mut m[i], &mut v[i], t, 0.05);
            }
            for (p, r) in ps.iter().zip(&reference) {
                let d = (p.detach() - r).abs().max().double_value(&[]);
                assert!(
                    d < 1e-6,
                    "step {t}: fused and per-tensor Adam differ by {d}"
                );
            }
        }
        assert_eq!(adam.step, 5);
    }

    #[test]
    fn a_replaced_gradient_or_parameter_is_taken_back_into_the_flat_buffers() {
        let ps = params();
        let mut adam = Adam::new(&ps, 0.9, 0.999, 1e-5);
        let x = Tensor::randn([4, 5], (Kind::Float, Device::Cpu));
        loss(&ps, &x).backward();
        let before: Vec<f32> = Vec::try_from(adam.flat_grads()).unwrap();
        // Something gives parameter 2 a gradient tensor of its own, and
        // parameter 0 new values in a tensor of their own.
        let own = ps[2].grad().detach().copy();
        ps[2].grad().set_data(&own);
        let fresh = Tensor::ones([7, 5], (Kind::Float, Device::Cpu));
        ps[0].shallow_clone().set_data(&fresh);
        let after: Vec<f32> = Vec::try_from(adam.flat_grads()).unwrap();
        assert_eq!(before, after, "the replaced gradient's values are kept");
        let values: Vec<f32> = Vec::try_from(&adam.values.narrow(0, 0, 35)).unwrap();
        assert_eq!(
            values,
            vec![1.0; 35],
            "the new parameter values are taken in"
        );
        // And the views hold again: a step moves the parameters themselves.
        let p0: Vec<f32> = Vec::try_from(&ps[0].detach().view([-1])).unwrap();
        adam.step(0.1);
        let p1: Vec<f32> = Vec::try_from(&ps[0].detach().view([-1])).unwrap();
        assert_ne!(p0, p1, "the step moved parameter 0");
        adam.zero_grad();
        loss(&ps, &x).backward();
        let g2: Vec<f32> = Vec::try_from(&ps[2].grad().view([-1])).unwrap();
        let flat: Vec<f32> = Vec::try_from(&adam.flat_grads().narrow(0, 42, 21)).unwrap();
        assert_eq!(
            g2, flat,
            "parameter 2's gradient is a view of the flat buffer again"
        );
    }
}
