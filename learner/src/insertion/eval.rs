//! The evaluation protocol of the paper's Table 1: the trained policy, deterministic
//! (tanh(mu)), is run from start poses in four groups that partition the task's start
//! distribution (near / far x small / large pitch), `trials` episodes each, and each group
//! reports its success rate and the average number of steps of its successful trials.
//!
//! Groups split the task's distance range at 30 mm and its pitch range at 20 deg (the paper's
//! boundaries: 15-30 / 30-45 mm x 10-20 / 20-30 deg), clipped to the task's configured ranges;
//! where a paper boundary does not lie strictly inside the task's range (l-a4 starts at 30 mm),
//! the range is split at its midpoint instead, so every group is a non-empty interval. Poses are
//! drawn by the simulator's own sampler ([`sim::Sim::sample_start_pose`]) with the task's start
//! distribution narrowed to the group, so the approach cone and the fixture-clearance redraws
//! are those of training.
//!
//! Trial `k` of group `g` (both from 0) resets the environment with seed
//! `seed + g * trials + k`: a fresh simulator, so every trial is reproducible on its own.
//! During evaluation Algorithm 1's state is not updated: the DMP parameters are the frozen ones
//! if the checkpoint has them, else the deterministic action's at each trial's first step.
//!
//! [`EvalActor`] can put the nominal controller in the policy's place (`learner eval --nominal`)
//! and freeze a given DMP vector (`--dmp`): the same trials, so a learned controller and the
//! trajectory it was learned on can be told apart.

use super::build::{build_insertion_env, method_name, skill_cache_dir};
use super::env::{EpisodeEnd, InsertionEnv};
use super::modular::DMP_PARAMS;
use super::run::BestCheckpoint;
use super::trace::{TraceRow, TrialId};
use crate::env::Environment;
use crate::sac::rng::Stream;
use crate::sac::{Sac, Trainer, checkpoint, streams};
use anyhow::Context;
use shared::config::{ControllerConfig, EvalPolicy, StartDistribution};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The paper's distance boundary between near and far starts, m.
pub const PAPER_DISTANCE_SPLIT_M: f64 = 0.030;
/// The paper's pitch boundary between small and large pitch, deg.
pub const PAPER_PITCH_SPLIT_DEG: f64 = 20.0;

/// One start-pose group: a sub-box of the task's start distribution.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StartGroup {
    /// Distance from the target, m: `[min, max]`.
    pub distance_m: [f64; 2],
    /// Pitch relative to the target orientation, deg: `[min, max]`.
    pub pitch_deg: [f64; 2],
}

impl StartGroup {
    /// The task's distribution narrowed to this group (approach direction and cone unchanged).
    pub fn restrict(&self, start: &StartDistribution) -> StartDistribution {
        StartDistribution {
            distance_min: self.distance_m[0],
            distance_max: self.distance_m[1],
            pitch_min_deg: self.pitch_deg[0],
            pitch_max_deg: self.pitch_deg[1],
            ..start.clone()
        }
    }
}

fn split(lo: f64, hi: f64, paper: f64) -> f64 {
    if lo < paper && paper < hi {
        paper
    } else {
        0.5 * (lo + hi)
    }
}

/// The four groups partitioning `start`: (near, small pitch), (near, large pitch),
/// (far, small pitch), (far, large pitch).
pub fn start_groups(start: &StartDistribution) -> Vec<StartGroup> {
    let (d0, d1) = (start.distance_min, start.distance_max);
    let (p0, p1) = (start.pitch_min_deg, start.pitch_max_deg);
    let ds = split(d0, d1, PAPER_DISTANCE_SPLIT_M);
    let ps = split(p0, p1, PAPER_PITCH_SPLIT_DEG);
    let mut groups = Vec::with_capacity(4);
    for distance_m in [[d0, ds], [ds, d1]] {
        for pitch_deg in [[p0, ps], [ps, p1]] {
            groups.push(StartGroup {
                distance_m,
                pitch_deg,
            });
        }
    }
    groups
}

