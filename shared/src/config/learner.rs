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

impl Method {
    pub const ALL: [Method; 6] = [
        Method::Admp,
        Method::Demo,
        Method::None,
        Method::CouplingOnly,
        Method::OmegaOnly,
        Method::Vanilla,
    ];

    /// The name as config files, the CLI and run directories spell it (serde's kebab-case).
    pub fn name(self) -> &'static str {
        match self {
            Method::Admp => "admp",
            Method::Demo => "demo",
            Method::None => "none",
            Method::CouplingOnly => "coupling-only",
            Method::OmegaOnly => "omega-only",
            Method::Vanilla => "vanilla",
        }
    }

    /// The method named `name` ([`Method::name`]), if any.
    pub fn from_name(name: &str) -> Option<Method> {
        Method::ALL.into_iter().find(|m| m.name() == name)
    }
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
    /// Seed of the scripted expert's demonstrations (of the base task, or of the task for
    /// `demo`); empty = `seed`. One value across a study's seeds gives every run the same
    /// demonstrations, as the paper's one recorded set does, so that the seeds do not vary the
    /// data.
    pub demo_seed: Option<u64>,
    /// Seed of the HGCIL skill policy's training and fine-tuning (initial weights, dropout,
    /// batches); empty = `seed`. With `demo_seed`, one value across a study's seeds gives every
    /// run the same IL agent, as the paper trains one, so that the seeds vary SAC alone.
    pub skill_seed: Option<u64>,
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
    pub exploration: ExplorationConfig,
    /// How `env = "ipc"` talks to controller-rt.
    pub ipc: IpcConfig,
    /// Validation episodes that choose the best checkpoint (20 by default; `episodes = 0` turns
    /// them off). A config written before the table existed reads as the default, so such a run
    /// directory's `config.toml` says validation although its run had none: its `validation.csv`
    /// (absent) is what says how its best checkpoint was chosen.
    pub validation: ValidationConfig,
    /// Where training episodes start: the task's start distribution as the paper samples it
    /// (uniform), or weighted toward the start-pose groups the policy fails (`focus`).
    pub starts: StartsConfig,
    /// Backing off when the part is stalled in contact away from the goal.
    pub retreat: RetreatConfig,
}

/// The stall retreat (not in the paper; docs/learning.md, "Stall retreat"). The part is
/// *stalled* at a step when the contact force is above `force_n`, its distance to the goal
/// has shrunk by less than `progress_mm` over the last `window_steps` steps, and the TCP is more
/// than `min_height_mm` above the goal (base z: a stall down in the slot is the last slide or
/// press of the insertion, which backing off only starts over). After
/// `after_steps` stalled steps in a row, the subgoal is the stalled pose raised by `lift_mm`
/// (base z) and moved `back_mm` horizontally away from the goal, for `hold_steps` steps; then
/// the IL agent's subgoal takes over again, and the stall count starts afresh. At most
/// `max_per_episode` retreats per episode. SAC acts on top of the retreat's subgoal as on the IL
/// agent's. `after_steps = 0` turns it off; the default, 20 since 2026-12-25, is what A2, A3, A4
/// and USB were measured better with (docs/RESULTS.md, "The stall retreat as the default");
/// configs/learner-plug.toml keeps 0. `learner eval` always runs it as configured; training and
/// validation episodes run it only with `in_training` (see [`RetreatConfig::during_training`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RetreatConfig {
    /// Stalled steps in a row before a retreat (0: never).
    pub after_steps: u32,
    /// Whether training and validation episodes retreat too, or only `learner eval`'s trials.
    /// False by default since 2026-12-25: A2 over seven seeds trained without it and evaluated
    /// with it meets both of its targets in every seed, where training with it lost one seed's
    /// DMP search (docs/RESULTS.md, "The stall retreat at evaluation only"); A3, A4 and USB
    /// converge in more seeds trained with it, and their configs set it.
    pub in_training: bool,
    /// Contact force (norm of the measured force) above which a step may be stalled, N.
    pub force_n: f64,
    /// Progress toward the goal below which a step is stalled, mm over `window_steps`.
    pub progress_mm: f64,
    /// Steps the progress is measured over.
    pub window_steps: u32,
    /// Height of the TCP above the goal (base z) below which no step is stalled, mm.
    pub min_height_mm: f64,
    /// Height of the retreat's subgoal above the stalled pose, mm (base z).
    pub lift_mm: f64,
    /// Horizontal distance of the retreat's subgoal from the stalled pose, away from the goal, mm.
    pub back_mm: f64,
    /// Steps the retreat's subgoal is held.
    pub hold_steps: u32,
    /// Retreats an episode may make.
    pub max_per_episode: u32,
}

