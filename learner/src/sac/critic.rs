//! Twin Q critics (clipped double Q, Fujimoto et al. 2018, as in SAC) and their Polyak targets.
//!
//! The two critics are independent MLPs Q_k(s, a) with ReLU, evaluated together: every layer
//! holds both critics' weights as `[2, fan_in, fan_out]`, so one batched matmul (`baddbmm`)
//! computes both, halving the number of libtorch calls without changing the arithmetic.
//!
//! With `layer_norm`, each hidden layer's pre-activation is layer-normalised (learned gain and
//! offset per critic) before the ReLU, as RLPD (Ball et al. 2023) does: the output is then at
//! most the output layer's weight norm times sqrt(width) whatever the input, so an action or state
//! far from the data cannot be valued arbitrarily high, and the actor cannot chase such values.

use super::policy::linear_vars;
use super::rng::Stream;
use tch::{Device, Kind, Tensor, nn::VarStore};

pub const N_CRITICS: i64 = 2;

#[derive(Debug)]
pub struct TwinCritic {
    pub vs: VarStore,
    /// (weight `[2, in, out]`, bias `[2, 1, out]`) per layer, output layer last.
    layers: Vec<(Tensor, Tensor)>,
    /// (gain, offset) `[2, 1, width]` of each hidden layer's normalisation; empty without it.
    norms: Vec<(Tensor, Tensor)>,
}

const LAYER_NORM_EPS: f64 = 1e-5;

impl TwinCritic {
    /// Online critics (trainable) or target critics (`trainable = false`, never given grads),
    /// with hidden-layer normalisation when `layer_norm` (its gains start at 1 and offsets at 0,
    /// so `rng` is drawn from exactly as without it).
    pub fn new(
        device: Device,
        obs_dim: i64,
        act_dim: i64,
        hidden: &[i64],
        rng: &mut Stream,
        trainable: bool,
        layer_norm: bool,
    ) -> Self {
        let vs = VarStore::new(device);
        let mut layers = Vec::with_capacity(hidden.len() + 1);
        let mut fan_in = obs_dim + act_dim;
        for (i, &h) in hidden.iter().chain(std::iter::once(&1)).enumerate() {
            layers.push(linear_vars(
                &vs,
                &format!("l{i}"),
                &[N_CRITICS],
                fan_in,
                h,
                rng,
                trainable,
            ));
            fan_in = h;
        }
        let norms = if layer_norm {
            hidden
                .iter()
                .enumerate()
                .map(|(i, &h)| {
                    let path = vs.root() / format!("ln{i}");
                    let shape = [N_CRITICS, 1, h];
                    if trainable {
                        (path.ones("gain", &shape), path.zeros("offset", &shape))
                    } else {
                        (
                            path.ones_no_train("gain", &shape),
                            path.zeros_no_train("offset", &shape),
                        )
                    }
                })
                .collect()
        } else {
            Vec::new()
        };
        Self { vs, layers, norms }
    }

    /// Both critics' values `[2, batch, 1]` for observations `[batch, |S|]` and actions
    /// `[batch, |A|]`.
    pub fn forward(&self, obs: &Tensor, act: &Tensor) -> Tensor {
        self.forward_with(obs, act, false)
    }

    /// As [`TwinCritic::forward`]; with `detach_params` the parameters are used as constants,
    /// so a backward pass yields gradients with respect to the inputs only (the actor loss:
    /// no wasted weight gradients, and the critic's gradients stay untouched).
    pub fn forward_with(&self, obs: &Tensor, act: &Tensor, detach_params: bool) -> Tensor {
        let x = Tensor::cat(&[obs, act], 1);
        let batch = x.size()[0];
        let width = x.size()[1];
        let mut h = x.unsqueeze(0).expand([N_CRITICS, batch, width], false);
        let last = self.layers.len() - 1;
        for (i, (w, b)) in self.layers.iter().enumerate() {
            h = if detach_params {
                b.detach().baddbmm(&h, &w.detach(), 1.0, 1.0)
            } else {
                b.baddbmm(&h, w, 1.0, 1.0)
            };
            if i < last {
                if let Some((gain, offset)) = self.norms.get(i) {
                    let width = h.size()[2];
                    let normed = h.layer_norm(
                        [width],
                        None::<&Tensor>,
                        None::<&Tensor>,
                        LAYER_NORM_EPS,
                        false,
                    );
                    h = if detach_params {
                        normed * gain.detach() + offset.detach()
                    } else {
                        normed * gain + offset
                    };
                }
                // In place: neither baddbmm's nor the affine step's backward needs its output.
                let _ = h.relu_();
            }
        }
        h
    }

