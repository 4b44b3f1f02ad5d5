//! Diagnostic: how often fixed (not learned) controller actions insert the part, per IL agent.
//! It separates "the subgoals cannot lead there" from "SAC has not found the gains yet".
//!
//! ```text
//! cargo run --release -p learner --example probe -- <task> <agent> <policy> [episodes] [param]
//! ```
//!
//! - `agent`: `admp`, `demo`, `none`, `vanilla` (the IL agents of `learner train`), or `rollout`:
//!   follow the base task's first DMP, rolled out from the episode's start, open loop in time;
//!   or `plan`: the scripted expert's own plan for the task from the episode's start, 25 ticks
//!   of it per RL step (the best any subgoal policy can hand this controller).
//! - `policy`: the 14 controller dimensions of every action:
//!   `zero` (all 0: S = 0.5, base gains), `pos` (S = 1, base gains), `kp` (S = 1, K_p^p action =
//!   `param`), `noisy` (tanh(mu + param * n), n ~ N(0, 1) per step, mu = S 0.95, base gains),
//!   `random` (uniform), `sel` (S from `PROBE_S=s1,..,s6`, gain actions from `PROBE_KP` and
//!   `PROBE_KF`). A `+rdmp` suffix draws the 12 DMP dimensions uniformly per episode (else 0).
//! - `PROBE_NOISE_DIMS=lo-hi` limits `noisy`'s noise to controller dimensions lo..hi (a_p is
//!   0-6, the gains 6-8, S 8-14).
//! - `PROBE_TRACE=1` prints every step's pose, wrench and insertion depth.
//! - `PROBE_CONFIG=<learner.toml>` starts from that config instead of the built-in defaults;
//!   `PROBE_CONTROLLER=<controller.toml>` likewise for the controller (gains, damping).
//! - `PROBE_FINETUNE=<steps>` overrides `hgcil.finetune_steps`; `PROBE_DMP=d1,..,d12` fixes the
//!   12 DMP dimensions of every episode (e.g. parameters that once succeeded).
//! - `PROBE_THREADS=<n>` libtorch threads (default 1: probes run beside training runs, and
//!   oversubscribed libtorch threads slowed one from minutes to more than 20).
//!
//! Episode `k` resets with seed `1000 + k`, so every agent and policy meets the same starts.
//! Prints one line per episode (outcome, steps, return, peak force, final distance, end pose) and
//! a summary.

use anyhow::{Context, bail};
use learner::dmp::{Admp, AdmpParams, Variant};
use learner::env::Environment;
use learner::insertion::build::build_env;
use learner::insertion::env::{EpisodeEnd, LocalInsertionEnv};
use learner::insertion::il_agent::expert_demonstrations;
use learner::insertion::modular::ModularLearning;
use learner::insertion::subgoal::{ExpertPlan, SubgoalPolicy};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::Pose;
use shared::config::{ControllerConfig, LearnerConfig, Method};

fn arg<T: std::str::FromStr>(args: &[String], i: usize, default: T) -> anyhow::Result<T> {
    match args.get(i) {
        Some(s) => s
            .parse()
            .map_err(|_| anyhow::anyhow!("argument {i} `{s}` does not parse")),
        None => Ok(default),
    }
}

fn env_list(name: &str) -> anyhow::Result<Vec<f32>> {
    let text = std::env::var(name).with_context(|| format!("policy `sel` needs {name}"))?;
    text.split(',')
        .map(|v| v.trim().parse().with_context(|| format!("{name}: `{v}`")))
        .collect()
}

