//! The actor: a tanh-squashed diagonal Gaussian policy (SAC, Haarnoja et al. 2018, appendix C).
//!
//! An MLP with ReLU maps the observation to the mean and log standard deviation of a Gaussian
//! over the pre-squash action u; the action is a = tanh(u) in (-1, 1)^|A|. Its log density
//! follows from the change of variables:
//!
//! ```text
//! log pi(a|s) = sum_i [ log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2) ]
//! ```
//!
//! with `log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2 u))`, which stays finite when tanh
//! saturates (Stable-Baselines3 adds 1e-6 inside the log instead; the two agree wherever
//! 1 - tanh(u)^2 >> 1e-6). log sigma is clamped to [-20, 2] as in Stable-Baselines3.

use super::rng::Stream;
use tch::{Device, Kind, Tensor, nn::VarStore};

pub const LOG_STD_MIN: f64 = -20.0;
pub const LOG_STD_MAX: f64 = 2.0;
const HALF_LOG_TWO_PI: f64 = 0.918_938_533_204_672_7;

/// Creates a linear layer's weight `[fan_in, fan_out]` and bias `[fan_out]` in `vs` under
/// `name`, initialised like PyTorch's `nn.Linear` (both U(-1/sqrt(fan_in), 1/sqrt(fan_in)))
/// from `rng`, so initialisation does not depend on libtorch's global generator.
pub(crate) fn linear_vars(
    vs: &VarStore,
    name: &str,
    shape_prefix: &[i64],
    fan_in: i64,
    fan_out: i64,
    rng: &mut Stream,
    trainable: bool,
) -> (Tensor, Tensor) {
    let bound = 1.0 / (fan_in as f32).sqrt();
    let path = vs.root() / name;
    let mut make = |leaf: &str, dims: Vec<i64>| {
        let n: i64 = dims.iter().product();
        let data: Vec<f32> = (0..n).map(|_| rng.uniform(-bound, bound)).collect();
        let mut v = if trainable {
            path.zeros(leaf, &dims)
        } else {
            path.zeros_no_train(leaf, &dims)
        };
        let src = Tensor::from_slice(&data)
            .view(dims.as_slice())
            .to_device(vs.device());
        tch::no_grad(|| v.copy_(&src));
        v
    };
    let mut wd = shape_prefix.to_vec();
    wd.extend([fan_in, fan_out]);
    let mut bd = shape_prefix.to_vec();
    if !shape_prefix.is_empty() {
        bd.push(1);
    }
    bd.push(fan_out);
    let w = make("weight", wd);
    let b = make("bias", bd);
    (w, b)
}

/// The policy network and its own VarStore.
#[derive(Debug)]
pub struct Actor {
    pub vs: VarStore,
    hidden: Vec<(Tensor, Tensor)>,
    /// One layer producing [mu, log_std] side by side (equivalent to two heads).
    head: (Tensor, Tensor),
    act_dim: i64,
}

impl Actor {
    pub fn new(
        device: Device,
        obs_dim: i64,
        act_dim: i64,
        hidden: &[i64],
        rng: &mut Stream,
    ) -> Self {
        let vs = VarStore::new(device);
        let mut layers = Vec::with_capacity(hidden.len());
        let mut fan_in = obs_dim;
        for (i, &h) in hidden.iter().enumerate() {
            layers.push(linear_vars(
                &vs,
                &format!("l{i}"),
                &[],
                fan_in,
                h,
                rng,
                true,
            ));
            fan_in = h;
        }
        // mu and log_std heads are separate nn.Linear in SB3; each row gets the same init.
        let head = linear_vars(&vs, "head", &[], fan_in, 2 * act_dim, rng, true);
        Self {
            vs,
            hidden: layers,
            head,
            act_dim,
        }
    }

    pub fn act_dim(&self) -> i64 {
        self.act_dim
    }

    /// Makes the untrained actor output about `mean` (tanh space, each clamped to +-0.95) with
    /// pre-squash standard deviation `std` (one value for all dimensions, or one each) for any
    /// state: the head's weights shrink by 100 so the hidden features barely move the output,
    /// and its biases carry the prior. Either part may be left as initialised (empty).
    pub fn set_prior(&mut self, mean: &[f64], std: &[f64]) {
        let a = self.act_dim as usize;
        let (w, b) = &mut self.head;
        tch::no_grad(|| {
            let _ = w.g_mul_scalar_(0.01);
            if mean.len() == a {
                let mu: Vec<f32> = mean
                    .iter()
                    .map(|m| m.clamp(-0.95, 0.95).atanh() as f32)
                    .collect();
                let src = Tensor::from_slice(&mu).to_device(b.device());
                b.narrow(0, 0, a as i64).copy_(&src);
            }
            if std.len() == 1 || std.len() == a {
                let log_std: Vec<f32> = (0..a)
                    .map(|i| std[i.min(std.len() - 1)].ln() as f32)
                    .collect();
                let src = Tensor::from_slice(&log_std).to_device(b.device());
                b.narrow(0, a as i64, a as i64).copy_(&src);
            }
        });
    }

