//! Benchmarks of controller-rt; each prints a table.
//!
//! ```text
//! cargo build --release -p controller-rt            # the daemon, for `lockstep`
//! cargo run --release -p controller-rt --example bench -- all
//! cargo run --release -p controller-rt --example bench -- tick [--ticks 1000000]
//! cargo run --release -p controller-rt --example bench -- ipc [--rounds 20000]
//! cargo run --release -p controller-rt --example bench -- lateness [--seconds 30]
//! cargo run --release -p controller-rt --example bench -- lockstep [--steps 2000]
//! ```
//!
//! - `tick`: compute time of one controller tick (law + supervisor + observation bookkeeping)
//!   over replayed robot states, so the robot costs nothing; peers in the same run: the same
//!   tick with the first-order servo double and with the simulator backend.
//! - `ipc`: action -> observation round trip between two processes (this binary re-executed as
//!   an echo server with the daemon's endpoint), event-driven and busy-poll.
//! - `lateness`: wake-up lateness of the 500 Hz absolute-deadline loop at SCHED_OTHER and at
//!   SCHED_FIFO 80 (if permitted).
//! - `lockstep`: RL steps per second through the real daemon (simulator backend, lockstep),
//!   against `Controller::step_action` in-process on the same simulator.

use controller_rt::Controller;
use controller_rt::ipc::{Client, Endpoint, WaitMode, cleanup_dead_nodes};
use controller_rt::robot::{FirstOrderServo, Pacing, Robot, RobotError, RobotState};
use controller_rt::rt::{Histogram, Pacer, apply_realtime, monotonic_ns};
use shared::Pose;
use shared::config::{ControllerConfig, RealtimeConfig};
use shared::messages::{Action, CommandKind, CommandRequest, Observation};
use std::time::{Duration, Instant};

fn arg(args: &[String], name: &str, default: u64) -> u64 {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .map(|v| {
            v.parse()
                .unwrap_or_else(|_| panic!("{name}: `{v}` is not a number"))
        })
        .unwrap_or(default)
}

fn row(name: &str, h: &Histogram, unit_div: f64, unit: &str) {
    let s = h.summary();
    println!(
        "| {name} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {unit} |",
        h.count(),
        s[0] as f64 / unit_div,
        s[1] as f64 / unit_div,
        s[2] as f64 / unit_div,
        s[3] as f64 / unit_div
    );
}

fn header() {
    println!("| what | n | p50 | p99 | p99.9 | max | unit |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
}

/// Replays recorded states; commands go nowhere. Isolates the controller's own cost.
struct Replay {
    states: Vec<RobotState>,
    i: usize,
}

impl Robot for Replay {
    fn pacing(&self) -> Pacing {
        Pacing::Host
    }
    fn wait_for_cycle(&mut self) -> Result<(), RobotError> {
        Ok(())
    }
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        Ok(self.states[self.i])
    }
    fn write_command(&mut self, _: &Pose) -> Result<(), RobotError> {
        self.i = (self.i + 1) % self.states.len();
        Ok(())
    }
    fn zero_sensor(&mut self) -> Result<(), RobotError> {
        Ok(())
    }
    fn teleport(&mut self, _: &Pose) -> Result<bool, RobotError> {
        Ok(true)
    }
}

fn action(episode: u64, seq: u64, z: f64) -> Action {
    let mut a = Action::hold(episode, seq, [0.3, 0.0, z, 1.0, 0.0, 0.0, 0.0]);
    a.controller[6] = 0.3;
    a.controller[10] = -1.0; // S_z = 0: force control along z
    a.reference_wrench[2] = 5.0;
    a
}

fn time_ticks(c: &mut Controller, robot: &mut dyn Robot, n: u64) -> Histogram {
    let mut h = Histogram::new();
    for i in 0..n {
        if i % 25 == 0 {
            let z = if (i / 5000) % 2 == 0 { 0.1 } else { 0.094 };
            let _ = c.submit_action(&action(1, c.tick_count() / 25 + 1 + i, z));
            let _ = c.take_observation();
        }
        let t0 = monotonic_ns();
        let _ = c.tick(robot);
        h.record(monotonic_ns() - t0);
        if c.state() != shared::messages::SupervisorState::Running {
            // Replayed states do not follow the commands, so the integrated target can drift
            // out of the workspace; start over (untimed) so that every timed tick runs the law.
            let here = c.robot_state().pose;
            c.reset(&here, robot).unwrap();
            c.start_episode(1, false);
        }
    }
    h
}

