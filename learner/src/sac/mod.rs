//! Soft Actor-Critic (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications"),
//! the force-learning agent of paper section 4.4.2, with Stable-Baselines3's defaults
//! (`shared::config::SacConfig`).
//!
//! - [`policy`]: tanh-squashed Gaussian actor with the log-prob correction;
//! - [`critic`]: twin Q critics, Polyak-averaged targets;
//! - [`Sac::update`]: one gradient step, in Stable-Baselines3's order (entropy coefficient,
//!   critics, actor, targets);
//! - [`buffer`]: the preallocated replay buffer;
//! - [`train`]: the environment loop, evaluation and signal handling;
//! - [`checkpoint`]: atomic, verifiable checkpoint directories.
//!
//! Each network and log-alpha has its own `VarStore` and its own [`adam::Adam`] (an optimizer
//! steps every variable it was given, so sharing one would move the wrong parameters). All
//! randomness comes from the seeded [`rng::Stream`]s, so a run is a function of its seed.

pub mod adam;
pub mod buffer;
pub mod checkpoint;
pub mod critic;
pub mod policy;
pub mod rng;
pub mod train;

pub use buffer::{Batch, ReplayBuffer};
pub use checkpoint::CheckpointError;
pub use critic::{TwinCritic, polyak_update};
pub use policy::Actor;
pub use train::{Counters, Trainer, evaluate};

use adam::Adam;
use policy::squashed_gaussian;
use rng::Stream;
use shared::config::SacConfig;
use tch::{Device, Kind, Tensor, nn::VarStore};

/// Stream ids of one seed (see [`rng::Stream::new`]).
pub(crate) mod streams {
    pub const INIT: u64 = 0;
    pub const NOISE: u64 = 1;
    pub const SAMPLE: u64 = 2;
    pub const EXPLORE: u64 = 3;
    /// The policy noise of a stochastic evaluation trial (seeded by the trial's seed), apart from
    /// training's `NOISE` so that an evaluation inside a run leaves training's draws alone.
    pub const EVAL_NOISE: u64 = 4;
}

/// The device a config asks for: CUDA device 0 when `cuda` is set and CUDA is available.
pub fn select_device(cfg: &SacConfig) -> Device {
    if cfg.cuda && tch::Cuda::is_available() {
        Device::Cuda(0)
    } else {
        Device::Cpu
    }
}

/// Losses and coefficients of one update.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    /// Entropy-coefficient loss (0 when alpha is fixed).
    pub alpha_loss: f64,
    /// alpha used in this update (the value before its own step, as Stable-Baselines3).
    pub alpha: f64,
    /// Mean log pi(a|s) over the batch (-entropy estimate).
    pub mean_log_prob: f64,
    /// Mean over the batch of min_k Q_k(s, a~pi) (0 while the actor waits).
    pub q_pi: f64,
    /// Mean weighted squared distance of tanh(mu) from the prior action (0 without one).
    pub prior_deviation: f64,
}

impl UpdateStats {
    /// Adds `other` field by field (for means over many updates).
    pub fn accumulate(&mut self, other: &UpdateStats) {
        self.critic_loss += other.critic_loss;
        self.actor_loss += other.actor_loss;
        self.alpha_loss += other.alpha_loss;
        self.alpha += other.alpha;
        self.mean_log_prob += other.mean_log_prob;
        self.q_pi += other.q_pi;
        self.prior_deviation += other.prior_deviation;
    }

    /// Every field times `k`.
    pub fn scaled(mut self, k: f64) -> UpdateStats {
        for f in [
            &mut self.critic_loss,
            &mut self.actor_loss,
            &mut self.alpha_loss,
            &mut self.alpha,
            &mut self.mean_log_prob,
            &mut self.q_pi,
            &mut self.prior_deviation,
        ] {
            *f *= k;
        }
        self
    }
}

/// The SAC agent: networks, optimizers, entropy coefficient and the policy-noise stream.
#[derive(Debug)]
pub struct Sac {
    pub cfg: SacConfig,
    pub obs_dim: i64,
    pub act_dim: i64,
    pub device: Device,
    pub actor: Actor,
    pub critic: TwinCritic,
    pub critic_target: TwinCritic,
    /// The target critics' parameters as one flat buffer, in the online critics' layout, so
    /// the Polyak step is one call.
    critic_target_flat: Tensor,
    pub log_alpha_vs: VarStore,
    log_alpha: Tensor,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub alpha_opt: Adam,
    /// Target entropy (nats); -|A| unless configured.
    pub target_entropy: f64,
    pub noise_rng: Stream,
    /// Gradient updates done.
    pub updates: u64,
    /// The prior action and the regulariser's per-dimension factors, each `[1, |A|]`.
    prior: Option<(Tensor, Tensor)>,
    prior_dims_sum: f64,
    /// The environment's gate of state-dependent action dimensions (set by the trainer).
    pub gate: Option<crate::env::ActionGate>,
    noise_buf: Vec<f32>,
    act_buf: Vec<f32>,
    act_noise: Vec<f32>,
}