impl Default for RetreatConfig {
    fn default() -> Self {
        Self {
            after_steps: 20,
            in_training: false,
            force_n: 20.0,
            progress_mm: 0.3,
            window_steps: 10,
            min_height_mm: 5.0,
            lift_mm: 3.0,
            back_mm: 4.0,
            hold_steps: 10,
            max_per_episode: 3,
        }
    }
}

impl RetreatConfig {
    /// The retreat training and validation episodes run with: this one with `in_training`, none
    /// (`after_steps = 0`) without. Validation goes with training because the run's measured
    /// recipes were validated as they trained.
    pub fn during_training(&self) -> Self {
        Self {
            after_steps: if self.in_training {
                self.after_steps
            } else {
                0
            },
            ..self.clone()
        }
    }
}

impl Validate for RetreatConfig {
    fn validate(&self, v: &mut Validator) {
        v.int_range("after_steps", self.after_steps.into(), 0, 100_000);
        v.range("force_n", self.force_n, 0.0, 1e4);
        v.range("progress_mm", self.progress_mm, 0.0, 100.0);
        v.int_range("window_steps", self.window_steps.into(), 1, 1000);
        v.range("min_height_mm", self.min_height_mm, -1000.0, 1000.0);
        v.range("lift_mm", self.lift_mm, 0.0, 100.0);
        v.range("back_mm", self.back_mm, 0.0, 100.0);
        v.int_range("hold_steps", self.hold_steps.into(), 1, 1000);
        v.int_range("max_per_episode", self.max_per_episode.into(), 1, 1000);
    }
}

/// How training episodes draw their start poses. The paper draws them uniformly from the task's
/// start distribution (`focus = 0`, the default). With `focus > 0` an episode first picks one of
/// `learner eval`'s four start-pose groups, with probability `(1 - focus) / 4 + focus * w_g /
/// sum(w)`, where `w_g = (failures + 1) / (episodes + 2)` over the group's last `window` training
/// episodes, then draws its pose uniformly in that group: the starts the policy fails get more
/// of the episodes, and every group keeps at least `(1 - focus) / 4` of them. `stratified = true`
/// with `focus = 0` picks the groups alike (a quarter each, the evaluation's weights). Evaluation
/// and validation are not affected (they draw from the whole distribution).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartsConfig {
    /// Share of the choice given to the failure weights, in [0, 1] (0: uniform starts).
    pub focus: f64,
    /// Training episodes per group that its failure weight counts (the newest ones).
    pub window: u32,
    /// Draw every training episode's start-pose group with the weight `learner eval` gives it (a
    /// quarter each), then its pose uniformly inside the group, instead of drawing the pose
    /// uniformly from the whole distribution (where the near groups, 5 of the 20 mm of the
    /// distance range, get about a quarter of the episodes between them). `focus` mixes in on top.
    pub stratified: bool,
}

impl Default for StartsConfig {
    fn default() -> Self {
        Self {
            focus: 0.0,
            window: 20,
            stratified: false,
        }
    }
}

impl Validate for StartsConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("focus", self.focus, 0.0, 1.0);
        v.int_range("window", self.window.into(), 1, 100_000);
    }
}

/// Which actions an evaluation of the policy takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum EvalPolicy {
    /// tanh(mu): the policy's mean action (Stable-Baselines3's `deterministic=True`).
    #[default]
    Deterministic,
    /// Actions drawn from the policy, as in training, with noise seeded by each trial's seed.
    Stochastic,
}

impl EvalPolicy {
    pub fn name(self) -> &'static str {
        match self {
            EvalPolicy::Deterministic => "deterministic",
            EvalPolicy::Stochastic => "stochastic",
        }
    }
}

