use super::*;

fn err<T: serde::de::DeserializeOwned + Validate + std::fmt::Debug>(text: &str) -> ConfigError {
    parse::<T>(text, "test.toml").expect_err("config should be rejected")
}

#[test]
fn defaults_are_valid() {
    parse::<ControllerConfig>("", "c.toml").unwrap();
    parse::<LearnerConfig>("", "l.toml").unwrap();
    parse::<TaskConfig>("name = \"t\"", "t.toml").unwrap();
}

#[test]
fn unknown_field_names_field_and_line() {
    let e = err::<ControllerConfig>("instance = \"a\"\n[gains]\nkp_pos_rnage = 3.0\n");
    assert_eq!(e.location.map(|l| l.0), Some(3), "{e}");
    assert!(e.message.contains("unknown field `kp_pos_rnage`"), "{e}");
    assert_eq!(e.field.as_deref(), Some("gains.kp_pos_rnage"), "{e}");
    let shown = e.to_string();
    assert!(shown.starts_with("test.toml:3:"), "{shown}");
}

#[test]
fn wrong_type_names_field_and_line() {
    let e = err::<LearnerConfig>("task = \"l-a2\"\n\n[sac]\ngamma = \"high\"\n");
    assert_eq!(e.location.map(|l| l.0), Some(4), "{e}");
    assert_eq!(e.field.as_deref(), Some("sac.gamma"), "{e}");
    assert!(e.message.contains("invalid type"), "{e}");
}

#[test]
fn out_of_range_gain_names_field_and_line() {
    let e = err::<ControllerConfig>("[gains]\nkp_pos_range = 5.0\nkp_force_range = 0.5\n");
    assert_eq!(e.field.as_deref(), Some("gains.kp_force_range"), "{e}");
    assert_eq!(e.location, Some((3, 18)), "{e}");
    assert!(e.message.contains("out of range"), "{e}");
    assert!(
        e.to_string()
            .starts_with("test.toml:3:18: field `gains.kp_force_range`")
    );
}

#[test]
fn out_of_range_array_element_is_indexed() {
    let e =
        err::<ControllerConfig>("[gains]\nkp_pos_base = [5.0, 5.0,\n  -1.0, 50.0, 50.0, 100.0]\n");
    assert_eq!(e.field.as_deref(), Some("gains.kp_pos_base[2]"), "{e}");
    assert_eq!(e.location.map(|l| l.0), Some(3), "{e}");
}

#[test]
fn defaulted_value_that_fails_says_so() {
    // batch_size defaults to 256: a tiny buffer makes the default invalid.
    let e = err::<LearnerConfig>("[sac]\nbuffer_capacity = 10\n");
    assert_eq!(e.field.as_deref(), Some("sac.batch_size"));
    assert_eq!(e.location, None);
    assert!(e.to_string().contains("default used"), "{e}");
}

#[test]
fn missing_file_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nope.toml");
    let e = load::<ControllerConfig>(&path).unwrap_err();
    assert_eq!(e.file, path);
    assert!(e.to_string().contains("nope.toml"), "{e}");
    assert!(e.message.contains("cannot read"), "{e}");
}

#[test]
fn syntax_error_has_a_line() {
    let e = err::<ControllerConfig>("instance = \"a\"\n[gains\n");
    assert_eq!(e.location.map(|l| l.0), Some(2), "{e}");
}

#[test]
fn bad_enum_value_is_named() {
    let e = err::<LearnerConfig>("method = \"magic\"\n");
    assert_eq!(e.field.as_deref(), Some("method"), "{e}");
    assert!(e.message.contains("magic"), "{e}");
}

