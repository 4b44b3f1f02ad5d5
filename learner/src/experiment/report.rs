//! `learner experiment collect`: the paper's figures and tables from finished run directories.
//!
//! Everything here is a function of the run directories' files (`config.toml`, `summary.json`,
//! `episodes.csv`, `eval.json`) and the spec, never of where or when the runs were made: a
//! report collected from a cluster's shared directory is byte for byte the one a local
//! experiment writes for the same runs. No paths, dates or wall-clock times go into it.

use super::plots;
use super::rundir::{self, RunData, RunState};
use super::spec::{FigureKind, GroupKey, Plan, Spec, TableKind};
use crate::insertion::metrics;
use crate::insertion::run::write_atomic;
use anyhow::Context;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Points of the common step grid the seeds' curves are averaged on.
const CURVE_POINTS: usize = 200;

/// The finished runs of a plan found in a run directory, and what is missing.
pub struct Collected {
    pub finished: Vec<RunData>,
    /// (run name, why it is not in the report).
    pub missing: Vec<(String, String)>,
    pub planned: usize,
}

/// Reads every planned run under `dir`.
pub fn gather(spec: &Spec, plan: &Plan, dir: &Path) -> anyhow::Result<Collected> {
    let mut finished = Vec::new();
    let mut missing = Vec::new();
    let eval = spec.wants_eval().then_some(&spec.eval);
    for run in &plan.runs {
        let run_dir = dir.join(&run.name);
        match rundir::inspect(&run_dir, run) {
            RunState::Finished { steps } => {
                finished.push(rundir::load_run(&run_dir, run, steps, eval)?);
            }
            RunState::New if !run_dir.exists() => {
                missing.push((run.name.clone(), "no run directory".into()))
            }
            RunState::New | RunState::Unfinished => {
                missing.push((run.name.clone(), "not finished".into()))
            }
            RunState::Conflict(why) => missing.push((
                run.name.clone(),
                why.replace(&run_dir.display().to_string(), "its directory"),
            )),
        }
    }
    Ok(Collected {
        finished,
        missing,
        planned: plan.runs.len(),
    })
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone)]
pub struct ReportFiles {
    pub markdown: PathBuf,
    pub figures: Vec<PathBuf>,
    pub runs_csv: PathBuf,
}

/// Reads the runs under `dir` and writes the report into `<dir>/report/`.
pub fn collect(spec: &Spec, plan: &Plan, dir: &Path) -> anyhow::Result<(Collected, ReportFiles)> {
    let collected = gather(spec, plan, dir)?;
    let files = write_report(spec, plan, &collected, &dir.join("report"))?;
    Ok((collected, files))
}

/// Mean, min and max of the seeds' success-rate curves on a common step grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub steps: Vec<f64>,
    pub mean: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub seeds: usize,
}

/// The 20-episode success rate of `run` at training step `step`: that of the last episode
/// that ended at or before it (0 before the first).
fn success_at(run: &RunData, step: f64) -> f64 {
    let n = run.rows.partition_point(|r| (r.end_step as f64) <= step);
    if n == 0 {
        0.0
    } else {
        run.rows[n - 1].success_rate_20
    }
}

pub fn success_band(runs: &[&RunData]) -> Band {
    let budget = runs
        .iter()
        .map(|r| r.run.config.total_steps)
        .max()
        .unwrap_or(1) as f64;
    let steps: Vec<f64> = (0..=CURVE_POINTS)
        .map(|i| budget * i as f64 / CURVE_POINTS as f64)
        .collect();
    let (mut mean, mut min, mut max) = (Vec::new(), Vec::new(), Vec::new());
    for &x in &steps {
        let values: Vec<f64> = runs.iter().map(|r| success_at(r, x)).collect();
        let stats = Stats::of(&values);
        mean.push(stats.mean);
        min.push(stats.min);
        max.push(stats.max);
    }
    Band {
        steps,
        mean,
        min,
        max,
        seeds: runs.len(),
    }
}

/// Mean, min and max of a non-empty sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

