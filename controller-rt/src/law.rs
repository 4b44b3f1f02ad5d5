//! The parallel position/force control law (paper section 4.4.1, DESIGN.md "Control law").
//!
//! Per tick (dt = 2 ms), with the measured TCP pose `p`, twist `pdot` and wrench `f` (all in the
//! robot base frame, wrench = what the environment applies to the tool), the subgoal `p_l`, the
//! reference wrench `f_g` and the gains of the current action:
//!
//! ```text
//! e_p = [p_l.pos - p.pos, log(q_l * conj(q))]                pose error (m, rad)
//! u_p = K_p^p e_p - K_d^p pdot,     K_d^p = 2 sqrt(K_p^p)    position PD (m/s, rad/s)
//! e_f = f - f_g                                               force error (N, Nm)
//! I   = clamp(I + e_f dt, -I_max, I_max)                      force integral (N s, Nm s)
//! u_f = K_p^f e_f + K_i^f I,        K_i^f = r K_p^f           force PI (m/s, rad/s)
//! v   = S (u_p + a_p) + (I - S) u_f                           S diagonal in [0, 1]
//! v   = clamp_norm(v_lin, v_max), clamp_norm(v_ang, w_max)    speed limits
//! v   = v_prev + clamp(v - v_prev, a_max dt)                  acceleration limits
//! x_c = x_c (+) v dt                                          servo target
//! ```
//!
//! Sign of the force error: DESIGN.md writes `e_f = f_g - f` for the force the tool applies to
//! the environment. The wrench we measure is the opposite one (environment on tool, UR's
//! `actual_TCP_force` convention), so in the measured convention the same error reads
//! `e_f = f - f_g`: moving the tool along `+axis` pushes harder on a surface in that direction and
//! makes the measured wrench along that axis more negative. With this sign the loop
//! `df/dt = -k v = -k K_p^f e_f` is stable on a surface of stiffness `k`.
//!
//! The servo target `x_c` is the law's own integrator state: it starts at the measured pose when
//! an episode (or a hold) starts and then only moves by `v dt`, so with a servo that tracks its
//! target the closed loop is `pdot = v`.
//!
//! Nothing here allocates, locks or makes a system call; every buffer is a fixed-size array.

use nalgebra::{UnitQuaternion, Vector3};
use shared::Pose;
use shared::config::{GainConfig, SafetyConfig};
use shared::messages::CONTROLLER_ACTION_DIM;

/// Physical gains of one action, per axis `x, y, z, rx, ry, rz` (base frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// K_p^p, 1/s.
    pub kp_pos: [f64; 6],
    /// K_d^p = `kd_pos_ratio * K_p^p`, or 2 sqrt(K_p^p) (the paper's choice) when configured;
    /// applied to the measured twist, dimensionless.
    pub kd_pos: [f64; 6],
    /// K_p^f, (m/s)/N for forces, (rad/s)/Nm for torques.
    pub kp_force: [f64; 6],
    /// K_i^f = ki_force_ratio K_p^f, (m/s)/(N s), (rad/s)/(Nm s).
    pub ki_force: [f64; 6],
    /// Diagonal of the selection matrix S in [0, 1]: 1 = position control, 0 = force control.
    pub selection: [f64; 6],
    /// Motion offset a_p, a twist added to the position branch (m/s x3, rad/s x3).
    pub motion: [f64; 6],
}

/// Maps the 14 controller dimensions of an action (each in [-1, 1]) to [`Gains`].
///
/// Layout (paper Table 2 without the DMP dimensions, Beltran-Hernandez's 14-action layout):
/// `[0..6]` a_p, `[6]` K_p^p, `[7]` K_p^f, `[8..14]` S.
///
/// - `a_p = a[0..6] * max_action_twist`, so `|a_p| <= max_action_twist` per axis;
/// - `K_p^p = kp_pos_base * kp_pos_range^a[6]` (one scale for all six axes), so K_p^p lies in
///   `[base / range, base * range]`; with the defaults `[1, 25]` 1/s translation,
///   `[10, 250]` / `[20, 500]` 1/s rotation;
/// - `K_p^f = kp_force_base * kp_force_range^a[7]`, defaults `[0.001, 0.004]` (m/s)/N and
///   `[0.0625, 0.25]` (rad/s)/Nm;
/// - `S_i = (a[8 + i] + 1) / 2` in `[0, 1]`.
#[derive(Debug, Clone, PartialEq)]
pub struct GainMap {
    config: GainConfig,
}

