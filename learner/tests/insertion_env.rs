//! The local insertion environment end to end: controller law + supervisor + rapier simulator.

use learner::env::Environment;
use learner::insertion::env::{EpisodeEnd, FROZEN_FLAG_INDEX, LocalInsertionEnv, OBSERVATION_DIM};
use learner::insertion::modular::{DMP_PARAMS, ELITE_SIZE, ModularLearning};
use learner::insertion::subgoal::{ExpertPlan, GoalAsSubgoal, SubgoalPolicy};
use shared::Pose;
use shared::config::{ControllerConfig, ModularConfig, RewardConfig};

fn env_with(task: &str, subgoals: Box<dyn SubgoalPolicy + Send>, seed: u64) -> LocalInsertionEnv {
    env_with_modular(
        task,
        ModularLearning::new(&ModularConfig::default()),
        subgoals,
        seed,
    )
}

/// `env_with`, with Algorithm 1 in a given state.
fn env_with_modular(
    task: &str,
    modular: ModularLearning,
    subgoals: Box<dyn SubgoalPolicy + Send>,
    seed: u64,
) -> LocalInsertionEnv {
    LocalInsertionEnv::new(
        sim::load_task(task).unwrap(),
        &ControllerConfig::default(),
        RewardConfig::default(),
        modular,
        subgoals,
        seed,
    )
    .unwrap()
}

/// Position control with high gain along the subgoal, no force branch.
fn stiff_position_action(dim: usize) -> Vec<f32> {
    let mut a = vec![0.0f32; dim];
    a[6] = 1.0; // K_p^p at the top of its range
    for s in &mut a[8..14] {
        *s = 1.0; // S = 1: position control on every axis
    }
    a
}

#[test]
fn straight_to_the_goal_does_not_insert_an_l_part_and_ends() {
    let mut env = env_with("l-a1", Box::new(GoalAsSubgoal), 3);
    assert_eq!(env.observation_spec().dim(), OBSERVATION_DIM);
    assert_eq!(env.action_spec().dim(), 14);
    let mut obs = vec![0.0f32; OBSERVATION_DIM];
    env.reset(Some(3), &mut obs).unwrap();
    assert!(obs.iter().all(|v| v.is_finite()));
    let action = stiff_position_action(14);
    let mut steps = 0;
    let t = loop {
        let t = env.step(&action, &mut obs).unwrap();
        steps += 1;
        assert!(t.reward.is_finite());
        if t.terminated || t.truncated {
            break t;
        }
    };
    let summary = *env.last_episode().unwrap();
    assert_eq!(summary.steps, steps);
    eprintln!("straight line: {summary:?}");
    assert_ne!(summary.end, EpisodeEnd::Success, "{summary:?}");
    assert_eq!(t.truncated, summary.end == EpisodeEnd::TimeLimit);
    assert!(
        env.step(&action, &mut obs).is_err(),
        "stepping after the end is an error"
    );
}

#[test]
fn same_seed_same_episode() {
    let run = |seed| {
        let mut env = env_with("l-a1", Box::new(GoalAsSubgoal), seed);
        let mut obs = vec![0.0f32; OBSERVATION_DIM];
        env.reset(Some(seed), &mut obs).unwrap();
        let action = stiff_position_action(14);
        let mut rewards = Vec::new();
        loop {
            let t = env.step(&action, &mut obs).unwrap();
            rewards.push(t.reward);
            if t.terminated || t.truncated {
                break;
            }
        }
        (rewards, obs, env.last_episode().unwrap().final_distance)
    };
    let a = run(11);
    assert!(a.0.len() > 1);
    assert_eq!(a, run(11));
    assert_ne!(a.0, run(12).0, "another seed draws another start pose");
}

#[test]
fn following_the_expert_path_succeeds() {
    let task = sim::load_task("l-a1").unwrap();
    let follower = ExpertPlan::new(&task, 5).unwrap();
    let mut env = env_with("l-a1", Box::new(follower), 5);
    let mut obs = vec![0.0f32; OBSERVATION_DIM];
    env.reset(Some(5), &mut obs).unwrap();
    let action = stiff_position_action(14);
    let last = loop {
        let t = env.step(&action, &mut obs).unwrap();
        if t.terminated || t.truncated {
            break t;
        }
    };
    let summary = *env.last_episode().unwrap();
    assert_eq!(summary.end, EpisodeEnd::Success, "{summary:?}");
    assert!(last.terminated && !last.truncated);
    assert!(last.reward > 90.0, "success bonus missing: {}", last.reward);
}