impl Stats {
    pub fn of(values: &[f64]) -> Stats {
        if values.is_empty() {
            return Stats {
                mean: f64::NAN,
                min: f64::NAN,
                max: f64::NAN,
            };
        }
        Stats {
            mean: values.iter().sum::<f64>() / values.len() as f64,
            min: values.iter().copied().fold(f64::INFINITY, f64::min),
            max: values.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

fn runs_of<'a>(c: &'a Collected, group: &GroupKey) -> Vec<&'a RunData> {
    c.finished
        .iter()
        .filter(|r| &r.run.group == group)
        .collect()
}

fn find_group(plan: &Plan, name: &str) -> Option<GroupKey> {
    plan.groups().into_iter().find(|g| g.name() == name)
}

fn variant_cell(g: &GroupKey) -> &str {
    g.variant.as_deref().unwrap_or("-")
}

/// Steps-to-converge table (success rate >= 0.9 over the last 20 episodes, per seed).
pub fn converge_table(plan: &Plan, c: &Collected) -> String {
    let mut s = format!(
        "Steps to converge: the first training step at which the success rate over the last {} \
         episodes reaches {}; statistics over the seeds that converged.\n\n",
        metrics::CONVERGENCE_WINDOW,
        metrics::CONVERGENCE_RATE
    );
    s.push_str("| task | method | variant | seeds | converged | mean | min | max |\n");
    s.push_str("| --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for g in plan.groups() {
        let runs = runs_of(c, &g);
        if runs.is_empty() {
            continue;
        }
        let converged: Vec<f64> = runs
            .iter()
            .filter_map(|r| metrics::steps_to_converge(&r.records))
            .map(|v| v as f64)
            .collect();
        let budget = runs
            .iter()
            .map(|r| r.run.config.total_steps)
            .max()
            .unwrap_or(0);
        let stats = if converged.is_empty() {
            format!("not converged within {budget} | - | -")
        } else {
            let st = Stats::of(&converged);
            format!("{:.0} | {:.0} | {:.0}", st.mean, st.min, st.max)
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {}/{} | {stats} |",
            g.task,
            g.method,
            variant_cell(&g),
            runs.len(),
            converged.len(),
            runs.len()
        );
    }
    s
}

/// Collision percentage during training (P_col, section 5.2.3) per group.
pub fn collision_table(plan: &Plan, c: &Collected) -> String {
    let mut s = String::from(
        "Collision percentage during training (episodes ending in a collision / all training \
         episodes x 100 %), per seed, then mean, min and max over the seeds.\n\n",
    );
    s.push_str("| task | method | variant | seeds | mean % | min % | max % |\n");
    s.push_str("| --- | --- | --- | --- | --- | --- | --- |\n");
    for g in plan.groups() {
        let runs = runs_of(c, &g);
        if runs.is_empty() {
            continue;
        }
        let values: Vec<f64> = runs
            .iter()
            .map(|r| metrics::collision_percentage(&r.records))
            .collect();
        let st = Stats::of(&values);
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {:.1} | {:.1} | {:.1} |",
            g.task,
            g.method,
            variant_cell(&g),
            runs.len(),
            st.mean,
            st.min,
            st.max
        );
    }
    s
}

