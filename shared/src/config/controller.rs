//! `controller-rt`'s configuration (`configs/controller.toml`).

use super::{Validate, Validator};
use serde::{Deserialize, Serialize};

/// Which robot the controller drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum BackendKind {
    /// The in-process simulator (crate `sim`).
    #[default]
    Sim,
    /// A UR3e (or the emulator) over RTDE.
    Ur3e,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// iceoryx2 instance name; see [`crate::services`].
    pub instance: String,
    pub backend: BackendKind,
    /// Task the simulator backend loads (a name under `configs/tasks/` or a path).
    pub task: String,
    /// Seed of the simulator backend (sensor noise, start poses).
    pub seed: u64,
    pub realtime: RealtimeConfig,
    pub gains: GainConfig,
    pub safety: SafetyConfig,
    pub ur3e: Ur3eConfig,
}

/// Scheduling of the 500 Hz thread. Where a setting is not permitted the daemon warns and goes on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority 1-99, or 0 for SCHED_OTHER.
    pub priority: u32,
    /// CPU to pin the control thread to, if any.
    pub cpu: Option<usize>,
    /// Lock all pages in memory (mlockall) before starting.
    pub lock_memory: bool,
    /// Control period, s (the paper's 500 Hz).
    pub period_s: f64,
}

/// Mapping of the 14 controller dimensions of the action to gains (DESIGN.md; the
/// multiplicative mapping of Beltran-Hernandez, `notes/paper-code.md`).
///
/// An action value `a` in `[-1, 1]` maps to `base * range^a`: `a = 0` gives `base`, `a = 1`
/// gives `base * range`, `a = -1` gives `base / range`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GainConfig {
    /// Base position gain K_p^p per axis (1/s) for x, y, z, rx, ry, rz.
    pub kp_pos_base: [f64; 6],
    /// Multiplicative range of K_p^p (> 1).
    pub kp_pos_range: f64,
    /// Base force gain K_p^f per axis ((m/s)/N for forces, (rad/s)/Nm for torques).
    pub kp_force_base: [f64; 6],
    /// Multiplicative range of K_p^f (> 1).
    pub kp_force_range: f64,
    /// K_i^f = ki_force_ratio * K_p^f (paper: 0.01).
    pub ki_force_ratio: f64,
    /// Clamp of the force-error integral (N s, Nm s).
    pub force_integral_limit: f64,
    /// Twist offset a_p at action +-1 (m/s x3, rad/s x3).
    pub max_action_twist: [f64; 6],
    /// K_d^p = `kd_pos_ratio * K_p^p` (the co-author's 2022 controller: 0.1). The law commands a
    /// twist (a first-order plant), so damping on the measured twist divides the effective
    /// position gain by 1 + K_d^p: 1.5x at the base gain with the ratio 0.1, 5.5x with the
    /// paper's 2 sqrt(K_p^p) (docs/controller.md, "Damping").
    pub kd_pos_ratio: f64,
    /// Use the paper's K_d^p = 2 sqrt(K_p^p) instead of `kd_pos_ratio` (the arm then trails a
    /// moving subgoal 3.6x farther and cannot follow the expert into l-a2, l-a4, usb or plug).
    pub kd_pos_paper_rule: bool,
}