impl Sac {
    /// A fresh agent for `obs_dim` observations and `act_dim` actions in [-1, 1].
    pub fn new(cfg: &SacConfig, obs_dim: usize, act_dim: usize, seed: u64) -> Self {
        let device = select_device(cfg);
        let hidden: Vec<i64> = cfg.hidden.iter().map(|&h| i64::from(h)).collect();
        let (o, a) = (obs_dim as i64, act_dim as i64);
        let mut init = Stream::new(seed, streams::INIT);
        let mut actor = Actor::new(device, o, a, &hidden, &mut init);
        if cfg.has_prior() {
            actor.set_prior(&cfg.initial_action, &cfg.initial_std);
        }
        let ln = cfg.critic_layer_norm;
        let critic = TwinCritic::new(device, o, a, &hidden, &mut init, true, ln);
        let critic_target = TwinCritic::new(device, o, a, &hidden, &mut init, false, ln);
        critic_target.copy_from(&critic);
        let (critic_target_flat, _) = adam::flatten_params(&critic_target.params());
        let log_alpha_vs = VarStore::new(device);
        let log_alpha = if cfg.auto_entropy {
            log_alpha_vs.root().zeros("log_alpha", &[1])
        } else {
            log_alpha_vs.root().zeros_no_train("log_alpha", &[1])
        };
        tch::no_grad(|| {
            let _ = log_alpha.shallow_clone().fill_(cfg.initial_alpha.ln());
        });
        let lr = cfg.learning_rate;
        let (prior, prior_dims_sum) =
            if cfg.prior_weight > 0.0 && cfg.initial_action.len() == act_dim {
                let dims = if cfg.prior_dims.len() == act_dim {
                    cfg.prior_dims.clone()
                } else {
                    vec![1.0; act_dim]
                };
                let sum: f64 = dims.iter().sum();
                let row = |v: &[f64]| {
                    let v: Vec<f32> = v.iter().map(|&x| x as f32).collect();
                    Tensor::from_slice(&v).view([1, a]).to_device(device)
                };
                // The prior as the actor's clamped mean: tanh(atanh(clamp(a, +-0.95))).
                let clamped: Vec<f64> = cfg
                    .initial_action
                    .iter()
                    .map(|a| a.clamp(-0.95, 0.95))
                    .collect();
                (Some((row(&clamped), row(&dims))), sum.max(1e-12))
            } else {
                (None, 1.0)
            };
        Self {
            actor_opt: Adam::new(actor.trainable(), lr),
            critic_opt: Adam::new(critic.params(), lr),
            alpha_opt: Adam::new(vec![log_alpha.shallow_clone()], lr),
            target_entropy: cfg.target_entropy.unwrap_or(-(act_dim as f64)),
            cfg: cfg.clone(),
            obs_dim: o,
            act_dim: a,
            device,
            actor,
            critic,
            critic_target,
            critic_target_flat,
            log_alpha_vs,
            log_alpha,
            noise_rng: Stream::new(seed, streams::NOISE),
            updates: 0,
            prior,
            prior_dims_sum,
            gate: None,
            noise_buf: Vec::new(),
            act_buf: Vec::new(),
            act_noise: Vec::new(),
        }
    }

    /// The entropy coefficient alpha = exp(log_alpha).
    pub fn alpha(&self) -> f64 {
        self.log_alpha.double_value(&[0]).exp()
    }

    pub fn log_alpha(&self) -> &Tensor {
        &self.log_alpha
    }

    /// Writes the action in [-1, 1]^|A| for one observation into `out`: tanh(mu) when
    /// `deterministic`, else a sample of the policy. No autograd graph is built.
    pub fn act(&mut self, obs: &[f32], deterministic: bool, out: &mut [f32]) {
        let a = self.act_dim as usize;
        let x = Tensor::from_slice(obs)
            .view([1, self.obs_dim])
            .to_device(self.device);
        let (mu, log_std) = tch::no_grad(|| self.actor.forward(&x));
        // [mu, log_std] side by side, one copy out of libtorch.
        let both = Tensor::cat(&[mu, log_std], 1).to_device(Device::Cpu);
        self.act_buf.resize(2 * a, 0.0);
        both.copy_data(&mut self.act_buf, 2 * a);
        let (mu, log_std) = self.act_buf.split_at(a);
        if deterministic {
            for (o, m) in out.iter_mut().zip(mu) {
                *o = m.tanh();
            }
            return;
        }
        self.act_noise.resize(a, 0.0);
        self.noise_rng.fill_normal(&mut self.act_noise);
        for ((o, (m, ls)), e) in out
            .iter_mut()
            .zip(mu.iter().zip(log_std))
            .zip(&self.act_noise)
        {
            *o = (m + ls.exp() * e).tanh();
        }
    }