/// How `learner train` chooses the run's best checkpoint (`<run>/best/`, what `learner eval`
/// evaluates by default). With `episodes = 0` the best is the policy of the best training success
/// rate over 20 episodes: free, but those are stochastic-policy episodes, and on A2/A3 the policy
/// they choose evaluates below them (docs/RESULTS.md). With `episodes > 0` (the default, 20) the
/// deterministic policy is run on `episodes` validation episodes, split evenly over `learner
/// eval`'s four start-pose groups, on a second simulator whose start poses come from `seed` (not
/// `learner eval`'s, so the evaluation stays a held-out test), and from the first check on the
/// best is the policy of the most validation successes (Stable-Baselines3's `EvalCallback`);
/// before it, the best training window's. Validation does not touch the training episodes: a
/// run is the same with it as without, but for `best/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ValidationConfig {
    /// Validation episodes per check, a multiple of 4 (0: choose by training success).
    pub episodes: u32,
    /// A check runs only after an episode whose training success rate over the last 20
    /// episodes is at least this: a policy that rarely inserts in training is not worth the
    /// simulation.
    pub min_training_success: f64,
    /// At least this many training episodes between two checks.
    pub every_episodes: u32,
    /// Seed of the validation start poses: check c's trial k of group g resets with
    /// `seed + g * episodes / 4 + k` (the same poses at every check, so checks compare).
    pub seed: u64,
    /// The actions of the checks: match `learner eval --policy`.
    pub policy: EvalPolicy,
}

impl ValidationConfig {
    /// Trials per start-pose group of one check.
    pub fn trials_per_group(&self) -> u32 {
        self.episodes / 4
    }

    /// The policy the checks run, the one that chooses `best/`: `policy`, or deterministic when
    /// there are no checks (`episodes = 0`). `learner eval` runs it by default.
    pub fn checked_policy(&self) -> EvalPolicy {
        if self.episodes > 0 {
            self.policy
        } else {
            EvalPolicy::Deterministic
        }
    }
}

impl Default for ValidationConfig {
    fn default() -> Self {
        Self {
            episodes: 20,
            min_training_success: 0.5,
            every_episodes: 10,
            seed: 2_000_000,
            policy: EvalPolicy::Deterministic,
        }
    }
}

impl Validate for ValidationConfig {
    fn validate(&self, v: &mut Validator) {
        v.check(
            self.episodes.is_multiple_of(4) && self.episodes <= 400,
            "episodes",
            || {
                format!(
                    "{} is not a multiple of 4 (one share per start-pose group) in 0..=400",
                    self.episodes
                )
            },
        );
        v.range("min_training_success", self.min_training_success, 0.0, 1.0);
        v.check(self.every_episodes >= 1, "every_episodes", || {
            "must be at least 1".to_owned()
        });
    }
}

/// How the daemon paces an episode of the `ipc` environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum IpcMode {
    /// Each action runs its 25 control ticks at once (simulator backend only): training is not
    /// bound to the wall clock.
    #[default]
    Lockstep,
    /// The daemon's 500 Hz loop runs on the wall clock and the learner keeps up at 20 Hz (any
    /// backend; the only mode of a real arm).
    Realtime,
}

/// The `ipc` environment: the controller-rt daemon over iceoryx2 (docs/learning.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IpcConfig {
    pub mode: IpcMode,
    /// How long to wait for a controller-rt to serve the instance before giving up, s.
    pub connect_timeout_s: f64,
    /// Answer time of one command (reset, start, stop, status), s.
    pub command_timeout_s: f64,
    /// Wait for the observation of one action, s (real time: 50 ms are expected).
    pub step_timeout_s: f64,
    /// A reset on a robot that cannot teleport moves at the reset speeds; it must reach `Idle`
    /// within this, s.
    pub reset_timeout_s: f64,
    /// On a real arm a reset first rises this far above the higher of the current and the start
    /// pose before it moves to the start, m.
    pub retract_m: f64,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            mode: IpcMode::Lockstep,
            connect_timeout_s: 2.0,
            command_timeout_s: 5.0,
            step_timeout_s: 2.0,
            reset_timeout_s: 30.0,
            retract_m: 0.02,
        }
    }
}

impl Validate for IpcConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("connect_timeout_s", self.connect_timeout_s, 0.0, 3600.0);
        v.range("command_timeout_s", self.command_timeout_s, 0.01, 3600.0);
        v.range("step_timeout_s", self.step_timeout_s, 0.06, 3600.0);
        v.range("reset_timeout_s", self.reset_timeout_s, 0.01, 3600.0);
        v.range("retract_m", self.retract_m, 0.0, 0.5);
    }
}

