//! Construction of the `local` insertion environment and its IL agent from a learner config,
//! shared by `learner train` and `learner eval` so that an evaluated policy always meets the
//! environment it was trained in (same task, reward, controller config, Algorithm 1 settings
//! and IL agent, all seeded by the run's seed).

use super::env::LocalInsertionEnv;
use super::il_agent::{AdmpAgent, DemoAgent, expert_demonstrations};
use super::modular::ModularLearning;
use super::subgoal::{GoalAsSubgoal, SubgoalPolicy};
use crate::dmp::Variant;
use crate::sac::Trainer;
use anyhow::Context;
use shared::config::{ControllerConfig, LearnerConfig, Method, TaskConfig};
use std::path::{Path, PathBuf};

/// The method's name as the CLI and run directories spell it.
pub fn method_name(m: Method) -> &'static str {
    match m {
        Method::Admp => "admp",
        Method::Demo => "demo",
        Method::None => "none",
        Method::CouplingOnly => "coupling-only",
        Method::OmegaOnly => "omega-only",
        Method::Vanilla => "vanilla",
    }
}

/// Builds the IL agent of `cfg.method` for `task`, from the base task's demonstrations (ADMP
/// variants) or the task's own (DEMO), demonstrated by the simulator's scripted expert.
pub fn subgoal_policy(
    cfg: &LearnerConfig,
    task: &TaskConfig,
) -> anyhow::Result<Box<dyn SubgoalPolicy + Send>> {
    let k = cfg.demonstrations as usize;
    match cfg.method {
        Method::None => Ok(Box::new(GoalAsSubgoal)),
        Method::Demo => {
            let demos = expert_demonstrations(task, k, cfg.seed)?;
            Ok(Box::new(DemoAgent::new(&demos, &cfg.hgcil, cfg.seed)?))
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
            let demos = expert_demonstrations(&base, k, cfg.seed)?;
            eprintln!(
                "IL agent: {} demonstrations of {} -> ADMP ({}) + HGCIL",
                demos.len(),
                base.name,
                variant.label()
            );
            Ok(Box::new(AdmpAgent::new(
                &demos, variant, &cfg.dmp, &cfg.hgcil, cfg.seed,
            )?))
        }
    }
}

/// The `local` environment of `cfg.task` with the IL agent of `cfg.method`, Algorithm 1 in its
/// initial state (flag 0), seeded with `cfg.seed`.
pub fn build_env(
    cfg: &LearnerConfig,
    controller_cfg: &ControllerConfig,
) -> anyhow::Result<LocalInsertionEnv> {
    let task = sim::load_task(&cfg.task)?;
    let subgoals = subgoal_policy(cfg, &task)?;
    LocalInsertionEnv::new(
        task,
        controller_cfg,
        cfg.reward.clone(),
        ModularLearning::new(&cfg.modular),
        subgoals,
        cfg.seed,
    )
}

/// Loads the newest checkpoint under `root` into `trainer` (`Ok(None)` if there is none) and
/// makes the next step start a new episode: the environment's snapshot restores Algorithm 1's
/// state and the episode counter, not the simulator mid-episode (see
/// [`LocalInsertionEnv::snapshot`](crate::env::Environment::snapshot)).
pub fn resume_latest(
    trainer: &mut Trainer<LocalInsertionEnv>,
    root: &Path,
) -> anyhow::Result<Option<PathBuf>> {
    let dir = trainer.resume_latest(root)?;
    if dir.is_some() {
        trainer.needs_reset = true;
    }
    Ok(dir)
}
