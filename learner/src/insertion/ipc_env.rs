//! The `ipc` insertion environment: the same task as [`super::env::LocalInsertionEnv`]
//! (observation, action, reward, episode ends and Algorithm 1 are the shared
//! [`InsertionCore`]), but the controller is a running `controller-rt` daemon reached over
//! iceoryx2 ([`controller_rt::ipc::Client`]). The daemon runs the same law and supervisor code.
//!
//! Per episode: the learner draws the start pose from the task's start distribution with the
//! simulator's own sampler ([`sim::Sim::sample_start_pose`] of a simulator built from the task,
//! used for nothing else), sends `Reset` to it, waits for `Idle` (a real arm first retracts,
//! then moves there at the reset speeds; see `IpcInsertionEnv::move_to_start`), sends `StartEpisode` and takes the episode's first observation, which the
//! daemon publishes with its reply. Per step it sends one `Action` and takes the observation
//! that answers it:
//!
//! - **lockstep** (`ipc.mode = "lockstep"`, simulator backend only): the daemon runs the
//!   action's 25 ticks at once and answers with exactly one observation. Simulated time stands
//!   still between actions and between episodes, so training is not bound to the wall clock;
//! - **real time** (`ipc.mode = "realtime"`, any backend): the daemon's 500 Hz loop runs on the
//!   wall clock and publishes an observation every 25 ticks; the step's observation is the first
//!   one that reports the action in force (`action_seq`), or, if the controller did not apply it
//!   (rejected), the second one after sending. A learner slower than 50 ms per step loses
//!   control periods, and one slower than the controller's `stale_action_ms` makes it hold.
//!
//! Differences from `local`, by construction:
//! - **Success** is the pose criterion alone: the TCP within the task's position and
//!   orientation tolerance of the goal. There is no simulator ground truth over IPC (the
//!   daemon may drive a real arm); the goal pose lies inside the groove, so reaching it means
//!   the part is inserted. `local` also requires the simulator's "seated".
//! - Start poses come from the learner's sampler, whose random stream is not the daemon's
//!   simulator's. With the same seed the first episode's start pose is the local one; later ones
//!   differ from `local`'s (there the same stream also draws the sensor noise).
//! - The daemon uses its own controller config (gain ranges, safety limits); the learner's
//!   `--controller-config` is not sent.
//!
//! Refusals, checked at connection through the daemon's `info` service: no daemon for the
//! instance, a daemon simulating another task, lockstep on a robot-paced backend (UR3e).

use super::env::{EpisodeSummary, InsertionCore, StepState, nominal_action};
use super::modular::{DMP_PARAMS, ModularLearning};
use super::reward::RewardTerms;
use super::subgoal::SubgoalPolicy;
use crate::env::{BoxSpec, EnvError, Environment, Transition, check_shapes};
use anyhow::{Context, bail};
use controller_rt::ipc::{Client, DaemonInfo, IpcError, WaitMode};
use shared::Pose;
use shared::config::{
    IpcConfig, IpcMode, RewardConfig, StartDistribution, StartsConfig, TaskConfig,
};
use shared::messages::{
    CommandKind, CommandRequest, CommandResponse, EpisodeEnd as ControllerEpisodeEnd, FaultCode,
    Observation, ReplyCode, SupervisorState,
};
use std::time::{Duration, Instant};

/// Format tag of [`IpcInsertionEnv`]'s snapshot.
pub(crate) const SNAPSHOT_FORMAT: &str = "ipc-insertion-env/1";

/// The command line that starts a daemon an `ipc` learner of `task` can use.
fn start_hint(instance: &str, task: &str) -> String {
    format!(
        "controller-rt --config configs/controller.toml --instance {instance} --task {task} \
         (backend = \"sim\" for ipc.mode = \"lockstep\")"
    )
}

pub struct IpcInsertionEnv {
    core: InsertionCore,
    client: Client,
    cfg: IpcConfig,
    instance: String,
    /// Draws start poses only (its physics never steps).
    sampler: sim::Sim,
    info: Option<DaemonInfo>,
    /// Steps whose action the controller did not report in force (real time only).
    unapplied_actions: u64,
}