/// The goal as subgoal, but with the 12 DMP dimensions in the action (as the ADMP agents).
struct GoalWithDmpParams;
impl SubgoalPolicy for GoalWithDmpParams {
    fn name(&self) -> &str {
        "goal-with-dmp-params"
    }
    fn uses_dmp_params(&self) -> bool {
        true
    }
    fn begin_episode(&mut self, _: &Pose, _: &Pose, _: &[f64; DMP_PARAMS]) -> anyhow::Result<()> {
        Ok(())
    }
    fn subgoal(&mut self, _: &Pose, goal: &Pose) -> Pose {
        *goal
    }
}

fn tiny_sac() -> shared::config::SacConfig {
    shared::config::SacConfig {
        hidden: vec![16, 16],
        batch_size: 8,
        learning_starts: 10,
        buffer_capacity: 500,
        cuda: false,
        ..Default::default()
    }
}

/// Algorithm 1's state survives a checkpoint: an episode that really succeeds freezes the DMP
/// parameters (flag 1), the snapshot carries them, and a fresh environment restored from it
/// (directly and through a SAC checkpoint) has the same flag, counter and parameters.
#[test]
fn algorithm_1_state_survives_a_checkpoint() {
    use learner::insertion::build::resume_latest;
    use learner::sac::Trainer;
    let follower = |seed| {
        let task = sim::load_task("l-a1").unwrap();
        ExpertPlan::new(&task, seed).unwrap()
    };
    let mut env = env_with("l-a1", Box::new(follower(5)), 5);
    let mut obs = vec![0.0f32; OBSERVATION_DIM];
    env.reset(Some(5), &mut obs).unwrap();
    let action = stiff_position_action(14);
    while {
        let t = env.step(&action, &mut obs).unwrap();
        !(t.terminated || t.truncated)
    } {}
    assert_eq!(env.last_episode().unwrap().end, EpisodeEnd::Success);
    assert!(
        env.modular().is_frozen(),
        "a success sets Algorithm 1's flag"
    );
    let before = env.modular().clone();

    let snap = env.snapshot().expect("the insertion env has a snapshot");
    let mut fresh = env_with("l-a1", Box::new(GoalAsSubgoal), 6);
    assert!(!fresh.modular().is_frozen());
    fresh.restore(&snap).unwrap();
    assert_eq!(fresh.modular(), &before);
    assert_eq!(fresh.episodes(), 1);
    assert!(
        fresh.step(&action, &mut obs).is_err(),
        "a restored env is between episodes"
    );
    assert!(
        fresh
            .restore(&serde_json::json!({"format": "other"}))
            .is_err(),
        "a foreign snapshot is refused"
    );

    // Through a SAC checkpoint and the resume helper, then training goes on with a new episode.
    let dir = tempfile::tempdir().unwrap();
    let mut trainer = Trainer::new(env, &tiny_sac(), 5);
    for _ in 0..3 {
        trainer.step().unwrap();
    }
    let frozen = trainer.env.modular().clone();
    assert!(frozen.is_frozen());
    trainer.save_checkpoint(dir.path(), 2).unwrap();
    let mut resumed = Trainer::new(env_with("l-a1", Box::new(follower(5)), 5), &tiny_sac(), 5);
    assert!(resume_latest(&mut resumed, dir.path()).unwrap().is_some());
    assert_eq!(resumed.env.modular(), &frozen);
    assert_eq!(resumed.env.episodes(), trainer.env.episodes());
    assert_eq!(resumed.counters.steps, 3);
    resumed.step().unwrap();
    assert_eq!(resumed.env.episodes(), trainer.env.episodes() + 1);
}

