//! The `controller-rt` daemon with `backend = "ur3e"` driving the emulated UR3e (in this test
//! process, free ports) and a client over iceoryx2, as the learner uses it: a real-time episode
//! publishes observations paced by the robot's packages; stopping the emulator faults the
//! daemon with `ConnectionLost` (it keeps serving commands); after a restart on the same ports
//! a reset reconnects and a new episode runs.
#![cfg(feature = "sim")]

use controller_rt::ipc::{Client, WaitMode};
use shared::messages::{
    Action, CommandKind, CommandRequest, FaultCode, ReplyCode, SupervisorState,
};
use sim::emulator::{Emulator, EmulatorConfig};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const TIMEOUT: Duration = Duration::from_secs(5);

struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn emulator(ports: (u16, u16, u16)) -> Emulator {
    let task = sim::load_task("l-a1").unwrap();
    Emulator::start(
        &task,
        &EmulatorConfig {
            rtde_port: ports.0,
            script_port: ports.1,
            dashboard_port: ports.2,
            ..EmulatorConfig::default()
        },
    )
    .unwrap()
}

fn connect(instance: &str) -> Client {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let start = Instant::now();
    loop {
        if let Ok(c) = Client::connect(instance)
            && c.command(
                &CommandRequest::new(CommandKind::Status),
                Duration::from_millis(500),
            )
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

/// Resets in place (the arm moves at the reset speeds), waits for `Idle`, starts a real-time
/// episode and runs `n` actions holding the pose.
fn episode(c: &Client, pose: [f64; 7], episode: u64, n: u64) {
    let mut r = CommandRequest::new(CommandKind::Reset);
    r.pose = pose;
    let resp = c.command(&r, TIMEOUT).unwrap();
    assert_eq!(resp.reply, ReplyCode::Ok.code(), "{resp:?}");
    let t0 = Instant::now();
    loop {
        let st = c
            .command(&CommandRequest::new(CommandKind::Status), TIMEOUT)
            .unwrap();
        if st.supervisor_state == SupervisorState::Idle.code() {
            break;
        }
        assert!(t0.elapsed() < TIMEOUT, "reset did not finish: {st:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut s = CommandRequest::new(CommandKind::StartEpisode);
    s.episode = episode;
    let resp = c.command(&s, TIMEOUT).unwrap();
    assert_eq!(resp.reply, ReplyCode::Ok.code(), "{resp:?}");
    c.drain_observations();
    for seq in 1..=n {
        c.send_action(&Action::hold(episode, seq, pose)).unwrap();
        let o = c.wait_observation(WaitMode::Event, TIMEOUT).unwrap();
        assert_eq!(o.episode, episode);
    }
}

#[test]
fn daemon_drives_the_emulator_faults_on_loss_and_reconnects() {
    let emu = emulator((0, 0, 0));
    let ports = (
        emu.rtde_addr().port(),
        emu.script_addr().port(),
        emu.dashboard_addr().port(),
    );
    let pose = emu.tcp_pose().to_array();
    let instance = format!("ur3etest{}", std::process::id());
    let config = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    std::fs::write(
        config.path(),
        format!(
            "instance = \"{instance}\"\nbackend = \"ur3e\"\n\
             [realtime]\npriority = 0\nlock_memory = false\n\
             [ur3e]\nhost = \"127.0.0.1\"\nrtde_port = {}\nscript_port = {}\n\
             dashboard_port = {}\nwatchdog_s = 0.5\nreconnect_attempts = 5\n\
             reconnect_delay_s = 0.2\n",
            ports.0, ports.1, ports.2
        ),
    )
    .unwrap();
    let _daemon = Daemon(
        Command::new(env!("CARGO_BIN_EXE_controller-rt"))
            .arg("--config")
            .arg(config.path())
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap(),
    );
    let c = connect(&instance);
    episode(&c, pose, 1, 10);

    drop(emu);
    let t0 = Instant::now();
    loop {
        let st = c
            .command(&CommandRequest::new(CommandKind::Status), TIMEOUT)
            .unwrap();
        if st.fault == FaultCode::ConnectionLost.code() {
            assert_eq!(st.supervisor_state, SupervisorState::Fault.code());
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(3), "no fault: {st:?}");
        std::thread::sleep(Duration::from_millis(20));
    }

    let _emu = emulator(ports);
    episode(&c, pose, 2, 5);
}
