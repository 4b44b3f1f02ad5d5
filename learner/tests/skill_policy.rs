//! HGCIL skill policy and the behaviour-cloning baseline on synthetic L-insertion demonstrations.

use learner::demos::synthetic::{self, Variation};
use learner::hgcil::{
    FollowOptions, PolicyKind, SkillEnsemble, SkillPolicy, TrainOptions, follow, triplet_count,
    triplet_indices,
};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::Pose;
use shared::config::HgcilConfig;

const LEN: usize = 60;

/// Small and quick: the 3 x 256 default is the CLI's.
fn small_config() -> HgcilConfig {
    HgcilConfig {
        profile_len: LEN as u32,
        // W_s spans the whole trajectory: at run time p_h is the task's goal, so the training
        // triplets must contain goals that far ahead (docs/trajectory.md).
        window_goal: LEN as u32 - 1,
        window_subgoal: 4,
        hidden: vec![64, 64],
        dropout: 0.1,
        learning_rate: 3e-3,
        batch_size: 256,
        max_epochs: 25,
        patience: 10,
        validation_fraction: 0.1,
        finetune_steps: 100,
        ensemble: 1,
        ..HgcilConfig::default()
    }
}

/// Demonstrations from different starts (as from the reset distribution of Table 1: a human
/// does not start twice from the same pose): within 10 mm and 5 deg of the nominal start.
fn profile(k: usize, seed: u64) -> Vec<Vec<Pose>> {
    let v = Variation {
        start_m: 0.010,
        start_rad: 5f64.to_radians(),
        ..Variation::default()
    };
    synthetic::l_insertion_set(k, seed, &v, 125.0)
        .iter()
        .map(|d| d.resampled(LEN))
        .collect()
}

/// Start poses within 10 mm and 5 deg of `p` (seeded).
fn perturbed(p: &Pose, n: usize, seed: u64) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let dir = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
            let axis = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
            let r = rng.random_range(0.5..1.0);
            Pose::new(
                p.position + dir * 0.010 * r,
                UnitQuaternion::from_scaled_axis(axis * 5f64.to_radians() * r) * p.orientation,
            )
        })
        .collect()
}

/// An HGCIL policy trained for one epoch with `config` on two demonstrations (seed 0).
fn one_epoch_policy(config: HgcilConfig, augment: bool) -> SkillPolicy {
    SkillPolicy::train(
        PolicyKind::Hgcil,
        &profile(2, 1),
        &TrainOptions {
            config: HgcilConfig {
                max_epochs: 1,
                ..config
            },
            seed: 0,
            augment,
        },
    )
    .unwrap()
}

#[test]
fn triplet_counts_match_the_formula() {
    for (n, ws, wm) in [(100, 20, 5), (30, 40, 10), (2, 3, 1), (41, 40, 10)] {
        let t = triplet_indices(n, ws, wm);
        let m = ws.min(n - 1);
        let formula: usize = (1..=m).map(|w| n - w).sum();
        assert_eq!(t.len(), formula);
        assert_eq!(triplet_count(n, ws), formula);
        for &(a, l, h) in &t {
            assert!(a < l && l <= h && h < n && l - a == (h - a).min(wm) && h - a <= ws);
        }
    }
    // The dataset a policy trains on is exactly the triplets of its trajectories.
    let policy = one_epoch_policy(small_config(), false);
    // Plus the goal-hold samples, W_s per trajectory.
    assert_eq!(
        policy.meta.train.samples,
        2 * (triplet_count(LEN, LEN - 1) + LEN - 1)
    );
    let val = policy.meta.train.samples - policy.meta.train.train_samples;
    assert_eq!(
        val,
        (policy.meta.train.samples as f64 * 0.1).round() as usize
    );
}

/// `augment_copies` jittered copies of every triplet sample join the dataset; the goal-hold
/// samples are not copied, and with augmentation off there are no copies whatever the count.
#[test]
fn augmentation_adds_the_configured_copies_of_the_triplets() {
    let samples = |augment: bool, copies: u32, std: [f64; 2]| {
        let config = HgcilConfig {
            augment_copies: copies,
            augment_std: std,
            ..small_config()
        };
        one_epoch_policy(config, augment).meta.train.samples
    };
    let triplets = 2 * triplet_count(LEN, LEN - 1);
    let hold = 2 * (LEN - 1);
    assert_eq!(samples(false, 3, [0.005, 0.0175]), triplets + hold);
    assert_eq!(samples(true, 1, [0.002, 0.0175]), 2 * triplets + hold);
    assert_eq!(samples(true, 3, [0.005, 0.0175]), 4 * triplets + hold);
    assert_eq!(samples(true, 0, [0.005, 0.0175]), triplets + hold);
}

