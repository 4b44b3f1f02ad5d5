//! An emulated UR3e controller backed by [`crate::Sim`] in real time: RTDE (port 30004), the
//! script port (30003) and the dashboard server (29999), on std threads and std::net.
//!
//! - A physics thread steps the simulator every 2 ms against absolute deadlines, runs the
//!   received program's register semantics ([`script`]) and encodes one output data package per
//!   started RTDE subscription and tick.
//! - Each RTDE connection has a reader thread (handshake, input packages) and a writer thread.
//! - A protective stop is triggered with the dashboard extension command
//!   `emulator protective stop` or [`Emulator::trigger_protective_stop`]; `unlock protective stop`
//!   clears it.
//!
//! Malformed input closes that connection with a logged error naming the package type and the
//! offset; it never stops the emulator. See `docs/ur-emulator.md`.

mod dashboard;
mod rtde;
pub mod script;
pub mod state;

use crate::Sim;
use anyhow::Context;
use shared::CONTROL_PERIOD_S;
use shared::config::TaskConfig;
use state::{Robot, robot_mode};
use std::io::Read;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// URControl version the emulator reports on RTDE (`v`): an e-Series controller, so ur_rtde
/// asks for 500 Hz and for `ft_raw_wrench`.
pub const URCONTROL_VERSION: (u32, u32, u32, u32) = (5, 11, 0, 108249);

/// Where the emulator listens.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    pub bind: std::net::IpAddr,
    /// 0 picks a free port (see [`Emulator::rtde_addr`] and friends).
    pub rtde_port: u16,
    pub script_port: u16,
    pub dashboard_port: u16,
    pub seed: u64,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            bind: std::net::Ipv4Addr::LOCALHOST.into(),
            rtde_port: shared::rtde::RTDE_PORT,
            script_port: 30003,
            dashboard_port: 29999,
            seed: 1,
        }
    }
}

/// State shared by every thread.
pub(crate) struct Shared {
    robot: Mutex<Robot>,
    stop: AtomicBool,
    next_connection: AtomicU64,
}

impl Shared {
    /// The robot state. A thread that panicked while holding the lock leaves consistent-enough
    /// data (plain values), so a poisoned lock is used anyway rather than taking the emulator down.
    fn robot(&self) -> MutexGuard<'_, Robot> {
        self.robot.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn connection_id(&self) -> u64 {
        self.next_connection.fetch_add(1, Ordering::Relaxed) + 1
    }
}

/// A running emulator; dropping it stops every thread.
pub struct Emulator {
    shared: Arc<Shared>,
    rtde_addr: SocketAddr,
    script_addr: SocketAddr,
    dashboard_addr: SocketAddr,
    threads: Vec<JoinHandle<()>>,
}

impl Emulator {
    /// Binds the three ports and starts the physics thread. The arm starts at rest at a start
    /// pose drawn from the task's start distribution (seeded), powered, brakes released
    /// (robot mode running), no program.
    pub fn start(task: &TaskConfig, config: &EmulatorConfig) -> anyhow::Result<Emulator> {
        let mut sim = Sim::new(task, config.seed)?;
        let start = sim.sample_start_pose();
        sim.reset(&start);
        let sensors = sim.sensors().clone();
        let robot = Robot {
            time_s: 0.0,
            tick: 0,
            command: sensors.pose,
            command_twist: [0.0; 6],
            sensors,
            robot_mode: robot_mode::RUNNING,
            protective_stop: false,
            emergency_stop: false,
            braking: false,
            program: None,
            last_program: "<unnamed>".into(),
            regs: Default::default(),
            other_inputs: Default::default(),
            input_owner: Default::default(),
            joints: state::JointMap {
                reference: sim.target_pose(),
            },
            zero_ft_requested: false,
            hand: None,
            subscribers: Vec::new(),
        };
        let shared = Arc::new(Shared {
            robot: Mutex::new(robot),
            stop: AtomicBool::new(false),
            next_connection: AtomicU64::new(0),
        });
        let bind = |port: u16, what: &str| {
            let addr = SocketAddr::new(config.bind, port);
            let l = TcpListener::bind(addr)
                .with_context(|| format!("binding the {what} port {addr}"))?;
            // Non-blocking accept so the listener threads notice shutdown.
            l.set_nonblocking(true)?;
            anyhow::Ok(l)
        };
        let rtde_l = bind(config.rtde_port, "RTDE")?;
        let script_l = bind(config.script_port, "script")?;
        let dash_l = bind(config.dashboard_port, "dashboard")?;
        let mut emulator = Emulator {
            rtde_addr: rtde_l.local_addr()?,
            script_addr: script_l.local_addr()?,
            dashboard_addr: dash_l.local_addr()?,
            shared: shared.clone(),
            threads: Vec::new(),
        };
        let s = shared.clone();
        emulator.threads.push(
            std::thread::Builder::new()
                .name("emu-physics".into())
                .spawn(move || physics_loop(sim, &s))?,
        );
        let s = shared.clone();
        emulator
            .threads
            .push(spawn_listener("emu-rtde", rtde_l, s, rtde::serve)?);
        let s = shared.clone();
        emulator
            .threads
            .push(spawn_listener("emu-script", script_l, s, serve_script)?);
        let s = shared;
        emulator.threads.push(spawn_listener(
            "emu-dashboard",
            dash_l,
            s,
            dashboard::serve,
        )?);
        Ok(emulator)
    }

