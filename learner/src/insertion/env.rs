//! The insertion task as an [`Environment`]. The `local` environment ([`LocalInsertionEnv`]):
//! the controller law and supervisor of `controller-rt` and the simulator of `sim`, linked
//! in-process and stepped in lockstep (one RL step = 25 control ticks, as fast as the CPU
//! allows). The daemon runs the very same [`Controller`] code; the `ipc` environment
//! ([`super::ipc_env::IpcInsertionEnv`]) talks to it. Both share [`InsertionCore`]:
//! observation, action, reward, episode ends and Algorithm 1 are one piece of code, and the
//! environments differ only in how they reset, start, step and stop the controller.
//! [`InsertionEnv`] is either, chosen by the learner config's `env`.
//!
//! Action (SAC output, each in [-1, 1]; paper Table 2): the 14 controller dimensions (a_p 6,
//! K_p^p 1, K_p^f 1, S 6), mapped to gains by the controller's own config, followed, when the
//! subgoal policy adapts DMPs, by the 12 DMP dimensions (C_t 6, delta-omega 6), which are read at
//! the first step of an episode while Algorithm 1 leaves them free.
//!
//! Observation (all normalised, f32):
//! | slice | content | scale |
//! | --- | --- | --- |
//! | 0..6 | pose error to the subgoal (translation, rotation vector) | / reward.pose_max |
//! | 6..12 | TCP twist | / [0.5 m/s x3, 1.57 rad/s x3] |
//! | 12..18 | wrench | / task max_wrench |
//! | 18..54 | wrench history, 6 samples 20 ms apart, oldest first | / task max_wrench |
//! | 54..66 | DMP parameters in force | as is ([-1, 1]) |
//! | 66 | Algorithm 1's flag (DMP parameters frozen) | 0 / 1 |
//! | 67 | episode progress, step / episode_steps | [0, 1] |
//! | 68 | the next action's DMP dimensions are read (first step, parameters free) | 0 / 1 |
//!
//! Component 68 is the environment's [`ActionGate`](crate::env::ActionGate) for the 12 DMP
//! dimensions: at every other step they do nothing.
//!
//! Episode ends (DESIGN.md): success (part seated, position error < tolerance, orientation error
//! < tolerance) terminates; a collision (any wrench component over the task's limit, or a
//! supervisor fault) terminates; the step limit truncates. "Seated" is the simulator's ground
//! truth in `local`; over IPC there is none, and success is the pose criterion alone (the goal
//! pose lies inside the groove, so reaching it within tolerance means inserted).

use super::ipc_env::IpcInsertionEnv;
use super::modular::{DMP_PARAMS, ModularLearning, pitch_bin};
use super::retreat::StallRetreat;
use super::reward::{Outcome, RewardTerms, reward};
use super::starts::{GroupClassifier, StartFocus, StartFocusState};
use super::subgoal::SubgoalPolicy;
use crate::env::{BoxSpec, EnvError, Environment, Transition, check_shapes};
use controller_rt::Controller;
use controller_rt::sim_backend::SimRobot;
use shared::Pose;
use shared::config::{
    ControllerConfig, RetreatConfig, RewardConfig, StartDistribution, StartsConfig, TaskConfig,
};
use shared::messages::{
    Action, CONTROLLER_ACTION_DIM, FaultCode, Observation, ReplyCode, WRENCH_HISTORY_LEN,
};

/// Observation length (see the module docs).
pub const OBSERVATION_DIM: usize = 6 + 6 + 6 + 6 * WRENCH_HISTORY_LEN + DMP_PARAMS + 3;

/// Observation components of the DMP parameters in force.
pub const DMP_PARAMS_OBS: std::ops::Range<usize> =
    OBSERVATION_DIM - 3 - DMP_PARAMS..OBSERVATION_DIM - 3;

/// Observation component of Algorithm 1's flag (DMP parameters frozen).
pub const FROZEN_FLAG_INDEX: usize = OBSERVATION_DIM - 3;

/// Observation component of the episode's progress, step / episode_steps.
pub const PROGRESS_INDEX: usize = OBSERVATION_DIM - 2;

/// Observation component saying whether the next action's DMP dimensions are read.
pub const DMP_GATE_INDEX: usize = OBSERVATION_DIM - 1;

const TWIST_SCALE: [f64; 6] = [0.5, 0.5, 0.5, 1.57, 1.57, 1.57];

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EpisodeEnd {
    Success,
    Collision,
    TimeLimit,
}