    /// [`TwinCritic::forward`] without autograd, keeping what [`TwinCritic::backward`] needs:
    /// `x` is the critics' input `[batch, |S| + |A|]` (observation, then action). Returns the
    /// values `[2, batch, 1]`.
    pub(crate) fn forward_taped(&self, x: &Tensor) -> (Tensor, CriticTape) {
        tch::no_grad(|| {
            let (batch, width) = (x.size()[0], x.size()[1]);
            let mut h = x.unsqueeze(0).expand([N_CRITICS, batch, width], false);
            let last = self.layers.len() - 1;
            let mut tape = CriticTape {
                inputs: Vec::with_capacity(self.layers.len()),
                normed: Vec::new(),
                outputs: Vec::with_capacity(last),
            };
            for (i, (w, b)) in self.layers.iter().enumerate() {
                let z = b.baddbmm(&h, w, 1.0, 1.0);
                tape.inputs.push(h);
                if i == last {
                    return (z, tape);
                }
                let mut a = match self.norms.get(i) {
                    Some((gain, offset)) => {
                        let (normed, rstd) = normalise(&z);
                        let a = &normed * gain + offset;
                        tape.normed.push((normed, rstd));
                        a
                    }
                    None => z,
                };
                let _ = a.relu_();
                tape.outputs.push(a.shallow_clone());
                h = a;
            }
            unreachable!("a critic has an output layer")
        })
    }

    /// The backward pass of [`TwinCritic::forward_taped`] for `dq` = dL/dQ `[2, batch, 1]`.
    /// With `param_grads`, each parameter's gradient is written (not added) into its `.grad`
    /// (the optimiser's flat buffer). With `input_cols = Some((start, len))`, returns dL/dx for
    /// those input columns summed over the two critics, `[batch, len]`.
    pub(crate) fn backward(
        &self,
        tape: &CriticTape,
        dq: &Tensor,
        param_grads: bool,
        input_cols: Option<(i64, i64)>,
    ) -> Option<Tensor> {
        tch::no_grad(|| {
            let mut dz = dq.shallow_clone();
            for i in (0..self.layers.len()).rev() {
                let (w, b) = &self.layers[i];
                let input = &tape.inputs[i];
                if param_grads {
                    let _ = input.transpose(1, 2).bmm_out(&w.grad(), &dz);
                    let _ = dz.sum_intlist_out(&b.grad(), [1i64].as_slice(), true, None::<Kind>);
                }
                if i == 0 {
                    return input_cols.map(|(start, len)| {
                        dz.bmm(&w.narrow(1, start, len).transpose(1, 2))
                            .sum_dim_intlist(0, false, None::<Kind>)
                    });
                }
                // Back through layer i - 1's ReLU and normalisation.
                let dh = dz.bmm(&w.transpose(1, 2));
                let da = tape.outputs[i - 1].threshold_backward(&dh, 0.0);
                dz = match self.norms.get(i - 1) {
                    Some((gain, offset)) => {
                        let (normed, rstd) = &tape.normed[i - 1];
                        if param_grads {
                            let dims = [1i64].as_slice();
                            let _ = (&da * normed).sum_intlist_out(
                                &gain.grad(),
                                dims,
                                true,
                                None::<Kind>,
                            );
                            let _ = da.sum_intlist_out(&offset.grad(), dims, true, None::<Kind>);
                        }
                        normalise_backward(&(da * gain), normed, rstd)
                    }
                    None => da,
                };
            }
            None
        })
    }

    /// The elementwise minimum of the two critics, `[batch, 1]`.
    pub fn min_q(q: &Tensor) -> Tensor {
        q.amin(0, false)
    }

    /// The parameters in layer order (weight, bias, weight, ...), then the normalisations'
    /// (gain, offset, gain, ...).
    pub fn params(&self) -> Vec<Tensor> {
        self.layers
            .iter()
            .chain(&self.norms)
            .flat_map(|(w, b)| [w.shallow_clone(), b.shallow_clone()])
            .collect()
    }

    /// Copies all parameters from `src` (same architecture).
    pub fn copy_from(&self, src: &TwinCritic) {
        polyak_update(&self.params(), &src.params(), 1.0);
    }
}

/// What [`TwinCritic::backward`] needs from its forward pass.
#[derive(Debug)]
pub(crate) struct CriticTape {
    /// Each layer's input `[2, batch, fan_in]`.
    inputs: Vec<Tensor>,
    /// Each hidden layer's normalised pre-activation and 1 / std (with layer norm).
    normed: Vec<(Tensor, Tensor)>,
    /// Each hidden layer's output after the ReLU.
    outputs: Vec<Tensor>,
}

/// Layer normalisation over the last dimension without affine: (normed, 1 / std).
fn normalise(z: &Tensor) -> (Tensor, Tensor) {
    let (var, mean) = z.var_mean_correction([-1i64].as_slice(), 0, true);
    let rstd = (var + LAYER_NORM_EPS).rsqrt();
    ((z - mean) * &rstd, rstd)
}