    pub fn rtde_addr(&self) -> SocketAddr {
        self.rtde_addr
    }

    pub fn script_addr(&self) -> SocketAddr {
        self.script_addr
    }

    pub fn dashboard_addr(&self) -> SocketAddr {
        self.dashboard_addr
    }

    /// The protective-stop hook for tests (the dashboard's `emulator protective stop` does the
    /// same): motion halts, the program stops, safety mode 3 and bit 2 of `safety_status_bits`
    /// until `unlock protective stop`.
    pub fn trigger_protective_stop(&self) {
        self.shared
            .robot()
            .trigger_protective_stop("triggered by the test hook");
    }

    /// The emulated operator's hand: while a freedrive program (`freedrive_mode()`) runs, the
    /// TCP is pulled to `pose` through the servo model, as a person guiding the arm would;
    /// `None` lets go. Outside freedrive the hand has no effect.
    pub fn guide(&self, pose: Option<shared::Pose>) {
        self.shared.robot().hand = pose;
    }

    /// Whether a freedrive program is running.
    pub fn in_freedrive(&self) -> bool {
        matches!(
            self.shared.robot().program.as_ref().map(|p| &p.kind),
            Some(script::ProgramKind::Freedrive)
        )
    }

    /// The current measured TCP pose, base frame.
    pub fn tcp_pose(&self) -> shared::Pose {
        self.shared.robot().sensors.pose
    }

    /// Blocks until [`Emulator::shutdown`] is called from another thread or the process ends.
    pub fn wait(mut self) {
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }

    /// Stops every thread (connections are closed as their threads notice).
    pub fn shutdown(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        // Dropping the subscribers' senders ends the writer threads.
        self.shared.robot().subscribers.clear();
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.shutdown();
    }
}

fn spawn_listener(
    name: &str,
    listener: TcpListener,
    shared: Arc<Shared>,
    serve: fn(TcpStream, Arc<Shared>),
) -> std::io::Result<JoinHandle<()>> {
    let thread_name = name.to_owned();
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            while !shared.stop.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((stream, _)) => {
                        let s = shared.clone();
                        let _ = stream.set_nonblocking(false);
                        let _ = stream.set_nodelay(true);
                        let spawned = std::thread::Builder::new()
                            .name(format!("{thread_name}-conn"))
                            .spawn(move || serve(stream, s));
                        if let Err(e) = spawned {
                            eprintln!("ur-emulator: cannot start a connection thread: {e}");
                        }
                    }
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                        std::thread::sleep(Duration::from_millis(5))
                    }
                    Err(e) => {
                        eprintln!("ur-emulator: {thread_name}: accept failed: {e}");
                        std::thread::sleep(Duration::from_millis(50));
                    }
                }
            }
        })
}

/// One 2 ms tick per absolute deadline. Late ticks (a loaded machine preempting the thread) are
/// caught up at once, so the stream keeps 500 packages/s on average as the real controller
/// does; only after a stall of over 1 s (a suspended process) is the schedule reset.
fn physics_loop(mut sim: Sim, shared: &Shared) {
    let period = Duration::from_secs_f64(CONTROL_PERIOD_S);
    let mut deadline = Instant::now() + period;
    let mut scratch = Vec::with_capacity(1024);
    while !shared.stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if deadline > now {
            std::thread::sleep(deadline - now);
        } else if now - deadline > Duration::from_secs(1) {
            eprintln!(
                "ur-emulator: physics thread {:.1} ms late, skipping ticks",
                (now - deadline).as_secs_f64() * 1e3
            );
            deadline = now;
        }
        deadline += period;
        let mut robot = shared.robot();
        tick(&mut sim, &mut robot, &mut scratch);
    }
}

