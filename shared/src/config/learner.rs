//! `learner`'s configuration (`configs/learner.toml`): one training run.

use super::{Validate, Validator};
use serde::{Deserialize, Serialize};

/// How the trajectory is learned (paper section 5.2.1 and the ablations of 5.4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Adaptive DMPs (C_t and omega learned) + HGCIL skill policy: the paper's method.
    #[default]
    Admp,
    /// Skill policy trained on the new task's own demonstrations.
    Demo,
    /// No trajectory learning: the subgoal is the goal.
    None,
    /// ADMP ablation: coupling term only.
    CouplingOnly,
    /// ADMP ablation: weight perturbation only.
    OmegaOnly,
    /// ADMP ablation: neither (vanilla DMP with a new start and goal).
    Vanilla,
}

/// Where the learner's environment runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum EnvKind {
    /// Controller law, supervisor and simulator linked in-process, in lockstep.
    #[default]
    Local,
    /// The controller-rt daemon over iceoryx2.
    Ipc,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Task to learn (`configs/tasks/<task>.toml`).
    pub task: String,
    /// Task whose demonstrations are adapted (the task's `base_task` if empty).
    pub base_task: Option<String>,
    pub method: Method,
    pub env: EnvKind,
    /// iceoryx2 instance for `env = "ipc"`.
    pub instance: String,
    pub seed: u64,
    /// Environment steps (20 Hz RL steps) to train for.
    pub total_steps: u64,
    /// Number of demonstrations of the base task used (paper: 6; ablation 1/5/10).
    pub demonstrations: u32,
    /// Checkpoint every this many steps (0 = only at the end and on a signal).
    pub checkpoint_every: u64,
    pub sac: SacConfig,
    pub dmp: DmpConfig,
    pub hgcil: HgcilConfig,
    pub reward: RewardConfig,
    pub modular: ModularConfig,
}

/// Soft Actor-Critic; defaults as Stable-Baselines3's SAC.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SacConfig {
    pub learning_rate: f64,
    pub batch_size: u32,
    pub buffer_capacity: u64,
    pub learning_starts: u64,
    pub tau: f64,
    pub gamma: f64,
    /// Hidden layer widths of actor and critics.
    pub hidden: Vec<u32>,
    pub gradient_steps: u32,
    /// Initial entropy coefficient alpha (tuned automatically when `auto_entropy`).
    pub initial_alpha: f64,
    pub auto_entropy: bool,
    /// Target entropy; `None` means -dim(A).
    pub target_entropy: Option<f64>,
    /// Use CUDA when available.
    pub cuda: bool,
}

/// DMP and ADMP (paper eqs. 1-5; DESIGN.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DmpConfig {
    /// Gaussian basis functions per DoF.
    pub basis_functions: u32,
    /// Spring constant K (D = 2 sqrt(K)).
    pub stiffness: f64,
    /// Canonical system decay alpha_s.
    pub alpha_s: f64,
    /// Demonstrations are resampled to this many samples before fitting.
    pub resample_len: u32,
    /// Ridge regularisation of the weight fit.
    pub ridge: f64,
    /// Coupling term scale: C_t = coupling_scale * C * s, per DoF (m/s^2 x3, rad/s^2 x3).
    pub coupling_scale: [f64; 6],
    /// Weight perturbation scale: delta_w = omega * omega_scale * std(w), per DoF.
    pub omega_scale: [f64; 6],
}

/// HGCIL skill policy (section 4.3.2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HgcilConfig {
    /// Samples per trajectory the triplets are built from (each demonstration or adapted
    /// rollout is resampled to this length).
    pub profile_len: u32,
    /// Goal window W_s. At run time p_h is the task's goal, so W_s must reach from the start to
    /// the goal: at least `profile_len - 1`.
    pub window_goal: u32,
    /// Subgoal window W_m.
    pub window_subgoal: u32,
    pub hidden: Vec<u32>,
    pub dropout: f64,
    pub learning_rate: f64,
    pub batch_size: u32,
    pub max_epochs: u32,
    /// Stop when the held-out loss has not improved for this many epochs.
    pub patience: u32,
    /// Held-out fraction of the triplets.
    pub validation_fraction: f64,
    /// Gradient steps when fine-tuning on an adapted profile.
    pub finetune_steps: u32,
}

