//! The UR3e backend's RTDE client on the wire:
//! - steady state (wait for a package, decode, read the state, send the command) does not
//!   allocate, counted on the control thread by a global allocator while the emulator (its own
//!   threads, not counted) streams;
//! - garbage or a silent peer in place of a controller gives an error within the timeout, never a
//!   panic or a hang.
#![cfg(feature = "sim")]

use controller_rt::robot::{Robot, RobotError};
use controller_rt::ur3e::Ur3eRobot;
use controller_rt::ur3e::rtde_client::RtdeClient;
use shared::config::Ur3eConfig;
use sim::emulator::{Emulator, EmulatorConfig};
use std::io::Write;
use std::net::TcpListener;
use std::time::{Duration, Instant};

mod common;
use common::counting_alloc::{Counting, counted};

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn steady_state_cycle_does_not_allocate() {
    let task = sim::load_task("l-a1").unwrap();
    let emu = Emulator::start(
        &task,
        &EmulatorConfig {
            rtde_port: 0,
            script_port: 0,
            dashboard_port: 0,
            ..EmulatorConfig::default()
        },
    )
    .unwrap();
    let cfg = Ur3eConfig {
        rtde_port: emu.rtde_addr().port(),
        script_port: emu.script_addr().port(),
        dashboard_port: emu.dashboard_addr().port(),
        watchdog_s: 0.5,
        ..Ur3eConfig::default()
    };
    let mut robot = Ur3eRobot::connect(&cfg).unwrap();
    let cycle = |robot: &mut Ur3eRobot| -> Result<(), RobotError> {
        robot.wait_for_cycle()?;
        let s = robot.read_state()?;
        robot.write_command(&s.pose)
    };
    for _ in 0..50 {
        cycle(&mut robot).unwrap();
    }
    let before = robot.ur_state().packages;
    let (result, allocations) = counted(|| {
        let mut result = Ok(());
        for _ in 0..250 {
            result = cycle(&mut robot);
            if result.is_err() {
                break;
            }
        }
        result
    });
    result.unwrap();
    assert!(robot.ur_state().packages - before >= 250);
    assert_eq!(allocations, 0, "allocations in 250 cycles");
}

#[test]
fn garbage_and_silence_are_errors_not_panics_or_hangs() {
    // A peer that answers the version request with bytes of no known package type.
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let server = std::thread::spawn(move || {
        let (mut s, _) = l.accept().unwrap();
        let _ = s.write_all(&[0x00, 0x05, b'#', 0xff, 0xee, 0x00, 0x02, b'U']);
        std::thread::sleep(Duration::from_millis(300));
    });
    let e = RtdeClient::connect(addr, Duration::from_millis(200))
        .err()
        .expect("garbage accepted");
    assert!(e.to_string().contains("protocol"), "{e}");
    server.join().unwrap();

    // A peer that accepts and says nothing: the reply timeout ends the handshake.
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap();
    let server = std::thread::spawn(move || {
        let (_s, _) = l.accept().unwrap();
        std::thread::sleep(Duration::from_millis(600));
    });
    let t0 = Instant::now();
    let e = RtdeClient::connect(addr, Duration::from_millis(200))
        .err()
        .expect("silence accepted");
    assert!(t0.elapsed() < Duration::from_millis(500), "{e}");
    assert!(e.to_string().contains("lost"), "{e}");
    server.join().unwrap();
}
