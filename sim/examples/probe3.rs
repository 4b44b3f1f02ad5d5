use rapier3d::prelude::*;
use rapier3d::math::{Pose, Vector};
fn main() {
    let s: f32 = std::env::args().nth(1).map(|a| a.parse().unwrap()).unwrap_or(0.001);
    let mk = |sx: f32, sh: f32, w: f32, h: f32, l: f32| {
        let mut pts = vec![];
        for i in 0..8 { let x = if i&1==0 {0.0} else {l}; let y = if i&2==0 {-w/2.0} else {w/2.0}; let z = if i&4==0 {0.0} else {h};
            pts.push(Vector::new(sx*x + sh*z, y, z)); }
        let c = pts.iter().fold(Vector::ZERO, |a, b| a + *b) / 8.0;
        let rel: Vec<Vector> = pts.iter().map(|p| *p - c).collect();
        (c, SharedShape::convex_hull(&rel).unwrap())
    };
    for (sx, sh) in [(1.0, 0.0), (1.2, 0.0), (1.0, 0.25), (1.2, 0.25)] {
        let (c1, a) = mk(sx, sh, 20.0*s, 5.0*s, 6.0*s);
        let (c2, b) = mk(1.0, 0.0, 20.0*s, 5.0*s, 6.0*s);
        let d = rapier3d::parry::query::distance(&Pose::from_translation(c1), a.as_ref(), &Pose::from_translation(c2 + Vector::new(0.0, 0.0, 0.05)), b.as_ref()).unwrap().distance;
        let d2 = rapier3d::parry::query::distance(&Pose::from_translation(c1), a.as_ref(), &Pose::from_translation(c2 + Vector::new(0.0, 0.021, 0.0)), b.as_ref()).unwrap().distance;
        let c3 = rapier3d::parry::query::contact(&Pose::from_translation(c1), a.as_ref(), &Pose::from_translation(c2 + Vector::new(0.0, 0.021, 0.0)), b.as_ref(), 0.01).unwrap().map(|c| c.dist);
        let c4 = rapier3d::parry::query::contact(&Pose::from_translation(c1), a.as_ref(), &Pose::from_translation(c2 + Vector::new(0.0, 0.019, 0.0)), b.as_ref(), 0.01).unwrap().map(|c| c.dist);
        let i3 = rapier3d::parry::query::intersection_test(&Pose::from_translation(c1), a.as_ref(), &Pose::from_translation(c2 + Vector::new(0.0, 0.021, 0.0)), b.as_ref()).unwrap();
        let i4 = rapier3d::parry::query::intersection_test(&Pose::from_translation(c1), a.as_ref(), &Pose::from_translation(c2 + Vector::new(0.0, 0.019, 0.0)), b.as_ref()).unwrap();
        let i5 = rapier3d::parry::query::intersection_test(&Pose::from_translation(c1), a.as_ref(), &Pose::from_translation(c2 + Vector::new(0.0, 0.0201, 0.0)), b.as_ref()).unwrap();
        println!("contact {c3:?} {c4:?} intersect {i3:?} {i4:?} {i5:?}");
        println!("sx {sx} sh {sh}: {d} {d2}  (expect 0.045, 0.001) nverts {:?}", a.as_convex_polyhedron().map(|p| p.points().len()));
    }
}