/// The replayed state stream of `bench_tick`, recorded with the servo double.
fn replay_stream(cfg: &ControllerConfig) -> Replay {
    let down = Pose::from_array([0.3, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]).unwrap();
    // Record a realistic state stream (free motion, contact, force regulation) with the double.
    let mut servo = FirstOrderServo::new(down, 0.002);
    servo.floor_z = Some(0.095);
    let mut c = Controller::new(cfg);
    c.attach(&mut servo).unwrap();
    c.start_episode(1, false);
    let mut states = Vec::with_capacity(20_000);
    for i in 0..20_000u64 {
        if i % 25 == 0 {
            let z = if (i / 5000) % 2 == 0 { 0.1 } else { 0.094 };
            let _ = c.submit_action(&action(1, i / 25 + 1, z));
        }
        c.tick(&mut servo).unwrap();
        states.push(*c.robot_state());
    }
    Replay { states, i: 0 }
}

/// Untimed ticks over replayed states, for `valgrind --tool=callgrind`: run with `--ticks 0`
/// and `--ticks N`; the difference of the collected instruction counts over N is per tick.
fn instructions(n: u64) {
    let cfg = ControllerConfig::default();
    let mut replay = replay_stream(&cfg);
    let mut c = Controller::new(&cfg);
    c.attach(&mut replay).unwrap();
    c.start_episode(1, false);
    for i in 0..n {
        if i % 25 == 0 {
            let z = if (i / 5000) % 2 == 0 { 0.1 } else { 0.094 };
            let _ = c.submit_action(&action(1, i / 25 + 1, z));
            let _ = c.take_observation();
        }
        let _ = c.tick(&mut replay);
    }
    println!("{} ticks, state {}", c.tick_count(), c.state());
}

fn bench_tick(n: u64) {
    let cfg = ControllerConfig::default();
    let down = Pose::from_array([0.3, 0.0, 0.1, 1.0, 0.0, 0.0, 0.0]).unwrap();
    let mut replay = replay_stream(&cfg);
    let mut c = Controller::new(&cfg);
    c.attach(&mut replay).unwrap();
    c.start_episode(1, false);
    time_ticks(&mut c, &mut replay, 10_000); // warm-up
    let h_replay = time_ticks(&mut c, &mut replay, n);

    let mut servo = FirstOrderServo::new(down, 0.002);
    servo.floor_z = Some(0.095);
    let mut c = Controller::new(&cfg);
    c.attach(&mut servo).unwrap();
    c.start_episode(1, false);
    let h_servo = time_ticks(&mut c, &mut servo, n);

    let h_sim = sim_ticks(n.min(100_000));
    // The timer itself, for scale.
    let mut h_clock = Histogram::new();
    for _ in 0..n {
        let t0 = monotonic_ns();
        h_clock.record(monotonic_ns() - t0);
    }
    println!("\n### Tick compute time (law + supervisor + bookkeeping), {n} ticks\n");
    header();
    row("controller tick, replayed states", &h_replay, 1e3, "us");
    row(
        "controller tick + first-order servo double",
        &h_servo,
        1e3,
        "us",
    );
    if let Some(h) = h_sim {
        row("controller tick + simulator step (l-a1)", &h, 1e3, "us");
    }
    row("empty timer pair (clock_gettime x2)", &h_clock, 1e3, "us");
}

fn sim_ticks(n: u64) -> Option<Histogram> {
    let task = sim::load_task("l-a1").ok()?;
    let sim = sim::Sim::new(&task, 1).ok()?;
    let mut robot = controller_rt::sim_backend::SimRobot::from_sim(sim);
    let mut start = Pose::from_ur(task.target_pose).ok()?;
    start.position.z += 0.04;
    let mut c = Controller::new(&ControllerConfig::default());
    c.attach(&mut robot).ok()?;
    c.reset(&start, &mut robot).ok()?;
    c.start_episode(1, true);
    let mut h = Histogram::new();
    for i in 0..n {
        if i % 25 == 0 {
            // Slow approach and back, in free space.
            let phase = ((i / 25) % 80) as f64 / 80.0;
            let mut g = start;
            g.position.z -= 0.01 * (std::f64::consts::PI * phase).sin();
            let mut a = Action::hold(1, i / 25 + 1, g.to_array());
            a.controller[8..14].copy_from_slice(&[1.0; 6]);
            let _ = c.submit_action(&a);
            let _ = c.take_observation();
        }
        let t0 = monotonic_ns();
        let _ = c.tick(&mut robot);
        h.record(monotonic_ns() - t0);
    }
    Some(h)
}

