//! `learner train`: learn a new insertion task on the embedded simulator (controller law,
//! supervisor and rapier simulation in-process, in lockstep; `env = "local"`) or through a
//! running controller-rt daemon (`env = "ipc"`, lockstep or real time).

use crate::insertion::build::{
    build_insertion_env, method_name, resolve_sac_config, resume_latest, skill_cache_dir,
};
use crate::insertion::metrics;
use crate::insertion::run::{BestCheckpoint, BestScore, EpisodeRow, RunDir, write_atomic};
use crate::insertion::validation::Validation;
use crate::sac::Trainer;
use crate::sac::train::{default_threads, install_signal_handlers, stop_requested, tune_allocator};
use anyhow::{Context, bail};
use clap::Args;
use shared::config::{ControllerConfig, EnvKind, IpcMode, LearnerConfig, Method};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Task to learn (`configs/tasks/<task>.toml`); default from the config (`l-a2`).
    #[arg(long)]
    pub task: Option<String>,
    /// Trajectory-learning method: admp, demo, none, coupling-only, omega-only, vanilla.
    #[arg(long, value_parser = parse_method)]
    pub method: Option<Method>,
    /// Environment steps (20 Hz RL steps) to train for, in total (a resumed run continues to it).
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Run directory; default `runs/<task>-<method>-s<seed>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Learner config; default `configs/learner.toml` if it exists, else the built-in defaults.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Controller config (gain ranges, safety limits); default `configs/controller.toml` if it
    /// exists, else the built-in defaults.
    #[arg(long)]
    pub controller_config: Option<PathBuf>,
    /// Environment: `local` (in-process, the default) or `ipc` (a running controller-rt, see
    /// the config's `instance` and `[ipc]`).
    #[arg(long, value_parser = parse_env)]
    pub env: Option<EnvKind>,
    /// iceoryx2 instance of the controller-rt for `--env ipc` (default from the config, `cell0`).
    #[arg(long)]
    pub instance: Option<String>,
    /// Continue from the newest checkpoint in the run directory.
    #[arg(long)]
    pub resume: bool,
    /// libtorch threads (default: the cores minus the current load average, at least 1).
    #[arg(long)]
    pub threads: Option<i32>,
    /// No progress bar (one line per 20 episodes instead), for logs.
    #[arg(long)]
    pub quiet: bool,
}

fn parse_method(s: &str) -> Result<Method, String> {
    Method::from_name(s).ok_or_else(|| {
        let all: Vec<&str> = Method::ALL.iter().map(|m| m.name()).collect();
        format!("unknown method `{s}`; one of {}", all.join(", "))
    })
}

fn parse_env(s: &str) -> Result<EnvKind, String> {
    match s {
        "local" => Ok(EnvKind::Local),
        "ipc" => Ok(EnvKind::Ipc),
        _ => Err(format!("unknown environment `{s}`; one of local, ipc")),
    }
}

fn load_or_default<T>(explicit: Option<&Path>, default_path: &str) -> anyhow::Result<T>
where
    T: serde::de::DeserializeOwned + shared::config::Validate + Default,
{
    match explicit {
        Some(p) => Ok(shared::config::load(p)?),
        None if Path::new(default_path).exists() => Ok(shared::config::load(default_path)?),
        None => Ok(T::default()),
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    }
}

pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    // Resuming from the run's own config.toml (as `learner serve` does) reads it as a run's
    // config: a key it lacks keeps the behaviour the run trained with.
    let own_config = match (&args.config, &args.out) {
        (Some(config), Some(out)) if args.resume => same_file(config, &out.join("config.toml")),
        _ => false,
    };
    let mut cfg: LearnerConfig = match &args.config {
        Some(config) if own_config => shared::config::load_run_config(config)?,
        _ => load_or_default(args.config.as_deref(), "configs/learner.toml")?,
    };
    let controller_cfg: ControllerConfig =
        load_or_default(args.controller_config.as_deref(), "configs/controller.toml")?;
    if let Some(t) = &args.task {
        cfg.task = t.clone();
    }
    if let Some(m) = args.method {
        cfg.method = m;
    }
    if let Some(s) = args.steps {
        cfg.total_steps = s;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if let Some(e) = args.env {
        cfg.env = e;
    }
    if let Some(i) = &args.instance {
        cfg.instance = i.clone();
    }
    tune_allocator();
    tch::set_num_threads(args.threads.unwrap_or_else(default_threads).max(1));

    let out = match args.out.clone() {
        Some(out) => out,
        None => PathBuf::from(format!(
            "runs/{}-{}-s{}",
            sim::load_task(&cfg.task)?.name,
            method_name(cfg.method),
            cfg.seed
        )),
    };
    let ckpt_root = out.join("checkpoints");
    // Before the IL agent is built (minutes on USB), not after.
    if !args.resume && ckpt_root.exists() {
        bail!(
            "{} already holds a run; pass --resume to continue it or --out for a new directory",
            out.display()
        );
    }
    // Training and validation episodes take the stall retreat only with `retreat.in_training`;
    // config.toml keeps the run's setting, which `learner eval` evaluates with.
    let env = build_insertion_env(
        &cfg.for_training(),
        &controller_cfg,
        Some(&skill_cache_dir(&out)),
    )?;
    cfg.sac = resolve_sac_config(&cfg, &env)?;
    let task = env.task().clone();
    let mut trainer = Trainer::new(env, &cfg.sac, cfg.seed);
    let mut resumed_from = None;
    if args.resume {
        resumed_from = resume_latest(&mut trainer, &ckpt_root)?;
        if resumed_from.is_none() {
            eprintln!(
                "no checkpoint under {}: starting fresh",
                ckpt_root.display()
            );
        }
    }
    let mut run = RunDir::open(&out, Some(trainer.counters.episodes))?;
    let mut validation = Validation::open(
        &cfg.for_training(),
        &controller_cfg,
        &out,
        trainer.counters.steps,
    )?;
    // Until the first validation check the best policy is the best training window's; from the
    // first check on, validation's (the first check replaces it whatever its score: the two
    // scores are not comparable).
    let mut best = match &validation {
        Some(v) if v.has_checked() => {
            BestCheckpoint::open_scored(&out, &v.scores(), trainer.counters.steps)?
        }
        _ => BestCheckpoint::open(&out, &run.rows, trainer.counters.steps)?,
    };
    write_atomic(&out.join("config.toml"), toml::to_string(&cfg)?.as_bytes())?;
    write_atomic(
        &out.join("controller.toml"),
        toml::to_string(&controller_cfg)?.as_bytes(),
    )?;
    install_signal_handlers().context("installing SIGINT/SIGTERM handlers")?;
    if let Some(dir) = &resumed_from {
        eprintln!(
            "resumed from {} at step {} (episode {})",
            dir.display(),
            trainer.counters.steps,
            trainer.counters.episodes
        );
    }
    let through = match cfg.env {
        EnvKind::Local => "in-process".to_owned(),
        EnvKind::Ipc => format!(
            "through controller-rt `{}` ({})",
            cfg.instance,
            match cfg.ipc.mode {
                IpcMode::Lockstep => "lockstep",
                IpcMode::Realtime => "real time",
            }
        ),
    };
    eprintln!(
        "learning {} {through} with method {} (seed {}), {} steps, {:?}, {} threads -> {}",
        task.name,
        method_name(cfg.method),
        cfg.seed,
        cfg.total_steps,
        trainer.agent.device,
        tch::get_num_threads(),
        out.display()
    );

    let retreat = &cfg.retreat;
    eprintln!(
        "stall retreat: {}",
        match (retreat.after_steps, retreat.in_training) {
            (0, _) => "off".to_owned(),
            (after, true) => format!("after {after} stalled steps, in training and `learner eval`"),
            (after, false) => format!(
                "after {after} stalled steps in `learner eval` only (retreat.in_training = false)"
            ),
        }
    );

    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(cfg.total_steps)
    };
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps ({per_sec}, ETA {eta}) {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(trainer.counters.steps);
    let first_step = trainer.counters.steps;
    let train_started = Instant::now();
    let mut interrupted = false;
    while trainer.counters.steps < cfg.total_steps {
        let outcome = trainer.step()?;
        if outcome.episode_return.is_some()
            && let Some(summary) = trainer.env.last_episode().copied()
        {
            let frozen = trainer.env.modular().is_frozen();
            let row = run.log_episode(
                trainer.counters.episodes,
                trainer.counters.steps,
                &summary,
                frozen,
                started.elapsed().as_secs_f64(),
                trainer.last_episode_updates().as_ref(),
            )?;
            let mut msg = format!(
                "ep {} success {:.0}% collisions {:.0}% last {} {:.1}",
                row.episode,
                100.0 * row.success_rate_20,
                row.collision_pct,
                row.outcome,
                row.episode_return
            );
            if let Some(weights) = trainer.env.start_weights() {
                let percent: Vec<String> = weights
                    .iter()
                    .map(|w| format!("{:.0}", 100.0 * w))
                    .collect();
                msg.push_str(&format!(" starts [{}]%", percent.join(" ")));
            }
            if args.quiet && row.episode.is_multiple_of(20) {
                eprintln!("step {} {msg}", trainer.counters.steps);
            }
            bar.set_message(msg);
            match validation.as_mut() {
                Some(v) if v.due(row) => {
                    let row = row.clone();
                    let first = !v.has_checked();
                    let check = v.check(&mut trainer, &row, |score| first || best.beats(score))?;
                    let (score, is_best) = (check.score(), check.best);
                    let line = format!(
                        "validation after episode {} (training {:.0}%): {}/{} [{} {} {} {}]{}",
                        row.episode,
                        100.0 * row.success_rate_20,
                        check.successes,
                        check.trials,
                        check.group_1,
                        check.group_2,
                        check.group_3,
                        check.group_4,
                        if is_best { ", new best" } else { "" }
                    );
                    if args.quiet {
                        eprintln!("step {} {line}", trainer.counters.steps);
                    } else {
                        bar.println(line);
                    }
                    if is_best {
                        best.save(&trainer, score)?;
                    }
                }
                Some(v) if v.has_checked() => {}
                _ => {
                    if best.improves(row) {
                        best.save(&trainer, BestScore::rate(row.success_rate_20))?;
                    }
                }
            }
        }
        if trainer.counters.steps.is_multiple_of(25) {
            bar.set_position(trainer.counters.steps);
        }
        if cfg.checkpoint_every > 0 && trainer.counters.steps.is_multiple_of(cfg.checkpoint_every) {
            trainer.save_checkpoint(&ckpt_root, 2)?;
        }
        if stop_requested() {
            interrupted = true;
            break;
        }
    }
    bar.finish_and_clear();
    let dir = trainer.save_checkpoint(&ckpt_root, 2)?;
    let curve = run.plot_learning_curve(
        &format!(
            "{} / {} / seed {}",
            task.name,
            method_name(cfg.method),
            cfg.seed
        ),
        best.best().map(|(step, _)| step),
    )?;
    let train_s = train_started.elapsed().as_secs_f64();
    let trained = trainer.counters.steps - first_step;
    let converged = metrics::steps_to_converge(run.records());
    let collision = metrics::collision_percentage(run.records());
    let success = metrics::recent_success_rate(run.records(), metrics::CONVERGENCE_WINDOW);
    let validated = validation.as_ref().is_some_and(Validation::has_checked);
    let summary = serde_json::json!({
        "task": task.name,
        "method": method_name(cfg.method),
        "seed": cfg.seed,
        "steps": trainer.counters.steps,
        "episodes": trainer.counters.episodes,
        "steps_to_converge": converged,
        "collision_percentage": collision,
        "final_success_rate_20": success,
        "interrupted": interrupted,
        "train_seconds": train_s,
        "steps_per_second": trained as f64 / train_s.max(1e-9),
        "checkpoint": dir.display().to_string(),
        "best_checkpoint": best.dir()?.map(|d| d.display().to_string()),
        "best_step": best.best().map(|(step, _)| step),
        "best_chosen_by": if validated { "validation" } else { "training_success_rate_20" },
        "best_success_rate_20": best.best().and_then(|(step, rate)| if validated {
            run.rows.iter().find(|r| r.end_step == step).map(|r| r.success_rate_20)
        } else {
            Some(rate)
        }),
        "best_validation_success_rate": best.best().filter(|_| validated).map(|(_, rate)| rate),
        "validation_checks": validation.as_ref().map(|v| v.rows().len()),
        "training_by_start_group": by_start_group(&run.rows, 100),
        "stall_retreats": {
            "episodes": run.rows.iter().filter(|r| r.retreats.is_some_and(|n| n > 0)).count(),
            "retreats": run.rows.iter().filter_map(|r| r.retreats).sum::<u32>(),
        },
        "algorithm1": {
            "releases": trainer.env.modular().releases(),
            "recalls": trainer.env.modular().recalls(),
            "kept": trainer.env.modular().kept(),
        },
    });
    write_atomic(
        &out.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    println!(
        "{} steps, {} episodes, success rate (last 20) {:.0}%, collisions {:.1}%, steps to converge {}",
        trainer.counters.steps,
        trainer.counters.episodes,
        100.0 * success,
        collision,
        converged.map_or("not reached".to_owned(), |s| s.to_string())
    );
    if let Some((step, rate)) = best.best() {
        let by = if validated {
            "in validation"
        } else {
            "over 20 training episodes"
        };
        println!(
            "best policy: {:.0}% success {by} at step {step} ({})",
            100.0 * rate,
            BestCheckpoint::root_of(&out).display()
        );
    }
    println!(
        "{trained} steps in {train_s:.1} s ({:.0} steps/s = {:.0}x real time); run {}; curve {}",
        trained as f64 / train_s.max(1e-9),
        trained as f64 * shared::ACTION_PERIOD_S / train_s.max(1e-9),
        out.display(),
        curve.display()
    );
    if interrupted {
        bail!(
            "interrupted at step {}; checkpoint {} (continue with --resume)",
            trainer.counters.steps,
            dir.display()
        );
    }
    Ok(())
}

/// Per `learner eval` start-pose group, the training episodes that started in it and the success
/// rate of its newest `newest` ones: where in the start distribution the policy still fails.
fn by_start_group(rows: &[EpisodeRow], newest: usize) -> serde_json::Value {
    let groups: Vec<serde_json::Value> = (1..=4u32)
        .map(|g| {
            let of_group: Vec<&EpisodeRow> =
                rows.iter().filter(|r| r.start_group == Some(g)).collect();
            let recent = &of_group[of_group.len().saturating_sub(newest)..];
            let successes = recent.iter().filter(|r| r.outcome == "success").count();
            serde_json::json!({
                "group": g,
                "episodes": of_group.len(),
                "recent_episodes": recent.len(),
                "recent_success_rate": (!recent.is_empty())
                    .then(|| successes as f64 / recent.len() as f64),
            })
        })
        .collect();
    serde_json::Value::Array(groups)
}
