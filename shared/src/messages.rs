//! iceoryx2 payloads between `controller-rt` and `learner`.
//!
//! Every message is `#[repr(C)]`, `ZeroCopySend`, built only from fixed-size integers and `f64`
//! arrays (no pointers, no `Drop`), carries an explicit `type_name` so that both sides agree on the
//! service's type independent of the Rust path, and starts with a `version` field equal to
//! [`MESSAGE_VERSION`]. Enumerations are carried as `u32` codes and decoded with `TryFrom`, so a
//! corrupt or foreign value in shared memory is an error, never undefined behaviour.
//!
//! Array conventions: a pose is `[x, y, z, qx, qy, qz, qw]` (m, unit quaternion) in the robot
//! base frame; a twist is `[vx, vy, vz, wx, wy, wz]` (m/s, rad/s) in the base frame; a wrench is
//! `[fx, fy, fz, tx, ty, tz]` (N, Nm), applied by the environment to the tool, base frame.

use iceoryx2::prelude::ZeroCopySend;

/// Layout version of every message in this module. Bump on any change of a field.
pub const MESSAGE_VERSION: u32 = 1;

/// Number of past wrench samples carried in an [`Observation`] (one per 10 control ticks).
pub const WRENCH_HISTORY_LEN: usize = 6;

/// Number of controller dimensions of an action (a_p 6, K_p^p 1, K_p^f 1, S 6; paper Table 2).
pub const CONTROLLER_ACTION_DIM: usize = 14;

/// Error for a `u32` code that names no variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{what}: unknown code {code}")]
pub struct UnknownCode {
    pub what: &'static str,
    pub code: u32,
}

macro_rules! code_enum {
    ($(#[$meta:meta])* $name:ident { $($(#[$vmeta:meta])* $variant:ident = $value:expr),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u32)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value),+
        }

        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$variant),+];

            pub fn code(self) -> u32 {
                self as u32
            }

            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => stringify!($variant)),+
                }
            }
        }

        impl TryFrom<u32> for $name {
            type Error = UnknownCode;
            fn try_from(code: u32) -> Result<Self, UnknownCode> {
                match code {
                    $(x if x == $value => Ok($name::$variant),)+
                    _ => Err(UnknownCode { what: stringify!($name), code }),
                }
            }
        }

        impl std::fmt::Display for $name {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str(self.name())
            }
        }
    };
}

code_enum! {
    /// The supervisor's state machine (controller-rt): only `Running` lets commands move the arm.
    SupervisorState {
        /// Connected, holding still, no episode.
        Idle = 0,
        /// An episode is running; actions are applied.
        Running = 1,
        /// Holding the last safe pose (stale action, stop request); leaves on the next action or
        /// command.
        Holding = 2,
        /// A safety fault; only an explicit reset leaves it. See [`FaultCode`].
        Fault = 3,
        /// Moving to a reset pose.
        Resetting = 4,
    }
}

code_enum! {
    /// Why the supervisor raised a fault (or `None`).
    FaultCode {
        None = 0,
        /// A wrench component exceeded its limit: the episode ends as a collision.
        ForceLimit = 1,
        /// The commanded pose left the workspace box.
        Workspace = 2,
        /// The commanded twist or acceleration exceeded its limit.
        TwistLimit = 3,
        /// The robot reported a protective stop.
        ProtectiveStop = 4,
        /// The robot reported an emergency stop.
        EmergencyStop = 5,
        /// The connection to the robot was lost.
        ConnectionLost = 6,
        /// The backend reported an error of its own.
        Backend = 7,
    }
}

code_enum! {
    /// Commands a learner or operator may send to the controller.
    CommandKind {
        /// Report status only.
        Status = 0,
        /// Move to `pose`, zero the F/T sensor and go to `Idle`; also clears a fault.
        Reset = 1,
        /// Start an episode (`episode` is the learner's id): actions are applied from now on.
        StartEpisode = 2,
        /// End the episode and hold.
        StopEpisode = 3,
        /// Zero the force/torque sensor.
        ZeroSensor = 4,
    }
}

code_enum! {
    /// How a command was answered.
    ReplyCode {
        Ok = 0,
        /// The command is not allowed in the current state (e.g. start while in fault).
        Rejected = 1,
        /// The request had an invalid field (non-finite pose, unknown kind, wrong version).
        InvalidArgument = 2,
        /// The controller is busy with a previous command (e.g. resetting).
        Busy = 3,
        /// The backend failed to carry out the command.
        BackendError = 4,
    }
}

code_enum! {
    /// How an episode ended, as seen by the controller (the learner decides success itself).
    EpisodeEnd {
        /// Not ended.
        None = 0,
        /// Ended by the supervisor on a fault (force limit = collision).
        Fault = 1,
        /// Stopped by a command.
        Stopped = 2,
    }
}

