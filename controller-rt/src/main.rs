//! `controller-rt`: the 500 Hz parallel position/force controller daemon.
//!
//! ```text
//! controller-rt --config configs/controller.toml [--instance NAME] [--task NAME] [--seed N]
//! controller-rt --config configs/controller.toml dashboard <command words...>
//! ```
//!
//! The control thread runs the loop of `controller_rt::daemon`; this main thread handles
//! SIGINT/SIGTERM (clean shutdown: hold, then exit 0), tells systemd READY=1 once the loop runs
//! (has ticked, or, on an idle simulator, which does not tick outside episodes, served once),
//! pings WATCHDOG=1 only while the loop's heartbeat moves, and cleans up the iceoryx2 resources
//! of dead client processes once a second. Logs go to stderr (journald under systemd).

use anyhow::Context;
use clap::Parser;
use controller_rt::daemon::{LoopShared, run_loop};
use controller_rt::robot::Robot;
use shared::config::{BackendKind, ControllerConfig};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(
    version,
    about = "500 Hz parallel position/force controller with a safety supervisor"
)]
struct Args {
    /// Controller config (TOML, see configs/controller.toml).
    #[arg(long, default_value = "configs/controller.toml")]
    config: PathBuf,
    /// Override the iceoryx2 instance name of the config.
    #[arg(long)]
    instance: Option<String>,
    /// Override the simulator task of the config.
    #[arg(long)]
    task: Option<String>,
    /// Override the simulator seed of the config.
    #[arg(long)]
    seed: Option<u64>,
    #[command(subcommand)]
    command: Option<Cmd>,
}

#[derive(clap::Subcommand, Debug)]
enum Cmd {
    /// Send one command to the UR3e dashboard server ([ur3e] host and dashboard_port of the
    /// config) and print its reply, e.g. `dashboard unlock protective stop`, `dashboard
    /// programState`, `dashboard power on`, `dashboard brake release`, `dashboard close safety
    /// popup`, `dashboard robotmode`, `dashboard safetystatus`.
    Dashboard {
        /// The command words.
        #[arg(required = true, num_args = 1..)]
        words: Vec<String>,
    },
}

fn dashboard(cfg: &ControllerConfig, words: &[String]) -> anyhow::Result<()> {
    let addr = controller_rt::ur3e::script::resolve(&cfg.ur3e.host, cfg.ur3e.dashboard_port)
        .with_context(|| format!("resolving {}", cfg.ur3e.host))?;
    let mut d = controller_rt::ur3e::Dashboard::connect(addr, Duration::from_secs(2))
        .with_context(|| format!("connecting to the dashboard server at {addr}"))?;
    let reply = d
        .command(&words.join(" "))
        .with_context(|| format!("dashboard server at {addr}"))?;
    println!("{reply}");
    Ok(())
}

static SIGNALLED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    SIGNALLED.store(true, Ordering::SeqCst);
}

fn install_signal_handlers() -> anyhow::Result<()> {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic; sigaction is given a zeroed, valid struct.
        let r = unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_signal as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut())
        };
        if r != 0 {
            anyhow::bail!(
                "cannot install the handler for signal {sig}: {}",
                std::io::Error::last_os_error()
            );
        }
    }
    Ok(())
}

fn make_robot(cfg: &ControllerConfig) -> anyhow::Result<Box<dyn Robot + Send>> {
    match cfg.backend {
        BackendKind::Sim => {
            #[cfg(feature = "sim")]
            {
                let r = controller_rt::sim_backend::SimRobot::new(&cfg.task, cfg.seed)
                    .with_context(|| format!("building the simulator of task `{}`", cfg.task))?;
                Ok(Box::new(r))
            }
            #[cfg(not(feature = "sim"))]
            anyhow::bail!("backend = \"sim\" needs controller-rt built with the `sim` feature")
        }
        BackendKind::Ur3e => {
            let r = controller_rt::ur3e::Ur3eRobot::connect(&cfg.ur3e).with_context(|| {
                format!(
                    "connecting to the UR3e at {} (RTDE port {})",
                    cfg.ur3e.host, cfg.ur3e.rtde_port
                )
            })?;
            Ok(Box::new(r))
        }
    }
}

fn run() -> anyhow::Result<()> {
    let args = Args::parse();
    // iceoryx2 warns on stdout-less defaults such as "no config file was loaded"; its defaults
    // are what we want, so only errors are shown unless IOX2_LOG_LEVEL asks for more.
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let mut cfg: ControllerConfig = shared::config::load(&args.config)?;
    if let Some(i) = args.instance.clone() {
        cfg.instance = i;
    }
    if let Some(t) = args.task.clone() {
        cfg.task = t;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    // Re-validate: the overrides must obey the same rules as the file.
    let mut v = shared::config::Validator::default();
    shared::config::Validate::validate(&cfg, &mut v);
    if let Some((field, msg)) = v.into_problems().into_iter().next() {
        anyhow::bail!("command-line override: field `{field}`: {msg}");
    }
    if let Some(Cmd::Dashboard { words }) = &args.command {
        return dashboard(&cfg, words);
    }
    install_signal_handlers()?;

    let mut robot = make_robot(&cfg)?;
    let shared = Arc::new(LoopShared::default());
    let loop_shared = shared.clone();
    let loop_cfg = cfg.clone();
    let control = std::thread::Builder::new()
        .name("control".into())
        .spawn(move || run_loop(&loop_cfg, &mut *robot, &loop_shared))
        .context("spawning the control thread")?;

    let watchdog = sd_notify::watchdog_enabled();
    let mut ready_sent = false;
    let mut last_beat = 0;
    let mut last_ping = Instant::now();
    let mut last_cleanup = Instant::now();
    while !control.is_finished() {
        std::thread::sleep(Duration::from_millis(10));
        if SIGNALLED.load(Ordering::SeqCst) {
            shared.shutdown.store(true, Ordering::SeqCst);
        }
        if !ready_sent && shared.ready.load(Ordering::Relaxed) {
            ready_sent = true;
            let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
            eprintln!("controller-rt: ready");
        }
        if let Some(period) = watchdog
            && last_ping.elapsed() >= period / 3
        {
            let beat = shared.heartbeat.load(Ordering::Relaxed);
            // No ping while the control thread is stuck: systemd then restarts the daemon.
            if beat != last_beat {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                last_beat = beat;
                last_ping = Instant::now();
            }
        }
        if last_cleanup.elapsed() >= Duration::from_secs(1) {
            let n = controller_rt::ipc::cleanup_dead_nodes();
            if n > 0 {
                eprintln!("controller-rt: removed the iceoryx2 resources of {n} dead node(s)");
            }
            last_cleanup = Instant::now();
        }
    }
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    match control.join() {
        Ok(r) => {
            let c = r?;
            if c.publish_failures > 0 || c.backend_errors > 0 {
                eprintln!(
                    "controller-rt: {} publish failures, {} backend errors",
                    c.publish_failures, c.backend_errors
                );
            }
            Ok(())
        }
        Err(_) => anyhow::bail!("the control thread panicked"),
    }
}

fn main() {
    if let Err(e) = run() {
        eprintln!("controller-rt: error: {e:#}");
        std::process::exit(1);
    }
}