fn env_value(name: &str) -> anyhow::Result<f32> {
    match std::env::var(name) {
        Ok(v) => v.parse().with_context(|| format!("{name}: `{v}`")),
        Err(_) => Ok(0.0),
    }
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let threads = match std::env::var("PROBE_THREADS") {
        Ok(v) => v.parse().context("PROBE_THREADS")?,
        Err(_) => 1,
    };
    tch::set_num_threads(threads);
    // `noisy` perturbs the controller dimensions in PROBE_NOISE_DIMS=lo-hi (default 0-14).
    let trace = std::env::var("PROBE_TRACE").is_ok();
    let noise_dims = match std::env::var("PROBE_NOISE_DIMS") {
        Ok(r) => {
            let (lo, hi) = r
                .split_once('-')
                .with_context(|| format!("PROBE_NOISE_DIMS `{r}`: expected lo-hi"))?;
            lo.parse::<usize>()?..hi.parse::<usize>()?
        }
        Err(_) => 0..14,
    };
    let task: String = arg(&args, 1, "l-a2".to_string())?;
    let agent: String = arg(&args, 2, "admp".to_string())?;
    let policy: String = arg(&args, 3, "pos".to_string())?;
    let episodes: usize = arg(&args, 4, 20)?;
    let param: f32 = arg(&args, 5, 0.0)?;
    let (controller_policy, random_dmp) = match policy.strip_suffix("+rdmp") {
        Some(p) => (p.to_string(), true),
        None => (policy.clone(), false),
    };
    let method = match agent.as_str() {
        "admp" => Method::Admp,
        "demo" => Method::Demo,
        "none" => Method::None,
        "vanilla" | "rollout" | "plan" => Method::Vanilla,
        m => bail!("unknown agent `{m}`"),
    };
    let base = match std::env::var("PROBE_CONFIG") {
        Ok(path) => shared::config::load::<LearnerConfig>(&path)?,
        Err(_) => LearnerConfig::default(),
    };
    let mut cfg = LearnerConfig {
        task,
        method,
        ..base
    };
    if let Ok(v) = std::env::var("PROBE_FINETUNE") {
        cfg.hgcil.finetune_steps = v.parse().context("PROBE_FINETUNE")?;
    }
    let controller_cfg = match std::env::var("PROBE_CONTROLLER") {
        Ok(path) => shared::config::load::<ControllerConfig>(&path)?,
        Err(_) => ControllerConfig::default(),
    };
    let task = sim::load_task(&cfg.task)?;
    let own_subgoals: Option<Box<dyn SubgoalPolicy + Send>> = match agent.as_str() {
        "rollout" => {
            let base = sim::load_task(task.base_task.as_deref().unwrap_or(&task.name))?;
            let demos = expert_demonstrations(
                &base,
                6,
                learner::insertion::build::demonstration_seed(&cfg),
            )?;
            Some(Box::new(RolloutFollower {
                admp: Admp::fit(&demos, &cfg.dmp)?,
                path: Vec::new(),
                step: 0,
            }))
        }
        "plan" => Some(Box::new(ExpertPlan::new(&task, cfg.seed)?)),
        _ => None,
    };
    let mut env = match own_subgoals {
        Some(subgoals) => LocalInsertionEnv::new(
            task,
            &controller_cfg,
            cfg.reward.clone(),
            ModularLearning::new(&cfg.modular),
            subgoals,
            cfg.seed,
        )?,
        None => build_env(&cfg, &controller_cfg)?,
    };
    let act_dim = env.action_spec().dim();
    let mut obs = vec![0f32; env.observation_spec().dim()];
    let mut rng = ChaCha8Rng::seed_from_u64(12345);
    let mut counts = [0usize; 3];
    let mut distance_sum = 0.0;
    for episode in 0..episodes {
        env.reset(Some(1000 + episode as u64), &mut obs)?;
        let dmp: Vec<f32> = (0..act_dim.saturating_sub(14))
            .map(|_| {
                if random_dmp {
                    rng.random_range(-1.0..1.0)
                } else {
                    0.0
                }
            })
            .collect();
        let dmp = match std::env::var("PROBE_DMP") {
            Ok(_) => env_list("PROBE_DMP")?,
            Err(_) => dmp,
        };
        anyhow::ensure!(
            dmp.len() == act_dim.saturating_sub(14),
            "PROBE_DMP needs 12 values"
        );
        let mut t_step = 0u32;
        loop {
            t_step += 1;
            let mut a = vec![0f32; act_dim];
            match controller_policy.as_str() {
                "zero" => {}
                "pos" => a[8..14].fill(1.0),
                "kp" => {
                    a[8..14].fill(1.0);
                    a[6] = param;
                }
                "noisy" => {
                    for (i, v) in a.iter_mut().enumerate().take(14) {
                        let mu: f32 = if i >= 8 { 0.9f32.atanh() } else { 0.0 };
                        let n: f32 =
                            (0..12).map(|_| rng.random_range(0.0..1.0f32)).sum::<f32>() - 6.0;
                        let std = if noise_dims.contains(&i) { param } else { 0.0 };
                        *v = (mu + std * n).tanh();
                    }
                }
                "random" => a[..14]
                    .iter_mut()
                    .for_each(|v| *v = rng.random_range(-1.0..1.0)),
                "sel" => {
                    let s = env_list("PROBE_S")?;
                    anyhow::ensure!(s.len() == 6, "PROBE_S needs 6 values");
                    for (i, si) in s.iter().enumerate() {
                        a[8 + i] = 2.0 * si - 1.0;
                    }
                    a[6] = env_value("PROBE_KP")?;
                    a[7] = env_value("PROBE_KF")?;
                }
                p => bail!("unknown policy `{p}`"),
            }
            a[14..].copy_from_slice(&dmp);
            let t = env.step(&a, &mut obs)?;
            if trace {
                let s = env.sim().sensors();
                let (p, w) = (s.pose.position, s.wrench);
                let (roll, pitch, yaw) = s.pose.orientation.euler_angles();
                println!(
                    "  step {:3} pos [{:.4} {:.4} {:.4}] rpy [{:5.1} {:5.1} {:5.1}] deg wrench \
                     [{:6.1} {:6.1} {:6.1} | {:5.2} {:5.2} {:5.2}] depth {:.4}",
                    t_step,
                    p.x,
                    p.y,
                    p.z,
                    roll.to_degrees(),
                    pitch.to_degrees(),
                    yaw.to_degrees(),
                    w[0],
                    w[1],
                    w[2],
                    w[3],
                    w[4],
                    w[5],
                    s.truth.insertion_depth
                );
            }
            if t.terminated || t.truncated {
                let s = *env
                    .last_episode()
                    .context("episode ended without a summary")?;
                let end_pose = env.sim().sensors().pose.position;
                distance_sum += s.final_distance;
                counts[match s.end {
                    EpisodeEnd::Success => 0,
                    EpisodeEnd::Collision => 1,
                    EpisodeEnd::TimeLimit => 2,
                }] += 1;
                println!(
                    "episode {episode}: {:?} after {} steps, return {:.1}, peak force {:.1} N, \
                     final distance {:.1} mm, end position [{:.4}, {:.4}, {:.4}], DMP {}",
                    s.end,
                    s.steps,
                    s.total_reward,
                    s.peak_force,
                    s.final_distance * 1e3,
                    end_pose.x,
                    end_pose.y,
                    end_pose.z,
                    dmp.iter()
                        .map(|v| format!("{v:.3}"))
                        .collect::<Vec<_>>()
                        .join(",")
                );
                break;
            }
        }
    }
    println!(
        "{} {agent} {policy}: success {} collision {} time limit {} of {episodes}, mean final \
         distance {:.1} mm",
        cfg.task,
        counts[0],
        counts[1],
        counts[2],
        distance_sum / episodes.max(1) as f64 * 1e3
    );
    Ok(())
}

/// Follows the base task's first DMP, rolled out from the episode's start to the goal, in time
/// (one RL step = 50 ms of the rollout), ignoring where the arm actually is.
struct RolloutFollower {
    admp: Admp,
    path: Vec<(f64, Pose)>,
    step: usize,
}

impl SubgoalPolicy for RolloutFollower {
    fn name(&self) -> &str {
        "rollout"
    }
    fn uses_dmp_params(&self) -> bool {
        true
    }
    fn begin_episode(&mut self, start: &Pose, goal: &Pose, p: &[f64; 12]) -> anyhow::Result<()> {
        let params = AdmpParams::from_action(p);
        let rollouts = self
            .admp
            .adapt(*start, *goal, &params, Variant::Both, |_| {})?;
        let first = rollouts.first().context("no DMP")?;
        self.path = first
            .times
            .iter()
            .copied()
            .zip(first.poses.iter().copied())
            .collect();
        self.step = 0;
        Ok(())
    }
    fn subgoal(&mut self, _pose: &Pose, goal: &Pose) -> Pose {
        self.step += 1;
        let t = self.step as f64 * 0.05;
        self.path
            .iter()
            .find(|(ti, _)| *ti >= t)
            .map_or(*goal, |(_, p)| *p)
    }
}
