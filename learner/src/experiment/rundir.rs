//! What an experiment reads from a run directory written by `learner train` (and
//! `learner eval --json`), whichever machine wrote it: whether the run is finished, its episode
//! log and its evaluation.

use super::spec::{EvalCheckpoint, EvalSpec, PlannedRun};
use crate::insertion::metrics::EpisodeRecord;
use crate::insertion::run::EpisodeRow;
use anyhow::Context;
use serde::Deserialize;
use shared::config::LearnerConfig;
use std::path::Path;

/// The learner config a run was started with (written by the experiment before the start).
pub const RUN_CONFIG: &str = "run-config.toml";
/// The controller config a run was started with.
pub const RUN_CONTROLLER: &str = "run-controller.toml";
/// Output of `learner train` (appended on every start).
pub const TRAIN_LOG: &str = "train.log";
/// Output of `learner eval`.
pub const EVAL_LOG: &str = "eval.log";
/// Machine-readable evaluation (`learner eval --json`).
pub const EVAL_JSON: &str = "eval.json";

/// Where a planned run stands.
#[derive(Debug, Clone, PartialEq)]
pub enum RunState {
    /// No run directory (or one without a checkpoint): trains from scratch.
    New,
    /// Has a checkpoint but has not reached its steps: resumes.
    Unfinished,
    /// `summary.json` reports the planned steps, not interrupted.
    Finished { steps: u64 },
    /// The directory holds a different run; it is left alone.
    Conflict(String),
}

#[derive(Debug, Deserialize)]
struct Summary {
    steps: u64,
    #[serde(default)]
    interrupted: bool,
}

/// The run's config with the steps budget taken out, to compare a run directory with the plan
/// (a run may be continued to a larger budget).
fn without_budget(cfg: &LearnerConfig) -> LearnerConfig {
    LearnerConfig {
        total_steps: 0,
        checkpoint_every: 0,
        ..cfg.clone()
    }
}

/// The run's config as `learner train` resolves it (its SAC settings filled from
/// `[exploration]`), without the budget. A directory made by `learner train` directly holds the
/// resolved `config.toml`, the plan holds the config before resolution; resolving is idempotent,
/// so both sides are resolved before they are compared. A config that does not resolve is
/// compared as it is (and then differs from a valid plan).
fn comparable(cfg: &LearnerConfig) -> LearnerConfig {
    let mut cfg = without_budget(cfg);
    let dim = crate::insertion::build::action_dim(cfg.method);
    if let Ok(sac) = crate::insertion::build::resolve_sac_config_for_dim(&cfg, dim) {
        cfg.sac = sac;
    }
    cfg
}

