//! Adam with a state that checkpoints can save and restore.
//!
//! tch's `nn::Optimizer` hides its moment estimates, so a resumed run would restart Adam from
//! zero moments and diverge from the uninterrupted run. This is PyTorch's `torch.optim.Adam`
//! (single-tensor path, no weight decay, no amsgrad) written with in-place tensor ops on one flat
//! buffer per network, which is PyTorch's `foreach`/`fused` idea: a few calls per step, not a
//! few per tensor.

use tch::Tensor;

/// Where each parameter lives in a flat buffer: (offset, element count, shape).
type Layout = Vec<(i64, i64, Vec<i64>)>;

/// Moves `params` into one new contiguous buffer, values kept: each tensor is rebound
/// (`set_data`) to its slice of the buffer, so every holder of the parameter (its `VarStore`,
/// the network) now reads and writes the buffer. An update of the whole network is then one
/// libtorch call on the buffer instead of one per tensor, which is most of the per-update
/// overhead at these sizes. Returns the buffer and the layout.
pub fn flatten_params(params: &[Tensor]) -> (Tensor, Layout) {
    let Some(first) = params.first() else {
        return (Tensor::zeros([0], tch::kind::FLOAT_CPU), Vec::new());
    };
    let mut layout = Vec::with_capacity(params.len());
    let mut offset = 0;
    for p in params {
        let n = p.numel() as i64;
        layout.push((offset, n, p.size()));
        offset += n;
    }
    let flat = Tensor::zeros([offset], (first.kind(), first.device()));
    tch::no_grad(|| {
        for (p, (off, n, shape)) in params.iter().zip(&layout) {
            let slice = flat.narrow(0, *off, *n);
            slice.shallow_clone().copy_(&p.reshape([-1]));
            p.shallow_clone().set_data(&slice.view(shape.as_slice()));
        }
    });
    (flat, layout)
}

/// Views of `flat`'s slices in `layout`'s shapes.
fn views(flat: &Tensor, layout: &Layout) -> Vec<Tensor> {
    layout
        .iter()
        .map(|(off, n, shape)| flat.narrow(0, *off, *n).view(shape.as_slice()))
        .collect()
}

#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Steps taken (PyTorch's per-parameter `step`, shared here).
    pub steps: u64,
    /// The parameters, gradients and both moments, each one flat buffer in the same layout.
    params: Tensor,
    grads: Tensor,
    m: Tensor,
    v: Tensor,
    layout: Layout,
}