/// A resumed run keeps its own Algorithm 1 settings (kappa, end-to-end); only the state (flag,
/// counter, frozen parameters) comes from the snapshot.
#[test]
fn restore_keeps_the_configured_kappa() {
    let with = |modular| env_with_modular("l-a1", modular, Box::new(GoalAsSubgoal), 1);
    let params: [f64; DMP_PARAMS] = std::array::from_fn(|i| 0.1 * i as f64 - 0.5);
    let driven = |kappa| {
        let mut m = ModularLearning::new(&ModularConfig {
            kappa,
            end_to_end: false,
            recall: 0,
            pitch_bins: 1,
            share_vectors: true,
            mean_proposals: 0.0,
            ..ModularConfig::default()
        });
        m.end_episode(true, &params);
        m.end_episode(false, &params);
        m
    };
    let snap = with(driven(2)).snapshot().unwrap();
    let mut env = with(ModularLearning::new(&ModularConfig {
        kappa: 5,
        end_to_end: false,
        recall: 0,
        pitch_bins: 1,
        share_vectors: true,
        mean_proposals: 0.0,
        ..ModularConfig::default()
    }));
    env.restore(&snap).unwrap();
    assert_eq!(env.modular(), &driven(5));
    assert_eq!(env.modular().consecutive_failures(), 1);
    assert_eq!(env.modular().episode_params(&[0.0; DMP_PARAMS]), params);
}

/// The SAC config a run trains with: [exploration] fills in the prior (nominal action, stds,
/// regulariser on the 14 controller dimensions only), the small alpha and the warm-up, but a
/// value set in [sac] wins, and resolving the written config again changes nothing.
#[test]
fn exploration_resolves_into_the_sac_config_and_sac_overrides_win() {
    use learner::insertion::build::resolve_sac_config;
    use shared::config::LearnerConfig;
    let admp_env = LocalInsertionEnv::new(
        sim::load_task("l-a2").unwrap(),
        &ControllerConfig::default(),
        RewardConfig::default(),
        ModularLearning::new(&ModularConfig::default()),
        Box::new(GoalWithDmpParams),
        1,
    )
    .unwrap();
    let mut cfg = LearnerConfig::default();
    let sac = resolve_sac_config(&cfg, &admp_env).unwrap();
    let dim = admp_env.action_spec().dim();
    assert_eq!(dim, 14 + DMP_PARAMS);
    let e = &cfg.exploration;
    assert_eq!(sac.initial_alpha, e.initial_alpha);
    assert_eq!(sac.learning_starts, e.learning_starts);
    assert_eq!(sac.actor_delay, e.actor_delay);
    assert_eq!(sac.prior_weight, e.prior_weight);
    assert_eq!(sac.gated_search, e.dmp_search);
    let searching = LearnerConfig {
        exploration: shared::config::ExplorationConfig {
            dmp_search: 0.5,
            ..cfg.exploration.clone()
        },
        ..cfg.clone()
    };
    assert_eq!(
        resolve_sac_config(&searching, &admp_env)
            .unwrap()
            .gated_search,
        0.5
    );
    assert_eq!(sac.initial_action.len(), dim);
    assert_eq!(sac.prior_dims.len(), dim);
    assert!(sac.prior_dims[..14].iter().all(|&d| d == 1.0));
    assert!(
        sac.prior_dims[14..].iter().all(|&d| d == 0.0),
        "DMP dims held"
    );
    assert_eq!(sac.initial_std[0], e.initial_std);
    assert_eq!(sac.initial_std[14], e.initial_dmp_std);

    let again = LearnerConfig {
        sac: sac.clone(),
        ..cfg.clone()
    };
    assert_eq!(resolve_sac_config(&again, &admp_env).unwrap(), sac);

    cfg.sac.initial_alpha = 0.2;
    cfg.sac.learning_starts = 50;
    let own = resolve_sac_config(&cfg, &admp_env).unwrap();
    assert_eq!((own.initial_alpha, own.learning_starts), (0.2, 50));

    cfg.exploration.from_nominal = false;
    let plain = resolve_sac_config(&cfg, &admp_env).unwrap();
    assert_eq!(plain.prior_weight, 0.0);
    assert!(plain.initial_action.is_empty());
}

