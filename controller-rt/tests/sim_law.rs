//! The control law in the in-process simulator (crate `sim`, task l-a1), through the same
//! `Controller::step_action` the learner and the daemon use:
//! - a step response tracks a subgoal with overshoot below a documented bound (docs/controller.md);
//! - pure force control (S = 0 along z) regulates the contact force to f_g within 10%;
//! - S = 1 is pure position control: the trajectory does not depend on f_g or the force gains.
#![cfg(feature = "sim")]

use controller_rt::Controller;
use controller_rt::sim_backend::SimRobot;
use shared::Pose;
use shared::config::ControllerConfig;
use shared::messages::{Action, Observation, ReplyCode};

fn setup(start: &Pose) -> (Controller, SimRobot) {
    let task = sim::load_task("l-a1").unwrap();
    let sim = sim::Sim::new(&task, 7).unwrap();
    let mut robot = SimRobot::from_sim(sim);
    let mut c = Controller::new(&ControllerConfig::default());
    c.attach(&mut robot).unwrap();
    assert_eq!(c.reset(start, &mut robot).unwrap(), ReplyCode::Ok);
    assert_eq!(c.start_episode(1, true), ReplyCode::Ok);
    (c, robot)
}

/// 40 mm above the seated pose of l-a1, tool pointing down: free space.
fn above_slot() -> Pose {
    let task = sim::load_task("l-a1").unwrap();
    let mut p = Pose::from_ur(task.target_pose).unwrap();
    p.position.z += 0.04;
    p
}

fn act(c: &Controller, seq: u64, goal: &Pose, kp: f64, sel: [f64; 6], f_g: [f64; 6]) -> Action {
    let mut a = Action::hold(1, seq, goal.to_array());
    a.controller = c.gain_map().action_for([0.0; 6], kp, 1.0, sel);
    a.reference_wrench = f_g;
    a
}

fn run(
    c: &mut Controller,
    r: &mut SimRobot,
    steps: u64,
    goal: &Pose,
    kp: f64,
    sel: [f64; 6],
    f_g: [f64; 6],
) -> Vec<Observation> {
    (1..=steps)
        .map(|seq| {
            let a = act(c, seq, goal, kp, sel, f_g);
            let (o, applied) = c.step_action(&a, r).unwrap();
            applied.unwrap();
            o
        })
        .collect()
}

#[test]
fn step_response_tracks_subgoal_with_bounded_overshoot() {
    let start = above_slot();
    let (mut c, mut r) = setup(&start);
    let mut goal = start;
    goal.position.x += 0.010;
    let obs = run(&mut c, &mut r, 60, &goal, 5.0, [1.0; 6], [0.0; 6]);
    let x: Vec<f64> = obs.iter().map(|o| o.pose[0] - start.position.x).collect();
    let max = x.iter().cloned().fold(f64::MIN, f64::max);
    let last = *x.last().unwrap();
    eprintln!(
        "step 10 mm: final {:.4} mm, max {:.4} mm",
        last * 1e3,
        max * 1e3
    );
    assert!(
        (last - 0.010).abs() < 5e-4,
        "final error {} m",
        last - 0.010
    );
    // Documented bound (docs/controller.md): overshoot below 5% of the step.
    assert!(
        max < 0.010 * 1.05,
        "overshoot {:.2}%",
        (max / 0.010 - 1.0) * 100.0
    );
    // Orientation is held while translating.
    let p = Pose::from_array(obs.last().unwrap().pose).unwrap();
    assert!(p.angle_to(&start) < 0.01, "{}", p.angle_to(&start));
}

#[test]
fn pure_force_control_regulates_contact_force_within_10_percent() {
    // Above the block top beside the slot; S_z = 0 presses down until f_z = f_g.
    let mut start = above_slot();
    start.position.x += 0.02;
    start.position.z -= 0.015;
    let (mut c, mut r) = setup(&start);
    let f_g = [0.0, 0.0, 5.0, 0.0, 0.0, 0.0];
    let sel = [1.0, 1.0, 0.0, 1.0, 1.0, 1.0];
    let obs = run(&mut c, &mut r, 100, &start, 1.0, sel, f_g);
    let tail = &obs[obs.len() - 20..];
    let mean = tail.iter().map(|o| o.wrench[2]).sum::<f64>() / tail.len() as f64;
    eprintln!(
        "force control: mean f_z over the last 1 s {mean:.3} N (z {:.4} m)",
        tail[0].pose[2]
    );
    assert!((mean - 5.0).abs() < 0.5, "mean f_z {mean} N, f_g 5 N");
    // Regulated, not a limit cycle: every 50 ms peak of the last second stays within 30%.
    let peak = tail.iter().map(|o| o.wrench_peak[2]).fold(0.0, f64::max);
    assert!(peak < 6.5, "peak f_z {peak} N");
}

#[test]
fn selection_one_is_pure_position_control() {
    let start = above_slot();
    let mut goal = start;
    goal.position.z -= 0.005;
    goal.position.y += 0.003;
    let (mut c1, mut r1) = setup(&start);
    let a = run(&mut c1, &mut r1, 20, &goal, 1.0, [1.0; 6], [0.0; 6]);
    let (mut c2, mut r2) = setup(&start);
    let b = run(
        &mut c2,
        &mut r2,
        20,
        &goal,
        1.0,
        [1.0; 6],
        [10.0, -10.0, 20.0, 1.0, 1.0, 1.0],
    );
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.pose, y.pose, "S = 1 must ignore the force reference");
    }
}