impl GainMap {
    pub fn new(config: &GainConfig) -> Self {
        Self {
            config: config.clone(),
        }
    }

    pub fn config(&self) -> &GainConfig {
        &self.config
    }

    /// The gains of `action`. Values outside [-1, 1] are clamped (the supervisor rejects such
    /// actions before they get here; clamping keeps the law bounded even if a caller skips it).
    pub fn map(&self, action: &[f64; CONTROLLER_ACTION_DIM]) -> Gains {
        let c = &self.config;
        let a = |i: usize| action[i].clamp(-1.0, 1.0);
        let kp_scale = c.kp_pos_range.powf(a(6));
        let kf_scale = c.kp_force_range.powf(a(7));
        let mut g = Gains {
            kp_pos: [0.0; 6],
            kd_pos: [0.0; 6],
            kp_force: [0.0; 6],
            ki_force: [0.0; 6],
            selection: [0.0; 6],
            motion: [0.0; 6],
        };
        for i in 0..6 {
            g.motion[i] = a(i) * c.max_action_twist[i];
            g.kp_pos[i] = c.kp_pos_base[i] * kp_scale;
            g.kd_pos[i] = if c.kd_pos_paper_rule {
                2.0 * g.kp_pos[i].sqrt()
            } else {
                c.kd_pos_ratio * g.kp_pos[i]
            };
            g.kp_force[i] = c.kp_force_base[i] * kf_scale;
            g.ki_force[i] = c.ki_force_ratio * g.kp_force[i];
            g.selection[i] = 0.5 * (a(8 + i) + 1.0);
        }
        g
    }

    /// The 14 action values for explicit physical choices (the inverse of [`GainMap::map`]):
    /// `kp_pos_scale` and `kp_force_scale` multiply the base gains, `motion` is a twist
    /// (clamped to `max_action_twist`), `selection` is S in [0, 1]. Tests and scripted policies
    /// use it to ask for "pure force control along z" without doing the log arithmetic.
    pub fn action_for(
        &self,
        motion: [f64; 6],
        kp_pos_scale: f64,
        kp_force_scale: f64,
        selection: [f64; 6],
    ) -> [f64; CONTROLLER_ACTION_DIM] {
        let c = &self.config;
        let mut a = [0.0; CONTROLLER_ACTION_DIM];
        for i in 0..6 {
            a[i] = if c.max_action_twist[i] > 0.0 {
                (motion[i] / c.max_action_twist[i]).clamp(-1.0, 1.0)
            } else {
                0.0
            };
            a[8 + i] = (2.0 * selection[i] - 1.0).clamp(-1.0, 1.0);
        }
        let log_ratio = |scale: f64, range: f64| {
            if range > 1.0 {
                (scale.ln() / range.ln()).clamp(-1.0, 1.0)
            } else {
                0.0
            }
        };
        a[6] = log_ratio(kp_pos_scale, c.kp_pos_range);
        a[7] = log_ratio(kp_force_scale, c.kp_force_range);
        a
    }
}

/// Speed and acceleration limits the law saturates its twist to (from [`SafetyConfig`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistLimits {
    /// m/s, norm of the linear part.
    pub linear_speed: f64,
    /// rad/s, norm of the angular part.
    pub angular_speed: f64,
    /// m/s^2, norm of the change of the linear part per second.
    pub linear_acceleration: f64,
    /// rad/s^2.
    pub angular_acceleration: f64,
}

