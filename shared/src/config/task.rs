//! A task instance: target, start-pose distribution, limits, reference force and the geometry
//! the simulator builds (`configs/tasks/<name>.toml`).

use super::{Validate, Validator};
use serde::{Deserialize, Serialize};

/// The task classes of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TaskClass {
    /// L-shaped part into an L-shaped groove (section 5.2).
    #[default]
    L,
    /// USB plug into a socket behind an obstacle (section 5.3.2).
    Usb,
    /// Power plug into a socket behind an obstacle (section 5.3.2).
    Plug,
}

/// One task instance, as `configs/tasks/<name>.toml` describes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TaskConfig {
    /// Short name, e.g. `l-a2`; must match the file name.
    pub name: String,
    pub class: TaskClass,
    pub description: String,
    /// Task whose demonstrations this task is learned from (`l-a1` for the L class).
    pub base_task: Option<String>,
    /// TCP pose when the part is seated, base frame: `[x, y, z, rx, ry, rz]` (m, rotation vector).
    pub target_pose: [f64; 6],
    pub start: StartDistribution,
    pub success: SuccessCriteria,
    /// Any wrench component above this ends the episode as a collision (N x3, Nm x3).
    pub max_wrench: [f64; 6],
    /// Reference wrench f_g of the insertion, base frame (N x3, Nm x3).
    pub reference_wrench: [f64; 6],
    /// RL steps (20 Hz) before an episode is truncated.
    pub episode_steps: u32,
    /// Geometry and contact parameters, interpreted and validated by the `sim` crate.
    pub geometry: toml::Table,
}

/// Where episodes start, relative to the target (paper Table 1: 15-45 mm, 10-30 deg pitch).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StartDistribution {
    /// Distance of the start position from the target, m.
    pub distance_min: f64,
    pub distance_max: f64,
    /// Pitch of the start orientation relative to the target, deg.
    pub pitch_min_deg: f64,
    pub pitch_max_deg: f64,
    /// Direction (unit vector, base frame) away from the target along which starts are placed;
    /// starts are spread in a cone of `cone_half_angle_deg` around it.
    pub approach_direction: [f64; 3],
    pub cone_half_angle_deg: f64,
}

/// When a task counts as solved (DESIGN.md: 2 mm and 2 deg, part seated).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SuccessCriteria {
    /// m
    pub position_tolerance: f64,
    /// deg
    pub orientation_tolerance_deg: f64,
}

impl Default for TaskConfig {
    fn default() -> Self {
        Self {
            name: String::new(),
            class: TaskClass::L,
            description: String::new(),
            base_task: None,
            target_pose: [0.0, 0.0, 0.0, std::f64::consts::PI, 0.0, 0.0],
            start: StartDistribution::default(),
            success: SuccessCriteria::default(),
            max_wrench: [50.0, 50.0, 50.0, 4.0, 4.0, 4.0],
            reference_wrench: [0.0; 6],
            episode_steps: 300,
            geometry: toml::Table::new(),
        }
    }
}

impl Default for StartDistribution {
    fn default() -> Self {
        Self {
            distance_min: 0.015,
            distance_max: 0.045,
            pitch_min_deg: 10.0,
            pitch_max_deg: 30.0,
            approach_direction: [0.0, 0.0, 1.0],
            cone_half_angle_deg: 30.0,
        }
    }
}

impl Default for SuccessCriteria {
    fn default() -> Self {
        Self {
            position_tolerance: 0.002,
            orientation_tolerance_deg: 2.0,
        }
    }
}

impl Validate for TaskConfig {
    fn validate(&self, v: &mut Validator) {
        v.check(!self.name.is_empty(), "name", || "must not be empty".into());
        v.range_each("target_pose", &self.target_pose, -10.0, 10.0);
        v.nested("start", &self.start);
        v.nested("success", &self.success);
        v.positive_each("max_wrench", &self.max_wrench);
        for i in 0..6 {
            v.check(
                self.reference_wrench[i].abs() < self.max_wrench[i],
                &format!("reference_wrench[{i}]"),
                || {
                    format!(
                        "|{}| must be below max_wrench[{i}] = {}",
                        self.reference_wrench[i], self.max_wrench[i]
                    )
                },
            );
        }
        v.int_range("episode_steps", self.episode_steps.into(), 1, 100_000);
    }
}

impl Validate for StartDistribution {
    fn validate(&self, v: &mut Validator) {
        v.range("distance_min", self.distance_min, 0.0, 1.0);
        v.range("distance_max", self.distance_max, self.distance_min, 1.0);
        v.range("pitch_min_deg", self.pitch_min_deg, 0.0, 90.0);
        v.range(
            "pitch_max_deg",
            self.pitch_max_deg,
            self.pitch_min_deg,
            90.0,
        );
        v.range("cone_half_angle_deg", self.cone_half_angle_deg, 0.0, 90.0);
        let n = self
            .approach_direction
            .iter()
            .map(|x| x * x)
            .sum::<f64>()
            .sqrt();
        v.check((n - 1.0).abs() < 1e-3, "approach_direction", || {
            format!("must be a unit vector (norm is {n})")
        });
    }
}

impl Validate for SuccessCriteria {
    fn validate(&self, v: &mut Validator) {
        v.range("position_tolerance", self.position_tolerance, 1e-5, 0.05);
        v.range(
            "orientation_tolerance_deg",
            self.orientation_tolerance_deg,
            0.01,
            45.0,
        );
    }
}
