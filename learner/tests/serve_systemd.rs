//! `learner serve` started the way `configs/systemd/learner.service` starts it (`Type=notify`,
//! `WatchdogSec`): with `NOTIFY_SOCKET` pointing at a unix datagram socket this test listens on
//! and `WATCHDOG_USEC` set. It must say READY=1 once its API answers, ping WATCHDOG=1 at about
//! half the interval, and on SIGTERM say STOPPING=1, stop its runs so that they checkpoint, and
//! exit 0.

mod serve_common;

use serde_json::json;
use serve_common::{Service, tiny_config};
use std::os::unix::net::UnixDatagram;
use std::time::{Duration, Instant};

fn next_message(sock: &UnixDatagram) -> String {
    let mut buf = [0u8; 4096];
    let n = sock
        .recv(&mut buf)
        .expect("a notification within the timeout");
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

#[test]
fn ready_watchdog_and_clean_stop_under_systemd_notify() {
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let watchdog_usec = 400_000u64;
    // As the unit's ExecStart: the runs directory on the command line (StateDirectory=).
    let runs = dir.path().join("state/runs");
    let svc = Service::start_with(dir.path(), "", |cmd| {
        cmd.arg("--runs-dir")
            .arg(&runs)
            .env("NOTIFY_SOCKET", &sock_path)
            .env("WATCHDOG_USEC", watchdog_usec.to_string())
            .env_remove("WATCHDOG_PID");
    });

    let ready = next_message(&sock);
    assert!(ready.lines().any(|l| l == "READY=1"), "{ready:?}");
    assert!(
        ready.contains(&format!("STATUS=listening on http://{}", svc.addr)),
        "{ready:?}"
    );
    // READY=1 promises a working API.
    assert_eq!(svc.get("/api/runs").status, 200);

    let start = Instant::now();
    let mut pings = Vec::new();
    while pings.len() < 4 {
        let m = next_message(&sock);
        assert_eq!(m.trim(), "WATCHDOG=1", "only pings while running: {m:?}");
        pings.push(start.elapsed());
    }
    // Four pings at WATCHDOG_USEC/2 = 200 ms span about 600 ms: paced, not a burst. The upper
    // bound is loose so that a loaded test machine does not fail it.
    let span = pings[3] - pings[0];
    assert!(
        span >= Duration::from_millis(450) && span < Duration::from_secs(3),
        "pings at {pings:?}"
    );

    // A run in progress is stopped with SIGTERM (it checkpoints) when the service stops.
    let body = json!({"id": "r", "config": tiny_config(1_000_000, 2)}).to_string();
    assert_eq!(svc.post("/api/runs", &body).status, 201);
    svc.wait_for(
        "/api/runs/r",
        Duration::from_secs(120),
        "a first episode",
        |v| v["episodes"].as_u64().unwrap_or(0) >= 1,
    );
    assert!(runs.join("r/config.toml").is_file());
    svc.sigterm();
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut stopping = false;
    while Instant::now() < deadline && !stopping {
        let m = next_message(&sock);
        stopping = m.lines().any(|l| l == "STOPPING=1");
    }
    assert!(stopping, "STOPPING=1 after SIGTERM");
    let status = svc.stop(Duration::from_secs(60));
    assert!(status.success(), "{status:?}");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(runs.join("r/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true, "{summary:#}");
    let checkpoints: Vec<_> = std::fs::read_dir(runs.join("r/checkpoints"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("step-"))
        .collect();
    assert_eq!(checkpoints.len(), 1, "the checkpoint written on SIGTERM");
}