/// Inspects `dir` for the planned run `run`. The directory's run is compared with the plan by
/// the config the experiment gave `learner train` (`run-config.toml`), or, in a directory made
/// otherwise, by train's resolved `config.toml`.
pub fn inspect(dir: &Path, run: &PlannedRun) -> RunState {
    let given = dir.join(RUN_CONFIG);
    let config_path = if given.exists() {
        given
    } else {
        dir.join("config.toml")
    };
    if config_path.exists() {
        match shared::config::load_run_config(&config_path) {
            Ok(cfg) if comparable(&cfg) != comparable(&run.config) => {
                return RunState::Conflict(format!(
                    "{} holds a run with a different config than the spec plans for `{}`; \
                     move it away or use another --out",
                    dir.display(),
                    run.name
                ));
            }
            Ok(_) => {}
            Err(e) => return RunState::Conflict(format!("{e}")),
        }
    }
    let summary = std::fs::read_to_string(dir.join("summary.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<Summary>(&t).ok());
    match summary {
        Some(s) if !s.interrupted && s.steps >= run.config.total_steps => {
            RunState::Finished { steps: s.steps }
        }
        _ if dir.join("checkpoints").exists() => RunState::Unfinished,
        _ => RunState::New,
    }
}

/// One start-pose group of `eval.json` (`learner::insertion::eval::GroupResult`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EvalGroup {
    pub group: EvalGroupBounds,
    pub trials: u32,
    pub successes: u32,
    pub collisions: u32,
    pub mean_success_steps: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EvalGroupBounds {
    pub distance_m: [f64; 2],
    pub pitch_deg: [f64; 2],
}

/// The fields of `eval.json` (`learner::insertion::eval::EvalReport`) the report uses.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct EvalData {
    pub checkpoint_steps: u64,
    /// Absent in evaluations written before `learner eval` could choose the best checkpoint.
    #[serde(default)]
    pub checkpoint_is_best: bool,
    pub trials_per_group: u32,
    pub eval_seed: u64,
    /// Absent in evaluations written before `learner eval --policy`: those were deterministic.
    #[serde(default)]
    pub policy: shared::config::EvalPolicy,
    /// The nominal controller acted, not the policy (`learner eval --nominal`): never what a
    /// spec's evaluation asks for.
    #[serde(default)]
    pub nominal_controller: bool,
    /// The run chose its best checkpoint by validation checks (absent before `[validation]`:
    /// by the training window).
    #[serde(default)]
    pub best_by_validation: bool,
    pub groups: Vec<EvalGroup>,
}

impl EvalData {
    pub fn load(path: &Path) -> anyhow::Result<EvalData> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }

    /// Whether this evaluation is of the checkpoint the spec asks for (the final one, of
    /// `steps` steps, or the run's current best, at `best_step`) with the spec's protocol, and
    /// the policy it names for a run with `config`.
    pub fn matches(
        &self,
        steps: u64,
        best_step: Option<u64>,
        eval: &EvalSpec,
        config: &LearnerConfig,
    ) -> bool {
        let checkpoint = match eval.checkpoint {
            EvalCheckpoint::Last => self.checkpoint_steps == steps && !self.checkpoint_is_best,
            EvalCheckpoint::Best => {
                self.checkpoint_is_best && Some(self.checkpoint_steps) == best_step
            }
        };
        checkpoint
            && self.trials_per_group == eval.episodes_per_group
            && self.eval_seed == eval.seed
            && self.policy == eval.policy.for_run(config)
            && !self.nominal_controller
    }
}

/// The step of the run's best checkpoint, from its `summary.json` (written by `learner train`).
pub fn best_step(dir: &Path) -> Option<u64> {
    let text = std::fs::read_to_string(dir.join("summary.json")).ok()?;
    let summary: serde_json::Value = serde_json::from_str(&text).ok()?;
    summary.get("best_step")?.as_u64()
}

/// Whether the run directory holds an evaluation of the checkpoint the spec asks for (the
/// final one has `steps` steps).
pub fn has_eval(dir: &Path, steps: u64, eval: &EvalSpec, config: &LearnerConfig) -> bool {
    EvalData::load(&dir.join(EVAL_JSON))
        .is_ok_and(|e| e.matches(steps, best_step(dir), eval, config))
}

/// A finished run as the report uses it.
#[derive(Debug, Clone)]
pub struct RunData {
    pub run: PlannedRun,
    /// Episodes ending within the planned budget.
    pub rows: Vec<EpisodeRow>,
    pub records: Vec<EpisodeRecord>,
    /// `None` if not evaluated (or evaluated with another protocol or checkpoint).
    pub eval: Option<EvalData>,
}