#[test]
fn shipped_configs_parse() {
    let root = crate::workspace_root().join("configs");
    load::<ControllerConfig>(root.join("controller.toml")).unwrap();
    // learner.toml documents the built-in defaults: it must not drift from them.
    let learner = load::<LearnerConfig>(root.join("learner.toml")).unwrap();
    assert_eq!(learner, LearnerConfig::default());
    // The results' configs from before the 5 deg bound on the subgoal's rotation was the
    // default name no bound.
    let with_rotation_bound = |mut c: LearnerConfig, deg: f64| {
        c.hgcil.max_subgoal_rotation_deg = deg;
        c
    };
    // Those from before the stall retreat was the default (2026-12-25) name none.
    let without_retreat = |mut c: LearnerConfig| {
        c.retreat.after_steps = 0;
        c
    };
    // The stall-retreat runs trained with it (`retreat.in_training`, off by default since
    // A2's seven seeds did better with the retreat at evaluation only); learner-a3.toml,
    // learner-a4.toml and learner-usb.toml keep it in training.
    let retreating = |mut c: LearnerConfig| {
        c.retreat.after_steps = 20;
        c.retreat.in_training = true;
        c
    };
    // learner-a3.toml is the defaults with 80 stochastic validation episodes, the retreat in
    // training and elite proposals that forget a released vector (since 2026-12-25);
    // a3-stoch80.toml, with which its older results ran, is the same without the bound, the
    // retreat and the elites.
    let a3 = load::<LearnerConfig>(root.join("learner-a3.toml")).unwrap();
    let mut stochastic_checks = LearnerConfig::default();
    stochastic_checks.validation.episodes = 80;
    stochastic_checks.validation.policy = EvalPolicy::Stochastic;
    let mut a3_expected = retreating(stochastic_checks.clone());
    a3_expected.modular.elite_proposals = 0.5;
    a3_expected.modular.elite_std = 0.3;
    a3_expected.modular.elite_forget_released = true;
    assert_eq!(a3, a3_expected);
    let a3_results = root.join("../docs/results/a3-val80/a3-stoch80.toml");
    assert_eq!(
        load::<LearnerConfig>(a3_results).unwrap(),
        without_retreat(with_rotation_bound(stochastic_checks.clone(), 0.0))
    );
    // The A2 and A3 runs with the subgoal's rotation bounded to 5 deg, made before it was the
    // default: a3-cap5.toml is learner-a3.toml now, a2-cap5.toml the defaults with 80 checks.
    let bounded = crate::workspace_root().join("docs/results/subgoal-rotation");
    assert_eq!(
        load::<LearnerConfig>(bounded.join("a3-cap5.toml")).unwrap(),
        without_retreat(stochastic_checks.clone())
    );
    let mut a2_bounded = LearnerConfig::default();
    a2_bounded.validation.episodes = 80;
    assert_eq!(
        load::<LearnerConfig>(bounded.join("a2-cap5.toml")).unwrap(),
        without_retreat(a2_bounded.clone())
    );
    // a2-eval-only.toml, the A2 recipe with the retreat at evaluation only, is the defaults with
    // 80 checks, and trains as a2-cap5.toml does.
    let eval_only = load::<LearnerConfig>(
        crate::workspace_root().join("docs/results/retreat/a2-eval-only.toml"),
    )
    .unwrap();
    assert_eq!(eval_only, a2_bounded);
    assert_eq!(
        eval_only.for_training(),
        without_retreat(a2_bounded.clone()).for_training()
    );
    // The runs that keep a proven vector: the same two with `modular.keep_rate`.
    let keeping = |c: LearnerConfig| {
        let mut c = without_retreat(c);
        c.modular.keep_rate = 0.6;
        c
    };
    let keep = crate::workspace_root().join("docs/results/keep");
    assert_variants(
        &keep,
        keeping,
        &[
            ("a3-keep.toml", &stochastic_checks),
            ("a2-keep.toml", &a2_bounded),
        ],
    );
    // The stall-retreat runs: the same two with the retreat in training, which learner-a3.toml
    // was until it took elite proposals.
    let retreat = crate::workspace_root().join("docs/results/retreat");
    assert_variants(
        &retreat,
        retreating,
        &[
            ("a3-retreat.toml", &stochastic_checks),
            ("a2-retreat.toml", &a2_bounded),
        ],
    );
    // learner-scale.toml (A4) differs from the defaults in exactly what it documents, and has
    // no bound on the subgoal's rotation and no stall retreat, as its results ran.
    let scale = load::<LearnerConfig>(root.join("learner-scale.toml")).unwrap();
    let mut expected = without_retreat(with_rotation_bound(LearnerConfig::default(), 0.0));
    expected.dmp.omega_mode = OmegaMode::Scale;
    expected.modular.kappa = 10;
    expected.modular.recall = 5;
    assert_eq!(scale, expected);
    // learner-a4.toml is learner-scale.toml with the coupling term's reach on x at 10, 80
    // validation episodes, the subgoal's rotation bounded to 5 deg and the default stall
    // retreat; a4-cap5.toml, with which its results ran, is the same without the retreat, and
    // a4-cx10.toml is that without the bound.
    let a4 = load::<LearnerConfig>(root.join("learner-a4.toml")).unwrap();
    let mut a4_expected = expected.clone();
    a4_expected.dmp.coupling_scale[0] = 10.0;
    a4_expected.validation.episodes = 80;
    let a4_results = root.join("../docs/results/a4-val80/a4-cx10.toml");
    assert_eq!(load::<LearnerConfig>(a4_results).unwrap(), a4_expected);
    a4_expected.hgcil.max_subgoal_rotation_deg = 5.0;
    assert_eq!(a4, retreating(a4_expected.clone()));
    let a4_bounded = root.join("../docs/results/subgoal-rotation/a4-cap5.toml");
    assert_eq!(load::<LearnerConfig>(a4_bounded).unwrap(), a4_expected);
    // a4-search.toml is learner-a4.toml with DMP search after a release.
    let mut a4_search = a4_expected.clone();
    a4_search.exploration.dmp_search = 0.5;
    let a4_search_file = root.join("../docs/results/subgoal-rotation/a4-search.toml");
    assert_eq!(load::<LearnerConfig>(a4_search_file).unwrap(), a4_search);
    // learner-usb.toml is learner-scale.toml with the coupling term's reach on x at 10, kappa 20,
    // five skill policies, 80 validation episodes, the default bound on the subgoal's rotation
    // (5 deg) and the default stall retreat; usb-cap5.toml, with which its results ran, is the
    // same without the retreat, and usb-val80.toml is that without the bound.
    let usb = load::<LearnerConfig>(root.join("learner-usb.toml")).unwrap();
    expected.dmp.coupling_scale[0] = 10.0;
    expected.modular.kappa = 20;
    expected.hgcil.ensemble = 5;
    expected.validation.episodes = 80;
    let results = root.join("../docs/results/usb-plug");
    let usb_val80 = load::<LearnerConfig>(results.join("usb-val80.toml")).unwrap();
    assert_eq!(usb_val80, expected);
    let usb_expected = with_rotation_bound(expected.clone(), 5.0);
    assert_eq!(usb, retreating(usb_expected.clone()));
    assert_eq!(
        load::<LearnerConfig>(bounded.join("usb-cap5.toml")).unwrap(),
        usb_expected
    );
    // The elite-proposal runs: learner-usb.toml and learner-a4.toml, without the retreat, with
    // elite proposals.
    let with_elites = |mut c: LearnerConfig| {
        c.modular.elite_proposals = 0.5;
        c.modular.elite_std = 0.3;
        c
    };
    let elite = crate::workspace_root().join("docs/results/elite");
    assert_eq!(
        load::<LearnerConfig>(elite.join("usb-elite.toml")).unwrap(),
        with_elites(usb_expected.clone())
    );
    assert_eq!(
        load::<LearnerConfig>(elite.join("a4-elite.toml")).unwrap(),
        with_elites(a4_expected.clone())
    );
    // The variant that forgets a released vector: the same with `elite_forget_released`.
    let forgetting = |mut c: LearnerConfig| {
        c.modular.elite_forget_released = true;
        c
    };
    assert_eq!(
        load::<LearnerConfig>(elite.join("usb-elite-forget.toml")).unwrap(),
        forgetting(with_elites(usb_expected.clone()))
    );
    assert_eq!(
        load::<LearnerConfig>(elite.join("a4-elite-forget.toml")).unwrap(),
        forgetting(with_elites(a4_expected.clone()))
    );
    // A3's: the retreat in training with the forgetting elites, which learner-a3.toml is now.
    let a3_elite = load::<LearnerConfig>(elite.join("a3-elite-forget.toml")).unwrap();
    assert_eq!(
        a3_elite,
        forgetting(with_elites(retreating(stochastic_checks.clone())))
    );
    assert_eq!(a3_elite, a3);
    // A4 at its config now (the retreat in training) with them, as A3 takes them.
    assert_eq!(
        load::<LearnerConfig>(elite.join("a4-retreat-elite-forget.toml")).unwrap(),
        forgetting(with_elites(a4.clone()))
    );
    // learner-plug.toml keeps USB's reach on x and 80 validation episodes but one skill policy,
    // kappa 10, two pitch bins and mean proposals after a release, and no stall retreat;
    // plug-mean.toml, with which its results ran, is the same but for its 20 validation
    // episodes.
    let plug = load::<LearnerConfig>(root.join("learner-plug.toml")).unwrap();
    expected.modular.kappa = 10;
    expected.hgcil.ensemble = 1;
    expected.modular.pitch_bins = 2;
    expected.modular.mean_proposals = 0.5;
    assert_eq!(plug, expected);
    // plug-cap5.toml is learner-plug.toml with the bound.
    assert_eq!(
        load::<LearnerConfig>(bounded.join("plug-cap5.toml")).unwrap(),
        with_rotation_bound(expected.clone(), 5.0)
    );
    // plug-elite.toml is plug-cap5.toml with elite proposals.
    let plug_elite = with_elites(with_rotation_bound(expected.clone(), 5.0));
    assert_eq!(
        load::<LearnerConfig>(elite.join("plug-elite.toml")).unwrap(),
        plug_elite
    );
    assert_eq!(
        load::<LearnerConfig>(elite.join("plug-elite-forget.toml")).unwrap(),
        forgetting(plug_elite)
    );
    // plug-mean.toml, plug-bins-share.toml and plug-one-state.toml ran with 20.
    expected.validation.episodes = 20;
    let mean = load::<LearnerConfig>(results.join("plug-mean.toml")).unwrap();
    assert_eq!(mean, expected);
    // The earlier plug configs, as their results ran: plug-bins-share.toml before mean
    // proposals, plug-one-state.toml before the pitch bins.
    expected.modular.mean_proposals = 0.0;
    let share = load::<LearnerConfig>(results.join("plug-bins-share.toml")).unwrap();
    assert_eq!(share, expected);
    let one_state = load::<LearnerConfig>(results.join("plug-one-state.toml")).unwrap();
    expected.modular.pitch_bins = 1;
    assert_eq!(one_state, expected);
    // The stall-retreat runs of A4, USB and the plug: their task's config with the retreat.
    assert_variants(
        &retreat,
        retreating,
        &[
            ("a4-retreat.toml", &a4),
            ("usb-retreat.toml", &usb),
            ("plug-retreat.toml", &plug),
        ],
    );
}