/// Where SAC's exploration starts on the insertion task (our addition; docs/learning.md).
///
/// Stable-Baselines3 starts from a policy whose actions are nearly uniform in [-1, 1]: on this
/// action space that is a random selection matrix, random gains and a random motion offset of up
/// to 0.1 m/s, which parks the arm centimetres off its subgoal (measured on l-a2: no success in
/// 20 episodes at pre-squash std 0.5, and 20,000-step runs that wander 30 cm away). Starting at
/// a nominal controller (position control at the base gains, zero offset, DMP parameters 0) with
/// a small std keeps the first episodes where the IL agent's subgoals lead (25% successes at
/// std 0.2); SAC's entropy tuning takes it from there.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExplorationConfig {
    /// Start SAC at the nominal controller; false: SB3's initialisation.
    pub from_nominal: bool,
    /// Selection matrix S of the nominal controller, per axis in [0, 1] (1 = position control).
    pub nominal_selection: [f64; 6],
    /// Standard deviation of the initial policy's pre-squash Gaussian on the 14 controller
    /// dimensions: small, so the nominal controller is what the first episodes run.
    pub initial_std: f64,
    /// The same on the 12 DMP dimensions: wide, because the DMP parameters are what must
    /// change for a new task (A1's trajectory unchanged jams on A2: measured with the nominal
    /// controller, 1 success in 12 at parameters near 0, 13 in 40 with uniform parameters).
    pub initial_dmp_std: f64,
    /// `sac.prior_weight` on the controller dimensions (the DMP dimensions are left free):
    /// the policy stays at the nominal controller until the critic shows that a change pays.
    pub prior_weight: f64,
    /// `sac.prior_decay`.
    pub prior_decay: u64,
    /// `sac.initial_alpha`: small, because SB3's 1.0 against rewards of about 1 per step makes
    /// the entropy bonus widen the policy until its motion noise jams the part.
    pub initial_alpha: f64,
    /// `sac.learning_starts`: steps of the initial policy before updates start.
    pub learning_starts: u64,
    /// `sac.actor_delay`: critic-only updates before the actor and alpha learn.
    pub actor_delay: u64,
    /// `sac.gated_search`: the probability that an episode whose DMP parameters Algorithm 1
    /// leaves free draws them from the initial policy (DMP parameters 0, pre-squash std
    /// `initial_dmp_std`) rather than from the actor: the paper's "search for an alternative"
    /// nominal trajectory after a release. Without it the actor's proposals collapse onto a few
    /// saturated vectors that the critics, with one such state per episode, cannot rank
    /// (docs/learning.md, "DMP search").
    pub dmp_search: f64,
}

impl Default for ExplorationConfig {
    fn default() -> Self {
        Self {
            from_nominal: true,
            nominal_selection: [0.95; 6],
            initial_std: 0.2,
            initial_dmp_std: 1.0,
            prior_weight: 3.0,
            prior_decay: 0,
            initial_alpha: 0.05,
            learning_starts: 1000,
            actor_delay: 3000,
            dmp_search: 0.0,
        }
    }
}