/// The jitter's scale is `augment_std`: a wider jitter spreads the training inputs' positions,
/// which the input normaliser's position scale measures.
#[test]
fn augment_std_sets_the_spread_of_the_jittered_poses() {
    let position_scale = |std_m: f64| {
        let config = HgcilConfig {
            augment_copies: 3,
            augment_std: [std_m, 0.0175],
            validation_fraction: 0.0,
            ..small_config()
        };
        one_epoch_policy(config, true).meta.input.scale[0]
    };
    let (narrow, wide) = (position_scale(0.0), position_scale(0.02));
    assert!(
        wide > narrow * 1.2,
        "position scale {wide} with 20 mm jitter, {narrow} with none"
    );
}

/// The closed-loop bar: from starts perturbed by up to 10 mm / 5 deg the follower ends
/// within 2 mm / 2 deg of the goal, and more often than behaviour cloning on the same data.
#[test]
fn skill_policy_drives_a_follower_to_the_goal_more_often_than_bc() {
    let trajs = profile(6, 100);
    let opts = TrainOptions {
        config: small_config(),
        seed: 3,
        augment: true,
    };
    let hgcil = SkillPolicy::train(PolicyKind::Hgcil, &trajs, &opts).unwrap();
    let bc = SkillPolicy::train(PolicyKind::BehaviourCloning, &trajs, &opts).unwrap();
    let goal = synthetic::goal();
    // Around the nominal start (the centre of the demonstrations' starts).
    let nominal = synthetic::l_insertion(
        0,
        &Variation {
            start_m: 0.0,
            start_rad: 0.0,
            ..Variation::default()
        },
        &goal,
        125.0,
    );
    let starts = perturbed(&nominal.poses[0], 20, 9);
    let fo = FollowOptions {
        gain: 0.5,
        steps: 80,
        ..Default::default()
    };
    let run = |p: &SkillPolicy| {
        starts
            .iter()
            .map(|s| follow(p, *s, goal, &fo))
            .collect::<Vec<_>>()
    };
    let h = run(&hgcil);
    let b = run(&bc);
    let ok = |r: &[learner::hgcil::FollowResult]| r.iter().filter(|r| r.success).count();
    let worst =
        |r: &[learner::hgcil::FollowResult]| r.iter().map(|r| r.error_m).fold(0.0, f64::max);
    println!(
        "HGCIL {}/20 (worst {:.2} mm, val loss {:.4}, {} epochs), BC {}/20 (worst {:.2} mm)",
        ok(&h),
        worst(&h) * 1e3,
        hgcil.meta.train.best_validation_loss,
        hgcil.meta.train.epochs,
        ok(&b),
        worst(&b) * 1e3
    );
    assert!(
        ok(&h) >= 18,
        "HGCIL reached the goal {} of 20 times",
        ok(&h)
    );
    assert!(ok(&h) > ok(&b), "HGCIL {} vs BC {}", ok(&h), ok(&b));
    // The follower really moved along a path (not a jump to the goal): it passes the tilt.
    assert!(
        h[0].path
            .iter()
            .any(|p| p.angle_to(&goal) > 15f64.to_radians())
    );
}