    /// Mean and clamped log standard deviation of u, each `[batch, |A|]`.
    pub fn forward(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let mut x = obs.shallow_clone();
        for (w, b) in &self.hidden {
            // In place: addmm's backward does not need its output, so relu may overwrite it.
            x = b.addmm(&x, w);
            let _ = x.relu_();
        }
        let out = self.head.1.addmm(&x, &self.head.0);
        let mu = out.narrow(1, 0, self.act_dim);
        let log_std = out
            .narrow(1, self.act_dim, self.act_dim)
            .clamp(LOG_STD_MIN, LOG_STD_MAX);
        (mu, log_std)
    }

    /// [`Actor::forward`] without autograd, keeping what [`Actor::backward`] needs. Returns
    /// mu and the log standard deviation before its clamp, each `[batch, |A|]`.
    pub(crate) fn forward_taped(&self, obs: &Tensor) -> (Tensor, Tensor, ActorTape) {
        tch::no_grad(|| {
            let mut tape = ActorTape {
                inputs: Vec::with_capacity(self.hidden.len() + 1),
            };
            let mut x = obs.shallow_clone();
            for (w, b) in &self.hidden {
                let mut h = b.addmm(&x, w);
                let _ = h.relu_();
                tape.inputs.push(x);
                x = h;
            }
            let out = self.head.1.addmm(&x, &self.head.0);
            tape.inputs.push(x);
            let mu = out.narrow(1, 0, self.act_dim);
            let raw_log_std = out.narrow(1, self.act_dim, self.act_dim);
            (mu, raw_log_std, tape)
        })
    }

    /// The backward pass of [`Actor::forward_taped`] for `d_out` = dL/d[mu, raw log std]
    /// `[batch, 2 |A|]`: every parameter's gradient is written (not added) into its `.grad`.
    pub(crate) fn backward(&self, tape: &ActorTape, d_out: &Tensor) {
        tch::no_grad(|| {
            let layers: Vec<&(Tensor, Tensor)> = self
                .hidden
                .iter()
                .chain(std::iter::once(&self.head))
                .collect();
            let mut dz = d_out.shallow_clone();
            for i in (0..layers.len()).rev() {
                let (w, b) = layers[i];
                let input = &tape.inputs[i];
                let _ = input.transpose(0, 1).mm_out(&w.grad(), &dz);
                let _ = dz.sum_intlist_out(&b.grad(), [0i64].as_slice(), false, None::<Kind>);
                if i > 0 {
                    // The input of layer i is layer i - 1's ReLU output.
                    dz = input.threshold_backward(&dz.mm(&w.transpose(0, 1)), 0.0);
                }
            }
        })
    }

    /// Reparameterised sample a = tanh(mu + sigma * noise) and its log density `[batch, 1]`.
    pub fn sample(&self, obs: &Tensor, noise: &Tensor) -> (Tensor, Tensor) {
        let (mu, log_std) = self.forward(obs);
        squashed_gaussian(&mu, &log_std, noise)
    }

    /// The deterministic action tanh(mu) used for evaluation.
    pub fn deterministic(&self, obs: &Tensor) -> Tensor {
        self.forward(obs).0.tanh()
    }

    pub fn trainable(&self) -> Vec<Tensor> {
        self.vs.trainable_variables()
    }
}

/// What [`Actor::backward`] needs from its forward pass: each layer's input.
#[derive(Debug)]
pub(crate) struct ActorTape {
    inputs: Vec<Tensor>,
}

