//! Programs received on the script port (30003) and what the emulator makes of them.
//!
//! The emulator does not interpret URScript in general. It recognises two programs by their text
//! and runs their register semantics natively, once per 2 ms tick:
//!
//! - ur_rtde's `RTDEControlInterface` control script (`def rtde_control():`, "RTDE Control
//!   Script"): the register protocol of ur_rtde 1.6.5 (command in `input_int_register_0`,
//!   `output_int_register_0` = 1 ready / 2 done). Real-time commands (servoJ 11, servoL 24,
//!   speedJ 9, speedL 10, ...) are processed every tick and leave the state at ready; other
//!   commands run once, signal done, and wait for the client's clear (command 0).
//! - The project's own servo program, header `# insertion-servo v1`
//!   (`configs/urscript/insertion_servo.script`, see [`InsertionServo`]).
//! - Any program that calls `freedrive_mode()` (or the older `teach_mode()`): hand guiding. The
//!   program runs until it is stopped (dashboard `stop`, a new program, a safety stop); while it
//!   runs the TCP follows the emulated operator's hand ([`crate::emulator::Emulator::guide`]) and
//!   otherwise stays where it is, like an arm in freedrive that nobody touches.
//!
//! Any other program is accepted, logged as not emulated and ends at once (runtime state goes
//! back to stopped), so a client waiting for it to run sees it fail instead of hanging.

use super::state::{REGISTERS, Robot};
use shared::CONTROL_PERIOD_S;
use shared::Pose;

/// Header line that identifies the project's servo program.
pub const INSERTION_SERVO_HEADER: &str = "# insertion-servo v1";

/// What a program asks of the arm this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Keep the current command.
    Hold,
    /// Servo to this TCP pose (base frame).
    Target(Pose),
    /// Move the command with this twist (base frame, m/s and rad/s).
    Twist([f64; 6]),
    /// Decelerate to rest.
    Brake,
}

/// The outcome of one tick of a program.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    Continue(Motion),
    /// The program ended (normally or by a fault); the arm brakes.
    Exit(String),
}

/// A running program.
#[derive(Debug, Clone)]
pub struct Program {
    /// The `def` name (`programState` reports it).
    pub name: String,
    pub kind: ProgramKind,
}

#[derive(Debug, Clone)]
pub enum ProgramKind {
    UrRtde(UrRtde),
    InsertionServo(InsertionServo),
    /// Hand guiding (`freedrive_mode()` / `teach_mode()`): follows `Robot::hand`.
    Freedrive,
    /// Not emulated: ends on its first tick.
    Opaque,
}

/// Whether `buf` holds a complete program: a `def name():` line and, after it, an `end` at the
/// start of a line (the top-level block's end; nested blocks are indented). Returns the byte
/// length of the program.
pub fn complete_program(buf: &str) -> Option<usize> {
    let def = buf.find("def ")?;
    let mut offset = 0;
    for line in buf.split_inclusive('\n') {
        let next = offset + line.len();
        if offset > def && line.trim_end() == "end" && line.ends_with('\n') {
            return Some(next);
        }
        offset = next;
    }
    None
}

/// The `def` name of a program, or `<unnamed>`.
pub fn program_name(text: &str) -> String {
    text.lines()
        .find_map(|l| {
            let rest = l.trim_start().strip_prefix("def ")?;
            Some(rest.split('(').next()?.trim().to_owned())
        })
        .unwrap_or_else(|| "<unnamed>".to_owned())
}

/// The value of a `global NAME = VALUE` line (first match), if it parses.
pub fn global_value(text: &str, name: &str) -> Option<f64> {
    text.lines().find_map(|l| {
        let rest = l.trim_start().strip_prefix("global ")?.trim_start();
        let rest = rest.strip_prefix(name)?.trim_start().strip_prefix('=')?;
        rest.split('#').next()?.trim().parse().ok()
    })
}

