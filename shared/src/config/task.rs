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
    /// The part the gripper holds (see [`PartGeometry`] for the frame).
    pub part: PartGeometry,
    /// The fixture: an L-shaped groove (slot plus pockets under lips).
    pub groove: GrooveGeometry,
    /// Affine map applied to part and groove alike (task A2: scaled and sheared).
    pub affine: AffineTransform,
    /// Contact and solver settings of the simulator.
    pub contact: ContactParams,
    /// UR3e servo model (how the flange follows the commanded pose).
    pub servo: ServoParams,
    /// Compliant wrist between flange and part (its spring force is the F/T reading).
    pub wrist: WristParams,
    /// Force/torque sensor model.
    pub sensor: SensorParams,
    /// Scripted expert (demonstrations).
    pub expert: ExpertParams,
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
            target_pose: [0.3446, 0.0, 0.014, std::f64::consts::PI, 0.0, 0.0],
            start: StartDistribution::default(),
            success: SuccessCriteria::default(),
            max_wrench: [50.0, 50.0, 50.0, 4.0, 4.0, 4.0],
            reference_wrench: [0.0; 6],
            episode_steps: 300,
            part: PartGeometry::default(),
            groove: GrooveGeometry::default(),
            affine: AffineTransform::default(),
            contact: ContactParams::default(),
            servo: ServoParams::default(),
            wrist: WristParams::default(),
            sensor: SensorParams::default(),
            expert: ExpertParams::default(),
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
        v.nested("part", &self.part);
        v.nested("groove", &self.groove);
        v.nested("affine", &self.affine);
        v.nested("contact", &self.contact);
        v.nested("servo", &self.servo);
        v.nested("wrist", &self.wrist);
        v.nested("sensor", &self.sensor);
        v.nested("expert", &self.expert);
        self.validate_fit(v);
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

/// Largest clearance (per side) the L class allows, m (paper section 5: at most 1 mm).
pub const MAX_CLEARANCE: f64 = 0.001;

/// The part, described in the fixture frame (see [`GrooveGeometry`]) in its seated pose, before
/// the [`AffineTransform`]: a vertical stem whose bottom rests on the groove floor and one or more
/// feet sticking out of the stem's +x face into pockets under the lips.
///
/// The part's reference point (the TCP the robot reports and is commanded with) is the centre of
/// the stem's bottom face.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PartGeometry {
    /// Stem size along x, m.
    pub stem_width: f64,
    /// Stem size along y, m.
    pub stem_thickness: f64,
    /// Stem height from the part's bottom to its top (where the gripper holds it), m.
    pub height: f64,
    /// Feet from bottom to top.
    pub feet: Vec<Foot>,
    /// Mass of the part, kg (uniform density over its boxes).
    pub mass: f64,
    /// Coulomb friction coefficient of the part's surface.
    pub friction: f64,
}

/// One foot of the part: a box on the stem's +x face.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Foot {
    /// How far the foot sticks out of the stem's +x face, m.
    pub length: f64,
    /// Size along z, m.
    pub height: f64,
    /// Size along y (centred), m.
    pub width: f64,
    /// Height of the foot's bottom above the part's bottom, m.
    pub bottom: f64,
}

/// The fixture. Fixture frame: axes parallel to the base frame, origin at `origin` (base frame),
/// which is the top edge of the lip face (the slot's +x wall), centred in y. The slot is the box
/// `x in [-slot_width, 0]`, `z in [-depth, 0]`; pocket `i` is the box `x in [0, depth_i]`,
/// `z in [-depth + bottom_i, -depth + bottom_i + height_i]`; the solid above a pocket is its lip.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GrooveGeometry {
    /// Base-frame position of the fixture frame's origin, m.
    pub origin: [f64; 3],
    /// Depth of the slot floor below the fixture's top surface, m.
    pub depth: f64,
    /// Slot size along x (left wall to lip face), m.
    pub slot_width: f64,
    /// Slot size along y, m.
    pub slot_thickness: f64,
    /// Gap between the seated stem's +x face and the lip face, m (the seated part's x placement).
    pub stem_clearance: f64,
    /// One pocket per foot, same order.
    pub pockets: Vec<Pocket>,
    /// Thickness of the fixture's walls around the groove and of its floor, m.
    pub wall: f64,
    /// Coulomb friction coefficient of the fixture's surface.
    pub friction: f64,
}

