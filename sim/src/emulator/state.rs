//! The emulated controller's state, shared by the 500 Hz physics thread and the network threads
//! under one mutex: the robot (modes, safety, last sensor reading, servo command), the RTDE
//! registers, input ownership, and the output subscriptions the physics thread feeds.

use super::script::Program;
use crate::Sensors;
use nalgebra::{UnitQuaternion, Vector3};
use shared::Pose;
use shared::pose::rotation_vector;
use shared::rtde::{FieldType, Recipe, Value};
use std::collections::HashMap;
use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;
use std::sync::atomic::AtomicUsize;
use std::sync::mpsc::Sender;

/// Integer and double registers per direction (`*_int_register_0..47`, `*_double_register_0..47`).
pub const REGISTERS: usize = 48;
/// Bit registers are numbered 64..127 on the wire (`*_bit_register_64`); 0..63 are the
/// `*_bit_registers0_to_31` / `32_to_63` words.
pub const BIT_REGISTERS: usize = 128;

/// `robot_mode` values (UR's ROBOT_MODE_*).
pub mod robot_mode {
    pub const POWER_OFF: i32 = 3;
    pub const IDLE: i32 = 5;
    pub const RUNNING: i32 = 7;
}

/// `safety_mode` / `safety_status` values (UR's SAFETY_MODE_*).
pub mod safety_mode {
    pub const NORMAL: i32 = 1;
    pub const PROTECTIVE_STOP: i32 = 3;
    pub const ROBOT_EMERGENCY_STOP: i32 = 7;
}

/// `runtime_state` values.
pub mod runtime_state {
    pub const STOPPED: u32 = 1;
    pub const PLAYING: u32 = 2;
}

/// `safety_status_bits`: bit 0 normal mode, bit 2 protective stop, bit 7 emergency stopped.
pub mod safety_bits {
    pub const NORMAL_MODE: u32 = 1 << 0;
    pub const PROTECTIVE_STOPPED: u32 = 1 << 2;
    pub const EMERGENCY_STOPPED: u32 = 1 << 7;
}

/// The RTDE general-purpose registers.
#[derive(Debug, Clone)]
pub struct Registers {
    pub input_int: [i32; REGISTERS],
    pub input_double: [f64; REGISTERS],
    pub input_bits: [bool; BIT_REGISTERS],
    pub output_int: [i32; REGISTERS],
    pub output_double: [f64; REGISTERS],
    pub output_bits: [bool; BIT_REGISTERS],
    /// Tick of the last input package that carried each `input_int_register_N` (RTDE watchdogs
    /// watch updates, not changes).
    pub input_int_updated: [u64; REGISTERS],
}

impl Default for Registers {
    fn default() -> Self {
        Registers {
            input_int: [0; REGISTERS],
            input_double: [0.0; REGISTERS],
            input_bits: [false; BIT_REGISTERS],
            output_int: [0; REGISTERS],
            output_double: [0.0; REGISTERS],
            output_bits: [false; BIT_REGISTERS],
            input_int_updated: [0; REGISTERS],
        }
    }
}

/// Index `N` of a register name `<prefix>N`, if in range.
pub fn register_index(name: &str, prefix: &str, count: usize) -> Option<usize> {
    let i: usize = name.strip_prefix(prefix)?.parse().ok()?;
    (i < count).then_some(i)
}

/// Joint angles of a typical UR3e working configuration, rad: the placeholder joint vector at
/// the reference pose.
pub const HOME_Q: [f64; 6] = [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0];

/// Placeholder "kinematics": not the UR3e's, but an exact, invertible map between TCP poses and
/// a plausible joint vector, so that `actual_q` moves when the TCP moves and `servoJ` targets map
/// back to TCP poses. `q = HOME_Q + [p - p_ref, log(R R_ref^-1)]` (m read as rad for the first
/// three joints); `reference` is the task's seated pose.
#[derive(Debug, Clone, Copy)]
pub struct JointMap {
    pub reference: Pose,
}

impl JointMap {
    pub fn q_of(&self, pose: &Pose) -> [f64; 6] {
        let dp = pose.position - self.reference.position;
        let dr = rotation_vector(&(pose.orientation * self.reference.orientation.inverse()));
        [
            HOME_Q[0] + dp.x,
            HOME_Q[1] + dp.y,
            HOME_Q[2] + dp.z,
            HOME_Q[3] + dr.x,
            HOME_Q[4] + dr.y,
            HOME_Q[5] + dr.z,
        ]
    }

