//! The safety supervisor: an explicit state machine and the limits it enforces every tick before
//! a command leaves the controller.
//!
//! States ([`SupervisorState`]):
//!
//! ```text
//!            start_episode                  stale action / stop
//!   Idle ------------------> Running ----------------------------> Holding
//!    ^  ^                     |  ^                 next action        |
//!    |  |                     |  +------------------------------------+
//!    |  |                     | limit violated (any state but Resetting/Fault: also Idle/Holding)
//!    |  | reset (teleport)    v
//!    |  +------------------ Fault(code) --- back off along the approach axis, then hold
//!    |                        | reset (no teleport)
//!    +---- target reached --- Resetting
//! ```
//!
//! Rules, in the order they are checked each tick:
//! 1. a fault the robot reports (protective/emergency stop) -> `Fault(code)`;
//! 2. force/torque: any `|wrench_i| > max_wrench_i` -> `Fault(ForceLimit)`: hold at the measured
//!    pose and back off `backoff_distance` against the approach axis at `backoff_speed`;
//! 3. workspace: the measured TCP position outside the box -> `Fault(Workspace)`;
//! 4. speed: a measured twist above `measured_speed_margin` times the limit -> `Fault(TwistLimit)`;
//! 5. stale action: `Running` with no valid action for `stale_action_ms` -> `Holding`;
//! 6. on the outgoing command: a commanded position outside the box -> `Fault(Workspace)` and
//!    hold; a step from the previous command faster than the speed limits is shortened (the law
//!    already saturates its twist and acceleration; this is the last guard, e.g. for a hold that
//!    jumps back from a servo target that was ahead of the arm).
//!
//! Actions are validated before they reach the law: NaN/Inf, controller values outside
//! `[-1, 1]`, a wrong version, a non-unit subgoal quaternion, a subgoal outside the workspace or a
//! reference wrench at or above the force limit are rejected and counted; a rejected action does
//! not refresh the stale-action timer, so a stream of bad actions ends in a hold.
//!
//! A fault is left only by an explicit reset. Nothing here allocates or makes a system call.

use nalgebra::Vector3;
use shared::Pose;
use shared::config::SafetyConfig;
use shared::messages::{Action, FaultCode, MESSAGE_VERSION, SupervisorState};

use crate::robot::RobotState;

/// Why an action was not applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ActionRejection {
    #[error("action has message version {0}, expected {MESSAGE_VERSION}")]
    Version(u32),
    #[error("action field {0} is NaN or infinite")]
    NotFinite(&'static str),
    #[error("action controller dimension {0} is outside [-1, 1]")]
    OutOfRange(usize),
    #[error("action subgoal quaternion is not unit length")]
    BadQuaternion,
    #[error("action subgoal is outside the workspace box")]
    SubgoalOutsideWorkspace,
    #[error("action reference wrench component {0} is at or above the force limit")]
    ReferenceAboveLimit(usize),
    /// Not an error of the action itself: it belongs to another episode, repeats a sequence
    /// number, or arrives while no episode runs. Counted as dropped, not as rejected.
    #[error("action dropped: {0}")]
    Dropped(&'static str),
}

/// Counters of the supervisor (reported in the status reply).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SupervisorCounters {
    /// Actions rejected as malformed (NaN/Inf, out of range, ...).
    pub rejected_actions: u64,
    /// Actions dropped (wrong episode or sequence, no episode running).
    pub dropped_actions: u64,
    /// Times a stale action brought the arm to a hold.
    pub stale_holds: u64,
    /// Ticks whose outgoing command step was shortened by the last guard.
    pub limited_commands: u64,
    /// Faults raised.
    pub faults: u64,
}

/// A supervised motion of the command toward a goal at bounded speed (back-off, reset move).
#[derive(Debug, Clone, Copy)]
struct Motion {
    goal: Pose,
    linear_speed: f64,
    angular_speed: f64,
}

#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SafetyConfig,
    dt: f64,
    state: SupervisorState,
    fault: FaultCode,
    /// The command while not running (Idle, Holding, Fault, Resetting follow/hold this).
    hold: Pose,
    motion: Option<Motion>,
    ticks_since_action: u64,
    stale_ticks: u64,
    last_command: Pose,
    counters: SupervisorCounters,
}

