//! `learner skill`: train and evaluate the HGCIL skill policy (and the BC baseline).

use crate::demos::{self, synthetic};
use crate::hgcil::{FollowOptions, PolicyKind, SkillPolicy, TrainOptions, follow};
use anyhow::bail;
use clap::{Args, Subcommand};
use nalgebra::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::Pose;
use shared::config::{HgcilConfig, LearnerConfig};
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct SkillArgs {
    #[command(subcommand)]
    pub command: SkillCommand,
}

#[derive(Debug, Subcommand)]
pub enum SkillCommand {
    /// Train pi(p_l | p, p_h) on demonstrations (resampled to hgcil.profile_len); writes
    /// <out> (JSON metadata) and <out>.safetensors.
    Train(TrainArgs),
    /// Drive a point follower p <- p + k (p_l - p) from perturbed demonstration starts.
    Eval(EvalArgs),
    /// Time training on 6 synthetic demonstrations, fine-tuning and one inference.
    Bench(BenchArgs),
}

#[derive(Debug, Args)]
pub struct TrainArgs {
    #[arg(long, num_args = 1.., required = true)]
    pub demos: Vec<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    /// learner.toml ([hgcil], including profile_len).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Train the behaviour-cloning baseline pi(a | s) instead.
    #[arg(long)]
    pub bc: bool,
    /// Train on the relabeled samples only, without jittered copies.
    #[arg(long)]
    pub no_augment: bool,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// libtorch intra-op threads. 1 by default: on a small, busy machine more threads than free
    /// cores make each step many times slower (measured 86 ms vs 3.7 ms per 3 x 256 step).
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    #[arg(long)]
    pub model: PathBuf,
    #[arg(long, num_args = 1.., required = true)]
    pub demos: Vec<PathBuf>,
    #[arg(long, default_value_t = 20)]
    pub trials: usize,
    /// Largest start perturbation, mm and deg.
    #[arg(long, default_value_t = 10.0)]
    pub perturb_mm: f64,
    #[arg(long, default_value_t = 5.0)]
    pub perturb_deg: f64,
    /// Policy queries per trial.
    #[arg(long, default_value_t = 100)]
    pub steps: usize,
    /// Follower gain k in (0, 1].
    #[arg(long, default_value_t = 1.0)]
    pub gain: f64,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

#[derive(Debug, Args)]
pub struct BenchArgs {
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// libtorch intra-op threads (see `skill train --threads`).
    #[arg(long, default_value_t = 1)]
    pub threads: i32,
}

pub fn run(args: SkillArgs) -> anyhow::Result<()> {
    match args.command {
        SkillCommand::Train(a) => train(a),
        SkillCommand::Eval(a) => eval(a),
        SkillCommand::Bench(a) => bench(a),
    }
}

fn hgcil_config(path: Option<&std::path::Path>) -> anyhow::Result<HgcilConfig> {
    Ok(match path {
        Some(p) => shared::config::load::<LearnerConfig>(p)?.hgcil,
        None => HgcilConfig::default(),
    })
}

fn train(a: TrainArgs) -> anyhow::Result<()> {
    tch::set_num_threads(a.threads.max(1));
    let cfg = hgcil_config(a.config.as_deref())?;
    let demos = demos::load_all(&a.demos)?;
    let trajs: Vec<Vec<Pose>> = demos
        .iter()
        .map(|d| d.resampled(cfg.profile_len as usize))
        .collect();
    let kind = if a.bc {
        PolicyKind::BehaviourCloning
    } else {
        PolicyKind::Hgcil
    };
    let t = std::time::Instant::now();
    let policy = SkillPolicy::train(
        kind,
        &trajs,
        &TrainOptions {
            config: cfg,
            seed: a.seed,
            augment: !a.no_augment,
        },
    )?;
    let r = policy.meta.train;
    println!(
        "{kind:?}: {} samples, {} epochs (best {}), held-out loss {:.5}, {:.1} s",
        r.samples,
        r.epochs,
        r.best_epoch,
        r.best_validation_loss,
        t.elapsed().as_secs_f64()
    );
    policy.save(&a.out)?;
    println!(
        "wrote {} and {}",
        a.out.display(),
        crate::hgcil::weights_path(&a.out).display()
    );
    Ok(())
}

/// `n` starts within `mm` and `deg` of `p`.
fn perturbed(p: &Pose, n: usize, mm: f64, deg: f64, seed: u64) -> Vec<Pose> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| {
            let dir = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
            let axis = Vector3::from_fn(|_, _| rng.random_range(-1.0..1.0)).normalize();
            let r: f64 = rng.random_range(0.0..1.0);
            Pose::new(
                p.position + dir * mm * 1e-3 * r,
                UnitQuaternion::from_scaled_axis(axis * deg.to_radians() * r) * p.orientation,
            )
        })
        .collect()
}