fn echo_server(instance: &str, busy: bool) {
    let ep = Endpoint::create(instance).expect("endpoint");
    let mut o = Observation::zeroed();
    let deadline = Instant::now() + Duration::from_secs(120);
    while Instant::now() < deadline {
        if let Some(a) = ep.next_action() {
            if a.seq == u64::MAX {
                return;
            }
            o.action_seq = a.seq;
            ep.publish_observation(&o);
        } else if !busy {
            ep.wait_action_event(Duration::from_millis(100));
        } else {
            std::hint::spin_loop();
        }
    }
}

fn bench_ipc(rounds: u64) {
    println!("\n### IPC round trip action -> observation, two processes, {rounds} rounds\n");
    header();
    for (mode, name) in [
        (WaitMode::Event, "event"),
        (WaitMode::BusyPoll, "busy-poll"),
    ] {
        let inst = format!("bench{}{name}", std::process::id()).replace('-', "");
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args([
                "echo",
                &inst,
                if mode == WaitMode::BusyPoll {
                    "busy"
                } else {
                    "event"
                },
            ])
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_millis(300));
        let client = Client::connect(&inst).unwrap();
        let mut h = Histogram::new();
        let mut a = Action::hold(0, 0, shared::messages::IDENTITY_POSE);
        for i in 0..rounds + 1000 {
            a.seq = i + 1;
            let t0 = monotonic_ns();
            client.send_action(&a).unwrap();
            loop {
                let o = client
                    .wait_observation(mode, Duration::from_secs(5))
                    .expect("echo server answers");
                if o.action_seq == a.seq {
                    break;
                }
            }
            if i >= 1000 {
                h.record(monotonic_ns() - t0);
            }
        }
        a.seq = u64::MAX;
        client.send_action(&a).unwrap();
        child.wait().unwrap();
        row(&format!("round trip, {name}"), &h, 1e3, "us");
    }
}

fn bench_lateness(seconds: u64) {
    println!("\n### Wake-up lateness of the 500 Hz loop, {seconds} s each\n");
    println!("| scheduling | ticks | p50 | p99 | p99.9 | max | overruns | skipped | unit |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for prio in [0u32, 80] {
        let h = std::thread::spawn(move || {
            let warnings = apply_realtime(&RealtimeConfig {
                priority: prio,
                cpu: None,
                lock_memory: prio > 0,
                period_s: 0.002,
            });
            let mut p = Pacer::new(0.002);
            let n = seconds * 500;
            for _ in 0..n {
                p.wait();
                p.end(true);
            }
            (p, warnings)
        });
        let (p, warnings) = h.join().unwrap();
        let s = p.lateness.summary();
        let name = if prio == 0 {
            "SCHED_OTHER".to_owned()
        } else if warnings.is_empty() {
            format!("SCHED_FIFO {prio} + mlockall")
        } else {
            format!("SCHED_FIFO {prio} NOT PERMITTED ({})", warnings.join("; "))
        };
        println!(
            "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {} | {} | us |",
            p.lateness.count(),
            s[0] as f64 / 1e3,
            s[1] as f64 / 1e3,
            s[2] as f64 / 1e3,
            s[3] as f64 / 1e3,
            p.overruns,
            p.skipped_cycles
        );
    }
}