/// Summary of the last finished episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    pub end: EpisodeEnd,
    pub steps: u32,
    pub total_reward: f64,
    /// Largest absolute force component seen, N.
    pub peak_force: f64,
    /// Final distance to the target, m.
    pub final_distance: f64,
    /// The `learner eval` start-pose group (1-4) of the episode's start, among the groups of the
    /// task's start distribution as the environment was built.
    pub start_group: u32,
    /// Stall retreats the episode made (`[retreat]`; 0 when it is off).
    pub retreats: u32,
}

/// The state after the last step in physical units (base frame), for evaluation traces.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepState {
    /// Goal minus TCP: translation (m) and rotation vector (rad).
    pub goal_error: [f64; 6],
    /// The subgoal the controller tracked minus TCP, as `goal_error`.
    pub subgoal_error: [f64; 6],
    /// TCP twist (m/s, rad/s).
    pub twist: [f64; 6],
    /// Measured wrench, environment on tool (N, Nm).
    pub wrench: [f64; 6],
}

/// The action (in [-1, 1]) of the nominal controller for an action space of `dim` dimensions:
/// zero motion offset, the base gains, selection matrix `selection` (1 = position control), DMP
/// parameters 0.
pub fn nominal_action(dim: usize, selection: &[f64; 6]) -> Vec<f64> {
    let mut a = vec![0.0; dim];
    for (i, s) in selection.iter().enumerate() {
        a[8 + i] = (2.0 * s - 1.0).clamp(-1.0, 1.0);
    }
    a
}

/// What every insertion environment shares: the task, reward, IL agent, Algorithm 1, the
/// episode's goal, subgoal and DMP parameters, its counters and summary, and the observation
/// vector. An environment resets and starts its controller, then calls
/// [`InsertionCore::begin_episode`]; per step it sends [`InsertionCore::action_message`] and
/// hands the answering observation to [`InsertionCore::after_step`].
pub(crate) struct InsertionCore {
    pub(crate) task: TaskConfig,
    reward_cfg: RewardConfig,
    subgoals: Box<dyn SubgoalPolicy + Send>,
    pub(crate) modular: ModularLearning,
    pub(crate) obs_spec: BoxSpec,
    pub(crate) act_spec: BoxSpec,
    pub(crate) goal: Pose,
    subgoal: Pose,
    dmp_params: [f64; DMP_PARAMS],
    pub(crate) episode: u64,
    pub(crate) step: u32,
    pub(crate) running: bool,
    total_reward: f64,
    peak_force: f64,
    /// The episode's closest distance to the goal so far, m.
    closest_m: f64,
    last_terms: Option<RewardTerms>,
    last_summary: Option<EpisodeSummary>,
    last_obs: Observation,
    /// Evaluation mode: episodes do not update Algorithm 1's state.
    pub(crate) evaluation: bool,
    /// The task's start-pitch range when the environment was built, deg: `[modular]
    /// pitch_bins` splits it. Kept apart from `task.start`, which evaluation narrows to one
    /// start group at a time.
    bin_pitch_range_deg: [f64; 2],
    /// The start-pose groups of the task's start distribution as built (kept apart from
    /// `task.start` for the same reason).
    start_groups: GroupClassifier,
    /// `[starts] focus`: the failure-weighted choice of a training episode's start group.
    start_focus: Option<StartFocus>,
    /// The group (from 0) of the current episode's start.
    episode_group: usize,
    /// `[retreat]`: backing off a stall in contact.
    retreat: Option<StallRetreat>,
}

/// Snapshot formats the environments write; either restores into either (the state is the
/// same: Algorithm 1 and the episode counter), so a run may continue in the other environment.
const SNAPSHOT_FORMATS: [&str; 2] = [SNAPSHOT_FORMAT, super::ipc_env::SNAPSHOT_FORMAT];

impl InsertionCore {
    pub(crate) fn new(
        task: TaskConfig,
        reward_cfg: RewardConfig,
        modular: ModularLearning,
        subgoals: Box<dyn SubgoalPolicy + Send>,
        goal: Pose,
    ) -> Self {
        let act_dim = CONTROLLER_ACTION_DIM
            + if subgoals.uses_dmp_params() {
                DMP_PARAMS
            } else {
                0
            };
        Self {
            bin_pitch_range_deg: [task.start.pitch_min_deg, task.start.pitch_max_deg],
            start_groups: GroupClassifier::new(&task.start),
            start_focus: None,
            episode_group: 0,
            retreat: None,
            obs_spec: BoxSpec::new(vec![-10.0; OBSERVATION_DIM], vec![10.0; OBSERVATION_DIM]),
            act_spec: BoxSpec::new(vec![-1.0; act_dim], vec![1.0; act_dim]),
            task,
            reward_cfg,
            subgoals,
            modular,
            goal,
            subgoal: goal,
            dmp_params: [0.0; DMP_PARAMS],
            episode: 0,
            step: 0,
            running: false,
            total_reward: 0.0,
            peak_force: 0.0,
            closest_m: f64::INFINITY,
            last_terms: None,
            last_summary: None,
            last_obs: Observation::zeroed(),
            evaluation: false,
        }
    }

