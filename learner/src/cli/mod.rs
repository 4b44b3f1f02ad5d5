//! The `learner` command line; one module per command group.

use clap::{Parser, Subcommand};

pub mod demo;
mod eval;
mod experiment;
mod sac;
mod serve;
mod skill;
mod train;
mod traj;

#[derive(Debug, Parser)]
#[command(
    name = "learner",
    version,
    about = "Learn contact-rich insertion from demonstrations"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Print the libtorch build in use and run a tiny training step (checks the installation).
    Doctor,
    /// Learn a new insertion task on the embedded simulator (progress bar, run directory,
    /// checkpoints, learning curve).
    Train(train::TrainArgs),
    /// Evaluate a training run's newest checkpoint with the paper's Table 1 protocol
    /// (start-pose groups, deterministic or stochastic policy); writes a Markdown table.
    Eval(eval::EvalArgs),
    /// Experiments: seeds x tasks x methods of training runs, in parallel processes or as cluster
    /// jobs, and the paper's figures and tables from the finished runs.
    Experiment(experiment::ExperimentArgs),
    /// Soft Actor-Critic: validation experiments (Pendulum-v1) and the update benchmark.
    Sac(sac::SacArgs),
    /// Trajectory learning: fit DMPs to demonstrations, adapt them (ADMP), plot, benchmark.
    Traj(traj::TrajArgs),
    /// The HGCIL skill policy: train, evaluate closed loop, benchmark.
    Skill(skill::SkillArgs),
    /// Demonstrations from a real UR3e (or ur-emulator): record hand-guided motion over RTDE.
    Demo(demo::DemoArgs),
    /// The learner as a service: HTTP API, live web page, Prometheus metrics; starts, stops and
    /// resumes `learner train` runs (docs/serve.md).
    Serve(serve::ServeArgs),
}

pub fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Doctor => doctor(),
        Command::Train(args) => train::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Sac(args) => sac::run(args),
        Command::Traj(args) => traj::run(args),
        Command::Skill(args) => skill::run(args),
        Command::Demo(args) => demo::run(args),
        Command::Serve(args) => serve::run(args),
    }
}

fn doctor() -> anyhow::Result<()> {
    use tch::nn::{Module, OptimizerConfig};
    println!("tch: cuda available = {}", tch::Cuda::is_available());
    println!("tch: threads = {}", tch::get_num_threads());
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let mlp = crate::nn::Mlp::new(&vs.root(), &[4, 16, 1], 0.0);
    let mut opt = tch::nn::Adam::default().build(&vs, 1e-3)?;
    let x = tch::Tensor::randn([8, 4], (tch::Kind::Float, tch::Device::Cpu));
    let loss = mlp.forward(&x).square().mean(tch::Kind::Float);
    opt.backward_step(&loss);
    println!("tch: one Adam step ok (loss {:.4})", loss.double_value(&[]));
    Ok(())
}
