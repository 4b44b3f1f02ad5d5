//! `GET /api/controller`: the controller-rt daemon's status over iceoryx2, never blocking the
//! service. iceoryx2 ports are `!Send`, so each probe connects on a thread of its own; the
//! request waits for it at most `controller_timeout_ms`, and while one probe is still out no
//! second one starts (a hung probe costs one thread, not one per request).

use serde_json::{Value, json};
use shared::messages::{CommandKind, CommandRequest, FaultCode, ReplyCode, SupervisorState};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn name_of<T: TryFrom<u32>>(code: u32, name: impl Fn(T) -> &'static str) -> Value {
    T::try_from(code).map_or_else(
        |_| json!(format!("unknown code {code}")),
        |v| json!(name(v)),
    )
}

fn query(instance: &str, timeout: Duration) -> Value {
    let client = match controller_rt::ipc::Client::connect(instance) {
        Ok(c) => c,
        Err(e) => {
            return json!({"instance": instance, "running": false, "status": "not running",
                          "detail": e.to_string()});
        }
    };
    if !client.controller_present() {
        return json!({"instance": instance, "running": false, "status": "not running",
                      "detail": format!("no controller-rt serves instance `{instance}`")});
    }
    match client.command(&CommandRequest::new(CommandKind::Status), timeout) {
        Ok(r) => json!({
            "instance": instance,
            "running": true,
            "status": "running",
            "reply": name_of::<ReplyCode>(r.reply, ReplyCode::name),
            "supervisor_state": name_of::<SupervisorState>(r.supervisor_state, SupervisorState::name),
            "fault": name_of::<FaultCode>(r.fault, FaultCode::name),
            "episode": r.episode,
            "stats": {
                "ticks": r.stats.ticks,
                "overruns": r.stats.overruns,
                "skipped_cycles": r.stats.skipped_cycles,
                "rejected_actions": r.stats.rejected_actions,
                "stale_holds": r.stats.stale_holds,
                "compute_ns_p50_p99_p999_max": r.stats.compute_ns,
                "lateness_ns_p50_p99_p999_max": r.stats.lateness_ns,
            },
        }),
        Err(e) => json!({"instance": instance, "running": false, "status": "not answering",
                         "detail": e.to_string()}),
    }
}

/// One probe at a time: requests that arrive together wait their turn (within their own
/// timeout) instead of connecting in parallel; `busy` stays set while a probe thread that
/// overran its timeout is still out.
#[derive(Default)]
pub struct Probe {
    turn: tokio::sync::Mutex<()>,
    busy: Arc<AtomicBool>,
}

/// Probes `instance`, answering within about twice `timeout` whatever iceoryx2 does.
pub async fn status(instance: &str, timeout: Duration, probe: &Probe) -> Value {
    let Ok(_turn) = tokio::time::timeout(timeout, probe.turn.lock()).await else {
        return json!({"instance": instance, "running": null, "status": "unknown",
                      "detail": "other status requests are still waiting for the controller"});
    };
    let busy = &probe.busy;
    if busy.swap(true, Ordering::SeqCst) {
        return json!({"instance": instance, "running": null, "status": "unknown",
                      "detail": "the previous probe has not returned yet"});
    }
    let (tx, rx) = tokio::sync::oneshot::channel();
    let thread_instance = instance.to_owned();
    let thread_busy = busy.clone();
    let spawned = std::thread::Builder::new()
        .name("controller-probe".into())
        .spawn(move || {
            let v = query(&thread_instance, timeout);
            thread_busy.store(false, Ordering::SeqCst);
            let _ = tx.send(v);
        });
    if let Err(e) = spawned {
        busy.store(false, Ordering::SeqCst);
        return json!({"instance": instance, "running": null, "status": "unknown",
                      "detail": format!("cannot start the probe thread: {e}")});
    }
    match tokio::time::timeout(timeout + Duration::from_millis(200), rx).await {
        Ok(Ok(v)) => v,
        _ => json!({"instance": instance, "running": null, "status": "unknown",
                    "detail": format!("no answer from iceoryx2 within {timeout:?}")}),
    }
}
