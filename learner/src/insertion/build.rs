//! Construction of the insertion environment (`local` or `ipc`, the config's `env`) and its IL
//! agent from a learner config, shared by `learner train` and `learner eval` so that an
//! evaluated policy always meets the environment it was trained in (same task, reward,
//! controller config, Algorithm 1 settings and IL agent, all seeded by the run's seed).

use super::env::{InsertionEnv, LocalInsertionEnv, nominal_action};
use super::il_agent::{AdmpAgent, DemoAgent, expert_demonstrations};
use super::ipc_env::IpcInsertionEnv;
use super::modular::ModularLearning;
use super::subgoal::{GoalAsSubgoal, SubgoalPolicy};
use crate::dmp::Variant;
use crate::env::Environment;
use crate::sac::Trainer;
use anyhow::Context;
use shared::config::{ControllerConfig, EnvKind, LearnerConfig, Method, TaskConfig};
use shared::messages::CONTROLLER_ACTION_DIM;
use std::path::{Path, PathBuf};

/// The method's name as the CLI and run directories spell it.
pub fn method_name(m: Method) -> &'static str {
    m.name()
}

/// The seed of a run's scripted demonstrations: `demo_seed`, else the run's seed.
pub fn demonstration_seed(cfg: &LearnerConfig) -> u64 {
    cfg.demo_seed.unwrap_or(cfg.seed)
}

/// The seed of a run's skill-policy training: `skill_seed`, else the run's seed.
pub fn skill_seed(cfg: &LearnerConfig) -> u64 {
    cfg.skill_seed.unwrap_or(cfg.seed)
}

/// The directory of a run that keeps its trained skill policies, which `learner eval` and a
/// resumed `learner train` load instead of training them again.
pub fn skill_cache_dir(run: &Path) -> PathBuf {
    run.join("skill")
}

/// Builds the IL agent of `cfg.method` for `task`, from the base task's demonstrations (ADMP
/// variants) or the task's own (DEMO), demonstrated by the simulator's scripted expert. With
/// `skill_cache` its skill policy is loaded from that directory if the run trained it there
/// from the same inputs, else trained and kept there ([`crate::hgcil::train_or_load`]).
pub fn subgoal_policy(
    cfg: &LearnerConfig,
    task: &TaskConfig,
    skill_cache: Option<&Path>,
) -> anyhow::Result<Box<dyn SubgoalPolicy + Send>> {
    let k = cfg.demonstrations as usize;
    match cfg.method {
        Method::None => Ok(Box::new(GoalAsSubgoal)),
        Method::Demo => {
            let demos = expert_demonstrations(task, k, demonstration_seed(cfg))?;
            Ok(Box::new(DemoAgent::new(
                &demos,
                &cfg.hgcil,
                skill_seed(cfg),
                skill_cache,
            )?))
        }
        method => {
            let variant = Variant::from_method(method)
                .with_context(|| format!("method {} has no DMP variant", method_name(method)))?;
            let base_name = cfg
                .base_task
                .clone()
                .or_else(|| task.base_task.clone())
                .unwrap_or_else(|| task.name.clone());
            let base = sim::load_task(&base_name)?;
            let demos = expert_demonstrations(&base, k, demonstration_seed(cfg))?;
            eprintln!(
                "IL agent: {} demonstrations of {} -> ADMP ({}) + HGCIL",
                demos.len(),
                base.name,
                variant.label()
            );
            Ok(Box::new(AdmpAgent::new(
                &demos,
                variant,
                &cfg.dmp,
                &cfg.hgcil,
                skill_seed(cfg),
                skill_cache,
            )?))
        }
    }
}

/// The `local` environment of `cfg.task` with the IL agent of `cfg.method`, Algorithm 1 in its
/// initial state (flag 0), seeded with `cfg.seed` (whatever `cfg.env` says; see
/// [`build_insertion_env`]).
pub fn build_env(
    cfg: &LearnerConfig,
    controller_cfg: &ControllerConfig,
) -> anyhow::Result<LocalInsertionEnv> {
    build_env_caching_skills(cfg, controller_cfg, None)
}