impl Validate for ExplorationConfig {
    fn validate(&self, v: &mut Validator) {
        for (i, s) in self.nominal_selection.iter().enumerate() {
            v.check(
                s.is_finite() && (0.0..=1.0).contains(s),
                "nominal_selection",
                || format!("component {i} = {s} is outside [0, 1]"),
            );
        }
        v.range("initial_std", self.initial_std, 1e-4, 10.0);
        v.range("initial_dmp_std", self.initial_dmp_std, 1e-4, 10.0);
        v.range("prior_weight", self.prior_weight, 0.0, 1e6);
        v.range("initial_alpha", self.initial_alpha, 1e-8, 100.0);
        v.range("dmp_search", self.dmp_search, 0.0, 1.0);
    }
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
    /// Gradient updates during which only the critics learn (actor and alpha wait), so the
    /// actor's first steps follow a critic that has seen data rather than its random
    /// initialisation. 0: Stable-Baselines3's behaviour.
    pub actor_delay: u64,
    /// Where the policy starts: the mean action (each in [-1, 1], clamped to +-0.95 so its
    /// pre-squash value stays finite) of the untrained actor. Empty: Stable-Baselines3's
    /// initialisation (mean near 0). When set, or when `initial_std` is, the actor's output layer
    /// starts with weights scaled by 0.01 so the state barely moves it, and the steps before
    /// `learning_starts` sample this initial policy instead of uniform actions.
    pub initial_action: Vec<f64>,
    /// Standard deviation of the untrained actor's pre-squash Gaussian: empty for SB3's (about
    /// 1), one value for every dimension, or one per dimension.
    pub initial_std: Vec<f64>,
    /// Weight of the prior regulariser added to the actor loss: `prior_weight * mean|Q| *
    /// mean_i d_i (tanh(mu_i) - initial_action_i)^2`, which keeps the policy's mean at the
    /// initial action unless the critic shows a gain worth the move (TD3+BC's scaling, with the
    /// prior in place of the data's actions). 0: plain SAC. Needs `initial_action`.
    pub prior_weight: f64,
    /// Per-dimension factors d_i of the regulariser (empty: 1 on every dimension).
    pub prior_dims: Vec<f64>,
    /// The regulariser fades linearly to 0 over this many actor updates (0: it never fades).
    pub prior_decay: u64,
    /// Probability that, where the environment's action gate is open (the gate's observation
    /// component is 1), the behaviour action's gated dimensions are drawn from the initial
    /// policy (`tanh(atanh(initial_action) + initial_std * N(0, 1))`, or uniform in [-1, 1]
    /// without one) instead of from the actor. The stored transition holds the action taken, so
    /// the critics learn from it as from any other. 0: the actor alone (Stable-Baselines3).
    pub gated_search: f64,
    /// An upper bound of the discounted return (rewards only, no entropy): the soft TD target is
    /// clamped to it plus the discounted entropy bonus, `alpha max(0, H) / (1 - gamma)` with H
    /// the target entropy when alpha is tuned, else the uniform policy's |A| ln 2. A critic can
    /// then not bootstrap itself above any value the rewards allow. `None`: unbounded
    /// (Stable-Baselines3). The insertion task fills it from `[reward]` (docs/sac.md).
    pub target_max: Option<f64>,
    /// Layer-normalise the critics' hidden layers (RLPD, Ball et al. 2023), which bounds the
    /// value of inputs far from the data (docs/sac.md, "Bounded targets"). false:
    /// Stable-Baselines3's critics.
    pub critic_layer_norm: bool,
    /// Rewards summed into each critic target: y = sum_{k<n} gamma^k r_k + gamma^n (1 - done)
    /// V(s_n), cut short where the episode ended or the buffer's newest transition is reached
    /// (Sutton and Barto's n-step return, without an off-policy correction, as Rainbow and
    /// DrQ-v2 use it). The bootstrap then carries less of the critics' own error, and a
    /// collision's or a success's reward reaches the states n steps before it in one update
    /// (docs/sac.md, "n-step targets"). 1: Stable-Baselines3's one-step target. Left out of the
    /// serialised config at 1, so that checkpoints and run directories made before the key
    /// existed keep their identity.
    #[serde(skip_serializing_if = "is_one")]
    pub n_step: u32,
}

fn is_one(n: &u32) -> bool {
    *n == 1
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
    /// How delta-omega changes a DoF's forcing weights (see [`OmegaMode`]).
    pub omega_mode: OmegaMode,
    /// Weight perturbation scale per DoF: with `shift`, delta_w = omega * omega_scale * std(w);
    /// with `scale`, w is multiplied by exp(omega * omega_scale).
    pub omega_scale: [f64; 6],
}

