//! `learner serve`'s HTTP API end to end, through the real binary on loopback: runs are real
//! `learner train` child processes writing real run directories.

mod serve_common;

use serde_json::{Value, json};
use serve_common::{Service, SseStream, tiny_config};
use std::time::{Duration, Instant};

const LONG: Duration = Duration::from_secs(120);

fn start_run(svc: &Service, id: &str, steps: u64, seed: u64) -> Value {
    let body = json!({"id": id, "config": tiny_config(steps, seed)}).to_string();
    let r = svc.post("/api/runs", &body);
    assert_eq!(r.status, 201, "{}", r.body);
    assert_eq!(
        r.header("location"),
        Some(format!("/api/runs/{id}").as_str())
    );
    r.json()
}

#[test]
fn runs_are_started_streamed_stopped_and_resumed() {
    let dir = tempfile::tempdir().unwrap();
    let svc = Service::start(
        dir.path(),
        "max_concurrent_runs = 1\nsse_max_stream_s = 0\n",
    );
    let runs = Service::runs_dir(dir.path());

    // A long run takes the only slot; a short one waits behind it.
    let a = start_run(&svc, "long", 1_000_000, 3);
    assert_eq!(a["state"], "running", "{a:#}");
    assert_eq!(a["task"], "l-a2");
    assert_eq!(a["method"], "none");
    let b = start_run(&svc, "short", 150, 5);
    assert_eq!(b["state"], "queued", "{b:#}");

    // The run's own stream: its status, then every episode as it finishes.
    let (status, mut stream) = SseStream::open(&svc.addr, "/api/runs/long/events", &[]);
    assert_eq!(status, 200);
    let (first, _) = stream.until(LONG, "the status event", |e| e.event == "status");
    assert_eq!(first.json()["state"], "running");
    let (episode, _) = stream.until(LONG, "an episode event", |e| e.event == "episode");
    let ep = episode.json();
    assert_eq!(ep["run"], "long");
    assert_eq!(ep["episode"], 1);
    assert_eq!(episode.id.as_deref(), Some("1"));
    assert!(ep["end_step"].as_u64().unwrap() > 0, "{ep:#}");
    for key in [
        "outcome",
        "episode_return",
        "success_rate_20",
        "collision_pct",
    ] {
        assert!(!ep[key].is_null(), "{key} in {ep:#}");
    }
    // Same run directory layout as `learner train --out`.
    for f in [
        "config.toml",
        "controller.toml",
        "episodes.csv",
        "train.log",
    ] {
        assert!(runs.join("long").join(f).is_file(), "{f}");
    }
    let st = svc.json("/api/runs/long");
    assert_eq!(st["state"], "running");
    assert!(st["episodes"].as_u64().unwrap() >= 1, "{st:#}");

    // Stopping sends SIGTERM: the run checkpoints, and the queued run gets the slot.
    let (_, mut all) = SseStream::open(&svc.addr, "/api/events", &[]);
    let r = svc.post("/api/runs/long/stop", "");
    assert_eq!(r.status, 202, "{}", r.body);
    assert_eq!(r.json()["stop_requested"], true);
    let (stopped, _) = all.until(LONG, "the stopped status of `long`", |e| {
        e.event == "status" && e.json()["id"] == "long" && e.json()["state"] == "stopped"
    });
    let stopped = stopped.json();
    assert_eq!(stopped["resumable"], true, "{stopped:#}");
    let ckpt = stopped["checkpoint_step"].as_u64().expect("a checkpoint");
    assert!(ckpt >= ep["end_step"].as_u64().unwrap(), "{stopped:#}");
    let ckpt_dir = runs
        .join("long/checkpoints")
        .join(format!("step-{ckpt:012}"));
    assert!(
        ckpt_dir.join("meta.json").is_file(),
        "{}",
        ckpt_dir.display()
    );
    let summary: Value =
        serde_json::from_slice(&std::fs::read(runs.join("long/summary.json")).unwrap()).unwrap();
    assert_eq!(summary["interrupted"], true);

    // queued -> running -> finished.
    let short = svc.wait_for("/api/runs/short", LONG, "`short` to finish", |v| {
        v["state"] == "finished"
    });
    assert_eq!(short["steps"], 150, "{short:#}");
    assert_eq!(short["exit_code"], 0);
    let episodes = svc.json("/api/runs/short/episodes");
    let n = episodes["episodes"].as_array().unwrap().len() as u64;
    assert!(n >= 1);
    assert_eq!(short["episodes"], n);
    let after = svc.json("/api/runs/short/episodes?after=1");
    assert_eq!(after["episodes"].as_array().unwrap().len() as u64, n - 1);

    // A stopped run cannot be stopped again; resuming continues from the checkpoint.
    assert_eq!(svc.post("/api/runs/long/stop", "").status, 409);
    let r = svc.post("/api/runs/long/resume", &json!({"steps": ckpt}).to_string());
    assert_eq!(
        r.status, 400,
        "steps must exceed the checkpoint: {}",
        r.body
    );
    let target = ckpt + 100;
    let r = svc.post(
        "/api/runs/long/resume",
        &json!({"steps": target}).to_string(),
    );
    assert_eq!(r.status, 202, "{}", r.body);
    let resumed = svc.wait_for("/api/runs/long", LONG, "the resumed run to finish", |v| {
        v["state"] == "finished"
    });
    assert_eq!(resumed["steps"], target, "{resumed:#}");
    let log = std::fs::read_to_string(runs.join("long/train.log")).unwrap();
    assert!(log.contains("resumed from"), "{log}");

    // Prometheus text: both runs finished, with their metrics.
    let m = svc.get("/metrics");
    assert_eq!(m.status, 200);
    assert!(m.header("content-type").unwrap().starts_with("text/plain"));
    assert!(
        m.body.contains("learner_runs{state=\"finished\"} 2\n"),
        "{}",
        m.body
    );
    assert!(
        m.body.contains("learner_runs{state=\"running\"} 0\n"),
        "{}",
        m.body
    );
    let line = m
        .body
        .lines()
        .find(|l| l.starts_with("learner_run_steps{run=\"long\""))
        .unwrap_or_else(|| panic!("{}", m.body));
    assert!(line.ends_with(&format!(" {target}")), "{line}");
    assert!(
        m.body.contains("learner_run_success_rate{run=\"short\""),
        "{}",
        m.body
    );
    assert!(
        m.body
            .contains("learner_run_collision_percent{run=\"short\""),
        "{}",
        m.body
    );
    assert!(
        m.body
            .contains("learner_run_steps_per_second{run=\"short\""),
        "{}",
        m.body
    );

    // An evaluation of the finished run's last checkpoint (1 trial per group keeps it short).
    let r = svc.post(
        "/api/runs",
        &json!({"kind": "eval", "run": "short", "episodes_per_group": 1, "checkpoint": "last"})
            .to_string(),
    );
    assert_eq!(r.status, 201, "{}", r.body);
    let eval_id = r.json()["id"].as_str().unwrap().to_owned();
    let ev = svc.wait_for(
        &format!("/api/runs/{eval_id}"),
        LONG,
        "the evaluation",
        |v| !matches!(v["state"].as_str(), Some("queued" | "running")),
    );
    assert_eq!(ev["state"], "finished", "{ev:#}");
    let report = ev["report"].as_str().unwrap();
    assert!(report.contains("| 4 |"), "{ev:#}");
    assert!(
        report.contains("checkpoints/step-") && !report.contains("best training success"),
        "the last checkpoint was asked for: {report}"
    );
    assert!(runs.join("short/eval.md").is_file());

    // A new service on the same directory lists the runs it finds there.
    assert!(svc.stop(Duration::from_secs(30)).success());
    let svc = Service::start(dir.path(), "");
    let listed = svc.json("/api/runs");
    let by_id = |id: &str| {
        listed["runs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["id"] == id)
            .cloned()
            .unwrap_or_else(|| panic!("{id} not listed: {listed:#}"))
    };
    let long = by_id("long");
    assert_eq!(long["origin"], "disk");
    assert_eq!(long["state"], "finished");
    assert_eq!(long["steps"], target);
    assert_eq!(by_id("short")["episodes"], n);
}

#[test]
fn bad_requests_get_4xx_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let svc = Service::start(dir.path(), "");
    let cases: &[(&str, &str, Option<&str>, u16, &str)] = &[
        ("POST", "/api/runs", Some("{"), 400, "malformed JSON"),
        ("POST", "/api/runs", Some(""), 400, "empty body"),
        (
            "POST",
            "/api/runs",
            Some("[1, 2]"),
            400,
            "expected a JSON object",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"taks": "l-a2"}"#),
            400,
            "unknown field `taks`",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"task": "nope"}"#),
            400,
            "unknown task `nope`",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"task": "/etc/passwd.toml"}"#),
            400,
            "unknown task",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"method": "magic"}"#),
            400,
            "field `method`",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"steps": 0}"#),
            400,
            "field `steps`",
        ),
        ("POST", "/api/runs", Some(r#"{"seed": -1}"#), 400, "seed"),
        (
            "POST",
            "/api/runs",
            Some(r#"{"config": "[sac]\ntau = 7.0\n"}"#),
            400,
            "inline config:2:7: field `sac.tau`",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"config": "[sac\n"}"#),
            400,
            "inline config:1:",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"config": "sac = 3"}"#),
            400,
            "field `sac`",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"id": "../evil"}"#),
            400,
            "not a valid run id",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"kind": "dance"}"#),
            400,
            "unknown kind `dance`",
        ),
        (
            "POST",
            "/api/runs",
            Some(r#"{"kind": "eval", "run": "ghost"}"#),
            404,
            "no run `ghost`",
        ),
        ("GET", "/api/runs/ghost", None, 404, "no run `ghost`"),
        (
            "POST",
            "/api/runs/ghost/stop",
            Some(""),
            404,
            "no run `ghost`",
        ),
        (
            "POST",
            "/api/runs/ghost/resume",
            Some(""),
            404,
            "no run `ghost`",
        ),
        (
            "GET",
            "/api/runs/ghost/episodes",
            None,
            404,
            "no run `ghost`",
        ),
        ("GET", "/api/runs/ghost/events", None, 404, "no run `ghost`"),
        (
            "GET",
            "/api/runs/ghost/episodes?after=soon",
            None,
            400,
            "query",
        ),
        ("DELETE", "/api/runs", None, 405, "DELETE is not allowed"),
        (
            "GET",
            "/api/nothing",
            None,
            404,
            "no route GET /api/nothing",
        ),
    ];
    for &(method, path, body, status, message) in cases {
        let r = serve_common::http(&svc.addr, method, path, body, &[]);
        assert_eq!(r.status, status, "{method} {path} {body:?}: {}", r.body);
        let v = r.json();
        let error = v["error"].as_str().unwrap_or_else(|| panic!("{v}"));
        assert!(error.contains(message), "{method} {path} {body:?}: {error}");
    }
    let r = serve_common::http(
        &svc.addr,
        "GET",
        "/api/events",
        None,
        &[("Last-Event-ID", "x")],
    );
    assert_eq!(r.status, 400, "{}", r.body);
    // Nothing was created, and the service still answers.
    let listed = svc.json("/api/runs");
    assert_eq!(listed["runs"], json!([]), "{listed}");
    assert_eq!(
        std::fs::read_dir(Service::runs_dir(dir.path()))
            .unwrap()
            .count(),
        0
    );
}