/// [`build_env`] with the skill policies of `skill_cache` ([`subgoal_policy`]).
fn build_env_caching_skills(
    cfg: &LearnerConfig,
    controller_cfg: &ControllerConfig,
    skill_cache: Option<&Path>,
) -> anyhow::Result<LocalInsertionEnv> {
    let task = sim::load_task(&cfg.task)?;
    let subgoals = subgoal_policy(cfg, &task, skill_cache)?;
    build_env_with(cfg, controller_cfg, task, subgoals)
}

/// [`build_env`] with an IL agent already built for `cfg` (see
/// [`super::subgoal::SubgoalPolicy::fresh_copy`]): a second environment of a run without
/// training its skill policies again.
pub fn build_env_with_subgoals(
    cfg: &LearnerConfig,
    controller_cfg: &ControllerConfig,
    subgoals: Box<dyn SubgoalPolicy + Send>,
) -> anyhow::Result<LocalInsertionEnv> {
    build_env_with(cfg, controller_cfg, sim::load_task(&cfg.task)?, subgoals)
}

fn build_env_with(
    cfg: &LearnerConfig,
    controller_cfg: &ControllerConfig,
    task: TaskConfig,
    subgoals: Box<dyn SubgoalPolicy + Send>,
) -> anyhow::Result<LocalInsertionEnv> {
    let mut env = LocalInsertionEnv::new(
        task,
        controller_cfg,
        cfg.reward.clone(),
        ModularLearning::new(&cfg.modular),
        subgoals,
        cfg.seed,
    )?;
    env.set_start_focus(&cfg.starts, cfg.seed);
    env.set_retreat(&cfg.retreat);
    Ok(env)
}

/// The environment `cfg.env` names: [`build_env`]'s `local` one, or the `ipc` one connected to
/// the controller-rt of `cfg.instance` (an error names the instance if none runs, or if it
/// simulates another task or cannot run `cfg.ipc.mode`). `controller_cfg` is only used by
/// `local`: over IPC the daemon applies its own. `skill_cache` as in [`subgoal_policy`].
pub fn build_insertion_env(
    cfg: &LearnerConfig,
    controller_cfg: &ControllerConfig,
    skill_cache: Option<&Path>,
) -> anyhow::Result<InsertionEnv> {
    match cfg.env {
        EnvKind::Local => Ok(InsertionEnv::Local(Box::new(build_env_caching_skills(
            cfg,
            controller_cfg,
            skill_cache,
        )?))),
        EnvKind::Ipc => {
            let task = sim::load_task(&cfg.task)?;
            // The IL agent is set up (seconds) only once the daemon passed its checks.
            let mut env = IpcInsertionEnv::connect(
                task.clone(),
                &cfg.instance,
                &cfg.ipc,
                cfg.reward.clone(),
                ModularLearning::new(&cfg.modular),
                || subgoal_policy(cfg, &task, skill_cache),
                cfg.seed,
            )?;
            env.set_start_focus(&cfg.starts, cfg.seed);
            env.set_retreat(&cfg.retreat);
            Ok(InsertionEnv::Ipc(Box::new(env)))
        }
    }
}

/// The SAC config a run of `cfg` trains with: `cfg.sac`, and, when `exploration.from_nominal`
/// is on and `sac.initial_action` is not set, the initial policy at the nominal controller of
/// `env`'s action space (see [`shared::config::ExplorationConfig`]). Resolving twice gives the
/// same config, so a run's written `config.toml`, its resume and its evaluation agree on the
/// checkpoint hash.
pub fn resolve_sac_config(
    cfg: &LearnerConfig,
    env: &dyn Environment,
) -> anyhow::Result<shared::config::SacConfig> {
    resolve_sac_config_for_dim(cfg, env.action_spec().dim())
}

/// The action dimension of `method`'s insertion environment: the controller's, plus the DMP
/// parameters for the ADMP variants that learn them (the vanilla DMP learns none). It is what
/// [`resolve_sac_config`] reads off a built environment, for callers that must resolve a
/// config without building one (`learner experiment` comparing a run directory with its plan).
pub fn action_dim(method: Method) -> usize {
    if Variant::from_method(method).is_some_and(Variant::learns_dmp_params) {
        CONTROLLER_ACTION_DIM + crate::insertion::subgoal::DMP_PARAMS
    } else {
        CONTROLLER_ACTION_DIM
    }
}