#[test]
fn save_load_round_trip_gives_identical_outputs_and_fast_path_matches_tch() {
    let trajs = profile(2, 7);
    let mut cfg = small_config();
    cfg.max_epochs = 3;
    let policy = SkillPolicy::train(
        PolicyKind::Hgcil,
        &trajs,
        &TrainOptions {
            config: cfg,
            seed: 1,
            augment: true,
        },
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("skill.json");
    policy.save(&path).unwrap();
    assert!(dir.path().join("skill.safetensors").exists());
    let back = SkillPolicy::load(&path).unwrap();
    assert_eq!(back.meta, policy.meta);
    let goal = synthetic::goal();
    for p in perturbed(&trajs[0][10], 5, 2) {
        let a = policy.subgoal(&p, &goal);
        assert_eq!(a, back.subgoal(&p, &goal));
        let t = policy.subgoal_tch(&p, &goal);
        assert!(
            a.distance(&t) < 1e-6 && a.angle_to(&t) < 1e-5,
            "fast {a:?} tch {t:?}"
        );
    }

    // Bad metadata is named by field; weights that do not fit are named by file.
    let text = std::fs::read_to_string(&path).unwrap();
    let bad = text.replacen("\"dropout\": 0.1", "\"dropout\": 1.5", 1);
    std::fs::write(&path, &bad).unwrap();
    let e = SkillPolicy::load(&path).unwrap_err().to_string();
    assert!(e.contains("skill.json") && e.contains("dropout"), "{e}");
    let bad = text.replacen("\"hidden\": [\n    64,", "\"hidden\": [\n    32,", 1);
    assert_ne!(bad, text);
    std::fs::write(&path, &bad).unwrap();
    let e = SkillPolicy::load(&path).unwrap_err().to_string();
    assert!(e.contains("skill.safetensors"), "{e}");
    std::fs::write(&path, "{ \"format\": ").unwrap();
    let e = SkillPolicy::load(&path).unwrap_err().to_string();
    assert!(e.contains("skill.json") && e.contains("line 1"), "{e}");
}

#[test]
fn finetuning_on_an_adapted_profile_uses_its_step_budget_and_lowers_the_loss() {
    use learner::dmp::{Admp, AdmpParams, Variant};
    let demos = synthetic::l_insertion_set(2, 40, &Variation::default(), 125.0);
    let base: Vec<Vec<Pose>> = demos.iter().map(|d| d.resampled(LEN)).collect();
    let mut cfg = small_config();
    cfg.max_epochs = 20;
    let mut policy = SkillPolicy::train(
        PolicyKind::Hgcil,
        &base,
        &TrainOptions {
            config: cfg.clone(),
            seed: 5,
            augment: true,
        },
    )
    .unwrap();
    // A new task: the goal 15 mm away and rotated, the path reshaped by ADMP.
    let admp = Admp::fit(&demos, &Default::default()).unwrap();
    let g = synthetic::goal();
    let goal = Pose::new(
        g.position + Vector3::new(0.015, 0.0, -0.005),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.1)) * g.orientation,
    );
    let params =
        AdmpParams::from_action(&[0.5, 0.0, -0.5, 0.0, 0.5, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0]);
    let adapted: Vec<Vec<Pose>> = admp
        .adapt(demos[0].poses[0], goal, &params, Variant::Both, |o| {
            o.horizon = 1.3;
            o.dt = Some(1.3 / (LEN - 1) as f64);
        })
        .unwrap()
        .into_iter()
        .map(|r| r.poses)
        .collect();
    let err = |p: &SkillPolicy| {
        let r = follow(
            p,
            adapted[0][0],
            goal,
            &FollowOptions {
                steps: 40,
                ..Default::default()
            },
        );
        r.error_m
    };
    let before = err(&policy);
    let loss = policy.finetune(&adapted, 200, &cfg, 1).unwrap();
    let after = err(&policy);
    println!(
        "fine-tune: final loss {loss:.4}; follower error {:.2} mm -> {:.2} mm",
        before * 1e3,
        after * 1e3
    );
    assert_eq!(policy.meta.finetune_steps, 200);
    assert!(loss.is_finite());
    assert!(after < before, "{before} -> {after}");
}

/// The same bar on the simulator's scripted demonstrations of the base task (`configs/demos/`,
/// RTDE-recorder layout), when the `sim` crate has written them; skipped (with a note) otherwise.
/// These demonstrations all end at one goal, so behaviour cloning may reach it too (it did in
/// some runs and not in others): HGCIL must clear the bar and be no worse.
#[test]
fn skill_policy_on_simulator_demonstrations_reaches_the_goal() {
    let dir = shared::workspace_root().join("configs/demos");
    if !dir.is_dir() {
        println!("{} absent: skipped", dir.display());
        return;
    }
    let demos = learner::demos::load_all(&[dir]).unwrap();
    let trajs: Vec<Vec<Pose>> = demos.iter().map(|d| d.resampled(LEN)).collect();
    let opts = TrainOptions {
        config: small_config(),
        seed: 3,
        augment: true,
    };
    let hgcil = SkillPolicy::train(PolicyKind::Hgcil, &trajs, &opts).unwrap();
    let bc = SkillPolicy::train(PolicyKind::BehaviourCloning, &trajs, &opts).unwrap();
    let fo = FollowOptions {
        gain: 0.5,
        steps: 80,
        ..Default::default()
    };
    let (mut h, mut b, mut n) = (0, 0, 0);
    for (i, t) in trajs.iter().enumerate() {
        let goal = *t.last().unwrap();
        for s in perturbed(&t[0], 10, 20 + i as u64) {
            h += usize::from(follow(&hgcil, s, goal, &fo).success);
            b += usize::from(follow(&bc, s, goal, &fo).success);
            n += 1;
        }
    }
    println!("simulator demonstrations: HGCIL {h}/{n}, BC {b}/{n}");
    assert!(h * 10 >= n * 9, "HGCIL {h}/{n}");
    assert!(h >= b, "HGCIL {h} vs BC {b}");
}

