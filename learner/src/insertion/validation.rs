//! Validation checks that choose a run's best checkpoint (`[validation]`; docs/learning.md,
//! "Best checkpoint").
//!
//! A check runs the policy (deterministic, or stochastic with `policy = "stochastic"`, as
//! `learner eval --policy` does) on a fixed set of validation start poses, split evenly
//! over [`super::eval::start_groups`] as `learner eval` splits its trials, on a simulator of its
//! own: the training environment's simulator, and with it every training episode, is untouched,
//! so a run with validation is the run without it but for which policy lands in `best/`. Its IL
//! agent is a fresh copy of the training environment's ([`super::subgoal::SubgoalPolicy::fresh_copy`]),
//! not trained a second time.
//! Algorithm 1's state (flag, frozen DMP parameters) is copied from the training environment at
//! every check and not updated by it. Results go to `<run>/validation.csv`, one row per check.

use super::build::{build_env_with_subgoals, build_insertion_env};
use super::env::InsertionEnv;
use super::eval::{EvalActions, GroupResult, evaluate_groups};
use super::run::{BestScore, EpisodeRow, write_csv};
use crate::env::Environment;
use crate::sac::Trainer;
use anyhow::Context;
use shared::config::{ControllerConfig, EnvKind, LearnerConfig, ValidationConfig};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One row of `validation.csv`: a check after a training episode.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ValidationRow {
    /// The training episode after which the check ran.
    pub episode: u64,
    /// Training step of that episode's end (the step of the checkpoint saved if it is the best).
    pub end_step: u64,
    /// That episode's training success rate over the last 20 episodes.
    pub training_success_rate_20: f64,
    pub trials: u32,
    pub successes: u32,
    pub success_rate: f64,
    /// Successes per start-pose group (`learner eval`'s groups 1-4).
    pub group_1: u32,
    pub group_2: u32,
    pub group_3: u32,
    pub group_4: u32,
    pub collisions: u32,
    /// Wall time of the check, s.
    pub seconds: f64,
    /// The check set a new best and its policy was saved under `best/`.
    pub best: bool,
}

impl ValidationRow {
    /// How the check ranks for the best checkpoint: its success rate, ties broken by the
    /// training window at the check ([`BestScore`]).
    pub fn score(&self) -> BestScore {
        BestScore {
            rate: self.success_rate,
            tie_break: self.training_success_rate_20,
        }
    }
}

/// The validation of a training run: its own environment and its log.
pub struct Validation {
    cfg: ValidationConfig,
    /// Built at the first check (the IL agent trains its skill policy, seconds), so a run that
    /// never reaches a check pays nothing.
    env: Option<InsertionEnv>,
    run_cfg: LearnerConfig,
    controller_cfg: ControllerConfig,
    path: PathBuf,
    rows: Vec<ValidationRow>,
}

impl Validation {
    /// The validation of the run in `run_root` that continues from `resumed_steps` (0 for a fresh
    /// run), or `None` when `cfg.validation` is off. Checks logged after `resumed_steps` belong to
    /// training the resume dropped and are removed from the log. An `ipc` run is not validated
    /// (it would need a second controller-rt): a note says so and the best checkpoint is
    /// chosen by training success.
    pub fn open(
        cfg: &LearnerConfig,
        controller_cfg: &ControllerConfig,
        run_root: &Path,
        resumed_steps: u64,
    ) -> anyhow::Result<Option<Self>> {
        if cfg.validation.episodes == 0 {
            return Ok(None);
        }
        if cfg.env == EnvKind::Ipc {
            eprintln!(
                "note: validation checks need a second environment, which `env = \"ipc\"` does \
                 not have; the best checkpoint is chosen by training success"
            );
            return Ok(None);
        }
        let path = Self::path_of(run_root);
        let rows = Self::read(&path)?
            .into_iter()
            .filter(|r| r.end_step <= resumed_steps)
            .collect();
        let validation = Self {
            cfg: cfg.validation.clone(),
            env: None,
            run_cfg: cfg.clone(),
            controller_cfg: controller_cfg.clone(),
            path,
            rows,
        };
        validation.write()?;
        Ok(Some(validation))
    }

    /// `<run>/validation.csv`.
    pub fn path_of(run_root: &Path) -> PathBuf {
        run_root.join("validation.csv")
    }

    /// The rows of a `validation.csv` (none if the file does not exist).
    pub fn read(path: &Path) -> anyhow::Result<Vec<ValidationRow>> {
        if !path.exists() {
            return Ok(Vec::new());
        }
        let mut reader =
            csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
        reader
            .deserialize::<ValidationRow>()
            .enumerate()
            .map(|(i, row)| row.with_context(|| format!("{}: row {}", path.display(), i + 2)))
            .collect()
    }

    fn write(&self) -> anyhow::Result<()> {
        write_csv(
            &self.path,
            &[
                "episode",
                "end_step",
                "training_success_rate_20",
                "trials",
                "successes",
                "success_rate",
                "group_1",
                "group_2",
                "group_3",
                "group_4",
                "collisions",
                "seconds",
                "best",
            ],
            &self.rows,
        )
    }

    /// The checks so far.
    pub fn rows(&self) -> &[ValidationRow] {
        &self.rows
    }

    /// True once a check ran: from then on the run's best checkpoint is validation's (before, it
    /// is the best training window's).
    pub fn has_checked(&self) -> bool {
        !self.rows.is_empty()
    }