/// What one group's trials gave.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct GroupResult {
    pub group: StartGroup,
    pub trials: u32,
    pub successes: u32,
    pub collisions: u32,
    /// Mean episode length (RL steps, 20 Hz) of the successful trials; `None` if none succeeded.
    pub mean_success_steps: Option<f64>,
    /// Stall retreats over the group's trials (`[retreat]`; 0 when it is off).
    pub retreats: u32,
}

impl GroupResult {
    /// Successes / trials, in [0, 1].
    pub fn success_rate(&self) -> f64 {
        f64::from(self.successes) / f64::from(self.trials.max(1))
    }
}

/// What chooses the actions of an evaluation's trials.
#[derive(Debug, Clone, PartialEq)]
pub enum EvalActions {
    /// The agent's policy, deterministic or stochastic.
    Policy(EvalPolicy),
    /// The same action (agent scale, [-1, 1]) at every step of every trial.
    Constant(Vec<f32>),
}

/// Runs the protocol with `agent` on `env`: `trials` episodes per group of [`start_groups`] of
/// the env's task, with the actions `actions` says (a stochastic trial's noise is seeded by the
/// trial's seed, from a stream of its own). The env's start distribution and evaluation mode, and
/// the agent's training noise stream, are restored afterwards. With `trace`, every trial's reset
/// and steps are appended to it ([`super::trace`]).
pub fn evaluate_groups(
    agent: &mut Sac,
    env: &mut InsertionEnv,
    trials: u32,
    seed: u64,
    actions: &EvalActions,
    mut trace: Option<&mut Vec<TraceRow>>,
) -> anyhow::Result<Vec<GroupResult>> {
    let training_noise = agent.noise_rng.clone();
    let original = env.task().start.clone();
    let o = env.observation_spec().dim();
    let a = env.action_spec().dim();
    let (mut obs, mut action, mut env_action) = (vec![0.0; o], vec![0.0; a], vec![0.0; a]);
    if let EvalActions::Constant(constant) = actions {
        anyhow::ensure!(
            constant.len() == a,
            "the constant action has {} components; the environment's action has {a}",
            constant.len()
        );
    }
    env.set_evaluation(true);
    let mut results = Vec::new();
    let outcome = (|| -> anyhow::Result<()> {
        for (g, group) in start_groups(&original).into_iter().enumerate() {
            env.set_start_distribution(group.restrict(&original));
            let (mut successes, mut collisions, mut steps, mut retreats) = (0u32, 0u32, 0u64, 0);
            for k in 0..trials {
                let trial_seed = seed.wrapping_add(g as u64 * u64::from(trials) + u64::from(k));
                env.reset(Some(trial_seed), &mut obs)
                    .with_context(|| format!("group {} trial {k}: reset", g + 1))?;
                agent.noise_rng = Stream::new(trial_seed, streams::EVAL_NOISE);
                let id = TrialId {
                    group: g as u32 + 1,
                    trial: k + 1,
                    seed: trial_seed,
                };
                if let Some(rows) = trace.as_deref_mut() {
                    rows.push(TraceRow::new(id, 0, &env.step_state(), None, 0.0, None));
                }
                for step in 1.. {
                    match actions {
                        EvalActions::Policy(policy) => {
                            agent.act(&obs, *policy == EvalPolicy::Deterministic, &mut action)
                        }
                        EvalActions::Constant(constant) => action.copy_from_slice(constant),
                    }
                    env.action_spec().unscale(&action, &mut env_action);
                    let t = env
                        .step(&env_action, &mut obs)
                        .with_context(|| format!("group {} trial {k}: step", g + 1))?;
                    let done = t.terminated || t.truncated;
                    if let Some(rows) = trace.as_deref_mut() {
                        let end = env.last_episode().filter(|_| done).map(|s| s.end);
                        rows.push(TraceRow::new(
                            id,
                            step,
                            &env.step_state(),
                            Some(&env_action),
                            t.reward,
                            end,
                        ));
                    }
                    if done {
                        break;
                    }
                }
                let summary = env
                    .last_episode()
                    .context("episode ended without a summary")?;
                retreats += summary.retreats;
                match summary.end {
                    EpisodeEnd::Success => {
                        successes += 1;
                        steps += u64::from(summary.steps);
                    }
                    EpisodeEnd::Collision => collisions += 1,
                    EpisodeEnd::TimeLimit => {}
                }
            }
            results.push(GroupResult {
                group,
                trials,
                successes,
                collisions,
                mean_success_steps: (successes > 0).then(|| steps as f64 / f64::from(successes)),
                retreats,
            });
        }
        Ok(())
    })();
    env.set_start_distribution(original);
    env.set_evaluation(false);
    agent.noise_rng = training_noise;
    outcome?;
    Ok(results)
}

