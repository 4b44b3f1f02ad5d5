//! The controller: law + supervisor + episode bookkeeping over a [`Robot`], the same code for the
//! daemon and for a learner that links it in-process.
//!
//! One control tick ([`Controller::tick`]):
//! 1. `robot.wait_for_cycle()`, `robot.read_state()`;
//! 2. the supervisor checks the measured state (robot fault, force limit, workspace, speed, stale
//!    action) and may raise a fault or hold;
//! 3. while `Running` the law computes the servo target from the current setpoint (subgoal,
//!    reference wrench, gains of the last valid action);
//! 4. the supervisor turns it into the command that leaves (or holds / backs off / resets);
//! 5. `robot.write_command(&command)`; the observation accumulator records the sample.
//!
//! An RL step is [`Controller::step_action`]: apply the action, run 25 ticks, return the
//! [`Observation`].

use crate::law::{ControlLaw, GainMap, Gains, LawInput};
use crate::robot::{Pacing, Robot, RobotError, RobotState};
use crate::supervisor::{ActionRejection, Supervisor, SupervisorCounters};
use shared::Pose;
use shared::config::ControllerConfig;
use shared::messages::{
    Action, CommandKind, CommandRequest, CommandResponse, ControllerState, EpisodeEnd, FaultCode,
    MESSAGE_VERSION, Observation, ReplyCode, SupervisorState, WRENCH_HISTORY_LEN,
};

/// Ticks between two samples of the observation's wrench history (20 ms).
pub const WRENCH_HISTORY_EVERY: u64 = 10;

/// The setpoint held for the 25 ticks of an action.
#[derive(Debug, Clone, Copy)]
pub struct Setpoint {
    pub subgoal: Pose,
    pub reference_wrench: [f64; 6],
    pub gains: Gains,
}

/// Accumulates the per-tick samples an [`Observation`] reports. Fixed-size, no allocation.
#[derive(Debug, Clone)]
struct ObservationAccumulator {
    history: [[f64; 6]; WRENCH_HISTORY_LEN],
    /// Index of the oldest entry in `history`.
    head: usize,
    peak: [f64; 6],
}

impl ObservationAccumulator {
    fn new() -> Self {
        Self {
            history: [[0.0; 6]; WRENCH_HISTORY_LEN],
            head: 0,
            peak: [0.0; 6],
        }
    }

    fn clear(&mut self) {
        *self = Self::new();
    }

    fn record(&mut self, tick: u64, wrench: &[f64; 6]) {
        for (p, w) in self.peak.iter_mut().zip(wrench) {
            *p = p.max(w.abs());
        }
        if tick.is_multiple_of(WRENCH_HISTORY_EVERY) {
            self.history[self.head] = *wrench;
            self.head = (self.head + 1) % WRENCH_HISTORY_LEN;
        }
    }

    fn history_oldest_first(&self) -> [[f64; 6]; WRENCH_HISTORY_LEN] {
        std::array::from_fn(|i| self.history[(self.head + i) % WRENCH_HISTORY_LEN])
    }
}

/// Result of one tick, for the loop and for tests.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickReport {
    pub command: Pose,
    /// The fault raised this tick, if any.
    pub fault: Option<FaultCode>,
    /// True if the law computed the command (state `Running`).
    pub law_active: bool,
}

/// The parallel position/force controller of one robot.
#[derive(Debug, Clone)]
pub struct Controller {
    law: ControlLaw,
    map: GainMap,
    supervisor: Supervisor,
    setpoint: Setpoint,
    episode: u64,
    episode_active: bool,
    episode_end: EpisodeEnd,
    lockstep: bool,
    last_seq: u64,
    tick: u64,
    state: RobotState,
    command: Pose,
    obs: ObservationAccumulator,
    /// A non-teleport reset zeroes the sensor when the move ends.
    zero_after_reset: bool,
    /// Tick count when the current hold began (see `submit_action`).
    held_since_tick: u64,
}