    pub(crate) fn last_summary(&self) -> Option<&EpisodeSummary> {
        self.last_summary.as_ref()
    }

    pub(crate) fn last_terms(&self) -> Option<&RewardTerms> {
        self.last_terms.as_ref()
    }

    pub(crate) fn step_state(&self) -> StepState {
        let o = &self.last_obs;
        let pose = Pose::from_array(o.pose).unwrap_or(self.goal);
        StepState {
            goal_error: pose.error_to(&self.goal),
            subgoal_error: pose.error_to(&self.subgoal),
            twist: o.twist,
            wrench: o.wrench,
        }
    }

    /// The narrower start distribution the next episode draws its pose from, if `[starts]
    /// focus` chooses one (training episodes only: evaluation and validation draw from the
    /// distribution they set).
    pub(crate) fn focused_start(&mut self) -> Option<StartDistribution> {
        let focus = self.start_focus.as_ref().filter(|f| f.is_on())?;
        if self.evaluation {
            return None;
        }
        let g = focus.choose(self.episode + 1);
        Some(focus.distribution(g))
    }

    pub(crate) fn start_weights(&self) -> Option<Vec<f64>> {
        self.start_focus.as_ref().map(StartFocus::weights)
    }

    /// See [`LocalInsertionEnv::set_start_focus`].
    pub(crate) fn set_start_focus(&mut self, cfg: &StartsConfig, seed: u64) {
        self.start_focus =
            Some(StartFocus::new(cfg, &self.task.start, seed)).filter(StartFocus::is_on);
    }

    /// See [`LocalInsertionEnv::set_retreat`].
    pub(crate) fn set_retreat(&mut self, cfg: &RetreatConfig) {
        self.retreat = StallRetreat::new(cfg);
    }

    /// Counts a new episode and returns its id (the controller's episode id).
    pub(crate) fn next_episode(&mut self) -> u64 {
        self.episode += 1;
        self.episode
    }

    /// The controller was reset to `start` and started episode `self.episode`; `first` is its
    /// first observation. Writes the first observation vector into `obs`.
    pub(crate) fn begin_episode(
        &mut self,
        start: &Pose,
        first: Observation,
        obs: &mut [f32],
    ) -> Result<(), EnvError> {
        self.step = 0;
        self.total_reward = 0.0;
        self.peak_force = 0.0;
        self.closest_m = f64::INFINITY;
        self.running = true;
        self.last_summary = None;
        if let Some(r) = &mut self.retreat {
            r.begin_episode();
        }
        let [lo, hi] = self.bin_pitch_range_deg;
        let pitch_deg = start.angle_to(&self.goal).to_degrees();
        self.episode_group = self.start_groups.group_of(start, &self.goal);
        self.modular
            .select_bin(pitch_bin(pitch_deg, lo, hi, self.modular.pitch_bins()));
        self.dmp_params = self.modular.episode_params(&[0.0; DMP_PARAMS]);
        self.last_obs = first;
        let pose = Pose::from_array(self.last_obs.pose).unwrap_or(*start);
        self.subgoals
            .begin_episode(start, &self.goal, &self.dmp_params)
            .map_err(|e| EnvError::Backend(format!("subgoal policy: {e:#}")))?;
        self.subgoal = self.subgoals.subgoal(&pose, &self.goal);
        self.write_observation(obs);
        Ok(())
    }

