//! Geometric path planning for the scripted expert: clearance queries between the part and the
//! fixture, and the tilt-enter-rotate-push path family of the L class.
//!
//! The path family (fixture frame): the seated part rotated about the lip's top edge (the
//! fixture-frame origin) by a tilt `theta` about +y (toe down), raised by `lift` along z. At the
//! tilt the planner picks, the part slides into the slot along the slot's axis; then `theta` goes
//! to 0 while the toes swing under the lips, with the smallest lift that keeps `margin` of
//! clearance (the toes sweep close to the floor); a last short push seats it.

use crate::geometry::TaskGeometry;
use nalgebra::{UnitQuaternion, Vector3};
use shared::Pose;

/// A lower bound of the distance between the part at `tcp` (base frame) and the fixture, m (0 if
/// they touch or overlap): for every part/fixture piece pair, the largest gap between their
/// projections on the separating-axis candidates (face normals and edge cross products). It is
/// exact for face contacts and conservative otherwise, which is what a planner wants. (parry's
/// GJK distance misreports slanted thin convex hulls at millimetre scale, so it is not used.)
pub fn clearance(g: &TaskGeometry, tcp: &Pose) -> f64 {
    let f = g.to_fixture(tcp);
    let mut best = f64::INFINITY;
    let mut moved = [Vector3::zeros(); 8];
    for piece in &g.part {
        for (m, c) in moved.iter_mut().zip(&piece.corners) {
            *m = f.transform_point(c);
        }
        for fixed in &g.fixture {
            let gap = sat_gap(&moved, &fixed.corners);
            if gap < best {
                best = gap;
                if best <= 0.0 {
                    return 0.0;
                }
            }
        }
    }
    best
}

/// Edge directions of a parallelepiped given by corners indexed by bits (x, y, z).
fn edges(c: &[Vector3<f64>; 8]) -> [Vector3<f64>; 3] {
    [c[1] - c[0], c[2] - c[0], c[4] - c[0]]
}

fn project(c: &[Vector3<f64>; 8], axis: &Vector3<f64>) -> (f64, f64) {
    c.iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            let d = p.dot(axis);
            (lo.min(d), hi.max(d))
        })
}

/// Largest separation of the projections of two parallelepipeds over the SAT axes (<= 0 when
/// they overlap).
pub fn sat_gap(a: &[Vector3<f64>; 8], b: &[Vector3<f64>; 8]) -> f64 {
    let ea = edges(a);
    let eb = edges(b);
    let mut axes: Vec<Vector3<f64>> = Vec::with_capacity(15);
    for e in [&ea, &eb] {
        axes.push(e[1].cross(&e[2]));
        axes.push(e[2].cross(&e[0]));
        axes.push(e[0].cross(&e[1]));
    }
    for x in &ea {
        for y in &eb {
            axes.push(x.cross(y));
        }
    }
    let mut best = f64::NEG_INFINITY;
    for axis in axes {
        let n = axis.norm();
        if n < 1e-12 {
            continue;
        }
        let axis = axis / n;
        let (alo, ahi) = project(a, &axis);
        let (blo, bhi) = project(b, &axis);
        let gap = (blo - ahi).max(alo - bhi);
        best = best.max(gap);
    }
    best
}

/// A planned path of the L class, in the base frame.
#[derive(Clone, Debug)]
pub struct LPath {
    /// Rotation pivot: the top edge of the lowest toe, fixture frame, seated.
    pub pivot: Vector3<f64>,
    /// x offset (fixture frame) at which every toe is clear of its pocket, m (< 0).
    pub slide_out: f64,
    /// Unit vector of the slot's axis (the entry direction, pointing up), base frame.
    pub entry_axis: Vector3<f64>,
    /// `(theta, lift)` samples from the largest planned tilt down to 0, at `slide_out`.
    pub lifts: Vec<(f64, f64)>,
    /// Lift of the slide into the pockets, m.
    pub slide_lift: f64,
    /// Rise of the entry sweep from the bottom of the slot to above the fixture top, m.
    pub entry_height: f64,
    /// Largest tilt planned, rad.
    pub max_tilt: f64,
}

/// The path family's pose (base frame): the seated part rotated by `theta` about +y (toe down)
/// about `pivot`, then shifted by `dx` along x and `lift` along z (fixture frame).
pub fn family_pose(g: &TaskGeometry, pivot: &Vector3<f64>, theta: f64, dx: f64, lift: f64) -> Pose {
    let r = UnitQuaternion::from_scaled_axis(Vector3::y() * theta);
    let seated = g.to_fixture(&g.seated);
    let p = pivot + r * (seated.position - pivot) + Vector3::new(dx, 0.0, lift);
    g.to_base(&Pose::new(p, r * seated.orientation))
}

const STEP_THETA: f64 = 0.5 * std::f64::consts::PI / 180.0;
const STEP_LIFT: f64 = 0.00005;
const MAX_LIFT: f64 = 0.004;
/// Distance by which the toes clear the pockets before the slide, m.
const SLIDE_MARGIN: f64 = 0.0003;

