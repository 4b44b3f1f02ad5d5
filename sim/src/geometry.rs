//! Task geometry: the part's boxes in the TCP frame and the fixture's boxes in the fixture frame,
//! built from a [`TaskConfig`] (see `shared::config::GrooveGeometry` for the frames).
//!
//! Every piece is an axis-aligned box in the fixture frame mapped through the task's affine
//! transform, so a piece is a parallelepiped given by its 8 corners. Without shear it stays a box
//! and becomes a rapier cuboid (box-box contacts are the fastest and most robust); with shear it
//! becomes a convex hull.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose as RPose, Rotation, Vector as RVec};
use rapier3d::prelude::SharedShape;
use shared::Pose;
use shared::config::TaskConfig;

/// A convex piece: an (affinely mapped) box.
#[derive(Clone, Debug)]
pub struct Piece {
    /// The 8 corners, in the piece's frame (fixture frame for the fixture, TCP frame for the part).
    pub corners: [Vector3<f64>; 8],
}

impl Piece {
    fn from_box(min: [f64; 3], max: [f64; 3]) -> Piece {
        let mut corners = [Vector3::zeros(); 8];
        for (i, c) in corners.iter_mut().enumerate() {
            *c = Vector3::new(
                if i & 1 == 0 { min[0] } else { max[0] },
                if i & 2 == 0 { min[1] } else { max[1] },
                if i & 4 == 0 { min[2] } else { max[2] },
            );
        }
        Piece { corners }
    }

    fn mapped(&self, f: impl Fn(&Vector3<f64>) -> Vector3<f64>) -> Piece {
        Piece {
            corners: self.corners.map(|c| f(&c)),
        }
    }

    /// Volume of the parallelepiped, m^3.
    pub fn volume(&self) -> f64 {
        let o = self.corners[0];
        Matrix3::from_columns(&[
            self.corners[1] - o,
            self.corners[2] - o,
            self.corners[4] - o,
        ])
        .determinant()
        .abs()
    }

    pub fn center(&self) -> Vector3<f64> {
        self.corners.iter().sum::<Vector3<f64>>() / 8.0
    }

    /// A rapier shape and its pose in the piece's frame: a cuboid when the edges are orthogonal,
    /// a convex hull otherwise.
    pub fn shape(&self) -> (RPose, SharedShape) {
        let o = self.corners[0];
        let edges = [
            self.corners[1] - o,
            self.corners[2] - o,
            self.corners[4] - o,
        ];
        let c = self.center();
        let orthogonal = (0..3).all(|i| {
            let j = (i + 1) % 3;
            edges[i].dot(&edges[j]).abs() < 1e-12 * edges[i].norm() * edges[j].norm() + 1e-18
        });
        if orthogonal {
            let rot = Matrix3::from_columns(&[
                edges[0].normalize(),
                edges[1].normalize(),
                edges[2].normalize(),
            ]);
            let q = UnitQuaternion::from_matrix(&rot);
            let pose = RPose::from_parts(to_rvec(&c), to_rquat(&q));
            let shape = SharedShape::cuboid(
                edges[0].norm() / 2.0,
                edges[1].norm() / 2.0,
                edges[2].norm() / 2.0,
            );
            (pose, shape)
        } else {
            let points: Vec<RVec> = self.corners.iter().map(|p| to_rvec(&(p - c))).collect();
            let shape = SharedShape::convex_hull(&points)
                .unwrap_or_else(|| SharedShape::cuboid(1e-4, 1e-4, 1e-4));
            (RPose::from_parts(to_rvec(&c), Rotation::IDENTITY), shape)
        }
    }
}

/// The geometry of one task, ready to build the scene and to plan with.
#[derive(Clone, Debug)]
pub struct TaskGeometry {
    /// Base-frame position of the fixture frame (axes parallel to the base frame).
    pub fixture_origin: Vector3<f64>,
    /// Linear part of the affine transform (fixture frame).
    pub affine: Matrix3<f64>,
    /// Fixture pieces, fixture frame.
    pub fixture: Vec<Piece>,
    /// Part pieces, TCP frame.
    pub part: Vec<Piece>,
    /// Seated TCP pose, base frame.
    pub seated: Pose,
    /// Toe centre of each foot (TCP frame) and the pocket box it must be in when seated
    /// (fixture frame before the affine map: min, max).
    pub toes: Vec<(Vector3<f64>, [f64; 3], [f64; 3])>,
    /// Total volume of the part, m^3.
    pub part_volume: f64,
    /// Centre of mass of the part in the TCP frame (uniform density), m.
    pub part_com: Vector3<f64>,
    /// Rapier shapes of the part pieces and their poses in the TCP frame.
    pub part_shapes: Vec<(RPose, SharedShape)>,
    /// Rapier shapes of the fixture pieces and their poses in the fixture frame.
    pub fixture_shapes: Vec<(RPose, SharedShape)>,
}