/// The controller's latest state, published every control tick (500 Hz).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("insertion::ControllerState/v1")]
pub struct ControllerState {
    /// [`MESSAGE_VERSION`].
    pub version: u32,
    /// [`SupervisorState`] code.
    pub supervisor_state: u32,
    /// [`FaultCode`] code of the active or last fault.
    pub fault: u32,
    /// 1 if the backend reports contact (simulator ground truth or wrench above the threshold).
    pub contact: u32,
    /// Control tick counter since start, ticks.
    pub tick: u64,
    /// CLOCK_MONOTONIC time of the sample, ns.
    pub time_ns: u64,
    /// Measured TCP pose, base frame, `[x, y, z, qx, qy, qz, qw]` (m, unit quaternion).
    pub pose: [f64; 7],
    /// Measured TCP twist, base frame, (m/s, rad/s).
    pub twist: [f64; 6],
    /// Measured (zeroed, filtered) wrench on the tool, base frame, (N, Nm).
    pub wrench: [f64; 6],
    /// Pose command sent to the robot this tick, base frame (m, unit quaternion).
    pub command_pose: [f64; 7],
}

/// What the learner sees every RL step (20 Hz), published after the 25 ticks of an action.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("insertion::Observation/v1")]
pub struct Observation {
    /// [`MESSAGE_VERSION`].
    pub version: u32,
    /// [`SupervisorState`] code.
    pub supervisor_state: u32,
    /// [`FaultCode`] code; non-zero ends the episode.
    pub fault: u32,
    /// [`EpisodeEnd`] code.
    pub episode_end: u32,
    /// Episode id this observation belongs to (from `StartEpisode`).
    pub episode: u64,
    /// Sequence number of the action this observation answers (0 for the first after a start).
    pub action_seq: u64,
    /// Control tick counter at the sample, ticks.
    pub tick: u64,
    /// Measured TCP pose, base frame (m, unit quaternion).
    pub pose: [f64; 7],
    /// Measured TCP twist, base frame (m/s, rad/s).
    pub twist: [f64; 6],
    /// Measured wrench, base frame (N, Nm).
    pub wrench: [f64; 6],
    /// Past wrenches, oldest first, one every 10 ticks (20 ms), base frame (N, Nm).
    pub wrench_history: [[f64; 6]; WRENCH_HISTORY_LEN],
    /// Largest absolute value of each wrench component over the last 25 ticks (N, Nm).
    pub wrench_peak: [f64; 6],
}

/// The learner's 20 Hz action.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("insertion::Action/v1")]
pub struct Action {
    /// [`MESSAGE_VERSION`].
    pub version: u32,
    pub reserved: u32,
    /// Episode id the action belongs to; actions for another episode are dropped.
    pub episode: u64,
    /// Strictly increasing per episode, starting at 1.
    pub seq: u64,
    /// Subgoal p_l the controller tracks for the next 25 ticks, base frame (m, unit quaternion).
    pub subgoal: [f64; 7],
    /// Reference wrench f_g, base frame (N, Nm).
    pub reference_wrench: [f64; 6],
    /// The controller dimensions of the SAC action, each in [-1, 1]: a_p (6), K_p^p (1),
    /// K_p^f (1), S (6). The controller maps them to physical gains with the ranges of its own
    /// config, so a learner cannot command gains the cell's operator did not allow.
    pub controller: [f64; CONTROLLER_ACTION_DIM],
}

/// A command to the controller (request-response service).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("insertion::CommandRequest/v1")]
pub struct CommandRequest {
    /// [`MESSAGE_VERSION`].
    pub version: u32,
    /// [`CommandKind`] code.
    pub kind: u32,
    /// Episode id for `StartEpisode`.
    pub episode: u64,
    /// Target pose for `Reset`, base frame (m, unit quaternion).
    pub pose: [f64; 7],
    /// For `StartEpisode`: 1 = lockstep (each action runs 25 ticks at once), 0 = real time.
    pub lockstep: u32,
    pub reserved: u32,
}

/// Loop statistics, reported in every [`CommandResponse`].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("insertion::LoopStats/v1")]
pub struct LoopStats {
    /// Control ticks executed.
    pub ticks: u64,
    /// Ticks whose deadline was missed.
    pub overruns: u64,
    /// Whole periods skipped after overruns.
    pub skipped_cycles: u64,
    /// Actions rejected for NaN/Inf or out-of-range values.
    pub rejected_actions: u64,
    /// Times a stale action brought the arm to a hold.
    pub stale_holds: u64,
    /// Tick compute time percentiles, ns: p50, p99, p99.9, max.
    pub compute_ns: [u64; 4],
    /// Wake-up lateness percentiles, ns: p50, p99, p99.9, max.
    pub lateness_ns: [u64; 4],
}

/// The controller's answer to a [`CommandRequest`].
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("insertion::CommandResponse/v1")]
pub struct CommandResponse {
    /// [`MESSAGE_VERSION`].
    pub version: u32,
    /// [`ReplyCode`] code.
    pub reply: u32,
    /// [`SupervisorState`] code after the command.
    pub supervisor_state: u32,
    /// [`FaultCode`] code after the command.
    pub fault: u32,
    /// Current episode id.
    pub episode: u64,
    /// Loop statistics.
    pub stats: LoopStats,
}