/// Observation component 68 is the gate of the DMP dimensions: 1 exactly at the first step of an
/// episode while Algorithm 1 leaves the parameters free, and the env declares it as its gate.
#[test]
fn dmp_gate_is_open_only_at_the_first_step() {
    use learner::insertion::env::DMP_GATE_INDEX;
    let mut env = env_with("l-a2", Box::new(GoalWithDmpParams), 2);
    let gate = env
        .action_gate()
        .expect("an ADMP-like env gates its DMP dims");
    assert_eq!(gate.obs_index, DMP_GATE_INDEX);
    assert_eq!(gate.dims, 14..14 + DMP_PARAMS);
    let mut obs = vec![0.0f32; OBSERVATION_DIM];
    env.reset(Some(2), &mut obs).unwrap();
    assert_eq!(obs[DMP_GATE_INDEX], 1.0);
    let action = vec![0.0f32; 14 + DMP_PARAMS];
    for _ in 0..3 {
        env.step(&action, &mut obs).unwrap();
        assert_eq!(obs[DMP_GATE_INDEX], 0.0);
    }
    assert!(
        env_with("l-a2", Box::new(GoalAsSubgoal), 2)
            .action_gate()
            .is_none()
    );
}

/// The scripted expert's own plan, handed to the law as subgoals (25 ticks per RL step, position
/// control at the base gains): with the paper's K_d^p = 2 sqrt(K_p^p) the arm lags the plan by
/// about a millimetre and the doubled part's toe (0.4 mm clearance) jams on the pocket's edge;
/// with `kd_pos_ratio = 0.1` (the co-author's 2022 controller) every start inserts.
#[test]
fn damping_decides_whether_the_law_can_follow_the_expert_into_l_a4() {
    let run = |paper_rule: bool, seed: u64| {
        let task = sim::load_task("l-a4").unwrap();
        let follower = ExpertPlan::new(&task, seed).unwrap();
        let mut controller = ControllerConfig::default();
        controller.gains.kd_pos_paper_rule = paper_rule;
        let mut env = LocalInsertionEnv::new(
            task,
            &controller,
            RewardConfig::default(),
            ModularLearning::new(&ModularConfig::default()),
            Box::new(follower),
            seed,
        )
        .unwrap();
        let mut obs = vec![0.0f32; OBSERVATION_DIM];
        env.reset(Some(seed), &mut obs).unwrap();
        let mut action = vec![0.0f32; 14];
        action[8..14].fill(1.0);
        while {
            let t = env.step(&action, &mut obs).unwrap();
            !(t.terminated || t.truncated)
        } {}
        env.last_episode().unwrap().end
    };
    for seed in 0..3 {
        assert_eq!(run(false, seed), EpisodeEnd::Success, "seed {seed}");
        assert_ne!(run(true, seed), EpisodeEnd::Success, "seed {seed}");
    }
}

/// With `[modular] pitch_bins = 2` an episode sees the flag of the bin its start's pitch falls
/// in: a vector frozen in the low-pitch bin is in force from a 12-deg start and not from a
/// 28-deg one.
#[test]
fn each_start_sees_its_pitch_bins_flag() {
    let params: [f64; DMP_PARAMS] = std::array::from_fn(|i| 0.05 * i as f64 - 0.3);
    let mut modular = ModularLearning::new(&ModularConfig {
        pitch_bins: 2,
        // Sharing would freeze the vector in the high-pitch bin too.
        share_vectors: false,
        ..ModularConfig::default()
    });
    modular.select_bin(0);
    modular.end_episode(true, &params);
    let task = sim::load_task("l-a1").unwrap();
    let full = task.start.clone();
    assert_eq!((full.pitch_min_deg, full.pitch_max_deg), (10.0, 30.0));
    let mut env = LocalInsertionEnv::new(
        task,
        &ControllerConfig::default(),
        RewardConfig::default(),
        modular,
        Box::new(GoalAsSubgoal),
        1,
    )
    .unwrap();
    let mut obs = vec![0.0f32; OBSERVATION_DIM];
    for (seed, pitch, frozen) in [(1, 28.0, false), (2, 12.0, true), (3, 27.0, false)] {
        env.set_start_distribution(shared::config::StartDistribution {
            pitch_min_deg: pitch,
            pitch_max_deg: pitch,
            ..full.clone()
        });
        env.reset(Some(seed), &mut obs).unwrap();
        assert_eq!(env.modular().is_frozen(), frozen, "start pitch {pitch}");
        assert_eq!(obs[FROZEN_FLAG_INDEX], if frozen { 1.0 } else { 0.0 });
    }
    assert_eq!(env.modular().frozen_vectors(), vec![Some(params), None]);
}