impl Supervisor {
    pub fn new(cfg: &SafetyConfig, dt: f64) -> Self {
        Self {
            cfg: cfg.clone(),
            dt,
            state: SupervisorState::Idle,
            fault: FaultCode::None,
            hold: Pose::IDENTITY,
            motion: None,
            ticks_since_action: 0,
            // At least one tick, so that a config of 2 ms still allows one tick per action.
            stale_ticks: ((cfg.stale_action_ms * 1e-3 / dt).ceil() as u64).max(1),
            last_command: Pose::IDENTITY,
            counters: SupervisorCounters::default(),
        }
    }

    pub fn config(&self) -> &SafetyConfig {
        &self.cfg
    }
    pub fn state(&self) -> SupervisorState {
        self.state
    }
    /// The active fault, or the last one after a reset (`None` if there never was one).
    pub fn fault(&self) -> FaultCode {
        self.fault
    }
    pub fn counters(&self) -> &SupervisorCounters {
        &self.counters
    }
    /// Ticks without a stale hold after the last valid action.
    pub fn stale_after_ticks(&self) -> u64 {
        self.stale_ticks
    }
    /// The command the supervisor holds while not running.
    pub fn hold_pose(&self) -> &Pose {
        &self.hold
    }
    pub fn last_command(&self) -> &Pose {
        &self.last_command
    }

    /// Anchors hold and last command at `pose` (start-up, after a teleport).
    pub fn anchor(&mut self, pose: &Pose) {
        self.hold = *pose;
        self.last_command = *pose;
    }

