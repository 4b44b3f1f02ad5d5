//! The `ur3e` backend against the emulated UR3e (`sim::emulator`, started in-process on free
//! loopback ports), over the real RTDE / script / dashboard protocols:
//! - the handshake and the 500 Hz stream report the emulator's TCP pose;
//! - `Controller` + `Ur3eRobot`, paced by the robot's packages, moves the TCP toward a subgoal;
//! - a protective stop faults the controller; unlock (dashboard) + reset resumes;
//! - a stopped emulator gives `ConnectionLost` within a bounded time, and a restarted one on the
//!   same ports is reconnected by the next reset.
#![cfg(feature = "sim")]

use controller_rt::Controller;
use controller_rt::robot::Robot;
use controller_rt::ur3e::{Dashboard, Ur3eRobot};
use shared::Pose;
use shared::config::{ControllerConfig, Ur3eConfig};
use shared::messages::{Action, FaultCode, ReplyCode, SupervisorState};
use sim::emulator::{Emulator, EmulatorConfig};
use std::time::{Duration, Instant};

fn emulator(ports: (u16, u16, u16)) -> Emulator {
    let task = sim::load_task("l-a1").unwrap();
    let cfg = EmulatorConfig {
        rtde_port: ports.0,
        script_port: ports.1,
        dashboard_port: ports.2,
        ..EmulatorConfig::default()
    };
    Emulator::start(&task, &cfg).unwrap()
}

fn ur_config(emu: &Emulator) -> Ur3eConfig {
    Ur3eConfig {
        host: "127.0.0.1".into(),
        rtde_port: emu.rtde_addr().port(),
        script_port: emu.script_addr().port(),
        dashboard_port: emu.dashboard_addr().port(),
        reconnect_attempts: 5,
        reconnect_delay_s: 0.2,
        // The in-process emulator catches up late ticks in a burst: on a loaded test host a
        // stall of the test process would fire the program's 0.1 s default watchdog.
        watchdog_s: 0.5,
        ..Ur3eConfig::default()
    }
}

/// A controller attached to `robot`, reset in place (a real arm: the reset moves at the reset
/// speeds until `Idle`), with episode 1 started in real time.
fn controller(robot: &mut Ur3eRobot) -> Controller {
    let mut c = Controller::new(&ControllerConfig::default());
    c.attach(robot).unwrap();
    reset_in_place(&mut c, robot);
    c
}

fn reset_in_place(c: &mut Controller, robot: &mut Ur3eRobot) {
    // The last pose the backend saw (it may be disconnected: the reset reconnects).
    let here = robot.read_state().unwrap().pose;
    assert_eq!(c.reset(&here, robot).unwrap(), ReplyCode::Ok);
    for _ in 0..1000 {
        if c.state() == SupervisorState::Idle {
            break;
        }
        c.tick(robot).unwrap();
    }
    assert_eq!(c.state(), SupervisorState::Idle, "reset did not finish");
}

fn steps(c: &mut Controller, robot: &mut Ur3eRobot, goal: &Pose, n: u64) {
    for seq in 1..=n {
        let a = Action::hold(c.episode(), seq, goal.to_array());
        let (_, applied) = c.step_action(&a, robot).unwrap();
        applied.unwrap();
    }
}

#[test]
fn handshake_and_stream_match_the_emulator_pose() {
    let emu = emulator((0, 0, 0));
    let mut robot = Ur3eRobot::connect(&ur_config(&emu)).unwrap();
    assert_eq!(robot.controller_version().map(|v| v.0), Some(5));
    let t0 = Instant::now();
    let first = robot.ur_state().packages;
    while t0.elapsed() < Duration::from_millis(500) {
        robot.wait_for_cycle().unwrap();
        let here = robot.read_state().unwrap().pose;
        robot.write_command(&here).unwrap();
    }
    let n = robot.ur_state().packages - first;
    // 500 Hz for 0.5 s is 250 packages (every decoded package counts, merged backlog too).
    assert!(n > 200, "only {n} packages in 0.5 s");
    let s = robot.read_state().unwrap();
    assert_eq!(s.robot_fault, FaultCode::None);
    let d = s.pose.distance(&emu.tcp_pose());
    assert!(d < 1e-3, "streamed pose is {d} m from the emulator's");
}

