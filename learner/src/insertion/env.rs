//! The `local` insertion environment: the controller law and supervisor of `controller-rt` and
//! the simulator of `sim`, linked in-process and stepped in lockstep (one RL step = 25 control
//! ticks, as fast as the CPU allows). The daemon runs the very same [`Controller`] code.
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
//!
//! Episode ends (DESIGN.md): success (part seated, position error < tolerance, orientation error
//! < tolerance) terminates; a collision (any wrench component over the task's limit, or a
//! supervisor fault) terminates; the step limit truncates.

use super::modular::{DMP_PARAMS, ModularLearning};
use super::reward::{Outcome, RewardTerms, reward};
use super::subgoal::SubgoalPolicy;
use crate::env::{BoxSpec, EnvError, Environment, Transition, check_shapes};
use controller_rt::Controller;
use controller_rt::sim_backend::SimRobot;
use shared::Pose;
use shared::config::{ControllerConfig, RewardConfig, TaskConfig};
use shared::messages::{Action, CONTROLLER_ACTION_DIM, FaultCode, ReplyCode, WRENCH_HISTORY_LEN};

/// Observation length (see the module docs).
pub const OBSERVATION_DIM: usize = 6 + 6 + 6 + 6 * WRENCH_HISTORY_LEN + DMP_PARAMS + 2;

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
}

pub struct LocalInsertionEnv {
    task: TaskConfig,
    reward_cfg: RewardConfig,
    controller: Controller,
    robot: SimRobot,
    subgoals: Box<dyn SubgoalPolicy + Send>,
    modular: ModularLearning,
    obs_spec: BoxSpec,
    act_spec: BoxSpec,
    goal: Pose,
    subgoal: Pose,
    dmp_params: [f64; DMP_PARAMS],
    episode: u64,
    step: u32,
    running: bool,
    total_reward: f64,
    peak_force: f64,
    last_terms: Option<RewardTerms>,
    last_summary: Option<EpisodeSummary>,
    last_obs: shared::messages::Observation,
    /// Evaluation mode: episodes do not update Algorithm 1's state.
    evaluation: bool,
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
        let act_dim = CONTROLLER_ACTION_DIM
            + if subgoals.uses_dmp_params() {
                DMP_PARAMS
            } else {
                0
            };
        Ok(Self {
            obs_spec: BoxSpec::new(vec![-10.0; OBSERVATION_DIM], vec![10.0; OBSERVATION_DIM]),
            act_spec: BoxSpec::new(vec![-1.0; act_dim], vec![1.0; act_dim]),
            task,
            reward_cfg,
            controller,
            robot,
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
            last_terms: None,
            last_summary: None,
            last_obs: shared::messages::Observation::zeroed(),
            evaluation: false,
        })
    }

    pub fn task(&self) -> &TaskConfig {
        &self.task
    }

    pub fn modular(&self) -> &ModularLearning {
        &self.modular
    }

    /// The summary of the episode that ended with the last step, if it did.
    pub fn last_episode(&self) -> Option<&EpisodeSummary> {
        self.last_summary.as_ref()
    }

    pub fn last_reward_terms(&self) -> Option<&RewardTerms> {
        self.last_terms.as_ref()
    }

    /// Episodes started so far (the controller's episode id of the current one).
    pub fn episodes(&self) -> u64 {
        self.episode
    }

    /// Evaluation mode (`learner eval`): while on, finished episodes leave Algorithm 1's flag,
    /// counter and frozen parameters as they are, so every trial uses the same DMP parameters
    /// (the frozen ones if set, else the first action's).
    pub fn set_evaluation(&mut self, on: bool) {
        self.evaluation = on;
    }

    /// Replaces the start-pose distribution. It takes effect at the next seeded `reset`, which
    /// builds a fresh simulator from the task (an unseeded reset keeps the current simulator
    /// and its distribution).
    pub fn set_start_distribution(&mut self, start: shared::config::StartDistribution) {
        self.task.start = start;
    }

    pub fn sim(&self) -> &sim::Sim {
        self.robot.sim()
    }

    fn write_observation(&self, obs: &mut [f32]) {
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
    }

    fn success(&self, pose: &Pose) -> bool {
        let s = &self.task.success;
        self.robot.sim().sensors().truth.seated
            && pose.distance(&self.goal) < s.position_tolerance
            && pose.angle_to(&self.goal).to_degrees() < s.orientation_tolerance_deg
    }
}

impl Environment for LocalInsertionEnv {
    fn name(&self) -> &str {
        &self.task.name
    }

