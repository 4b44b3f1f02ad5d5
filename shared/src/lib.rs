//! Types every process of the insertion stack agrees on.
//!
//! - [`pose`]: SE(3) poses in the robot base frame (metres, unit quaternion x, y, z, w), with the
//!   conversions to and from UR's rotation-vector pose and the pose error used by the control law.
//! - [`messages`]: the `#[repr(C)]` iceoryx2 payloads exchanged by `controller-rt` and `learner`.
//! - [`rtde`]: the wire format of UR's Real-Time Data Exchange, shared by the UR3e client in
//!   `controller-rt` and the emulated controller in `sim`.
//! - [`services`]: the iceoryx2 service names, in one place.
//! - [`config`]: TOML configuration of tasks, the controller and the learner, with validation
//!   errors that name the file, line and field.
//!
//! Units are SI everywhere (m, rad, N, Nm, s); a wrench is the force/torque the environment
//! applies to the tool, expressed in the base frame (as UR's `actual_TCP_force`).

pub mod config;
pub mod messages;
pub mod pose;
pub mod rtde;
pub mod services;

pub use pose::{Pose, PoseError};

/// Control period of the 500 Hz loop, in seconds.
pub const CONTROL_PERIOD_S: f64 = 0.002;
/// Number of control ticks per 20 Hz RL step (the subgoal and gains are held for these ticks).
pub const TICKS_PER_ACTION: u32 = 25;
/// RL period, in seconds (20 Hz).
pub const ACTION_PERIOD_S: f64 = CONTROL_PERIOD_S * TICKS_PER_ACTION as f64;