    /// One gradient step on `batch`, in Stable-Baselines3's order: the entropy coefficient
    /// (with the batch's log pi), the critics against the soft TD target, the actor against
    /// the updated critics, then the Polyak step of the targets.
    ///
    /// The critics' and the actor's gradients are computed by hand-written backward passes
    /// ([`TwinCritic::backward`], [`Actor::backward`]) written straight into the optimisers'
    /// flat gradient buffers, with no autograd graph: at these sizes libtorch's autograd
    /// bookkeeping, its gradient accumulation and the many small ops of the squashed Gaussian's
    /// backward were a fifth of the update. The arithmetic is autograd's (a test compares the
    /// two), except that the log density's derivative uses its closed form,
    /// d log pi / du = 2 tanh(u) from the Jacobian term, and the actor's loss needs the critics'
    /// gradient with respect to the action columns only.
    pub fn update(&mut self, batch: &Batch) -> UpdateStats {
        let b = batch.obs.size()[0];
        let a = self.act_dim;
        let n = b as f64;
        let noise = self.policy_noise(b);
        let eps = noise.get(0);
        let (mu, raw_log_std, actor_tape) = self.actor.forward_taped(&batch.obs);
        let train_actor = self.updates >= self.cfg.actor_delay;
        let alpha = self.entropy_coefficient();
        let (a_pi, logp_pi, log_std) = tch::no_grad(|| {
            let log_std = raw_log_std.clamp(policy::LOG_STD_MIN, policy::LOG_STD_MAX);
            let (a_pi, logp_pi) = squashed_gaussian(&mu, &log_std, &eps);
            (a_pi, logp_pi, log_std)
        });
        let mean_log_prob = logp_pi.mean(Kind::Float).double_value(&[]);
        let alpha_loss = if self.cfg.auto_entropy && train_actor {
            self.alpha_step(&logp_pi)
        } else {
            0.0
        };

        let target = self.soft_target(batch, &noise.get(1), alpha);
        let critic_loss = {
            let x = Tensor::cat(&[&batch.obs, &self.gated(&batch.actions, &batch.obs)], 1);
            let (q, tape) = self.critic.forward_taped(&x);
            let err = tch::no_grad(|| q - target.unsqueeze(0));
            // d/dQ of the mean over both critics' 2 b squared errors.
            let dq = tch::no_grad(|| &err * (1.0 / n));
            self.critic.backward(&tape, &dq, true, None);
            self.critic_opt.step();
            tch::no_grad(|| err.square().mean(Kind::Float)).double_value(&[])
        };

        let (mut actor_loss, mut q_pi_mean, mut prior_deviation) = (0.0, 0.0, 0.0);
        if train_actor {
            let weight = self.prior_weight_now();
            let d_out = tch::no_grad(|| {
                let a_gated = self.gated(&a_pi, &batch.obs);
                let x = Tensor::cat(&[&batch.obs, &a_gated], 1);
                let (q, tape) = self.critic.forward_taped(&x);
                let (q0, q1) = (q.get(0), q.get(1));
                let q_pi = q0.minimum(&q1);
                // d(-mean_b min(Q0, Q1)) / dQ_k, split evenly on a tie as `amin` does.
                let tie = q0.eq_tensor(&q1).to_kind(q.kind()) * 0.5;
                let dq = Tensor::stack(
                    &[
                        (q0.lt_tensor(&q1).to_kind(q.kind()) + &tie) * (-1.0 / n),
                        (q1.lt_tensor(&q0).to_kind(q.kind()) + tie) * (-1.0 / n),
                    ],
                    0,
                );
                let d_gated = self
                    .critic
                    .backward(&tape, &dq, false, Some((self.obs_dim, a)))
                    .expect("the critics return the action columns' gradient");
                let d_action = self.gated(&d_gated, &batch.obs);
                let entropy_term = (&logp_pi * alpha).mean(Kind::Float).double_value(&[]);
                q_pi_mean = q_pi.mean(Kind::Float).double_value(&[]);
                let mut loss = entropy_term - q_pi_mean;
                // u = mu + sigma eps, a = tanh(u); log pi has d/du = 2 tanh(u), d/dlog sigma = -1.
                let du = &d_action * (-a_pi.square() + 1.0) + &a_pi * (2.0 * alpha / n);
                let mut d_mu = du.shallow_clone();
                if let Some((prior, dims)) = &self.prior
                    && weight > 0.0
                {
                    let mean = mu.tanh();
                    let gap = &mean - prior;
                    let deviation = (gap.square() * dims).sum_dim_intlist(1, false, Kind::Float)
                        / self.prior_dims_sum;
                    prior_deviation = deviation.mean(Kind::Float).double_value(&[]);
                    // TD3+BC's scaling: the term is comparable to the Q term whatever the reward scale.
                    let scale = weight * q_pi.abs().mean(Kind::Float).double_value(&[]).max(1e-3);
                    loss += prior_deviation * scale;
                    let k = 2.0 * scale / (n * self.prior_dims_sum);
                    d_mu += gap * dims * (-mean.square() + 1.0) * k;
                }
                actor_loss = loss;
                let in_range = raw_log_std
                    .ge(policy::LOG_STD_MIN)
                    .logical_and(&raw_log_std.le(policy::LOG_STD_MAX))
                    .to_kind(raw_log_std.kind());
                let d_log_std = (du * log_std.exp() * &eps - alpha / n) * in_range;
                Tensor::cat(&[d_mu, d_log_std], 1)
            });
            self.actor.backward(&actor_tape, &d_out);
            self.actor_opt.step();
        }

        self.finish_update();
        UpdateStats {
            critic_loss,
            actor_loss,
            alpha_loss,
            alpha,
            mean_log_prob,
            q_pi: q_pi_mean,
            prior_deviation,
        }
    }