impl Program {
    /// Recognises a received program. `start_tick` is the tick it starts at.
    pub fn parse(text: &str, robot: &Robot) -> Program {
        let name = program_name(text);
        let kind = if text.contains(INSERTION_SERVO_HEADER) {
            ProgramKind::InsertionServo(InsertionServo::new(text, robot))
        } else if text.contains("def rtde_control()") || text.contains("RTDE Control Script") {
            ProgramKind::UrRtde(UrRtde::new(text))
        } else if text.contains("freedrive_mode()") || text.contains("teach_mode()") {
            ProgramKind::Freedrive
        } else {
            ProgramKind::Opaque
        };
        Program { name, kind }
    }

    /// One 2 ms tick.
    pub fn step(&mut self, robot: &mut Robot) -> Step {
        match &mut self.kind {
            ProgramKind::UrRtde(p) => p.step(robot),
            ProgramKind::InsertionServo(p) => p.step(robot),
            ProgramKind::Freedrive => Step::Continue(match robot.hand {
                Some(p) => Motion::Target(p),
                None => Motion::Hold,
            }),
            ProgramKind::Opaque => Step::Exit(format!(
                "program `{}` is not one the emulator runs (ur_rtde's control script or \
                 `{INSERTION_SERVO_HEADER}`)",
                self.name
            )),
        }
    }
}

fn pose_from_registers(robot: &Robot, first: usize) -> Option<Pose> {
    let d = &robot.regs.input_double;
    let ur: [f64; 6] = std::array::from_fn(|i| d.get(first + i).copied().unwrap_or(f64::NAN));
    Pose::from_ur(ur).ok()
}

fn vector_from_registers(robot: &Robot, first: usize) -> Option<[f64; 6]> {
    let d = &robot.regs.input_double;
    let v: [f64; 6] = std::array::from_fn(|i| d.get(first + i).copied().unwrap_or(f64::NAN));
    v.iter().all(|x| x.is_finite()).then_some(v)
}

/// ur_rtde's command numbers (rtde_control.script of ur_rtde 1.6.5).
pub mod cmd {
    pub const NO_CMD: i32 = 0;
    pub const MOVEJ: i32 = 1;
    pub const MOVEJ_IK: i32 = 2;
    pub const MOVEL: i32 = 3;
    pub const MOVEL_FK: i32 = 4;
    pub const ZERO_FT_SENSOR: i32 = 8;
    pub const SPEEDJ: i32 = 9;
    pub const SPEEDL: i32 = 10;
    pub const SERVOJ: i32 = 11;
    pub const SPEED_STOP: i32 = 15;
    pub const SERVO_STOP: i32 = 16;
    pub const SERVOL: i32 = 24;
    pub const PROTECTIVE_STOP: i32 = 31;
    pub const STOPL: i32 = 33;
    pub const STOPJ: i32 = 34;
    pub const SET_WATCHDOG: i32 = 35;
    pub const STOP_SCRIPT: i32 = 255;
    /// Commands the script processes every cycle and answers with "ready", not "done".
    pub const REALTIME: [i32; 16] = [24, 11, 9, 10, 6, 25, 26, 27, 38, 58, 66, 67, 68, 69, 70, 71];
}

/// ur_rtde's control script, emulated.
#[derive(Debug, Clone)]
pub struct UrRtde {
    /// `reg_offset_int` / `reg_offset_float` of the uploaded script (24 with upper-range
    /// registers).
    int_offset: usize,
    float_offset: usize,
    executing: bool,
    /// The motion a real-time command set up, repeated every tick until changed.
    motion: Motion,
    /// A blocking move (moveJ/moveL) in progress: its target.
    moving_to: Option<Pose>,
    /// RTDE watchdog on `input_int_register_<offset>`: minimum update frequency, Hz.
    watchdog_hz: Option<f64>,
}

impl UrRtde {
    fn new(text: &str) -> UrRtde {
        let offset = |name| {
            global_value(text, name)
                .filter(|v| *v >= 0.0 && *v < REGISTERS as f64)
                .map_or(0, |v| v as usize)
        };
        UrRtde {
            int_offset: offset("reg_offset_int"),
            float_offset: offset("reg_offset_float"),
            executing: false,
            motion: Motion::Hold,
            moving_to: None,
            watchdog_hz: None,
        }
    }

    fn set_state(&self, robot: &mut Robot, state: i32) {
        if let Some(r) = robot.regs.output_int.get_mut(self.int_offset) {
            *r = state;
        }
    }

