use sim::geometry::to_rpose_pub;
fn main() {
    let task = sim::load_task(&std::env::args().nth(1).unwrap_or("l-a2".into())).unwrap();
    let s = sim::Sim::new(&task, 1).unwrap();
    let g = s.geometry();
    let p = g.seated; let p = sim::planner::family_pose(g, &nalgebra::Vector3::zeros(), 0.0, -0.00427, 0.001);
    let fp = to_rpose_pub(&g.to_fixture(&p));
    for (i, (l, sh)) in g.part_shapes.iter().enumerate() {
        for (j, (fpz, fs)) in g.fixture_shapes.iter().enumerate() {
            let d = rapier3d::parry::query::distance(&(fp * *l), sh.as_ref(), fpz, fs.as_ref()).unwrap().distance as f64;
            let cp = rapier3d::parry::query::closest_points(&(fp * *l), sh.as_ref(), fpz, fs.as_ref(), 1.0);
            println!("p{i} f{j}: {:.4} mm {:?}", d*1e3, cp.ok());
        }
    }
    for (l, sh) in g.part_shapes.iter() { println!("aabb {:?} pose {:?}", sh.compute_aabb(l), l); }
    for (i, pc) in g.fixture.iter().enumerate() { let ys: Vec<f64> = pc.corners.iter().map(|c| c.y*1e3).collect(); println!("f{i} y {:?}", ys); }
}
#[allow(dead_code)]
fn x() {}