/// Limits the supervisor enforces every tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Any wrench component above this is a fault (N x3, Nm x3).
    pub max_wrench: [f64; 6],
    /// Workspace box of the TCP position, base frame, m.
    pub workspace_min: [f64; 3],
    pub workspace_max: [f64; 3],
    /// Commanded twist limits (m/s, rad/s).
    pub max_linear_speed: f64,
    pub max_angular_speed: f64,
    /// Commanded acceleration limits (m/s^2, rad/s^2).
    pub max_linear_acceleration: f64,
    pub max_angular_acceleration: f64,
    /// No action for this long brings the arm to a hold, ms.
    pub stale_action_ms: f64,
    /// On a force fault, back off this far along the approach axis (m).
    pub backoff_distance: f64,
    /// Speed of the back-off motion, m/s.
    pub backoff_speed: f64,
    /// Approach axis in the tool frame (unit vector; UR: tool z points into the work). The
    /// back-off moves against it.
    pub approach_axis_tool: [f64; 3],
    /// A measured twist above `margin * max_*_speed` is a `TwistLimit` fault (the command is
    /// always saturated at the limit; this catches a robot that moves on its own).
    pub measured_speed_margin: f64,
    /// Speeds of a reset move on a robot that cannot teleport (m/s, rad/s).
    pub reset_linear_speed: f64,
    pub reset_angular_speed: f64,
}

/// UR3e over RTDE.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ur3eConfig {
    pub host: String,
    pub rtde_port: u16,
    pub script_port: u16,
    pub dashboard_port: u16,
    /// servoj lookahead time, s (UR allows 0.03-0.2).
    pub servo_lookahead_s: f64,
    /// servoj gain (UR allows 100-2000).
    pub servo_gain: f64,
    /// The script stops the arm if no new target arrives for this long, s.
    pub watchdog_s: f64,
    /// Reconnect attempts after a lost connection (0 = stay in fault).
    pub reconnect_attempts: u32,
    pub reconnect_delay_s: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            instance: crate::services::DEFAULT_INSTANCE.to_owned(),
            backend: BackendKind::Sim,
            task: "l-a1".to_owned(),
            seed: 0,
            realtime: RealtimeConfig::default(),
            gains: GainConfig::default(),
            safety: SafetyConfig::default(),
            ur3e: Ur3eConfig::default(),
        }
    }
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            priority: 80,
            cpu: None,
            lock_memory: true,
            period_s: crate::CONTROL_PERIOD_S,
        }
    }
}

impl Default for GainConfig {
    fn default() -> Self {
        // Beltran-Hernandez's m24 ranges (notes/paper-code.md), except the translational force
        // gain: 0.01 (m/s)/N turns the force loop (integrating servo target, ~1e4 N/m contact +
        // wrist stiffness, 15 ms servo lag + 4 ms dead time) into a 0-20 N limit cycle in the
        // simulator; 0.002 keeps a phase margin of about 45 deg (docs/controller.md).
        Self {
            kp_pos_base: [5.0, 5.0, 5.0, 50.0, 50.0, 100.0],
            kp_pos_range: 5.0,
            kp_force_base: [0.002, 0.002, 0.002, 0.125, 0.125, 0.125],
            kp_force_range: 2.0,
            ki_force_ratio: 0.01,
            force_integral_limit: 1.0,
            max_action_twist: [0.02, 0.02, 0.02, 0.785, 0.785, 0.785],
            kd_pos_ratio: 0.1,
            kd_pos_paper_rule: false,
        }
    }
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            max_wrench: [50.0, 50.0, 50.0, 4.0, 4.0, 4.0],
            workspace_min: [-0.6, -0.6, -0.1],
            workspace_max: [0.6, 0.6, 0.7],
            max_linear_speed: 0.25,
            max_angular_speed: std::f64::consts::FRAC_PI_2,
            max_linear_acceleration: 2.5,
            max_angular_acceleration: 10.0,
            stale_action_ms: 100.0,
            backoff_distance: 0.005,
            backoff_speed: 0.02,
            approach_axis_tool: [0.0, 0.0, 1.0],
            measured_speed_margin: 2.0,
            reset_linear_speed: 0.1,
            reset_angular_speed: 0.5,
        }
    }
}

impl Default for Ur3eConfig {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".to_owned(),
            rtde_port: 30004,
            script_port: 30003,
            dashboard_port: 29999,
            servo_lookahead_s: 0.03,
            servo_gain: 300.0,
            watchdog_s: 0.1,
            reconnect_attempts: 3,
            reconnect_delay_s: 1.0,
        }
    }
}

