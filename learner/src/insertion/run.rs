//! A training run's directory, the same whether the CLI or the service started it:
//!
//! ```text
//! runs/<name>/
//!   config.toml          the resolved learner config (every default written out)
//!   controller.toml      the resolved controller config
//!   episodes.csv         one row per finished training episode
//!   checkpoints/step-N/  atomic SAC checkpoints (the newest two are kept)
//!   best/step-N/         the best policy so far (one checkpoint): by training success rate, or
//!                        by validation checks with `[validation]` on
//!   validation.csv       one row per validation check (with `[validation]` on)
//!   learning_curve.png   return and success rate per episode
//!   summary.json         written at the end: steps, episodes, steps to converge, P_col, wall time
//! ```

use super::env::{EpisodeEnd, EpisodeSummary};
use super::metrics::{self, EpisodeRecord};
use crate::env::Environment;
use crate::sac::{Trainer, checkpoint};
use anyhow::Context;
use std::io::Write;
use std::path::{Path, PathBuf};

/// [`crate::demos::write_atomic`] with the path in the error.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    crate::demos::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// Writes `rows` to the CSV file `path` atomically. `header` is written only when there are no
/// rows: with rows, serde writes the header from the first one.
pub fn write_csv<T: serde::Serialize>(
    path: &Path,
    header: &[&str],
    rows: &[T],
) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_writer(Vec::new());
    if rows.is_empty() {
        w.write_record(header)?;
    }
    for r in rows {
        w.serialize(r)?;
    }
    write_atomic(path, &w.into_inner()?)
}

/// One row of `episodes.csv`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct EpisodeRow {
    pub episode: u64,
    /// Training step at the end of the episode.
    pub end_step: u64,
    pub steps: u32,
    /// `success`, `collision` or `time_limit`.
    pub outcome: String,
    pub episode_return: f64,
    pub peak_force: f64,
    pub final_distance: f64,
    /// Success rate over the last 20 episodes including this one.
    pub success_rate_20: f64,
    /// Collision percentage over all episodes so far.
    pub collision_pct: f64,
    /// Algorithm 1's flag after the episode.
    pub dmp_frozen: bool,
    pub wall_s: f64,
    /// Means over the episode's SAC updates (empty before learning starts): the entropy
    /// coefficient, the entropy estimate -log pi, the critic loss, the critics' value of the
    /// policy's actions and the policy mean's distance from its prior.
    #[serde(default)]
    pub alpha: Option<f64>,
    #[serde(default)]
    pub entropy: Option<f64>,
    #[serde(default)]
    pub critic_loss: Option<f64>,
    #[serde(default)]
    pub q_value: Option<f64>,
    #[serde(default)]
    pub prior_deviation: Option<f64>,
    /// The `learner eval` start-pose group (1-4) the episode started in (empty in logs written
    /// before the column existed).
    #[serde(default)]
    pub start_group: Option<u32>,
    /// Stall retreats the episode made (`[retreat]`; empty in logs written before the column
    /// existed).
    #[serde(default)]
    pub retreats: Option<u32>,
}

impl EpisodeRow {
    pub fn record(&self) -> EpisodeRecord {
        EpisodeRecord {
            end_step: self.end_step,
            success: self.outcome == "success",
            collision: self.outcome == "collision",
        }
    }
}

pub fn outcome_name(end: EpisodeEnd) -> &'static str {
    match end {
        EpisodeEnd::Success => "success",
        EpisodeEnd::Collision => "collision",
        EpisodeEnd::TimeLimit => "time_limit",
    }
}

/// The best policy of a run: `<run>/best/step-N/`, one full checkpoint (the format of
/// `checkpoints/`, so `learner eval` and `--resume` read it alike), written right after the
/// episode whose score first exceeded every earlier one's. SAC's policy often gets worse after it
/// has converged (docs/RESULTS.md, A3), and the last checkpoint is then not the policy a user
/// wants to evaluate or deploy. Stable-Baselines3's `EvalCallback` keeps a `best_model` for the
/// same reason, chosen by separate evaluation episodes. The score is one of two:
/// - by default the success rate over the last 20 training episodes (once 20 are logged), which
///   costs no extra simulation but ranks stochastic-policy episodes, a proxy for the
///   deterministic policy that `learner eval` runs;
/// - with `[validation]` on, the success rate of a validation check
///   ([`super::validation::Validation`]): the deterministic policy on held-out start poses.
#[derive(Debug)]
pub struct BestCheckpoint {
    root: PathBuf,
    /// Step and score of the checkpoint under `root`, if there is one.
    best: Option<(u64, BestScore)>,
}

