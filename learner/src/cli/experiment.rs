//! `learner experiment`: run a spec's training runs locally, emit them as cluster jobs, and
//! collect the paper's figures and tables from finished runs (docs/experiments.md).

use crate::experiment::emit::{self, EmitOptions};
use crate::experiment::report;
use crate::experiment::runner::{self, RunOptions};
use crate::experiment::spec::{Spec, parse_duration_s};
use crate::insertion::run::write_atomic;
use anyhow::{Context, bail};
use clap::{Args, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct ExperimentArgs {
    #[command(subcommand)]
    pub command: ExperimentCommand,
}

#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Train every run of the spec as a `learner train` child process (finished runs are
    /// skipped, unfinished ones resumed), evaluate them if the report has Table 1, and write
    /// the report into `<out>/report/`.
    Run(RunArgs),
    /// Write the report of the finished runs under `--dir` into `<dir>/report/`.
    Collect(CollectArgs),
    /// Write a Slurm array job script or a Kubernetes Indexed Job manifest for the spec.
    Emit(EmitArgs),
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Experiment spec, e.g. `configs/experiments/fig6.toml`.
    #[arg(long)]
    pub spec: PathBuf,
    /// Runs at once (each a single-threaded process); default: the number of cores.
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Experiment run directory; default `runs/experiments/<name>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// List the runs, their state (new, resume, finished) and commands; start nothing.
    #[arg(long)]
    pub dry_run: bool,
}

#[derive(Debug, Args)]
pub struct CollectArgs {
    #[arg(long)]
    pub spec: PathBuf,
    /// Directory holding the run directories (`<task>-<method>[-<variant>]-s<seed>`).
    #[arg(long)]
    pub dir: PathBuf,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Format {
    Slurm,
    K8s,
}

#[derive(Debug, Args)]
pub struct EmitArgs {
    #[arg(long)]
    pub spec: PathBuf,
    #[arg(long, value_enum)]
    pub format: Format,
    /// Output file; default standard output.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Kubernetes: container image with `learner` on its PATH and `configs/tasks` in its
    /// working directory.
    #[arg(long)]
    pub image: Option<String>,
    /// The shared run directory as the jobs see it. Slurm default
    /// `runs/experiments/<name>` (relative to the submit directory); Kubernetes default `/runs`
    /// (where the claim is mounted).
    #[arg(long)]
    pub run_dir: Option<String>,
    /// Directory the jobs run in (holds `configs/tasks`).
    #[arg(long)]
    pub workdir: Option<String>,
    /// Wall-clock limit per run, HH:MM:SS; default the spec's `cluster.time`.
    #[arg(long)]
    pub time: Option<String>,
    /// Kubernetes: runs at once; default the spec's `cluster.parallelism`.
    #[arg(long)]
    pub parallelism: Option<u32>,
    /// Kubernetes: PersistentVolumeClaim of the shared run directory; default `<name>-runs`.
    #[arg(long)]
    pub claim: Option<String>,
    /// Slurm: the `learner` command on the nodes (overridable at submit time with $LEARNER).
    #[arg(long)]
    pub learner: Option<String>,
}

pub fn run(args: ExperimentArgs) -> anyhow::Result<()> {
    match args.command {
        ExperimentCommand::Run(a) => run_local(a),
        ExperimentCommand::Collect(a) => collect(a),
        ExperimentCommand::Emit(a) => emit(a),
    }
}

fn run_local(args: RunArgs) -> anyhow::Result<()> {
    let spec = Spec::load(&args.spec)?;
    let jobs = match args.jobs {
        Some(0) => bail!("--jobs must be at least 1"),
        Some(j) => j,
        None => std::thread::available_parallelism().map_or(1, |n| n.get()),
    };
    let opts = RunOptions {
        out: args
            .out
            .unwrap_or_else(|| PathBuf::from(format!("runs/experiments/{}", spec.name()))),
        jobs,
        dry_run: args.dry_run,
        learner: std::env::current_exe().context("locating the learner binary")?,
    };
    runner::run(&spec, &opts)
}

fn collect(args: CollectArgs) -> anyhow::Result<()> {
    let spec = Spec::load(&args.spec)?;
    anyhow::ensure!(
        args.dir.is_dir(),
        "{} is not a directory of runs",
        args.dir.display()
    );
    let plan = spec.plan()?;
    let (collected, files) = report::collect(&spec, &plan, &args.dir)?;
    for (name, why) in &collected.missing {
        eprintln!("not in the report: {name}: {why}");
    }
    println!(
        "{} of {} runs; report {}",
        collected.finished.len(),
        collected.planned,
        files.markdown.display()
    );
    Ok(())
}

fn emit(args: EmitArgs) -> anyhow::Result<()> {
    let spec = Spec::load(&args.spec)?;
    let plan = spec.plan()?;
    let mut opts = EmitOptions::defaults(&spec);
    if let Format::K8s = args.format {
        opts.run_dir = "/runs".to_owned();
    }
    if let Some(d) = args.run_dir {
        opts.run_dir = d;
    }
    if let Some(i) = args.image {
        opts.image = i;
    }
    if let Some(w) = args.workdir {
        opts.workdir = Some(w);
    }
    if let Some(t) = args.time {
        anyhow::ensure!(
            parse_duration_s(&t).is_some(),
            "--time `{t}` is not HH:MM:SS"
        );
        opts.time = t;
    }
    if let Some(p) = args.parallelism {
        anyhow::ensure!(p > 0, "--parallelism must be at least 1");
        opts.parallelism = p;
    }
    if let Some(c) = args.claim {
        opts.claim = c;
    }
    if let Some(l) = args.learner {
        opts.learner = l;
    }
    let text = match args.format {
        Format::Slurm => emit::slurm(&spec, &plan, &opts)?,
        Format::K8s => {
            anyhow::ensure!(
                opts.run_dir.starts_with('/'),
                "--run-dir `{}`: a Kubernetes mount path must be absolute",
                opts.run_dir
            );
            emit::k8s(&spec, &plan, &opts)?
        }
    };
    match args.out {
        Some(path) => {
            write_atomic(&path, text.as_bytes())?;
            eprintln!("{} jobs written to {}", plan.runs.len(), path.display());
        }
        None => print!("{text}"),
    }
    Ok(())
}