/// Where the evaluated DMP parameters came from.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub enum DmpSource {
    /// The method adapts no DMP (`none`, `demo`, `vanilla`).
    NotUsed,
    /// Algorithm 1's frozen parameters from the checkpoint.
    Frozen([f64; DMP_PARAMS]),
    /// With `[modular] pitch_bins` > 1: each start-pitch bin's frozen parameters, lowest pitch
    /// first; a bin with none uses its trials' first actions (the deterministic action's, or
    /// the nominal controller's zeros).
    FrozenPerBin(Vec<Option<[f64; DMP_PARAMS]>>),
    /// The deterministic action's DMP dimensions at each trial's first step.
    DeterministicAction,
    /// Given to `learner eval` (`--dmp`), or zero for the nominal controller of a checkpoint
    /// with no frozen vector.
    Given([f64; DMP_PARAMS]),
}

/// Who acts in an evaluated run's trials, and with which DMP parameters.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EvalActor {
    /// How the checkpoint's policy acts (unused with `nominal`).
    pub policy: EvalPolicy,
    /// The nominal controller in the policy's place: no motion offset, the base gains and
    /// `exploration.nominal_selection` (what `exploration.from_nominal` starts SAC at), the
    /// DMP parameters those Algorithm 1 froze in the checkpoint (or `dmp`, or zero).
    pub nominal: bool,
    /// These DMP parameters frozen for every trial, in place of the checkpoint's.
    pub dmp: Option<[f64; DMP_PARAMS]>,
    /// This bound on the subgoal's rotation (deg, 0: none) in place of the run's
    /// `hgcil.max_subgoal_rotation_deg`; the IL agent's skill policies stay the run's.
    pub max_subgoal_rotation_deg: Option<f64>,
    /// This `retreat.after_steps` (0: no stall retreat) in place of the run's; the retreat's
    /// other settings stay the run's.
    pub retreat_after_steps: Option<u32>,
}

/// `; label: setting` for a setting of the evaluation (`None`: off), with the one the run
/// trained with where they differ; nothing where both are off.
fn setting_note(label: &str, [now, trained]: [Option<String>; 2]) -> String {
    let name = |v: &Option<String>| v.clone().unwrap_or_else(|| "none".to_owned());
    if now != trained {
        format!(
            "; {label}: {} (trained with {})",
            name(&now),
            name(&trained)
        )
    } else if now.is_some() {
        format!("; {label}: {}", name(&now))
    } else {
        String::new()
    }
}

