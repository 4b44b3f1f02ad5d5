use learner::demos::synthetic::{self, Variation};
use learner::hgcil::*;
use shared::config::HgcilConfig;
#[test]
fn dbg() {
    let trajs: Vec<Vec<shared::Pose>> = synthetic::l_insertion_set(6, 100, &Variation::default(), 125.0).iter().map(|d| d.resampled(60)).collect();
    let cfg = HgcilConfig { window_goal: 59, window_subgoal: 4, hidden: vec![64,64], dropout: 0.1, learning_rate: 3e-3, batch_size: 256, max_epochs: 40, patience: 10, validation_fraction: 0.1, finetune_steps: 100 };
    let p = SkillPolicy::train(PolicyKind::Hgcil, &trajs, &TrainOptions{config: cfg, seed: 3}).unwrap();
    let goal = synthetic::goal();
    let t = &trajs[0];
    for i in [0usize, 10, 20, 30, 40, 50, 55] {
        let l = p.subgoal(&t[i], &goal);
        let want = t[(i+4).min(59)];
        println!("i {i}: pred err to want {:.3} mm; step {:.3} mm want step {:.3} mm", l.distance(&want)*1e3, l.distance(&t[i])*1e3, want.distance(&t[i])*1e3);
    }
    let r = follow(&p, t[0], goal, &FollowOptions{steps: 40, ..Default::default()});
    for (k, q) in r.path.iter().enumerate().step_by(4) { println!("{k}: {:.2} mm {:.2} deg", q.distance(&goal)*1e3, q.angle_to(&goal).to_degrees()); }
}
