//! Adam with a state that checkpoints can save and restore.
//!
//! tch's `nn::Optimizer` hides its moment estimates, so a resumed run would restart Adam from
//! zero moments and diverge from the uninterrupted run. This is PyTorch's `torch.optim.Adam`
//! (single-tensor path, no weight decay, no amsgrad) written with in-place tensor ops.

use tch::Tensor;

#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Steps taken (PyTorch's per-parameter `step`, shared here).
    pub steps: u64,
    params: Vec<Tensor>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
}

impl Adam {
    /// Adam over `params` (shallow clones of trainable variables) with PyTorch's defaults
    /// beta = (0.9, 0.999), eps = 1e-8.
    pub fn new(params: Vec<Tensor>, lr: f64) -> Self {
        let m = params.iter().map(Tensor::zeros_like).collect();
        let v = params.iter().map(Tensor::zeros_like).collect();
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            steps: 0,
            params,
            m,
            v,
        }
    }

    /// Zeroes the gradients of the parameters.
    pub fn zero_grad(&mut self) {
        for p in &mut self.params {
            p.zero_grad();
        }
    }

    /// One update from the accumulated gradients.
    pub fn step(&mut self) {
        self.steps += 1;
        let t = self.steps as f64;
        let bc1 = 1.0 - self.beta1.powf(t);
        let bc2_sqrt = (1.0 - self.beta2.powf(t)).sqrt();
        let step_size = self.lr / bc1;
        tch::no_grad(|| {
            for ((p, m), v) in self.params.iter_mut().zip(&mut self.m).zip(&mut self.v) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let _ = m.lerp_(&g, 1.0 - self.beta1);
                let _ = v.lerp_(&g.square(), 1.0 - self.beta2);
                let mut denom = v.sqrt();
                let _ = denom.g_div_scalar_(bc2_sqrt).g_add_scalar_(self.eps);
                let _ = p.g_sub_(&(&*m / denom).g_mul_scalar_(step_size));
            }
        });
    }

    /// Backward of `loss`, then a step (gradients are zeroed first).
    pub fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.step();
    }

    /// The moments as named tensors (`m.<i>`, `v.<i>`), for checkpoints.
    pub fn named_state(&self, prefix: &str) -> Vec<(String, Tensor)> {
        let mut out = Vec::with_capacity(2 * self.m.len());
        for (i, (m, v)) in self.m.iter().zip(&self.v).enumerate() {
            out.push((format!("{prefix}.m.{i}"), m.shallow_clone()));
            out.push((format!("{prefix}.v.{i}"), v.shallow_clone()));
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
        for (i, (m, v)) in self.m.iter_mut().zip(&mut self.v).enumerate() {
            for (name, dst) in [
                (format!("{prefix}.m.{i}"), &mut *m),
                (format!("{prefix}.v.{i}"), &mut *v),
            ] {
                let src = get(&name).ok_or_else(|| format!("tensor {name} is missing"))?;
                if src.size() != dst.size() {
                    return Err(format!(
                        "tensor {name} has shape {:?}, expected {:?}",
                        src.size(),
                        dst.size()
                    ));
                }
                tch::no_grad(|| dst.copy_(&src));
            }
        }
        self.steps = steps;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind, nn::OptimizerConfig};

    /// Same trajectory as tch's (libtorch's C++) Adam on a small quadratic.
    #[test]
    fn matches_libtorch_adam() {
        let vs_a = tch::nn::VarStore::new(Device::Cpu);
        let vs_b = tch::nn::VarStore::new(Device::Cpu);
        let init = Tensor::from_slice(&[1.0f32, -2.0, 0.5, 3.0]);
        let xa = vs_a.root().var_copy("x", &init);
        let xb = vs_b.root().var_copy("x", &init);
        let mut ours = Adam::new(vec![xa.shallow_clone()], 0.05);
        let mut theirs = tch::nn::Adam::default().build(&vs_b, 0.05).unwrap();
        let target = Tensor::from_slice(&[0.3f32, 0.1, -0.7, 2.0]);
        for _ in 0..50 {
            ours.backward_step(&(&xa - &target).square().sum(Kind::Float));
            theirs.backward_step(&(&xb - &target).square().sum(Kind::Float));
        }
        let diff = (&xa - &xb).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "max diff {diff}");
        let moved = (&xa - &init).abs().max().double_value(&[]);
        assert!(moved > 0.5, "Adam did not move: {moved}");
    }
}