impl Controller {
    /// A controller at rest at the identity pose; call [`Controller::attach`] with the robot
    /// before the first tick so that the hold pose is the robot's actual pose.
    pub fn new(cfg: &ControllerConfig) -> Self {
        let dt = cfg.realtime.period_s;
        let map = GainMap::new(&cfg.gains);
        let gains = map.map(&[0.0; shared::messages::CONTROLLER_ACTION_DIM]);
        Self {
            law: ControlLaw::new(&cfg.gains, &cfg.safety, dt),
            map,
            supervisor: Supervisor::new(&cfg.safety, dt),
            setpoint: Setpoint {
                subgoal: Pose::IDENTITY,
                reference_wrench: [0.0; 6],
                gains,
            },
            episode: 0,
            episode_active: false,
            episode_end: EpisodeEnd::None,
            lockstep: false,
            last_seq: 0,
            tick: 0,
            state: RobotState::at_rest(Pose::IDENTITY),
            command: Pose::IDENTITY,
            obs: ObservationAccumulator::new(),
            zero_after_reset: false,
            held_since_tick: 0,
        }
    }

    /// Reads the robot's state and anchors the hold pose, the last command and the law there.
    pub fn attach(&mut self, robot: &mut dyn Robot) -> Result<(), RobotError> {
        self.state = robot.read_state()?;
        self.anchor_at(self.state.pose);
        Ok(())
    }

    fn anchor_at(&mut self, pose: Pose) {
        self.supervisor.anchor(&pose);
        self.law.reset(&pose);
        self.command = pose;
        self.setpoint.subgoal = pose;
    }

    pub fn supervisor(&self) -> &Supervisor {
        &self.supervisor
    }
    pub fn law(&self) -> &ControlLaw {
        &self.law
    }
    pub fn gain_map(&self) -> &GainMap {
        &self.map
    }
    pub fn setpoint(&self) -> &Setpoint {
        &self.setpoint
    }
    pub fn state(&self) -> SupervisorState {
        self.supervisor.state()
    }
    pub fn fault(&self) -> FaultCode {
        self.supervisor.fault()
    }
    pub fn counters(&self) -> &SupervisorCounters {
        self.supervisor.counters()
    }
    pub fn episode(&self) -> u64 {
        self.episode
    }
    pub fn episode_active(&self) -> bool {
        self.episode_active
    }
    /// True if the running episode asked for lockstep (25 ticks per action, no wall clock).
    pub fn lockstep(&self) -> bool {
        self.episode_active && self.lockstep
    }
    pub fn tick_count(&self) -> u64 {
        self.tick
    }
    /// The latest measured robot state.
    pub fn robot_state(&self) -> &RobotState {
        &self.state
    }
    /// The command sent in the last tick.
    pub fn last_command(&self) -> &Pose {
        &self.command
    }

    /// Validates and applies an action: it becomes the setpoint from the next tick on.
    pub fn submit_action(&mut self, a: &Action) -> Result<(), ActionRejection> {
        let subgoal = self.supervisor.validate_action(a)?;
        let drop = if !self.episode_active {
            Some("no episode is running")
        } else if a.episode != self.episode {
            Some("action belongs to another episode")
        } else if a.seq <= self.last_seq {
            Some("sequence number did not increase")
        } else if !matches!(
            self.supervisor.state(),
            SupervisorState::Running | SupervisorState::Holding
        ) {
            Some("supervisor is not running")
        } else {
            None
        };
        if let Some(why) = drop {
            self.supervisor.count_dropped();
            return Err(ActionRejection::Dropped(why));
        }
        self.last_seq = a.seq;
        self.setpoint = Setpoint {
            subgoal,
            reference_wrench: a.reference_wrench,
            gains: self.map.map(&a.controller),
        };
        if self.supervisor.on_action() && self.tick != self.held_since_tick {
            // Resuming from a hold during which the arm was commanded to stand still: the law
            // starts again where the arm stands. A hold without ticks (lockstep: the robot does
            // not advance between actions) changed nothing, so the law state is kept and the
            // daemon's lockstep path stays identical to the in-process one.
            self.law.reset(&self.state.pose);
        }
        Ok(())
    }

    /// Holds because no action came in time (detected by the caller, e.g. the lockstep loop on
    /// the wall clock); the next valid action resumes.
    pub fn hold_stale(&mut self) -> bool {
        let held = self.supervisor.hold_stale(&self.state.pose);
        if held {
            self.held_since_tick = self.tick;
        }
        held
    }