/// How the 6 delta-omega dimensions of the action perturb the forcing weights. The paper adds
/// noise to the weights (section 4.3.1, Figure 4) without saying how a learned value maps to
/// them; both readings below are ours (DESIGN.md, "ADMP and HGCIL").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum OmegaMode {
    /// Every weight of DoF d moves by the same amount, delta_d omega_scale_d std(w_d): the
    /// forcing term shifts by that times the phase, a deflection largest at the start that fades
    /// before the end of the motion.
    #[default]
    Shift,
    /// Every weight of DoF d is multiplied by exp(delta_d omega_scale_d) (with omega_scale 1, a
    /// factor from 1/e to e, 1 at delta 0): the demonstration's own
    /// deviation from the spring path is stretched or shrunk wherever it happens, also in the
    /// late phase where an L insertion lowers the part behind the lip and slides it in.
    Scale,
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
    /// Skill policies trained alike but for their seeds, whose predicted steps are averaged
    /// into one subgoal (1: the paper's single policy). Averaging cuts the subgoal error that
    /// one network's seed leaves, which on USB is as large as the 0.4 mm play of the recess the
    /// jig enters (docs/learning.md, "The IL agent").
    pub ensemble: u32,
    /// Standard deviations of the jitter of the augmented training samples, position (m) and
    /// rotation (rad): each sample's current pose is moved by them, with the same subgoal, so
    /// the policy learns to steer back to the path from poses beside it (our addition; on by
    /// default, `learner skill --no-augment` turns it off). The starts of a task's episodes lie
    /// further from the six demonstrations' paths than 2 mm: on A4, the starts whose subgoal
    /// swings in pitch lie 5-10 mm off them across the approach (docs/learning.md, "The IL
    /// agent").
    pub augment_std: [f64; 2],
    /// Jittered copies of every training sample.
    pub augment_copies: u32,
    /// Bound on the rotation from the current pose to the subgoal, deg (our addition; 5 by
    /// default); 0: none beyond the largest step of the training data (every skill policy
    /// bounds its steps by that, 9.6 deg for A1's demonstrations). On A4 the subgoal of the
    /// starts that collide swings in pitch by up to that largest step in free space, while no
    /// start that inserts needs more than 4.6 deg; trained with 5, A2's collisions fall from
    /// 61 to 43 % (docs/learning.md, "The IL agent").
    pub max_subgoal_rotation_deg: f64,
}