    fn step(&mut self, robot: &mut Robot) -> Step {
        if let Some(hz) = self.watchdog_hz {
            let updated = robot.regs.input_int_updated[self.int_offset];
            let silent_s = (robot.tick.saturating_sub(updated)) as f64 * CONTROL_PERIOD_S;
            if silent_s > 1.0 / hz {
                return Step::Exit(format!(
                    "RTDE watchdog: input_int_register_{} not updated for {silent_s:.3} s \
                     (minimum {hz} Hz)",
                    self.int_offset
                ));
            }
        }
        let command = robot.regs.input_int[self.int_offset];
        if cmd::REALTIME.contains(&command) {
            self.realtime(command, robot);
            self.executing = false;
            self.set_state(robot, 1);
        } else if command == cmd::NO_CMD {
            self.executing = false;
            self.set_state(robot, 1);
        } else if let Some(target) = self.moving_to {
            // A blocking move: done when the TCP has arrived and come to rest.
            let s = &robot.sensors;
            let speed = s.twist.iter().map(|v| v * v).sum::<f64>().sqrt();
            if s.pose.distance(&target) < 1e-4 && s.pose.angle_to(&target) < 1e-3 && speed < 1e-3 {
                self.moving_to = None;
                self.set_state(robot, 2);
            }
            return Step::Continue(Motion::Target(target));
        } else if !self.executing {
            self.executing = true;
            if let Some(exit) = self.once(command, robot) {
                return exit;
            }
            if self.moving_to.is_none() {
                self.set_state(robot, 2);
            }
        }
        Step::Continue(match self.moving_to {
            Some(t) => Motion::Target(t),
            None => self.motion,
        })
    }

    fn realtime(&mut self, command: i32, robot: &mut Robot) {
        let f = self.float_offset;
        match command {
            cmd::SERVOL => {
                if let Some(p) = pose_from_registers(robot, f) {
                    self.motion = Motion::Target(p);
                }
            }
            cmd::SERVOJ => {
                if let Some(p) =
                    vector_from_registers(robot, f).and_then(|q| robot.joints.pose_of(&q))
                {
                    self.motion = Motion::Target(p);
                }
            }
            // The placeholder joint map is linear to first order, so a joint speed is a twist.
            cmd::SPEEDL | cmd::SPEEDJ => {
                if let Some(v) = vector_from_registers(robot, f) {
                    self.motion = Motion::Twist(v);
                }
            }
            _ => {}
        }
    }

    /// A non-real-time command, run once. Returns `Some` if it ends the program.
    fn once(&mut self, command: i32, robot: &mut Robot) -> Option<Step> {
        let result = self.once_inner(command, robot);
        if let Some(t) = self.moving_to {
            // After the move the arm stays at its target, not at an older servo target.
            self.motion = Motion::Target(t);
        }
        result
    }

    fn once_inner(&mut self, command: i32, robot: &mut Robot) -> Option<Step> {
        let f = self.float_offset;
        match command {
            cmd::MOVEL | cmd::MOVEJ_IK => self.moving_to = pose_from_registers(robot, f),
            cmd::MOVEJ | cmd::MOVEL_FK => {
                self.moving_to =
                    vector_from_registers(robot, f).and_then(|q| robot.joints.pose_of(&q))
            }
            cmd::ZERO_FT_SENSOR => robot.zero_ft_requested = true,
            cmd::SPEED_STOP | cmd::SERVO_STOP | cmd::STOPL | cmd::STOPJ => {
                self.motion = Motion::Brake
            }
            cmd::PROTECTIVE_STOP => {
                robot.trigger_protective_stop("ur_rtde triggerProtectiveStop");
                return Some(Step::Exit("protective stop".into()));
            }
            cmd::SET_WATCHDOG => {
                let hz = robot.regs.input_double[f];
                self.watchdog_hz = (hz.is_finite() && hz > 0.0).then_some(hz);
            }
            cmd::STOP_SCRIPT => return Some(Step::Exit("Received stop script!".into())),
            other => eprintln!("ur-emulator: ur_rtde command {other} is not emulated (ignored)"),
        }
        None
    }
}

