//! Poses in the robot base frame: position in metres and a unit quaternion.
//!
//! Conventions:
//! - quaternion component order in arrays is `[x, y, z, w]`;
//! - a 7-array pose is `[x, y, z, qx, qy, qz, qw]`;
//! - a UR pose is `[x, y, z, rx, ry, rz]` with a rotation vector (axis times angle, angle in
//!   `[0, pi]`), as RTDE's `actual_TCP_pose` and URScript's `p[...]`.
//!
//! Quaternion input that is not unit length is normalised when its norm is within
//! [`QUATERNION_NORM_TOLERANCE`] of one (what rounding in a CSV file or a float32 pipeline gives) and
//! rejected otherwise, as are zero, NaN and infinite components: a grossly wrong quaternion means a
//! wrong column or unit, and silently normalising it would hide that.

use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
use std::fmt;

/// How far from one a quaternion's norm may be before it is rejected instead of normalised.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Why a pose could not be built from raw numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("pose component {index} is not finite ({value})")]
    NotFinite { index: usize, value: f64 },
    #[error("quaternion norm {norm} is not within {QUATERNION_NORM_TOLERANCE} of 1")]
    NotUnitQuaternion { norm: f64 },
}

/// A rigid transform / end-effector pose: `p_world = orientation * p_local + position`.
#[derive(Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position, m.
    pub position: Vector3<f64>,
    /// Orientation as a unit quaternion.
    pub orientation: UnitQuaternion<f64>,
}

impl fmt::Debug for Pose {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let rv = self.to_ur();
        write!(
            f,
            "Pose(p=[{:.6}, {:.6}, {:.6}] m, rv=[{:.6}, {:.6}, {:.6}] rad)",
            rv[0], rv[1], rv[2], rv[3], rv[4], rv[5]
        )
    }
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

fn check_finite(values: &[f64]) -> Result<(), PoseError> {
    match values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        Some((index, &value)) => Err(PoseError::NotFinite { index, value }),
        None => Ok(()),
    }
}

impl Pose {
    /// The identity pose (origin, no rotation).
    pub const IDENTITY: Pose = Pose {
        position: Vector3::new(0.0, 0.0, 0.0),
        orientation: UnitQuaternion::new_unchecked(Quaternion::new(1.0, 0.0, 0.0, 0.0)),
    };

    pub fn new(position: Vector3<f64>, orientation: UnitQuaternion<f64>) -> Self {
        Self {
            position,
            orientation,
        }
    }

    /// A pure translation.
    pub fn from_translation(x: f64, y: f64, z: f64) -> Self {
        Self::new(Vector3::new(x, y, z), UnitQuaternion::identity())
    }

    /// From a UR pose `[x, y, z, rx, ry, rz]` (m, rotation vector in rad).
    pub fn from_ur(ur: [f64; 6]) -> Result<Self, PoseError> {
        check_finite(&ur)?;
        Ok(Self::new(
            Vector3::new(ur[0], ur[1], ur[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(ur[3], ur[4], ur[5])),
        ))
    }

    /// To a UR pose `[x, y, z, rx, ry, rz]`; the rotation angle is in `[0, pi]`.
    pub fn to_ur(&self) -> [f64; 6] {
        let rv = rotation_vector(&self.orientation);
        [
            self.position.x,
            self.position.y,
            self.position.z,
            rv.x,
            rv.y,
            rv.z,
        ]
    }

    /// From `[x, y, z, qx, qy, qz, qw]`. See the module docs for how non-unit quaternions are
    /// treated.
    pub fn from_array(a: [f64; 7]) -> Result<Self, PoseError> {
        check_finite(&a)?;
        let q = Quaternion::new(a[6], a[3], a[4], a[5]);
        let norm = q.norm();
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(PoseError::NotUnitQuaternion { norm });
        }
        Ok(Self::new(
            Vector3::new(a[0], a[1], a[2]),
            UnitQuaternion::from_quaternion(q),
        ))
    }

    /// To `[x, y, z, qx, qy, qz, qw]`.
    pub fn to_array(&self) -> [f64; 7] {
        let q = self.orientation.quaternion();
        [
            self.position.x,
            self.position.y,
            self.position.z,
            q.i,
            q.j,
            q.k,
            q.w,
        ]
    }