    /// The controller message of this step's `action` (environment units, already checked for
    /// shape). At the first step Algorithm 1 decides whether its DMP dimensions shape the
    /// episode's profile.
    pub(crate) fn action_message(&mut self, action: &[f32]) -> Result<Action, EnvError> {
        if self.reads_dmp_params() {
            // Algorithm 1: the DMP dimensions of the first action of an episode shape its profile.
            let proposed: [f64; DMP_PARAMS] =
                std::array::from_fn(|i| f64::from(action[CONTROLLER_ACTION_DIM + i]));
            self.dmp_params = self.modular.episode_params(&proposed);
            let pose = Pose::from_array(self.last_obs.pose).unwrap_or(self.goal);
            self.subgoals
                .begin_episode(&pose, &self.goal, &self.dmp_params)
                .map_err(|e| EnvError::Backend(format!("subgoal policy: {e:#}")))?;
            self.subgoal = self.subgoals.subgoal(&pose, &self.goal);
        }
        let mut a = Action::hold(
            self.episode,
            u64::from(self.step) + 1,
            self.subgoal.to_array(),
        );
        a.reference_wrench = self.task.reference_wrench;
        for (dst, src) in a.controller.iter_mut().zip(action) {
            *dst = f64::from(src.clamp(-1.0, 1.0));
        }
        Ok(a)
    }

    /// Books the observation `o` that answered this step's action: reward, episode end,
    /// Algorithm 1, the next subgoal, and the next observation vector into `obs`. `seated` is
    /// the simulator's ground truth where there is one (pass `true` where there is none: success
    /// is then the pose criterion alone). The caller stops its controller's episode if this
    /// returns an end.
    pub(crate) fn after_step(
        &mut self,
        o: Observation,
        seated: bool,
        obs: &mut [f32],
    ) -> Result<(Transition, Option<EpisodeEnd>), EnvError> {
        self.last_obs = o;
        self.step += 1;

        let pose = Pose::from_array(o.pose).map_err(|e| EnvError::Backend(e.to_string()))?;
        let over_limit = o
            .wrench_peak
            .iter()
            .zip(&self.task.max_wrench)
            .any(|(w, m)| w > m);
        let supervisor_fault = FaultCode::try_from(o.fault).unwrap_or(FaultCode::Backend);
        self.peak_force = self
            .peak_force
            .max(o.wrench_peak[..3].iter().cloned().fold(0.0, f64::max));
        self.closest_m = self.closest_m.min(pose.distance(&self.goal));
        let outcome = if over_limit || supervisor_fault != FaultCode::None {
            Outcome::Collision
        } else if seated && self.within_tolerance(&pose) {
            Outcome::Success
        } else {
            Outcome::Running
        };
        let force_error: [f64; 6] =
            std::array::from_fn(|i| self.task.reference_wrench[i] - o.wrench[i]);
        let terms = reward(
            &self.reward_cfg,
            &pose.error_to(&self.goal),
            &force_error,
            outcome,
            f64::from(self.step) / f64::from(self.task.episode_steps.max(1)),
        );
        self.total_reward += terms.total();
        self.last_terms = Some(terms);

        let time_limit = self.step >= self.task.episode_steps;
        let end = match outcome {
            Outcome::Success => Some(EpisodeEnd::Success),
            Outcome::Collision => Some(EpisodeEnd::Collision),
            Outcome::Running if time_limit => Some(EpisodeEnd::TimeLimit),
            Outcome::Running => None,
        };
        if let Some(end) = end {
            self.running = false;
            if !self.evaluation {
                if self.subgoals.uses_dmp_params() {
                    self.modular
                        .record_approach(&self.dmp_params, self.closest_m);
                }
                self.modular
                    .end_episode(end == EpisodeEnd::Success, &self.dmp_params);
                if let Some(focus) = &mut self.start_focus {
                    // Every training episode counts, whichever way its group was chosen.
                    focus.record(self.episode_group, end == EpisodeEnd::Success);
                }
            }
            self.last_summary = Some(EpisodeSummary {
                end,
                steps: self.step,
                total_reward: self.total_reward,
                peak_force: self.peak_force,
                final_distance: pose.distance(&self.goal),
                start_group: self.episode_group as u32 + 1,
                retreats: self.retreat.as_ref().map_or(0, StallRetreat::retreats),
            });
        } else {
            self.subgoal = self.subgoals.subgoal(&pose, &self.goal);
            if let Some(r) = &mut self.retreat {
                let force = nalgebra::Vector3::from_column_slice(&o.wrench[..3]).norm();
                if let Some(backed_off) = r.subgoal(&pose, &self.goal, force) {
                    self.subgoal = backed_off;
                }
            }
        }
        self.write_observation(obs);
        let t = Transition {
            reward: terms.total(),
            terminated: matches!(end, Some(EpisodeEnd::Success | EpisodeEnd::Collision)),
            truncated: end == Some(EpisodeEnd::TimeLimit),
        };
        Ok((t, end))
    }