/// What ranks candidates for the best checkpoint: `rate` first, then `tie_break`; equal pairs
/// keep the earlier checkpoint. A validation check of 20 episodes saturates: once a policy
/// inserts reliably most checks score 20 of 20 (14 of 18 in a plug run, docs/RESULTS.md), and
/// the earliest of them need not be the best policy (that run's first 20 of 20 came at a
/// training window of 50 % and evaluated at 0.91; its last checkpoint, at 1.00). Validation
/// therefore breaks ties by the training window at the check, 20 more episodes of evidence;
/// the training window itself has no tie-break (0).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BestScore {
    pub rate: f64,
    pub tie_break: f64,
}

impl BestScore {
    /// A score without a tie-break.
    pub fn rate(rate: f64) -> Self {
        Self {
            rate,
            tie_break: 0.0,
        }
    }

    /// True if `self` ranks above `other`. Rates are counts over a fixed number of episodes
    /// computed the same way, so equal counts compare equal.
    pub fn beats(self, other: BestScore) -> bool {
        self.rate > other.rate || (self.rate == other.rate && self.tie_break > other.tie_break)
    }
}

impl BestCheckpoint {
    /// The directory under a run directory.
    pub fn root_of(run_root: &Path) -> PathBuf {
        run_root.join("best")
    }

    /// Reopens the best checkpoint of a run that continues from `resumed_steps` (0 for a fresh
    /// run) with the episode log `rows`. A best checkpoint written after `resumed_steps` belongs
    /// to episodes the resume dropped, so it is deleted; the rate to beat is then that of the
    /// best full window logged up to the kept checkpoint's step.
    pub fn open(run_root: &Path, rows: &[EpisodeRow], resumed_steps: u64) -> anyhow::Result<Self> {
        let scores: Vec<(u64, BestScore)> = rows
            .iter()
            .filter(|r| Self::window_full(r))
            .map(|r| (r.end_step, BestScore::rate(r.success_rate_20)))
            .collect();
        Self::open_scored(run_root, &scores, resumed_steps)
    }

    /// [`BestCheckpoint::open`] for a run scored otherwise: `scores` are the (step, score) pairs
    /// logged so far (validation checks), of which the kept checkpoint's is the best up to its
    /// step.
    pub fn open_scored(
        run_root: &Path,
        scores: &[(u64, BestScore)],
        resumed_steps: u64,
    ) -> anyhow::Result<Self> {
        let root = Self::root_of(run_root);
        let mut best = None;
        for (step, dir) in checkpoint::list(&root)? {
            if step > resumed_steps {
                std::fs::remove_dir_all(&dir)
                    .with_context(|| format!("removing {}", dir.display()))?;
            } else {
                let score = scores
                    .iter()
                    .filter(|(at, _)| *at <= step)
                    .map(|(_, score)| *score)
                    .fold(BestScore::rate(0.0), |kept, next| {
                        if next.beats(kept) { next } else { kept }
                    });
                best = Some((step, score));
            }
        }
        Ok(Self { root, best })
    }

    fn window_full(row: &EpisodeRow) -> bool {
        row.episode >= metrics::CONVERGENCE_WINDOW as u64
    }

    /// True if the episode just logged (`row`) sets a new best: its window is full and its
    /// success rate exceeds the best checkpoint's (any full window does when there is none yet).
    pub fn improves(&self, row: &EpisodeRow) -> bool {
        Self::window_full(row) && self.beats(BestScore::rate(row.success_rate_20))
    }