    /// Periods the loop skipped after an overrun count toward the stale-action timer.
    pub fn add_skipped_ticks(&mut self, n: u64) {
        self.supervisor.add_skipped_ticks(n);
    }

    /// One control tick (see the module docs). A backend error raises the matching fault and is
    /// returned; the controller stays usable (a reset clears the fault).
    pub fn tick(&mut self, robot: &mut dyn Robot) -> Result<TickReport, RobotError> {
        match self.tick_inner(robot) {
            Ok(r) => Ok(r),
            Err(e) => {
                self.supervisor.raise(e.fault(), &self.state.pose);
                self.end_episode_on_fault();
                Err(e)
            }
        }
    }

    fn tick_inner(&mut self, robot: &mut dyn Robot) -> Result<TickReport, RobotError> {
        robot.wait_for_cycle()?;
        self.state = robot.read_state()?;
        let was_holding = self.supervisor.state() == SupervisorState::Holding;
        let fault = self.supervisor.check_state(&self.state);
        if !was_holding && self.supervisor.state() == SupervisorState::Holding {
            // This tick commands the hold pose, so the tick count will differ on resume.
            self.held_since_tick = self.tick;
        }
        if fault.is_some() {
            self.end_episode_on_fault();
        }
        let running = self.supervisor.state() == SupervisorState::Running;
        let law_target = if running {
            let out = self.law.step(&LawInput {
                pose: &self.state.pose,
                twist: &self.state.twist,
                wrench: &self.state.wrench,
                subgoal: &self.setpoint.subgoal,
                reference_wrench: &self.setpoint.reference_wrench,
                gains: &self.setpoint.gains,
            });
            out.target
        } else {
            self.command
        };
        let was_resetting = self.supervisor.state() == SupervisorState::Resetting;
        let (command, law_active) = self.supervisor.command(&law_target, &self.state.pose);
        if law_active {
            // The law integrates from the command that actually left (the guard may shorten it).
            if command != law_target {
                self.law.set_target(&command);
            }
        } else if self.supervisor.state() == SupervisorState::Fault {
            self.end_episode_on_fault();
        }
        self.command = command;
        robot.write_command(&command)?;
        if was_resetting
            && self.supervisor.state() == SupervisorState::Idle
            && self.zero_after_reset
        {
            self.zero_after_reset = false;
            robot.zero_sensor()?;
        }
        self.tick += 1;
        self.obs.record(self.tick, &self.state.wrench);
        Ok(TickReport {
            command,
            fault,
            law_active,
        })
    }

    fn end_episode_on_fault(&mut self) {
        if self.episode_active {
            self.episode_active = false;
            self.episode_end = EpisodeEnd::Fault;
        }
    }

    /// The observation of the ticks since the last call (the wrench peak restarts).
    pub fn take_observation(&mut self) -> Observation {
        let s = &self.state;
        let o = Observation {
            version: MESSAGE_VERSION,
            supervisor_state: self.supervisor.state().code(),
            fault: if self.supervisor.state() == SupervisorState::Fault {
                self.supervisor.fault().code()
            } else {
                FaultCode::None.code()
            },
            episode_end: self.episode_end.code(),
            episode: self.episode,
            action_seq: self.last_seq,
            tick: self.tick,
            pose: s.pose.to_array(),
            twist: s.twist,
            wrench: s.wrench,
            wrench_history: self.obs.history_oldest_first(),
            wrench_peak: self.obs.peak,
        };
        self.obs.peak = [0.0; 6];
        o
    }

    /// The 500 Hz state message of the last tick; `time_ns` is the loop's CLOCK_MONOTONIC time.
    pub fn controller_state(&self, time_ns: u64) -> ControllerState {
        ControllerState {
            version: MESSAGE_VERSION,
            supervisor_state: self.supervisor.state().code(),
            fault: self.supervisor.fault().code(),
            contact: self.state.contact as u32,
            tick: self.tick,
            time_ns,
            pose: self.state.pose.to_array(),
            twist: self.state.twist,
            wrench: self.state.wrench,
            command_pose: self.command.to_array(),
        }
    }