/// dL/dz of [`normalise`] from dL/dnormed: rstd (g - mean(g) - n mean(g n)).
fn normalise_backward(grad: &Tensor, normed: &Tensor, rstd: &Tensor) -> Tensor {
    let dims = [-1i64].as_slice();
    let mean_g = grad.mean_dim(dims, true, None::<Kind>);
    let mean_gn = (grad * normed).mean_dim(dims, true, None::<Kind>);
    (grad - mean_g - normed * mean_gn) * rstd
}

/// target <- (1 - tau) target + tau source, in place and without autograd (one fused `lerp_`
/// per tensor).
pub fn polyak_update(target: &[Tensor], source: &[Tensor], tau: f64) {
    assert_eq!(target.len(), source.len(), "polyak: parameter lists differ");
    tch::no_grad(|| {
        for (t, s) in target.iter().zip(source) {
            let _ = t.shallow_clone().lerp_(s, tau);
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn polyak_arithmetic() {
        let t = Tensor::from_slice(&[1.0f32, 2.0, -4.0]);
        let s = Tensor::from_slice(&[3.0f32, 2.0, 0.0]);
        polyak_update(&[t.shallow_clone()], &[s.shallow_clone()], 0.25);
        let got = Vec::<f32>::try_from(&t).unwrap();
        // 0.75 * t + 0.25 * s
        assert_eq!(got, vec![1.5, 2.0, -3.0]);
        // tau = 0.005 repeated n times leaves (1 - tau)^n of the gap.
        let t = Tensor::from_slice(&[0.0f64]);
        let s = Tensor::from_slice(&[1.0f64]);
        for _ in 0..100 {
            polyak_update(&[t.shallow_clone()], &[s.shallow_clone()], 0.005);
        }
        let gap = 1.0 - t.double_value(&[0]);
        assert!((gap - 0.995f64.powi(100)).abs() < 1e-12, "{gap}");
    }

    /// The batched evaluation equals two separate MLPs built from the same weights.
    #[test]
    fn twin_forward_equals_two_separate_mlps() {
        let mut rng = Stream::new(1, 0);
        let c = TwinCritic::new(Device::Cpu, 3, 2, &[8, 8], &mut rng, true, false);
        let obs = Tensor::randn([5, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([5, 2], (Kind::Float, Device::Cpu));
        let q = c.forward(&obs, &act);
        assert_eq!(q.size(), [2, 5, 1]);
        let p = c.params();
        let x = Tensor::cat(&[&obs, &act], 1);
        for k in 0..2 {
            let mut h = x.shallow_clone();
            for l in 0..3 {
                h = h.matmul(&p[2 * l].get(k)) + p[2 * l + 1].get(k);
                if l < 2 {
                    h = h.relu();
                }
            }
            let d = (h - q.get(k)).abs().max().double_value(&[]);
            assert!(d < 1e-6, "critic {k}: {d}");
        }
        let m = TwinCritic::min_q(&q);
        assert_eq!(m.size(), [5, 1]);
    }

    /// With layer normalisation the value of inputs a thousand times larger than the data's stays
    /// within the bound the output layer allows; without it, it scales with the input.
    #[test]
    fn layer_norm_bounds_the_value_of_far_inputs() {
        let obs = Tensor::randn([64, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([64, 2], (Kind::Float, Device::Cpu));
        let max_q = |c: &TwinCritic, k: f64| {
            c.forward(&(&obs * k), &(&act * k))
                .abs()
                .max()
                .double_value(&[])
        };
        let build = |layer_norm| {
            let mut rng = Stream::new(1, 0);
            TwinCritic::new(Device::Cpu, 3, 2, &[16, 16], &mut rng, true, layer_norm)
        };
        let (plain, normed) = (build(false), build(true));
        assert_eq!(normed.params().len(), plain.params().len() + 4);
        assert!(max_q(&plain, 1000.0) > 100.0 * max_q(&plain, 1.0));
        let (out_w, out_b) = &normed.layers[2];
        // |Q| <= |w| sqrt(width) + |b| for unit-variance, zero-mean features, gain 1, offset 0.
        let bound = out_w.square().sum(Kind::Float).sqrt().double_value(&[]) * 16f64.sqrt()
            + out_b.abs().max().double_value(&[]);
        assert!(
            max_q(&normed, 1000.0) <= bound,
            "{} > {bound}",
            max_q(&normed, 1000.0)
        );
    }

    #[test]
    fn detached_forward_gives_no_parameter_gradients() {
        let mut rng = Stream::new(1, 0);
        let c = TwinCritic::new(Device::Cpu, 3, 1, &[8], &mut rng, true, true);
        let obs = Tensor::randn([4, 3], (Kind::Float, Device::Cpu));
        let act = Tensor::randn([4, 1], (Kind::Float, Device::Cpu)).set_requires_grad(true);
        c.forward_with(&obs, &act, true).sum(Kind::Float).backward();
        assert!(act.grad().defined());
        assert!(c.params().iter().all(|p| !p.grad().defined()));
    }
}