    /// The TCP is within the task's position and orientation tolerance of the goal.
    fn within_tolerance(&self, pose: &Pose) -> bool {
        let s = &self.task.success;
        pose.distance(&self.goal) < s.position_tolerance
            && pose.angle_to(&self.goal).to_degrees() < s.orientation_tolerance_deg
    }

    pub(crate) fn write_observation(&self, obs: &mut [f32]) {
        let o = &self.last_obs;
        let pose = Pose::from_array(o.pose).unwrap_or(self.goal);
        let e = pose.error_to(&self.subgoal);
        let max_w = &self.task.max_wrench;
        let mut k = 0;
        let mut put = |v: f64| {
            obs[k] = v.clamp(-10.0, 10.0) as f32;
            k += 1;
        };
        for (v, m) in e.iter().zip(&self.reward_cfg.pose_max) {
            put(v / m);
        }
        for (v, m) in o.twist.iter().zip(&TWIST_SCALE) {
            put(v / m);
        }
        for sample in std::iter::once(&o.wrench).chain(&o.wrench_history) {
            for (v, m) in sample.iter().zip(max_w) {
                put(v / m);
            }
        }
        for p in self.dmp_params {
            put(p);
        }
        put(if self.modular.is_frozen() { 1.0 } else { 0.0 });
        put(f64::from(self.step) / f64::from(self.task.episode_steps));
        put(if self.reads_dmp_params() { 1.0 } else { 0.0 });
    }

    /// True if the next action's DMP dimensions shape the episode (Algorithm 1).
    fn reads_dmp_params(&self) -> bool {
        self.step == 0 && self.subgoals.uses_dmp_params() && !self.modular.is_frozen()
    }

    /// The chance that this step's DMP dimensions should be the actor's mean: at a first step
    /// whose proposal Algorithm 1 reads, after its state released a vector (`mean_proposals`).
    pub(crate) fn gated_mean_chance(&self) -> f64 {
        if self.reads_dmp_params() && !self.evaluation {
            self.modular.mean_proposal_chance()
        } else {
            0.0
        }
    }

    /// At a first step whose proposal Algorithm 1 reads, the vectors that came closest to the
    /// goal so far, for `elite_proposals`.
    pub(crate) fn gated_elites(&self) -> Option<crate::env::GatedElites<'_>> {
        let chance = self.modular.elite_chance();
        (chance > 0.0 && self.reads_dmp_params() && !self.evaluation).then(|| {
            crate::env::GatedElites {
                chance,
                std: self.modular.elite_std(),
                vectors: self
                    .modular
                    .elites()
                    .iter()
                    .map(|e| &e.params[..])
                    .collect(),
            }
        })
    }

    /// The gate of the DMP dimensions, for methods that have them.
    pub(crate) fn action_gate(&self) -> Option<crate::env::ActionGate> {
        self.subgoals
            .uses_dmp_params()
            .then_some(crate::env::ActionGate {
                obs_index: DMP_GATE_INDEX,
                dims: CONTROLLER_ACTION_DIM..CONTROLLER_ACTION_DIM + DMP_PARAMS,
            })
    }

    /// See [`SubgoalPolicy::fresh_copy`]: the IL agent as it was built.
    pub(crate) fn fresh_subgoals(&self) -> anyhow::Result<Option<Box<dyn SubgoalPolicy + Send>>> {
        self.subgoals.fresh_copy()
    }

    /// Algorithm 1's state and the episode counter, tagged `format`.
    pub(crate) fn snapshot(&self, format: &str) -> Option<serde_json::Value> {
        let mut state = serde_json::json!({
            "format": format,
            "episode": self.episode,
            "modular": serde_json::to_value(&self.modular).ok()?,
        });
        if let Some(focus) = &self.start_focus {
            state["start_focus"] = serde_json::to_value(focus.state()).ok()?;
        }
        Some(state)
    }

    /// Restores [`InsertionCore::snapshot`]'s state (of either environment). Algorithm 1's
    /// settings (kappa, end-to-end) stay this run's configured ones; only its state comes from
    /// the snapshot. The environment is between episodes afterwards.
    pub(crate) fn restore(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        let bad = |why: String| EnvError::Backend(format!("insertion env snapshot: {why}"));
        let format = state.get("format").and_then(|f| f.as_str());
        if !format.is_some_and(|f| SNAPSHOT_FORMATS.contains(&f)) {
            return Err(bad(format!(
                "format {format:?}, this build reads {}",
                SNAPSHOT_FORMATS.join(" or ")
            )));
        }
        let episode = state
            .get("episode")
            .and_then(|e| e.as_u64())
            .ok_or_else(|| bad("`episode` missing or not an unsigned integer".into()))?;
        let mut modular = state
            .get("modular")
            .cloned()
            .ok_or_else(|| bad("`modular` missing".into()))?;
        let mine = serde_json::to_value(&self.modular).map_err(|e| bad(e.to_string()))?;
        for setting in [
            "kappa",
            "end_to_end",
            "recall",
            "pitch_bins",
            "share_vectors",
            "mean_proposals",
            "elite_proposals",
            "elite_std",
            "elite_forget_released",
            "keep_rate",
        ] {
            if let (Some(m), Some(v)) = (modular.as_object_mut(), mine.get(setting)) {
                m.insert(setting.to_owned(), v.clone());
            }
        }
        let modular: ModularLearning =
            serde_json::from_value(modular).map_err(|e| bad(format!("`modular`: {e}")))?;
        // A snapshot without a focus state (a run without `[starts] focus`, or one written before
        // it existed) leaves the focus to start afresh.
        if let (Some(focus), Some(saved)) = (&mut self.start_focus, state.get("start_focus")) {
            let saved: StartFocusState = serde_json::from_value(saved.clone())
                .map_err(|e| bad(format!("`start_focus`: {e}")))?;
            focus
                .restore(&saved)
                .map_err(|e| bad(format!("`start_focus`: {e}")))?;
        }
        self.modular = modular;
        self.episode = episode;
        self.running = false;
        self.step = 0;
        self.last_summary = None;
        Ok(())
    }
}