#[test]
fn real_time_episode_moves_the_tcp_toward_the_subgoal() {
    let emu = emulator((0, 0, 0));
    let mut robot = Ur3eRobot::connect(&ur_config(&emu)).unwrap();
    let mut c = controller(&mut robot);
    let start = c.robot_state().pose;
    let mut goal = start;
    goal.position.z += 0.02;
    assert_eq!(c.start_episode(1, false), ReplyCode::Ok);
    steps(&mut c, &mut robot, &goal, 40);
    assert_eq!(c.fault(), FaultCode::None);
    let before = start.distance(&goal);
    let after = emu.tcp_pose().distance(&goal);
    assert!(
        after < 0.5 * before,
        "TCP moved from {before} m to {after} m of the subgoal"
    );
}

#[test]
fn protective_stop_faults_and_unlock_plus_reset_resumes() {
    let emu = emulator((0, 0, 0));
    let cfg = ur_config(&emu);
    let mut robot = Ur3eRobot::connect(&cfg).unwrap();
    let mut c = controller(&mut robot);
    let here = c.robot_state().pose;
    assert_eq!(c.start_episode(1, false), ReplyCode::Ok);
    steps(&mut c, &mut robot, &here, 4);
    emu.trigger_protective_stop();
    let t0 = Instant::now();
    while c.fault() == FaultCode::None && t0.elapsed() < Duration::from_secs(1) {
        let _ = c.tick(&mut robot);
    }
    assert_eq!(c.fault(), FaultCode::ProtectiveStop);
    assert!(!c.episode_active());

    let mut dash = Dashboard::connect(emu.dashboard_addr(), Duration::from_secs(1)).unwrap();
    assert!(dash.safety_status().unwrap().contains("PROTECTIVE"));
    dash.unlock_protective_stop().unwrap();
    // The fault code stays as the last fault; the state says the fault is cleared.
    reset_in_place(&mut c, &mut robot);
    let mut goal = c.robot_state().pose;
    goal.position.z += 0.01;
    assert_eq!(c.start_episode(2, false), ReplyCode::Ok);
    steps(&mut c, &mut robot, &goal, 30);
    assert_eq!(c.state(), SupervisorState::Running);
    assert!(c.episode_active());
    assert!(emu.tcp_pose().distance(&goal) < 0.005);
}

#[test]
fn lost_connection_faults_and_reset_reconnects_to_a_restarted_emulator() {
    let mut emu = emulator((0, 0, 0));
    let cfg = ur_config(&emu);
    let ports = (cfg.rtde_port, cfg.script_port, cfg.dashboard_port);
    let mut robot = Ur3eRobot::connect(&cfg).unwrap();
    let mut c = controller(&mut robot);
    let here = c.robot_state().pose;
    assert_eq!(c.start_episode(1, false), ReplyCode::Ok);
    steps(&mut c, &mut robot, &here, 2);

    emu.shutdown();
    drop(emu);
    let t0 = Instant::now();
    let mut err = None;
    while err.is_none() && t0.elapsed() < Duration::from_secs(3) {
        if let Err(e) = c.tick(&mut robot) {
            err = Some(e);
        }
    }
    let waited = t0.elapsed();
    let err = err.expect("no error after the emulator stopped");
    assert_eq!(err.fault(), FaultCode::ConnectionLost, "{err}");
    assert_eq!(c.fault(), FaultCode::ConnectionLost);
    assert!(waited < Duration::from_secs(2), "took {waited:?}");

    let emu = emulator(ports);
    reset_in_place(&mut c, &mut robot);
    assert!(robot.is_connected());
    assert_eq!(c.start_episode(2, false), ReplyCode::Ok);
    let here = c.robot_state().pose;
    steps(&mut c, &mut robot, &here, 4);
    assert_eq!(c.state(), SupervisorState::Running);
    drop(emu);
}

#[test]
fn dashboard_subcommand_prints_the_reply() {
    let emu = emulator((0, 0, 0));
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("controller.toml");
    std::fs::write(
        &cfg,
        format!(
            "[ur3e]\nhost = \"127.0.0.1\"\ndashboard_port = {}\n",
            emu.dashboard_addr().port()
        ),
    )
    .unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_controller-rt"))
        .arg("--config")
        .arg(&cfg)
        .args(["dashboard", "robotmode"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("RUNNING"));
}
