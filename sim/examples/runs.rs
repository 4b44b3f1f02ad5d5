use rand::SeedableRng;
fn main() {
    let name = std::env::args().nth(1).unwrap_or("l-a1".into());
    let task = sim::load_task(&name).unwrap();
    let mut sim = sim::Sim::new(&task, 1).unwrap();
    let expert = sim::expert::Expert::new(&sim).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    for _ in 0..6 {
        let start = sim.sample_start_pose();
        let d = expert.demonstrate(&mut sim, &start, &mut rng);
        let pp = sim.part_pose();
        let t = sim.target_pose();
        let e = pp.position - t.position;
        println!(
            "seated {} tilt {:.1} err [{:.2} {:.2} {:.2}] mm ang {:.2} deg maxF {:?} start {:?}",
            d.seated,
            d.tilt.to_degrees(),
            e.x * 1e3,
            e.y * 1e3,
            e.z * 1e3,
            pp.angle_to(&t).to_degrees(),
            d.max_wrench.map(|x| (x * 10.0).round() / 10.0),
            start
        );
    }
}