    /// [`Sac::update`] through libtorch's autograd: the reference the hand-written backward
    /// passes are tested against.
    #[cfg(test)]
    fn update_autograd(&mut self, batch: &Batch) -> UpdateStats {
        let noise = self.policy_noise(batch.obs.size()[0]);
        let (mu, log_std) = self.actor.forward(&batch.obs);
        let (a_pi, logp_pi) = squashed_gaussian(&mu, &log_std, &noise.get(0));
        let mean_log_prob = logp_pi.mean(Kind::Float).double_value(&[]);
        let train_actor = self.updates >= self.cfg.actor_delay;

        let alpha = self.entropy_coefficient();
        let alpha_loss = if self.cfg.auto_entropy && train_actor {
            self.alpha_step(&logp_pi.detach())
        } else {
            0.0
        };

        let target = self.soft_target(batch, &noise.get(1), alpha);
        let q = self
            .critic
            .forward(&batch.obs, &self.gated(&batch.actions, &batch.obs));
        // 0.5 * sum_k mse(Q_k, y) over the two critics = mean over both of (Q - y)^2.
        let critic_loss = (q - target.unsqueeze(0)).square().mean(Kind::Float);
        self.critic_opt.backward_step(&critic_loss);

        let (mut actor_loss, mut q_pi_mean, mut prior_deviation) = (0.0, 0.0, 0.0);
        if train_actor {
            let a_pi = self.gated(&a_pi, &batch.obs);
            let q_pi = TwinCritic::min_q(&self.critic.forward_with(&batch.obs, &a_pi, true));
            let mut loss = (logp_pi * alpha - &q_pi).mean(Kind::Float);
            q_pi_mean = q_pi.mean(Kind::Float).double_value(&[]);
            let weight = self.prior_weight_now();
            if let Some((prior, dims)) = &self.prior
                && weight > 0.0
            {
                let deviation =
                    ((mu.tanh() - prior).square() * dims).sum_dim_intlist(1, false, Kind::Float)
                        / self.prior_dims_sum;
                let deviation = deviation.mean(Kind::Float);
                prior_deviation = deviation.double_value(&[]);
                // TD3+BC's scaling: the term is comparable to the Q term whatever the reward scale.
                let scale = weight * q_pi.abs().mean(Kind::Float).double_value(&[]).max(1e-3);
                loss += deviation * scale;
            }
            self.actor_opt.backward_step(&loss);
            actor_loss = loss.double_value(&[]);
        }

        self.finish_update();
        UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            actor_loss,
            alpha_loss,
            alpha,
            mean_log_prob,
            q_pi: q_pi_mean,
            prior_deviation,
        }
    }

    /// The policy noise of one update, `[2, batch, |A|]`: for the actions on s, then on s'.
    fn policy_noise(&mut self, batch: i64) -> Tensor {
        let a = self.act_dim;
        self.noise_buf.resize((2 * batch * a) as usize, 0.0);
        self.noise_rng.fill_normal(&mut self.noise_buf);
        Tensor::from_slice(&self.noise_buf)
            .view([2, batch, a])
            .to_device(self.device)
    }

    /// The alpha an update uses: the tuned value before its own step, or the fixed one.
    fn entropy_coefficient(&self) -> f64 {
        if self.cfg.auto_entropy {
            self.alpha()
        } else {
            self.cfg.initial_alpha
        }
    }

    /// The critics' soft TD target `[batch, 1]` from the target critics and the actor's
    /// sample on s' (with `noise_next`), capped at the ceiling when there is one.
    fn soft_target(&self, batch: &Batch, noise_next: &Tensor, alpha: f64) -> Tensor {
        tch::no_grad(|| {
            let (a_next, logp_next) = self.actor.sample(&batch.next_obs, noise_next);
            let a_next = self.gated(&a_next, &batch.next_obs);
            let q_next = TwinCritic::min_q(&self.critic_target.forward(&batch.next_obs, &a_next));
            let y = match &batch.discount {
                None => td_target(
                    &batch.rewards,
                    &batch.terminated,
                    &q_next,
                    &logp_next,
                    self.cfg.gamma,
                    alpha,
                ),
                Some(discount) => n_step_td_target(
                    &batch.rewards,
                    &batch.terminated,
                    &q_next,
                    &logp_next,
                    discount,
                    alpha,
                ),
            };
            match self.target_ceiling(alpha) {
                Some(ceiling) => y.clamp_max(ceiling),
                None => y,
            }
        })
    }

    /// The Polyak step of the target critics, and the update count.
    fn finish_update(&mut self) {
        polyak_update(
            &[self.critic_target_flat.shallow_clone()],
            &[self.critic_opt.flat_params()],
            self.cfg.tau,
        );
        self.updates += 1;
    }

    /// `act` `[batch, |A|]` as the critics see it: the gated dimensions times the gate's
    /// observation component (unchanged without a gate).
    pub fn gated(&self, act: &Tensor, obs: &Tensor) -> Tensor {
        let Some(g) = &self.gate else {
            return act.shallow_clone();
        };
        let b = act.size()[0];
        let (lo, n) = (g.dims.start as i64, g.dims.len() as i64);
        let options = (act.kind(), act.device());
        let mask = Tensor::cat(
            &[
                Tensor::ones([b, lo], options),
                obs.narrow(1, g.obs_index as i64, 1).expand([b, n], false),
                Tensor::ones([b, self.act_dim - lo - n], options),
            ],
            1,
        );
        act * mask
    }

    /// The largest soft TD target the rewards allow at entropy coefficient `alpha`:
    /// `target_max` plus the discounted entropy bonus, `alpha H` per step, with H the most
    /// entropy the policy has: the target entropy when alpha is tuned (it holds the policy
    /// there), else the uniform policy's `|A| ln 2`, and never less than 0 (`None` without
    /// `target_max`).
    pub fn target_ceiling(&self, alpha: f64) -> Option<f64> {
        let entropy = if self.cfg.auto_entropy {
            self.target_entropy
        } else {
            self.act_dim as f64 * std::f64::consts::LN_2
        };
        self.cfg
            .target_max
            .map(|m| m + alpha * entropy.max(0.0) / (1.0 - self.cfg.gamma))
    }

    /// The prior regulariser's weight at the next actor update (`prior_weight`, faded linearly
    /// over `prior_decay` actor updates).
    pub fn prior_weight_now(&self) -> f64 {
        let w = self.cfg.prior_weight;
        match self.cfg.prior_decay {
            0 => w,
            n => {
                let actor_updates = self.updates.saturating_sub(self.cfg.actor_delay);
                w * (1.0 - actor_updates as f64 / n as f64).max(0.0)
            }
        }
    }

    /// One Adam step of log alpha on J(alpha) = -log_alpha (log pi + target_entropy), with
    /// `log_prob` `[batch, 1]` treated as a constant. alpha rises when the policy's entropy
    /// (-log pi) is below the target and falls when it is above. Returns the loss.
    pub fn alpha_step(&mut self, log_prob: &Tensor) -> f64 {
        let loss = -(&self.log_alpha * (log_prob + self.target_entropy)).mean(Kind::Float);
        self.alpha_opt.backward_step(&loss);
        loss.double_value(&[])
    }
}