    /// True if `score` sets a new best: it ranks above the best checkpoint's, or there is none
    /// yet.
    pub fn beats(&self, score: BestScore) -> bool {
        self.best.is_none_or(|(_, kept)| score.beats(kept))
    }

    /// Saves `trainer` as the new best checkpoint (replacing the old one atomically: the new
    /// directory is complete before the old one is deleted) for `score`.
    pub fn save<E: Environment>(
        &mut self,
        trainer: &Trainer<E>,
        score: BestScore,
    ) -> anyhow::Result<PathBuf> {
        let dir = checkpoint::save(&self.root, trainer, 1).with_context(|| {
            format!("writing the best checkpoint under {}", self.root.display())
        })?;
        self.best = Some((trainer.counters.steps, score));
        Ok(dir)
    }

    /// Step and success rate of the best checkpoint, if there is one.
    pub fn best(&self) -> Option<(u64, f64)> {
        self.best.map(|(step, score)| (step, score.rate))
    }

    /// The best checkpoint's directory, if there is one.
    pub fn dir(&self) -> anyhow::Result<Option<PathBuf>> {
        Ok(checkpoint::latest(&self.root)?)
    }
}

/// The run directory and its episode log.
pub struct RunDir {
    pub root: PathBuf,
    pub rows: Vec<EpisodeRow>,
    records: Vec<EpisodeRecord>,
}