impl Adam {
    /// Adam over `params` (shallow clones of variables) with PyTorch's defaults
    /// beta = (0.9, 0.999), eps = 1e-8. The parameters are moved into one flat buffer (see
    /// [`flatten_params`]) and their gradients into another: autograd accumulates into an
    /// existing gradient in place, so once each `.grad` is a view of the buffer, every
    /// backward pass fills the buffer and the step is a handful of whole-buffer operations.
    pub fn new(params: Vec<Tensor>, lr: f64) -> Self {
        let (flat, layout) = flatten_params(&params);
        let grads = flat.zeros_like();
        let trainable: Vec<&Tensor> = params.iter().filter(|p| p.requires_grad()).collect();
        if !trainable.is_empty() {
            // A zero-valued backward creates each `.grad`, which is then rebound to the buffer.
            let touch = trainable
                .iter()
                .map(|p| p.sum(p.kind()) * 0.0)
                .reduce(|a, b| a + b);
            if let Some(touch) = touch {
                touch.backward();
            }
            for (p, (off, n, shape)) in params.iter().zip(&layout) {
                if p.requires_grad() {
                    p.grad()
                        .set_data(&grads.narrow(0, *off, *n).view(shape.as_slice()));
                }
            }
            let _ = tch::no_grad(|| grads.shallow_clone().zero_());
        }
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            steps: 0,
            m: flat.zeros_like(),
            v: flat.zeros_like(),
            params: flat,
            grads,
            layout,
        }
    }

    /// The flat parameter buffer (every parameter is a view of it).
    pub fn flat_params(&self) -> Tensor {
        self.params.shallow_clone()
    }

    /// The flat gradient buffer (every parameter's `.grad` is a view of it).
    pub fn flat_grads(&self) -> Tensor {
        self.grads.shallow_clone()
    }

    /// Zeroes the gradients of the parameters.
    pub fn zero_grad(&mut self) {
        tch::no_grad(|| {
            let _ = self.grads.zero_();
        });
    }

    /// One update from the accumulated gradients (PyTorch's arithmetic, on all parameters at
    /// once).
    pub fn step(&mut self) {
        self.steps += 1;
        let t = self.steps as f64;
        let bc1 = 1.0 - self.beta1.powf(t);
        let bc2_sqrt = (1.0 - self.beta2.powf(t)).sqrt();
        let step_size = self.lr / bc1;
        if self.fused_step(step_size, bc2_sqrt) {
            return;
        }
        tch::no_grad(|| {
            let g = &self.grads;
            let _ = self.m.lerp_(g, 1.0 - self.beta1);
            let _ = self.v.lerp_(&g.square(), 1.0 - self.beta2);
            let mut denom = self.v.sqrt();
            let _ = denom.g_div_scalar_(bc2_sqrt).g_add_scalar_(self.eps);
            let _ = self
                .params
                .g_sub_(&(&self.m / denom).g_mul_scalar_(step_size));
        });
    }

    /// The step as one pass over the four buffers, where they are contiguous f32 on the CPU
    /// (else `false`, and `step` runs libtorch's ops): the nine libtorch calls each read and
    /// write a whole buffer, and at 170,000 parameters they were 7 % of a SAC update.
    fn fused_step(&mut self, step_size: f64, bc2_sqrt: f64) -> bool {
        let buffers = [&self.params, &self.grads, &self.m, &self.v];
        let n = self.params.numel();
        if buffers.iter().any(|t| {
            t.device() != tch::Device::Cpu
                || t.kind() != tch::Kind::Float
                || !t.is_contiguous()
                || t.numel() != n
        }) {
            return false;
        }
        let c = AdamConstants {
            w1: (1.0 - self.beta1) as f32,
            w2: (1.0 - self.beta2) as f32,
            bc2_sqrt: bc2_sqrt as f32,
            eps: self.eps as f32,
            step_size: step_size as f32,
        };
        // SAFETY: the four buffers are distinct allocations (each made by `zeros` /
        // `zeros_like` in `new`) of `n` contiguous f32 on the CPU, checked above, and nothing
        // else touches them during the step (`&mut self`).
        unsafe {
            let p = std::slice::from_raw_parts_mut(self.params.data_ptr() as *mut f32, n);
            let g = std::slice::from_raw_parts(self.grads.data_ptr() as *const f32, n);
            let m = std::slice::from_raw_parts_mut(self.m.data_ptr() as *mut f32, n);
            let v = std::slice::from_raw_parts_mut(self.v.data_ptr() as *mut f32, n);
            #[cfg(target_arch = "x86_64")]
            {
                let _flushed = DenormalsFlushed::new();
                if std::arch::is_x86_feature_detected!("avx2") {
                    adam_pass_avx2(p, g, m, v, &c);
                } else {
                    adam_pass(p, g, m, v, &c);
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            adam_pass(p, g, m, v, &c);
        }
        true
    }

    /// Backward of `loss`, then a step (gradients are zeroed first).
    pub fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.step();
    }

    /// The moments as named tensors (`m.<i>`, `v.<i>`, one per parameter), for checkpoints.
    pub fn named_state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.layout.len());
        for (i, (m, v)) in views(&self.m, &self.layout)
            .into_iter()
            .zip(views(&self.v, &self.layout))
            .enumerate()
        {
            out.push((format!("{prefix}.m.{i}"), m));
            out.push((format!("{prefix}.v.{i}"), v));
        }
        out
    }

    /// Restores moments written by [`Adam::named_state`]; errors name the missing or misshapen
    /// tensor.
    pub fn load_state(
        &mut self,
        prefix: &str,
        get: &dyn Fn(&str) -> Option<Tensor>,
        steps: u64,
    ) -> Result<(), String> {
        for (i, (m, v)) in views(&self.m, &self.layout)
            .into_iter()
            .zip(views(&self.v, &self.layout))
            .enumerate()
        {
            for (name, dst) in [
                (format!("{prefix}.m.{i}"), m),
                (format!("{prefix}.v.{i}"), v),
            ] {
                let src = get(&name).ok_or_else(|| format!("tensor {name} is missing"))?;
                if src.size() != dst.size() {
                    return Err(format!(
                        "tensor {name} has shape {:?}, expected {:?}",
                        src.size(),
                        dst.size()
                    ));
                }
                tch::no_grad(|| dst.shallow_clone().copy_(&src));
            }
        }
        self.steps = steps;
        Ok(())
    }
}

