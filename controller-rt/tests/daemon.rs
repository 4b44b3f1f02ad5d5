//! Two (three) real processes over iceoryx2: the `controller-rt` daemon with the simulator
//! backend in lockstep, and clients. A client killed with SIGKILL mid-episode leaves the daemon
//! holding and running; a new client takes over; a stopped daemon gives the client a clear
//! error instead of a hang.
//!
//! The killed client is this test binary re-executed as `child_client` (an ignored test that
//! does nothing unless the parent sets `CRT_CHILD_INSTANCE`). Every test uses its own iceoryx2
//! instance name (process id + counter), so tests run in parallel without meeting.

#![cfg(feature = "sim")]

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
        Self::spawn_with_env(instance, &[])
    }

    fn spawn_with_env(instance: &str, env: &[(&str, &str)]) -> Daemon {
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
            .envs(env.iter().copied())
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
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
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
    assert!(
        start.elapsed() < Duration::from_secs(2),
        "took {:?}",
        start.elapsed()
    );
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

/// The systemd protocol, without systemd: a datagram socket as NOTIFY_SOCKET and WATCHDOG_USEC.
/// The daemon must say READY=1 (after its loop ticked), ping WATCHDOG=1 at least every third of
/// the period, and say STOPPING=1 on SIGTERM.
#[test]
fn sd_notify_ready_watchdog_and_stopping() {
    use std::os::unix::net::UnixDatagram;
    let inst = instance();
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let mut daemon = Daemon::spawn_with_env(
        &inst,
        &[
            ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "300000"),
        ],
    );
    let mut buf = [0u8; 256];
    let mut recv = || {
        let n = sock.recv(&mut buf).expect("a notification from the daemon");
        String::from_utf8_lossy(&buf[..n]).trim().to_owned()
    };
    let mut seen = Vec::new();
    let start = Instant::now();
    while seen.iter().filter(|m: &&String| *m == "WATCHDOG=1").count() < 5 {
        seen.push(recv());
        assert!(start.elapsed() < Duration::from_secs(20), "{seen:?}");
    }
    assert_eq!(
        seen.iter().filter(|m| *m == "READY=1").count(),
        1,
        "{seen:?}"
    );
    let first_ready = seen.iter().position(|m| m == "READY=1").unwrap();
    assert!(first_ready < 2, "READY=1 comes first: {seen:?}");
    assert!(daemon.terminate().success());
    let mut rest = Vec::new();
    sock.set_read_timeout(Some(Duration::from_millis(500)))
        .unwrap();
    while let Ok(n) = sock.recv(&mut buf) {
        rest.push(String::from_utf8_lossy(&buf[..n]).trim().to_owned());
    }
    assert!(rest.iter().any(|m| m == "STOPPING=1"), "{rest:?}");
}

/// A collision through the daemon: pushing into the block in position control raises a force
/// fault, the observation ends the episode as `EpisodeEnd::Fault` / `FaultCode::ForceLimit`,
/// a new episode is rejected until a reset, and the reset clears the fault.
#[test]
fn force_fault_over_ipc_ends_episode_and_needs_reset() {
    use shared::messages::FaultCode;
    let inst = instance();
    let mut daemon = Daemon::spawn(&inst);
    let c = connect(&inst);
    // Beside the slot above the block top (as in tests/sim_law.rs).
    let mut above_block = start_pose();
    above_block.position.x += 0.02;
    above_block.position.z -= 0.015;
    let mut r = request(CommandKind::Reset);
    r.pose = above_block.to_array();
    assert_eq!(c.command(&r, TIMEOUT).unwrap().reply, ReplyCode::Ok.code());
    let mut s = request(CommandKind::StartEpisode);
    s.episode = 9;
    s.lockstep = 1;
    assert_eq!(c.command(&s, TIMEOUT).unwrap().reply, ReplyCode::Ok.code());
    let mut into_block = above_block;
    into_block.position.z -= 0.03;
    let mut end = None;
    for seq in 1..=200 {
        let mut a = Action::hold(9, seq, into_block.to_array());
        a.controller[6] = 1.0; // stiff
        a.controller[8..14].copy_from_slice(&[1.0; 6]); // S = 1
        let o = c.step(&a, WaitMode::Event, TIMEOUT).unwrap();
        if o.episode_end != EpisodeEnd::None.code() {
            end = Some(o);
            break;
        }
    }
    let o = end.expect("pushing 30 mm into the block must end in a force fault");
    assert_eq!(o.episode_end, EpisodeEnd::Fault.code());
    assert_eq!(o.fault, FaultCode::ForceLimit.code());
    assert!(o.wrench_peak[..3].iter().any(|w| *w > 50.0), "{o:?}");
    let st = c.command(&request(CommandKind::Status), TIMEOUT).unwrap();
    assert_eq!(st.supervisor_state, SupervisorState::Fault.code());
    s.episode = 10;
    let again = c.command(&s, TIMEOUT).unwrap();
    assert_eq!(again.reply, ReplyCode::Rejected.code(), "{again:?}");
    r.pose = start_pose().to_array();
    let reset = c.command(&r, TIMEOUT).unwrap();
    assert_eq!(reset.reply, ReplyCode::Ok.code());
    assert_eq!(reset.supervisor_state, SupervisorState::Idle.code());
    assert_eq!(c.command(&s, TIMEOUT).unwrap().reply, ReplyCode::Ok.code());
    assert!(daemon.terminate().success());
}