fn bench_lockstep(steps: u64) {
    let task = sim::load_task("l-a1").expect("task l-a1");
    let mut start = Pose::from_ur(task.target_pose).unwrap();
    start.position.z += 0.04;
    let goal = |seq: u64| {
        let mut g = start;
        g.position.z -= 0.01 * ((seq % 80) as f64 / 80.0 * std::f64::consts::PI).sin();
        let mut a = Action::hold(1, seq, g.to_array());
        a.controller[8..14].copy_from_slice(&[1.0; 6]);
        a
    };
    // In-process peer.
    let sim = sim::Sim::new(&task, 1).unwrap();
    let mut robot = controller_rt::sim_backend::SimRobot::from_sim(sim);
    let mut c = Controller::new(&ControllerConfig::default());
    c.attach(&mut robot).unwrap();
    c.reset(&start, &mut robot).unwrap();
    c.start_episode(1, true);
    let t0 = Instant::now();
    for seq in 1..=steps {
        let (_, _applied) = c.step_action(&goal(seq), &mut robot).unwrap();
    }
    let inproc = steps as f64 / t0.elapsed().as_secs_f64();

    // Through the daemon.
    let exe = std::env::current_exe().unwrap();
    let daemon = exe
        .parent()
        .and_then(|d| d.parent())
        .map(|d| d.join("controller-rt"))
        .filter(|p| p.exists());
    let Some(daemon) = daemon else {
        println!(
            "\nlockstep: build the daemon first (cargo build --release -p controller-rt); in-process {inproc:.0} steps/s"
        );
        return;
    };
    let inst = format!("benchls{}", std::process::id());
    let dir = tempfile::tempdir().unwrap();
    let cfgp = dir.path().join("c.toml");
    std::fs::write(
        &cfgp,
        format!("instance = \"{inst}\"\ntask = \"l-a1\"\n[realtime]\npriority = 0\nlock_memory = false\n"),
    )
    .unwrap();
    let mut child = std::process::Command::new(daemon)
        .arg("--config")
        .arg(&cfgp)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let client = loop {
        if let Ok(c) = Client::connect(&inst)
            && c.command(
                &CommandRequest::new(CommandKind::Status),
                Duration::from_millis(500),
            )
            .is_ok()
        {
            break c;
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut r = CommandRequest::new(CommandKind::Reset);
    r.pose = start.to_array();
    client.command(&r, Duration::from_secs(5)).unwrap();
    let mut s = CommandRequest::new(CommandKind::StartEpisode);
    s.episode = 1;
    s.lockstep = 1;
    client.command(&s, Duration::from_secs(5)).unwrap();
    let mut results = Vec::new();
    for (mode, name) in [
        (WaitMode::Event, "event"),
        (WaitMode::BusyPoll, "busy-poll"),
    ] {
        let base = if mode == WaitMode::Event { 0 } else { steps };
        let t0 = Instant::now();
        for seq in 1..=steps {
            client
                .step(&goal(base + seq), mode, Duration::from_secs(5))
                .unwrap();
        }
        results.push((name, steps as f64 / t0.elapsed().as_secs_f64()));
    }
    let st = client
        .command(
            &CommandRequest::new(CommandKind::Status),
            Duration::from_secs(5),
        )
        .unwrap();
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    child.wait().unwrap();
    cleanup_dead_nodes();
    println!("\n### Lockstep throughput (simulator backend, task l-a1, 25 ticks per RL step)\n");
    println!("| path | RL steps/s | control ticks/s |");
    println!("| --- | --- | --- |");
    println!(
        "| in-process Controller::step_action | {inproc:.0} | {:.0} |",
        inproc * 25.0
    );
    for (name, r) in results {
        println!(
            "| through the daemon over iceoryx2, {name} | {r:.0} | {:.0} |",
            r * 25.0
        );
    }
    println!(
        "\n(daemon tick compute p50/p99/p99.9/max {:?} ns)",
        st.stats.compute_ns
    );
}

fn main() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
    let args: Vec<String> = std::env::args().collect();
    let what = args.get(1).map(String::as_str).unwrap_or("all");
    match what {
        "echo" => echo_server(&args[2], args.get(3).map(String::as_str) == Some("busy")),
        "instructions" => instructions(arg(&args, "--ticks", 100_000)),
        "tick" => bench_tick(arg(&args, "--ticks", 1_000_000)),
        "ipc" => bench_ipc(arg(&args, "--rounds", 20_000)),
        "lateness" => bench_lateness(arg(&args, "--seconds", 30)),
        "lockstep" => bench_lockstep(arg(&args, "--steps", 2000)),
        "all" => {
            bench_tick(arg(&args, "--ticks", 1_000_000));
            bench_ipc(arg(&args, "--rounds", 20_000));
            bench_lockstep(arg(&args, "--steps", 2000));
            bench_lateness(arg(&args, "--seconds", 30));
        }
        other => {
            eprintln!("unknown benchmark `{other}`: tick, ipc, lateness, lockstep or all");
            std::process::exit(2);
        }
    }
}