impl TaskGeometry {
    pub fn new(task: &TaskConfig) -> anyhow::Result<TaskGeometry> {
        let p = &task.part;
        let g = &task.groove;
        anyhow::ensure!(
            p.feet.len() == g.pockets.len(),
            "task {}: {} feet but {} pockets",
            task.name,
            p.feet.len(),
            g.pockets.len()
        );
        let positive = [
            p.stem_width,
            p.stem_thickness,
            p.height,
            g.depth,
            g.slot_width,
            g.slot_thickness,
            g.wall,
        ];
        anyhow::ensure!(
            positive.iter().all(|v| v.is_finite() && *v > 0.0),
            "task {}: part and groove sizes must be positive",
            task.name
        );
        let a = &task.affine;
        let m = Matrix3::new(
            a.scale[0], 0.0, a.shear_xz, 0.0, a.scale[1], 0.0, 0.0, 0.0, a.scale[2],
        );
        anyhow::ensure!(
            m.determinant().abs() > 1e-9,
            "task {}: affine map is singular",
            task.name
        );
        let s = g.stem_clearance;
        let d = g.depth;

        // Part, fixture frame, seated, before the affine map.
        let x_face = -s;
        let mut part = vec![Piece::from_box(
            [x_face - p.stem_width, -p.stem_thickness / 2.0, -d],
            [x_face, p.stem_thickness / 2.0, -d + p.height],
        )];
        let mut toes = Vec::new();
        for (foot, pocket) in p.feet.iter().zip(&g.pockets) {
            anyhow::ensure!(
                foot.length > 0.0 && foot.height > 0.0 && foot.width > 0.0,
                "task {}: foot sizes must be positive",
                task.name
            );
            let z0 = -d + foot.bottom;
            part.push(Piece::from_box(
                [x_face, -foot.width / 2.0, z0],
                [x_face + foot.length, foot.width / 2.0, z0 + foot.height],
            ));
            let toe = Vector3::new(x_face + foot.length * 0.75, 0.0, z0 + foot.height / 2.0);
            let pz = -d + pocket.bottom;
            toes.push((
                toe,
                [0.0, -pocket.width / 2.0, pz],
                [pocket.depth, pocket.width / 2.0, pz + pocket.height],
            ));
        }

        // Fixture, fixture frame, before the affine map.
        let ym = g.slot_thickness / 2.0 + g.wall;
        let x_right = g.pockets.iter().map(|q| q.depth).fold(0.0, f64::max) + g.wall;
        let x_left = -g.slot_width - g.wall;
        let mut fixture = vec![
            // Floor.
            Piece::from_box([x_left, -ym, -d - g.wall], [x_right, ym, -d]),
            // Left wall.
            Piece::from_box([x_left, -ym, -d], [-g.slot_width, ym, 0.0]),
        ];
        // Side walls of the slot.
        for sign in [-1.0, 1.0] {
            let (y0, y1) = if sign > 0.0 {
                (g.slot_thickness / 2.0, ym)
            } else {
                (-ym, -g.slot_thickness / 2.0)
            };
            fixture.push(Piece::from_box([-g.slot_width, y0, -d], [0.0, y1, 0.0]));
        }
        // The block right of the lip face, in z bands: solid between pockets, pocket bands
        // with the solid around each pocket.
        let mut pockets: Vec<_> = g.pockets.iter().collect();
        pockets.sort_by(|a, b| a.bottom.total_cmp(&b.bottom));
        let mut z = -d;
        for q in pockets {
            let zb = -d + q.bottom;
            let zt = zb + q.height;
            anyhow::ensure!(
                zb >= z - 1e-12 && zt < 0.0,
                "task {}: pockets overlap or reach the top",
                task.name
            );
            if zb > z + 1e-9 {
                fixture.push(Piece::from_box([0.0, -ym, z], [x_right, ym, zb]));
            }
            fixture.push(Piece::from_box([q.depth, -ym, zb], [x_right, ym, zt]));
            fixture.push(Piece::from_box([0.0, q.width / 2.0, zb], [q.depth, ym, zt]));
            fixture.push(Piece::from_box(
                [0.0, -ym, zb],
                [q.depth, -q.width / 2.0, zt],
            ));
            z = zt;
        }
        fixture.push(Piece::from_box([0.0, -ym, z], [x_right, ym, 0.0]));

        let fixture: Vec<Piece> = fixture.iter().map(|pc| pc.mapped(|c| m * c)).collect();
        let origin = Vector3::from(g.origin);
        let seated_local = m * Vector3::new(x_face - p.stem_width / 2.0, 0.0, -d);
        let target = Pose::from_ur(task.target_pose)?;
        let seated = Pose::new(origin + seated_local, target.orientation);
        // Part pieces: fixture frame -> TCP frame.
        let inv = seated.orientation.inverse();
        let to_tcp = |c: &Vector3<f64>| inv * (m * c - seated_local);
        let part: Vec<Piece> = part.iter().map(|pc| pc.mapped(to_tcp)).collect();
        let toes = toes
            .into_iter()
            .map(|(t, lo, hi)| (to_tcp(&t), lo, hi))
            .collect();
        let part_volume: f64 = part.iter().map(Piece::volume).sum();
        let part_com = part
            .iter()
            .map(|pc| pc.center() * pc.volume())
            .sum::<Vector3<f64>>()
            / part_volume;
        let part_shapes = part.iter().map(Piece::shape).collect();
        let fixture_shapes = fixture.iter().map(Piece::shape).collect();
        Ok(TaskGeometry {
            part_shapes,
            fixture_shapes,
            fixture_origin: origin,
            affine: m,
            fixture,
            part,
            seated,
            toes,
            part_volume,
            part_com,
        })
    }