impl IpcInsertionEnv {
    /// Connects to the controller-rt serving `instance` and checks that it can run this
    /// learner's episodes (task, lockstep); then builds the IL agent with `subgoals` (called
    /// only once the daemon passed, as it may take seconds). `seed` seeds the start-pose
    /// sampler.
    pub fn connect(
        task: TaskConfig,
        instance: &str,
        ipc: &IpcConfig,
        reward_cfg: RewardConfig,
        modular: ModularLearning,
        subgoals: impl FnOnce() -> anyhow::Result<Box<dyn SubgoalPolicy + Send>>,
        seed: u64,
    ) -> anyhow::Result<Self> {
        // iceoryx2 logs harmless warnings (no config file) on stdout by default.
        iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
        let client = Client::connect(instance)
            .with_context(|| format!("opening the iceoryx2 services of instance `{instance}`"))?;
        let deadline = Instant::now() + Duration::from_secs_f64(ipc.connect_timeout_s);
        while !client.controller_present() {
            if Instant::now() >= deadline {
                bail!(
                    "no controller-rt for instance `{instance}`: start it with `{}`",
                    start_hint(instance, &task.name)
                );
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let timeout = Duration::from_secs_f64(ipc.command_timeout_s);
        client
            .command(&CommandRequest::new(CommandKind::Status), timeout)
            .with_context(|| format!("asking controller-rt `{instance}` for its status"))?;
        let info = client
            .daemon_info(timeout)
            .with_context(|| format!("asking controller-rt `{instance}` what it runs"))?;
        match &info {
            Some(info) => {
                if ipc.mode == IpcMode::Lockstep && !info.lockstep_capable() {
                    bail!("{}", lockstep_refusal(instance, info.backend()));
                }
                if let Some(daemon_task) = info.task()
                    && daemon_task != task.name
                {
                    bail!(
                        "controller-rt for instance `{instance}` simulates task `{daemon_task}`, \
                         this learner trains `{}`: restart it with `{}`",
                        task.name,
                        start_hint(instance, &task.name)
                    );
                }
            }
            None => eprintln!(
                "warning: controller-rt `{instance}` does not tell its backend and task (no \
                 `info` service); make sure it runs task `{}`",
                task.name
            ),
        }
        let subgoals = subgoals()?;
        let sampler = sim::Sim::new(&task, seed)?;
        let goal = sampler.target_pose();
        Ok(Self {
            core: InsertionCore::new(task, reward_cfg, modular, subgoals, goal),
            client,
            cfg: ipc.clone(),
            instance: instance.to_owned(),
            sampler,
            info,
            unapplied_actions: 0,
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

    /// See [`super::env::LocalInsertionEnv::set_evaluation`].
    pub fn set_evaluation(&mut self, on: bool) {
        self.core.evaluation = on;
    }

    /// Replaces the start-pose distribution; it takes effect at the next seeded `reset`, which
    /// rebuilds the sampler from the task (as `local` rebuilds its simulator).
    pub fn set_start_distribution(&mut self, start: StartDistribution) {
        self.core.task.start = start;
    }

    /// See [`super::env::LocalInsertionEnv::set_start_focus`].
    pub fn set_start_focus(&mut self, cfg: &StartsConfig, seed: u64) {
        self.core.set_start_focus(cfg, seed);
    }

    /// See [`super::env::LocalInsertionEnv::set_retreat`].
    pub fn set_retreat(&mut self, cfg: &shared::config::RetreatConfig) {
        self.core.set_retreat(cfg);
    }

    /// See [`super::env::LocalInsertionEnv::start_weights`].
    pub fn start_weights(&self) -> Option<Vec<f64>> {
        self.core.start_weights()
    }

    /// See [`nominal_action`].
    pub fn nominal_action(&self, selection: &[f64; 6]) -> Vec<f64> {
        nominal_action(self.core.act_spec.dim(), selection)
    }

    /// What the daemon said it runs (`None` for a daemon without the `info` service).
    pub fn daemon_info(&self) -> Option<&DaemonInfo> {
        self.info.as_ref()
    }

    /// Real-time steps whose observation did not report the step's action in force (the
    /// controller rejected or dropped it).
    pub fn unapplied_actions(&self) -> u64 {
        self.unapplied_actions
    }

    fn ipc_error(&self, what: &str, e: IpcError) -> EnvError {
        EnvError::Backend(format!("controller-rt `{}`: {what}: {e}", self.instance))
    }

    fn command(&self, req: &CommandRequest, what: &str) -> Result<CommandResponse, EnvError> {
        self.client
            .command(req, Duration::from_secs_f64(self.cfg.command_timeout_s))
            .map_err(|e| self.ipc_error(what, e))
    }

    fn refused(&self, what: &str, r: &CommandResponse) -> EnvError {
        EnvError::Backend(format!(
            "controller-rt `{}` refused {what}: {} (supervisor {}, fault {})",
            self.instance,
            code_name::<ReplyCode>(r.reply),
            code_name::<SupervisorState>(r.supervisor_state),
            code_name::<FaultCode>(r.fault),
        ))
    }

    /// Resets the controller to `pose` and waits until it is `Idle` there. `Ok(Err(status))`:
    /// the move ended in a fault (a contact on the way), which the next reset clears.
    fn reset_to(&self, pose: &Pose) -> Result<Result<(), CommandResponse>, EnvError> {
        let mut req = CommandRequest::new(CommandKind::Reset);
        req.pose = pose.to_array();
        let deadline = Instant::now() + Duration::from_secs_f64(self.cfg.reset_timeout_s);
        loop {
            let r = self.command(&req, "reset")?;
            match ReplyCode::try_from(r.reply) {
                Ok(ReplyCode::Ok) => break,
                // A reset move of a previous request is still under way.
                Ok(ReplyCode::Busy) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Ok(ReplyCode::InvalidArgument) => {
                    return Err(EnvError::Backend(format!(
                        "controller-rt `{}` refused the reset pose {:?}: outside its workspace \
                         (safety.workspace_min/max of its config)",
                        self.instance,
                        pose.to_array()
                    )));
                }
                _ => return Err(self.refused("the reset", &r)),
            }
        }
        let status = CommandRequest::new(CommandKind::Status);
        loop {
            let r = self.command(&status, "status")?;
            match SupervisorState::try_from(r.supervisor_state) {
                Ok(SupervisorState::Idle) => return Ok(Ok(())),
                Ok(SupervisorState::Fault) => return Ok(Err(r)),
                Ok(SupervisorState::Resetting) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(10));
                }
                Ok(SupervisorState::Resetting) => {
                    return Err(EnvError::Backend(format!(
                        "controller-rt `{}`: the reset move did not end within \
                         ipc.reset_timeout_s = {} s",
                        self.instance, self.cfg.reset_timeout_s
                    )));
                }
                _ => return Err(self.refused("to end the reset in Idle", &r)),
            }
        }
    }

    /// Waits until the measured wrench is below half the task's limits. After a collision the
    /// supervisor backs the arm off; a reset commanded while the part is still pressed would
    /// fault again at once (the supervisor checks the wrench during reset moves too).
    fn wait_unloaded(&self) -> Result<(), EnvError> {
        let deadline = Instant::now() + Duration::from_secs_f64(self.cfg.reset_timeout_s);
        let limit = self.core.task.max_wrench;
        loop {
            let state = self.client.latest_state();
            if let Some(s) = &state
                && s.wrench.iter().zip(&limit).all(|(w, m)| w.abs() < 0.5 * m)
            {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(EnvError::Backend(format!(
                    "controller-rt `{}`: the tool is still loaded after ipc.reset_timeout_s = {} \
                     s (wrench {:?}): is the part jammed?",
                    self.instance,
                    self.cfg.reset_timeout_s,
                    state.map(|s| s.wrench)
                )));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Brings the arm to `start`, `Idle`. A simulator teleports there. A real arm moves at the
    /// reset speeds along a straight line, which from inside or beside the groove could drag
    /// the part through the fixture: once the tool is unloaded ([`Self::wait_unloaded`]) it
    /// first rises by `ipc.retract_m` (and at least to the start's height) with its orientation
    /// kept, then moves to the start. A move that ends in a fault (a contact on the way; the
    /// supervisor backs off) is retried from where the arm stopped, twice.
    fn move_to_start(&self, start: &Pose) -> Result<(), EnvError> {
        let teleports = self.info.as_ref().is_some_and(|i| i.lockstep_capable());
        let mut last_fault = None;
        for _attempt in 0..3 {
            if !teleports {
                self.wait_unloaded()?;
                let here = self
                    .client
                    .latest_state()
                    .and_then(|s| Pose::from_array(s.pose).ok())
                    .unwrap_or(*start);
                let mut above = here;
                above.position.z +=
                    (start.position.z - here.position.z).max(0.0) + self.cfg.retract_m;
                if let Err(r) = self.reset_to(&above)? {
                    last_fault = Some(r);
                    continue;
                }
            }
            match self.reset_to(start)? {
                Ok(()) => return Ok(()),
                Err(r) => last_fault = Some(r),
            }
        }
        let r = last_fault.expect("a failed attempt records its fault");
        Err(EnvError::Backend(format!(
            "controller-rt `{}`: 3 reset moves to the start pose {:?} ended in fault {}",
            self.instance,
            start.to_array(),
            code_name::<FaultCode>(r.fault)
        )))
    }

    /// Starts episode `episode` and returns its first observation.
    fn start(&self, episode: u64) -> Result<Observation, EnvError> {
        let lockstep = self.cfg.mode == IpcMode::Lockstep;
        let mut req = CommandRequest::new(CommandKind::StartEpisode);
        req.episode = episode;
        req.lockstep = u32::from(lockstep);
        self.client.drain_observations();
        let r = self.command(&req, "start episode")?;
        match ReplyCode::try_from(r.reply) {
            Ok(ReplyCode::Ok) => {}
            Ok(ReplyCode::InvalidArgument) if lockstep => {
                let backend = self.info.as_ref().map_or("of this daemon", |i| i.backend());
                return Err(EnvError::Backend(lockstep_refusal(&self.instance, backend)));
            }
            _ => return Err(self.refused("to start an episode", &r)),
        }
        // The daemon publishes the first observation before its reply; in real time, boundary
        // observations of the new episode may follow it.
        self.wait_for(|o| o.episode == episode, "the episode's first observation")
    }

    /// The next observation that satisfies `accept`, within the step timeout.
    fn wait_for(
        &self,
        mut accept: impl FnMut(&Observation) -> bool,
        what: &str,
    ) -> Result<Observation, EnvError> {
        let timeout = Duration::from_secs_f64(self.cfg.step_timeout_s);
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let o = self
                .client
                .wait_observation(WaitMode::Event, left)
                .map_err(|e| self.ipc_error(&format!("waiting for {what}"), e))?;
            if accept(&o) {
                return Ok(o);
            }
            if Instant::now() >= deadline {
                return Err(EnvError::Backend(format!(
                    "controller-rt `{}`: no {what} within ipc.step_timeout_s = {} s",
                    self.instance, self.cfg.step_timeout_s
                )));
            }
        }
    }

    fn stop(&self) -> Result<(), EnvError> {
        // Rejected means the episode already ended (a fault): nothing to stop.
        self.command(
            &CommandRequest::new(CommandKind::StopEpisode),
            "stop episode",
        )
        .map(|_| ())
    }
}

fn code_name<T: TryFrom<u32> + std::fmt::Display>(code: u32) -> String {
    T::try_from(code).map_or_else(|_| format!("unknown code {code}"), |v| v.to_string())
}

fn lockstep_refusal(instance: &str, backend: &str) -> String {
    format!(
        "backend {backend} cannot run lockstep (controller-rt `{instance}`: the robot's 500 Hz \
         packets pace its loop); set ipc.mode = \"realtime\" in the learner config"
    )
}

impl Environment for IpcInsertionEnv {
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

    /// The observation carries the episode's progress (`super::env::PROGRESS_INDEX`).
    fn time_limit_is_terminal(&self) -> bool {
        true
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<(), EnvError> {
        check_shapes(self, None, obs)?;
        if let Some(seed) = seed {
            self.sampler = sim::Sim::new(&self.core.task, seed)
                .map_err(|e| EnvError::Backend(e.to_string()))?;
        }
        if self.core.running {
            // A reset in mid-episode (a resumed run): end the controller's episode first.
            self.core.running = false;
            self.stop()?;
        }
        let start = match self.core.focused_start() {
            Some(group) => self.sampler.sample_start_pose_from(&group),
            None => self.sampler.sample_start_pose(),
        };
        self.move_to_start(&start)?;
        let episode = self.core.next_episode();
        let first = self.start(episode)?;
        self.core.begin_episode(&start, first, obs)
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<Transition, EnvError> {
        check_shapes(self, Some(action), obs)?;
        if !self.core.running {
            return Err(EnvError::NotRunning);
        }
        let a = self.core.action_message(action)?;
        let episode = a.episode;
        let o = match self.cfg.mode {
            IpcMode::Lockstep => {
                let timeout = Duration::from_secs_f64(self.cfg.step_timeout_s);
                let o = self
                    .client
                    .step(&a, WaitMode::Event, timeout)
                    .map_err(|e| self.ipc_error("lockstep step", e))?;
                if o.episode != episode {
                    return Err(EnvError::Backend(format!(
                        "controller-rt `{}` answered step {} of episode {episode} with an \
                         observation of episode {}: another learner uses this instance",
                        self.instance, a.seq, o.episode
                    )));
                }
                o
            }
            IpcMode::Realtime => {
                self.client.drain_observations();
                self.client
                    .send_action(&a)
                    .map_err(|e| self.ipc_error("sending the action", e))?;
                let mut seen = 0;
                let mut applied = true;
                let o = self.wait_for(
                    |o| {
                        if o.episode != episode {
                            return false;
                        }
                        seen += 1;
                        let done = o.action_seq >= a.seq
                            || o.episode_end != ControllerEpisodeEnd::None.code()
                            || o.fault != FaultCode::None.code();
                        // Not in force after two control periods: the controller did not take it.
                        applied = done;
                        done || seen >= 2
                    },
                    "observation of the action",
                )?;
                if !applied {
                    self.unapplied_actions += 1;
                }
                o
            }
        };
        if o.episode_end == ControllerEpisodeEnd::Stopped.code() {
            self.core.running = false;
            return Err(EnvError::Backend(format!(
                "controller-rt `{}`: episode {episode} was stopped by another client",
                self.instance
            )));
        }
        // No ground truth over IPC: success is the pose criterion (module docs).
        let (t, end) = self.core.after_step(o, true, obs)?;
        if end.is_some() {
            self.stop()?;
        }
        Ok(t)
    }

    /// As [`super::env::LocalInsertionEnv`]'s: Algorithm 1's state and the episode counter;
    /// after a restore the environment is between episodes.
    fn snapshot(&self) -> Option<serde_json::Value> {
        self.core.snapshot(SNAPSHOT_FORMAT)
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<(), EnvError> {
        self.core.restore(state)
    }
}

impl Drop for IpcInsertionEnv {
    fn drop(&mut self) {
        if self.core.running {
            // Hold the arm now rather than after the controller's stale-action timeout.
            let _ = self.client.command(
                &CommandRequest::new(CommandKind::StopEpisode),
                Duration::from_millis(500),
            );
        }
    }
}