/// Flush-to-zero and denormals-are-zero on this thread while it lives (the previous MXCSR is
/// restored on drop). The second moments of parameters whose gradients are tiny or zero decay
/// into the denormal range (v shrinks by beta2 per step), where every x86 operation on them is
/// about a hundred times slower: on Pendulum this made Adam a quarter of the update. Values
/// below 1.2e-38 contribute nothing to a step of size ~1e-4 anyway.
#[cfg(target_arch = "x86_64")]
struct DenormalsFlushed {
    saved: u32,
}

#[cfg(target_arch = "x86_64")]
impl DenormalsFlushed {
    const FTZ_DAZ: u32 = (1 << 15) | (1 << 6);

    fn new() -> Self {
        let mut saved: u32 = 0;
        // SAFETY: stmxcsr stores the 32-bit SSE control/status register to the given address;
        // ldmxcsr loads it. Only the flush bits change; exceptions stay masked as they were.
        unsafe {
            std::arch::asm!("stmxcsr [{}]", in(reg) &mut saved, options(nostack, preserves_flags));
            let flushed = saved | Self::FTZ_DAZ;
            std::arch::asm!("ldmxcsr [{}]", in(reg) &flushed, options(nostack, preserves_flags));
        }
        Self { saved }
    }
}

#[cfg(target_arch = "x86_64")]
impl Drop for DenormalsFlushed {
    fn drop(&mut self) {
        // SAFETY: restores the register saved in `new`.
        unsafe {
            std::arch::asm!("ldmxcsr [{}]", in(reg) &self.saved, options(nostack, preserves_flags));
        }
    }
}

struct AdamConstants {
    w1: f32,
    w2: f32,
    bc2_sqrt: f32,
    eps: f32,
    step_size: f32,
}

/// PyTorch's single-tensor Adam per element, in f32 as libtorch computes it for f32 tensors:
/// m = lerp(m, g, 1 - beta1), v = lerp(v, g^2, 1 - beta2),
/// p -= step_size m / (sqrt(v) / sqrt(1 - beta2^t) + eps).
#[inline(always)]
fn adam_pass(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: &AdamConstants) {
    for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
        *m += c.w1 * (g - *m);
        *v += c.w2 * (g * g - *v);
        *p -= *m / (v.sqrt() / c.bc2_sqrt + c.eps) * c.step_size;
    }
}