    /// True if the run in `run_root` chose its best checkpoint by validation: its
    /// `validation.csv` logs at least one check.
    pub fn chose_best(run_root: &Path) -> anyhow::Result<bool> {
        Ok(!Self::read(&Self::path_of(run_root))?.is_empty())
    }

    /// (step, score) of every check, what [`super::run::BestCheckpoint`] ranks.
    pub fn scores(&self) -> Vec<(u64, BestScore)> {
        self.rows.iter().map(|r| (r.end_step, r.score())).collect()
    }

    /// True if a check is due after the training episode `row`: the training success rate of
    /// its full 20-episode window reaches `min_training_success`, and at least `every_episodes`
    /// episodes passed since the last check.
    pub fn due(&self, row: &EpisodeRow) -> bool {
        due(&self.cfg, self.rows.last().map(|r| r.episode), row)
    }

    /// Runs a check of `trainer`'s current policy after the training episode `row`, logs it
    /// with `best` (whether the caller saves it as the new best, decided by `is_best` from the
    /// check's [`ValidationRow::score`]), and returns the logged row.
    pub fn check(
        &mut self,
        trainer: &mut Trainer<InsertionEnv>,
        row: &EpisodeRow,
        is_best: impl FnOnce(BestScore) -> bool,
    ) -> anyhow::Result<&ValidationRow> {
        let started = Instant::now();
        let state = trainer
            .env
            .snapshot()
            .context("the training environment has no Algorithm 1 state to copy")?;
        let env = match &mut self.env {
            Some(env) => env,
            None => {
                // The training environment's IL agent as it was built is the one a rebuild
                // would train again (same demonstrations, same seed), in 40-300 s here.
                let built = match trainer.env.fresh_subgoals()? {
                    Some(subgoals) => {
                        build_env_with_subgoals(&self.run_cfg, &self.controller_cfg, subgoals)
                            .map(|env| InsertionEnv::Local(Box::new(env)))
                    }
                    None => build_insertion_env(&self.run_cfg, &self.controller_cfg, None),
                };
                self.env
                    .insert(built.context("building the validation environment")?)
            }
        };
        env.restore(&state)
            .context("copying Algorithm 1's state into the validation environment")?;
        let groups = evaluate_groups(
            &mut trainer.agent,
            env,
            self.cfg.trials_per_group(),
            self.cfg.seed,
            &EvalActions::Policy(self.cfg.policy),
            None,
        )
        .context("validation check")?;
        let mut checked = summarise(row, &groups, started.elapsed().as_secs_f64());
        checked.best = is_best(checked.score());
        self.rows.push(checked);
        self.write()?;
        Ok(self.rows.last().expect("just pushed"))
    }
}

fn due(cfg: &ValidationConfig, last_check_episode: Option<u64>, row: &EpisodeRow) -> bool {
    row.episode >= super::metrics::CONVERGENCE_WINDOW as u64
        && row.success_rate_20 >= cfg.min_training_success
        && last_check_episode.is_none_or(|e| row.episode >= e + u64::from(cfg.every_episodes))
}

fn summarise(row: &EpisodeRow, groups: &[GroupResult], seconds: f64) -> ValidationRow {
    let successes: u32 = groups.iter().map(|g| g.successes).sum();
    let trials: u32 = groups.iter().map(|g| g.trials).sum();
    let group = |i: usize| groups.get(i).map_or(0, |g| g.successes);
    ValidationRow {
        episode: row.episode,
        end_step: row.end_step,
        training_success_rate_20: row.success_rate_20,
        trials,
        successes,
        success_rate: f64::from(successes) / f64::from(trials.max(1)),
        group_1: group(0),
        group_2: group(1),
        group_3: group(2),
        group_4: group(3),
        collisions: groups.iter().map(|g| g.collisions).sum(),
        seconds,
        best: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(episode: u64, rate: f64) -> EpisodeRow {
        EpisodeRow {
            episode,
            end_step: 10 * episode,
            success_rate_20: rate,
            ..EpisodeRow::default()
        }
    }

    #[test]
    fn checks_wait_for_a_full_window_the_training_rate_and_the_spacing() {
        let cfg = ValidationConfig {
            episodes: 8,
            min_training_success: 0.5,
            every_episodes: 10,
            ..ValidationConfig::default()
        };
        assert!(!due(&cfg, None, &row(19, 1.0)), "window not full");
        assert!(!due(&cfg, None, &row(20, 0.45)), "training rate below 0.5");
        assert!(due(&cfg, None, &row(20, 0.5)));
        assert!(
            !due(&cfg, Some(20), &row(29, 0.9)),
            "9 episodes after a check"
        );
        assert!(due(&cfg, Some(20), &row(30, 0.9)));
    }

    #[test]
    fn a_check_counts_successes_per_group() {
        let group = |successes, collisions| GroupResult {
            group: super::super::eval::StartGroup {
                distance_m: [0.015, 0.03],
                pitch_deg: [10.0, 20.0],
            },
            trials: 5,
            successes,
            collisions,
            mean_success_steps: None,
            retreats: 0,
        };
        let groups = [group(5, 0), group(3, 2), group(4, 1), group(0, 5)];
        let r = summarise(&row(40, 0.8), &groups, 1.5);
        assert_eq!((r.trials, r.successes, r.collisions), (20, 12, 8));
        assert_eq!([r.group_1, r.group_2, r.group_3, r.group_4], [5, 3, 4, 0]);
        assert!((r.success_rate - 0.6).abs() < 1e-12);
        assert_eq!((r.episode, r.end_step), (40, 400));
    }
}