impl RunDir {
    pub fn checkpoints(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// Creates (or reopens) a run directory. A reopened run keeps the episodes up to
    /// `keep_episodes` (the checkpoint's count), dropping rows a killed run logged after its
    /// last checkpoint.
    pub fn open(root: &Path, keep_episodes: Option<u64>) -> anyhow::Result<RunDir> {
        std::fs::create_dir_all(root).with_context(|| format!("creating {}", root.display()))?;
        let csv_path = root.join("episodes.csv");
        let mut rows = Vec::new();
        if let Some(keep) = keep_episodes
            && csv_path.exists()
        {
            let mut reader = csv::Reader::from_path(&csv_path)
                .with_context(|| format!("reading {}", csv_path.display()))?;
            for (i, row) in reader.deserialize::<EpisodeRow>().enumerate() {
                let row = row.with_context(|| format!("{}: row {}", csv_path.display(), i + 2))?;
                if row.episode <= keep {
                    rows.push(row);
                }
            }
        }
        let records = rows.iter().map(EpisodeRow::record).collect();
        let dir = RunDir {
            root: root.to_owned(),
            rows,
            records,
        };
        dir.rewrite_csv()?;
        Ok(dir)
    }

    fn rewrite_csv(&self) -> anyhow::Result<()> {
        write_csv(
            &self.root.join("episodes.csv"),
            &[
                "episode",
                "end_step",
                "steps",
                "outcome",
                "episode_return",
                "peak_force",
                "final_distance",
                "success_rate_20",
                "collision_pct",
                "dmp_frozen",
                "wall_s",
                "alpha",
                "entropy",
                "critic_loss",
                "q_value",
                "prior_deviation",
                "start_group",
                "retreats",
            ],
            &self.rows,
        )
    }

    /// Appends a finished episode to the log (and to `episodes.csv`, flushed at once so that a
    /// killed run loses at most the current episode).
    pub fn log_episode(
        &mut self,
        episode: u64,
        end_step: u64,
        summary: &EpisodeSummary,
        dmp_frozen: bool,
        wall_s: f64,
        updates: Option<&crate::sac::UpdateStats>,
    ) -> anyhow::Result<&EpisodeRow> {
        let record = EpisodeRecord {
            end_step,
            success: summary.end == EpisodeEnd::Success,
            collision: summary.end == EpisodeEnd::Collision,
        };
        self.records.push(record);
        let row = EpisodeRow {
            episode,
            end_step,
            steps: summary.steps,
            outcome: outcome_name(summary.end).to_owned(),
            episode_return: summary.total_reward,
            peak_force: summary.peak_force,
            final_distance: summary.final_distance,
            success_rate_20: metrics::recent_success_rate(
                &self.records,
                metrics::CONVERGENCE_WINDOW,
            ),
            collision_pct: metrics::collision_percentage(&self.records),
            dmp_frozen,
            wall_s,
            alpha: updates.map(|u| u.alpha),
            entropy: updates.map(|u| -u.mean_log_prob),
            critic_loss: updates.map(|u| u.critic_loss),
            q_value: updates.map(|u| u.q_pi),
            prior_deviation: updates.map(|u| u.prior_deviation),
            start_group: Some(summary.start_group),
            retreats: Some(summary.retreats),
        };
        let path = self.root.join("episodes.csv");
        let mut file = std::fs::OpenOptions::new()
            .append(true)
            .open(&path)
            .with_context(|| format!("appending to {}", path.display()))?;
        let mut w = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(Vec::new());
        w.serialize(&row)?;
        file.write_all(&w.into_inner()?)
            .with_context(|| format!("appending to {}", path.display()))?;
        self.rows.push(row);
        Ok(self.rows.last().expect("just pushed"))
    }

    pub fn records(&self) -> &[EpisodeRecord] {
        &self.records
    }

    /// Draws `learning_curve.png`: episode return (left axis) and the 20-episode success rate
    /// against training steps, with the best checkpoint's step (`best_step`) marked.
    pub fn plot_learning_curve(
        &self,
        title: &str,
        best_step: Option<u64>,
    ) -> anyhow::Result<PathBuf> {
        use plotters::prelude::*;
        let path = self.root.join("learning_curve.png");
        let tmp = self.root.join(".learning_curve.png.tmp.png");
        {
            let root = BitMapBackend::new(&tmp, (900, 560)).into_drawing_area();
            root.fill(&WHITE)?;
            let (upper, lower) = root.split_vertically(330);
            let max_step = self.rows.last().map_or(1, |r| r.end_step.max(1)) as f64;
            let (lo, hi) = self.rows.iter().fold((0.0f64, 1.0f64), |(lo, hi), r| {
                (lo.min(r.episode_return), hi.max(r.episode_return))
            });
            let mut chart = ChartBuilder::on(&upper)
                .caption(title, ("sans-serif", 22))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..max_step, lo..hi)?;
            chart.configure_mesh().y_desc("episode return").draw()?;
            chart.draw_series(
                self.rows
                    .iter()
                    .map(|r| Circle::new((r.end_step as f64, r.episode_return), 2, BLUE.filled())),
            )?;
            let mut chart = ChartBuilder::on(&lower)
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..max_step, 0.0..1.0)?;
            chart
                .configure_mesh()
                .x_desc("training steps")
                .y_desc("rate")
                .draw()?;
            chart
                .draw_series(LineSeries::new(
                    self.rows
                        .iter()
                        .map(|r| (r.end_step as f64, r.success_rate_20)),
                    GREEN.stroke_width(2),
                ))?
                .label("success rate (last 20)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN));
            chart
                .draw_series(LineSeries::new(
                    self.rows
                        .iter()
                        .map(|r| (r.end_step as f64, r.collision_pct / 100.0)),
                    RED.stroke_width(2),
                ))?
                .label("collision fraction (cumulative)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED));
            if let Some(step) = best_step {
                let x = step as f64;
                chart
                    .draw_series(std::iter::once(PathElement::new(
                        vec![(x, 0.0), (x, 1.0)],
                        BLACK.mix(0.6).stroke_width(1),
                    )))?
                    .label("best checkpoint (learner eval's default)")
                    .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.mix(0.6)));
            }
            chart
                .configure_series_labels()
                .border_style(BLACK)
                .background_style(WHITE.mix(0.8))
                .draw()?;
            root.present()?;
        }
        std::fs::rename(&tmp, &path).with_context(|| format!("renaming to {}", path.display()))?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::pendulum::Pendulum;
    use shared::config::SacConfig;

    fn row(episode: u64, end_step: u64, success_rate_20: f64) -> EpisodeRow {
        EpisodeRow {
            episode,
            end_step,
            success_rate_20,
            ..EpisodeRow::default()
        }
    }

