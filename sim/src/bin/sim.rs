//! `sim`: inspect tasks, generate demonstrations, render geometry.
//!
//! - `sim check [TASK...]`: load and validate tasks, plan the expert's path, run one
//!   demonstration each and print what happened.
//! - `sim demos TASK -k 5 --seed 1 --out DIR`: k demonstrations as RTDE-recorder CSV files.
//! - `sim render TASK --out task.png [--demos DIR] [-k 3]`: PNG with two orthogonal views.

use anyhow::Context;
use clap::{Parser, Subcommand};
use rand::SeedableRng;
use sim::expert::{self, Expert};
use sim::{Sim, load_task, task_names};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "sim",
    about = "Insertion task simulator: checks, demonstrations, renders"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate tasks, plan the expert path and run one demonstration of each.
    Check {
        /// Task names or .toml paths (default: every file in configs/tasks).
        tasks: Vec<String>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// Write k demonstrations of a task as RTDE-recorder CSV files (`<out>/<task>-<i>.csv`).
    Demos {
        task: String,
        #[arg(short, default_value_t = 5)]
        k: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "demos")]
        out: PathBuf,
        /// Keep every n-th sample (1 = 500 Hz, 4 = 125 Hz).
        #[arg(long, default_value_t = 1)]
        decimate: usize,
    },
    /// Render a task's geometry and trajectories to a PNG (side view x-z and top view x-y).
    Render {
        task: String,
        #[arg(long, default_value = "task.png")]
        out: PathBuf,
        /// Directory with `<task>-*.csv` demonstrations to draw; without it, k fresh ones.
        #[arg(long)]
        demos: Option<PathBuf>,
        #[arg(short, default_value_t = 3)]
        k: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Check { tasks, seed } => {
            let tasks = if tasks.is_empty() {
                task_names()
            } else {
                tasks
            };
            for name in tasks {
                let task = load_task(&name)?;
                let mut sim = Sim::new(&task, seed)?;
                let expert = Expert::new(&sim)?;
                let start = sim.sample_start_pose();
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                let demo = expert.demonstrate(&mut sim, &start, &mut rng);
                let s = sim.sensors();
                println!(
                    "{:6} slide {:5.1} mm, demo tilt {:5.1} deg, {:5} ticks, seated {}, \
                     max |F| [{:.1} {:.1} {:.1}] N, max |T| [{:.2} {:.2} {:.2}] Nm, \
                     true F [{:.1} {:.1} {:.1}], pen {:.3} mm, part err {:.2} mm",
                    task.name,
                    -expert.path().slide_out * 1e3,
                    demo.tilt.to_degrees(),
                    demo.samples.len(),
                    demo.seated,
                    demo.max_wrench[0],
                    demo.max_wrench[1],
                    demo.max_wrench[2],
                    demo.max_wrench[3],
                    demo.max_wrench[4],
                    demo.max_wrench[5],
                    demo.max_true_wrench[0],
                    demo.max_true_wrench[1],
                    demo.max_true_wrench[2],
                    s.truth.max_penetration * 1e3,
                    sim.part_pose().distance(&sim.target_pose()) * 1e3,
                );
            }
        }
        Command::Demos {
            task,
            k,
            seed,
            out,
            decimate,
        } => {
            let task = load_task(&task)?;
            let mut sim = Sim::new(&task, seed)?;
            let expert = Expert::new(&sim)?;
            let demos = expert.demonstrations(&mut sim, k, seed)?;
            for (i, demo) in demos.iter().enumerate() {
                let path = out.join(format!("{}-{i}.csv", task.name));
                expert::write_csv(&path, &demo.samples, decimate)?;
                println!(
                    "{}: {} samples, tilt {:.1} deg, max |F| {:.1} N",
                    path.display(),
                    demo.samples.len().div_ceil(decimate.max(1)),
                    demo.tilt.to_degrees(),
                    demo.max_wrench[..3].iter().cloned().fold(0.0, f64::max)
                );
            }
        }
        Command::Render {
            task,
            out,
            demos,
            k,
            seed,
        } => {
            let task = load_task(&task)?;
            let mut sim = Sim::new(&task, seed)?;
            let trajectories: Vec<Vec<shared::Pose>> = match demos {
                Some(dir) => {
                    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
                        .with_context(|| format!("reading {}", dir.display()))?
                        .flatten()
                        .map(|e| e.path())
                        .filter(|p| {
                            p.file_name().and_then(|n| n.to_str()).is_some_and(|n| {
                                n.starts_with(&format!("{}-", task.name)) && n.ends_with(".csv")
                            })
                        })
                        .collect();
                    files.sort();
                    files
                        .iter()
                        .map(|f| {
                            expert::read_csv(f).map(|s| s.into_iter().map(|(_, p)| p).collect())
                        })
                        .collect::<anyhow::Result<_>>()?
                }
                None => {
                    let expert = Expert::new(&sim)?;
                    expert
                        .demonstrations(&mut sim, k, seed)?
                        .into_iter()
                        .map(|d| d.samples.into_iter().map(|(_, p)| p).collect())
                        .collect()
                }
            };
            sim::render::render(&sim, &trajectories, &out)?;
            println!("{}", out.display());
        }
    }
    Ok(())
}