/// Reads a finished run's `episodes.csv` and, when `eval` is given, its `eval.json`.
pub fn load_run(
    dir: &Path,
    run: &PlannedRun,
    steps: u64,
    eval: Option<&EvalSpec>,
) -> anyhow::Result<RunData> {
    let csv_path = dir.join("episodes.csv");
    let mut reader = csv::Reader::from_path(&csv_path)
        .with_context(|| format!("reading {}", csv_path.display()))?;
    let mut rows = Vec::new();
    for (i, row) in reader.deserialize::<EpisodeRow>().enumerate() {
        let row = row.with_context(|| format!("{}: row {}", csv_path.display(), i + 2))?;
        if row.end_step <= run.config.total_steps {
            rows.push(row);
        }
    }
    let records = rows.iter().map(EpisodeRow::record).collect();
    let eval = match eval {
        Some(spec) => EvalData::load(&dir.join(EVAL_JSON))
            .ok()
            .filter(|e| e.matches(steps, best_step(dir), spec, &run.config)),
        None => None,
    };
    Ok(RunData {
        run: run.clone(),
        rows,
        records,
        eval,
    })
}

#[cfg(test)]
mod tests {
    use super::super::spec::EvalPolicyChoice;
    use super::*;

    fn eval_at(checkpoint_steps: u64, checkpoint_is_best: bool) -> EvalData {
        EvalData {
            checkpoint_steps,
            checkpoint_is_best,
            trials_per_group: 20,
            eval_seed: 1_000_000,
            policy: shared::config::EvalPolicy::Deterministic,
            nominal_controller: false,
            best_by_validation: false,
            groups: vec![],
        }
    }

    #[test]
    fn an_evaluation_matches_only_the_checkpoint_the_spec_asks_for() {
        let cfg = LearnerConfig::default();
        let last = EvalSpec::default();
        assert_eq!(last.checkpoint, EvalCheckpoint::Last);
        let best = EvalSpec {
            checkpoint: EvalCheckpoint::Best,
            ..EvalSpec::default()
        };
        // The final checkpoint (30,000 steps) of a run whose best is at 12,000.
        assert!(eval_at(30_000, false).matches(30_000, Some(12_000), &last, &cfg));
        assert!(!eval_at(30_000, false).matches(30_000, Some(12_000), &best, &cfg));
        assert!(eval_at(12_000, true).matches(30_000, Some(12_000), &best, &cfg));
        assert!(!eval_at(12_000, true).matches(30_000, Some(12_000), &last, &cfg));
        // A best that a longer run has since replaced is stale.
        assert!(!eval_at(12_000, true).matches(40_000, Some(35_000), &best, &cfg));
        // Another protocol never matches.
        let fewer = EvalSpec {
            episodes_per_group: 5,
            ..last.clone()
        };
        assert!(!eval_at(30_000, false).matches(30_000, None, &fewer, &cfg));
        let stochastic = EvalSpec {
            policy: EvalPolicyChoice::Stochastic,
            ..last.clone()
        };
        assert!(!eval_at(30_000, false).matches(30_000, None, &stochastic, &cfg));
        // Nor does the nominal controller's evaluation of the same checkpoint.
        let nominal = EvalData {
            nominal_controller: true,
            ..eval_at(30_000, false)
        };
        assert!(!nominal.matches(30_000, None, &last, &cfg));
    }

    /// With `policy = "validation"` an evaluation is current when it ran the policy of the
    /// run's own checks: deterministic for the default config, stochastic for a run validated
    /// stochastically, deterministic again for a run without checks.
    #[test]
    fn a_validation_policy_evaluation_follows_each_runs_checks() {
        use shared::config::EvalPolicy;
        let by_validation = EvalSpec {
            policy: EvalPolicyChoice::Validation,
            ..EvalSpec::default()
        };
        let deterministic = eval_at(30_000, false);
        let stochastic_eval = EvalData {
            policy: EvalPolicy::Stochastic,
            ..eval_at(30_000, false)
        };
        let default_run = LearnerConfig::default();
        assert!(deterministic.matches(30_000, None, &by_validation, &default_run));
        assert!(!stochastic_eval.matches(30_000, None, &by_validation, &default_run));

        let mut stochastic_run = LearnerConfig::default();
        stochastic_run.validation.policy = EvalPolicy::Stochastic;
        assert!(stochastic_eval.matches(30_000, None, &by_validation, &stochastic_run));
        assert!(!deterministic.matches(30_000, None, &by_validation, &stochastic_run));

        let mut unchecked_run = stochastic_run.clone();
        unchecked_run.validation.episodes = 0;
        assert!(deterministic.matches(30_000, None, &by_validation, &unchecked_run));
    }