fn format_vector(p: &[f64]) -> String {
    p.iter()
        .map(|v| format!("{v:.3}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// An evaluated run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct EvalReport {
    pub task: String,
    pub method: String,
    pub seed: u64,
    pub checkpoint: PathBuf,
    /// The checkpoint is the run's best policy (`<run>/best/`).
    pub checkpoint_is_best: bool,
    /// The run chose its best policy by validation checks (`[validation]`), not by training
    /// success.
    pub best_by_validation: bool,
    /// Training steps of the checkpoint.
    pub checkpoint_steps: u64,
    pub trials_per_group: u32,
    pub eval_seed: u64,
    pub policy: EvalPolicy,
    /// The nominal controller acted, not the checkpoint's policy (`policy` is then unused).
    pub nominal_controller: bool,
    pub dmp: DmpSource,
    /// The bound on the subgoal's rotation the trials ran with (deg, 0: none), and the one the
    /// run trained with.
    pub max_subgoal_rotation_deg: f64,
    pub trained_max_subgoal_rotation_deg: f64,
    /// `retreat.after_steps` of the trials (0: no stall retreat), and the one the run trained
    /// with.
    pub retreat_after_steps: u32,
    pub trained_retreat_after_steps: u32,
    pub groups: Vec<GroupResult>,
}

impl EvalReport {
    /// The report as a Markdown section: a header line, the protocol, and one table row per group
    /// plus the total.
    pub fn markdown(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# Evaluation: {} / {} / seed {}\n",
            self.task, self.method, self.seed
        );
        let dmp = match &self.dmp {
            DmpSource::NotUsed => "not used by this method".to_owned(),
            DmpSource::Frozen(p) => format!("frozen by Algorithm 1 [{}]", format_vector(p)),
            DmpSource::FrozenPerBin(bins) => {
                let each: Vec<String> = bins
                    .iter()
                    .enumerate()
                    .map(|(b, p)| match p {
                        Some(p) => format!("bin {} [{}]", b + 1, format_vector(p)),
                        None => format!("bin {} none frozen (the first action's)", b + 1),
                    })
                    .collect();
                format!(
                    "frozen by Algorithm 1 per start-pitch bin (lowest pitch first): {}",
                    each.join("; ")
                )
            }
            DmpSource::DeterministicAction => "the deterministic action's".to_owned(),
            DmpSource::Given(p) => format!("given [{}]", format_vector(p)),
        };
        let actor = if self.nominal_controller {
            "the nominal controller (no motion offset, base gains; not the learned policy)"
                .to_owned()
        } else {
            format!("{} policy", self.policy.name())
        };
        let rotation = setting_note(
            "subgoal rotation bound",
            [
                self.max_subgoal_rotation_deg,
                self.trained_max_subgoal_rotation_deg,
            ]
            .map(|deg| (deg > 0.0).then(|| format!("{deg} deg"))),
        );
        let retreat = setting_note(
            "stall retreat",
            [self.retreat_after_steps, self.trained_retreat_after_steps]
                .map(|after| (after > 0).then(|| format!("after {after} stalled steps"))),
        );
        let _ = writeln!(
            s,
            "Checkpoint `{}` ({} training steps{}); {actor}, {} trials per start-pose \
             group, seed {}; DMP parameters: {dmp}{rotation}{retreat}.\n",
            self.checkpoint.display(),
            self.checkpoint_steps,
            if self.checkpoint_is_best && self.best_by_validation {
                ", the best validation success rate"
            } else if self.checkpoint_is_best {
                ", the best training success rate"
            } else {
                ""
            },
            self.trials_per_group,
            self.eval_seed
        );
        s.push_str(
            "| group | distance (mm) | pitch (deg) | trials | success rate | avg steps (successes) | collisions |\n",
        );
        s.push_str("| --- | --- | --- | --- | --- | --- | --- |\n");
        let steps = |m: Option<f64>| m.map_or("-".to_owned(), |v| format!("{v:.1}"));
        for (i, r) in self.groups.iter().enumerate() {
            let _ = writeln!(
                s,
                "| {} | {:.0}-{:.0} | {:.0}-{:.0} | {} | {:.2} | {} | {} |",
                i + 1,
                r.group.distance_m[0] * 1e3,
                r.group.distance_m[1] * 1e3,
                r.group.pitch_deg[0],
                r.group.pitch_deg[1],
                r.trials,
                r.success_rate(),
                steps(r.mean_success_steps),
                r.collisions
            );
        }
        let trials: u32 = self.groups.iter().map(|r| r.trials).sum();
        let successes: u32 = self.groups.iter().map(|r| r.successes).sum();
        let collisions: u32 = self.groups.iter().map(|r| r.collisions).sum();
        let step_sum: f64 = self
            .groups
            .iter()
            .filter_map(|r| r.mean_success_steps.map(|m| m * f64::from(r.successes)))
            .sum();
        let _ = writeln!(
            s,
            "| all | | | {trials} | {:.2} | {} | {collisions} |",
            f64::from(successes) / f64::from(trials.max(1)),
            steps((successes > 0).then(|| step_sum / f64::from(successes)))
        );
        if self.retreat_after_steps > 0 {
            let each: Vec<String> = self.groups.iter().map(|r| r.retreats.to_string()).collect();
            let _ = writeln!(
                s,
                "\nStall retreats per group (all trials): {}.",
                each.join(" / ")
            );
        }
        s
    }
}

/// Which of a run's checkpoints `learner eval` evaluates.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CheckpointChoice {
    /// The best policy by training success (`<run>/best/`), else the newest checkpoint.
    BestOrLast,
    /// The best policy by training success; an error if the run has none.
    Best,
    /// The newest checkpoint under `<run>/checkpoints/` (the end of training).
    Last,
    /// A checkpoint directory given by path.
    Dir(PathBuf),
}