#[test]
fn duplicate_ids_conflict_and_config_errors_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    // A service config error names the file, line and field, and nothing listens.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "bind = \"127.0.0.1:0\"\nmax_concurrent_runs = 0\n").unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["serve", "--config", bad.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!("{}:2:", bad.display())) && err.contains("max_concurrent_runs"),
        "{err}"
    );

    let svc = Service::start(dir.path(), "");
    let body = json!({"id": "dup", "config": tiny_config(60, 1)}).to_string();
    assert_eq!(svc.post("/api/runs", &body).status, 201);
    let again = svc.post("/api/runs", &body);
    assert_eq!(again.status, 409, "{}", again.body);
    assert!(
        again.json()["error"]
            .as_str()
            .unwrap()
            .contains("already exists")
    );
    // Without an id, ids are made unique: <task>-<method>-s<seed>, then -2, -3, ...
    let fields = json!({"config": tiny_config(60, 1)}).to_string();
    let first = svc.post("/api/runs", &fields).json();
    let second = svc.post("/api/runs", &fields).json();
    assert_eq!(first["id"], "l-a2-none-s1");
    assert_eq!(second["id"], "l-a2-none-s1-2");
    let start = Instant::now();
    for id in ["dup", "l-a2-none-s1", "l-a2-none-s1-2"] {
        svc.wait_for(&format!("/api/runs/{id}"), LONG, id, |v| {
            v["state"] == "finished"
        });
    }
    assert!(start.elapsed() < LONG);
}