    fn planned(config: LearnerConfig) -> PlannedRun {
        PlannedRun {
            name: "l-a4-admp-s0".to_owned(),
            group: super::super::spec::GroupKey {
                task: config.task.clone(),
                method: "admp".to_owned(),
                variant: None,
            },
            seed: config.seed,
            config,
        }
    }

    /// A run made by `learner train --config` (as the README's commands do) is recognised as
    /// the plan's run, although its `config.toml` holds the SAC settings that `[exploration]`
    /// filled in, and a run with another setting, or from before a default changed, is still a
    /// conflict.
    #[test]
    fn a_run_trained_directly_matches_its_plan_by_the_resolved_config() {
        let shipped = shared::workspace_root().join("configs/learner.toml");
        let mut plan: LearnerConfig = shared::config::load(shipped).unwrap();
        plan.task = "l-a4".to_owned();
        plan.method = shared::config::Method::Admp;
        plan.total_steps = 55_000;
        let run = planned(plan.clone());

        let mut trained = plan.clone();
        trained.sac = crate::insertion::build::resolve_sac_config_for_dim(
            &plan,
            crate::insertion::build::action_dim(plan.method),
        )
        .unwrap();
        assert_ne!(
            trained.sac, plan.sac,
            "the shipped config must resolve to other SAC values"
        );
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("config.toml"),
            toml::to_string(&trained).unwrap(),
        )
        .unwrap();
        std::fs::write(
            dir.path().join("summary.json"),
            r#"{"steps": 55000, "interrupted": false}"#,
        )
        .unwrap();
        assert_eq!(
            inspect(dir.path(), &run),
            RunState::Finished { steps: 55_000 }
        );

        let config_without = |key: &str| -> String {
            toml::to_string(&trained)
                .unwrap()
                .lines()
                .filter(|l| !l.starts_with(key))
                .map(|l| format!("{l}\n"))
                .collect()
        };
        // A run from before the bound on the subgoal's rotation (no such key in its
        // config.toml) trained without one: not the plan's run, whose default bound is 5 deg.
        std::fs::write(
            dir.path().join("config.toml"),
            config_without("max_subgoal_rotation_deg"),
        )
        .unwrap();
        assert!(matches!(inspect(dir.path(), &run), RunState::Conflict(_)));
        // Nor is one from before the stall retreat was the default (no `after_steps`).
        assert_eq!(trained.retreat.after_steps, 20);
        std::fs::write(
            dir.path().join("config.toml"),
            config_without("after_steps"),
        )
        .unwrap();
        assert!(matches!(inspect(dir.path(), &run), RunState::Conflict(_)));
        // Nor one from before the retreat was left to evaluation (no `in_training`: it
        // retreated in training too).
        assert!(!trained.retreat.in_training);
        std::fs::write(
            dir.path().join("config.toml"),
            config_without("in_training"),
        )
        .unwrap();
        assert!(matches!(inspect(dir.path(), &run), RunState::Conflict(_)));

        let mut other = trained.clone();
        other.modular.kappa += 7;
        std::fs::write(
            dir.path().join("config.toml"),
            toml::to_string(&other).unwrap(),
        )
        .unwrap();
        assert!(matches!(inspect(dir.path(), &run), RunState::Conflict(_)));
    }

    #[test]
    fn the_best_step_comes_from_the_summary() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(best_step(dir.path()), None);
        std::fs::write(
            dir.path().join("summary.json"),
            r#"{"steps": 30000, "best_step": 12345}"#,
        )
        .unwrap();
        assert_eq!(best_step(dir.path()), Some(12345));
    }
}
