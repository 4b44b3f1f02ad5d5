//! Two (three) real processes over iceoryx2: the `controller-rt` daemon with the simulator
//! backend in lockstep, and clients. A client killed with SIGKILL mid-episode leaves the daemon
//! holding and running; a new client takes over; a stopped daemon gives the client a clear
//! error instead of a hang.
//!
//! The killed client is this test binary re-executed as `child_client` (an ignored test that
//! does nothing unless the parent sets `CRT_CHILD_INSTANCE`). Every test uses its own iceoryx2
//! instance name (process id + counter), so tests run in parallel without meeting.

use controller_rt::ipc::{Client, IpcError, WaitMode, cleanup_dead_nodes};
use shared::Pose;
use shared::messages::{
    Action, CommandKind, CommandRequest, EpisodeEnd, ReplyCode, SupervisorState,
};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

static COUNTER: AtomicU32 = AtomicU32::new(0);
const TIMEOUT: Duration = Duration::from_secs(5);

fn instance() -> String {
    format!(
        "test{}n{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::SeqCst)
    )
}

/// The daemon process; killed (and reaped) on drop if still running.
struct Daemon {
    child: Child,
    _config: tempfile::NamedTempFile,
}

impl Daemon {
    fn spawn(instance: &str) -> Daemon {
        let config = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
        // No SCHED_FIFO / mlockall in tests: they must not need privileges or hog a core.
        std::fs::write(
            config.path(),
            format!(
                "instance = \"{instance}\"\nbackend = \"sim\"\ntask = \"l-a1\"\n\
                 [realtime]\npriority = 0\nlock_memory = false\n"
            ),
        )
        .unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_controller-rt"))
            .arg("--config")
            .arg(config.path())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn controller-rt");
        Daemon {
            child,
            _config: config,
        }
    }