pub struct LocalInsertionEnv {
    core: InsertionCore,
    controller: Controller,
    robot: SimRobot,
}

/// Format tag of [`LocalInsertionEnv`]'s snapshot.
const SNAPSHOT_FORMAT: &str = "local-insertion-env/1";

impl LocalInsertionEnv {
    pub fn new(
        task: TaskConfig,
        controller_cfg: &ControllerConfig,
        reward_cfg: RewardConfig,
        modular: ModularLearning,
        subgoals: Box<dyn SubgoalPolicy + Send>,
        seed: u64,
    ) -> anyhow::Result<Self> {
        let sim = sim::Sim::new(&task, seed)?;
        let goal = sim.target_pose();
        let mut robot = SimRobot::from_sim(sim);
        let mut controller = Controller::new(controller_cfg);
        controller
            .attach(&mut robot)
            .map_err(|e| anyhow::anyhow!("attaching the controller to the simulator: {e}"))?;
        Ok(Self {
            core: InsertionCore::new(task, reward_cfg, modular, subgoals, goal),
            controller,
            robot,
        })
    }

    pub fn task(&self) -> &TaskConfig {
        &self.core.task
    }

    pub fn modular(&self) -> &ModularLearning {
        &self.core.modular
    }

    /// See [`SubgoalPolicy::fresh_copy`]: this environment's IL agent as it was built.
    pub fn fresh_subgoals(&self) -> anyhow::Result<Option<Box<dyn SubgoalPolicy + Send>>> {
        self.core.fresh_subgoals()
    }

    /// See [`ModularLearning::freeze`].
    pub fn freeze_dmp(&mut self, params: [f64; DMP_PARAMS]) {
        self.core.modular.freeze(params);
    }

    /// The summary of the episode that ended with the last step, if it did.
    pub fn last_episode(&self) -> Option<&EpisodeSummary> {
        self.core.last_summary()
    }

    pub fn last_reward_terms(&self) -> Option<&RewardTerms> {
        self.core.last_terms()
    }

    /// The state the last reset or step left, in physical units.
    pub fn step_state(&self) -> StepState {
        self.core.step_state()
    }

    /// Episodes started so far (the controller's episode id of the current one).
    pub fn episodes(&self) -> u64 {
        self.core.episode
    }

    /// Evaluation mode (`learner eval`): while on, finished episodes leave Algorithm 1's flag,
    /// counter and frozen parameters as they are, so every trial uses the same DMP parameters
    /// (the frozen ones if set, else the first action's).
    pub fn set_evaluation(&mut self, on: bool) {
        self.core.evaluation = on;
    }

    /// Replaces the start-pose distribution. It takes effect at the next seeded `reset`, which
    /// builds a fresh simulator from the task (an unseeded reset keeps the current simulator
    /// and its distribution).
    pub fn set_start_distribution(&mut self, start: StartDistribution) {
        self.core.task.start = start;
    }