impl CheckpointChoice {
    /// `best`, `last`, or a checkpoint directory's path.
    pub fn parse(s: &str) -> Self {
        match s {
            "best" => Self::Best,
            "last" => Self::Last,
            _ => Self::Dir(PathBuf::from(s)),
        }
    }
}

/// The checkpoint directory `choice` names in the run directory `run`, and whether it is the
/// run's best policy.
pub fn choose_checkpoint(run: &Path, choice: &CheckpointChoice) -> anyhow::Result<(PathBuf, bool)> {
    let best_root = BestCheckpoint::root_of(run);
    let last_root = run.join("checkpoints");
    let best = || checkpoint::latest(&best_root);
    let last = || -> anyhow::Result<PathBuf> {
        checkpoint::latest(&last_root)?
            .with_context(|| format!("no checkpoint under {}", last_root.display()))
    };
    Ok(match choice {
        CheckpointChoice::BestOrLast => match best()? {
            Some(dir) => (dir, true),
            None => (last()?, false),
        },
        CheckpointChoice::Best => (
            best()?.with_context(|| {
                format!(
                    "no best checkpoint under {} (written once 20 training episodes were logged; \
                     `--checkpoint last` evaluates the end of training)",
                    best_root.display()
                )
            })?,
            true,
        ),
        CheckpointChoice::Last => (last()?, false),
        CheckpointChoice::Dir(dir) => {
            anyhow::ensure!(
                dir.join("meta.json").is_file(),
                "{} is not a checkpoint directory (it has no meta.json)",
                dir.display()
            );
            (dir.clone(), dir.parent() == Some(best_root.as_path()))
        }
    })
}