/// [`adam_pass`] compiled for AVX2 (eight lanes; the default target has four).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_pass_avx2(
    p: &mut [f32],
    g: &[f32],
    m: &mut [f32],
    v: &mut [f32],
    c: &AdamConstants,
) {
    adam_pass(p, g, m, v, c);
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, nn::OptimizerConfig};

    /// Same trajectory as tch's (libtorch's C++) Adam on a small quadratic in two tensors of
    /// different shapes (so the flat layout's offsets matter).
    /// The one-pass f32 step (fused) and libtorch's ops (taken for f64) agree.
    #[test]
    fn fused_step_matches_the_libtorch_ops() {
        let init = [0.5f64, -1.0, 2.0, 0.0, 3.0, -0.25, 1.5];
        let run = |kind: Kind| -> Vec<f64> {
            let p = Tensor::from_slice(&init)
                .to_kind(kind)
                .set_requires_grad(true);
            let mut opt = Adam::new(vec![p.shallow_clone()], 0.05);
            for step in 0..30 {
                let target = Tensor::from_slice(&[1.0f64, 0.0, -1.0, 2.0, 0.5, 0.0, -2.0])
                    .to_kind(kind)
                    * (1.0 + 0.1 * step as f64);
                opt.backward_step(&(&p - target).square().sum(kind));
            }
            Vec::<f64>::try_from(p.detach().to_kind(Kind::Double)).unwrap()
        };
        let (fused, ops) = (run(Kind::Float), run(Kind::Double));
        for (a, b) in fused.iter().zip(&ops) {
            assert!((a - b).abs() < 1e-5, "{fused:?} vs {ops:?}");
        }
        assert!((fused[0] - init[0]).abs() > 0.1, "Adam did not move");
    }

    #[test]
    fn matches_libtorch_adam() {
        let vs_a = tch::nn::VarStore::new(Device::Cpu);
        let vs_b = tch::nn::VarStore::new(Device::Cpu);
        let init_x = Tensor::from_slice(&[1.0f32, -2.0, 0.5, 3.0]);
        let init_w = Tensor::from_slice(&[0.2f32, -0.4, 1.5, 0.0, 2.5, -1.0]).view([2, 3]);
        let xa = vs_a.root().var_copy("x", &init_x);
        let wa = vs_a.root().var_copy("w", &init_w);
        let xb = vs_b.root().var_copy("x", &init_x);
        let wb = vs_b.root().var_copy("w", &init_w);
        let mut ours = Adam::new(vec![xa.shallow_clone(), wa.shallow_clone()], 0.05);
        let mut theirs = tch::nn::Adam::default().build(&vs_b, 0.05).unwrap();
        let target = Tensor::from_slice(&[0.3f32, 0.1, -0.7, 2.0]);
        let loss = |x: &Tensor, w: &Tensor| {
            (x - &target).square().sum(Kind::Float) + (w.sum(Kind::Float) - 1.0).square()
        };
        for _ in 0..50 {
            ours.backward_step(&loss(&xa, &wa));
            theirs.backward_step(&loss(&xb, &wb));
        }
        for (a, b, init) in [(&xa, &xb, &init_x), (&wa, &wb, &init_w)] {
            let diff = (a - b).abs().max().double_value(&[]);
            assert!(diff < 1e-5, "max diff {diff}");
            let moved = (a - init).abs().max().double_value(&[]);
            assert!(moved > 0.1, "Adam did not move: {moved}");
        }
    }

    /// The variables read and write the flat parameter buffer, and backward passes fill the
    /// flat gradient buffer (zeroed by `zero_grad`).
    #[test]
    fn parameters_and_gradients_live_in_the_flat_buffers() {
        let vs = tch::nn::VarStore::new(Device::Cpu);
        let x = vs.root().var_copy("x", &Tensor::from_slice(&[1.0f32, 2.0]));
        let w = vs
            .root()
            .var_copy("w", &Tensor::from_slice(&[3.0f32, 4.0, 5.0]));
        let mut opt = Adam::new(vec![x.shallow_clone(), w.shallow_clone()], 0.1);
        let flat = opt.flat_params();
        assert_eq!(
            Vec::<f32>::try_from(&flat).unwrap(),
            vec![1.0, 2.0, 3.0, 4.0, 5.0]
        );
        let _ = tch::no_grad(|| flat.shallow_clone().narrow(0, 2, 1).fill_(-7.0));
        assert_eq!(Vec::<f32>::try_from(&w).unwrap(), vec![-7.0, 4.0, 5.0]);
        let vars = vs.variables();
        assert_eq!(
            Vec::<f32>::try_from(&vars["w"]).unwrap(),
            vec![-7.0, 4.0, 5.0]
        );

        for round in 1..=2 {
            // d/dx sum(x^2) = 2x, d/dw sum(3w) = 3; a second backward without zeroing adds.
            ((&x * &x).sum(Kind::Float) + (&w * 3.0).sum(Kind::Float)).backward();
            let r = round as f32;
            assert_eq!(
                Vec::<f32>::try_from(&opt.flat_grads()).unwrap(),
                vec![2.0 * r, 4.0 * r, 3.0 * r, 3.0 * r, 3.0 * r],
                "round {round}"
            );
        }
        opt.zero_grad();
        assert_eq!(Vec::<f32>::try_from(&x.grad()).unwrap(), vec![0.0, 0.0]);
        opt.step();
        // A zero gradient moves nothing.
        assert_eq!(Vec::<f32>::try_from(&x).unwrap(), vec![1.0, 2.0]);
    }
}