impl ControllerState {
    pub fn zeroed() -> Self {
        Self {
            version: MESSAGE_VERSION,
            supervisor_state: SupervisorState::Idle.code(),
            fault: FaultCode::None.code(),
            contact: 0,
            tick: 0,
            time_ns: 0,
            pose: IDENTITY_POSE,
            twist: [0.0; 6],
            wrench: [0.0; 6],
            command_pose: IDENTITY_POSE,
        }
    }
}

impl Observation {
    pub fn zeroed() -> Self {
        Self {
            version: MESSAGE_VERSION,
            supervisor_state: SupervisorState::Idle.code(),
            fault: FaultCode::None.code(),
            episode_end: EpisodeEnd::None.code(),
            episode: 0,
            action_seq: 0,
            tick: 0,
            pose: IDENTITY_POSE,
            twist: [0.0; 6],
            wrench: [0.0; 6],
            wrench_history: [[0.0; 6]; WRENCH_HISTORY_LEN],
            wrench_peak: [0.0; 6],
        }
    }
}

impl Action {
    /// A neutral action: hold `subgoal` with mid-range gains and no force reference.
    pub fn hold(episode: u64, seq: u64, subgoal: [f64; 7]) -> Self {
        Self {
            version: MESSAGE_VERSION,
            reserved: 0,
            episode,
            seq,
            subgoal,
            reference_wrench: [0.0; 6],
            controller: [0.0; CONTROLLER_ACTION_DIM],
        }
    }

    /// True if every float is finite and every controller dimension is within [-1, 1].
    pub fn is_well_formed(&self) -> bool {
        self.version == MESSAGE_VERSION
            && self
                .subgoal
                .iter()
                .chain(&self.reference_wrench)
                .all(|v| v.is_finite())
            && self
                .controller
                .iter()
                .all(|v| v.is_finite() && (-1.0..=1.0).contains(v))
    }
}

impl CommandRequest {
    pub fn new(kind: CommandKind) -> Self {
        Self {
            version: MESSAGE_VERSION,
            kind: kind.code(),
            episode: 0,
            pose: IDENTITY_POSE,
            lockstep: 0,
            reserved: 0,
        }
    }
}

impl CommandResponse {
    pub fn new(reply: ReplyCode, state: SupervisorState, fault: FaultCode) -> Self {
        Self {
            version: MESSAGE_VERSION,
            reply: reply.code(),
            supervisor_state: state.code(),
            fault: fault.code(),
            episode: 0,
            stats: LoopStats::default(),
        }
    }
}

/// The identity pose as a message array.
pub const IDENTITY_POSE: [f64; 7] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0];

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2::prelude::ZeroCopySend;

    #[test]
    fn codes_round_trip_and_unknown_codes_are_errors() {
        for s in SupervisorState::ALL {
            assert_eq!(SupervisorState::try_from(s.code()), Ok(*s));
        }
        for f in FaultCode::ALL {
            assert_eq!(FaultCode::try_from(f.code()), Ok(*f));
        }
        for k in CommandKind::ALL {
            assert_eq!(CommandKind::try_from(k.code()), Ok(*k));
        }
        let err = CommandKind::try_from(99).unwrap_err();
        assert_eq!(err.to_string(), "CommandKind: unknown code 99");
    }

    #[test]
    fn type_names_are_stable_and_versioned() {
        // SAFETY: type_name only returns a static string.
        let names = unsafe {
            [
                ControllerState::type_name(),
                Observation::type_name(),
                Action::type_name(),
                CommandRequest::type_name(),
                CommandResponse::type_name(),
            ]
        };
        for n in names {
            assert!(n.starts_with("insertion::") && n.ends_with("/v1"), "{n}");
        }
    }

    #[test]
    fn layouts_have_no_implicit_padding_surprises() {
        // Sizes are part of the wire contract between processes built at different times.
        assert_eq!(
            std::mem::size_of::<ControllerState>(),
            16 + 16 + 8 * (7 + 6 + 6 + 7)
        );
        assert_eq!(std::mem::size_of::<Action>(), 24 + 8 * (7 + 6 + 14));
        assert_eq!(std::mem::align_of::<Observation>(), 8);
    }

    #[test]
    fn action_validation_rejects_nan_and_out_of_range() {
        let mut a = Action::hold(1, 1, IDENTITY_POSE);
        assert!(a.is_well_formed());
        a.controller[3] = f64::NAN;
        assert!(!a.is_well_formed());
        a.controller[3] = 1.5;
        assert!(!a.is_well_formed());
        a.controller[3] = 0.5;
        a.subgoal[0] = f64::INFINITY;
        assert!(!a.is_well_formed());
    }
}
