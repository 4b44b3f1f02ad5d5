//! `learner serve`: the learner as a service (docs/serve.md).
//!
//! - [`config`]: `configs/serve.toml` ([`ServeConfig`]);
//! - [`manager`]: the runs, the queue, the `learner train` / `learner eval` child processes and
//!   the event feed;
//! - [`runs`]: one run as read from its directory (`episodes.csv`, checkpoints, summary);
//! - `api`, `events`, `metrics`, `controller`: the HTTP routes, Server-Sent Events, Prometheus
//!   text, controller-rt's status over iceoryx2;
//! - `systemd`: READY=1, WATCHDOG=1 and STOPPING=1 for `Type=notify`.
//!
//! The page at `/` is `learner/web/index.html`, compiled into the binary.

mod api;
pub mod config;
mod controller;
mod events;
pub mod manager;
mod metrics;
mod request;
pub mod runs;
mod systemd;

pub use config::ServeConfig;

use anyhow::Context;
use manager::Manager;
use shared::config::LearnerConfig;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;
use tokio::sync::watch;

/// What the HTTP handlers share.
pub struct App {
    manager: Arc<Manager>,
    /// The config of requests that give no inline TOML (loaded and validated at start).
    base: LearnerConfig,
    /// Becomes true on SIGTERM/SIGINT: open event streams end.
    shutdown: watch::Receiver<bool>,
    probe: controller::Probe,
}

/// Polls the run directories on a thread of its own, so file reads never stall the runtime.
fn spawn_poller(manager: Arc<Manager>, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::Builder::new()
        .name("run-poller".into())
        .spawn(move || {
            let interval = Duration::from_millis(manager.cfg.poll_interval_ms);
            let scan_every = (1000 / manager.cfg.poll_interval_ms.max(1)).max(1);
            let mut n = 0u64;
            while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                if n.is_multiple_of(scan_every) {
                    manager.scan();
                }
                manager.poll();
                n += 1;
                std::thread::sleep(interval);
            }
        })
        .expect("spawning the poller thread")
}

async fn termination() {
    use tokio::signal::unix::{SignalKind, signal};
    match signal(SignalKind::terminate()) {
        Ok(mut term) => {
            tokio::select! {
                _ = term.recv() => {}
                _ = tokio::signal::ctrl_c() => {}
            }
        }
        Err(e) => {
            eprintln!("learner serve: cannot watch SIGTERM ({e}); stopping on Ctrl-C only");
            let _ = tokio::signal::ctrl_c().await;
        }
    }
}

/// Runs the service until SIGTERM or SIGINT; then stops the child runs (they checkpoint) and
/// returns.
pub async fn serve(
    cfg: ServeConfig,
    base: LearnerConfig,
    learner_bin: PathBuf,
) -> anyhow::Result<()> {
    let addr = cfg
        .bind_addr()
        .with_context(|| format!("bind `{}` is not an address:port", cfg.bind))?;
    std::fs::create_dir_all(&cfg.runs_dir)
        .with_context(|| format!("creating the runs directory {}", cfg.runs_dir.display()))?;
    let manager = Manager::new(cfg, learner_bin);
    manager.scan();
    manager.poll();
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("cannot listen on {addr}"))?;
    let local = listener.local_addr().context("reading the bound address")?;
    eprintln!(
        "learner serve: listening on http://{local} (runs in {}, {} known)",
        manager.runs_dir().display(),
        manager.with_runs(|r| r.len())
    );
    if !local.ip().is_loopback() {
        eprintln!(
            "learner serve: warning: {local} is reachable from other hosts and the API has no \
             authentication; anyone who reaches it can start and stop runs"
        );
    }
    let (shutdown_tx, shutdown_rx) = watch::channel(false);
    let poller_stop = Arc::new(AtomicBool::new(false));
    let poller = spawn_poller(manager.clone(), poller_stop.clone());
    let app = Arc::new(App {
        manager: manager.clone(),
        base,
        shutdown: shutdown_rx,
        probe: controller::Probe::default(),
    });
    // READY=1 first: the watchdog task's first tick is immediate and runs on another worker,
    // so spawned first it could ping before the service had said it is up.
    systemd::ready(local);
    systemd::spawn_watchdog(manager.clone());

    let stopping_manager = manager.clone();
    axum::serve(listener, api::router(app))
        .with_graceful_shutdown(async move {
            termination().await;
            eprintln!("learner serve: stopping (runs get SIGTERM and checkpoint)");
            systemd::stopping();
            let _ = shutdown_tx.send(true);
            // The API keeps answering while the runs checkpoint, then the server drains.
            stopping_manager.shutdown().await;
        })
        .await
        .context("serving HTTP")?;
    poller_stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let _ = poller.join();
    // The last episodes and states, for anyone reading the directory next.
    manager.poll();
    eprintln!("learner serve: stopped");
    Ok(())
}