    /// Weights the start-pose groups of training episodes by their recent failures (`[starts]`;
    /// `focus = 0` turns it off), over the groups of the task's start distribution as it is
    /// now; the group of an episode is drawn from `seed` and the episode number.
    pub fn set_start_focus(&mut self, cfg: &StartsConfig, seed: u64) {
        self.core.set_start_focus(cfg, seed);
    }

    /// Backs the part off a stall in contact (`[retreat]`; `after_steps = 0` turns it off), in
    /// every episode from the next one on.
    pub fn set_retreat(&mut self, cfg: &RetreatConfig) {
        self.core.set_retreat(cfg);
    }

    /// The probability of each start-pose group for the next training episode, if `[starts]
    /// focus` is on.
    pub fn start_weights(&self) -> Option<Vec<f64>> {
        self.core.start_weights()
    }

    /// The start-pose group (1-4) of the current (or last) episode's start.
    pub fn start_group(&self) -> u32 {
        self.core.episode_group as u32 + 1
    }

    /// The action (in [-1, 1]) of the nominal controller: zero motion offset, the base gains,
    /// selection matrix `selection` (1 = position control), DMP parameters 0.
    pub fn nominal_action(&self, selection: &[f64; 6]) -> Vec<f64> {
        nominal_action(self.core.act_spec.dim(), selection)
    }

    pub fn sim(&self) -> &sim::Sim {
        self.robot.sim()
    }
}

impl Environment for LocalInsertionEnv {
    fn name(&self) -> &str {
        &self.core.task.name
    }

    fn observation_spec(&self) -> &BoxSpec {
        &self.core.obs_spec
    }

    fn action_spec(&self) -> &BoxSpec {
        &self.core.act_spec
    }

    fn action_gate(&self) -> Option<crate::env::ActionGate> {
        self.core.action_gate()
    }

    fn gated_mean_chance(&self) -> f64 {
        self.core.gated_mean_chance()
    }