/// Table 1: per group and start-pose group, the evaluation's success rate and average steps of
/// the successful trials, mean over the evaluated seeds.
pub fn table1(spec: &Spec, plan: &Plan, c: &Collected) -> String {
    let evaluated: Vec<&super::rundir::EvalData> =
        c.finished.iter().filter_map(|r| r.eval.as_ref()).collect();
    let validated = evaluated.iter().filter(|e| e.best_by_validation).count();
    let policy = match spec.eval.checkpoint {
        super::spec::EvalCheckpoint::Last => "the final policy".to_owned(),
        super::spec::EvalCheckpoint::Best => format!(
            "each run's best policy (chosen by validation checks in {validated} of {} evaluated \
             runs, by the best 20-episode training window in the others)",
            evaluated.len()
        ),
    };
    let (flag, acting) = match spec.eval.policy.flag() {
        Some(name) => (format!(" --policy {name}"), name.to_owned()),
        None => (
            String::new(),
            "each run's validation policy (the one that chose its best)".to_owned(),
        ),
    };
    let mut s = format!(
        "Table 1 protocol (`learner eval --checkpoint {}{flag}`): {}, {acting}; trials per \
         start-pose group: {} (trial seeds from {}); success rate as mean (min-max) over the seeds; \
         average steps of the successful trials, mean over the seeds with a success.\n\n",
        spec.eval.checkpoint.name(),
        policy,
        spec.eval.episodes_per_group,
        spec.eval.seed
    );
    s.push_str(
        "| task | method | variant | group | distance (mm) | pitch (deg) | seeds | success rate | avg steps |\n",
    );
    s.push_str("| --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
    for g in plan.groups() {
        let evals: Vec<_> = runs_of(c, &g)
            .into_iter()
            .filter_map(|r| r.eval.as_ref())
            .collect();
        let Some(first) = evals.first() else {
            continue;
        };
        for (i, bounds) in first.groups.iter().enumerate() {
            let rates: Vec<f64> = evals
                .iter()
                .filter_map(|e| e.groups.get(i))
                .map(|r| f64::from(r.successes) / f64::from(r.trials.max(1)))
                .collect();
            let steps: Vec<f64> = evals
                .iter()
                .filter_map(|e| e.groups.get(i)?.mean_success_steps)
                .collect();
            let rate = Stats::of(&rates);
            let avg = if steps.is_empty() {
                "-".to_owned()
            } else {
                format!("{:.1}", Stats::of(&steps).mean)
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {:.0}-{:.0} | {:.0}-{:.0} | {} | {:.2} ({:.2}-{:.2}) | {avg} |",
                g.task,
                g.method,
                variant_cell(&g),
                i + 1,
                bounds.group.distance_m[0] * 1e3,
                bounds.group.distance_m[1] * 1e3,
                bounds.group.pitch_deg[0],
                bounds.group.pitch_deg[1],
                rates.len(),
                rate.mean,
                rate.min,
                rate.max
            );
        }
    }
    s
}

fn label_of(fig: &super::spec::FigureSpec, i: usize, group: &str) -> String {
    fig.labels
        .get(i)
        .cloned()
        .unwrap_or_else(|| group.to_owned())
}

/// Per-run metrics as CSV (one row per finished run), for other tools.
fn runs_csv(c: &Collected) -> anyhow::Result<Vec<u8>> {
    let mut w = csv::Writer::from_writer(Vec::new());
    w.write_record([
        "run",
        "task",
        "method",
        "variant",
        "seed",
        "total_steps",
        "episodes",
        "steps_to_converge",
        "collision_pct",
        "final_success_rate_20",
        "eval_success_rate",
    ])?;
    for r in &c.finished {
        let eval_rate = r.eval.as_ref().map(|e| {
            let trials: u32 = e.groups.iter().map(|g| g.trials).sum();
            let successes: u32 = e.groups.iter().map(|g| g.successes).sum();
            format!("{:.4}", f64::from(successes) / f64::from(trials.max(1)))
        });
        w.write_record([
            r.run.name.clone(),
            r.run.group.task.clone(),
            r.run.group.method.clone(),
            r.run.group.variant.clone().unwrap_or_default(),
            r.run.seed.to_string(),
            r.run.config.total_steps.to_string(),
            r.rows.len().to_string(),
            metrics::steps_to_converge(&r.records).map_or(String::new(), |s| s.to_string()),
            format!("{:.4}", metrics::collision_percentage(&r.records)),
            format!(
                "{:.4}",
                metrics::recent_success_rate(&r.records, metrics::CONVERGENCE_WINDOW)
            ),
            eval_rate.unwrap_or_default(),
        ])?;
    }
    Ok(w.into_inner()?)
}

/// Writes `report.md`, one PNG per figure and `runs.csv` into `out`.
pub fn write_report(
    spec: &Spec,
    plan: &Plan,
    c: &Collected,
    out: &Path,
) -> anyhow::Result<ReportFiles> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let mut md = format!("# Experiment `{}`\n\n", spec.name());
    if !spec.description.trim().is_empty() {
        let _ = writeln!(md, "{}\n", spec.description.trim());
    }
    let _ = writeln!(
        md,
        "Runs: {} of {} finished. Each run is one `learner train` process; its directory is \
         `<task>-<method>[-<variant>]-s<seed>` under the experiment's run directory.\n",
        c.finished.len(),
        c.planned
    );
    if !c.missing.is_empty() {
        md.push_str("Not in this report:\n\n");
        for (name, why) in &c.missing {
            let _ = writeln!(md, "- `{name}`: {why}");
        }
        md.push('\n');
    }
    if spec.wants_eval() {
        let unevaluated: Vec<&str> = c
            .finished
            .iter()
            .filter(|r| r.eval.is_none())
            .map(|r| r.run.name.as_str())
            .collect();
        if !unevaluated.is_empty() {
            let _ = writeln!(
                md,
                "Finished but not evaluated (no `eval.json` of the `[eval] checkpoint` with this \
                 protocol), left out of Table 1: {}.\n",
                unevaluated
                    .iter()
                    .map(|n| format!("`{n}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }

    let mut figures = Vec::new();
    for fig in &spec.report.figures {
        let title = if fig.title.is_empty() {
            fig.id.clone()
        } else {
            fig.title.clone()
        };
        let path = out.join(format!("{}.png", fig.id));
        let _ = writeln!(md, "## {title}\n");
        let series: Vec<(usize, GroupKey)> = if fig.series.is_empty() {
            plan.groups().into_iter().enumerate().collect()
        } else {
            fig.series
                .iter()
                .enumerate()
                .filter_map(|(i, s)| find_group(plan, s).map(|g| (i, g)))
                .collect()
        };
        let mut caption = Vec::new();
        match fig.kind {
            FigureKind::SuccessCurve => {
                let mut curves = Vec::new();
                for (i, g) in &series {
                    let runs = runs_of(c, g);
                    caption.push(format!("`{}`: {} seeds", g.name(), runs.len()));
                    if !runs.is_empty() {
                        curves.push((label_of(fig, *i, &g.name()), success_band(&runs)));
                    }
                }
                plots::success_curves(&path, &title, &curves)?;
                let _ = writeln!(
                    md,
                    "![{title}]({}.png)\n\nSuccess rate over the last {} training episodes \
                     against training steps: the mean over the seeds (line) and their min-max \
                     (band); the dashed line is the convergence threshold {}. {}.\n",
                    fig.id,
                    metrics::CONVERGENCE_WINDOW,
                    metrics::CONVERGENCE_RATE,
                    caption.join(", ")
                );
            }
            FigureKind::CollisionBars => {
                let mut bars = Vec::new();
                for (i, g) in &series {
                    let runs = runs_of(c, g);
                    if runs.is_empty() {
                        continue;
                    }
                    let values: Vec<f64> = runs
                        .iter()
                        .map(|r| metrics::collision_percentage(&r.records))
                        .collect();
                    caption.push(format!("`{}`: {} seeds", g.name(), runs.len()));
                    bars.push(plots::Bar {
                        label: label_of(fig, *i, &g.name()),
                        stats: Stats::of(&values),
                    });
                }
                plots::collision_bars(&path, &title, &bars)?;
                let _ = writeln!(
                    md,
                    "![{title}]({}.png)\n\nCollision percentage during training: the mean over \
                     the seeds (bar) and their min-max (whisker). {}.\n",
                    fig.id,
                    caption.join(", ")
                );
            }
        }
        figures.push(path);
    }

    for table in &spec.report.tables {
        match table {
            TableKind::Converge => {
                md.push_str("## Steps to converge\n\n");
                md.push_str(&converge_table(plan, c));
            }
            TableKind::Collision => {
                md.push_str("## Collision percentage during training\n\n");
                md.push_str(&collision_table(plan, c));
            }
            TableKind::Table1 => {
                md.push_str("## Table 1: evaluation per start-pose group\n\n");
                md.push_str(&table1(spec, plan, c));
            }
        }
        md.push('\n');
    }
    let markdown = out.join("report.md");
    write_atomic(&markdown, md.as_bytes())?;
    let runs_csv_path = out.join("runs.csv");
    write_atomic(&runs_csv_path, &runs_csv(c)?)?;
    Ok(ReportFiles {
        markdown,
        figures,
        runs_csv: runs_csv_path,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::spec::PlannedRun;
    use crate::insertion::run::EpisodeRow;
    use shared::config::LearnerConfig;

    fn run_data(seed: u64, outcomes: &[&str], step: u64) -> RunData {
        let mut rows = Vec::new();
        let mut records: Vec<metrics::EpisodeRecord> = Vec::new();
        for (i, o) in outcomes.iter().enumerate() {
            let row = EpisodeRow {
                episode: i as u64 + 1,
                end_step: step * (i as u64 + 1),
                steps: step as u32,
                outcome: (*o).to_owned(),
                ..EpisodeRow::default()
            };
            records.push(row.record());
            let mut row = row;
            row.success_rate_20 =
                metrics::recent_success_rate(&records, metrics::CONVERGENCE_WINDOW);
            rows.push(row);
        }
        let config = LearnerConfig {
            total_steps: step * outcomes.len() as u64,
            seed,
            ..LearnerConfig::default()
        };
        RunData {
            run: PlannedRun {
                name: format!("l-a2-admp-s{seed}"),
                group: GroupKey {
                    task: "l-a2".into(),
                    method: "admp".into(),
                    variant: None,
                },
                seed,
                config,
            },
            rows,
            records,
            eval: None,
        }
    }

    #[test]
    fn band_is_mean_min_max_of_the_step_functions() {
        let a = run_data(0, &["success"; 4], 100);
        let b = run_data(1, &["collision"; 4], 100);
        let band = success_band(&[&a, &b]);
        assert_eq!(band.steps.len(), CURVE_POINTS + 1);
        assert_eq!(*band.steps.last().unwrap(), 400.0);
        assert_eq!(band.mean[0], 0.0, "before the first episode");
        assert_eq!(*band.mean.last().unwrap(), 0.5);
        assert_eq!(*band.max.last().unwrap(), 1.0);
        assert_eq!(*band.min.last().unwrap(), 0.0);
    }

    #[test]
    fn tables_use_the_paper_metrics() {
        let converged = run_data(0, &["success"; 25], 10);
        let never = run_data(1, &["collision"; 25], 10);
        let plan = Plan {
            runs: vec![converged.run.clone(), never.run.clone()],
            controller: Default::default(),
        };
        let c = Collected {
            finished: vec![converged, never],
            missing: vec![],
            planned: 2,
        };
        let t = converge_table(&plan, &c);
        assert!(
            t.contains("| l-a2 | admp | - | 2 | 1/2 | 200 | 200 | 200 |"),
            "{t}"
        );
        let t = collision_table(&plan, &c);
        assert!(
            t.contains("| l-a2 | admp | - | 2 | 50.0 | 0.0 | 100.0 |"),
            "{t}"
        );
        let only_never = Collected {
            finished: vec![c.finished[1].clone()],
            missing: vec![],
            planned: 2,
        };
        let t = converge_table(&plan, &only_never);
        assert!(
            t.contains("| 0/1 | not converged within 250 | - | - |"),
            "{t}"
        );
    }

    #[test]
    fn table_1_says_how_many_best_policies_validation_chose() {
        let eval = |validated: bool| super::super::rundir::EvalData {
            checkpoint_steps: 100,
            checkpoint_is_best: true,
            trials_per_group: 2,
            eval_seed: 1_000_000,
            policy: shared::config::EvalPolicy::Deterministic,
            nominal_controller: false,
            best_by_validation: validated,
            groups: vec![super::super::rundir::EvalGroup {
                group: super::super::rundir::EvalGroupBounds {
                    distance_m: [0.025, 0.03],
                    pitch_deg: [10.0, 20.0],
                },
                trials: 2,
                successes: 1,
                collisions: 0,
                mean_success_steps: Some(90.0),
            }],
        };
        let mut a = run_data(0, &["success"; 25], 10);
        let mut b = run_data(1, &["collision"; 25], 10);
        a.eval = Some(eval(true));
        b.eval = Some(eval(false));
        let plan = Plan {
            runs: vec![a.run.clone(), b.run.clone()],
            controller: Default::default(),
        };
        let c = Collected {
            finished: vec![a, b],
            missing: vec![],
            planned: 2,
        };
        let spec: Spec = toml::from_str(
            "seeds = [0, 1]\n[[runs]]\ntasks = [\"l-a2\"]\nmethods = [\"admp\"]\n[eval]\ncheckpoint = \"best\"\n",
        )
        .unwrap();
        let t = table1(&spec, &plan, &c);
        assert!(
            t.contains("chosen by validation checks in 1 of 2 evaluated runs"),
            "{t}"
        );
        assert!(t.contains("| l-a2 | admp | - | 1 |"), "{t}");
    }
}