/// An ensemble of one is the single policy of the same seed; a larger one moves the pose by the
/// mean of its members' steps, which (the error being convex) misses the demonstrated subgoals
/// by less than its members do on average.
#[test]
fn an_ensemble_averages_its_members_steps_and_misses_the_subgoals_by_less() {
    let trajs = profile(4, 3);
    let opts = TrainOptions {
        config: small_config(),
        seed: 11,
        augment: true,
    };
    let single = SkillPolicy::train(PolicyKind::Hgcil, &trajs, &opts).unwrap();
    let one = SkillEnsemble::train(PolicyKind::Hgcil, &trajs, &opts, 1).unwrap();
    let three = SkillEnsemble::train(PolicyKind::Hgcil, &trajs, &opts, 3).unwrap();
    assert_eq!(three.len(), 3);

    // Held-out demonstrations: their poses W_m ahead are the subgoals to predict.
    let held_out = profile(2, 99);
    let w_m = small_config().window_subgoal as usize;
    let queries: Vec<(Pose, Pose, Pose)> = held_out
        .iter()
        .flat_map(|t| {
            let goal = *t.last().unwrap();
            (0..t.len() - w_m).map(move |i| (t[i], t[i + w_m], goal))
        })
        .collect();
    let sq = |a: &Pose, b: &Pose| (a.position - b.position).norm_squared();
    let mut ensemble_err = 0.0;
    let mut member_err = [0.0; 3];
    for (p, target, goal) in &queries {
        assert_eq!(one.subgoal(p, goal), single.subgoal(p, goal));
        let steps: Vec<[f64; 6]> = three.members().iter().map(|m| m.step(p, goal)).collect();
        let mean: [f64; 6] = std::array::from_fn(|i| steps.iter().map(|s| s[i]).sum::<f64>() / 3.0);
        let sub = three.subgoal(p, goal);
        assert!(sq(&sub, &p.integrate_twist(&mean, 1.0)) < 1e-20);
        ensemble_err += sq(&sub, target);
        for (e, m) in member_err.iter_mut().zip(three.members()) {
            *e += sq(&m.subgoal(p, goal), target);
        }
    }
    let n = queries.len() as f64;
    let mean_member = member_err.iter().sum::<f64>() / 3.0 / n;
    println!(
        "RMS subgoal error: members {:?} mm, their mean {:.3} mm, ensemble {:.3} mm",
        member_err.map(|e| ((e / n).sqrt() * 1e3 * 1000.0).round() / 1000.0),
        mean_member.sqrt() * 1e3,
        (ensemble_err / n).sqrt() * 1e3
    );
    assert!(
        member_err[0] != member_err[1],
        "the members must differ by their seeds"
    );
    assert!(ensemble_err / n < mean_member);
}

/// `subgoal_within` shortens the subgoal's rotation to the bound about the same axis and keeps
/// its translation; a bound above the step, or none, leaves the subgoal as `subgoal` gives it.
#[test]
fn a_bound_on_the_subgoal_rotation_shortens_it_about_the_same_axis() {
    let trajs = profile(3, 5);
    let opts = TrainOptions {
        config: HgcilConfig {
            max_epochs: 3,
            ..small_config()
        },
        seed: 2,
        augment: true,
    };
    let ensemble = SkillEnsemble::train(PolicyKind::Hgcil, &trajs, &opts, 2).unwrap();
    let goal = *trajs[0].last().unwrap();
    // Starts 5-10 mm and 2.5-5 deg off the path: most steps turn by more than 0.2 deg.
    let starts = perturbed(&trajs[0][5], 10, 4);
    let bound = 0.2f64.to_radians();
    let mut bounded = 0;
    for p in &starts {
        let free = ensemble.subgoal(p, &goal);
        assert_eq!(ensemble.subgoal_within(p, &goal, f64::INFINITY), free);
        let within = ensemble.subgoal_within(p, &goal, bound);
        assert!((within.position - free.position).norm() < 1e-12);
        let (free_step, within_step) = (p.error_to(&free), p.error_to(&within));
        let angle = |s: &[f64; 6]| Vector3::new(s[3], s[4], s[5]).norm();
        let free_angle = angle(&free_step);
        if free_angle > bound {
            bounded += 1;
            assert!(
                (angle(&within_step) - bound).abs() < 1e-9,
                "{within_step:?}"
            );
            let (a, b) = (
                Vector3::new(free_step[3], free_step[4], free_step[5]),
                Vector3::new(within_step[3], within_step[4], within_step[5]),
            );
            assert!(a.normalize().dot(&b.normalize()) > 1.0 - 1e-9);
        } else {
            assert_eq!(within, free);
        }
    }
    assert!(bounded > 0, "no start turned by more than the bound");
}