/// The project's servo program (`# insertion-servo v1`), emulated.
///
/// Registers (base frame, SI units):
/// - `input_double_register_0..5`: target TCP pose `[x, y, z, rx, ry, rz]` (m, rotation vector);
/// - `input_int_register_0`: mode, 0 hold (no new target), 1 servo to the target, 2 exit;
/// - `input_int_register_1`: watchdog counter: the client changes it every cycle; if it has not
///   changed for `watchdog_timeout_s`, the program brakes the arm and exits;
/// - `output_int_register_0`: 1 running, 2 stopped by the watchdog, 3 exited on request,
///   4 invalid target (non-finite) ignored this cycle;
/// - `output_int_register_1`: the last watchdog value seen (an echo for latency measurement).
///
/// `servo_time`, `servo_lookahead`, `servo_gain` and `watchdog_timeout_s` are `global` lines of
/// the program text, read at upload; the emulator's servo dynamics are the simulator's, so only
/// the watchdog timeout changes its behaviour.
#[derive(Debug, Clone)]
pub struct InsertionServo {
    pub watchdog_timeout_s: f64,
    last_kick: i32,
    last_change_tick: u64,
}

impl InsertionServo {
    /// Default watchdog timeout, s, when the program text has none.
    pub const DEFAULT_WATCHDOG_TIMEOUT_S: f64 = 0.1;

    fn new(text: &str, robot: &Robot) -> InsertionServo {
        InsertionServo {
            watchdog_timeout_s: global_value(text, "watchdog_timeout_s")
                .filter(|v| v.is_finite() && *v > 0.0)
                .unwrap_or(Self::DEFAULT_WATCHDOG_TIMEOUT_S),
            last_kick: robot.regs.input_int[1],
            last_change_tick: robot.tick,
        }
    }

    fn step(&mut self, robot: &mut Robot) -> Step {
        let kick = robot.regs.input_int[1];
        if kick != self.last_kick {
            self.last_kick = kick;
            self.last_change_tick = robot.tick;
        }
        robot.regs.output_int[1] = kick;
        let silent_s = robot.tick.saturating_sub(self.last_change_tick) as f64 * CONTROL_PERIOD_S;
        if silent_s > self.watchdog_timeout_s {
            robot.regs.output_int[0] = 2;
            return Step::Exit(format!(
                "insertion-servo: watchdog expired ({silent_s:.3} s without a change of \
                 input_int_register_1, timeout {} s), stopping",
                self.watchdog_timeout_s
            ));
        }
        match robot.regs.input_int[0] {
            1 => match pose_from_registers(robot, 0) {
                Some(p) => {
                    robot.regs.output_int[0] = 1;
                    Step::Continue(Motion::Target(p))
                }
                None => {
                    robot.regs.output_int[0] = 4;
                    Step::Continue(Motion::Hold)
                }
            },
            2 => {
                robot.regs.output_int[0] = 3;
                Step::Exit("insertion-servo: exit requested".into())
            }
            _ => {
                robot.regs.output_int[0] = 1;
                Step::Continue(Motion::Hold)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_end_of_a_top_level_def() {
        let text = "def f():\n  if x:\n    y()\n  end\nend\nrest";
        assert_eq!(complete_program(text), Some(text.len() - 4));
        assert_eq!(complete_program("def f():\n  if x:\n  end\n"), None);
        assert_eq!(program_name(text), "f");
    }

    #[test]
    fn reads_globals() {
        let text = "  global watchdog_timeout_s = 0.25  # s\n  global reg_offset_int = 24\n";
        assert_eq!(global_value(text, "watchdog_timeout_s"), Some(0.25));
        assert_eq!(global_value(text, "reg_offset_int"), Some(24.0));
        assert_eq!(global_value(text, "missing"), None);
    }

    #[test]
    fn shipped_servo_program_is_recognised() {
        let text = include_str!("../../../configs/urscript/insertion_servo.script");
        assert!(text.contains(INSERTION_SERVO_HEADER));
        assert!(complete_program(text).is_some());
        assert_eq!(program_name(text), "insertion_servo");
        assert!(global_value(text, "watchdog_timeout_s").is_some());
    }
}