    /// Composition `self * other`: `other` expressed in `self`'s frame, mapped to the world.
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::new(
            self.position + self.orientation * other.position,
            self.orientation * other.orientation,
        )
    }

    /// The inverse transform, so that `p.compose(&p.inverse())` is the identity.
    pub fn inverse(&self) -> Pose {
        let inv = self.orientation.inverse();
        Pose::new(-(inv * self.position), inv)
    }

    /// Maps a point from this pose's local frame into the world frame.
    pub fn transform_point(&self, local: &Vector3<f64>) -> Vector3<f64> {
        self.position + self.orientation * local
    }

    /// Error from `self` (current) to `target`, as the control law uses it (DESIGN.md):
    /// `[target.p - self.p, log(target.q * conj(self.q))]`, both in the base frame. The rotation
    /// part is the shortest rotation vector (angle in `[0, pi]`) that turns `self` into `target`.
    pub fn error_to(&self, target: &Pose) -> [f64; 6] {
        let dp = target.position - self.position;
        let dr = rotation_vector(&(target.orientation * self.orientation.inverse()));
        [dp.x, dp.y, dp.z, dr.x, dr.y, dr.z]
    }

    /// Applies a base-frame twist `[v, w]` for `dt` seconds: the position moves by `v dt`, the
    /// orientation is pre-multiplied by `exp(w dt)` (the inverse of [`Pose::error_to`]).
    pub fn integrate_twist(&self, twist: &[f64; 6], dt: f64) -> Pose {
        let dp = Vector3::new(twist[0], twist[1], twist[2]) * dt;
        let dr = UnitQuaternion::from_scaled_axis(Vector3::new(twist[3], twist[4], twist[5]) * dt);
        Pose::new(self.position + dp, dr * self.orientation)
    }

    /// Interpolation: linear in position, spherical (shortest arc) in orientation; `t = 0` gives
    /// `self`, `t = 1` gives `other`.
    pub fn interpolate(&self, other: &Pose, t: f64) -> Pose {
        let position = self.position.lerp(&other.position, t);
        let orientation = self
            .orientation
            .try_slerp(&other.orientation, t, 1e-12)
            .unwrap_or_else(|| {
                // The two orientations are opposite: any great circle is a shortest arc, rotate
                // through the relative rotation's own axis.
                let rel = other.orientation * self.orientation.inverse();
                UnitQuaternion::from_scaled_axis(rotation_vector(&rel) * t) * self.orientation
            });
        Pose::new(position, orientation)
    }

    /// Euclidean distance between the two positions, m.
    pub fn distance(&self, other: &Pose) -> f64 {
        (other.position - self.position).norm()
    }

    /// Angle of the rotation between the two orientations, rad, in `[0, pi]`.
    pub fn angle_to(&self, other: &Pose) -> f64 {
        self.orientation.angle_to(&other.orientation)
    }
}

/// Log map of a unit quaternion: the rotation vector (axis times angle) with angle in `[0, pi]`.
///
/// nalgebra's `ln()` returns half the angle; `scaled_axis()` is the log map, but the sign of `q`
/// must be fixed first so that the shortest rotation is returned.
pub fn rotation_vector(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let q = if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        *q
    };
    q.scaled_axis()
}

impl From<Translation3<f64>> for Pose {
    fn from(t: Translation3<f64>) -> Self {
        Pose::new(t.vector, UnitQuaternion::identity())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn rotvec() -> impl Strategy<Value = Vector3<f64>> {
        // Axis uniformly on the sphere via a normalised Gaussian-ish cube sample, angle up to pi
        // (inclusive of the near-pi band where rv and -rv describe the same rotation).
        (
            -1.0f64..1.0,
            -1.0f64..1.0,
            -1.0f64..1.0,
            prop_oneof![0.0f64..PI, (PI - 1e-6)..PI, Just(PI)],
        )
            .prop_filter("axis must not be zero", |(x, y, z, _)| {
                x * x + y * y + z * z > 1e-6
            })
            .prop_map(|(x, y, z, angle)| Vector3::new(x, y, z).normalize() * angle)
    }

    fn pose() -> impl Strategy<Value = Pose> {
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0, rotvec()).prop_map(|(x, y, z, rv)| {
            Pose::new(Vector3::new(x, y, z), UnitQuaternion::from_scaled_axis(rv))
        })
    }

