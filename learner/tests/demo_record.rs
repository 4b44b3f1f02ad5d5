//! `learner demo record` against the emulated UR3e (in-process, free ports): the recorded file is
//! in the RTDE-recorder layout, `demos::load` reads it back, and the poses are the emulator's.

use sim::emulator::{Emulator, EmulatorConfig};

#[test]
fn recorded_demo_loads_back_with_the_emulator_pose() {
    let task = sim::load_task("l-a1").unwrap();
    let cfg = EmulatorConfig {
        rtde_port: 0,
        script_port: 0,
        dashboard_port: 0,
        ..EmulatorConfig::default()
    };
    let emu = Emulator::start(&task, &cfg).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo.csv");
    let n = learner::cli::demo::record_to_file(
        "127.0.0.1",
        emu.rtde_addr().port(),
        &out,
        Some(0.5),
        || false,
    )
    .unwrap();
    // 500 Hz for 0.5 s.
    assert!(n > 200, "only {n} samples");
    let text = std::fs::read_to_string(&out).unwrap();
    assert!(text.starts_with("timestamp,actual_TCP_pose_0,"));
    let demo = learner::demos::load(&out).unwrap();
    assert_eq!(demo.poses.len(), n);
    let last = demo.poses.last().unwrap();
    assert!(last.distance(&emu.tcp_pose()) < 1e-3);
}

/// Freedrive as `learner demo record` drives it: the freedrive program starts hand guiding on
/// the emulator, the recorded demonstration follows the (emulated) operator's hand, and the
/// guard's dashboard `stop` ends freedrive, after which the hand no longer moves the arm.
#[test]
fn freedrive_recording_follows_the_hand_and_ends_with_the_guard() {
    let task = sim::load_task("l-a1").unwrap();
    let cfg = EmulatorConfig {
        rtde_port: 0,
        script_port: 0,
        dashboard_port: 0,
        ..EmulatorConfig::default()
    };
    let emu = Emulator::start(&task, &cfg).unwrap();
    let start = emu.tcp_pose();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("guided.csv");
    let guard =
        learner::cli::demo::Freedrive::start(emu.script_addr(), emu.dashboard_addr()).unwrap();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(2);
    while !emu.in_freedrive() {
        assert!(
            std::time::Instant::now() < deadline,
            "freedrive never started"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // The hand pulls the TCP 20 mm along x while the recording runs.
    let hand = shared::Pose::new(
        start.position + nalgebra::Vector3::new(0.02, 0.0, 0.0),
        start.orientation,
    );
    emu.guide(Some(hand));
    learner::cli::demo::record_to_file(
        "127.0.0.1",
        emu.rtde_addr().port(),
        &out,
        Some(1.0),
        || false,
    )
    .unwrap();
    let demo = learner::demos::load(&out).unwrap();
    let first = demo.poses.first().unwrap();
    let last = demo.poses.last().unwrap();
    assert!(
        first.distance(&start) < 2e-3,
        "recording started away from the arm"
    );
    assert!(
        last.distance(&hand) < 1e-3,
        "the arm did not follow the hand: {:?}",
        last.position
    );
    drop(guard);
    assert!(
        !emu.in_freedrive(),
        "freedrive still on after the guard dropped"
    );
    // Out of freedrive the hand has no effect.
    let rest = emu.tcp_pose();
    emu.guide(Some(start));
    std::thread::sleep(std::time::Duration::from_millis(300));
    assert!(
        emu.tcp_pose().distance(&rest) < 1e-4,
        "the arm moved without freedrive"
    );
}