/// Each `(file, base)` in `dir` loads as `variant(base)`: a results config that is another
/// config with one setting changed.
fn assert_variants(
    dir: &std::path::Path,
    variant: impl Fn(LearnerConfig) -> LearnerConfig,
    cases: &[(&str, &LearnerConfig)],
) {
    for (file, base) in cases {
        let loaded = load::<LearnerConfig>(dir.join(file)).unwrap();
        assert_eq!(loaded, variant((*base).clone()), "{file}");
    }
}

/// A run's config.toml without `hgcil.max_subgoal_rotation_deg` predates the key: the run
/// trained without a bound, whatever today's default, while a user's config without it takes
/// the default.
#[test]
fn a_run_config_without_the_rotation_bound_trained_without_one() {
    let dir = tempfile::tempdir().unwrap();
    let legacy = dir.path().join("legacy.toml");
    std::fs::write(&legacy, "task = \"l-a4\"\n[hgcil]\nensemble = 5\n").unwrap();
    assert_eq!(
        load::<LearnerConfig>(&legacy)
            .unwrap()
            .hgcil
            .max_subgoal_rotation_deg,
        5.0
    );
    let run = load_run_config(&legacy).unwrap();
    assert_eq!(run.hgcil.max_subgoal_rotation_deg, 0.0);
    assert_eq!((run.task.as_str(), run.hgcil.ensemble), ("l-a4", 5));
    // What `learner train` writes names the key, so a run keeps its bound.
    let written = dir.path().join("config.toml");
    let mut bounded = LearnerConfig::default();
    bounded.hgcil.max_subgoal_rotation_deg = 3.0;
    bounded.retreat.after_steps = 15;
    std::fs::write(&written, toml::to_string(&bounded).unwrap()).unwrap();
    assert_eq!(load_run_config(&written).unwrap(), bounded);
    std::fs::write(
        &written,
        toml::to_string(&LearnerConfig::default()).unwrap(),
    )
    .unwrap();
    assert_eq!(load_run_config(&written).unwrap(), LearnerConfig::default());
    let e = load_run_config(dir.path().join("missing.toml")).unwrap_err();
    assert!(e.to_string().contains("missing.toml"), "{e}");
}