impl Validate for ControllerConfig {
    fn validate(&self, v: &mut Validator) {
        v.check(
            !self.instance.is_empty()
                && self
                    .instance
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_'),
            "instance",
            || {
                format!(
                    "{:?} must be non-empty ASCII letters, digits, - or _",
                    self.instance
                )
            },
        );
        v.nested("realtime", &self.realtime);
        v.nested("gains", &self.gains);
        v.nested("safety", &self.safety);
        v.nested("ur3e", &self.ur3e);
    }
}

impl Validate for RealtimeConfig {
    fn validate(&self, v: &mut Validator) {
        v.int_range("priority", self.priority.into(), 0, 99);
        v.range("period_s", self.period_s, 0.0005, 0.1);
    }
}

impl Validate for GainConfig {
    fn validate(&self, v: &mut Validator) {
        v.range_each("kp_pos_base", &self.kp_pos_base, 1e-3, 1000.0);
        v.range("kp_pos_range", self.kp_pos_range, 1.0, 100.0);
        v.range_each("kp_force_base", &self.kp_force_base, 0.0, 10.0);
        v.range("kp_force_range", self.kp_force_range, 1.0, 100.0);
        v.range("ki_force_ratio", self.ki_force_ratio, 0.0, 1.0);
        v.range(
            "force_integral_limit",
            self.force_integral_limit,
            0.0,
            1000.0,
        );
        v.range_each("max_action_twist", &self.max_action_twist, 0.0, 3.2);
        v.range("kd_pos_ratio", self.kd_pos_ratio, 0.0, 10.0);
    }
}

impl Validate for SafetyConfig {
    fn validate(&self, v: &mut Validator) {
        v.positive_each("max_wrench", &self.max_wrench);
        for i in 0..3 {
            v.check(
                self.workspace_min[i] < self.workspace_max[i],
                &format!("workspace_max[{i}]"),
                || {
                    format!(
                        "{} must be above workspace_min[{i}] = {}",
                        self.workspace_max[i], self.workspace_min[i]
                    )
                },
            );
        }
        // The UR3e's own TCP speed limit is 1 m/s; pi rad/s is beyond any insertion.
        v.range("max_linear_speed", self.max_linear_speed, 1e-4, 1.0);
        v.range(
            "max_angular_speed",
            self.max_angular_speed,
            1e-4,
            std::f64::consts::PI,
        );
        v.positive("max_linear_acceleration", self.max_linear_acceleration);
        v.positive("max_angular_acceleration", self.max_angular_acceleration);
        v.range("stale_action_ms", self.stale_action_ms, 2.0, 10_000.0);
        v.range("backoff_distance", self.backoff_distance, 0.0, 0.05);
        v.range("backoff_speed", self.backoff_speed, 1e-4, 0.25);
        let n = self
            .approach_axis_tool
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt();
        v.check((n - 1.0).abs() < 1e-3, "approach_axis_tool", || {
            format!(
                "{:?} must be a unit vector (norm {n})",
                self.approach_axis_tool
            )
        });
        v.range(
            "measured_speed_margin",
            self.measured_speed_margin,
            1.0,
            10.0,
        );
        v.range("reset_linear_speed", self.reset_linear_speed, 1e-4, 1.0);
        v.range(
            "reset_angular_speed",
            self.reset_angular_speed,
            1e-4,
            std::f64::consts::PI,
        );
    }
}

impl Validate for Ur3eConfig {
    fn validate(&self, v: &mut Validator) {
        v.check(!self.host.is_empty(), "host", || "must not be empty".into());
        v.range("servo_lookahead_s", self.servo_lookahead_s, 0.03, 0.2);
        v.range("servo_gain", self.servo_gain, 100.0, 2000.0);
        v.range("watchdog_s", self.watchdog_s, 0.004, 10.0);
        v.range("reconnect_delay_s", self.reconnect_delay_s, 0.0, 600.0);
    }
}