    /// One RL step: apply `action` and run [`shared::TICKS_PER_ACTION`] ticks, then observe. A
    /// rejected or dropped action still runs the ticks (the arm keeps its previous setpoint or
    /// holds), as the daemon does, so that time advances the same way in both paths; the ticks
    /// stop early once the episode ended on a fault, after the fault's tick.
    pub fn step_action(
        &mut self,
        action: &Action,
        robot: &mut dyn Robot,
    ) -> Result<(Observation, Result<(), ActionRejection>), RobotError> {
        let applied = self.submit_action(action);
        for _ in 0..shared::TICKS_PER_ACTION {
            let r = self.tick(robot)?;
            if r.fault.is_some() {
                break;
            }
        }
        Ok((self.take_observation(), applied))
    }

    /// Starts episode `episode` (lockstep or real time). Allowed from `Idle` and `Holding`.
    pub fn start_episode(&mut self, episode: u64, lockstep: bool) -> ReplyCode {
        if !self.supervisor.start_episode() {
            return ReplyCode::Rejected;
        }
        self.episode = episode;
        self.episode_active = true;
        self.episode_end = EpisodeEnd::None;
        self.lockstep = lockstep;
        self.last_seq = 0;
        self.obs.clear();
        // Until the first action: hold where the arm is, neutral gains, no force reference.
        let here = self.state.pose;
        self.law.reset(&here);
        self.setpoint = Setpoint {
            subgoal: here,
            reference_wrench: [0.0; 6],
            gains: self
                .map
                .map(&[0.0; shared::messages::CONTROLLER_ACTION_DIM]),
        };
        ReplyCode::Ok
    }

    /// Ends the episode and holds. Allowed from `Running` and `Holding`.
    pub fn stop_episode(&mut self) -> ReplyCode {
        if !self.supervisor.stop_episode(&self.state.pose) {
            return ReplyCode::Rejected;
        }
        if self.episode_active {
            self.episode_active = false;
            self.episode_end = EpisodeEnd::Stopped;
        }
        ReplyCode::Ok
    }

    /// Moves to `pose` (teleport where the backend can), zeroes the sensor, goes to `Idle`;
    /// clears a fault. On a robot that cannot teleport the state is `Resetting` until the move
    /// (at the reset speeds) ends, then the sensor is zeroed.
    pub fn reset(&mut self, pose: &Pose, robot: &mut dyn Robot) -> Result<ReplyCode, RobotError> {
        if !self.supervisor.reset_pose_allowed(pose) {
            return Ok(ReplyCode::InvalidArgument);
        }
        if self.supervisor.state() == SupervisorState::Resetting {
            return Ok(ReplyCode::Busy);
        }
        self.episode_active = false;
        self.episode_end = EpisodeEnd::None;
        let teleported = robot.teleport(pose)?;
        if teleported {
            robot.zero_sensor()?;
            self.state = robot.read_state()?;
            self.anchor_at(self.state.pose);
            self.supervisor.begin_reset(&self.state.pose, true);
        } else {
            self.supervisor.begin_reset(pose, false);
            self.zero_after_reset = true;
        }
        self.obs.clear();
        Ok(ReplyCode::Ok)
    }

    /// Zeroes the F/T sensor; allowed while no episode runs and no fault is active.
    pub fn zero_sensor(&mut self, robot: &mut dyn Robot) -> Result<ReplyCode, RobotError> {
        match self.supervisor.state() {
            SupervisorState::Idle | SupervisorState::Holding if !self.episode_active => {
                robot.zero_sensor()?;
                self.state = robot.read_state()?;
                Ok(ReplyCode::Ok)
            }
            _ => Ok(ReplyCode::Rejected),
        }
    }