#[test]
fn controller_status_over_iceoryx2_is_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let instance = format!("serve-test-{}", std::process::id());
    let svc = Service::start(
        dir.path(),
        &format!("instance = \"{instance}\"\ncontroller_timeout_ms = 500\n"),
    );
    let start = Instant::now();
    let v = svc.json("/api/controller");
    assert!(
        start.elapsed() < Duration::from_secs(3),
        "{:?}",
        start.elapsed()
    );
    assert_eq!(v["status"], "not running", "{v:#}");
    assert_eq!(v["running"], false);
    assert_eq!(v["instance"], instance.as_str());

    // A real iceoryx2 endpoint of the controller answers status requests.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let endpoint = {
        let stop = stop.clone();
        let instance = instance.clone();
        std::thread::spawn(move || {
            use shared::messages::{CommandResponse, FaultCode, ReplyCode, SupervisorState};
            let ep = controller_rt::ipc::Endpoint::create(&instance).expect("endpoint");
            ready_tx.send(()).unwrap();
            while !stop.load(std::sync::atomic::Ordering::SeqCst) {
                ep.serve_commands(|_| {
                    let mut r =
                        CommandResponse::new(ReplyCode::Ok, SupervisorState::Idle, FaultCode::None);
                    r.episode = 7;
                    r.stats.ticks = 1234;
                    r
                });
                std::thread::sleep(Duration::from_millis(1));
            }
        })
    };
    ready_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    let v = svc.json("/api/controller");
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    endpoint.join().unwrap();
    assert_eq!(v["status"], "running", "{v:#}");
    assert_eq!(v["supervisor_state"], "Idle");
    assert_eq!(v["fault"], "None");
    assert_eq!(v["episode"], 7);
    assert_eq!(v["stats"]["ticks"], 1234);
}