/// Evaluates a checkpoint of the run directory `run` (`choice`): reads its resolved
/// `config.toml` and `controller.toml`, rebuilds the environment and IL agent with
/// [`build_insertion_env`] (the run's `env`: an `ipc` run is evaluated through its daemon, which
/// must be running), loads the checkpoint (which restores Algorithm 1's state) and runs
/// [`evaluate_groups`] with `actor`, tracing the trials into `trace` if given.
pub fn evaluate_run(
    run: &Path,
    choice: &CheckpointChoice,
    trials: u32,
    seed: u64,
    actor: &EvalActor,
    trace: Option<&mut Vec<TraceRow>>,
) -> anyhow::Result<EvalReport> {
    anyhow::ensure!(trials > 0, "trials per group must be at least 1");
    let mut cfg = shared::config::load_run_config(run.join("config.toml"))?;
    let trained_max_subgoal_rotation_deg = cfg.hgcil.max_subgoal_rotation_deg;
    let trained_retreat_after_steps = cfg.retreat.during_training().after_steps;
    if let Some(after) = actor.retreat_after_steps {
        cfg.retreat.after_steps = after;
    }
    if let Some(deg) = actor.max_subgoal_rotation_deg {
        anyhow::ensure!(
            deg.is_finite() && (0.0..=180.0).contains(&deg),
            "--max-subgoal-rotation-deg {deg} is out of range [0, 180]"
        );
        cfg.hgcil.max_subgoal_rotation_deg = deg;
    }
    let controller_cfg: ControllerConfig = shared::config::load(run.join("controller.toml"))?;
    let (dir, is_best) = choose_checkpoint(run, choice)?;
    let env = build_insertion_env(&cfg, &controller_cfg, Some(&skill_cache_dir(run)))?;
    let uses_dmp = env.action_spec().dim() > shared::messages::CONTROLLER_ACTION_DIM;
    let sac = super::build::resolve_sac_config(&cfg, &env)?;
    let mut trainer = Trainer::new(env, &sac, cfg.seed);
    trainer
        .load_checkpoint(&dir)
        .with_context(|| format!("loading {}", dir.display()))?;
    let vectors = trainer.env.modular().frozen_vectors();
    let frozen = match vectors.as_slice() {
        [only] => *only,
        _ => None,
    };
    let per_bin = (vectors.len() > 1 && vectors.iter().any(Option::is_some)).then_some(vectors);
    anyhow::ensure!(
        uses_dmp || actor.dmp.is_none(),
        "--dmp: method {} of this run adapts no DMP parameters",
        method_name(cfg.method)
    );
    let given = actor.dmp.or_else(|| {
        (actor.nominal && frozen.is_none() && per_bin.is_none()).then_some([0.0; DMP_PARAMS])
    });
    let dmp = match (uses_dmp, given, frozen, per_bin) {
        (false, ..) => DmpSource::NotUsed,
        (true, Some(p), ..) => {
            trainer.env.freeze_dmp(p);
            DmpSource::Given(p)
        }
        (true, None, Some(p), _) => DmpSource::Frozen(p),
        (true, None, None, Some(bins)) => DmpSource::FrozenPerBin(bins),
        (true, None, None, None) => DmpSource::DeterministicAction,
    };
    let actions = if actor.nominal {
        EvalActions::Constant(
            trainer
                .env
                .nominal_action(&cfg.exploration.nominal_selection)
                .iter()
                .map(|&v| v as f32)
                .collect(),
        )
    } else {
        EvalActions::Policy(actor.policy)
    };
    let groups = evaluate_groups(
        &mut trainer.agent,
        &mut trainer.env,
        trials,
        seed,
        &actions,
        trace,
    )?;
    Ok(EvalReport {
        task: cfg.task.clone(),
        method: method_name(cfg.method).to_owned(),
        seed: cfg.seed,
        checkpoint: dir,
        checkpoint_is_best: is_best,
        best_by_validation: super::validation::Validation::chose_best(run)?,
        checkpoint_steps: trainer.counters.steps,
        trials_per_group: trials,
        eval_seed: seed,
        policy: actor.policy,
        nominal_controller: actor.nominal,
        dmp,
        max_subgoal_rotation_deg: cfg.hgcil.max_subgoal_rotation_deg,
        trained_max_subgoal_rotation_deg,
        retreat_after_steps: cfg.retreat.after_steps,
        trained_retreat_after_steps,
        groups,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_partition_the_start_distribution() {
        let paper = StartDistribution::default(); // 15-45 mm, 10-30 deg
        let g = start_groups(&paper);
        assert_eq!(g.len(), 4);
        assert_eq!(g[0].distance_m, [0.015, 0.030]);
        assert_eq!(g[3].distance_m, [0.030, 0.045]);
        assert_eq!(g[0].pitch_deg, [10.0, 20.0]);
        assert_eq!(g[1].pitch_deg, [20.0, 30.0]);
        // l-a4 starts at 30 mm: the paper's boundary is not inside, split at the midpoint.
        let a4 = StartDistribution {
            distance_min: 0.030,
            ..paper
        };
        let g = start_groups(&a4);
        assert!((g[0].distance_m[1] - 0.0375).abs() < 1e-12);
        for x in &g {
            assert!(x.distance_m[0] < x.distance_m[1] && x.pitch_deg[0] < x.pitch_deg[1]);
        }
    }
}
