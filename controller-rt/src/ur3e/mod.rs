//! The UR3e backend: RTDE (port 30004) paces the loop at 500 Hz, the project's servo program
//! (uploaded on port 30003) servos to the target pose in the input registers, and the dashboard
//! (port 29999) serves the operator's commands. See `docs/controller.md`, "UR3e backend".
//!
//! - [`Robot::wait_for_cycle`] blocks on the next data package (timeout: twice the configured
//!   watchdog, at least 0.2 s), so the controller's clock is the robot's.
//! - Faults: `safety_status_bits` bit 7 or safety mode 6/7 is an emergency stop, bit 2 or safety
//!   mode 3/5 a protective stop; a servo program that stopped running (its watchdog fired, or a
//!   stop took it away) is a backend fault. A timeout or EOF is [`RobotError::ConnectionLost`].
//! - Recovery: [`Robot::teleport`] (called by every controller reset) reconnects with the whole
//!   handshake if the connection was lost (`reconnect_attempts` tries, `reconnect_delay_s`
//!   apart) and re-uploads the servo program if it is not running.
//! - F/T zeroing: the servo program does not call `zero_ftsensor()`, so zeroing is done here in
//!   software: `zero_sensor` captures the current `actual_TCP_force` as an offset that every
//!   later sample subtracts.

pub mod dashboard;
pub mod recorder;
pub mod rtde_client;
pub mod script;

use crate::robot::{Pacing, Robot, RobotError, RobotState};
use rtde_client::{
    RUNTIME_PLAYING, RtdeClient, RtdeClientError, SAFETY_BIT_EMERGENCY_STOP,
    SAFETY_BIT_PROTECTIVE_STOP, UrState,
};
use shared::Pose;
use shared::config::Ur3eConfig;
use shared::messages::FaultCode;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

pub use dashboard::Dashboard;

/// Servo program modes (`input_int_register_0`).
pub mod mode {
    pub const HOLD: i32 = 0;
    pub const SERVO: i32 = 1;
    pub const EXIT: i32 = 2;
}

/// How long to wait for the uploaded program to report running, s.
const PROGRAM_START_TIMEOUT_S: f64 = 2.0;
/// How long a reset waits for a just-unlocked stop to clear in the packages, s.
const SAFETY_CLEAR_WAIT_S: f64 = 0.5;
/// Connect/handshake/reply timeout.
const IO_TIMEOUT: Duration = Duration::from_secs(1);

/// The fault a data package reports, if any.
pub fn fault_of(s: &UrState) -> FaultCode {
    if s.safety_status_bits & SAFETY_BIT_EMERGENCY_STOP != 0 || matches!(s.safety_mode, 6 | 7) {
        FaultCode::EmergencyStop
    } else if s.safety_status_bits & SAFETY_BIT_PROTECTIVE_STOP != 0
        || matches!(s.safety_mode, 3 | 5)
    {
        FaultCode::ProtectiveStop
    } else {
        FaultCode::None
    }
}

fn lost(e: RtdeClientError) -> RobotError {
    match e {
        RtdeClientError::Lost(m) => RobotError::ConnectionLost(m),
        RtdeClientError::Protocol(m) => RobotError::Backend(m),
        RtdeClientError::NoData => RobotError::Backend("no RTDE package available".into()),
    }
}

/// A UR3e (or `ur-emulator`) driven over RTDE.
pub struct Ur3eRobot {
    cfg: Ur3eConfig,
    rtde_addr: SocketAddr,
    script_addr: SocketAddr,
    program: String,
    client: Option<RtdeClient>,
    /// The last package (kept when the connection is lost, for the hold pose).
    last: UrState,
    /// Software F/T offset, N and Nm (see the module docs).
    offset: [f64; 6],
    /// Watchdog counter sent in `input_int_register_1`.
    kick: i32,
    /// The servo program ran on this connection (so its stopping is a fault).
    program_started: bool,
    /// Data package timeout.
    cycle_timeout: Duration,
}

impl Ur3eRobot {
    /// Connects (handshake), uploads the servo program and waits for it to run.
    pub fn connect(cfg: &Ur3eConfig) -> Result<Ur3eRobot, RobotError> {
        let resolve = |port| {
            script::resolve(&cfg.host, port)
                .map_err(|e| RobotError::ConnectionLost(format!("{}:{port}: {e}", cfg.host)))
        };
        let mut r = Ur3eRobot {
            rtde_addr: resolve(cfg.rtde_port)?,
            script_addr: resolve(cfg.script_port)?,
            program: script::servo_program(cfg),
            cfg: cfg.clone(),
            client: None,
            last: UrState::default(),
            offset: [0.0; 6],
            kick: 0,
            program_started: false,
            // Generous against scheduling hiccups of a loaded host, yet bounded: past the
            // program's watchdog the arm has stopped anyway.
            cycle_timeout: Duration::from_secs_f64((2.0 * cfg.watchdog_s).max(0.2)),
        };
        r.open()?;
        Ok(r)
    }

    /// The whole handshake, then the program upload.
    fn open(&mut self) -> Result<(), RobotError> {
        self.client = None;
        self.program_started = false;
        let mut c = RtdeClient::connect(self.rtde_addr, IO_TIMEOUT).map_err(lost)?;
        let s = *c.next_state().map_err(lost)?;
        c.set_package_timeout(self.cycle_timeout).map_err(lost)?;
        self.last = s;
        self.client = Some(c);
        self.start_program()
    }

