//! `cargo run --release -p sim --bin sim-bench`: cost of one 2 ms control tick (servo model,
//! physics with all substeps, wrist, sensor) over full scripted insertions of every task, on one
//! core. Prints per task: ticks/s, real-time factor (simulated time / wall time), and the median
//! and p99 tick time in free motion and in contact.
//!
//! Options: `--runs N` (scripted insertions per task, default 3), `--substeps N` (override the
//! tasks' solver substeps), task names to restrict. ticks/s and RTF come from the mean tick time
//! (wall clock, so preemption by other processes counts); the percentiles show the typical cost.

use rand::SeedableRng;
use sim::expert::Expert;
use sim::{Sim, load_task, task_names};
use std::time::Instant;

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

fn main() -> anyhow::Result<()> {
    let mut runs = 3;
    let mut substeps: Option<u32> = None;
    let mut tasks = Vec::new();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--runs" {
            runs = args
                .next()
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| anyhow::anyhow!("--runs needs a number"))?;
        } else if a == "--substeps" {
            substeps = args.next().and_then(|v| v.parse().ok());
            anyhow::ensure!(substeps.is_some(), "--substeps needs a number");
        } else {
            tasks.push(a);
        }
    }
    if tasks.is_empty() {
        tasks = task_names();
    }
    println!(
        "{:7} {:>7} {:>10} {:>8} | {:>9} {:>9} | {:>9} {:>9} | {:>7} | {:>8}",
        "task",
        "ticks",
        "ticks/s",
        "RTF",
        "free p50",
        "free p99",
        "cont p50",
        "cont p99",
        "contact",
        "seated"
    );
    println!(
        "{:7} {:>7} {:>10} {:>8} | {:>9} {:>9} | {:>9} {:>9} | {:>7} |",
        "", "", "", "", "us", "us", "us", "us", "%"
    );
    for name in &tasks {
        let mut task = load_task(name)?;
        if let Some(n) = substeps {
            task.contact.substeps = n;
        }
        let mut sim = Sim::new(&task, 1)?;
        let expert = Expert::new(&sim)?;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut free = Vec::new();
        let mut contact = Vec::new();
        let mut total = 0.0;
        let mut seated = 0;
        for _ in 0..runs {
            let start = sim.sample_start_pose();
            let plan = expert.plan(&sim, &start, &mut rng, true);
            sim.reset(&start);
            for cmd in &plan.commands {
                let t0 = Instant::now();
                let s = sim.step(cmd);
                let dt = t0.elapsed().as_secs_f64();
                total += dt;
                if s.contact {
                    contact.push(dt * 1e6);
                } else {
                    free.push(dt * 1e6);
                }
            }
            seated += usize::from(sim.sensors().truth.seated);
        }
        free.sort_by(f64::total_cmp);
        contact.sort_by(f64::total_cmp);
        let ticks = free.len() + contact.len();
        let per_s = ticks as f64 / total;
        println!(
            "{:7} {:>7} {:>10.0} {:>7.0}x | {:>9.1} {:>9.1} | {:>9.1} {:>9.1} | {:>6.0}% | {:>4}/{}",
            name,
            ticks,
            per_s,
            per_s * shared::CONTROL_PERIOD_S,
            percentile(&free, 0.5),
            percentile(&free, 0.99),
            percentile(&contact, 0.5),
            percentile(&contact, 0.99),
            100.0 * contact.len() as f64 / ticks.max(1) as f64,
            seated,
            runs
        );
    }
    Ok(())
}
