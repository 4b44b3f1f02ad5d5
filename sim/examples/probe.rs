use sim::geometry::to_rpose_pub;
fn main() {
    let task = sim::load_task(&std::env::args().nth(1).unwrap_or("l-a1".into())).unwrap();
    let dx: f64 = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(0.0);
    let s = sim::Sim::new(&task, 1).unwrap();
    let g = s.geometry();
    for (i, p) in g.fixture.iter().enumerate() {
        let xs: Vec<f64> = p.corners.iter().map(|c| c.x * 1e3).collect();
        let zs: Vec<f64> = p.corners.iter().map(|c| c.z * 1e3).collect();
        println!("f{i}: x {:.2}..{:.2} z {:.2}..{:.2}", xs.iter().cloned().fold(f64::INFINITY, f64::min), xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max), zs.iter().cloned().fold(f64::INFINITY, f64::min), zs.iter().cloned().fold(f64::NEG_INFINITY, f64::max));
    }
    let seated = g.to_fixture(&g.seated);
    for (i, p) in g.part.iter().enumerate() {
        let cs: Vec<_> = p.corners.iter().map(|c| seated.transform_point(c) * 1e3).collect();
        println!("p{i}: {:?}", cs.iter().map(|c| (c.x.round(), c.z.round())).collect::<Vec<_>>());
    }
    for th in [0.0f64, 5.0, 10.0, 15.0, 20.0] {
        for lift in [0.0, 0.0005, 0.001, 0.002, 0.003] {
            let p = sim::planner::family_pose(g, &nalgebra::Vector3::zeros(), th.to_radians(), dx, lift);
            let fp = to_rpose_pub(&g.to_fixture(&p));
            let mut worst = (f64::INFINITY, 0, 0);
            for (i, (l, sh)) in g.part_shapes.iter().enumerate() {
                for (j, (fpz, fs)) in g.fixture_shapes.iter().enumerate() {
                    let d = rapier3d::parry::query::distance(&(fp * *l), sh.as_ref(), fpz, fs.as_ref()).unwrap().distance as f64;
                    if d < worst.0 { worst = (d, i, j); }
                }
            }
            print!("th {th:4.1} lift {:.1}: {:.3}mm p{} f{} | ", lift*1e3, worst.0*1e3, worst.1, worst.2);
        }
        println!();
    }
}