    /// Uploads the servo program and waits (kicking the watchdog, holding) until it runs.
    fn start_program(&mut self) -> Result<(), RobotError> {
        script::upload(self.script_addr, &self.program, IO_TIMEOUT)
            .map_err(|e| RobotError::ConnectionLost(format!("script port: {e}")))?;
        let deadline = Instant::now() + Duration::from_secs_f64(PROGRAM_START_TIMEOUT_S);
        let hold = self.last.tcp_pose;
        while Instant::now() < deadline {
            self.wait_for_cycle()?;
            self.send(&hold, mode::HOLD)?;
            if self.last.runtime_state == RUNTIME_PLAYING && self.last.output_int[0] == 1 {
                self.program_started = true;
                return Ok(());
            }
        }
        Err(RobotError::Backend(format!(
            "the servo program did not start within {PROGRAM_START_TIMEOUT_S} s \
             (runtime_state {}, output_int_register_0 {}, safety mode {}): is the robot in \
             remote control mode, powered and released?",
            self.last.runtime_state, self.last.output_int[0], self.last.safety_mode
        )))
    }

    fn send(&mut self, pose: &[f64; 6], mode: i32) -> Result<(), RobotError> {
        self.kick = self.kick.wrapping_add(1);
        let Some(c) = self.client.as_mut() else {
            return Err(RobotError::ConnectionLost("not connected".into()));
        };
        match c.send_inputs(pose, mode, self.kick) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.client = None;
                Err(lost(e))
            }
        }
    }

    /// Reconnects per the policy (when disconnected) and restarts the program (when stopped).
    fn recover(&mut self) -> Result<(), RobotError> {
        if self.client.is_none() {
            let mut last_err = RobotError::ConnectionLost("reconnect_attempts is 0".into());
            let mut ok = false;
            for attempt in 1..=self.cfg.reconnect_attempts {
                match self.open() {
                    Ok(()) => {
                        ok = true;
                        break;
                    }
                    Err(e) => {
                        eprintln!("controller-rt: ur3e: reconnect attempt {attempt}: {e}");
                        last_err = e;
                        std::thread::sleep(Duration::from_secs_f64(
                            self.cfg.reconnect_delay_s.max(0.0),
                        ));
                    }
                }
            }
            if !ok {
                return Err(last_err);
            }
        } else {
            // The last package may be old (nothing was read while the controller idled): look
            // at the latest before deciding whether the program must be restarted.
            if let Some(c) = self.client.as_mut() {
                match c.drain_backlog() {
                    Ok(()) => self.last = c.state,
                    Err(e) => {
                        self.client = None;
                        return Err(lost(e));
                    }
                }
            }
            if !self.program_running() {
                // A stop just unlocked on the dashboard shows in the packages a few ms later.
                let deadline = Instant::now() + Duration::from_secs_f64(SAFETY_CLEAR_WAIT_S);
                while fault_of(&self.last) != FaultCode::None && Instant::now() < deadline {
                    self.wait_for_cycle()?;
                    let hold = self.last.tcp_pose;
                    self.send(&hold, mode::HOLD)?;
                }
                // Still stopped: the supervisor sees the robot's fault on the next tick.
                if fault_of(&self.last) == FaultCode::None {
                    self.start_program()?;
                }
            }
        }
        Ok(())
    }

    fn program_running(&self) -> bool {
        self.last.runtime_state == RUNTIME_PLAYING && self.last.output_int[0] == 1
    }

    /// The latest raw data package.
    pub fn ur_state(&self) -> &UrState {
        &self.last
    }

    pub fn is_connected(&self) -> bool {
        self.client.is_some()
    }

    /// URControl version of the current connection.
    pub fn controller_version(&self) -> Option<(u32, u32, u32, u32)> {
        self.client.as_ref().map(|c| c.version)
    }
}

impl Robot for Ur3eRobot {
    fn pacing(&self) -> Pacing {
        Pacing::Robot
    }

    fn wait_for_cycle(&mut self) -> Result<(), RobotError> {
        let Some(c) = self.client.as_mut() else {
            // One period per call, so a loop that keeps ticking while disconnected (the
            // daemon, serving commands until a reset) does not spin a CPU.
            std::thread::sleep(Duration::from_secs_f64(shared::CONTROL_PERIOD_S));
            return Err(RobotError::ConnectionLost(
                "not connected (reset to reconnect)".into(),
            ));
        };
        match c.next_state() {
            Ok(s) => {
                self.last = *s;
                Ok(())
            }
            Err(e) => {
                self.client = None;
                Err(lost(e))
            }
        }
    }

    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        let s = &self.last;
        let mut robot_fault = fault_of(s);
        if robot_fault == FaultCode::None && self.program_started && !self.program_running() {
            robot_fault = FaultCode::Backend;
        }
        let pose = Pose::from_ur(s.tcp_pose)
            .map_err(|e| RobotError::Backend(format!("actual_TCP_pose: {e}")))?;
        Ok(RobotState {
            time_s: s.timestamp,
            pose,
            twist: s.tcp_speed,
            wrench: std::array::from_fn(|i| s.tcp_force[i] - self.offset[i]),
            contact: false,
            robot_fault,
        })
    }

    fn write_command(&mut self, target: &Pose) -> Result<(), RobotError> {
        let p = target.to_ur();
        let m = if p.iter().all(|v| v.is_finite()) {
            mode::SERVO
        } else {
            mode::HOLD
        };
        self.send(&p, m)
    }

    fn zero_sensor(&mut self) -> Result<(), RobotError> {
        self.offset = self.last.tcp_force;
        Ok(())
    }

    fn teleport(&mut self, _pose: &Pose) -> Result<bool, RobotError> {
        self.recover()?;
        Ok(false)
    }
}

impl Drop for Ur3eRobot {
    fn drop(&mut self) {
        // Best effort: ask the program to exit so the arm stops at once rather than on the
        // watchdog.
        let hold = self.last.tcp_pose;
        let _ = self.send(&hold, mode::EXIT);
    }
}