/// A pocket under a lip, on the slot's +x wall.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Pocket {
    /// How far the pocket reaches into the lip (x), m.
    pub depth: f64,
    /// Size along z, m.
    pub height: f64,
    /// Size along y (centred), m.
    pub width: f64,
    /// Height of the pocket's floor above the slot floor, m.
    pub bottom: f64,
}

/// Linear map `p' = M p` applied in the fixture frame to the part and the groove:
/// `M = [[sx, 0, shear_xz], [0, sy, 0], [0, 0, sz]]` (x shifted in proportion to z).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AffineTransform {
    pub scale: [f64; 3],
    pub shear_xz: f64,
}

/// Physics settings for tight clearances (see `docs/sim.md` for why each has its value).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ContactParams {
    /// Solver substeps per 2 ms control tick.
    pub substeps: u32,
    /// Natural frequency of the (soft) contact constraints, Hz.
    pub natural_frequency_hz: f64,
    /// Damping ratio of the contact constraints.
    pub damping_ratio: f64,
    /// Penetration the solver leaves uncorrected, m.
    pub allowed_penetration: f64,
    /// Distance at which contacts are generated before touching, m.
    pub prediction_distance: f64,
    /// Fastest speed at which the solver pushes penetrating bodies apart, m/s.
    pub max_corrective_velocity: f64,
}

/// UR3e servo model: the flange target is the command delayed by `delay_ticks`, followed with a
/// first-order lag of `time_constant_s` under speed and acceleration limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServoParams {
    pub time_constant_s: f64,
    /// Dead time in 2 ms ticks (0-16).
    pub delay_ticks: u32,
    /// m/s
    pub max_linear_speed: f64,
    /// rad/s
    pub max_angular_speed: f64,
    /// m/s^2
    pub max_linear_acceleration: f64,
    /// rad/s^2
    pub max_angular_acceleration: f64,
}

/// Compliant wrist (gripper + F/T sensor) between the flange and the part, acting at the TCP.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WristParams {
    /// N/m
    pub linear_stiffness: f64,
    /// Nm/rad
    pub angular_stiffness: f64,
    /// N s/m
    pub linear_damping: f64,
    /// Nm s/rad
    pub angular_damping: f64,
}

/// Force/torque sensor model, sampled at 500 Hz.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorParams {
    /// White noise standard deviation per force component, N.
    pub force_noise_std: f64,
    /// White noise standard deviation per torque component, Nm.
    pub torque_noise_std: f64,
    /// Random-walk bias drift per force component, N per sqrt(s).
    pub force_bias_drift: f64,
    /// Random-walk bias drift per torque component, Nm per sqrt(s).
    pub torque_bias_drift: f64,
    /// Cut-off of the first-order low-pass filter, Hz; 0 disables it.
    pub filter_cutoff_hz: f64,
    /// Contact force (true, N) above which `contact` is reported.
    pub contact_threshold: f64,
}

/// The scripted expert that produces demonstrations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExpertParams {
    /// Nominal entry tilt (toe down, about the base y axis), deg.
    pub tilt_deg: f64,
    /// Height of the approach waypoint above the fixture top, m.
    pub approach_height: f64,
    /// Cruise speed in free space, m/s.
    pub free_speed: f64,
    /// Speed inside the groove, m/s.
    pub contact_speed: f64,
    /// Angular speed of the rotate phase, rad/s.
    pub angular_speed: f64,
    /// Standard deviation of the waypoint noise in free space, m.
    pub approach_noise: f64,
    /// Standard deviation of the waypoint noise inside the groove, m.
    pub groove_noise: f64,
    /// Standard deviation of the tilt noise, deg.
    pub tilt_noise_deg: f64,
    /// Depth the command goes below the seated pose in the final push, m (presses with about
    /// `wrist.linear_stiffness * push_depth`).
    pub push_depth: f64,
}

impl Default for PartGeometry {
    fn default() -> Self {
        Self {
            stem_width: 0.010,
            stem_thickness: 0.020,
            height: 0.050,
            feet: vec![Foot::default()],
            mass: 0.05,
            friction: 0.3,
        }
    }
}

impl Default for Foot {
    fn default() -> Self {
        Self {
            length: 0.006,
            height: 0.005,
            width: 0.020,
            bottom: 0.0,
        }
    }
}

