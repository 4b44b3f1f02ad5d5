//! UR3e backend benchmarks on loopback against the in-process emulator:
//!
//! - latency from a data package's arrival (the blocking read returned and the package is
//!   decoded: the end of `wait_for_cycle`) to the matching command leaving (`write_command`
//!   returned: the input package is in the kernel), through the whole controller tick, during a
//!   real-time episode;
//! - the decode time of one output data package of the backend's recipe.
//!
//! (the workspace's dev profile is optimised)
//!
//! ```text
//! cargo run -p controller-rt --example ur3e_bench -- [--seconds 30]
//! ```

use controller_rt::Controller;
use controller_rt::robot::{Pacing, Robot, RobotError, RobotState};
use controller_rt::ur3e::Ur3eRobot;
use controller_rt::ur3e::rtde_client::OUTPUT_FIELDS;
use shared::Pose;
use shared::config::{ControllerConfig, Ur3eConfig};
use shared::messages::{Action, ReplyCode, SupervisorState};
use shared::rtde::{Direction, Message, PackageType, Recipe, decode, field_type, next_frame};
use sim::emulator::{Emulator, EmulatorConfig};
use std::time::Instant;

/// Wraps the backend and timestamps the arrival -> command interval of every tick.
struct Timed {
    inner: Ur3eRobot,
    arrived: Option<Instant>,
    samples_ns: Vec<u64>,
}

impl Robot for Timed {
    fn pacing(&self) -> Pacing {
        self.inner.pacing()
    }
    fn wait_for_cycle(&mut self) -> Result<(), RobotError> {
        let r = self.inner.wait_for_cycle();
        self.arrived = Some(Instant::now());
        r
    }
    fn read_state(&mut self) -> Result<RobotState, RobotError> {
        self.inner.read_state()
    }
    fn write_command(&mut self, target: &Pose) -> Result<(), RobotError> {
        let r = self.inner.write_command(target);
        if let Some(t) = self.arrived.take() {
            self.samples_ns.push(t.elapsed().as_nanos() as u64);
        }
        r
    }
    fn zero_sensor(&mut self) -> Result<(), RobotError> {
        self.inner.zero_sensor()
    }
    fn teleport(&mut self, pose: &Pose) -> Result<bool, RobotError> {
        self.inner.teleport(pose)
    }
}

fn pct(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i] as f64 / 1e3
}

fn main() -> anyhow::Result<()> {
    let mut seconds = 30.0;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--seconds" => {
                seconds = args
                    .next()
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| anyhow::anyhow!("--seconds needs a number"))?
            }
            other => anyhow::bail!("unknown argument `{other}` (use --seconds N)"),
        }
    }

    // Decode time of one package of the backend's output recipe.
    let fields: Vec<(&str, _)> = OUTPUT_FIELDS
        .split(',')
        .map(|n| (n, field_type(n).expect("known field")))
        .collect();
    let recipe = Recipe::new(1, &fields);
    let mut pkg = Vec::new();
    recipe.encode(&recipe.zero_values(), &mut pkg)?;
    let mut values = recipe.zero_values();
    let n = 1_000_000;
    let t = Instant::now();
    for _ in 0..n {
        let f = next_frame(std::hint::black_box(&pkg))?.expect("whole package");
        if let Message::DataPackage { recipe_id, payload } = decode(&f, Direction::FromController)?
        {
            recipe.decode_into(recipe_id, payload, &mut values)?;
        }
        std::hint::black_box(&values);
    }
    let decode_ns = t.elapsed().as_nanos() as f64 / n as f64;
    assert_eq!(
        next_frame(&pkg)?.map(|f| f.package),
        Some(PackageType::DataPackage)
    );

    // Loopback latency through the controller.
    let task = sim::load_task("l-a1")?;
    let emu = Emulator::start(
        &task,
        &EmulatorConfig {
            rtde_port: 0,
            script_port: 0,
            dashboard_port: 0,
            ..EmulatorConfig::default()
        },
    )?;
    let ur = Ur3eConfig {
        rtde_port: emu.rtde_addr().port(),
        script_port: emu.script_addr().port(),
        dashboard_port: emu.dashboard_addr().port(),
        // The in-process emulator catches up late ticks in a burst, so a stall of this loaded
        // host (2 vCPUs shared with builds) would look like a silent controller to the
        // program's 0.1 s default watchdog.
        watchdog_s: 0.5,
        ..Ur3eConfig::default()
    };
    let mut robot = Timed {
        inner: Ur3eRobot::connect(&ur)?,
        arrived: None,
        samples_ns: Vec::with_capacity((seconds * 600.0) as usize),
    };
    let mut c = Controller::new(&ControllerConfig::default());
    c.attach(&mut robot)?;
    let here = robot.read_state()?.pose;
    anyhow::ensure!(
        c.reset(&here, &mut robot)? == ReplyCode::Ok,
        "reset refused"
    );
    while c.state() != SupervisorState::Idle {
        c.tick(&mut robot)?;
    }
    anyhow::ensure!(c.start_episode(1, false) == ReplyCode::Ok, "start refused");
    robot.samples_ns.clear();
    let t0 = Instant::now();
    let mut seq = 0;
    while t0.elapsed().as_secs_f64() < seconds {
        seq += 1;
        let a = Action::hold(1, seq, here.to_array());
        let (_, applied) = c.step_action(&a, &mut robot)?;
        applied.map_err(|e| anyhow::anyhow!("action rejected: {e}"))?;
        anyhow::ensure!(
            c.state() == SupervisorState::Running,
            "the episode ended: {:?}",
            c.fault()
        );
    }
    let mut s = std::mem::take(&mut robot.samples_ns);
    s.sort_unstable();
    println!("| measurement | n | p50 | p99 | max | unit |");
    println!("| --- | --- | --- | --- | --- | --- |");
    println!(
        "| package arrival -> command sent (loopback, {seconds} s) | {} | {:.1} | {:.1} | {:.1} | us |",
        s.len(),
        pct(&s, 0.5),
        pct(&s, 0.99),
        pct(&s, 1.0)
    );
    println!(
        "| decode one output package ({} fields) | {n} | {decode_ns:.0} | | | ns |",
        fields.len()
    );
    Ok(())
}