    fn terminate(&mut self) -> std::process::ExitStatus {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let start = Instant::now();
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                return s;
            }
            assert!(
                start.elapsed() < Duration::from_secs(10),
                "daemon ignored SIGTERM"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_none() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn request(kind: CommandKind) -> CommandRequest {
    CommandRequest::new(kind)
}

/// Connects and waits until the daemon answers a status request.
fn connect(instance: &str) -> Client {
    let start = Instant::now();
    loop {
        if let Ok(c) = Client::connect(instance)
            && c.command(&request(CommandKind::Status), Duration::from_millis(500))
                .is_ok()
        {
            return c;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "daemon did not come up"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A collision-free pose 40 mm above the seated pose of l-a1.
fn start_pose() -> Pose {
    let task = sim::load_task("l-a1").unwrap();
    let mut p = Pose::from_ur(task.target_pose).unwrap();
    p.position.z += 0.04;
    p
}

fn reset_and_start(c: &Client, episode: u64) {
    let mut r = request(CommandKind::Reset);
    r.pose = start_pose().to_array();
    let resp = c.command(&r, TIMEOUT).unwrap();
    assert_eq!(resp.reply, ReplyCode::Ok.code(), "{resp:?}");
    let mut s = request(CommandKind::StartEpisode);
    s.episode = episode;
    s.lockstep = 1;
    let resp = c.command(&s, TIMEOUT).unwrap();
    assert_eq!(resp.reply, ReplyCode::Ok.code(), "{resp:?}");
    assert_eq!(resp.supervisor_state, SupervisorState::Running.code());
}

fn action(episode: u64, seq: u64) -> Action {
    let mut goal = start_pose();
    goal.position.z -= 0.005;
    let mut a = Action::hold(episode, seq, goal.to_array());
    a.controller[8..14].copy_from_slice(&[1.0; 6]); // S = 1
    a
}

#[test]
#[ignore = "child process of kill_client_mid_episode; does nothing unless spawned by it"]
fn child_client() {
    let Ok(instance) = std::env::var("CRT_CHILD_INSTANCE") else {
        return;
    };
    let c = connect(&instance);
    reset_and_start(&c, 1);
    for seq in 1.. {
        let o = c.step(&action(1, seq), WaitMode::Event, TIMEOUT).unwrap();
        assert_eq!(o.episode, 1);
        println!("step {seq}");
    }
}

#[test]
fn kill_client_mid_episode_then_new_client_and_daemon_stop() {
    let inst = instance();
    let mut daemon = Daemon::spawn(&inst);
    let _ = connect(&inst);

    // 1. A client process runs a lockstep episode; kill -9 it mid-episode.
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "child_client", "--ignored", "--nocapture"])
        .env("CRT_CHILD_INSTANCE", &inst)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut steps = 0;
    while steps < 20 {
        let line = lines.next().expect("child ended early").unwrap();
        if line.starts_with("step ") {
            steps += 1;
        }
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap(); // reap it: a zombie still counts as alive for iceoryx2
    cleanup_dead_nodes();

    // 2. The daemon keeps running and holds (stale action after 100 ms of silence).
    std::thread::sleep(Duration::from_millis(400));
    assert!(daemon.child.try_wait().unwrap().is_none(), "daemon died");
    let c = connect(&inst);
    let status = c.command(&request(CommandKind::Status), TIMEOUT).unwrap();
    assert_eq!(
        status.supervisor_state,
        SupervisorState::Holding.code(),
        "{status:?}"
    );
    assert_eq!(status.episode, 1);
    assert!(status.stats.stale_holds >= 1, "{status:?}");
    let held = c.latest_state().expect("state is published");

    // 3. A new client takes over: reset, new episode, steps answered in lockstep.
    reset_and_start(&c, 2);
    let mut last_tick = 0;
    for seq in 1..=20 {
        let o = c.step(&action(2, seq), WaitMode::Event, TIMEOUT).unwrap();
        assert_eq!(o.episode, 2);
        assert_eq!(o.action_seq, seq);
        assert_eq!(o.episode_end, EpisodeEnd::None.code());
        if seq > 1 {
            assert_eq!(o.tick - last_tick, 25, "lockstep runs 25 ticks per action");
        }
        last_tick = o.tick;
    }
    assert!(held.tick < last_tick);

    // 4. Stop the daemon: it exits cleanly, and the client gets a clear error quickly.
    let status = daemon.terminate();
    assert!(status.success(), "daemon exit status {status:?}");
    let start = Instant::now();
    let e = c
        .step(&action(2, 21), WaitMode::Event, TIMEOUT)
        .expect_err("no controller any more");
    assert!(start.elapsed() < Duration::from_secs(2), "took {:?}", start.elapsed());
    assert!(
        matches!(e, IpcError::ControllerGone { .. }),
        "unexpected error: {e}"
    );
    let msg = c
        .command(&request(CommandKind::Status), TIMEOUT)
        .unwrap_err()
        .to_string();
    assert!(msg.contains(&inst) && msg.contains("gone"), "{msg}");
}

#[test]
fn real_time_episode_publishes_observations_at_20_hz() {
    let inst = instance();
    let mut daemon = Daemon::spawn(&inst);
    let c = connect(&inst);
    let mut r = request(CommandKind::Reset);
    r.pose = start_pose().to_array();
    assert_eq!(c.command(&r, TIMEOUT).unwrap().reply, ReplyCode::Ok.code());
    let mut s = request(CommandKind::StartEpisode);
    s.episode = 7;
    assert_eq!(c.command(&s, TIMEOUT).unwrap().reply, ReplyCode::Ok.code());
    c.drain_observations();
    let start = Instant::now();
    let mut n = 0;
    for seq in 1..=10 {
        c.send_action(&action(7, seq)).unwrap();
        let o = c.wait_observation(WaitMode::Event, TIMEOUT).unwrap();
        assert_eq!(o.episode, 7);
        assert_eq!(o.tick % 25, 0);
        n += 1;
    }
    let dt = start.elapsed().as_secs_f64();
    // 10 observations at 20 Hz take about 0.5 s of wall-clock time (not lockstep).
    assert!(n == 10 && dt > 0.35, "{dt} s");
    // A NaN action is rejected and counted; the episode goes on.
    let mut bad = action(7, 11);
    bad.controller[0] = f64::NAN;
    c.send_action(&bad).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    let st = c.command(&request(CommandKind::Status), TIMEOUT).unwrap();
    assert_eq!(st.stats.rejected_actions, 1, "{st:?}");
    assert!(st.stats.ticks > 200);
    assert!(daemon.terminate().success());
}