/// `mean_proposals` reaches the trainer only at the first step of a free episode after a
/// release: the environment asks for the actor's mean there and nowhere else.
#[test]
fn the_environment_asks_for_mean_proposals_only_at_a_released_first_step() {
    let with = |modular| env_with_modular("l-a2", modular, Box::new(GoalWithDmpParams), 1);
    let config = ModularConfig {
        kappa: 1,
        mean_proposals: 0.7,
        ..ModularConfig::default()
    };
    let mut obs = vec![0.0f32; OBSERVATION_DIM];
    let mut fresh = with(ModularLearning::new(&config));
    fresh.reset(Some(2), &mut obs).unwrap();
    assert_eq!(fresh.gated_mean_chance(), 0.0, "no release yet");

    let mut released = ModularLearning::new(&config);
    let params = [0.2; DMP_PARAMS];
    released.end_episode(true, &params);
    released.end_episode(false, &params);
    assert_eq!(released.releases(), 1);
    let mut env = with(released);
    env.reset(Some(2), &mut obs).unwrap();
    assert_eq!(
        env.gated_mean_chance(),
        0.7,
        "the first step's proposal is read"
    );
    let action = vec![0.0f32; env.action_spec().dim()];
    env.step(&action, &mut obs).unwrap();
    assert_eq!(env.gated_mean_chance(), 0.0, "later steps read no proposal");
}

/// `elite_proposals` through the real environment: every training episode books its closest
/// approach to the goal against the vector it ran with, and once `ELITE_SIZE` vectors are known
/// the environment offers them at the first step of a free episode and nowhere else.
#[test]
fn the_environment_books_each_vectors_approach_and_offers_the_elites_at_a_free_first_step() {
    let config = ModularConfig {
        kappa: 1,
        elite_proposals: 0.4,
        elite_std: 0.1,
        ..ModularConfig::default()
    };
    let mut env = env_with_modular(
        "l-a2",
        ModularLearning::new(&config),
        Box::new(GoalWithDmpParams),
        3,
    );
    let mut obs = vec![0.0f32; OBSERVATION_DIM];
    let dim = env.action_spec().dim();
    // The closest approaches seen from outside, per vector the episodes ran with (a success
    // freezes its vector, so the next episode runs it again whatever the action says).
    let mut seen: Vec<(f32, Vec<f64>)> = Vec::new();
    for episode in 0..20 {
        if env.modular().elites().len() == ELITE_SIZE {
            break;
        }
        env.reset(None, &mut obs).unwrap();
        assert!(
            env.gated_elites().is_none(),
            "episode {episode}: too few known"
        );
        let mut action = stiff_position_action(dim);
        action[14..].fill(episode as f32 / 20.0 - 0.3);
        let mut closest = f64::INFINITY;
        let mut used = None;
        loop {
            let t = env.step(&action, &mut obs).unwrap();
            used.get_or_insert(obs[FROZEN_FLAG_INDEX - DMP_PARAMS]);
            closest = closest.min(env.sim().sensors().pose.distance(&env.sim().target_pose()));
            if t.terminated || t.truncated {
                break;
            }
        }
        let used = used.unwrap();
        match seen.iter_mut().find(|(v, _)| *v == used) {
            Some((_, c)) => c.push(closest),
            None => seen.push((used, vec![closest])),
        }
    }
    let elites = env.modular().elites();
    assert_eq!(elites.len(), ELITE_SIZE, "{seen:?}");
    for w in elites.windows(2) {
        assert!(w[0].mean_closest_m <= w[1].mean_closest_m, "best first");
    }
    for e in elites {
        let (_, closests) = seen
            .iter()
            .find(|(v, _)| *v == e.params[0] as f32)
            .unwrap_or_else(|| panic!("{e:?} was never run"));
        let mean = closests.iter().sum::<f64>() / closests.len() as f64;
        assert_eq!(e.episodes as usize, closests.len());
        assert!(
            (e.mean_closest_m - mean).abs() < 2e-3,
            "{e:?} against {mean}"
        );
    }
    if env.modular().is_frozen() {
        env.reset(None, &mut obs).unwrap();
        assert!(
            env.gated_elites().is_none(),
            "frozen: the proposal is not read"
        );
        return;
    }
    env.reset(None, &mut obs).unwrap();
    let offered = env
        .gated_elites()
        .expect("a free first step with five known");
    assert_eq!(offered.chance, 0.4);
    assert_eq!(offered.std, 0.1);
    assert_eq!(offered.vectors.len(), ELITE_SIZE);
    let action = vec![0.0f32; dim];
    env.step(&action, &mut obs).unwrap();
    assert!(env.gated_elites().is_none(), "later steps read no proposal");
    env.set_evaluation(true);
    env.reset(None, &mut obs).unwrap();
    assert!(env.gated_elites().is_none(), "evaluation proposes nothing");
}