/// The soft TD target y = r + gamma (1 - terminated) (min_k Q'_k(s', a') - alpha log pi(a'|s')),
/// all `[batch, 1]`. Truncated transitions carry `terminated = 0` and bootstrap.
pub fn td_target(
    rewards: &Tensor,
    terminated: &Tensor,
    q_next_min: &Tensor,
    log_prob_next: &Tensor,
    gamma: f64,
    alpha: f64,
) -> Tensor {
    let v_next = q_next_min - log_prob_next * alpha;
    rewards + (-terminated + 1.0) * v_next * gamma
}

/// The n-step soft TD target y = R + discount (1 - terminated) (min_k Q'_k(s_n, a') - alpha log
/// pi(a'|s_n)), with R the discounted sum of the row's rewards and `discount` its gamma^n, all
/// `[batch, 1]`. The entropy bonuses of the intermediate steps are left out, as in the n-step
/// SAC of DrQ-v2: they belong to the behaviour policy's actions, not the current policy's.
pub fn n_step_td_target(
    returns: &Tensor,
    terminated: &Tensor,
    q_next_min: &Tensor,
    log_prob_next: &Tensor,
    discount: &Tensor,
    alpha: f64,
) -> Tensor {
    let v_next = q_next_min - log_prob_next * alpha;
    returns + (-terminated + 1.0) * v_next * discount
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_cfg() -> SacConfig {
        SacConfig {
            hidden: vec![32, 32],
            batch_size: 16,
            cuda: false,
            ..SacConfig::default()
        }
    }

    /// The critics' target takes each row's own discount where the batch has one: gamma
    /// everywhere gives the one-step target, 0 leaves the rewards alone.
    #[test]
    fn soft_target_uses_the_rows_discount() {
        let sac = Sac::new(&small_cfg(), 3, 1, 4);
        let mut buf = ReplayBuffer::new(64, 3, 1);
        for i in 0..64 {
            let x = i as f32 / 64.0;
            buf.push(&[x, -x, 0.5], &[x - 0.5], -x, &[x, x, 0.1], i % 10 == 0);
        }
        let one = buf.sample(16, &mut Stream::new(0, 1), Device::Cpu);
        let noise = Tensor::from_slice(&[0.3f32; 16]).view([16, 1]);
        let with = |d: f64| Batch {
            obs: one.obs.shallow_clone(),
            actions: one.actions.shallow_clone(),
            rewards: one.rewards.shallow_clone(),
            next_obs: one.next_obs.shallow_clone(),
            terminated: one.terminated.shallow_clone(),
            discount: Some(Tensor::full([16, 1], d, (Kind::Float, Device::Cpu))),
        };
        let y1 = sac.soft_target(&one, &noise, 0.1);
        let y_gamma = sac.soft_target(&with(sac.cfg.gamma), &noise, 0.1);
        assert!(y1.allclose(&y_gamma, 1e-6, 1e-6, false));
        let y0 = sac.soft_target(&with(0.0), &noise, 0.1);
        assert!(y0.allclose(&one.rewards, 1e-6, 1e-6, false));
        assert!(!y1.allclose(&y0, 1e-3, 1e-3, false));
    }

    #[test]
    fn target_uses_one_minus_terminal() {
        let r = Tensor::from_slice(&[1.0f32, 1.0, -2.0]).view([3, 1]);
        let term = Tensor::from_slice(&[0.0f32, 1.0, 0.0]).view([3, 1]);
        let q = Tensor::from_slice(&[10.0f32, 10.0, 4.0]).view([3, 1]);
        let lp = Tensor::from_slice(&[0.5f32, 0.5, -1.0]).view([3, 1]);
        let y = Vec::<f32>::try_from(td_target(&r, &term, &q, &lp, 0.9, 0.2).view([-1])).unwrap();
        let expect = [1.0 + 0.9 * (10.0 - 0.1), 1.0, -2.0 + 0.9 * (4.0 + 0.2)];
        for (g, e) in y.iter().zip(expect) {
            assert!((g - e).abs() < 1e-5, "{y:?} vs {expect:?}");
        }
    }

    /// Rewards of 50 every step at gamma 0.9 are worth 500; with `target_max` 20 the critics'
    /// targets, and so the critics, stop at the ceiling (20 plus the entropy allowance).
    #[test]
    fn targets_stop_at_the_ceiling() {
        let train = |target_max: Option<f64>| {
            let cfg = SacConfig {
                gamma: 0.9,
                learning_rate: 3e-3,
                auto_entropy: false,
                initial_alpha: 0.01,
                target_max,
                ..small_cfg()
            };
            let mut sac = Sac::new(&cfg, 3, 1, 0);
            let mut buf = ReplayBuffer::new(64, 3, 1);
            for i in 0..64 {
                let x = i as f32 / 64.0;
                buf.push(&[x, -x, 0.5], &[x - 0.5], 50.0, &[x, x, 0.1], false);
            }
            let mut rng = Stream::new(0, 9);
            for _ in 0..3000 {
                let batch = buf.sample(16, &mut rng, Device::Cpu);
                sac.update(&batch);
            }
            let batch = buf.sample(64, &mut rng, Device::Cpu);
            let q = TwinCritic::min_q(&sac.critic.forward(&batch.obs, &batch.actions));
            (
                q.mean(Kind::Float).double_value(&[]),
                sac.target_ceiling(0.01),
            )
        };
        let (free, none) = train(None);
        assert!(none.is_none());
        assert!(
            free > 200.0,
            "unbounded critics should head for 500: {free}"
        );
        let (bounded, ceiling) = train(Some(20.0));
        let ceiling = ceiling.unwrap();
        assert!((ceiling - (20.0 + 0.01 * std::f64::consts::LN_2 / 0.1)).abs() < 1e-9);
        assert!(
            (bounded - ceiling).abs() < 3.0,
            "{bounded} vs ceiling {ceiling}"
        );
    }

    #[test]
    fn entropy_tuning_moves_alpha_the_right_way() {
        let mut sac = Sac::new(&small_cfg(), 3, 1, 0);
        assert!((sac.alpha() - 1.0).abs() < 1e-7);
        assert_eq!(sac.target_entropy, -1.0);
        // log pi = 2 => entropy about -2 < target -1: alpha must grow.
        let low_entropy = Tensor::full([16, 1], 2.0, (Kind::Float, Device::Cpu));
        for _ in 0..5 {
            sac.alpha_step(&low_entropy);
        }
        let up = sac.alpha();
        assert!(up > 1.0, "{up}");
        // log pi = -3 => entropy 3 > target: alpha must shrink.
        let high_entropy = Tensor::full([16, 1], -3.0, (Kind::Float, Device::Cpu));
        for _ in 0..20 {
            sac.alpha_step(&high_entropy);
        }
        assert!(sac.alpha() < up, "{} !< {up}", sac.alpha());
        assert!(sac.alpha() < 1.0);
    }

    #[test]
    fn update_changes_only_what_it_should_and_targets_follow_by_tau() {
        let cfg = small_cfg();
        let mut sac = Sac::new(&cfg, 3, 1, 0);
        let mut buf = ReplayBuffer::new(64, 3, 1);
        let mut rng = Stream::new(0, 9);
        for i in 0..64 {
            let x = i as f32 / 64.0;
            buf.push(&[x, -x, 0.5], &[x - 0.5], -x, &[x, x, 0.1], i % 10 == 0);
        }
        let target_before: Vec<Tensor> = sac
            .critic_target
            .params()
            .iter()
            .map(|t| t.copy())
            .collect();
        let critic_before: Vec<Tensor> = sac.critic.params().iter().map(|t| t.copy()).collect();
        let batch = buf.sample(16, &mut rng, Device::Cpu);
        let stats = sac.update(&batch);
        assert!(stats.critic_loss.is_finite() && stats.actor_loss.is_finite());
        assert_eq!(stats.alpha, 1.0);
        assert_eq!(sac.updates, 1);
        // target' = (1 - tau) target + tau critic_after.
        let tau = cfg.tau;
        for ((t0, c1), t1) in target_before
            .iter()
            .zip(sac.critic.params())
            .zip(sac.critic_target.params())
        {
            let expect = t0 * (1.0 - tau) + &c1 * tau;
            assert!((t1 - expect).abs().max().double_value(&[]) < 1e-6);
        }
        // The critics moved.
        let moved: f64 = critic_before
            .iter()
            .zip(sac.critic.params())
            .map(|(a, b)| (a - b).abs().max().double_value(&[]))
            .fold(0.0, f64::max);
        assert!(moved > 0.0);
        assert!(
            sac.critic_target
                .params()
                .iter()
                .all(|p| !p.requires_grad())
        );
    }

    /// With a gate, the critics see the gated dimensions only where the gate's observation
    /// component is 1: elsewhere two actions that differ only there have the same value.
    #[test]
    fn gated_dimensions_reach_the_critics_only_where_the_gate_is_open() {
        let mut sac = Sac::new(&small_cfg(), 2, 3, 0);
        sac.gate = Some(crate::env::ActionGate {
            obs_index: 1,
            dims: 1..3,
        });
        let obs = |gate: f32| Tensor::from_slice(&[0.3f32, gate]).view([1, 2]);
        let a1 = Tensor::from_slice(&[0.2f32, -0.9, 0.4]).view([1, 3]);
        let a2 = Tensor::from_slice(&[0.2f32, 0.7, -0.6]).view([1, 3]);
        let q = |o: &Tensor, a: &Tensor| {
            let g = sac.gated(a, o);
            Vec::<f32>::try_from(sac.critic.forward(o, &g).view([-1])).unwrap()
        };
        assert_eq!(q(&obs(0.0), &a1), q(&obs(0.0), &a2));
        assert_ne!(q(&obs(1.0), &a1), q(&obs(1.0), &a2));
        let g = sac.gated(&a1, &obs(0.0));
        assert_eq!(
            Vec::<f32>::try_from(g.view([-1])).unwrap(),
            vec![0.2, 0.0, 0.0]
        );
    }

    /// A bandit whose reward grows with the action: plain SAC moves the policy's mean up, the
    /// prior regulariser holds it near the prior action, and its weight fades as configured.
    #[test]
    fn prior_regulariser_holds_the_mean_near_the_prior() {
        let run = |prior_weight: f64| -> (f64, f64) {
            let cfg = SacConfig {
                initial_action: vec![-0.5],
                initial_std: vec![0.3],
                prior_weight,
                learning_rate: 3e-3,
                ..small_cfg()
            };
            let mut sac = Sac::new(&cfg, 1, 1, 3);
            let mut buf = ReplayBuffer::new(256, 1, 1);
            let mut rng = Stream::new(4, 9);
            for i in 0..256 {
                let a = -1.0 + 2.0 * (i as f32 + 0.5) / 256.0;
                buf.push(&[0.0], &[a], 10.0 * a, &[0.0], true);
            }
            let mut last = UpdateStats::default();
            for _ in 0..300 {
                last = sac.update(&buf.sample(16, &mut rng, Device::Cpu));
            }
            let obs = Tensor::zeros([1, 1], (Kind::Float, Device::Cpu));
            let mean = sac.actor.deterministic(&obs).double_value(&[0, 0]);
            (mean, last.prior_deviation)
        };
        let (free, free_dev) = run(0.0);
        let (held, held_dev) = run(10.0);
        assert!(
            free > 0.3,
            "plain SAC should follow the reward up from -0.5, got {free}"
        );
        assert!(
            (held + 0.5).abs() < 0.2,
            "the regulariser let the mean go to {held}"
        );
        assert_eq!(free_dev, 0.0);
        assert!(held_dev > 0.0 && held_dev < 0.04, "{held_dev}");

        let fading = SacConfig {
            initial_action: vec![0.0],
            prior_weight: 2.0,
            prior_decay: 100,
            actor_delay: 10,
            ..small_cfg()
        };
        let mut sac = Sac::new(&fading, 1, 1, 0);
        assert_eq!(sac.prior_weight_now(), 2.0);
        sac.updates = 60;
        assert!((sac.prior_weight_now() - 1.0).abs() < 1e-12);
        sac.updates = 500;
        assert_eq!(sac.prior_weight_now(), 0.0);
    }

    /// The hand-written backward passes compute autograd's gradients, losses and steps (to
    /// rounding), with and without every optional term: layer-normalised critics, a gate,
    /// a prior, terminal transitions, the actor's delay, the log-std clamp.
    #[test]
    fn hand_written_update_equals_autograd() {
        let plain = small_cfg();
        let everything = SacConfig {
            critic_layer_norm: true,
            initial_action: vec![0.2, -0.4, 0.6],
            // ln 10 > 2: the first dimension's log std is clamped, the others are not.
            initial_std: vec![10.0, 0.5, 1.0],
            prior_weight: 0.5,
            actor_delay: 1,
            target_max: Some(3.0),
            ..small_cfg()
        };
        for (name, cfg, gate) in [
            ("plain", plain, None),
            (
                "everything",
                everything,
                Some(crate::env::ActionGate {
                    obs_index: 1,
                    dims: 1..3,
                }),
            ),
        ] {
            let build = || {
                let mut sac = Sac::new(&cfg, 4, 3, 7);
                sac.gate = gate.clone();
                sac
            };
            let (mut manual, mut reference) = (build(), build());
            let mut buf = ReplayBuffer::new(64, 4, 3);
            for i in 0..64 {
                let x = i as f32 / 64.0;
                let gate_open = if i % 3 == 0 { 1.0 } else { 0.0 };
                buf.push(
                    &[x, gate_open, -x, 0.3],
                    &[x - 0.5, 0.8 - x, 0.1],
                    -x,
                    &[x * x, gate_open, x, -0.2],
                    i % 7 == 0,
                );
            }
            let max_diff = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
            let (mut rng_a, mut rng_b) = (Stream::new(0, 9), Stream::new(0, 9));
            for update in 0..4 {
                let m = manual.update(&buf.sample(16, &mut rng_a, Device::Cpu));
                let r = reference.update_autograd(&buf.sample(16, &mut rng_b, Device::Cpu));
                for (what, x, y) in [
                    ("critic loss", m.critic_loss, r.critic_loss),
                    ("actor loss", m.actor_loss, r.actor_loss),
                    ("alpha loss", m.alpha_loss, r.alpha_loss),
                    ("q_pi", m.q_pi, r.q_pi),
                    ("prior deviation", m.prior_deviation, r.prior_deviation),
                    ("log pi", m.mean_log_prob, r.mean_log_prob),
                ] {
                    assert!(
                        (x - y).abs() <= 1e-4 * (1.0 + x.abs()),
                        "{name}, update {update}, {what}: {x} vs {y}"
                    );
                }
                for (what, g_m, g_r) in [
                    (
                        "critic",
                        manual.critic_opt.flat_grads(),
                        reference.critic_opt.flat_grads(),
                    ),
                    (
                        "actor",
                        manual.actor_opt.flat_grads(),
                        reference.actor_opt.flat_grads(),
                    ),
                ] {
                    let scale = g_r.abs().max().double_value(&[]);
                    if what == "actor" && update < cfg.actor_delay {
                        assert_eq!(scale, 0.0, "{name}: the actor waits");
                        continue;
                    }
                    assert!(scale > 0.0, "{name}, update {update}: no {what} gradient");
                    let d = max_diff(&g_m, &g_r);
                    assert!(
                        d <= 1e-4 * scale,
                        "{name}, update {update}, {what} gradients differ by {d} of {scale}"
                    );
                }
            }
            for (what, a, b) in [
                (
                    "critic",
                    manual.critic_opt.flat_params(),
                    reference.critic_opt.flat_params(),
                ),
                (
                    "actor",
                    manual.actor_opt.flat_params(),
                    reference.actor_opt.flat_params(),
                ),
                (
                    "target",
                    manual.critic_target_flat.shallow_clone(),
                    reference.critic_target_flat.shallow_clone(),
                ),
            ] {
                let d = max_diff(&a, &b);
                assert!(d < 1e-5, "{name}: {what} parameters differ by {d}");
            }
            assert!((manual.alpha() - reference.alpha()).abs() < 1e-6);
        }
    }

    #[test]
    fn actor_delay_trains_only_the_critic_first() {
        let cfg = SacConfig {
            actor_delay: 2,
            ..small_cfg()
        };
        let mut sac = Sac::new(&cfg, 3, 1, 0);
        let mut buf = ReplayBuffer::new(64, 3, 1);
        let mut rng = Stream::new(0, 9);
        for i in 0..64 {
            let x = i as f32 / 64.0;
            buf.push(&[x, -x, 0.5], &[x - 0.5], -x, &[x, x, 0.1], false);
        }
        let snapshot = |t: &[Tensor]| -> Vec<Tensor> { t.iter().map(|p| p.copy()).collect() };
        let max_change = |a: &[Tensor], b: &[Tensor]| -> f64 {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs().max().double_value(&[]))
                .fold(0.0, f64::max)
        };
        let actor0 = snapshot(&sac.actor.trainable());
        let critic0 = snapshot(&sac.critic.params());
        for _ in 0..2 {
            let batch = buf.sample(16, &mut rng, Device::Cpu);
            let stats = sac.update(&batch);
            assert_eq!(stats.actor_loss, 0.0);
        }
        assert_eq!(max_change(&actor0, &sac.actor.trainable()), 0.0);
        assert!((sac.alpha() - cfg.initial_alpha).abs() < 1e-7);
        assert!(max_change(&critic0, &sac.critic.params()) > 0.0);
        let batch = buf.sample(16, &mut rng, Device::Cpu);
        sac.update(&batch);
        assert!(
            max_change(&actor0, &sac.actor.trainable()) > 0.0,
            "actor never started"
        );
        assert!((sac.alpha() - cfg.initial_alpha).abs() > 0.0);
    }
}