    /// Base-frame pose -> fixture-frame pose.
    pub fn to_fixture(&self, p: &Pose) -> Pose {
        Pose::new(p.position - self.fixture_origin, p.orientation)
    }

    /// Fixture-frame pose -> base-frame pose.
    pub fn to_base(&self, p: &Pose) -> Pose {
        Pose::new(p.position + self.fixture_origin, p.orientation)
    }

    /// Whether every toe of the part at `tcp` (base frame) is inside its pocket.
    pub fn toes_in_pockets(&self, tcp: &Pose) -> bool {
        let inv = self.affine.try_inverse().unwrap_or_else(Matrix3::identity);
        self.toes.iter().all(|(toe, lo, hi)| {
            let q = inv * (tcp.transform_point(toe) - self.fixture_origin);
            (0..3).all(|i| q[i] >= lo[i] - 1e-4 && q[i] <= hi[i] + 1e-4)
        })
    }

    /// Fixture-frame point -> the groove's undistorted frame (inverse affine map).
    pub fn unmap(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.affine.try_inverse().unwrap_or_else(Matrix3::identity) * p
    }
}

pub(crate) fn to_rvec(v: &Vector3<f64>) -> RVec {
    RVec::new(v.x, v.y, v.z)
}

pub(crate) fn to_rquat(q: &UnitQuaternion<f64>) -> Rotation {
    Rotation::from_xyzw(q.i, q.j, q.k, q.w).normalize()
}

pub(crate) fn from_rvec(v: RVec) -> Vector3<f64> {
    Vector3::new(v.x, v.y, v.z)
}

pub(crate) fn from_rquat(q: Rotation) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z))
}

/// Fixture-frame `shared::Pose` -> rapier pose.
pub(crate) fn to_rpose(p: &Pose) -> RPose {
    RPose::from_parts(to_rvec(&p.position), to_rquat(&p.orientation))
}

pub(crate) fn from_rpose(p: &RPose) -> Pose {
    Pose::new(from_rvec(p.translation), from_rquat(p.rotation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rapier3d::parry::query;

    /// Two sheared pieces side by side, `gap` apart along x, as the physics sees them: the
    /// distance query must see the gap. (In f32, parry's GJK reports 0 below about a millimetre
    /// and intersection at 0.5 mm, which is why the simulator is built on rapier3d-f64.)
    #[test]
    fn sheared_pieces_keep_submillimetre_gaps() {
        let shear = |c: &Vector3<f64>| Vector3::new(c.x - 0.2 * c.z, c.y, c.z);
        for gap in [0.001, 0.0005, 0.0002] {
            let a = Piece::from_box([-0.01, -0.0025, -0.003], [0.01, 0.0025, 0.003]).mapped(shear);
            let b = Piece::from_box([0.01 + gap, -0.0025, -0.003], [0.03 + gap, 0.0025, 0.003])
                .mapped(shear);
            let (pose_a, shape_a) = a.shape();
            let (pose_b, shape_b) = b.shape();
            assert!(shape_a.as_convex_polyhedron().is_some());
            let distance = query::distance(&pose_a, shape_a.as_ref(), &pose_b, shape_b.as_ref())
                .unwrap()
                .distance;
            // The facing faces are the planes x - 0.2 z = const, `gap` apart along x.
            let expected = gap / (1.0f64 + 0.04).sqrt();
            assert!(
                (distance - expected).abs() < 1e-7,
                "gap {gap}: distance {distance}, expected {expected}"
            );
            let overlap =
                query::intersection_test(&pose_a, shape_a.as_ref(), &pose_b, shape_b.as_ref())
                    .unwrap();
            assert!(!overlap.intersecting, "gap {gap}");
        }
    }
}