/// Plans the tilt-enter-rotate-slide-push path of `g` for tilts up to `max_tilt`.
pub fn plan(g: &TaskGeometry, margin: f64, max_tilt: f64) -> anyhow::Result<LPath> {
    let axis = (g.affine * Vector3::z()).normalize();
    let seated_f = g.to_fixture(&g.seated);
    // Part corners in the fixture frame, seated.
    let corners: Vec<Vector3<f64>> = g
        .part
        .iter()
        .flat_map(|pc| pc.corners.iter().map(|c| seated_f.transform_point(c)))
        .collect();
    // In the undistorted groove frame the lip faces are x = 0: a corner's reach under a lip is
    // its undistorted x, times the x scale in the distorted frame (shear keeps z levels).
    let inv = g
        .affine
        .try_inverse()
        .ok_or_else(|| anyhow::anyhow!("affine map is singular"))?;
    let sx = g.affine[(0, 0)];
    let below: Vec<(Vector3<f64>, Vector3<f64>)> = corners
        .iter()
        .map(|c| (*c, inv * c))
        .filter(|(_, u)| u.z < -1e-6)
        .collect();
    let reach = below
        .iter()
        .map(|(_, u)| u.x)
        .fold(f64::NEG_INFINITY, f64::max);
    anyhow::ensure!(
        reach.is_finite(),
        "the part has no corner below the fixture top"
    );
    // Pivot: the top corner of the toe that reaches furthest (toe-down tilts swing the rest of
    // the part up and back, away from floor and lip).
    let pivot = below
        .iter()
        .filter(|(_, u)| u.x > reach - 1e-6)
        .max_by(|a, b| a.1.z.total_cmp(&b.1.z))
        .map(|(c, _)| Vector3::new(c.x, 0.0, c.z))
        .ok_or_else(|| anyhow::anyhow!("the part has no toe"))?;
    let slide_out = -(reach * sx + SLIDE_MARGIN);
    let lift_at = |theta: f64, dx: f64| -> Option<f64> {
        let mut lift = 0.0;
        while lift <= MAX_LIFT {
            if clearance(g, &family_pose(g, &pivot, theta, dx, lift)) >= margin {
                return Some(lift);
            }
            lift += STEP_LIFT;
        }
        None
    };
    let slide_lift = lift_at(0.0, slide_out).ok_or_else(|| {
        anyhow::anyhow!("the upright part does not fit in the slot beside the lip")
    })?;
    // The slide into the pockets at that lift.
    let n = ((-slide_out) / 0.00025).ceil() as usize;
    for i in 0..=n {
        let dx = slide_out * (1.0 - i as f64 / n as f64);
        let c = clearance(g, &family_pose(g, &pivot, 0.0, dx, slide_lift));
        anyhow::ensure!(
            c >= margin * 0.5,
            "the slide into the pockets is blocked {:.2} mm before the seat (clearance {:.3} mm)",
            -dx * 1e3,
            c * 1e3
        );
    }
    let n = (max_tilt / STEP_THETA).ceil() as usize;
    let mut lifts = Vec::new();
    for i in (0..=n).rev() {
        let th = max_tilt * i as f64 / n as f64;
        let lift = lift_at(th, slide_out).ok_or_else(|| {
            anyhow::anyhow!(
                "no lift up to {} mm clears the part at {:.1} deg tilt beside the lip",
                MAX_LIFT * 1e3,
                th.to_degrees()
            )
        })?;
        lifts.push((th, lift));
    }
    let depth = -seated_f.position.z;
    let height = depth + 0.004;
    let path = LPath {
        pivot,
        slide_out,
        entry_axis: axis,
        lifts,
        slide_lift,
        entry_height: height,
        max_tilt,
    };
    // The entry sweep at the largest and smallest tilt.
    for th in [max_tilt, 0.0] {
        let base = path.pose(g, th);
        let n = (height / 0.0005).ceil() as usize;
        for i in 0..=n {
            let h = height * i as f64 / n as f64;
            let p = Pose::new(
                base.position + axis * (h / axis.z.max(0.1)),
                base.orientation,
            );
            let c = clearance(g, &p);
            anyhow::ensure!(
                c >= margin,
                "the entry at {:.1} deg tilt is blocked {:.1} mm above the slot floor",
                th.to_degrees(),
                h * 1e3
            );
        }
    }
    Ok(path)
}

impl LPath {
    /// Lift at tilt `theta` (linear between samples).
    pub fn lift_at(&self, theta: f64) -> f64 {
        // Samples are in decreasing theta.
        for w in self.lifts.windows(2) {
            let (t0, l0) = w[0];
            let (t1, l1) = w[1];
            if theta <= t0 && theta >= t1 {
                let s = if t0 > t1 {
                    (theta - t1) / (t0 - t1)
                } else {
                    0.0
                };
                return l1 + s * (l0 - l1);
            }
        }
        self.lifts.first().map_or(0.0, |l| l.1)
    }

    /// The pose at tilt `theta` beside the lip (before the slide), base frame.
    pub fn pose(&self, g: &TaskGeometry, theta: f64) -> Pose {
        family_pose(g, &self.pivot, theta, self.slide_out, self.lift_at(theta))
    }

    /// The pose during the slide into the pockets: `u = 0` beside the lip, `u = 1` above the seat.
    pub fn slide_pose(&self, g: &TaskGeometry, u: f64) -> Pose {
        family_pose(
            g,
            &self.pivot,
            0.0,
            self.slide_out * (1.0 - u),
            self.slide_lift,
        )
    }
}