    fn trainer_at(steps: u64) -> Trainer<Pendulum> {
        let cfg = SacConfig {
            hidden: vec![8, 8],
            batch_size: 4,
            buffer_capacity: 100,
            cuda: false,
            ..SacConfig::default()
        };
        let mut tr = Trainer::new(Pendulum::new(0), &cfg, 0);
        tr.counters.steps = steps;
        tr
    }

    #[test]
    fn only_full_windows_that_beat_the_best_are_saved() {
        let run = tempfile::tempdir().unwrap();
        let mut best = BestCheckpoint::open(run.path(), &[], 0).unwrap();
        // 19 episodes: the window is not full, even at a rate of 1.
        assert!(!best.improves(&row(19, 190, 1.0)));
        // The first full window is the best so far, whatever its rate.
        assert!(best.improves(&row(20, 200, 0.0)));
        best.save(&trainer_at(200), BestScore::rate(0.0)).unwrap();
        assert!(
            !best.improves(&row(21, 210, 0.0)),
            "ties keep the earlier policy"
        );
        assert!(best.improves(&row(22, 220, 0.05)));
        best.save(&trainer_at(220), BestScore::rate(0.05)).unwrap();
        assert_eq!(best.best(), Some((220, 0.05)));
        // One checkpoint is kept, and it loads.
        let dirs = checkpoint::list(&BestCheckpoint::root_of(run.path())).unwrap();
        assert_eq!(dirs.len(), 1);
        let mut fresh = trainer_at(0);
        fresh.load_checkpoint(&dirs[0].1).unwrap();
        assert_eq!(fresh.counters.steps, 220);
    }

    #[test]
    fn a_resume_drops_a_best_written_after_its_checkpoint() {
        let run = tempfile::tempdir().unwrap();
        let rows = vec![row(20, 200, 0.3), row(21, 230, 0.6), row(22, 260, 0.4)];
        let mut best = BestCheckpoint::open(run.path(), &[], 0).unwrap();
        best.save(&trainer_at(230), BestScore::rate(0.6)).unwrap();
        // Resumed at step 260: the best (step 230) is kept and its rate recovered from the log.
        let reopened = BestCheckpoint::open(run.path(), &rows, 260).unwrap();
        assert_eq!(reopened.best(), Some((230, 0.6)));
        assert!(!reopened.improves(&row(23, 290, 0.6)));
        assert!(reopened.improves(&row(23, 290, 0.65)));
        // Resumed at step 220 (the rows after it dropped): the best came from the lost episodes.
        let rolled_back = BestCheckpoint::open(run.path(), &rows[..1], 220).unwrap();
        assert_eq!(rolled_back.best(), None);
        assert!(rolled_back.dir().unwrap().is_none());
        assert!(rolled_back.improves(&row(21, 240, 0.1)));
    }

    #[test]
    fn a_validated_best_is_reopened_with_its_checks_score() {
        let run = tempfile::tempdir().unwrap();
        let check = |rate, window| BestScore {
            rate,
            tie_break: window,
        };
        let mut best = BestCheckpoint::open_scored(run.path(), &[], 0).unwrap();
        assert!(
            best.beats(check(0.0, 0.0)),
            "the first check is the best so far"
        );
        best.save(&trainer_at(300), check(0.75, 0.6)).unwrap();
        // Checks at 250 (0.5), 300 (0.75, the saved one), 350 (0.75 at a lower window) and 400
        // (0.6): the score to beat is the best check up to the kept step, not a later one.
        let checks = [
            (250, check(0.5, 0.9)),
            (300, check(0.75, 0.6)),
            (350, check(0.75, 0.5)),
            (400, check(0.6, 1.0)),
        ];
        let reopened = BestCheckpoint::open_scored(run.path(), &checks, 450).unwrap();
        assert_eq!(reopened.best(), Some((300, 0.75)));
        assert!(
            !reopened.beats(check(0.7, 1.0)),
            "a lower rate loses whatever its window"
        );
        assert!(
            !reopened.beats(check(0.75, 0.6)),
            "an equal pair keeps the earlier policy"
        );
        assert!(
            reopened.beats(check(0.75, 0.65)),
            "a tie goes to the higher window"
        );
        assert!(reopened.beats(check(0.8, 0.0)));
    }
}
