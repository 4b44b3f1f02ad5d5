//! The orientation chart the quaternion DMP is integrated in.
//!
//! Eq. 4 evolves `q` on S^3. We integrate it exactly in the goal chart
//! `phi = 2 log(g * conj(q))` (the rotation vector from `q` to the goal, base frame) instead:
//! with `q' = 1/2 omega~ * q` (base-frame angular velocity `omega = eta / tau`) the chart obeys
//! `phi' = -J_r(phi)^-1 omega`, where `J_r` is SO(3)'s right Jacobian. That is an ODE in R^3 that
//! RK4 integrates to fourth order, and `q = exp(phi)^-1 * g` is unit norm by construction: no
//! renormalisation and no drift. The chart is valid while `|phi| < 2 pi`; a DMP stays far inside
//! it because it starts at `|phi| <= pi` and converges to 0.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use shared::pose::rotation_vector;

fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Right Jacobian of SO(3): `d exp(phi) = exp(phi) [J_r(phi) d phi]x`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = phi.norm_squared();
    let t = t2.sqrt();
    let (a, b) = if t < 1e-4 {
        (0.5 - t2 / 24.0, 1.0 / 6.0 - t2 / 120.0)
    } else {
        ((1.0 - t.cos()) / t2, (t - t.sin()) / (t2 * t))
    };
    let h = hat(phi);
    Matrix3::identity() - h * a + h * h * b
}

/// Inverse of [`right_jacobian`], in closed form.
pub fn right_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = phi.norm_squared();
    let t = t2.sqrt();
    let c = if t < 1e-4 {
        1.0 / 12.0 + t2 / 720.0
    } else {
        1.0 / t2 - (1.0 + t.cos()) / (2.0 * t * t.sin())
    };
    let h = hat(phi);
    Matrix3::identity() + h * 0.5 + h * h * c
}

/// `right_jacobian_inverse(phi) * v` with two cross products instead of a matrix (the RK4
/// derivative calls this four times per step).
pub fn right_jacobian_inverse_times(phi: &Vector3<f64>, v: &Vector3<f64>) -> Vector3<f64> {
    let t2 = phi.norm_squared();
    let t = t2.sqrt();
    let c = if t < 1e-4 {
        1.0 / 12.0 + t2 / 720.0
    } else {
        1.0 / t2 - (1.0 + t.cos()) / (2.0 * t * t.sin())
    };
    let pv = phi.cross(v);
    v + pv * 0.5 + phi.cross(&pv) * c
}

/// Chart coordinates of `q` for goal `g`: `2 log(g * conj(q))`, angle in `[0, pi]`.
pub fn to_chart(q: &UnitQuaternion<f64>, goal: &UnitQuaternion<f64>) -> Vector3<f64> {
    rotation_vector(&(goal * q.inverse()))
}

/// The orientation at chart coordinates `phi` for goal `g`: `exp(phi)^-1 * g`.
pub fn from_chart(phi: &Vector3<f64>, goal: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*phi).inverse() * goal
}

/// Makes a sequence of chart coordinates continuous: where the shortest rotation vector jumps
/// (the relative rotation passes through pi), the equivalent vector `phi (1 - 2 pi / |phi|)` that
/// is closest to the previous sample is used.
pub fn unwrap(phis: &mut [Vector3<f64>]) {
    for i in 1..phis.len() {
        let prev = phis[i - 1];
        let cur = phis[i];
        let n = cur.norm();
        if n > 1e-9 {
            let alt = cur * (1.0 - 2.0 * std::f64::consts::PI / n);
            if (alt - prev).norm() < (cur - prev).norm() {
                phis[i] = alt;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobian_inverse_is_inverse() {
        for phi in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1e-6, -2e-6, 3e-6),
            Vector3::new(0.3, -0.2, 0.9),
            Vector3::new(2.5, 1.0, -0.5),
        ] {
            let p = right_jacobian(&phi) * right_jacobian_inverse(&phi);
            assert!((p - Matrix3::identity()).norm() < 1e-9, "{phi:?}");
            let v = Vector3::new(0.3, -1.0, 0.7);
            let d = right_jacobian_inverse(&phi) * v - right_jacobian_inverse_times(&phi, &v);
            assert!(d.norm() < 1e-12);
        }
    }

    #[test]
    fn chart_ode_matches_quaternion_kinematics() {
        // Rotate with a constant base-frame angular velocity for 1 s: exact answer exp(w) * q0.
        let g = UnitQuaternion::from_euler_angles(0.3, -0.4, 1.0);
        let q0 = UnitQuaternion::from_euler_angles(-0.5, 0.2, 0.1);
        let w = Vector3::new(0.4, -0.7, 0.2);
        let mut phi = to_chart(&q0, &g);
        let f = |phi: &Vector3<f64>| -(right_jacobian_inverse(phi) * w);
        let n = 100;
        let h = 1.0 / n as f64;
        for _ in 0..n {
            let k1 = f(&phi);
            let k2 = f(&(phi + k1 * (h / 2.0)));
            let k3 = f(&(phi + k2 * (h / 2.0)));
            let k4 = f(&(phi + k3 * h));
            phi += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
        let exact = UnitQuaternion::from_scaled_axis(w) * q0;
        assert!(from_chart(&phi, &g).angle_to(&exact) < 1e-9);
    }

    #[test]
    fn chart_round_trip() {
        let g = UnitQuaternion::from_euler_angles(3.0, 0.1, -0.2);
        let q = UnitQuaternion::from_euler_angles(0.2, 0.3, 0.4);
        assert!(from_chart(&to_chart(&q, &g), &g).angle_to(&q) < 1e-12);
    }
}