    fn in_workspace(&self, p: &Vector3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.cfg.workspace_min[i] && p[i] <= self.cfg.workspace_max[i])
    }

    /// Checks an action before it reaches the law and returns its subgoal; counts rejections.
    pub fn validate_action(&mut self, a: &Action) -> Result<Pose, ActionRejection> {
        let r = self.check_action(a);
        if r.is_err() {
            self.counters.rejected_actions += 1;
        }
        r
    }

    fn check_action(&self, a: &Action) -> Result<Pose, ActionRejection> {
        if a.version != MESSAGE_VERSION {
            return Err(ActionRejection::Version(a.version));
        }
        if !a.subgoal.iter().all(|v| v.is_finite()) {
            return Err(ActionRejection::NotFinite("subgoal"));
        }
        if !a.reference_wrench.iter().all(|v| v.is_finite()) {
            return Err(ActionRejection::NotFinite("reference_wrench"));
        }
        for (i, v) in a.controller.iter().enumerate() {
            if !v.is_finite() {
                return Err(ActionRejection::NotFinite("controller"));
            }
            if !(-1.0..=1.0).contains(v) {
                return Err(ActionRejection::OutOfRange(i));
            }
        }
        let subgoal = Pose::from_array(a.subgoal).map_err(|_| ActionRejection::BadQuaternion)?;
        if !self.in_workspace(&subgoal.position) {
            return Err(ActionRejection::SubgoalOutsideWorkspace);
        }
        for i in 0..6 {
            if a.reference_wrench[i].abs() >= self.cfg.max_wrench[i] {
                return Err(ActionRejection::ReferenceAboveLimit(i));
            }
        }
        Ok(subgoal)
    }

    /// Counts an action dropped by the caller (episode/sequence bookkeeping).
    pub fn count_dropped(&mut self) {
        self.counters.dropped_actions += 1;
    }

    /// A valid action was applied: refreshes the stale timer. Returns true if this resumed a
    /// stale hold (the caller re-anchors the law at the measured pose).
    pub fn on_action(&mut self) -> bool {
        self.ticks_since_action = 0;
        if self.state == SupervisorState::Holding {
            self.state = SupervisorState::Running;
            true
        } else {
            false
        }
    }

    /// `Idle`/`Holding` -> `Running`. Returns false (state unchanged) from any other state.
    pub fn start_episode(&mut self) -> bool {
        match self.state {
            SupervisorState::Idle | SupervisorState::Holding => {
                self.state = SupervisorState::Running;
                self.ticks_since_action = 0;
                true
            }
            _ => false,
        }
    }

    /// `Running`/`Holding` -> `Holding` at `measured`. Returns false from any other state.
    pub fn stop_episode(&mut self, measured: &Pose) -> bool {
        match self.state {
            SupervisorState::Running | SupervisorState::Holding => {
                self.enter_hold(measured);
                true
            }
            _ => false,
        }
    }

    /// Begins a reset to `pose`. With `teleported` the backend is already there: -> `Idle`;
    /// otherwise -> `Resetting`, moving at the reset speeds, then `Idle`. Returns false while a
    /// reset is already in progress. A fault is cleared here (and only here).
    pub fn begin_reset(&mut self, pose: &Pose, teleported: bool) -> bool {
        if self.state == SupervisorState::Resetting {
            return false;
        }
        if teleported {
            self.anchor(pose);
            self.motion = None;
            self.state = SupervisorState::Idle;
        } else {
            self.hold = self.last_command;
            self.motion = Some(Motion {
                goal: *pose,
                linear_speed: self.cfg.reset_linear_speed,
                angular_speed: self.cfg.reset_angular_speed,
            });
            self.state = SupervisorState::Resetting;
        }
        self.ticks_since_action = 0;
        true
    }

    /// True if `pose` may be the target of a reset.
    pub fn reset_pose_allowed(&self, pose: &Pose) -> bool {
        self.in_workspace(&pose.position)
    }

    fn enter_hold(&mut self, measured: &Pose) {
        self.hold = *measured;
        self.motion = None;
        self.state = SupervisorState::Holding;
    }

    /// Raises `code` (no effect if a fault is already active): hold at `measured`; on a force
    /// fault back off against the approach axis.
    pub fn raise(&mut self, code: FaultCode, measured: &Pose) {
        if self.state == SupervisorState::Fault {
            return;
        }
        self.state = SupervisorState::Fault;
        self.fault = code;
        self.counters.faults += 1;
        self.hold = *measured;
        self.motion = None;
        if code == FaultCode::ForceLimit && self.cfg.backoff_distance > 0.0 {
            let a = self.cfg.approach_axis_tool;
            let axis = measured.orientation * Vector3::new(a[0], a[1], a[2]);
            let mut goal = *measured;
            goal.position -= axis * self.cfg.backoff_distance;
            self.motion = Some(Motion {
                goal,
                linear_speed: self.cfg.backoff_speed,
                angular_speed: self.cfg.max_angular_speed,
            });
        }
    }

    /// Rules 1-5 on the measured state; call once per tick before computing the command.
    /// Returns the fault raised this tick, if any.
    pub fn check_state(&mut self, s: &RobotState) -> Option<FaultCode> {
        let code = if s.robot_fault != FaultCode::None {
            Some(s.robot_fault)
        } else if (0..6).any(|i| s.wrench[i].is_nan() || s.wrench[i].abs() > self.cfg.max_wrench[i])
        {
            // A NaN reading is treated as over the limit.
            Some(FaultCode::ForceLimit)
        } else if !self.in_workspace(&s.pose.position) {
            Some(FaultCode::Workspace)
        } else {
            let m = self.cfg.measured_speed_margin;
            let lin = norm3(&s.twist, 0);
            let ang = norm3(&s.twist, 3);
            let ok = lin <= m * self.cfg.max_linear_speed && ang <= m * self.cfg.max_angular_speed;
            // `ok` is false for a NaN twist too.
            (!ok).then_some(FaultCode::TwistLimit)
        };
        match code {
            Some(c) if self.state != SupervisorState::Fault => {
                self.raise(c, &s.pose);
                Some(c)
            }
            _ => {
                if self.state == SupervisorState::Running {
                    self.ticks_since_action += 1;
                    if self.ticks_since_action > self.stale_ticks {
                        self.counters.stale_holds += 1;
                        self.enter_hold(&s.pose);
                    }
                }
                None
            }
        }
    }

    /// A stale action detected outside the tick (lockstep: wall-clock gap between actions):
    /// `Running` -> `Holding` at `measured`, counted. Returns true if it held.
    pub fn hold_stale(&mut self, measured: &Pose) -> bool {
        if self.state == SupervisorState::Running {
            self.counters.stale_holds += 1;
            self.enter_hold(measured);
            true
        } else {
            false
        }
    }

    /// Adds `n` ticks to the stale timer (periods the loop skipped after an overrun).
    pub fn add_skipped_ticks(&mut self, n: u64) {
        if self.state == SupervisorState::Running {
            self.ticks_since_action += n;
        }
    }

    /// Rule 6: the command that leaves this tick. `law_target` is the law's servo target, used
    /// only while `Running`. Returns the command and whether the law target was used.
    pub fn command(&mut self, law_target: &Pose, measured: &Pose) -> (Pose, bool) {
        let mut used_law = false;
        let candidate = match self.state {
            SupervisorState::Running => {
                if self.in_workspace(&law_target.position) {
                    used_law = true;
                    *law_target
                } else {
                    self.raise(FaultCode::Workspace, measured);
                    self.hold
                }
            }
            SupervisorState::Fault | SupervisorState::Resetting => {
                if let Some(m) = self.motion {
                    let next = step_toward(
                        &self.hold,
                        &m.goal,
                        m.linear_speed,
                        m.angular_speed,
                        self.dt,
                    );
                    self.hold = next;
                    if next.distance(&m.goal) < 1e-9 && next.angle_to(&m.goal) < 1e-9 {
                        self.motion = None;
                        if self.state == SupervisorState::Resetting {
                            self.state = SupervisorState::Idle;
                        }
                    }
                }
                self.hold
            }
            SupervisorState::Idle | SupervisorState::Holding => self.hold,
        };
        let out = step_toward(
            &self.last_command,
            &candidate,
            self.cfg.max_linear_speed,
            self.cfg.max_angular_speed,
            self.dt,
        );
        if out != candidate {
            self.counters.limited_commands += 1;
        }
        self.last_command = out;
        (out, used_law)
    }
}

