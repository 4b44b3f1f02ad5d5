//! `ur-emulator`: an emulated UR3e controller backed by the simulator in real time.
//!
//! ```text
//! ur-emulator [--task l-a1] [--bind 127.0.0.1] [--rtde-port 30004] [--script-port 30003]
//!             [--dashboard-port 29999] [--seed 1]
//! ```
//!
//! Prints one line `ur-emulator listening rtde=ADDR script=ADDR dashboard=ADDR` once the ports
//! are bound (port 0 picks a free one), then serves until killed. See `docs/ur-emulator.md`.

use clap::Parser;
use sim::emulator::{Emulator, EmulatorConfig};
use std::io::Write;

#[derive(Parser)]
#[command(
    name = "ur-emulator",
    about = "Emulated UR3e controller (RTDE, script port, dashboard) backed by the simulator"
)]
struct Cli {
    /// Task name (configs/tasks/<name>.toml) or a .toml path.
    #[arg(long, default_value = "l-a1")]
    task: String,
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1")]
    bind: std::net::IpAddr,
    #[arg(long, default_value_t = 30004)]
    rtde_port: u16,
    #[arg(long, default_value_t = 30003)]
    script_port: u16,
    #[arg(long, default_value_t = 29999)]
    dashboard_port: u16,
    /// Seed of the simulator (sensor noise, start pose).
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let task = sim::load_task(&cli.task)?;
    let config = EmulatorConfig {
        bind: cli.bind,
        rtde_port: cli.rtde_port,
        script_port: cli.script_port,
        dashboard_port: cli.dashboard_port,
        seed: cli.seed,
    };
    let emulator = Emulator::start(&task, &config)?;
    println!(
        "ur-emulator listening rtde={} script={} dashboard={} task={}",
        emulator.rtde_addr(),
        emulator.script_addr(),
        emulator.dashboard_addr(),
        task.name
    );
    std::io::stdout().flush()?;
    emulator.wait();
    Ok(())
}
