//! systemd notifications (`Type=notify`): READY=1 once the listener is bound, WATCHDOG=1 at
//! half the watchdog interval while the poll loop (which takes the registry lock) keeps
//! running, STOPPING=1 on shutdown. Without `NOTIFY_SOCKET` these do nothing.

use super::manager::Manager;
use std::sync::Arc;

pub fn ready(addr: std::net::SocketAddr) {
    let status = format!("listening on http://{addr}");
    let _ = sd_notify::notify(&[
        sd_notify::NotifyState::Ready,
        sd_notify::NotifyState::Status(&status),
    ]);
}

pub fn stopping() {
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
}

/// Pings the watchdog while the manager's heartbeat is fresh; a wedged registry or runtime
/// stops the pings and systemd restarts the service.
pub fn spawn_watchdog(manager: Arc<Manager>) {
    let Some(period) = sd_notify::watchdog_enabled() else {
        return;
    };
    let interval = (period / 2).max(std::time::Duration::from_millis(10));
    tokio::spawn(async move {
        let mut tick = tokio::time::interval(interval);
        // After a stall, one ping and then the regular pace, not a burst of catch-up pings.
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            tick.tick().await;
            if manager.heartbeat_age() < period {
                let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
            }
        }
    });
}