impl TwistLimits {
    pub fn from_safety(s: &SafetyConfig) -> Self {
        Self {
            linear_speed: s.max_linear_speed,
            angular_speed: s.max_angular_speed,
            linear_acceleration: s.max_linear_acceleration,
            angular_acceleration: s.max_angular_acceleration,
        }
    }
}

/// Scales the 3-vector `v[off..off + 3]` down so that its norm is at most `max`. Returns true if
/// it had to.
#[inline]
pub(crate) fn clamp_norm3(v: &mut [f64; 6], off: usize, max: f64) -> bool {
    let n = (v[off] * v[off] + v[off + 1] * v[off + 1] + v[off + 2] * v[off + 2]).sqrt();
    if n > max {
        let s = if n > 0.0 { max / n } else { 0.0 };
        v[off] *= s;
        v[off + 1] *= s;
        v[off + 2] *= s;
        true
    } else {
        false
    }
}

/// What the law needs each tick.
#[derive(Debug, Clone, Copy)]
pub struct LawInput<'a> {
    /// Measured TCP pose, base frame.
    pub pose: &'a Pose,
    /// Measured TCP twist, base frame (m/s, rad/s).
    pub twist: &'a [f64; 6],
    /// Measured wrench on the tool, base frame (N, Nm).
    pub wrench: &'a [f64; 6],
    /// Subgoal p_l, base frame.
    pub subgoal: &'a Pose,
    /// Reference wrench f_g, base frame, same sign convention as `wrench`.
    pub reference_wrench: &'a [f64; 6],
    pub gains: &'a Gains,
}

/// What the law produced this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawOutput {
    /// New servo target, base frame.
    pub target: Pose,
    /// Commanded twist after limits, base frame (m/s, rad/s).
    pub twist: [f64; 6],
    /// True if a speed or acceleration limit cut the twist.
    pub saturated: bool,
}

/// The control law's state: force integral, previous twist and the servo target.
#[derive(Debug, Clone)]
pub struct ControlLaw {
    dt: f64,
    integral_limit: f64,
    limits: TwistLimits,
    integral: [f64; 6],
    last_twist: [f64; 6],
    target: Pose,
}

impl ControlLaw {
    /// `dt` is the control period in seconds.
    pub fn new(gains: &GainConfig, safety: &SafetyConfig, dt: f64) -> Self {
        Self {
            dt,
            integral_limit: gains.force_integral_limit,
            limits: TwistLimits::from_safety(safety),
            integral: [0.0; 6],
            last_twist: [0.0; 6],
            target: Pose::IDENTITY,
        }
    }

    /// Control period, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn limits(&self) -> &TwistLimits {
        &self.limits
    }

    /// Re-anchors the law at `pose` (episode start, end of a hold): the servo target becomes
    /// `pose`, the force integral and the previous twist are cleared.
    pub fn reset(&mut self, pose: &Pose) {
        self.target = *pose;
        self.integral = [0.0; 6];
        self.last_twist = [0.0; 6];
    }

    /// Moves the servo target to `pose` without touching the integral (the supervisor shortened
    /// the step that left).
    pub fn set_target(&mut self, pose: &Pose) {
        self.target = *pose;
    }

    /// The current servo target.
    pub fn target(&self) -> &Pose {
        &self.target
    }

    /// The force-error integral (N s, Nm s).
    pub fn integral(&self) -> &[f64; 6] {
        &self.integral
    }

    /// One tick of the law (see the module docs for the equations).
    pub fn step(&mut self, input: &LawInput<'_>) -> LawOutput {
        let g = input.gains;
        let e_p = input.pose.error_to(input.subgoal);
        let mut v = [0.0; 6];
        for (i, vi) in v.iter_mut().enumerate() {
            let e_f = input.wrench[i] - input.reference_wrench[i];
            self.integral[i] =
                (self.integral[i] + e_f * self.dt).clamp(-self.integral_limit, self.integral_limit);
            let u_p = g.kp_pos[i] * e_p[i] - g.kd_pos[i] * input.twist[i];
            let u_f = g.kp_force[i] * e_f + g.ki_force[i] * self.integral[i];
            let s = g.selection[i];
            *vi = s * (u_p + g.motion[i]) + (1.0 - s) * u_f;
        }
        let saturated = limit_twist(&mut v, &self.last_twist, &self.limits, self.dt);
        self.last_twist = v;
        self.target = integrate(&self.target, &v, self.dt);
        LawOutput {
            target: self.target,
            twist: v,
            saturated,
        }
    }
}