/// Reward of eq. 7.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Weight w_1 of the pose term.
    pub pose_weight: f64,
    /// Weight w_2 of the force term.
    pub force_weight: f64,
    /// p_max: pose error normalisation (m x3, rad x3).
    pub pose_max: [f64; 6],
    /// f_max: force error normalisation (N x3, Nm x3).
    pub force_max: [f64; 6],
    /// alpha of the l1,2 norm.
    pub l12_alpha: f64,
    /// gamma on success.
    pub success_reward: f64,
    /// gamma on excessive force.
    pub collision_reward: f64,
    /// Subtracted every step (our addition to eq. 7). The shaping terms lie in [0, w1 + w2], so
    /// with gamma = 0.99 (an effective horizon of 100 steps) hovering next to the hole is worth
    /// up to 100 (w1 + w2) = 135, more than the +100 of finishing. A penalty c makes a step worth
    /// [-c, w1 + w2 - c]; the default 0.45 keeps hovering anywhere below the success bonus
    /// (100 x 0.9 < 100) and above a collision (100 x -0.45 > -50), so the agent neither loiters
    /// nor prefers to crash (docs/learning.md).
    pub step_penalty: f64,
}

/// Algorithm 1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ModularConfig {
    /// Learn DMP and controller parameters together all the time (ablation 5.4.3).
    pub end_to_end: bool,
    /// Consecutive failures after which frozen DMP parameters are released (kappa).
    pub kappa: u32,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            task: "l-a2".to_owned(),
            base_task: None,
            method: Method::Admp,
            env: EnvKind::Local,
            instance: crate::services::DEFAULT_INSTANCE.to_owned(),
            seed: 0,
            total_steps: 20_000,
            demonstrations: 6,
            checkpoint_every: 5_000,
            sac: SacConfig::default(),
            dmp: DmpConfig::default(),
            hgcil: HgcilConfig::default(),
            reward: RewardConfig::default(),
            modular: ModularConfig::default(),
        }
    }
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            batch_size: 256,
            buffer_capacity: 1_000_000,
            learning_starts: 100,
            tau: 0.005,
            gamma: 0.99,
            hidden: vec![256, 256],
            gradient_steps: 1,
            initial_alpha: 1.0,
            auto_entropy: true,
            target_entropy: None,
            cuda: true,
        }
    }
}

impl Default for DmpConfig {
    fn default() -> Self {
        Self {
            basis_functions: 50,
            stiffness: 1050.0,
            alpha_s: 4.0,
            resample_len: 200,
            ridge: 1e-6,
            coupling_scale: [0.5, 0.5, 0.5, 2.0, 2.0, 2.0],
            omega_scale: [1.0; 6],
        }
    }
}

impl Default for HgcilConfig {
    fn default() -> Self {
        // W_s spans the whole 50-sample profile (see `window_goal`); the epoch and fine-tuning
        // budgets keep the one-time training near 30 s and the per-episode fine-tuning near
        // 0.3 s on a 2-core CPU (docs/trajectory.md).
        Self {
            profile_len: 50,
            window_goal: 49,
            window_subgoal: 5,
            hidden: vec![256, 256, 256],
            dropout: 0.1,
            learning_rate: 1e-3,
            batch_size: 128,
            max_epochs: 40,
            patience: 5,
            validation_fraction: 0.1,
            finetune_steps: 100,
        }
    }
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            pose_weight: 1.0,
            force_weight: 0.35,
            pose_max: [0.05, 0.05, 0.05, 0.785, 0.785, 0.785],
            force_max: [30.0, 30.0, 30.0, 2.0, 2.0, 2.0],
            l12_alpha: 1e-5,
            success_reward: 100.0,
            collision_reward: -50.0,
            step_penalty: 0.45,
        }
    }
}

impl Default for ModularConfig {
    fn default() -> Self {
        Self {
            end_to_end: false,
            kappa: 10,
        }
    }
}