#[inline]
fn norm3(v: &[f64; 6], off: usize) -> f64 {
    (v[off] * v[off] + v[off + 1] * v[off + 1] + v[off + 2] * v[off + 2]).sqrt()
}

/// Moves from `from` toward `to` by at most `v dt` in position and `w dt` in rotation, along the
/// straight line / shortest arc, scaling both by the same fraction so the path stays straight.
pub(crate) fn step_toward(from: &Pose, to: &Pose, v: f64, w: f64, dt: f64) -> Pose {
    let e = from.error_to(to);
    let dl = norm3(&e, 0);
    let da = norm3(&e, 3);
    let fl = if dl > v * dt { v * dt / dl } else { 1.0 };
    let fa = if da > w * dt { w * dt / da } else { 1.0 };
    let f = fl.min(fa);
    if f >= 1.0 {
        return *to;
    }
    from.interpolate(to, f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::messages::IDENTITY_POSE;

    fn sup() -> Supervisor {
        let mut s = Supervisor::new(&SafetyConfig::default(), 0.002);
        s.anchor(&Pose::from_translation(0.0, 0.0, 0.3));
        s
    }

    fn at(z: f64) -> RobotState {
        RobotState::at_rest(Pose::from_translation(0.0, 0.0, z))
    }

    #[test]
    fn action_rules_reject_and_count() {
        let mut s = sup();
        let good = Action::hold(1, 1, [0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0]);
        assert!(s.validate_action(&good).is_ok());
        let mut a = good;
        a.controller[2] = f64::NAN;
        assert_eq!(
            s.validate_action(&a),
            Err(ActionRejection::NotFinite("controller"))
        );
        let mut a = good;
        a.subgoal[1] = f64::INFINITY;
        assert_eq!(
            s.validate_action(&a),
            Err(ActionRejection::NotFinite("subgoal"))
        );
        let mut a = good;
        a.controller[13] = -1.01;
        assert_eq!(s.validate_action(&a), Err(ActionRejection::OutOfRange(13)));
        let mut a = good;
        a.subgoal = IDENTITY_POSE;
        a.subgoal[6] = 0.5;
        assert_eq!(s.validate_action(&a), Err(ActionRejection::BadQuaternion));
        let mut a = good;
        a.subgoal[0] = 2.0;
        assert_eq!(
            s.validate_action(&a),
            Err(ActionRejection::SubgoalOutsideWorkspace)
        );
        let mut a = good;
        a.reference_wrench[2] = 60.0;
        assert_eq!(
            s.validate_action(&a),
            Err(ActionRejection::ReferenceAboveLimit(2))
        );
        let mut a = good;
        a.version = 7;
        assert_eq!(s.validate_action(&a), Err(ActionRejection::Version(7)));
        assert_eq!(s.counters().rejected_actions, 7);
    }

    #[test]
    fn force_limit_faults_and_backs_off_along_the_approach_axis() {
        let mut s = sup();
        assert!(s.start_episode());
        // Tool pointing down (rotation pi about x): approach axis = -z base, back off = +z.
        let down = Pose::from_ur([0.0, 0.0, 0.3, std::f64::consts::PI, 0.0, 0.0]).unwrap();
        s.anchor(&down);
        let mut st = RobotState::at_rest(down);
        st.wrench[2] = 51.0;
        assert_eq!(s.check_state(&st), Some(FaultCode::ForceLimit));
        assert_eq!(s.state(), SupervisorState::Fault);
        let mut last = down;
        for _ in 0..1000 {
            last = s.command(&down, &down).0;
        }
        assert!((last.position.z - 0.305).abs() < 1e-9, "{last:?}");
        // Back-off speed: 0.02 m/s -> 0.25 s = 125 ticks for 5 mm; first tick moves 40 um.
        let mut s2 = sup();
        s2.anchor(&down);
        s2.raise(FaultCode::ForceLimit, &down);
        let first = s2.command(&down, &down).0;
        assert!((first.position.z - 0.3 - 0.02 * 0.002).abs() < 1e-12);
    }

    #[test]
    fn fault_needs_an_explicit_reset() {
        let mut s = sup();
        s.start_episode();
        let mut st = at(0.3);
        st.wrench[4] = -4.5;
        s.check_state(&st);
        assert_eq!(s.state(), SupervisorState::Fault);
        // Nothing but a reset leaves the fault: not actions, not start, not stop, not calm ticks.
        assert!(!s.on_action());
        assert!(!s.start_episode());
        assert!(!s.stop_episode(&st.pose));
        for _ in 0..100 {
            s.check_state(&at(0.3));
        }
        assert_eq!(s.state(), SupervisorState::Fault);
        assert_eq!(s.fault(), FaultCode::ForceLimit);
        assert!(s.begin_reset(&Pose::from_translation(0.0, 0.0, 0.35), true));
        assert_eq!(s.state(), SupervisorState::Idle);
        assert!(s.start_episode());
    }

    #[test]
    fn workspace_box_faults_on_measured_and_commanded_pose() {
        let mut s = sup();
        s.start_episode();
        assert_eq!(s.check_state(&at(0.8)), Some(FaultCode::Workspace));
        let mut s = sup();
        s.start_episode();
        let here = Pose::from_translation(0.0, 0.0, 0.3);
        let outside = Pose::from_translation(0.0, 0.0, -0.2);
        let (cmd, used) = s.command(&outside, &here);
        assert!(!used);
        assert_eq!(cmd, here);
        assert_eq!(s.state(), SupervisorState::Fault);
        assert_eq!(s.fault(), FaultCode::Workspace);
    }

    #[test]
    fn speed_rule_faults_on_measured_overspeed_and_limits_command_steps() {
        let mut s = sup();
        s.start_episode();
        let mut st = at(0.3);
        st.twist[0] = 0.6; // > 2 * 0.25 m/s
        assert_eq!(s.check_state(&st), Some(FaultCode::TwistLimit));
        let mut s = sup();
        s.start_episode();
        let here = Pose::from_translation(0.0, 0.0, 0.3);
        let jump = Pose::from_translation(0.1, 0.0, 0.3);
        let (cmd, _) = s.command(&jump, &here);
        assert!((cmd.position.x - 0.25 * 0.002).abs() < 1e-12, "{cmd:?}");
        assert_eq!(s.counters().limited_commands, 1);
    }

    #[test]
    fn stale_action_holds_and_next_action_resumes() {
        let mut s = sup();
        s.start_episode();
        assert_eq!(s.stale_after_ticks(), 50);
        for _ in 0..50 {
            s.check_state(&at(0.3));
        }
        assert_eq!(s.state(), SupervisorState::Running);
        s.check_state(&at(0.31));
        assert_eq!(s.state(), SupervisorState::Holding);
        assert_eq!(s.counters().stale_holds, 1);
        assert_eq!(s.hold_pose().position.z, 0.31);
        assert!(s.on_action());
        assert_eq!(s.state(), SupervisorState::Running);
    }

    #[test]
    fn nan_wrench_reading_is_a_force_fault() {
        let mut s = sup();
        let mut st = at(0.3);
        st.wrench[0] = f64::NAN;
        assert_eq!(s.check_state(&st), Some(FaultCode::ForceLimit));
    }
}