impl Default for GrooveGeometry {
    fn default() -> Self {
        Self {
            origin: [0.35, 0.0, 0.03],
            depth: 0.016,
            slot_width: 0.020,
            slot_thickness: 0.0208,
            stem_clearance: 0.0004,
            pockets: vec![Pocket::default()],
            wall: 0.010,
            friction: 0.3,
        }
    }
}

impl Default for Pocket {
    fn default() -> Self {
        Self {
            depth: 0.006,
            height: 0.0055,
            width: 0.0208,
            bottom: 0.0,
        }
    }
}

impl Default for AffineTransform {
    fn default() -> Self {
        Self {
            scale: [1.0; 3],
            shear_xz: 0.0,
        }
    }
}

impl Default for ContactParams {
    fn default() -> Self {
        Self {
            substeps: 4,
            natural_frequency_hz: 300.0,
            damping_ratio: 5.0,
            allowed_penetration: 0.00005,
            prediction_distance: 0.0002,
            max_corrective_velocity: 0.1,
        }
    }
}

impl Default for ServoParams {
    fn default() -> Self {
        Self {
            time_constant_s: 0.015,
            delay_ticks: 2,
            max_linear_speed: 0.25,
            max_angular_speed: std::f64::consts::FRAC_PI_2,
            max_linear_acceleration: 2.5,
            max_angular_acceleration: 10.0,
        }
    }
}

impl Default for WristParams {
    fn default() -> Self {
        Self {
            linear_stiffness: 50_000.0,
            angular_stiffness: 50.0,
            linear_damping: 100.0,
            angular_damping: 0.05,
        }
    }
}

impl Default for SensorParams {
    fn default() -> Self {
        Self {
            force_noise_std: 0.1,
            torque_noise_std: 0.005,
            force_bias_drift: 0.02,
            torque_bias_drift: 0.001,
            filter_cutoff_hz: 100.0,
            contact_threshold: 0.05,
        }
    }
}

impl Default for ExpertParams {
    fn default() -> Self {
        Self {
            tilt_deg: 15.0,
            approach_height: 0.015,
            free_speed: 0.05,
            contact_speed: 0.01,
            angular_speed: 0.3,
            approach_noise: 0.001,
            groove_noise: 0.0001,
            tilt_noise_deg: 1.0,
            push_depth: 0.0002,
        }
    }
}

impl AffineTransform {
    /// `M p` for a fixture-frame point.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        [
            self.scale[0] * p[0] + self.shear_xz * p[2],
            self.scale[1] * p[1],
            self.scale[2] * p[2],
        ]
    }
}

impl TaskConfig {
    /// TCP position (base frame) of the seated part as the geometry places it: the centre of the
    /// stem's bottom face, `stem_clearance` left of the lip face, on the slot floor.
    pub fn seated_position(&self) -> [f64; 3] {
        let local = [
            -self.groove.stem_clearance - self.part.stem_width / 2.0,
            0.0,
            -self.groove.depth,
        ];
        let m = self.affine.apply(local);
        let o = self.groove.origin;
        [o[0] + m[0], o[1] + m[1], o[2] + m[2]]
    }

