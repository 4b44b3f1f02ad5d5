//! `learner demo record`: record a hand-guided demonstration (freedrive) from a UR3e (or
//! `ur-emulator`) over RTDE, in the RTDE-recorder CSV layout that `learner traj fit` reads.

use crate::demos;
use crate::sac::train::{install_signal_handlers, stop_requested};
use anyhow::Context;
use clap::{Args, Subcommand};
use std::net::ToSocketAddrs;
use std::path::{Path, PathBuf};

#[derive(Debug, Args)]
pub struct DemoArgs {
    #[command(subcommand)]
    pub command: DemoCommand,
}

#[derive(Debug, Subcommand)]
pub enum DemoCommand {
    /// Record actual_TCP_pose at 500 Hz until Ctrl-C or --seconds (put the arm in freedrive on
    /// the pendant and guide it by hand). Receive-only: takes no input registers.
    Record(RecordArgs),
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Robot (or emulator) host name or address.
    #[arg(long)]
    pub robot: String,
    /// RTDE port.
    #[arg(long, default_value_t = shared::rtde::RTDE_PORT)]
    pub port: u16,
    /// Output CSV (`timestamp,actual_TCP_pose_0..5`), written atomically at the end.
    #[arg(long)]
    pub out: PathBuf,
    /// Stop after this many seconds (default: at Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    match args.command {
        DemoCommand::Record(a) => {
            install_signal_handlers().context("installing SIGINT/SIGTERM handlers")?;
            let n = record_to_file(&a.robot, a.port, &a.out, a.seconds, stop_requested)?;
            println!("recorded {n} samples to {}", a.out.display());
            Ok(())
        }
    }
}

/// Records from `host:port` until `stop()` or `seconds`, then writes `out` atomically and
/// checks that it loads as a demonstration. Returns the number of samples.
pub fn record_to_file(
    host: &str,
    port: u16,
    out: &Path,
    seconds: Option<f64>,
    stop: impl Fn() -> bool,
) -> anyhow::Result<usize> {
    let addr = (host, port)
        .to_socket_addrs()
        .with_context(|| format!("resolving {host}:{port}"))?
        .next()
        .with_context(|| format!("{host}:{port} resolves to no address"))?;
    let samples = controller_rt::ur3e::recorder::record(addr, seconds, stop)
        .with_context(|| format!("recording from the RTDE interface at {addr}"))?;
    anyhow::ensure!(!samples.is_empty(), "no data package arrived from {addr}");
    let text = controller_rt::ur3e::recorder::to_csv(&samples);
    demos::write_atomic(out, text.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    demos::load(out).with_context(|| format!("reading back {}", out.display()))?;
    Ok(samples.len())
}