/// Advances the robot one tick: program, safety, simulator, output packages.
fn tick(sim: &mut Sim, robot: &mut Robot, scratch: &mut Vec<u8>) {
    use script::{Motion, Step};
    let previous = robot.command;
    if !robot.may_move() {
        if let Some(p) = robot.program.take() {
            robot.last_program = p.name;
        }
        robot.braking = true;
    } else if let Some(mut program) = robot.program.take() {
        match program.step(robot) {
            Step::Continue(motion) => {
                match motion {
                    Motion::Hold => {}
                    Motion::Target(p) => {
                        robot.command = p;
                        robot.braking = false;
                    }
                    Motion::Twist(v) => {
                        robot.command = robot.command.integrate_twist(&v, CONTROL_PERIOD_S);
                        robot.braking = false;
                    }
                    Motion::Brake => robot.braking = true,
                }
                robot.program = Some(program);
            }
            Step::Exit(reason) => {
                eprintln!("ur-emulator: program `{}` ended: {reason}", program.name);
                robot.last_program = program.name;
                robot.braking = true;
            }
        }
    }
    if robot.braking {
        // Target the measured pose: the servo decelerates at its limits and stays at rest.
        robot.command = robot.sensors.pose;
    }
    if robot.zero_ft_requested {
        sim.zero_sensor();
        robot.zero_ft_requested = false;
    }
    robot.sensors = sim.step(&robot.command).clone();
    let err = previous.error_to(&robot.command);
    robot.command_twist = std::array::from_fn(|i| err[i] / CONTROL_PERIOD_S);
    robot.tick += 1;
    robot.time_s = robot.tick as f64 * CONTROL_PERIOD_S;
    rtde::publish(robot, scratch);
}

/// Script port: accumulates text; each complete `def ...: ... end` program replaces the running
/// one (as on the real controller). Text left when the client closes is run as well.
fn serve_script(mut stream: TcpStream, shared: Arc<Shared>) {
    let peer = stream
        .peer_addr()
        .map_or_else(|_| "?".to_owned(), |a| a.to_string());
    let _ = stream.set_read_timeout(Some(Duration::from_millis(200)));
    let mut buf = Vec::new();
    let mut chunk = [0u8; 8192];
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            return;
        }
        let eof = match stream.read(&mut chunk) {
            Ok(0) => true,
            Ok(n) => {
                buf.extend_from_slice(&chunk[..n]);
                false
            }
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                false
            }
            Err(e) => {
                eprintln!("ur-emulator: script connection {peer}: {e}");
                return;
            }
        };
        loop {
            let text = match std::str::from_utf8(&buf) {
                Ok(t) => t,
                // An incomplete UTF-8 sequence at the end: wait for the rest.
                Err(e) if e.error_len().is_none() => {
                    match std::str::from_utf8(&buf[..e.valid_up_to()]) {
                        Ok(t) => t,
                        Err(_) => break,
                    }
                }
                Err(e) => {
                    eprintln!(
                        "ur-emulator: script connection {peer}: program text is not UTF-8 at byte {}, closing",
                        e.valid_up_to()
                    );
                    return;
                }
            };
            let len = match script::complete_program(text) {
                Some(len) => len,
                None if eof && !text.trim().is_empty() => text.len(),
                None => break,
            };
            run_program(&text[..len], &shared);
            buf.drain(..len);
            if eof {
                break;
            }
        }
        if eof {
            return;
        }
        if buf.len() > 1 << 20 {
            eprintln!(
                "ur-emulator: script connection {peer}: over 1 MiB without a complete program, closing"
            );
            return;
        }
    }
}

fn run_program(text: &str, shared: &Shared) {
    let mut robot = shared.robot();
    let program = script::Program::parse(text, &robot);
    eprintln!(
        "ur-emulator: program `{}` received ({} bytes)",
        program.name,
        text.len()
    );
    if !robot.may_move() {
        eprintln!("ur-emulator: robot cannot run programs now (not running or safety stop)");
        robot.last_program = program.name;
        return;
    }
    robot.program = Some(program);
}