/// [`resolve_sac_config`] for an environment whose action has `dim` components.
pub fn resolve_sac_config_for_dim(
    cfg: &LearnerConfig,
    dim: usize,
) -> anyhow::Result<shared::config::SacConfig> {
    let mut sac = cfg.sac.clone();
    if cfg.exploration.from_nominal {
        if sac.initial_action.is_empty() {
            sac.initial_action = nominal_action(dim, &cfg.exploration.nominal_selection);
        }
        if sac.initial_std.is_empty() {
            let e = &cfg.exploration;
            sac.initial_std = (0..dim)
                .map(|i| {
                    if i < CONTROLLER_ACTION_DIM {
                        e.initial_std
                    } else {
                        e.initial_dmp_std
                    }
                })
                .collect();
        }
        // [exploration] supplies these unless [sac] sets a value of its own (one that differs
        // from Stable-Baselines3's default).
        let e = &cfg.exploration;
        let sb3 = shared::config::SacConfig::default();
        if sac.prior_weight == sb3.prior_weight && e.prior_weight > 0.0 {
            sac.prior_weight = e.prior_weight;
            sac.prior_decay = e.prior_decay;
            sac.prior_dims = (0..dim)
                .map(|i| if i < CONTROLLER_ACTION_DIM { 1.0 } else { 0.0 })
                .collect();
        }
        if sac.initial_alpha == sb3.initial_alpha {
            sac.initial_alpha = e.initial_alpha;
        }
        if sac.learning_starts == sb3.learning_starts {
            sac.learning_starts = e.learning_starts;
        }
        if sac.actor_delay == sb3.actor_delay {
            sac.actor_delay = e.actor_delay;
        }
        if sac.gated_search == sb3.gated_search {
            sac.gated_search = e.dmp_search;
        }
    }
    // A property of the reward, so it is filled for every method (docs/sac.md, "Bounded targets").
    if sac.target_max.is_none() {
        sac.target_max = Some(super::reward::return_upper_bound(&cfg.reward, sac.gamma));
    }
    for (field, len, allowed) in [
        ("initial_action", sac.initial_action.len(), &[0, dim][..]),
        ("initial_std", sac.initial_std.len(), &[0, 1, dim][..]),
        ("prior_dims", sac.prior_dims.len(), &[0, dim][..]),
    ] {
        anyhow::ensure!(
            allowed.contains(&len),
            "sac.{field} has {len} components; method {} on {} has a {dim}-dimensional action",
            method_name(cfg.method),
            cfg.task
        );
    }
    Ok(sac)
}

/// Loads the newest checkpoint under `root` into `trainer` (`Ok(None)` if there is none) and
/// makes the next step start a new episode: the environment's snapshot restores Algorithm 1's
/// state and the episode counter, not the simulator or robot mid-episode (see
/// [`LocalInsertionEnv::snapshot`](crate::env::Environment::snapshot)).
pub fn resume_latest<E: Environment>(
    trainer: &mut Trainer<E>,
    root: &Path,
) -> anyhow::Result<Option<PathBuf>> {
    let dir = trainer.resume_latest(root)?;
    if dir.is_some() {
        trainer.needs_reset = true;
    }
    Ok(dir)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demo_and_skill_seeds_hold_the_il_agent_across_run_seeds() {
        let fixed: LearnerConfig = toml::from_str("seed = 3\ndemo_seed = 0").unwrap();
        assert_eq!(demonstration_seed(&fixed), 0);
        let plain: LearnerConfig = toml::from_str("seed = 3").unwrap();
        assert_eq!(demonstration_seed(&plain), 3);
        assert_eq!(skill_seed(&plain), 3);
        let skill: LearnerConfig = toml::from_str("seed = 3\nskill_seed = 5").unwrap();
        assert_eq!((demonstration_seed(&skill), skill_seed(&skill)), (3, 5));
        // The seed does change the scripted expert's demonstrations, so holding it is what
        // makes two runs share their data.
        let base = sim::load_task("l-a1").unwrap();
        let a = expert_demonstrations(&base, 1, 0).unwrap();
        let b = expert_demonstrations(&base, 1, 1).unwrap();
        assert_ne!(a[0].poses[0], b[0].poses[0]);
        assert_eq!(
            a[0].poses[0],
            expert_demonstrations(&base, 1, 0).unwrap()[0].poses[0]
        );
    }
}