/// Applies speed, then acceleration limits to `v` given the previous twist; true if either cut.
pub(crate) fn limit_twist(v: &mut [f64; 6], prev: &[f64; 6], l: &TwistLimits, dt: f64) -> bool {
    let mut cut = clamp_norm3(v, 0, l.linear_speed);
    cut |= clamp_norm3(v, 3, l.angular_speed);
    let mut dv = [0.0; 6];
    for i in 0..6 {
        dv[i] = v[i] - prev[i];
    }
    let lin = clamp_norm3(&mut dv, 0, l.linear_acceleration * dt);
    let ang = clamp_norm3(&mut dv, 3, l.angular_acceleration * dt);
    if lin || ang {
        for i in 0..6 {
            v[i] = prev[i] + dv[i];
        }
        cut = true;
    }
    cut
}

/// `pose (+) v dt`: the allocation-free twist integration of [`Pose::integrate_twist`].
#[inline]
pub(crate) fn integrate(pose: &Pose, v: &[f64; 6], dt: f64) -> Pose {
    let dp = Vector3::new(v[0], v[1], v[2]) * dt;
    let dr = UnitQuaternion::from_scaled_axis(Vector3::new(v[3], v[4], v[5]) * dt);
    Pose::new(pose.position + dp, dr * pose.orientation)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn law() -> (ControlLaw, GainMap) {
        let gc = GainConfig::default();
        let sc = SafetyConfig::default();
        (ControlLaw::new(&gc, &sc, 0.002), GainMap::new(&gc))
    }

    #[test]
    fn kd_pos_ratio_or_the_papers_square_root_rule() {
        let config = GainConfig {
            kd_pos_ratio: 0.3,
            ..GainConfig::default()
        };
        let map = GainMap::new(&config);
        let mut a = [0.0; CONTROLLER_ACTION_DIM];
        a[6] = 0.5;
        let g = map.map(&a);
        for i in 0..6 {
            assert!((g.kd_pos[i] - 0.3 * g.kp_pos[i]).abs() < 1e-12);
        }
        let paper = GainMap::new(&GainConfig {
            kd_pos_paper_rule: true,
            ..config
        })
        .map(&a);
        assert!((paper.kd_pos[0] - 2.0 * paper.kp_pos[0].sqrt()).abs() < 1e-12);
    }

    #[test]
    fn gain_map_is_multiplicative_around_the_base() {
        let (_, map) = law();
        let c = GainConfig::default();
        let mut a = [0.0; CONTROLLER_ACTION_DIM];
        let g = map.map(&a);
        assert_eq!(g.kp_pos, c.kp_pos_base);
        assert_eq!(g.kp_force, c.kp_force_base);
        assert_eq!(g.selection, [0.5; 6]);
        a[6] = 1.0;
        a[7] = -1.0;
        a[0] = -1.0;
        a[8] = 1.0;
        a[9] = -1.0;
        let g = map.map(&a);
        assert!((g.kp_pos[0] - 25.0).abs() < 1e-12);
        assert!((g.kd_pos[0] - c.kd_pos_ratio * 25.0).abs() < 1e-12);
        assert!((g.kp_force[0] - c.kp_force_base[0] / 2.0).abs() < 1e-12);
        assert!((g.ki_force[0] - 0.01 * c.kp_force_base[0] / 2.0).abs() < 1e-15);
        assert_eq!(g.motion[0], -c.max_action_twist[0]);
        assert_eq!(g.selection[0], 1.0);
        assert_eq!(g.selection[1], 0.0);
        // action_for inverts map.
        let back = map.action_for(g.motion, 5.0, 0.5, g.selection);
        for i in 0..CONTROLLER_ACTION_DIM {
            assert!(
                (back[i] - a[i]).abs() < 1e-12,
                "{i}: {} vs {}",
                back[i],
                a[i]
            );
        }
    }

    #[test]
    fn pure_position_ignores_force_and_pure_force_ignores_pose() {
        let (mut l, map) = law();
        let pose = Pose::from_translation(0.0, 0.0, 0.3);
        let subgoal = Pose::from_translation(0.0, 0.0, 0.29);
        let wrench = [0.0, 0.0, 20.0, 0.0, 0.0, 0.0];
        let zero = [0.0; 6];
        let pos = map.map(&map.action_for(zero, 1.0, 1.0, [1.0; 6]));
        l.reset(&pose);
        let out = l.step(&LawInput {
            pose: &pose,
            twist: &zero,
            wrench: &wrench,
            subgoal: &subgoal,
            reference_wrench: &zero,
            gains: &pos,
        });
        // S = 1: v_z = K_p e_z = 5 * -0.01, rate-limited by a_max dt = 0.005 m/s in one tick.
        assert!(out.twist[2] < 0.0);
        let free = {
            let mut l2 = l.clone();
            l2.reset(&pose);
            l2.step(&LawInput {
                wrench: &zero,
                ..LawInput {
                    pose: &pose,
                    twist: &zero,
                    wrench: &zero,
                    subgoal: &subgoal,
                    reference_wrench: &zero,
                    gains: &pos,
                }
            })
        };
        assert_eq!(out.twist, free.twist, "S = 1 must not see the wrench");

        let force = map.map(&map.action_for(zero, 1.0, 1.0, [0.0; 6]));
        l.reset(&pose);
        let far = Pose::from_translation(0.3, 0.0, 0.0);
        let out = l.step(&LawInput {
            pose: &pose,
            twist: &zero,
            wrench: &wrench,
            subgoal: &far,
            reference_wrench: &[0.0, 0.0, 10.0, 0.0, 0.0, 0.0],
            gains: &force,
        });
        // S = 0: only the force error (20 - 10 N along z) acts: moves +z (away), nothing in x.
        assert!(out.twist[2] > 0.0);
        assert_eq!(out.twist[0], 0.0);
    }

    #[test]
    fn speed_and_acceleration_are_limited() {
        let (mut l, map) = law();
        let pose = Pose::from_translation(0.0, 0.0, 0.3);
        let subgoal = Pose::from_translation(0.5, 0.0, 0.3);
        let zero = [0.0; 6];
        let g = map.map(&map.action_for(zero, 5.0, 1.0, [1.0; 6]));
        l.reset(&pose);
        let mut prev = 0.0;
        for _ in 0..200 {
            let out = l.step(&LawInput {
                pose: &pose,
                twist: &zero,
                wrench: &zero,
                subgoal: &subgoal,
                reference_wrench: &zero,
                gains: &g,
            });
            let speed = out.twist[..3].iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!(speed <= 0.25 + 1e-12);
            assert!(speed - prev <= 2.5 * 0.002 + 1e-12);
            prev = speed;
        }
        assert!((prev - 0.25).abs() < 1e-9);
    }

    #[test]
    fn integral_is_clamped() {
        let (mut l, map) = law();
        let pose = Pose::from_translation(0.0, 0.0, 0.3);
        let zero = [0.0; 6];
        let g = map.map(&map.action_for(zero, 1.0, 1.0, [0.0; 6]));
        l.reset(&pose);
        for _ in 0..10_000 {
            l.step(&LawInput {
                pose: &pose,
                twist: &zero,
                wrench: &[0.0, 0.0, 30.0, 0.0, 0.0, 0.0],
                subgoal: &pose,
                reference_wrench: &zero,
                gains: &g,
            });
        }
        assert_eq!(l.integral()[2], 1.0);
    }
}
