//! Zero heap allocations in the law, the supervisor and the loop body over 100,000 ticks in
//! steady state, counted by a global allocator. The robot is the first-order servo double (the
//! simulator's physics engine allocates on its own and is not part of the controller); iceoryx2's
//! own allocations are measured separately below and documented in `ipc.rs`.

use controller_rt::Controller;
use controller_rt::robot::FirstOrderServo;
use controller_rt::rt::Pacer;
use shared::Pose;
use shared::config::ControllerConfig;
use shared::messages::{Action, CommandKind, CommandRequest};

mod common;
use common::counting_alloc::{Counting, counted};

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Counting is process-wide: the two tests must not overlap.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn law_supervisor_and_loop_do_not_allocate() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let cfg = ControllerConfig::default();
    let mut robot = FirstOrderServo::new(Pose::from_translation(0.3, 0.0, 0.1), 0.002);
    robot.floor_z = Some(0.095);
    let mut c = Controller::new(&cfg);
    c.attach(&mut robot).unwrap();
    c.start_episode(1, false);
    let mut pacer = Pacer::new(0.002);
    let mut bad = Action::hold(1, 0, [0.0; 7]);
    bad.controller[3] = f64::NAN;
    let status = CommandRequest::new(CommandKind::Status);
    // Warm up (first-touch of everything), then count 100,000 ticks.
    let run = |c: &mut Controller, robot: &mut FirstOrderServo, pacer: &mut Pacer, n: u64| {
        let mut sink = 0.0;
        for i in 0..n {
            if i % 25 == 0 {
                let seq = c.tick_count() / 25 + 1;
                // Subgoal alternates between free space and pressing into the floor; gains
                // and selection vary so every branch of the law runs.
                let z = if (i / 2500) % 2 == 0 { 0.1 } else { 0.094 };
                let mut a = Action::hold(1, seq, [0.3, 0.0, z, 0.0, 0.0, 0.0, 1.0]);
                a.controller[6] = ((i % 7) as f64 - 3.0) / 3.0;
                a.controller[10] = -1.0;
                a.reference_wrench[2] = 5.0;
                let _ = c.submit_action(&a);
                let _ = c.submit_action(&bad); // rejected and counted
                let o = c.take_observation();
                sink += o.wrench_peak[2];
            }
            pacer.start_unpaced();
            let r = c.tick(robot).unwrap();
            sink += r.command.position.z;
            sink += c.controller_state(i).pose[2];
            pacer.end(false);
            if i % 10_000 == 0 {
                sink += c.command(&status, robot).stats.ticks as f64;
            }
        }
        sink
    };
    run(&mut c, &mut robot, &mut pacer, 1000);
    let (sink, n) = counted(|| run(&mut c, &mut robot, &mut pacer, 100_000));
    assert!(sink.is_finite());
    assert_eq!(n, 0, "{n} heap allocations in 100,000 ticks");
    assert_eq!(c.state(), shared::messages::SupervisorState::Running);
    assert!(c.counters().rejected_actions >= 4000);
    assert!(pacer.compute.count() >= 100_000);
}

/// Not a requirement, a measurement: how many allocations iceoryx2 0.10 makes per operation
/// (documented in `ipc.rs`). Fails if that changes, so the documentation stays true.
#[test]
fn iceoryx2_allocations_per_operation_are_as_documented() {
    use controller_rt::ipc::{Client, Endpoint};
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let inst = format!("alloc{}", std::process::id());
    let ep = Endpoint::create(&inst).unwrap();
    let client = Client::connect(&inst).unwrap();
    let c = Controller::new(&ControllerConfig::default());
    let state = c.controller_state(0);
    let mut obs = c.clone();
    let obs = obs.take_observation();
    for _ in 0..10 {
        ep.publish_state(&state);
        ep.publish_observation(&obs);
        let _ = client.latest_state();
        let _ = ep.next_action();
    }
    let (_, per_state) = counted(|| {
        for _ in 0..100 {
            ep.publish_state(&state);
        }
    });
    let (_, per_obs) = counted(|| {
        for _ in 0..100 {
            ep.publish_observation(&obs);
        }
    });
    let (_, receive) = counted(|| {
        for _ in 0..100 {
            let _ = ep.next_action();
        }
    });
    eprintln!(
        "iceoryx2 allocations per 100: publish_state {per_state}, publish_observation+notify {per_obs}, empty receive {receive}"
    );
    assert!(per_state <= 100, "{per_state}");
    assert!(per_obs <= 200, "{per_obs}");
    assert_eq!(receive, 0);
}
