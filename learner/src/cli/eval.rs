//! `learner eval`: the paper's Table 1 protocol on a training run's best (or newest) checkpoint.

use crate::insertion::eval::{CheckpointChoice, EvalActor, evaluate_run};
use crate::insertion::modular::DMP_PARAMS;
use crate::insertion::run::{write_atomic, write_csv};
use crate::insertion::trace::TRACE_HEADER;
use crate::sac::train::{default_threads, tune_allocator};
use clap::Args;
use shared::config::EvalPolicy;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Run directory written by `learner train` (config.toml, controller.toml, checkpoints/).
    #[arg(long)]
    pub run: PathBuf,
    /// Trials per start-pose group (paper: 20).
    #[arg(long, default_value_t = 20)]
    pub episodes_per_group: u32,
    /// Seed of the trials' start poses (trial k of group g uses seed + g * trials + k).
    #[arg(long, default_value_t = 1_000_000)]
    pub seed: u64,
    /// Which checkpoint: `best` (the best training success rate, `<run>/best/`), `last` (the end
    /// of training, `<run>/checkpoints/`) or a checkpoint directory; default the best if the run
    /// has one, else the last.
    #[arg(long, value_name = "best|last|DIR")]
    pub checkpoint: Option<String>,
    /// `deterministic` (tanh(mu)) or `stochastic` (actions drawn from the policy as in training,
    /// the noise seeded by each trial's seed); default the policy the run's validation checks
    /// ran (`[validation] policy`, which chose `best/`), deterministic if it ran none.
    #[arg(long, value_parser = parse_policy)]
    pub policy: Option<EvalPolicy>,
    /// Evaluate the nominal controller instead of the learned policy: no motion offset, the
    /// base gains and `exploration.nominal_selection`, the same at every step, on the DMP
    /// trajectory the checkpoint froze (or `--dmp`'s). It tells what SAC adds to the trajectory.
    #[arg(long)]
    pub nominal: bool,
    /// Freeze these 12 DMP parameters (C_t x, y, z, roll, pitch, yaw, then delta-omega in the
    /// same order; action scale, each in [-1, 1]) for every trial instead of the checkpoint's.
    #[arg(long, value_name = "C1,...,C6,D1,...,D6", value_parser = parse_dmp, allow_hyphen_values = true)]
    pub dmp: Option<DmpVector>,
    /// Bound the rotation from the pose to the subgoal to this many degrees (0: no bound) in
    /// place of the run's `hgcil.max_subgoal_rotation_deg`; the run's skill policies are used
    /// as they are (docs/learning.md, "The IL agent").
    #[arg(long, value_name = "DEG")]
    pub max_subgoal_rotation_deg: Option<f64>,
    /// Back off a stall in contact after this many stalled steps (0: never) in place of the
    /// run's `retreat.after_steps`; the retreat's other settings stay the run's
    /// (docs/learning.md, "Stall retreat").
    #[arg(long, value_name = "STEPS")]
    pub retreat_after_steps: Option<u32>,
    /// Markdown output; default `<run>/eval.md`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write the report as JSON (the groups' trials, successes, collisions and mean steps;
    /// read by `learner experiment`).
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also write every trial step by step as CSV: state in mm, N and deg, and the 14 controller
    /// dimensions of each action (columns in docs/learning.md, "Evaluation traces"); and a plot
    /// of it next to it (the same name, `.png`).
    #[arg(long, value_name = "FILE")]
    pub trace: Option<PathBuf>,
    /// libtorch threads (default: the cores minus the current load average, at least 1).
    #[arg(long)]
    pub threads: Option<i32>,
}

/// The 12 DMP parameters of `--dmp`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DmpVector(pub [f64; DMP_PARAMS]);

fn parse_dmp(s: &str) -> Result<DmpVector, String> {
    let values = s
        .split(',')
        .enumerate()
        .map(|(i, v)| {
            let x: f64 = v
                .trim()
                .parse()
                .map_err(|e| format!("component {} (`{}`): {e}", i + 1, v.trim()))?;
            if !(-1.0..=1.0).contains(&x) {
                return Err(format!(
                    "component {} is {x}; DMP parameters are in [-1, 1] (action scale)",
                    i + 1
                ));
            }
            Ok(x)
        })
        .collect::<Result<Vec<f64>, String>>()?;
    let n = values.len();
    values.try_into().map(DmpVector).map_err(|_| {
        format!("{n} components; the DMP vector has {DMP_PARAMS} (C_t 6, delta-omega 6)")
    })
}

fn parse_policy(s: &str) -> Result<EvalPolicy, String> {
    match s {
        "deterministic" => Ok(EvalPolicy::Deterministic),
        "stochastic" => Ok(EvalPolicy::Stochastic),
        _ => Err(format!(
            "unknown policy `{s}`; one of deterministic, stochastic"
        )),
    }
}

/// The policy the validation checks of the run in `run` ran: the one its `best/` was chosen by.
fn validation_policy(run: &std::path::Path) -> anyhow::Result<EvalPolicy> {
    let cfg = shared::config::load_run_config(run.join("config.toml"))?;
    Ok(cfg.validation.checked_policy())
}

pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    tune_allocator();
    tch::set_num_threads(args.threads.unwrap_or_else(default_threads).max(1));
    let choice = args
        .checkpoint
        .as_deref()
        .map_or(CheckpointChoice::BestOrLast, CheckpointChoice::parse);
    if let Some(path) = &args.trace {
        anyhow::ensure!(
            path.extension().is_none_or(|e| e != "png"),
            "--trace {}: the trace is CSV and its plot goes next to it as .png; name it .csv",
            path.display()
        );
    }
    let policy = match args.policy {
        Some(p) => p,
        None => validation_policy(&args.run)?,
    };
    let mut trace = args.trace.as_ref().map(|_| Vec::new());
    let report = evaluate_run(
        &args.run,
        &choice,
        args.episodes_per_group,
        args.seed,
        &EvalActor {
            policy,
            nominal: args.nominal,
            dmp: args.dmp.map(|d| d.0),
            max_subgoal_rotation_deg: args.max_subgoal_rotation_deg,
            retreat_after_steps: args.retreat_after_steps,
        },
        trace.as_mut(),
    )?;
    let md = report.markdown();
    let out = args.out.unwrap_or_else(|| args.run.join("eval.md"));
    write_atomic(&out, md.as_bytes())?;
    if let Some(json) = &args.json {
        write_atomic(json, serde_json::to_string_pretty(&report)?.as_bytes())?;
    }
    let trace_png = args.trace.as_ref().map(|p| p.with_extension("png"));
    if let (Some(path), Some(png), Some(rows)) = (&args.trace, &trace_png, &trace) {
        write_csv(path, &TRACE_HEADER, rows)?;
        let title = format!(
            "{} / {} / seed {}, step {}, {}",
            report.task,
            report.method,
            report.seed,
            report.checkpoint_steps,
            if report.nominal_controller {
                "nominal controller"
            } else {
                report.policy.name()
            }
        );
        crate::insertion::trace::plot(png, rows, &title)?;
    }
    print!("{md}");
    println!("\nwritten to {}", out.display());
    if let (Some(path), Some(png)) = (&args.trace, &trace_png) {
        println!(
            "trace ({} rows) written to {} (plot: {})",
            trace.map_or(0, |r| r.len()),
            path.display(),
            png.display()
        );
    }
    Ok(())
}