/// Likewise a run's config.toml without `retreat.after_steps`: the run made no stall retreat,
/// while a user's config without it backs stalls off after the default 20 steps.
#[test]
fn a_run_config_without_the_retreat_trained_without_one() {
    let dir = tempfile::tempdir().unwrap();
    let legacy = dir.path().join("legacy.toml");
    let text =
        "task = \"usb\"\n[hgcil]\nmax_subgoal_rotation_deg = 5.0\n[retreat]\nlift_mm = 2.0\n";
    std::fs::write(&legacy, text).unwrap();
    let user = load::<LearnerConfig>(&legacy).unwrap();
    assert_eq!(user.retreat.after_steps, 20);
    let run = load_run_config(&legacy).unwrap();
    assert_eq!(run.retreat.after_steps, 0);
    assert_eq!(run.retreat.lift_mm, 2.0);
    assert_eq!(run.hgcil.max_subgoal_rotation_deg, 5.0);
    std::fs::write(&legacy, "task = \"usb\"\n").unwrap();
    assert_eq!(load_run_config(&legacy).unwrap().retreat.after_steps, 0);
    let mut retreating = LearnerConfig::default();
    retreating.retreat.after_steps = 20;
    let written = dir.path().join("config.toml");
    std::fs::write(&written, toml::to_string(&retreating).unwrap()).unwrap();
    assert_eq!(load_run_config(&written).unwrap(), retreating);
}