    /// Handles a command request (the daemon fills in the loop statistics). A lockstep
    /// `StartEpisode` on a robot-paced backend (UR3e) is answered `InvalidArgument`.
    pub fn command(&mut self, req: &CommandRequest, robot: &mut dyn Robot) -> CommandResponse {
        let reply = if req.version != MESSAGE_VERSION {
            ReplyCode::InvalidArgument
        } else {
            match CommandKind::try_from(req.kind) {
                Err(_) => ReplyCode::InvalidArgument,
                Ok(CommandKind::Status) => ReplyCode::Ok,
                Ok(CommandKind::StartEpisode) => {
                    if req.lockstep > 1 {
                        ReplyCode::InvalidArgument
                    } else if req.lockstep == 1 && robot.pacing() == Pacing::Robot {
                        // The robot's 500 Hz packets pace the loop: 25 ticks cannot run "at
                        // once", and an arm cannot wait for a slow learner in mid-motion.
                        ReplyCode::InvalidArgument
                    } else {
                        self.start_episode(req.episode, req.lockstep == 1)
                    }
                }
                Ok(CommandKind::StopEpisode) => self.stop_episode(),
                Ok(CommandKind::Reset) => match Pose::from_array(req.pose) {
                    Err(_) => ReplyCode::InvalidArgument,
                    Ok(p) => self.reset(&p, robot).unwrap_or(ReplyCode::BackendError),
                },
                Ok(CommandKind::ZeroSensor) => {
                    self.zero_sensor(robot).unwrap_or(ReplyCode::BackendError)
                }
            }
        };
        let mut r = CommandResponse::new(reply, self.supervisor.state(), self.supervisor.fault());
        r.episode = self.episode;
        let c = self.supervisor.counters();
        r.stats.ticks = self.tick;
        r.stats.rejected_actions = c.rejected_actions;
        r.stats.stale_holds = c.stale_holds;
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::FirstOrderServo;

    fn setup(z: f64) -> (Controller, FirstOrderServo) {
        let cfg = ControllerConfig::default();
        let mut robot = FirstOrderServo::new(Pose::from_translation(0.0, 0.0, z), 0.002);
        let mut c = Controller::new(&cfg);
        c.attach(&mut robot).unwrap();
        (c, robot)
    }

    fn action(c: &Controller, seq: u64, subgoal: [f64; 7], sel: [f64; 6], f_g: [f64; 6]) -> Action {
        let mut a = Action::hold(c.episode(), seq, subgoal);
        a.controller = c.gain_map().action_for([0.0; 6], 1.0, 1.0, sel);
        a.reference_wrench = f_g;
        a
    }

    #[test]
    fn step_response_tracks_subgoal_without_overshoot() {
        let (mut c, mut r) = setup(0.3);
        assert_eq!(c.start_episode(1, true), ReplyCode::Ok);
        let goal = [0.01, 0.0, 0.29, 0.0, 0.0, 0.0, 1.0];
        let mut max_x: f64 = 0.0;
        for seq in 1..=60 {
            let mut a = action(&c, seq, goal, [1.0; 6], [0.0; 6]);
            // K_p^p = 5 * base = 25 1/s, K_d^p = 10: closed-loop time constant (1 + K_d) / K_p.
            a.controller[6] = 1.0;
            let (o, ok) = c.step_action(&a, &mut r).unwrap();
            ok.unwrap();
            max_x = max_x.max(o.pose[0]);
        }
        let p = r.state.pose.position;
        assert!(
            (p.x - 0.01).abs() < 1e-4 && (p.z - 0.29).abs() < 1e-4,
            "{p:?}"
        );
        // Documented bound: overshoot below 2% of the step with the first-order servo double.
        assert!(max_x < 0.01 * 1.02, "overshoot {max_x}");
    }

    #[test]
    fn pure_force_control_regulates_contact_force() {
        let (mut c, mut r) = setup(0.301);
        r.floor_z = Some(0.3);
        c.start_episode(1, true);
        // Env pushes +z on the tool with 10 N when pressed into the floor; S_z = 0.
        let f_g = [0.0, 0.0, 10.0, 0.0, 0.0, 0.0];
        let sel = [1.0, 1.0, 0.0, 1.0, 1.0, 1.0];
        let here = r.state.pose.to_array();
        for seq in 1..=60 {
            let a = action(&c, seq, here, sel, f_g);
            c.step_action(&a, &mut r).unwrap().1.unwrap();
        }
        let fz = r.state.wrench[2];
        assert!((fz - 10.0).abs() < 1.0, "fz = {fz}");
    }

    #[test]
    fn stale_hold_then_resume_and_fault_ends_episode() {
        let (mut c, mut r) = setup(0.3);
        c.start_episode(3, false);
        let goal = [0.0, 0.0, 0.28, 0.0, 0.0, 0.0, 1.0];
        c.submit_action(&action(&c, 1, goal, [1.0; 6], [0.0; 6]))
            .unwrap();
        for _ in 0..51 {
            c.tick(&mut r).unwrap();
        }
        assert_eq!(c.state(), SupervisorState::Holding);
        let held = *c.last_command();
        for _ in 0..100 {
            c.tick(&mut r).unwrap();
        }
        assert_eq!(*c.last_command(), held);
        // Old sequence numbers are dropped, a new one resumes.
        assert!(matches!(
            c.submit_action(&action(&c, 1, goal, [1.0; 6], [0.0; 6])),
            Err(ActionRejection::Dropped(_))
        ));
        c.submit_action(&action(&c, 2, goal, [1.0; 6], [0.0; 6]))
            .unwrap();
        c.tick(&mut r).unwrap();
        assert_eq!(c.state(), SupervisorState::Running);
        // A collision: force fault ends the episode with EpisodeEnd::Fault.
        r.floor_z = Some(0.299);
        r.stiffness = 1e5;
        let mut faulted = false;
        for _ in 0..2000 {
            if c.tick(&mut r).unwrap().fault == Some(FaultCode::ForceLimit) {
                faulted = true;
                break;
            }
        }
        assert!(faulted);
        let o = c.take_observation();
        assert_eq!(o.episode_end, EpisodeEnd::Fault.code());
        assert_eq!(o.fault, FaultCode::ForceLimit.code());
        assert_eq!(c.start_episode(4, false), ReplyCode::Rejected);
    }

    #[test]
    fn lockstep_hold_without_ticks_keeps_the_law_state() {
        let (mut c, mut r) = setup(0.3);
        c.start_episode(5, true);
        let goal = [0.0, 0.0, 0.28, 0.0, 0.0, 0.0, 1.0];
        let (_, ok) = c
            .step_action(&action(&c, 1, goal, [1.0; 6], [0.0; 6]), &mut r)
            .unwrap();
        ok.unwrap();
        let target = *c.law().target();
        assert_ne!(target, r.state.pose, "servo target leads the lagging arm");
        assert!(c.hold_stale());
        assert_eq!(c.state(), SupervisorState::Holding);
        assert_eq!(c.counters().stale_holds, 1);
        c.submit_action(&action(&c, 2, goal, [1.0; 6], [0.0; 6]))
            .unwrap();
        assert_eq!(c.state(), SupervisorState::Running);
        assert_eq!(
            *c.law().target(),
            target,
            "no tick passed: nothing to re-anchor"
        );
    }

    /// The servo double, but paced by its "robot" like a UR3e.
    struct RobotPaced(FirstOrderServo);

    impl Robot for RobotPaced {
        fn pacing(&self) -> Pacing {
            Pacing::Robot
        }
        fn wait_for_cycle(&mut self) -> Result<(), RobotError> {
            Ok(())
        }
        fn read_state(&mut self) -> Result<RobotState, RobotError> {
            self.0.read_state()
        }
        fn write_command(&mut self, target: &Pose) -> Result<(), RobotError> {
            self.0.write_command(target)
        }
        fn zero_sensor(&mut self) -> Result<(), RobotError> {
            self.0.zero_sensor()
        }
    }

    #[test]
    fn lockstep_start_is_refused_on_a_robot_paced_backend() {
        let (mut c, servo) = setup(0.3);
        let mut robot = RobotPaced(servo);
        let mut req = CommandRequest::new(CommandKind::StartEpisode);
        req.episode = 1;
        req.lockstep = 1;
        let r = c.command(&req, &mut robot);
        assert_eq!(r.reply, ReplyCode::InvalidArgument.code());
        assert!(!c.episode_active());
        req.lockstep = 0;
        let r = c.command(&req, &mut robot);
        assert_eq!(r.reply, ReplyCode::Ok.code(), "real time is fine");
        assert!(c.episode_active() && !c.lockstep());
    }

    #[test]
    fn reset_without_teleport_moves_then_zeroes() {
        let (mut c, mut r) = setup(0.3);
        r.no_teleport = true;
        let target = Pose::from_translation(0.02, 0.0, 0.3);
        assert_eq!(c.reset(&target, &mut r).unwrap(), ReplyCode::Ok);
        assert_eq!(c.state(), SupervisorState::Resetting);
        for _ in 0..1000 {
            c.tick(&mut r).unwrap();
        }
        assert_eq!(c.state(), SupervisorState::Idle);
        assert!(r.state.pose.distance(&target) < 1e-4);
    }
}