/// a = tanh(mu + exp(log_std) * noise) and log pi(a) summed over action dimensions, `[batch, 1]`.
pub fn squashed_gaussian(mu: &Tensor, log_std: &Tensor, noise: &Tensor) -> (Tensor, Tensor) {
    let u = mu + log_std.exp() * noise;
    // log N(u; mu, sigma) with (u - mu) / sigma = noise.
    let gauss = noise.square() * -0.5 - log_std - HALF_LOG_TWO_PI;
    // -log(1 - tanh(u)^2) = 2 (softplus(-2u) + u - log 2).
    let neg_log_det = ((-&u * 2.0).softplus() + &u - std::f64::consts::LN_2) * 2.0;
    let log_prob = (gauss + neg_log_det).sum_dim_intlist(1, true, Kind::Float);
    (u.tanh(), log_prob)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn normal_log_pdf(x: f64, mu: f64, sigma: f64) -> f64 {
        -0.5 * ((x - mu) / sigma).powi(2) - sigma.ln() - HALF_LOG_TWO_PI
    }

    /// The log density against the change of variables computed numerically: log p_u(u) minus
    /// the log of a finite-difference derivative of tanh, in f64.
    #[test]
    fn log_prob_matches_finite_difference_change_of_variables() {
        let mu = [0.3f64, -1.2, 2.5];
        let log_std = [-0.5f64, 0.4, -1.5];
        let noise = [0.7f64, -1.9, 0.2];
        let t = |v: &[f64]| Tensor::from_slice(v).view([1, 3]).to_kind(Kind::Double);
        let (a, lp) = squashed_gaussian(&t(&mu), &t(&log_std), &t(&noise));
        let mut expected = 0.0;
        for i in 0..3 {
            let s = log_std[i].exp();
            let u = mu[i] + s * noise[i];
            let h = 1e-6;
            let dtanh = ((u + h).tanh() - (u - h).tanh()) / (2.0 * h);
            expected += normal_log_pdf(u, mu[i], s) - dtanh.ln();
            let ai = a.double_value(&[0, i as i64]);
            assert!((ai - u.tanh()).abs() < 1e-12);
        }
        let got = lp.double_value(&[0, 0]);
        assert!((got - expected).abs() < 1e-6, "{got} vs {expected}");
    }

    /// Monte Carlo: the density integrates to one over (-1, 1), and a histogram of samples
    /// matches exp(log pi) (one dimension, mu = 0.4, sigma = 0.8).
    #[test]
    fn density_integrates_to_one_and_matches_samples() {
        let (mu, ls) = (0.4f64, 0.8f64.ln());
        // Density on a grid via the tensor code: invert a -> u = atanh(a), noise = (u-mu)/sigma.
        let n = 20_000;
        let grid: Vec<f64> = (0..n)
            .map(|i| -1.0 + (i as f64 + 0.5) * 2.0 / n as f64)
            .collect();
        let noise: Vec<f64> = grid.iter().map(|a| (a.atanh() - mu) / ls.exp()).collect();
        let col = |v: Vec<f64>| Tensor::from_slice(&v).view([-1, 1]);
        let (_, lp) = squashed_gaussian(&col(vec![mu; n]), &col(vec![ls; n]), &col(noise));
        let dens: Vec<f64> = Vec::<f64>::try_from(lp.exp().view([-1])).unwrap();
        let integral: f64 = dens.iter().sum::<f64>() * 2.0 / n as f64;
        assert!((integral - 1.0).abs() < 1e-3, "integral {integral}");
        // Probability of a < 0 by samples vs by the density.
        let mut rng = Stream::new(3, 0);
        let mut z = vec![0.0f32; 200_000];
        rng.fill_normal(&mut z);
        let frac = z
            .iter()
            .filter(|&&e| (mu + ls.exp() * f64::from(e)).tanh() < 0.0)
            .count() as f64
            / z.len() as f64;
        let p_neg: f64 = dens[..n / 2].iter().sum::<f64>() * 2.0 / n as f64;
        assert!((frac - p_neg).abs() < 5e-3, "{frac} vs {p_neg}");
    }

    #[test]
    fn actor_shapes_and_deterministic_action() {
        let mut rng = Stream::new(0, 0);
        let actor = Actor::new(Device::Cpu, 3, 2, &[16, 16], &mut rng);
        let obs = Tensor::from_slice(&[0.1f32, 0.2, 0.3, 0.0, -1.0, 4.0]).view([2, 3]);
        let (a, lp) = actor.sample(&obs, &Tensor::zeros([2, 2], (Kind::Float, Device::Cpu)));
        assert_eq!(a.size(), [2, 2]);
        assert_eq!(lp.size(), [2, 1]);
        // With zero noise the sample is the deterministic action.
        let d = actor.deterministic(&obs);
        assert!((a - d).abs().max().double_value(&[]) < 1e-7);
        assert_eq!(actor.trainable().len(), 6);
    }
}