#[test]
fn line_column_counts_from_one() {
    assert_eq!(line_column("ab\ncd", 0), (1, 1));
    assert_eq!(line_column("ab\ncd", 4), (2, 2));
}

#[test]
fn method_names_are_the_serde_spellings() {
    for m in Method::ALL {
        let json = serde_json::to_string(&m).unwrap();
        assert_eq!(json, format!("\"{}\"", m.name()));
        assert_eq!(Method::from_name(m.name()), Some(m));
    }
    assert_eq!(Method::from_name("ADMP"), None);
}

#[test]
fn n_step_is_validated_and_serialised_only_when_it_differs_from_one() {
    let e = err::<LearnerConfig>("[sac]\nn_step = 0\n");
    assert_eq!(e.field.as_deref(), Some("sac.n_step"), "{e}");
    assert_eq!(e.location.map(|l| l.0), Some(2), "{e}");
    // At 1 the key is absent, so configs and checkpoint identities from before it stay equal.
    let one = toml::to_string(&SacConfig::default()).unwrap();
    assert!(!one.contains("n_step"), "{one}");
    let three: LearnerConfig = parse("[sac]\nn_step = 3\n", "l.toml").unwrap();
    assert_eq!(three.sac.n_step, 3);
    assert!(toml::to_string(&three).unwrap().contains("n_step = 3"));
}