    /// The TCP pose of a joint vector; `None` if a value is not finite.
    pub fn pose_of(&self, q: &[f64; 6]) -> Option<Pose> {
        if q.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let d: [f64; 6] = std::array::from_fn(|i| q[i] - HOME_Q[i]);
        Some(Pose::new(
            self.reference.position + Vector3::new(d[0], d[1], d[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(d[3], d[4], d[5]))
                * self.reference.orientation,
        ))
    }
}

/// One connection's started output recipe, fed by the physics thread.
pub struct Subscriber {
    pub connection: u64,
    pub recipe: Recipe,
    /// Send every `every`-th tick (500 Hz / requested frequency).
    pub every: u64,
    pub started: bool,
    pub tx: Sender<Vec<u8>>,
    /// Packages queued for the connection's writer; data packages are dropped above a limit so a
    /// stalled client cannot grow memory without bound.
    pub pending: Arc<AtomicUsize>,
    pub values: Vec<Value>,
}

/// Everything behind the emulator's mutex.
pub struct Robot {
    /// Controller time since start, s (RTDE `timestamp`).
    pub time_s: f64,
    pub tick: u64,
    pub sensors: Sensors,
    /// The TCP target given to the simulator's servo each tick, base frame.
    pub command: Pose,
    /// Velocity of the last tick's command change, base frame (for `target_TCP_speed`).
    pub command_twist: [f64; 6],
    pub robot_mode: i32,
    pub protective_stop: bool,
    pub emergency_stop: bool,
    /// Decelerate to rest (command follows the measured pose) until a new program moves.
    pub braking: bool,
    pub program: Option<Program>,
    /// Name of the last program (for `programState` after it ended).
    pub last_program: String,
    pub regs: Registers,
    /// Inputs other than registers (speed slider, digital outputs...), stored as written.
    pub other_inputs: HashMap<String, Value>,
    /// Input variable -> connection that owns it.
    pub input_owner: HashMap<String, u64>,
    pub joints: JointMap,
    /// Set by `zero_ftsensor()`; the physics thread zeroes the sensor on its next tick.
    pub zero_ft_requested: bool,
    /// Where the emulated operator's hand pulls the TCP while a freedrive program runs.
    pub hand: Option<Pose>,
    pub subscribers: Vec<Subscriber>,
}

impl Robot {
    pub fn safety_mode(&self) -> i32 {
        if self.emergency_stop {
            safety_mode::ROBOT_EMERGENCY_STOP
        } else if self.protective_stop {
            safety_mode::PROTECTIVE_STOP
        } else {
            safety_mode::NORMAL
        }
    }

    pub fn safety_status_bits(&self) -> u32 {
        let mut bits = 0;
        if self.emergency_stop {
            bits |= safety_bits::EMERGENCY_STOPPED;
        }
        if self.protective_stop {
            bits |= safety_bits::PROTECTIVE_STOPPED;
        }
        if bits == 0 {
            bits = safety_bits::NORMAL_MODE;
        }
        bits
    }

    pub fn runtime_state(&self) -> u32 {
        if self.program.is_some() {
            runtime_state::PLAYING
        } else {
            runtime_state::STOPPED
        }
    }

    /// `robot_status_bits`: bit 0 power on, bit 1 program running.
    pub fn robot_status_bits(&self) -> u32 {
        let power = u32::from(self.robot_mode != robot_mode::POWER_OFF);
        let running = u32::from(self.program.is_some()) << 1;
        power | running
    }

    /// Whether the arm may move: powered, brakes released, no safety stop.
    pub fn may_move(&self) -> bool {
        self.robot_mode == robot_mode::RUNNING && !self.protective_stop && !self.emergency_stop
    }

    /// Triggers a protective stop: the running program stops, the arm decelerates to rest and
    /// stays there until `unlock protective stop`.
    pub fn trigger_protective_stop(&mut self, why: &str) {
        if !self.protective_stop {
            eprintln!("ur-emulator: protective stop ({why})");
        }
        self.protective_stop = true;
        self.braking = true;
        if let Some(p) = self.program.take() {
            self.last_program = p.name;
        }
    }

    /// The value of output variable `name` of wire type `ty`. Variables the emulator does not
    /// model (and any whose modelled value has another type) are the zero value of `ty`.
    pub fn output_value(&self, name: &str, ty: FieldType) -> Value {
        let v = self.modelled_value(name).unwrap_or(Value::zero(ty));
        if v.field_type() == ty {
            v
        } else {
            Value::zero(ty)
        }
    }