    fn observation_spec(&self) -> &BoxSpec {
        &self.obs_spec
    }

    fn action_spec(&self) -> &BoxSpec {
        &self.act_spec
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<(), EnvError> {
        check_shapes(self, None, obs)?;
        if let Some(seed) = seed {
            // A fresh simulator reseeds every random stream (start poses, sensor noise).
            let sim =
                sim::Sim::new(&self.task, seed).map_err(|e| EnvError::Backend(e.to_string()))?;
            self.robot = SimRobot::from_sim(sim);
        }
        let start = self.robot.sim_mut().sample_start_pose();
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
        self.episode += 1;
        match self.controller.start_episode(self.episode, true) {
            ReplyCode::Ok => {}
            other => return Err(EnvError::Backend(format!("start episode answered {other}"))),
        }
        self.step = 0;
        self.total_reward = 0.0;
        self.peak_force = 0.0;
        self.running = true;
        self.last_summary = None;
        self.dmp_params = self.modular.episode_params(&[0.0; DMP_PARAMS]);
        self.last_obs = self.controller.take_observation();
        let pose = Pose::from_array(self.last_obs.pose).unwrap_or(start);
        self.subgoals
            .begin_episode(&start, &self.goal, &self.dmp_params)
            .map_err(|e| EnvError::Backend(format!("subgoal policy: {e:#}")))?;
        self.subgoal = self.subgoals.subgoal(&pose, &self.goal);
        self.write_observation(obs);
        Ok(())
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<Transition, EnvError> {
        check_shapes(self, Some(action), obs)?;
        if !self.running {
            return Err(EnvError::NotRunning);
        }
        if self.step == 0 && self.subgoals.uses_dmp_params() && !self.modular.is_frozen() {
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
        let (o, _applied) = self
            .controller
            .step_action(&a, &mut self.robot)
            .map_err(|e| EnvError::Backend(e.to_string()))?;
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
        let outcome = if over_limit || supervisor_fault != FaultCode::None {
            Outcome::Collision
        } else if self.success(&pose) {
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
            self.controller.stop_episode();
            if !self.evaluation {
                self.modular
                    .end_episode(end == EpisodeEnd::Success, &self.dmp_params);
            }
            self.last_summary = Some(EpisodeSummary {
                end,
                steps: self.step,
                total_reward: self.total_reward,
                peak_force: self.peak_force,
                final_distance: pose.distance(&self.goal),
            });
        } else {
            self.subgoal = self.subgoals.subgoal(&pose, &self.goal);
        }
        self.write_observation(obs);
        Ok(Transition {
            reward: terms.total(),
            terminated: matches!(end, Some(EpisodeEnd::Success | EpisodeEnd::Collision)),
            truncated: end == Some(EpisodeEnd::TimeLimit),
        })
    }

    /// Algorithm 1's state (flag, failure counter, frozen DMP parameters, releases) and the
    /// episode counter, as JSON. The simulator's mid-episode state is not part of it: after a
    /// restore the environment is between episodes, and a resumed run starts a new episode
    /// (use [`crate::insertion::build::resume_latest`], which makes the trainer reset). The IL
    /// agent's fine-tuned skill policy is not saved either: it is re-fine-tuned on the adapted
    /// profile at the next episode start, warm-started from the base-task policy.
    fn snapshot(&self) -> Option<serde_json::Value> {
        Some(serde_json::json!({
            "format": SNAPSHOT_FORMAT,
            "episode": self.episode,
            "modular": serde_json::to_value(&self.modular).ok()?,
        }))
    }

    /// Restores [`Environment::snapshot`]'s state. Algorithm 1's settings (kappa, end-to-end)
    /// stay this run's configured ones; only its state comes from the snapshot.
    fn restore(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        let bad = |why: String| EnvError::Backend(format!("insertion env snapshot: {why}"));
        let format = state.get("format").and_then(|f| f.as_str());
        if format != Some(SNAPSHOT_FORMAT) {
            return Err(bad(format!(
                "format {format:?}, this build reads {SNAPSHOT_FORMAT}"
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
        for setting in ["kappa", "end_to_end"] {
            if let (Some(m), Some(v)) = (modular.as_object_mut(), mine.get(setting)) {
                m.insert(setting.to_owned(), v.clone());
            }
        }
        let modular: ModularLearning =
            serde_json::from_value(modular).map_err(|e| bad(format!("`modular`: {e}")))?;
        self.modular = modular;
        self.episode = episode;
        self.running = false;
        self.step = 0;
        self.last_summary = None;
        Ok(())
    }
}
