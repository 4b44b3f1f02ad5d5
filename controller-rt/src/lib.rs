//! The 500 Hz parallel position/force controller (paper section 4.4.1), its safety supervisor,
//! robot backends, the real-time loop and the iceoryx2 endpoint.
//!
//! In-process use (what `learner` does, the same code the daemon runs):
//!
//! ```no_run
//! use controller_rt::{Controller, robot::FirstOrderServo};
//! use shared::{Pose, config::ControllerConfig, messages::Action};
//! let cfg = ControllerConfig::default();
//! let mut robot = FirstOrderServo::new(Pose::from_translation(0.0, 0.0, 0.3), 0.002);
//! let mut c = Controller::new(&cfg);
//! c.attach(&mut robot).unwrap();
//! c.start_episode(1, true);
//! let a = Action::hold(1, 1, [0.0, 0.0, 0.29, 0.0, 0.0, 0.0, 1.0]);
//! let (observation, applied) = c.step_action(&a, &mut robot).unwrap();
//! ```
//!
//! Modules, in the order of one tick: [`robot`] (backends), [`supervisor`] (limits and the state
//! machine), [`law`] (the control law), [`controller`] (the tick), [`rt`] (timing, scheduling,
//! statistics), [`ipc`] (iceoryx2 endpoint), [`daemon`] (the loop of the `controller-rt` binary).

pub mod controller;
pub mod daemon;
pub mod ipc;
pub mod law;
pub mod robot;
pub mod rt;
#[cfg(feature = "sim")]
pub mod sim_backend;
pub mod supervisor;
pub mod ur3e;

pub use controller::{Controller, Setpoint, TickReport};
pub use law::{ControlLaw, GainMap, Gains, LawInput, LawOutput, TwistLimits};
pub use robot::{Pacing, Robot, RobotError, RobotState};
pub use supervisor::{ActionRejection, Supervisor, SupervisorCounters};
