//! `learner demo record`: record a hand-guided demonstration (freedrive) from a UR3e (or
//! `ur-emulator`) over RTDE, in the RTDE-recorder CSV layout that `learner traj fit` reads.

use crate::demos;
use crate::sac::train::{install_signal_handlers, stop_requested};
use anyhow::Context;
use clap::{Args, Subcommand};
use std::net::{SocketAddr, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Debug, Args)]
pub struct DemoArgs {
    #[command(subcommand)]
    pub command: DemoCommand,
}

#[derive(Debug, Subcommand)]
pub enum DemoCommand {
    /// Put the arm in freedrive and record actual_TCP_pose at 500 Hz until Ctrl-C or --seconds
    /// while you guide it by hand; freedrive ends when recording does. Takes no input registers.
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
    /// Do not switch the arm into freedrive (use the pendant's freedrive button instead).
    #[arg(long)]
    pub no_freedrive: bool,
    /// Script port (freedrive program).
    #[arg(long, default_value_t = 30003)]
    pub script_port: u16,
    /// Dashboard port (stops the freedrive program at the end).
    #[arg(long, default_value_t = 29999)]
    pub dashboard_port: u16,
}

/// The URScript program that holds the arm in freedrive until it is stopped. The robot must be
/// in remote control mode; stopping the program (dashboard `stop`) ends freedrive.
pub const FREEDRIVE_PROGRAM: &str = "def insertion_freedrive():
  # learner demo record: hand guiding until the dashboard stops this program
  freedrive_mode()
  while (True):
    sync()
  end
end
";

/// Freedrive for the lifetime of the guard: started by uploading [`FREEDRIVE_PROGRAM`], ended by
/// the dashboard's `stop` when the guard drops, so an error while recording still ends it.
pub struct Freedrive {
    dashboard: SocketAddr,
}

impl Freedrive {
    pub fn start(script: SocketAddr, dashboard: SocketAddr) -> anyhow::Result<Freedrive> {
        controller_rt::ur3e::script::upload(script, FREEDRIVE_PROGRAM, TIMEOUT).with_context(
            || format!("sending the freedrive program to the script port {script}"),
        )?;
        eprintln!("freedrive on: guide the arm by hand");
        Ok(Freedrive { dashboard })
    }

    fn stop(&self) -> anyhow::Result<()> {
        let mut d = controller_rt::ur3e::dashboard::Dashboard::connect(self.dashboard, TIMEOUT)
            .with_context(|| format!("connecting to the dashboard at {}", self.dashboard))?;
        let reply = d.command("stop")?;
        anyhow::ensure!(
            reply.starts_with("Stopped"),
            "dashboard `stop` answered `{reply}`"
        );
        Ok(())
    }
}

impl Drop for Freedrive {
    fn drop(&mut self) {
        match self.stop() {
            Ok(()) => eprintln!("freedrive off"),
            Err(e) => eprintln!("could not end freedrive ({e:#}): stop the program on the pendant"),
        }
    }
}

const TIMEOUT: Duration = Duration::from_secs(2);

fn resolve(host: &str, port: u16) -> anyhow::Result<SocketAddr> {
    (host, port)
        .to_socket_addrs()
        .with_context(|| format!("resolving {host}:{port}"))?
        .next()
        .with_context(|| format!("{host}:{port} resolves to no address"))
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    match args.command {
        DemoCommand::Record(a) => {
            install_signal_handlers().context("installing SIGINT/SIGTERM handlers")?;
            let _freedrive = if a.no_freedrive {
                None
            } else {
                Some(Freedrive::start(
                    resolve(&a.robot, a.script_port)?,
                    resolve(&a.robot, a.dashboard_port)?,
                )?)
            };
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
    let addr = resolve(host, port)?;
    let samples = controller_rt::ur3e::recorder::record(addr, seconds, stop)
        .with_context(|| format!("recording from the RTDE interface at {addr}"))?;
    anyhow::ensure!(!samples.is_empty(), "no data package arrived from {addr}");
    let text = controller_rt::ur3e::recorder::to_csv(&samples);
    demos::write_atomic(out, text.as_bytes())
        .with_context(|| format!("writing {}", out.display()))?;
    demos::load(out).with_context(|| format!("reading back {}", out.display()))?;
    Ok(samples.len())
}