    /// Checks that the part fits its groove with clearances in `(0, MAX_CLEARANCE]` and that
    /// `target_pose` is where the geometry seats the part.
    fn validate_fit(&self, v: &mut Validator) {
        let part = &self.part;
        let groove = &self.groove;
        let mm = |x: f64| x * 1e3;
        if part.feet.len() != groove.pockets.len() {
            v.fail(
                "groove.pockets",
                format!(
                    "{} pockets for {} feet: every foot needs its pocket",
                    groove.pockets.len(),
                    part.feet.len()
                ),
            );
            return;
        }
        // Clearances are checked after the affine map (axis scales; shear keeps them).
        let [sx, sy, sz] = self.affine.scale;
        let clearance = |v: &mut Validator, field: &str, what: &str, c: f64| {
            if c <= 0.0 {
                v.fail(
                    field,
                    format!(
                        "part is larger than the groove: {what} clearance is {:.3} mm",
                        mm(c)
                    ),
                );
            } else if c > MAX_CLEARANCE + 1e-12 {
                v.fail(
                    field,
                    format!(
                        "{what} clearance {:.3} mm is above the class limit of {} mm",
                        mm(c),
                        mm(MAX_CLEARANCE)
                    ),
                );
            }
        };
        clearance(
            v,
            "groove.slot_thickness",
            "stem side (y)",
            sy * (groove.slot_thickness - part.stem_thickness) / 2.0,
        );
        clearance(
            v,
            "groove.stem_clearance",
            "stem to lip face (x)",
            sx * groove.stem_clearance,
        );
        for (i, (foot, pocket)) in part.feet.iter().zip(&groove.pockets).enumerate() {
            let f = |name: &str| format!("groove.pockets[{i}].{name}");
            clearance(
                v,
                &f("depth"),
                &format!("foot {i} toe (x)"),
                sx * (pocket.depth - foot.length + groove.stem_clearance),
            );
            clearance(
                v,
                &f("height"),
                &format!("foot {i} height (z)"),
                sz * (pocket.height - foot.height),
            );
            clearance(
                v,
                &f("width"),
                &format!("foot {i} side (y)"),
                sy * (pocket.width - foot.width) / 2.0,
            );
            v.check(pocket.bottom <= foot.bottom + 1e-12, &f("bottom"), || {
                format!(
                    "pocket floor {:.3} mm is above foot {i}'s bottom {:.3} mm",
                    mm(pocket.bottom),
                    mm(foot.bottom)
                )
            });
            v.check(
                pocket.bottom + pocket.height >= foot.bottom + foot.height - 1e-12,
                &f("height"),
                || format!("pocket {i}'s ceiling is below foot {i}'s top"),
            );
            v.check(
                pocket.bottom + pocket.height < groove.depth,
                &f("height"),
                || format!("pocket {i} reaches the fixture top: no lip is left above it"),
            );
            v.check(
                pocket.width <= groove.slot_thickness + 1e-12,
                &f("width"),
                || "a pocket cannot be wider than the slot".into(),
            );
            v.check(
                foot.bottom + foot.height <= part.height,
                &format!("part.feet[{i}].bottom"),
                || format!("foot {i} is above the part's top"),
            );
        }
        let mut order: Vec<usize> = (0..groove.pockets.len()).collect();
        order.sort_by(|&a, &b| {
            groove.pockets[a]
                .bottom
                .total_cmp(&groove.pockets[b].bottom)
        });
        for w in order.windows(2) {
            let (lo, hi) = (&groove.pockets[w[0]], &groove.pockets[w[1]]);
            v.check(
                hi.bottom > lo.bottom + lo.height,
                &format!("groove.pockets[{}].bottom", w[1]),
                || {
                    format!(
                        "pocket {} overlaps pocket {}: lips need solid between",
                        w[1], w[0]
                    )
                },
            );
        }
        v.check(
            groove.slot_width > part.stem_width + groove.stem_clearance,
            "groove.slot_width",
            || {
                format!(
                    "slot {:.3} mm is narrower than stem + clearance {:.3} mm",
                    mm(groove.slot_width),
                    mm(part.stem_width + groove.stem_clearance)
                )
            },
        );
        v.check(part.height > groove.depth, "part.height", || {
            "the part must stick out of the groove (height > groove.depth)".into()
        });
        let seated = self.seated_position();
        let dist = (0..3)
            .map(|i| (seated[i] - self.target_pose[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        v.check(dist < 1e-4, "target_pose", || {
            format!(
                "target position must be where the geometry seats the part: [{:.6}, {:.6}, {:.6}] \
                 (it is {:.3} mm away)",
                seated[0],
                seated[1],
                seated[2],
                mm(dist)
            )
        });
    }
}

impl Validate for PartGeometry {
    fn validate(&self, v: &mut Validator) {
        v.range("stem_width", self.stem_width, 1e-4, 0.5);
        v.range("stem_thickness", self.stem_thickness, 1e-4, 0.5);
        v.range("height", self.height, 1e-4, 0.5);
        v.check(
            !self.feet.is_empty() && self.feet.len() <= 8,
            "feet",
            || format!("{} feet; 1 to 8 are supported", self.feet.len()),
        );
        for (i, foot) in self.feet.iter().enumerate() {
            v.nested(&format!("feet[{i}]"), foot);
        }
        v.range("mass", self.mass, 1e-4, 10.0);
        v.range("friction", self.friction, 0.0, 2.0);
    }
}

impl Validate for Foot {
    fn validate(&self, v: &mut Validator) {
        v.range("length", self.length, 1e-4, 0.5);
        v.range("height", self.height, 1e-4, 0.5);
        v.range("width", self.width, 1e-4, 0.5);
        v.range("bottom", self.bottom, 0.0, 0.5);
    }
}

impl Validate for GrooveGeometry {
    fn validate(&self, v: &mut Validator) {
        v.range_each("origin", &self.origin, -2.0, 2.0);
        v.range("depth", self.depth, 1e-4, 0.5);
        v.range("slot_width", self.slot_width, 1e-4, 0.5);
        v.range("slot_thickness", self.slot_thickness, 1e-4, 0.5);
        v.range("stem_clearance", self.stem_clearance, 0.0, 0.01);
        for (i, pocket) in self.pockets.iter().enumerate() {
            v.nested(&format!("pockets[{i}]"), pocket);
        }
        v.range("wall", self.wall, 1e-3, 0.5);
        v.range("friction", self.friction, 0.0, 2.0);
    }
}

impl Validate for Pocket {
    fn validate(&self, v: &mut Validator) {
        v.range("depth", self.depth, 1e-4, 0.5);
        v.range("height", self.height, 1e-4, 0.5);
        v.range("width", self.width, 1e-4, 0.5);
        v.range("bottom", self.bottom, 0.0, 0.5);
    }
}

impl Validate for AffineTransform {
    fn validate(&self, v: &mut Validator) {
        v.range_each("scale", &self.scale, 0.2, 5.0);
        v.range("shear_xz", self.shear_xz, -1.0, 1.0);
    }
}

impl Validate for ContactParams {
    fn validate(&self, v: &mut Validator) {
        v.int_range("substeps", self.substeps.into(), 1, 64);
        v.range(
            "natural_frequency_hz",
            self.natural_frequency_hz,
            1.0,
            10_000.0,
        );
        v.range("damping_ratio", self.damping_ratio, 0.0, 100.0);
        v.range("allowed_penetration", self.allowed_penetration, 0.0, 0.001);
        v.range("prediction_distance", self.prediction_distance, 0.0, 0.005);
        v.range(
            "max_corrective_velocity",
            self.max_corrective_velocity,
            1e-4,
            10.0,
        );
    }
}

impl Validate for ServoParams {
    fn validate(&self, v: &mut Validator) {
        v.range("time_constant_s", self.time_constant_s, 0.0, 1.0);
        v.int_range("delay_ticks", self.delay_ticks.into(), 0, 16);
        v.positive("max_linear_speed", self.max_linear_speed);
        v.positive("max_angular_speed", self.max_angular_speed);
        v.positive("max_linear_acceleration", self.max_linear_acceleration);
        v.positive("max_angular_acceleration", self.max_angular_acceleration);
    }
}

impl Validate for WristParams {
    fn validate(&self, v: &mut Validator) {
        v.range("linear_stiffness", self.linear_stiffness, 10.0, 1e7);
        v.range("angular_stiffness", self.angular_stiffness, 0.01, 1e5);
        v.range("linear_damping", self.linear_damping, 0.0, 1e5);
        v.range("angular_damping", self.angular_damping, 0.0, 1e3);
    }
}

impl Validate for SensorParams {
    fn validate(&self, v: &mut Validator) {
        v.range("force_noise_std", self.force_noise_std, 0.0, 10.0);
        v.range("torque_noise_std", self.torque_noise_std, 0.0, 1.0);
        v.range("force_bias_drift", self.force_bias_drift, 0.0, 10.0);
        v.range("torque_bias_drift", self.torque_bias_drift, 0.0, 1.0);
        v.range("filter_cutoff_hz", self.filter_cutoff_hz, 0.0, 250.0);
        v.range("contact_threshold", self.contact_threshold, 0.0, 100.0);
    }
}

impl Validate for ExpertParams {
    fn validate(&self, v: &mut Validator) {
        v.range("tilt_deg", self.tilt_deg, 0.0, 45.0);
        v.range("approach_height", self.approach_height, 0.001, 0.2);
        v.range("free_speed", self.free_speed, 1e-3, 0.25);
        v.range("contact_speed", self.contact_speed, 1e-4, 0.1);
        v.range("angular_speed", self.angular_speed, 0.01, 1.5);
        v.range("approach_noise", self.approach_noise, 0.0, 0.01);
        v.range("groove_noise", self.groove_noise, 0.0, 0.001);
        v.range("tilt_noise_deg", self.tilt_noise_deg, 0.0, 10.0);
        v.range("push_depth", self.push_depth, 0.0, 0.005);
    }
}