    fn gated_elites(&self) -> Option<crate::env::GatedElites<'_>> {
        self.core.gated_elites()
    }

    /// The observation carries the episode's progress (`PROGRESS_INDEX`).
    fn time_limit_is_terminal(&self) -> bool {
        true
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<(), EnvError> {
        check_shapes(self, None, obs)?;
        if let Some(seed) = seed {
            // A fresh simulator reseeds every random stream (start poses, sensor noise).
            let sim = sim::Sim::new(&self.core.task, seed)
                .map_err(|e| EnvError::Backend(e.to_string()))?;
            self.robot = SimRobot::from_sim(sim);
        }
        let start = match self.core.focused_start() {
            Some(group) => self.robot.sim_mut().sample_start_pose_from(&group),
            None => self.robot.sim_mut().sample_start_pose(),
        };
        let backend = |e: controller_rt::RobotError| EnvError::Backend(e.to_string());
        match self
            .controller
            .reset(&start, &mut self.robot)
            .map_err(backend)?
        {
            ReplyCode::Ok => {}
            other => {
                return Err(EnvError::Backend(format!(
                    "controller reset answered {other}"
                )));
            }
        }
        let episode = self.core.next_episode();
        match self.controller.start_episode(episode, true) {
            ReplyCode::Ok => {}
            other => return Err(EnvError::Backend(format!("start episode answered {other}"))),
        }
        let first = self.controller.take_observation();
        self.core.begin_episode(&start, first, obs)
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<Transition, EnvError> {
        check_shapes(self, Some(action), obs)?;
        if !self.core.running {
            return Err(EnvError::NotRunning);
        }
        let a = self.core.action_message(action)?;
        let (o, _applied) = self
            .controller
            .step_action(&a, &mut self.robot)
            .map_err(|e| EnvError::Backend(e.to_string()))?;
        let seated = self.robot.sim().sensors().truth.seated;
        let (t, end) = self.core.after_step(o, seated, obs)?;
        if end.is_some() {
            self.controller.stop_episode();
        }
        Ok(t)
    }

    /// Algorithm 1's state (flag, failure counter, frozen DMP parameters, releases) and the
    /// episode counter, as JSON. The simulator's mid-episode state is not part of it: after a
    /// restore the environment is between episodes, and a resumed run starts a new episode
    /// (use [`crate::insertion::build::resume_latest`], which makes the trainer reset). The IL
    /// agent's fine-tuned skill policy is not saved either: it is re-fine-tuned on the adapted
    /// profile at the next episode start, warm-started from the base-task policy.
    fn snapshot(&self) -> Option<serde_json::Value> {
        self.core.snapshot(SNAPSHOT_FORMAT)
    }

    /// Restores [`Environment::snapshot`]'s state (also one an [`IpcInsertionEnv`] wrote).
    /// Algorithm 1's settings (kappa, end-to-end) stay this run's configured ones; only its
    /// state comes from the snapshot.
    fn restore(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.core.restore(state)
    }
}

/// The insertion environment of a learner config: `local` or `ipc` (the `env` key).
pub enum InsertionEnv {
    Local(Box<LocalInsertionEnv>),
    Ipc(Box<IpcInsertionEnv>),
}

macro_rules! both {
    ($self:expr, $e:ident => $body:expr) => {
        match $self {
            InsertionEnv::Local($e) => $body,
            InsertionEnv::Ipc($e) => $body,
        }
    };
}

impl InsertionEnv {
    pub fn task(&self) -> &TaskConfig {
        both!(self, e => e.task())
    }
    pub fn modular(&self) -> &ModularLearning {
        both!(self, e => e.modular())
    }
    /// See [`SubgoalPolicy::fresh_copy`].
    pub fn fresh_subgoals(&self) -> anyhow::Result<Option<Box<dyn SubgoalPolicy + Send>>> {
        both!(self, e => e.fresh_subgoals())
    }
    /// See [`ModularLearning::freeze`].
    pub fn freeze_dmp(&mut self, params: [f64; DMP_PARAMS]) {
        both!(self, e => e.freeze_dmp(params))
    }
    /// The summary of the episode that ended with the last step, if it did.
    pub fn last_episode(&self) -> Option<&EpisodeSummary> {
        both!(self, e => e.last_episode())
    }
    pub fn last_reward_terms(&self) -> Option<&RewardTerms> {
        both!(self, e => e.last_reward_terms())
    }
    /// See [`LocalInsertionEnv::step_state`].
    pub fn step_state(&self) -> StepState {
        both!(self, e => e.step_state())
    }
    pub fn episodes(&self) -> u64 {
        both!(self, e => e.episodes())
    }
    /// See [`LocalInsertionEnv::set_evaluation`].
    pub fn set_evaluation(&mut self, on: bool) {
        both!(self, e => e.set_evaluation(on))
    }
    /// See [`LocalInsertionEnv::set_start_distribution`].
    pub fn set_start_distribution(&mut self, start: StartDistribution) {
        both!(self, e => e.set_start_distribution(start))
    }
    /// See [`LocalInsertionEnv::set_start_focus`].
    pub fn set_start_focus(&mut self, cfg: &StartsConfig, seed: u64) {
        both!(self, e => e.set_start_focus(cfg, seed))
    }
    /// See [`LocalInsertionEnv::set_retreat`].
    pub fn set_retreat(&mut self, cfg: &RetreatConfig) {
        both!(self, e => e.set_retreat(cfg))
    }
    /// See [`LocalInsertionEnv::start_weights`].
    pub fn start_weights(&self) -> Option<Vec<f64>> {
        both!(self, e => e.start_weights())
    }
    /// See [`nominal_action`].
    pub fn nominal_action(&self, selection: &[f64; 6]) -> Vec<f64> {
        both!(self, e => e.nominal_action(selection))
    }
}

impl Environment for InsertionEnv {
    fn name(&self) -> &str {
        both!(self, e => e.name())
    }
    fn observation_spec(&self) -> &BoxSpec {
        both!(self, e => e.observation_spec())
    }
    fn action_spec(&self) -> &BoxSpec {
        both!(self, e => e.action_spec())
    }
    fn action_gate(&self) -> Option<crate::env::ActionGate> {
        both!(self, e => e.action_gate())
    }
    fn gated_mean_chance(&self) -> f64 {
        both!(self, e => e.gated_mean_chance())
    }
    fn gated_elites(&self) -> Option<crate::env::GatedElites<'_>> {
        both!(self, e => e.gated_elites())
    }
    fn time_limit_is_terminal(&self) -> bool {
        both!(self, e => e.time_limit_is_terminal())
    }
    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<(), EnvError> {
        both!(self, e => e.reset(seed, obs))
    }
    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<Transition, EnvError> {
        both!(self, e => e.step(action, obs))
    }
    fn snapshot(&self) -> Option<serde_json::Value> {
        both!(self, e => e.snapshot())
    }
    fn restore(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        both!(self, e => e.restore(state))
    }
}