/// `[starts] focus` through the real environment: with the steep groups' recent training
/// episodes all failed and the others all inserted, training resets draw nearly every start from
/// the steep groups (their poses are steep), an evaluation episode neither uses the weights nor
/// updates them, and a training episode updates its group's outcomes.
#[test]
fn start_focus_sends_training_starts_to_the_failing_group() {
    let mut env = env_with("l-a2", Box::new(GoalAsSubgoal), 5);
    env.set_start_focus(
        &shared::config::StartsConfig {
            focus: 1.0,
            window: 20,
            stratified: false,
        },
        5,
    );
    let steep = |g: usize| g == 1 || g == 3;
    // 19 of a window of 20, so that one more episode changes the weights.
    let outcomes: Vec<Vec<bool>> = (0..4).map(|g| vec![!steep(g); 19]).collect();
    let mut state = env.snapshot().unwrap();
    state["start_focus"] = serde_json::json!({ "outcomes": outcomes });
    env.restore(&state).unwrap();
    let weights = env.start_weights().unwrap();
    assert!(weights[1] > 0.45 && weights[3] > 0.45, "{weights:?}");

    let mut obs = vec![0.0f32; OBSERVATION_DIM];
    let goal = env.sim().target_pose();
    let pitch_of_start =
        |env: &LocalInsertionEnv| env.sim().sensors().pose.angle_to(&goal).to_degrees();
    let mut steep_starts = 0;
    for i in 0..40 {
        env.reset(if i == 0 { Some(5) } else { None }, &mut obs)
            .unwrap();
        let g = env.start_group();
        if g == 2 || g == 4 {
            steep_starts += 1;
            assert!(pitch_of_start(&env) > 19.5, "group {g} start is steep");
        } else {
            assert!(pitch_of_start(&env) < 20.5, "group {g} start is not steep");
        }
    }
    assert!(steep_starts >= 34, "{steep_starts} of 40 starts steep");

    // Evaluation: the starts come from the whole distribution, and an episode leaves the
    // outcomes as they were.
    env.set_evaluation(true);
    let mut eval_steep = 0;
    for _ in 0..40 {
        env.reset(None, &mut obs).unwrap();
        eval_steep += u32::from(env.start_group().is_multiple_of(2));
    }
    assert!(
        eval_steep < 30,
        "{eval_steep} of 40 evaluation starts steep"
    );
    let action = stiff_position_action(14);
    let run_episode = |env: &mut LocalInsertionEnv, obs: &mut Vec<f32>| loop {
        let t = env.step(&action, obs).unwrap();
        if t.terminated || t.truncated {
            break;
        }
    };
    run_episode(&mut env, &mut obs);
    assert_eq!(env.start_weights().unwrap(), weights);
    env.set_evaluation(false);
    env.reset(None, &mut obs).unwrap();
    run_episode(&mut env, &mut obs);
    assert_eq!(
        env.last_episode().unwrap().start_group,
        env.start_group(),
        "the summary names the episode's group"
    );
    assert_ne!(
        env.start_weights().unwrap(),
        weights,
        "a training episode counts"
    );
}