    fn same_rotation(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> bool {
        a.angle_to(b) < 1e-9
    }

    proptest! {
        #[test]
        fn ur_round_trip(p in pose()) {
            let ur = p.to_ur();
            let back = Pose::from_ur(ur).unwrap();
            prop_assert!((back.position - p.position).norm() < 1e-12);
            prop_assert!(same_rotation(&back.orientation, &p.orientation));
            let angle = Vector3::new(ur[3], ur[4], ur[5]).norm();
            prop_assert!(angle <= PI + 1e-12, "rotation vector angle {angle} > pi");
        }

        #[test]
        fn rotvec_to_quaternion_round_trip_keeps_vector_below_pi(rv in rotvec()) {
            prop_assume!(rv.norm() < PI - 1e-6);
            let p = Pose::from_ur([0.0, 0.0, 0.0, rv.x, rv.y, rv.z]).unwrap();
            let ur = p.to_ur();
            prop_assert!((Vector3::new(ur[3], ur[4], ur[5]) - rv).norm() < 1e-9);
        }

        #[test]
        fn array_round_trip(p in pose()) {
            let back = Pose::from_array(p.to_array()).unwrap();
            prop_assert!((back.position - p.position).norm() < 1e-15);
            prop_assert!(same_rotation(&back.orientation, &p.orientation));
        }

        #[test]
        fn error_with_itself_is_zero(p in pose()) {
            let e = p.error_to(&p);
            prop_assert!(e.iter().all(|v| v.abs() < 1e-12), "{e:?}");
        }

        #[test]
        fn composition_with_inverse_is_identity(p in pose()) {
            for id in [p.compose(&p.inverse()), p.inverse().compose(&p)] {
                prop_assert!(id.position.norm() < 1e-12);
                prop_assert!(id.orientation.angle() < 1e-7);
            }
        }

        #[test]
        fn error_rotation_norm_is_angle_between(a in pose(), b in pose()) {
            let e = a.error_to(&b);
            let norm = Vector3::new(e[3], e[4], e[5]).norm();
            prop_assert!((norm - a.angle_to(&b)).abs() < 1e-7, "{norm} vs {}", a.angle_to(&b));
            prop_assert!(norm <= PI + 1e-12);
        }

        #[test]
        fn integrating_the_error_reaches_the_target(a in pose(), b in pose()) {
            let e = a.error_to(&b);
            let reached = a.integrate_twist(&e, 1.0);
            prop_assert!((reached.position - b.position).norm() < 1e-12);
            prop_assert!(reached.angle_to(&b) < 1e-6);
        }

        #[test]
        fn interpolation_ends(a in pose(), b in pose(), t in 0.0f64..1.0) {
            prop_assert!(a.interpolate(&b, 0.0).angle_to(&a) < 1e-7);
            prop_assert!(a.interpolate(&b, 1.0).angle_to(&b) < 1e-7);
            let mid = a.interpolate(&b, t);
            // The orientation moves monotonically along the shortest arc.
            let total = a.angle_to(&b);
            prop_assert!((a.angle_to(&mid) - t * total).abs() < 1e-6);
        }

        #[test]
        fn slightly_non_unit_quaternions_are_normalised(p in pose(), scale in 0.9995f64..1.0005) {
            let mut a = p.to_array();
            for v in &mut a[3..] { *v *= scale; }
            let back = Pose::from_array(a).unwrap();
            prop_assert!((back.orientation.norm() - 1.0).abs() < 1e-12);
            prop_assert!(same_rotation(&back.orientation, &p.orientation));
        }
    }

    #[test]
    fn grossly_non_unit_quaternions_are_rejected() {
        let err = Pose::from_array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0]).unwrap_err();
        assert!(matches!(err, PoseError::NotUnitQuaternion { norm } if norm == 2.0));
        assert!(Pose::from_array([0.0; 7]).is_err());
    }

    #[test]
    fn non_finite_input_is_rejected_with_its_index() {
        let err = Pose::from_ur([0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]).unwrap_err();
        assert!(matches!(err, PoseError::NotFinite { index: 1, .. }));
        let err = Pose::from_array([0.0, 0.0, 0.0, 0.0, 0.0, f64::INFINITY, 1.0]).unwrap_err();
        assert!(matches!(err, PoseError::NotFinite { index: 5, .. }));
    }

    #[test]
    fn near_pi_error_is_shortest_rotation() {
        let a = Pose::IDENTITY;
        let b = Pose::from_ur([0.0, 0.0, 0.0, 0.0, 0.0, PI - 1e-9]).unwrap();
        let e = a.error_to(&b);
        assert!((e[5].abs() - (PI - 1e-9)).abs() < 1e-7);
        // Going past pi the other way round is shorter.
        let c = Pose::from_ur([0.0, 0.0, 0.0, 0.0, 0.0, PI + 0.1]).unwrap();
        let e = a.error_to(&c);
        assert!((e[5] + (PI - 0.1)).abs() < 1e-9, "{e:?}");
    }

    #[test]
    fn compose_matches_transform_point() {
        let a = Pose::from_ur([0.1, 0.2, 0.3, 0.0, 0.0, PI / 2.0]).unwrap();
        let b = Pose::from_translation(1.0, 0.0, 0.0);
        let c = a.compose(&b);
        assert!((c.position - Vector3::new(0.1, 1.2, 0.3)).norm() < 1e-12);
        assert!((a.transform_point(&Vector3::new(1.0, 0.0, 0.0)) - c.position).norm() < 1e-12);
    }
}