impl HgcilConfig {
    /// [`Self::max_subgoal_rotation_deg`] in rad, infinite where it is 0.
    pub fn max_subgoal_rotation(&self) -> f64 {
        if self.max_subgoal_rotation_deg > 0.0 {
            self.max_subgoal_rotation_deg.to_radians()
        } else {
            f64::INFINITY
        }
    }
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
    /// Which l1,2 norm shapes the pose and force terms (see [`NormKind`]).
    pub norm: NormKind,
    /// gamma on success.
    pub success_reward: f64,
    /// Added to gamma on success, scaled by the unused fraction of the episode:
    /// `success_time_bonus * (1 - step / episode_steps)` (Beltran-Hernandez et al.'s public
    /// code; the paper's "+100" is the part that does not depend on time). It makes finishing
    /// early worth more than approaching slowly.
    pub success_time_bonus: f64,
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
    /// Consecutive failures after which frozen DMP parameters are released (kappa). Small,
    /// because a vector that succeeded once may insert only a third of the starts, and with
    /// kappa 10 such a vector stayed frozen for hundreds of episodes (docs/learning.md).
    pub kappa: u32,
    /// After a release, the number of consecutive failed episodes with free DMP parameters
    /// after which the vector with the most successes while frozen is frozen again (0: never,
    /// Algorithm 1 as the paper has it). Not in the paper: the runs that lose a task do so
    /// after a release, when none of the actor's new proposals inserts (docs/learning.md,
    /// "Recall").
    pub recall: u32,
    /// Start-pitch bins, each with its own Algorithm 1 state (flag, failure counter, frozen
    /// vector, recall's best): the task's pitch range split into this many equal parts, and an
    /// episode uses and updates the state of the bin its start falls in. 1 (the default) is
    /// Algorithm 1 as the paper has it. Not in the paper: on plug, one frozen vector served half
    /// of the pitch range in most seeds (docs/learning.md, "Pitch bins").
    pub pitch_bins: u32,
    /// With `pitch_bins` > 1: a vector a bin freezes after a success with the actor's proposal
    /// is frozen as well in every bin that has none, which then keeps or releases it by its own
    /// episodes. Without it, a vector that inserts from every start but was found from a
    /// low-pitch one was never tried from high-pitch starts (docs/learning.md, "Pitch bins").
    pub share_vectors: bool,
    /// The chance that a free episode of an Algorithm 1 state (of the run, or of a pitch bin)
    /// that has released a vector before takes the actor's deterministic DMP parameters
    /// (tanh of its mean) instead of a sample from it (0: always a sample, as the paper). Not
    /// in the paper: on plug, the high-pitch bin's noisy proposals after a release collided in
    /// most episodes while the mean of one seed's actor inserted from those starts in
    /// evaluation (docs/learning.md, "Mean proposals").
    pub mean_proposals: f64,
    /// The chance that a free episode's DMP parameters are a perturbed copy of one of the
    /// vectors that came closest to the goal so far (0: never, as the paper). A vector's
    /// fitness is the mean, over the episodes run with it (free or frozen), of the episode's
    /// closest approach to the goal; the `ELITE_SIZE` best are the elites (insertion/modular.rs).
    /// Not in the paper: an inserting vector is a rare draw of the actor (about one in 70 on
    /// A4), and a vector that came within millimetres of the hole told the actor's search
    /// nothing (docs/learning.md, "Elite proposals").
    pub elite_proposals: f64,
    /// Standard deviation of the perturbation of an elite proposal, before the tanh squash
    /// (the initial policy's DMP draws use `exploration.initial_dmp_std`, 1.0).
    pub elite_std: f64,
    /// A vector Algorithm 1 releases (kappa failures in a row while frozen) leaves the elites.
    /// Off: its mean approach, which its successes while frozen keep small, keeps it among them,
    /// so that half of the search after a release draws near the vector just judged
    /// insufficient (docs/learning.md, "Elite proposals").
    pub elite_forget_released: bool,
    /// A frozen vector that inserted at least this share of its last `KEEP_WINDOW` (20)
    /// episodes is kept through `kappa` failures in a row: the release waits until its recent
    /// share falls below it (0: never kept, Algorithm 1 as the paper has it). Not in the paper:
    /// with kappa 3, vectors that inserted 75-95 % of their episodes met three failures in a row
    /// within a hundred or two and were released, and the search after it lost A3 seed 4 and
    /// several A2 runs their convergence (docs/learning.md, "Keeping a proven vector").
    pub keep_rate: f64,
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
            demo_seed: None,
            skill_seed: None,
            total_steps: 20_000,
            demonstrations: 6,
            checkpoint_every: 5_000,
            // Stable-Baselines3's SAC but for layer-normalised critics: without them the critics
            // of the ADMP runs diverged (docs/sac.md, "Bounded targets").
            sac: SacConfig {
                critic_layer_norm: true,
                ..SacConfig::default()
            },
            dmp: DmpConfig::default(),
            hgcil: HgcilConfig::default(),
            reward: RewardConfig::default(),
            modular: ModularConfig::default(),
            exploration: ExplorationConfig::default(),
            ipc: IpcConfig::default(),
            validation: ValidationConfig::default(),
            starts: StartsConfig::default(),
            retreat: RetreatConfig::default(),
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
            actor_delay: 0,
            initial_action: Vec::new(),
            initial_std: Vec::new(),
            prior_weight: 0.0,
            prior_dims: Vec::new(),
            prior_decay: 0,
            gated_search: 0.0,
            target_max: None,
            critic_layer_norm: false,
            n_step: 1,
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
            omega_mode: OmegaMode::default(),
            omega_scale: [1.0; 6],
        }
    }
}

impl Default for HgcilConfig {
    fn default() -> Self {
        // W_s spans the whole 100-sample profile (see `window_goal`). W_m = 2 (2 % of a
        // demonstration ahead) keeps the subgoals on the L path: a longer look-ahead cuts the
        // corner from lowering to sliding, and the toe meets the lip (docs/learning.md).
        Self {
            profile_len: 100,
            window_goal: 99,
            window_subgoal: 2,
            hidden: vec![256, 256, 256],
            dropout: 0.1,
            learning_rate: 1e-3,
            batch_size: 128,
            max_epochs: 40,
            patience: 5,
            validation_fraction: 0.1,
            finetune_steps: 100,
            ensemble: 1,
            augment_std: [0.002, 0.0175],
            augment_copies: 1,
            max_subgoal_rotation_deg: 5.0,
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
            norm: NormKind::Log,
            success_reward: 100.0,
            success_time_bonus: 100.0,
            collision_reward: -50.0,
            step_penalty: 0.45,
        }
    }
}

