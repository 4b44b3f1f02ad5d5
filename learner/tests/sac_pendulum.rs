//! SAC solves Pendulum-v1: mean deterministic evaluation return >= -200 over 10 episodes after
//! 20,000 steps in at least 2 of 3 seeds. Takes minutes, so it is ignored by default; run with
//! `cargo test --release -p learner --test sac_pendulum -- --ignored --nocapture`
//! (or `cargo run --release -p learner -- sac pendulum --seed S` per seed).

use learner::env::Pendulum;
use learner::sac::train::{default_threads, tune_allocator};
use learner::sac::{Trainer, evaluate};
use shared::config::SacConfig;
use std::time::Instant;

#[test]
#[ignore = "several minutes; see the module docs"]
fn sac_solves_pendulum_in_2_of_3_seeds() {
    tune_allocator();
    tch::set_num_threads(default_threads());
    let cfg = SacConfig {
        cuda: false,
        ..SacConfig::default()
    };
    let mut solved = 0;
    for seed in 0..3u64 {
        let t = Instant::now();
        let mut tr = Trainer::new(Pendulum::new(seed), &cfg, seed);
        for _ in 0..20_000 {
            tr.step().unwrap();
        }
        let eval_seed = 1_000_000 + seed * 1000;
        let r = evaluate(&mut tr.agent, &mut Pendulum::new(eval_seed), 10, eval_seed).unwrap();
        let mean = r.iter().sum::<f64>() / r.len() as f64;
        println!(
            "seed {seed}: mean {mean:.1} in {:.1} s: {r:.0?}",
            t.elapsed().as_secs_f64()
        );
        if mean >= -200.0 {
            solved += 1;
        }
    }
    assert!(solved >= 2, "solved {solved} of 3 seeds");
}
