//! Robot backends: the hardware side of the loop (ros2_control's hardware component).
//!
//! A tick of the loop is `wait_for_cycle` -> `read_state` -> (law + supervisor) ->
//! `write_command`. Two kinds of backends exist:
//!
//! - backends whose own clock paces the loop ([`Pacing::Robot`]): a UR3e streams RTDE state at
//!   500 Hz and `wait_for_cycle` blocks until the next packet; the loop then does no sleeping
//!   of its own;
//! - backends that are paced by the host ([`Pacing::Host`]): the in-process simulator;
//!   `wait_for_cycle` returns at once and the loop sleeps to absolute deadlines (real time) or
//!   not at all (lockstep).
//!
//! None of the per-tick methods may allocate in steady state.

use shared::Pose;
use shared::messages::FaultCode;

/// What paces the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// `wait_for_cycle` blocks on the robot's clock.
    Robot,
    /// The host clock (or nothing, in lockstep) paces the loop.
    Host,
}

/// One sample of the robot's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotState {
    /// Backend time of the sample, s (simulated time for the simulator).
    pub time_s: f64,
    /// Measured TCP pose, base frame.
    pub pose: Pose,
    /// Measured TCP twist, base frame (m/s, rad/s).
    pub twist: [f64; 6],
    /// Measured (zeroed, filtered) wrench on the tool, base frame (N, Nm).
    pub wrench: [f64; 6],
    /// The backend reports contact.
    pub contact: bool,
    /// A fault the robot itself reports (protective stop, e-stop), or `FaultCode::None`.
    pub robot_fault: FaultCode,
}

impl RobotState {
    pub fn at_rest(pose: Pose) -> Self {
        Self {
            time_s: 0.0,
            pose,
            twist: [0.0; 6],
            wrench: [0.0; 6],
            contact: false,
            robot_fault: FaultCode::None,
        }
    }
}

/// Why a backend call failed.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("connection to the robot lost: {0}")]
    ConnectionLost(String),
    #[error("robot backend error: {0}")]
    Backend(String),
    #[error("the backend does not support {0}")]
    Unsupported(&'static str),
}

impl RobotError {
    /// The fault the supervisor raises for this error.
    pub fn fault(&self) -> FaultCode {
        match self {
            RobotError::ConnectionLost(_) => FaultCode::ConnectionLost,
            _ => FaultCode::Backend,
        }
    }
}

/// A robot the controller drives.
pub trait Robot {
    /// What paces the loop; see the module docs.
    fn pacing(&self) -> Pacing;

    /// Blocks until the next control cycle for [`Pacing::Robot`] backends; returns at once for
    /// [`Pacing::Host`] backends.
    fn wait_for_cycle(&mut self) -> Result<(), RobotError>;

    /// The latest state sample.
    fn read_state(&mut self) -> Result<RobotState, RobotError>;

    /// Sends the servo target for this cycle (TCP pose, base frame). The simulator advances one
    /// control period here.
    fn write_command(&mut self, target: &Pose) -> Result<(), RobotError>;

    /// Zeroes the force/torque sensor (the current wrench becomes the offset).
    fn zero_sensor(&mut self) -> Result<(), RobotError>;

    /// Puts the TCP at `pose` at rest at once, if the backend can (a simulator can, a real arm
    /// cannot: it returns `Ok(false)` and the controller moves there through the normal command
    /// path at a limited speed).
    fn teleport(&mut self, _pose: &Pose) -> Result<bool, RobotError> {
        Ok(false)
    }

    /// The task a simulated cell was built for (`TaskConfig::name`); `None` for a real arm,
    /// whose task the controller cannot know. Reported to learners by the daemon's `info`
    /// service so that a learner trained for another task is refused.
    fn task_name(&self) -> Option<&str> {
        None
    }
}

impl<R: Robot + ?Sized> Robot for Box<R> {
    fn pacing(&self) -> Pacing {
        (**self).pacing()
    }
    fn wait_for_cycle(&mut self) -> Result<(), RobotError> {
        (**self).wait_for_cycle()
    }
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        (**self).read_state()
    }
    fn write_command(&mut self, target: &Pose) -> Result<(), RobotError> {
        (**self).write_command(target)
    }
    fn zero_sensor(&mut self) -> Result<(), RobotError> {
        (**self).zero_sensor()
    }
    fn teleport(&mut self, pose: &Pose) -> Result<bool, RobotError> {
        (**self).teleport(pose)
    }
    fn task_name(&self) -> Option<&str> {
        (**self).task_name()
    }
}

/// A test double: a first-order servo (`x <- x + (target - x) * dt / tau`) and an optional
/// stiff floor at `floor_z` along base z (contact force `k (floor_z - z)` upwards when below it).
/// Used by unit tests, the allocation test and the tick benchmark; it is not a simulator.
#[derive(Debug, Clone)]
pub struct FirstOrderServo {
    pub state: RobotState,
    /// Servo time constant, s.
    pub tau: f64,
    pub dt: f64,
    /// Floor height, m (None = free space).
    pub floor_z: Option<f64>,
    /// Floor stiffness, N/m.
    pub stiffness: f64,
    /// Wrench offset removed by `zero_sensor`.
    pub offset: [f64; 6],
    /// When true, `teleport` is refused (behaves like a real arm).
    pub no_teleport: bool,
}

impl FirstOrderServo {
    pub fn new(pose: Pose, dt: f64) -> Self {
        Self {
            state: RobotState::at_rest(pose),
            tau: 0.01,
            dt,
            floor_z: None,
            stiffness: 5000.0,
            offset: [0.0; 6],
            no_teleport: false,
        }
    }

    fn update_wrench(&mut self) {
        let mut w = [0.0; 6];
        if let Some(floor) = self.floor_z {
            let pen = floor - self.state.pose.position.z;
            if pen > 0.0 {
                w[2] = self.stiffness * pen;
            }
        }
        self.state.contact = w[2] > 0.0;
        for (i, wi) in w.iter_mut().enumerate() {
            *wi -= self.offset[i];
        }
        self.state.wrench = w;
    }
}

impl Robot for FirstOrderServo {
    fn pacing(&self) -> Pacing {
        Pacing::Host
    }
    fn wait_for_cycle(&mut self) -> Result<(), RobotError> {
        Ok(())
    }
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        Ok(self.state)
    }
    fn write_command(&mut self, target: &Pose) -> Result<(), RobotError> {
        let alpha = (self.dt / self.tau).min(1.0);
        let prev = self.state.pose;
        let next = prev.interpolate(target, alpha);
        let e = prev.error_to(&next);
        for (i, v) in self.state.twist.iter_mut().enumerate() {
            *v = e[i] / self.dt;
        }
        self.state.pose = next;
        self.state.time_s += self.dt;
        self.update_wrench();
        Ok(())
    }
    fn zero_sensor(&mut self) -> Result<(), RobotError> {
        let raw: [f64; 6] = std::array::from_fn(|i| self.state.wrench[i] + self.offset[i]);
        self.offset = raw;
        self.update_wrench();
        Ok(())
    }
    fn teleport(&mut self, pose: &Pose) -> Result<bool, RobotError> {
        if self.no_teleport {
            return Ok(false);
        }
        self.state.pose = *pose;
        self.state.twist = [0.0; 6];
        self.update_wrench();
        Ok(true)
    }
}