impl Validate for LearnerConfig {
    fn validate(&self, v: &mut Validator) {
        v.check(!self.task.is_empty(), "task", || "must not be empty".into());
        v.int_range("total_steps", self.total_steps, 1, 1_000_000_000);
        v.int_range("demonstrations", self.demonstrations.into(), 1, 1000);
        v.nested("sac", &self.sac);
        v.nested("dmp", &self.dmp);
        v.nested("hgcil", &self.hgcil);
        v.nested("reward", &self.reward);
        v.nested("modular", &self.modular);
    }
}

fn validate_hidden(v: &mut Validator, field: &str, hidden: &[u32]) {
    v.check(!hidden.is_empty(), field, || {
        "needs at least one layer".into()
    });
    for (i, &h) in hidden.iter().enumerate() {
        v.int_range(&format!("{field}[{i}]"), h.into(), 1, 65_536);
    }
}

impl Validate for SacConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("learning_rate", self.learning_rate, 1e-7, 1.0);
        v.int_range("batch_size", self.batch_size.into(), 1, 1 << 20);
        v.int_range("buffer_capacity", self.buffer_capacity, 1, 100_000_000);
        v.check(
            u64::from(self.batch_size) <= self.buffer_capacity,
            "batch_size",
            || {
                format!(
                    "{} exceeds buffer_capacity {}",
                    self.batch_size, self.buffer_capacity
                )
            },
        );
        v.range("tau", self.tau, 1e-6, 1.0);
        v.check(
            self.gamma.is_finite() && (0.0..1.0).contains(&self.gamma),
            "gamma",
            || format!("{} is out of range [0, 1)", self.gamma),
        );
        validate_hidden(v, "hidden", &self.hidden);
        v.int_range("gradient_steps", self.gradient_steps.into(), 1, 1000);
        v.range("initial_alpha", self.initial_alpha, 1e-8, 100.0);
        if let Some(t) = self.target_entropy {
            v.range("target_entropy", t, -1000.0, 1000.0);
        }
    }
}

impl Validate for DmpConfig {
    fn validate(&self, v: &mut Validator) {
        v.int_range("basis_functions", self.basis_functions.into(), 2, 10_000);
        v.range("stiffness", self.stiffness, 1.0, 1e6);
        v.range("alpha_s", self.alpha_s, 0.01, 100.0);
        v.int_range("resample_len", self.resample_len.into(), 10, 1_000_000);
        v.range("ridge", self.ridge, 0.0, 1e6);
        v.range_each("coupling_scale", &self.coupling_scale, 0.0, 1e4);
        v.range_each("omega_scale", &self.omega_scale, 0.0, 1e4);
    }
}

impl Validate for HgcilConfig {
    fn validate(&self, v: &mut Validator) {
        v.int_range("profile_len", self.profile_len.into(), 2, 100_000);
        v.int_range("window_goal", self.window_goal.into(), 1, 100_000);
        v.int_range(
            "window_subgoal",
            self.window_subgoal.into(),
            1,
            self.window_goal.into(),
        );
        validate_hidden(v, "hidden", &self.hidden);
        v.check(
            self.dropout.is_finite() && (0.0..1.0).contains(&self.dropout),
            "dropout",
            || format!("{} is out of range [0, 1)", self.dropout),
        );
        v.range("learning_rate", self.learning_rate, 1e-7, 1.0);
        v.int_range("batch_size", self.batch_size.into(), 1, 1 << 20);
        v.int_range("max_epochs", self.max_epochs.into(), 1, 1_000_000);
        v.range("validation_fraction", self.validation_fraction, 0.0, 0.9);
    }
}

impl Validate for RewardConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("pose_weight", self.pose_weight, 0.0, 1e6);
        v.range("force_weight", self.force_weight, 0.0, 1e6);
        v.positive_each("pose_max", &self.pose_max);
        v.positive_each("force_max", &self.force_max);
        v.positive("l12_alpha", self.l12_alpha);
        v.range("success_reward", self.success_reward, 0.0, 1e6);
        v.range("collision_reward", self.collision_reward, -1e6, 0.0);
        v.range("step_penalty", self.step_penalty, 0.0, 1e6);
    }
}

impl Validate for ModularConfig {
    fn validate(&self, v: &mut Validator) {
        v.int_range("kappa", self.kappa.into(), 1, 1_000_000);
    }
}