    fn modelled_value(&self, name: &str) -> Option<Value> {
        let s = &self.sensors;
        let v = match name {
            "timestamp" => Value::Double(self.time_s),
            "actual_TCP_pose" => Value::Vector6d(s.pose.to_ur()),
            "target_TCP_pose" => Value::Vector6d(self.command.to_ur()),
            "actual_TCP_speed" => Value::Vector6d(s.twist),
            "target_TCP_speed" => Value::Vector6d(self.command_twist),
            // The emulated sensor reports one (zeroed) wrench; the raw one is the same reading.
            "actual_TCP_force" | "ft_raw_wrench" => Value::Vector6d(s.wrench),
            "actual_q" => Value::Vector6d(self.joints.q_of(&s.pose)),
            "target_q" => Value::Vector6d(self.joints.q_of(&self.command)),
            // The placeholder map is linear in position and (to first order) in rotation, so
            // the joint speeds are the twist's components.
            "actual_qd" => Value::Vector6d(s.twist),
            "target_qd" => Value::Vector6d(self.command_twist),
            "robot_mode" => Value::Int32(self.robot_mode),
            "joint_mode" => Value::Vector6Int32(
                [if self.robot_mode == robot_mode::RUNNING {
                    253
                } else {
                    236
                }; 6],
            ),
            "safety_mode" | "safety_status" => Value::Int32(self.safety_mode()),
            "safety_status_bits" => Value::Uint32(self.safety_status_bits()),
            "robot_status_bits" => Value::Uint32(self.robot_status_bits()),
            "runtime_state" => Value::Uint32(self.runtime_state()),
            "speed_scaling" | "target_speed_fraction" => Value::Double(1.0),
            "actual_robot_voltage" | "actual_main_voltage" => Value::Double(48.0),
            "joint_temperatures" => Value::Vector6d([35.0; 6]),
            "actual_execution_time" => Value::Double(0.05),
            _ => return self.register_value(name),
        };
        Some(v)
    }

    fn register_value(&self, name: &str) -> Option<Value> {
        let r = &self.regs;
        if let Some(i) = register_index(name, "output_int_register_", REGISTERS) {
            return Some(Value::Int32(r.output_int[i]));
        }
        if let Some(i) = register_index(name, "output_double_register_", REGISTERS) {
            return Some(Value::Double(r.output_double[i]));
        }
        if let Some(i) = register_index(name, "output_bit_register_", BIT_REGISTERS) {
            return Some(Value::Bool(r.output_bits[i]));
        }
        if let Some(i) = register_index(name, "input_int_register_", REGISTERS) {
            return Some(Value::Int32(r.input_int[i]));
        }
        if let Some(i) = register_index(name, "input_double_register_", REGISTERS) {
            return Some(Value::Double(r.input_double[i]));
        }
        if let Some(i) = register_index(name, "input_bit_register_", BIT_REGISTERS) {
            return Some(Value::Bool(r.input_bits[i]));
        }
        self.other_inputs.get(name).copied()
    }

    /// Stores an input variable written by a client.
    pub fn write_input(&mut self, name: &str, value: Value) {
        let tick = self.tick;
        let r = &mut self.regs;
        match value {
            Value::Int32(v) => {
                if let Some(i) = register_index(name, "input_int_register_", REGISTERS) {
                    r.input_int[i] = v;
                    r.input_int_updated[i] = tick;
                    return;
                }
            }
            Value::Double(v) => {
                if let Some(i) = register_index(name, "input_double_register_", REGISTERS) {
                    r.input_double[i] = v;
                    return;
                }
            }
            Value::Bool(v) => {
                if let Some(i) = register_index(name, "input_bit_register_", BIT_REGISTERS) {
                    r.input_bits[i] = v;
                    return;
                }
            }
            _ => {}
        }
        self.other_inputs.insert(name.to_owned(), value);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joint_map_round_trips() {
        let map = JointMap {
            reference: Pose::from_ur([0.35, 0.0, 0.1, std::f64::consts::PI, 0.0, 0.0]).unwrap(),
        };
        let p = Pose::from_ur([0.3, 0.05, 0.15, 3.0, 0.2, -0.1]).unwrap();
        let back = map.pose_of(&map.q_of(&p)).unwrap();
        assert!(back.distance(&p) < 1e-12);
        assert!(back.angle_to(&p) < 1e-9);
        assert_eq!(map.q_of(&map.reference), HOME_Q);
    }

    #[test]
    fn register_names_parse_in_range_only() {
        assert_eq!(
            register_index("input_int_register_7", "input_int_register_", 48),
            Some(7)
        );
        assert_eq!(
            register_index("input_int_register_48", "input_int_register_", 48),
            None
        );
        assert_eq!(
            register_index("input_int_register_x", "input_int_register_", 48),
            None
        );
    }
}
