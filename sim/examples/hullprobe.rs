//! How exact the physics' convex-hull queries are at millimetre gaps (docs/sim.md, "Shear").
//!
//! ```text
//! cargo run --release -p sim --example hullprobe
//! ```
//!
//! Two 20 x 5 x 6 mm boxes, sheared by `k` (x += k z), side by side `gap` apart along x, and the
//! same hull next to an unsheared cuboid: the distances parry reports against the exact ones.

use rapier3d::math::Real;
use rapier3d::parry::query;
use rapier3d::prelude::*;

fn sheared_box(half: [Real; 3], k: Real) -> Vec<Vector> {
    let mut corners = Vec::new();
    for i in 0..8 {
        let sign = |bit: usize| if i & bit == 0 { -1.0 } else { 1.0 };
        let z = sign(4) * half[2];
        corners.push(Vector::new(sign(1) * half[0] + k * z, sign(2) * half[1], z));
    }
    corners
}

fn main() {
    let half = [0.010, 0.0025, 0.003];
    println!("precision: {} bytes per real", std::mem::size_of::<Real>());
    println!("   k    gap mm | hull-hull mm (exact)   | hull-cuboid mm (exact)");
    for k in [0.0, 0.1, 0.2] {
        for gap in [0.002, 0.001, 0.0005, 0.0002] {
            let hull = SharedShape::convex_hull(&sheared_box(half, k)).expect("a box has a hull");
            let cuboid = SharedShape::cuboid(half[0], half[1], half[2]);
            let at = |x: Real| Pose::from_translation(Vector::new(x, 0.0, 0.0));
            let (a, b) = (at(0.0), at(2.0 * half[0] + gap));
            let hull_hull = query::distance(&a, hull.as_ref(), &b, hull.as_ref())
                .expect("supported pair")
                .distance;
            let hull_cuboid = query::distance(&a, hull.as_ref(), &b, cuboid.as_ref())
                .expect("supported pair")
                .distance;
            // Parallel faces x - k z = c are gap / sqrt(1 + k^2) apart; the hull's corner at
            // z = +half_z reaches k half_z closer to an upright cuboid.
            let exact_hull = gap / (1.0 + k * k).sqrt();
            let exact_cuboid = gap - k * half[2];
            println!(
                "{k:4.1} {:9.2} | {:10.4} ({:7.4})   | {:10.4} ({:7.4})",
                gap * 1e3,
                hull_hull * 1e3,
                exact_hull * 1e3,
                hull_cuboid * 1e3,
                exact_cuboid * 1e3
            );
        }
    }
}