/// `[starts] stratified` through the real environment: uniform starts give the near groups (25-30
/// of A2's 25-45 mm) about a quarter of the training episodes, stratified starts about half, and
/// each stratified start lies in the group it was drawn for.
#[test]
fn stratified_starts_give_each_group_a_quarter_of_the_training_episodes() {
    let near_share = |stratified: bool| {
        let mut env = env_with("l-a2", Box::new(GoalAsSubgoal), 5);
        if stratified {
            env.set_start_focus(
                &shared::config::StartsConfig {
                    focus: 0.0,
                    window: 20,
                    stratified: true,
                },
                5,
            );
        }
        let goal = env.sim().target_pose();
        let mut obs = vec![0.0f32; OBSERVATION_DIM];
        let mut near = 0;
        let episodes = 160;
        for i in 0..episodes {
            env.reset(if i == 0 { Some(5) } else { None }, &mut obs)
                .unwrap();
            let g = env.start_group();
            let distance_mm = 1e3 * env.sim().sensors().pose.distance(&goal);
            if g <= 2 {
                near += 1;
                assert!(distance_mm < 30.5, "group {g} start at {distance_mm:.1} mm");
            } else {
                assert!(distance_mm > 29.5, "group {g} start at {distance_mm:.1} mm");
            }
        }
        near as f64 / episodes as f64
    };
    let uniform = near_share(false);
    let stratified = near_share(true);
    assert!(uniform < 0.36, "uniform: near groups {uniform:.2}");
    assert!(
        (0.38..0.62).contains(&stratified),
        "stratified: near groups {stratified:.2}"
    );
}

/// Presses the part's stem down onto the top of A2's lip, 8 mm past its face, wherever it is.
struct PressOnTheLip {
    depth_m: f64,
}

impl SubgoalPolicy for PressOnTheLip {
    fn name(&self) -> &str {
        "press-on-the-lip"
    }
    fn uses_dmp_params(&self) -> bool {
        false
    }
    fn begin_episode(&mut self, _: &Pose, _: &Pose, _: &[f64; DMP_PARAMS]) -> anyhow::Result<()> {
        Ok(())
    }
    fn subgoal(&mut self, _pose: &Pose, goal: &Pose) -> Pose {
        // l-a2.toml: the lip's face at x = 0.35 m, its top at z = 0.026 m.
        Pose::new(
            nalgebra::Vector3::new(0.358, 0.0, 0.026 - self.depth_m),
            goal.orientation,
        )
    }
}

/// `[retreat]` through the real environment: the part pressed onto A2's lip stalls there; with
/// the retreat on, the environment notices and, for `hold_steps`, hands the controller a subgoal
/// above and behind the stalled TCP, then the IL agent's again. The same episodes without it
/// never retreat and stay on the lip.
#[test]
fn a_stall_on_the_lip_gets_a_subgoal_that_backs_off() {
    use shared::config::RetreatConfig;
    let cfg = RetreatConfig {
        after_steps: 10,
        ..RetreatConfig::default()
    };
    let run = |retreat: bool, seed: u64| {
        let mut env = env_with("l-a2", Box::new(PressOnTheLip { depth_m: 0.0005 }), seed);
        if retreat {
            env.set_retreat(&cfg);
        }
        // The lowest position gain: 0.5 mm into the lip presses about 23 N, a stall but not a
        // collision (50 N).
        let mut action = stiff_position_action(14);
        action[6] = -1.0;
        let mut obs = vec![0.0f32; OBSERVATION_DIM];
        env.reset(Some(seed), &mut obs).unwrap();
        // The subgoal's height above the TCP, mm, after each step.
        let mut heights = Vec::new();
        loop {
            let t = env.step(&action, &mut obs).unwrap();
            heights.push(env.step_state().subgoal_error[2] * 1e3);
            if t.terminated || t.truncated {
                break;
            }
        }
        (*env.last_episode().unwrap(), heights)
    };
    for seed in 0..3 {
        let (without, _) = run(false, seed);
        let (with, heights) = run(true, seed);
        eprintln!("seed {seed}: without {without:?}\n        with {with:?}");
        assert_eq!(without.retreats, 0);
        assert_eq!(without.end, EpisodeEnd::TimeLimit, "{without:?}");
        assert!(
            without.peak_force > cfg.force_n,
            "the stall presses {} N",
            without.peak_force
        );
        assert_eq!(with.retreats, cfg.max_per_episode, "{with:?}");
        // Every retreat holds its subgoal above the TCP (3 mm up at the stall); the IL agent's
        // subgoal on the lip's top is below it.
        let lifted = heights.iter().filter(|&&h| h > 1.0).count();
        assert!(
            lifted >= (cfg.hold_steps * cfg.max_per_episode) as usize,
            "seed {seed}: {lifted} steps had the subgoal more than 1 mm above the TCP"
        );
        let without_lifts = run(false, seed).1.iter().filter(|&&h| h > 1.0).count();
        assert!(
            without_lifts < lifted / 2,
            "without the retreat {without_lifts} steps had the subgoal above the TCP"
        );
    }
}
