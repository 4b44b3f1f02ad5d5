//! `learner sac ...`: SAC experiments on the validation environment, and the update benchmark.

use crate::env::{Environment, Pendulum};
use crate::insertion::run::write_atomic;
use crate::sac::train::{default_threads, install_signal_handlers, stop_requested, tune_allocator};
use crate::sac::{ReplayBuffer, Sac, Trainer, evaluate, rng::Stream};
use anyhow::{Context, bail};
use clap::{Args, Subcommand};
use shared::config::{LearnerConfig, SacConfig};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Debug, Args)]
pub struct SacArgs {
    #[command(subcommand)]
    pub command: SacCommand,
}

#[derive(Debug, Subcommand)]
pub enum SacCommand {
    /// Train SAC on Gymnasium's Pendulum-v1 (Rust port) and evaluate the deterministic policy.
    Pendulum(PendulumArgs),
    /// Gradient updates per second of one SAC update at the given sizes (random data).
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
pub struct PendulumArgs {
    /// Environment steps to train for (total, including those of a resumed checkpoint).
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Deterministic evaluation episodes after training.
    #[arg(long, default_value_t = 10)]
    pub eval_episodes: u32,
    /// Run directory (checkpoints in `<out>/checkpoints`, result in `<out>/result.json`);
    /// default `runs/sac-pendulum-seed<seed>`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue from the newest checkpoint in `<out>/checkpoints`.
    #[arg(long)]
    pub resume: bool,
    /// A learner config (`configs/learner.toml` format); its `[sac]` table and
    /// `checkpoint_every` are used. Default: the built-in defaults (Stable-Baselines3's).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Checkpoint every this many steps (0: only at the end and on SIGINT/SIGTERM);
    /// overrides the config.
    #[arg(long)]
    pub checkpoint_every: Option<u64>,
    /// libtorch intra-op threads. Default: the available cores minus the load other processes
    /// put on them (1-minute load average), at least 1; OpenMP threads that must share cores
    /// with other work spin and run several times slower than one thread.
    #[arg(long)]
    pub threads: Option<i32>,
    /// Train on the CPU even when CUDA is available.
    #[arg(long)]
    pub cpu: bool,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    #[arg(long, default_value_t = 40)]
    pub obs: usize,
    #[arg(long, default_value_t = 26)]
    pub act: usize,
    #[arg(long, default_value_t = 1000)]
    pub updates: u32,
    #[arg(long, default_value_t = 2)]
    pub threads: i32,
    #[arg(long)]
    pub cpu: bool,
    /// Also time Stable-Baselines3's SAC update at the same sizes and threads (runs `python3`,
    /// which must import stable_baselines3 and gymnasium; CPU).
    #[arg(long)]
    pub sb3: bool,
}

/// Times `SAC.train` of Stable-Baselines3 on a replay buffer of random transitions.
/// argv: obs act updates threads.
const SB3_BENCH: &str = r#"
import sys, time
import numpy as np, torch, gymnasium as gym
from stable_baselines3 import SAC
from stable_baselines3.common.logger import configure
obs, act, n, threads = map(int, sys.argv[1:5])
torch.set_num_threads(threads)
class Box(gym.Env):
    observation_space = gym.spaces.Box(-1.0, 1.0, (obs,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (act,), np.float32)
    def reset(self, seed=None, options=None):
        return np.zeros(obs, np.float32), {}
    def step(self, a):
        return np.zeros(obs, np.float32), 0.0, False, False, {}
cap = 10000
model = SAC("MlpPolicy", Box(), buffer_size=cap, device="cpu", seed=0)
model.set_logger(configure(None, [""]))
rb, rng = model.replay_buffer, np.random.default_rng(0)
rb.observations[:] = rng.uniform(-1, 1, rb.observations.shape)
rb.next_observations[:] = rng.uniform(-1, 1, rb.next_observations.shape)
rb.actions[:] = rng.uniform(-1, 1, rb.actions.shape)
rb.rewards[:] = rng.uniform(-1, 0, rb.rewards.shape)
rb.full = True
model.train(gradient_steps=20, batch_size=256)
t = time.perf_counter()
model.train(gradient_steps=n, batch_size=256)
print(n / (time.perf_counter() - t))
"#;

pub fn run(args: SacArgs) -> anyhow::Result<()> {
    tune_allocator();
    match args.command {
        SacCommand::Pendulum(a) => pendulum(a),
        SacCommand::Bench(a) => bench(a),
    }
}

fn set_threads(threads: Option<i32>) {
    tch::set_num_threads(threads.unwrap_or_else(default_threads).max(1));
}

fn pendulum(args: PendulumArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    set_threads(args.threads);
    let (mut cfg, checkpoint_every): (SacConfig, u64) = match &args.config {
        Some(p) => {
            let lc: LearnerConfig = shared::config::load(p)?;
            (lc.sac, lc.checkpoint_every)
        }
        // Pendulum validates Stable-Baselines3's SAC itself, without the insertion task's
        // layer-normalised critics.
        None => (
            SacConfig::default(),
            LearnerConfig::default().checkpoint_every,
        ),
    };
    let checkpoint_every = args.checkpoint_every.unwrap_or(checkpoint_every);
    if args.cpu {
        cfg.cuda = false;
    }
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/sac-pendulum-seed{}", args.seed)));
    let ckpt_root = out.join("checkpoints");
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    install_signal_handlers().context("installing SIGINT/SIGTERM handlers")?;

    let mut tr = Trainer::new(Pendulum::new(args.seed), &cfg, args.seed);
    if args.resume {
        match tr.resume_latest(&ckpt_root)? {
            Some(dir) => eprintln!(
                "resumed from {} at step {} (episode {})",
                dir.display(),
                tr.counters.steps,
                tr.counters.episodes
            ),
            None => eprintln!(
                "no checkpoint under {}: starting fresh",
                ckpt_root.display()
            ),
        }
    }
    println!(
        "SAC Pendulum-v1 seed {} on {:?}, {} threads, {} steps",
        args.seed,
        tr.agent.device,
        tch::get_num_threads(),
        args.steps
    );

    let bar = indicatif::ProgressBar::new(args.steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_position(tr.counters.steps);
    let train_started = Instant::now();
    let first_step = tr.counters.steps;
    let mut last_return = f64::NAN;
    while tr.counters.steps < args.steps {
        let o = tr.step()?;
        if let Some(r) = o.episode_return {
            last_return = r;
        }
        if tr.counters.steps % 50 == 0 {
            bar.set_position(tr.counters.steps);
            bar.set_message(format!(
                "episode {} return {last_return:.0} alpha {:.3}",
                tr.counters.episodes,
                o.update.map_or(f64::NAN, |u| u.alpha)
            ));
        }
        if checkpoint_every > 0 && tr.counters.steps % checkpoint_every == 0 {
            tr.save_checkpoint(&ckpt_root, 2)?;
        }
        if stop_requested() {
            let dir = tr.save_checkpoint(&ckpt_root, 2)?;
            bar.abandon();
            bail!(
                "interrupted at step {}; checkpoint {} (continue with --resume)",
                tr.counters.steps,
                dir.display()
            );
        }
    }
    bar.finish_and_clear();
    let train_s = train_started.elapsed().as_secs_f64();
    let trained = tr.counters.steps - first_step;
    let dir = tr.save_checkpoint(&ckpt_root, 2)?;

    // Evaluation seeds are disjoint from the training resets.
    let eval_seed = 1_000_000 + args.seed * 1000;
    let mut eval_env = Pendulum::new(eval_seed);
    let returns = evaluate(&mut tr.agent, &mut eval_env, args.eval_episodes, eval_seed)?;
    let n = returns.len().max(1) as f64;
    let mean = returns.iter().sum::<f64>() / n;
    let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    let wall = started.elapsed().as_secs_f64();
    println!(
        "evaluation returns ({} episodes): {}",
        returns.len(),
        returns
            .iter()
            .map(|r| format!("{r:.1}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!("mean evaluation return {mean:.1} +/- {std:.1}");
    println!(
        "trained {trained} steps in {train_s:.1} s ({:.0} steps/s); wall-clock {wall:.1} s; checkpoint {}",
        trained as f64 / train_s.max(1e-9),
        dir.display()
    );
    let result = serde_json::json!({
        "env": eval_env.name(),
        "seed": args.seed,
        "steps": tr.counters.steps,
        "episodes": tr.counters.episodes,
        "updates": tr.agent.updates,
        "eval_returns": returns,
        "eval_mean": mean,
        "eval_std": std,
        "train_seconds": train_s,
        "wall_seconds": wall,
        "threads": tch::get_num_threads(),
        "device": format!("{:?}", tr.agent.device),
    });
    write_atomic(
        &out.join("result.json"),
        serde_json::to_string_pretty(&result)?.as_bytes(),
    )?;
    Ok(())
}

fn bench(args: BenchArgs) -> anyhow::Result<()> {
    tch::set_num_threads(args.threads.max(1));
    let cfg = SacConfig {
        cuda: !args.cpu,
        ..SacConfig::default()
    };
    let mut agent = Sac::new(&cfg, args.obs, args.act, 0);
    let cap = 10_000;
    let mut buf = ReplayBuffer::new(cap, args.obs, args.act);
    let mut rng = Stream::new(0, 99);
    let (mut o, mut a, mut n) = (
        vec![0.0; args.obs],
        vec![0.0; args.act],
        vec![0.0; args.obs],
    );
    for _ in 0..cap {
        o.iter_mut().for_each(|x| *x = rng.uniform(-1.0, 1.0));
        n.iter_mut().for_each(|x| *x = rng.uniform(-1.0, 1.0));
        a.iter_mut().for_each(|x| *x = rng.uniform(-1.0, 1.0));
        buf.push(&o, &a, rng.uniform(-1.0, 0.0), &n, false);
    }
    let b = cfg.batch_size as usize;
    for _ in 0..20 {
        let batch = buf.sample(b, &mut rng, agent.device);
        agent.update(&batch);
    }
    let t = Instant::now();
    for _ in 0..args.updates {
        let batch = buf.sample(b, &mut rng, agent.device);
        agent.update(&batch);
    }
    let ours = f64::from(args.updates) / t.elapsed().as_secs_f64();
    println!(
        "SAC update: obs {}, act {}, batch {b}, hidden {:?}, {} threads, load average {}",
        args.obs,
        args.act,
        cfg.hidden,
        tch::get_num_threads(),
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .split_whitespace()
            .next()
            .unwrap_or("?")
    );
    println!("| implementation | device | updates/s | ms/update |");
    println!("|---|---|---|---|");
    println!(
        "| learner (tch) | {:?} | {ours:.1} | {:.2} |",
        agent.device,
        1e3 / ours
    );
    if args.sb3 {
        let out = std::process::Command::new("python3")
            .arg("-c")
            .arg(SB3_BENCH)
            .args([
                args.obs.to_string(),
                args.act.to_string(),
                args.updates.to_string(),
                args.threads.to_string(),
            ])
            .output()
            .context("running python3 for the Stable-Baselines3 benchmark")?;
        if !out.status.success() {
            bail!(
                "Stable-Baselines3 benchmark failed ({}): {}",
                out.status,
                String::from_utf8_lossy(&out.stderr)
            );
        }
        let text = String::from_utf8_lossy(&out.stdout);
        let theirs: f64 = text
            .lines()
            .last()
            .unwrap_or("")
            .trim()
            .parse()
            .with_context(|| format!("Stable-Baselines3 benchmark printed {text:?}"))?;
        println!(
            "| Stable-Baselines3 | Cpu | {theirs:.1} | {:.2} |",
            1e3 / theirs
        );
        println!("speed-up: {:.2}x", ours / theirs);
    }
    Ok(())
}