/// The l1,2 norm of eq. 7.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum NormKind {
    /// `0.5 ||z||^2 + log(alpha + ||z||^2)`: the norm of Levine et al. (2016), which the paper
    /// cites, and of the co-author's public controller code. Its log term keeps a strong gradient
    /// down to sub-millimetre errors.
    #[default]
    Log,
    /// `0.5 ||z||^2 + sqrt(alpha + ||z||^2)`, as eq. 7's text prints it. Nearly flat within a few
    /// centimetres of the goal once normalised by `pose_max` (19 mm away still scores 0.92 of
    /// the maximum), which taught SAC to hover next to the hole (docs/learning.md).
    Sqrt,
}

impl Default for ModularConfig {
    fn default() -> Self {
        Self {
            end_to_end: false,
            kappa: 3,
            recall: 0,
            pitch_bins: 1,
            share_vectors: true,
            mean_proposals: 0.0,
            elite_proposals: 0.0,
            elite_std: 0.3,
            elite_forget_released: false,
            keep_rate: 0.0,
        }
    }
}

impl LearnerConfig {
    /// The config a run's training and validation environments are built with: this one with
    /// the retreat of [`RetreatConfig::during_training`]. The run directory's config.toml keeps
    /// this one, which `learner eval` evaluates with.
    pub fn for_training(&self) -> Self {
        Self {
            retreat: self.retreat.during_training(),
            ..self.clone()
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
        v.nested("exploration", &self.exploration);
        v.nested("ipc", &self.ipc);
        v.nested("validation", &self.validation);
        v.nested("starts", &self.starts);
        v.nested("retreat", &self.retreat);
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

impl SacConfig {
    /// True if the untrained actor is given a prior (`initial_action` or `initial_std`).
    pub fn has_prior(&self) -> bool {
        !self.initial_action.is_empty() || !self.initial_std.is_empty()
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
        v.int_range("n_step", self.n_step.into(), 1, 100);
        for (i, a) in self.initial_action.iter().enumerate() {
            v.check(
                a.is_finite() && (-1.0..=1.0).contains(a),
                "initial_action",
                || format!("component {i} = {a} is outside [-1, 1]"),
            );
        }
        v.range_each("initial_std", &self.initial_std, 1e-4, 10.0);
        v.range("prior_weight", self.prior_weight, 0.0, 1e6);
        v.range_each("prior_dims", &self.prior_dims, 0.0, 1e6);
        v.range("gated_search", self.gated_search, 0.0, 1.0);
        v.check(
            self.prior_weight == 0.0 || !self.initial_action.is_empty(),
            "prior_weight",
            || "needs initial_action (the prior the policy is held near)".into(),
        );
        v.check(
            self.prior_dims.is_empty() || self.prior_dims.len() == self.initial_action.len(),
            "prior_dims",
            || {
                format!(
                    "has {} components, initial_action {}",
                    self.prior_dims.len(),
                    self.initial_action.len()
                )
            },
        );
        v.range("initial_alpha", self.initial_alpha, 1e-8, 100.0);
        if let Some(t) = self.target_entropy {
            v.range("target_entropy", t, -1000.0, 1000.0);
        }
        if let Some(t) = self.target_max {
            v.range("target_max", t, -1e9, 1e9);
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
        v.int_range("ensemble", self.ensemble.into(), 1, 64);
        v.range("augment_std[0]", self.augment_std[0], 0.0, 0.1);
        v.range("augment_std[1]", self.augment_std[1], 0.0, 1.0);
        v.int_range("augment_copies", self.augment_copies.into(), 0, 64);
        v.range(
            "max_subgoal_rotation_deg",
            self.max_subgoal_rotation_deg,
            0.0,
            180.0,
        );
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
        v.range("success_time_bonus", self.success_time_bonus, 0.0, 1e6);
        v.range("collision_reward", self.collision_reward, -1e6, 0.0);
        v.range("step_penalty", self.step_penalty, 0.0, 1e6);
    }
}

impl Validate for ModularConfig {
    fn validate(&self, v: &mut Validator) {
        v.int_range("kappa", self.kappa.into(), 1, 1_000_000);
        v.int_range("pitch_bins", self.pitch_bins.into(), 1, 16);
        v.range("mean_proposals", self.mean_proposals, 0.0, 1.0);
        v.range("elite_proposals", self.elite_proposals, 0.0, 1.0);
        v.range("elite_std", self.elite_std, 1e-4, 10.0);
        v.range("keep_rate", self.keep_rate, 0.0, 1.0);
    }
}