#[test]
fn validation_is_checked_on_by_default_and_serialised() {
    let e = err::<LearnerConfig>("task = \"l-a3\"\n[validation]\nepisodes = 10\n");
    assert_eq!(e.field.as_deref(), Some("validation.episodes"), "{e}");
    assert_eq!(e.location.map(|l| l.0), Some(3), "{e}");
    let e = err::<LearnerConfig>("[validation]\nepisodes = 20\nmin_training_success = 1.5\n");
    assert_eq!(
        e.field.as_deref(),
        Some("validation.min_training_success"),
        "{e}"
    );
    // On by default (20 episodes, 5 per group), and written out either way, so a run
    // directory's config.toml says which.
    let default = LearnerConfig::default();
    assert_eq!(default.validation.trials_per_group(), 5);
    let text = toml::to_string(&default).unwrap();
    assert!(
        text.contains("[validation]") && text.contains("episodes = 20"),
        "{text}"
    );
    let off: LearnerConfig = parse("[validation]\nepisodes = 0\n", "l.toml").unwrap();
    let text = toml::to_string(&off).unwrap();
    assert!(text.contains("episodes = 0"), "{text}");
    let back: LearnerConfig = parse(&text, "l.toml").unwrap();
    assert_eq!(back, off);
}

#[test]
fn an_empty_skill_ensemble_is_refused_with_its_line() {
    let e = err::<LearnerConfig>("seed = 1\n[hgcil]\nensemble = 0\n");
    assert_eq!(e.field.as_deref(), Some("hgcil.ensemble"), "{e}");
    assert_eq!(e.location.map(|l| l.0), Some(3), "{e}");
    let five: LearnerConfig = parse("[hgcil]\nensemble = 5\n", "l.toml").unwrap();
    assert_eq!(five.hgcil.ensemble, 5);
    assert_eq!(LearnerConfig::default().hgcil.ensemble, 1);
}

/// `retreat.in_training` (false by default since 2026-12-25): training and validation run
/// without the retreat unless it is set, `learner eval` with it either way; a run's config.toml
/// that names `after_steps` but not `in_training` predates the key and trained with the retreat.
#[test]
fn the_retreat_in_training_is_opt_in_and_older_runs_had_it() {
    let mut cfg = LearnerConfig::default();
    assert_eq!(
        (cfg.retreat.after_steps, cfg.retreat.in_training),
        (20, false)
    );
    assert_eq!(cfg.for_training().retreat.after_steps, 0);
    assert_eq!(
        cfg.for_training(),
        LearnerConfig {
            retreat: RetreatConfig {
                after_steps: 0,
                ..cfg.retreat.clone()
            },
            ..cfg.clone()
        },
        "only the retreat's after_steps differs in training"
    );
    cfg.retreat.in_training = true;
    assert_eq!(cfg.for_training(), cfg);

    let dir = tempfile::tempdir().unwrap();
    let older = dir.path().join("config.toml");
    std::fs::write(&older, "task = \"l-a3\"\n[retreat]\nafter_steps = 20\n").unwrap();
    assert!(!load::<LearnerConfig>(&older).unwrap().retreat.in_training);
    let run = load_run_config(&older).unwrap();
    assert!(run.retreat.in_training);
    assert_eq!(run.for_training().retreat.after_steps, 20);
    // What `learner train` writes names the key, so a run trained without it stays so.
    let written = LearnerConfig::default();
    std::fs::write(&older, toml::to_string(&written).unwrap()).unwrap();
    assert_eq!(load_run_config(&older).unwrap(), written);
    let e = err::<LearnerConfig>("[retreat]\nin_training = \"yes\"\n");
    assert_eq!(e.field.as_deref(), Some("retreat.in_training"), "{e}");
}
