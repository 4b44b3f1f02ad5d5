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