fn eval(a: EvalArgs) -> anyhow::Result<()> {
    if !(a.gain > 0.0 && a.gain <= 1.0) {
        bail!("--gain: {} is outside (0, 1]", a.gain);
    }
    let policy = SkillPolicy::load(&a.model)?;
    let demos = demos::load_all(&a.demos)?;
    let fo = FollowOptions {
        gain: a.gain,
        steps: a.steps,
        ..Default::default()
    };
    let mut ok = 0;
    let mut errors = Vec::new();
    for (i, d) in demos.iter().enumerate() {
        let goal = *d.poses.last().expect("validated non-empty");
        for s in perturbed(
            &d.poses[0],
            a.trials,
            a.perturb_mm,
            a.perturb_deg,
            a.seed + i as u64,
        ) {
            let r = follow(&policy, s, goal, &fo);
            ok += usize::from(r.success);
            errors.push(r.error_m);
        }
    }
    errors.sort_by(f64::total_cmp);
    let total = errors.len();
    println!(
        "{:?}: {ok}/{total} within 2 mm / 2 deg; final error median {:.2} mm, worst {:.2} mm",
        policy.kind(),
        errors[total / 2] * 1e3,
        errors[total - 1] * 1e3
    );
    Ok(())
}

fn bench(a: BenchArgs) -> anyhow::Result<()> {
    tch::set_num_threads(a.threads.max(1));
    let cfg = hgcil_config(a.config.as_deref())?;
    let demos = synthetic::l_insertion_set(6, 1, &Default::default(), 125.0);
    let trajs: Vec<Vec<Pose>> = demos
        .iter()
        .map(|d| d.resampled(cfg.profile_len as usize))
        .collect();
    println!("torch threads: {}", tch::get_num_threads());
    let t = std::time::Instant::now();
    let mut policy = SkillPolicy::train(
        PolicyKind::Hgcil,
        &trajs,
        &TrainOptions {
            config: cfg.clone(),
            seed: 0,
            augment: true,
        },
    )?;
    let train_s = t.elapsed().as_secs_f64();
    let t = std::time::Instant::now();
    policy.finetune(&trajs[..1], cfg.finetune_steps, &cfg, 0)?;
    let ft_s = t.elapsed().as_secs_f64();
    // A run fine-tunes with one seed throughout: from the second time on, the dropout noise is
    // the one the first fine-tuning drew.
    let t = std::time::Instant::now();
    policy.finetune(&trajs[1..2], cfg.finetune_steps, &cfg, 0)?;
    let ft_again_s = t.elapsed().as_secs_f64();
    let goal = synthetic::goal();
    let n = 2000;
    let t = std::time::Instant::now();
    let mut p = trajs[0][0];
    for _ in 0..n {
        p = policy.subgoal(&p, &goal);
    }
    let inf_us = t.elapsed().as_secs_f64() / n as f64 * 1e6;
    let r = policy.meta.train;
    println!("| what (hidden {:?}) | time | target |", cfg.hidden);
    println!("| --- | --- | --- |");
    println!(
        "| train on 6 demonstrations ({} samples, {} epochs) | {train_s:.2} s | < 20 s |",
        r.samples, r.epochs
    );
    println!(
        "| fine-tune, {} steps, first (draws its dropout noise) | {ft_s:.3} s | < 1 s |",
        cfg.finetune_steps
    );
    println!(
        "| fine-tune, {} steps, again (the noise kept, as every later one of a run) | {ft_again_s:.3} s | < 1 s |",
        cfg.finetune_steps
    );
    println!("| single inference | {inf_us:.1} us | < 100 us |");
    Ok(())
}
