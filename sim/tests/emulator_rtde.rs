//! The emulated UR3e controller against a Rust RTDE client (shared::rtde over TCP): handshake,
//! NOT_FOUND / IN_USE, the 500 Hz stream, servoing through registers with the project's servo
//! program, the watchdog, protective stop and unlock, malformed bytes.

mod emulator_client;

use emulator_client::{Client, Dashboard, upload_program, value_i32, value_u32, wait_until};
use shared::Pose;
use shared::rtde::{Message, Value};
use sim::emulator::{Emulator, EmulatorConfig};
use std::io::{Read, Write};
use std::time::{Duration, Instant};

const SEED: u64 = 7;
const SHIPPED_SERVO_PROGRAM: &str = include_str!("../../configs/urscript/insertion_servo.script");

/// The shipped program with the watchdog timeout an uploader would set: 0.3 s, so a loaded test
/// machine that preempts this process for 0.1 s does not trip it.
fn servo_program() -> String {
    let text = SHIPPED_SERVO_PROGRAM.replace(
        "global watchdog_timeout_s = 0.1",
        "global watchdog_timeout_s = 0.3",
    );
    assert_ne!(text, SHIPPED_SERVO_PROGRAM, "watchdog line not found");
    text
}

/// An emulator that holds the binary-wide lock while it runs: each emulator paces a 500 Hz
/// thread, and several at once on a 2-core machine starve each other's stream (the rate test
/// saw 474 packages/s with all tests in parallel).
struct Serial {
    emu: Emulator,
    _turn: std::sync::MutexGuard<'static, ()>,
}

impl std::ops::Deref for Serial {
    type Target = Emulator;
    fn deref(&self) -> &Emulator {
        &self.emu
    }
}

impl std::ops::DerefMut for Serial {
    fn deref_mut(&mut self) -> &mut Emulator {
        &mut self.emu
    }
}

static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn start() -> Serial {
    let turn = ONE_AT_A_TIME
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    Serial {
        emu: start_unserialised(),
        _turn: turn,
    }
}

fn start_unserialised() -> Emulator {
    let task = sim::load_task("l-a1").unwrap();
    let config = EmulatorConfig {
        rtde_port: 0,
        script_port: 0,
        dashboard_port: 0,
        seed: SEED,
        ..Default::default()
    };
    Emulator::start(&task, &config).unwrap()
}

fn pose_of(v: &Value) -> Pose {
    Pose::from_ur(v.as_vector6d().expect("VECTOR6D")).unwrap()
}

#[test]
fn handshake_not_found_and_in_use() {
    let emu = start();
    let mut a = Client::connect(emu.rtde_addr());
    a.handshake();
    a.send(&Message::RequestProtocolVersion { version: 3 });
    assert_eq!(
        a.recv_reply(),
        emulator_client::Reply::ProtocolVersion(false)
    );

    // Unknown output name: NOT_FOUND in its place, recipe refused.
    a.send(&Message::SetupOutputs {
        frequency: 500.0,
        variables: "timestamp,no_such_variable,",
    });
    assert_eq!(
        a.recv_reply(),
        emulator_client::Reply::SetupOutputs(0, "DOUBLE,NOT_FOUND".into())
    );
    let out = a.setup_outputs(
        "timestamp,actual_TCP_pose,robot_mode,safety_status_bits,",
        500.0,
    );
    assert_eq!(out.len(), 4);

    // Inputs numbered 1..N per connection; an output name or unknown name is NOT_FOUND.
    let r1 = a
        .setup_inputs("input_int_register_0,input_double_register_0,")
        .unwrap();
    let r2 = a
        .setup_inputs("input_int_register_0,input_double_register_1,")
        .unwrap();
    assert_eq!((r1.id, r2.id), (1, 2));
    assert_eq!(
        a.setup_inputs("actual_q,input_int_register_5,"),
        Err((0, "NOT_FOUND,INT32".into()))
    );

    // Another connection: the owned register is IN_USE; its own numbering starts at 1.
    let mut b = Client::connect(emu.rtde_addr());
    b.handshake();
    assert_eq!(
        b.setup_inputs("input_int_register_0,input_int_register_9,"),
        Err((0, "IN_USE,INT32".into()))
    );
    assert_eq!(b.setup_inputs("input_int_register_9,").unwrap().id, 1);

    // When the owner disconnects, its inputs are free again.
    drop(a);
    assert!(wait_until(Duration::from_secs(2), || b
        .setup_inputs("input_int_register_0,")
        .is_ok()));
}

#[test]
fn streams_at_500_hz_with_the_simulated_pose() {
    let emu = start();
    // The emulator's start pose is the simulator's first draw for this task and seed.
    let task = sim::load_task("l-a1").unwrap();
    let expected = sim::Sim::new(&task, SEED).unwrap().sample_start_pose();

    let mut c = Client::connect(emu.rtde_addr());
    c.handshake();
    let out = c.setup_outputs(
        "timestamp,actual_TCP_pose,actual_TCP_force,robot_mode,safety_mode,runtime_state,actual_q,payload,",
        500.0,
    );
    c.start();
    let first = c.recv_data(&out);
    let t0 = Instant::now();
    let mut count = 0usize;
    let mut last_ts = first[0].as_f64().unwrap();
    let mut steps_ok = 0usize;
    let mut last = first;
    while t0.elapsed() < Duration::from_millis(1500) {
        let v = c.recv_data(&out);
        let ts = v[0].as_f64().unwrap();
        if ((ts - last_ts) - 0.002).abs() < 1e-9 {
            steps_ok += 1;
        }
        last_ts = ts;
        count += 1;
        last = v;
    }
    let rate = count as f64 / t0.elapsed().as_secs_f64();
    eprintln!("stream rate {rate:.1} packages/s over {count} packages");
    assert!(rate >= 480.0, "stream rate {rate:.1}/s below 480");
    // Every package is one 2 ms tick (none skipped, none repeated) in all but rare overruns.
    assert!(
        steps_ok * 100 >= count * 99,
        "{steps_ok} of {count} ticks 2 ms apart"
    );
    let pose = pose_of(&last[1]);
    assert!(pose.distance(&expected) < 1e-9, "{pose:?} vs {expected:?}");
    assert!(pose.angle_to(&expected) < 1e-9);
    assert!(pose.distance(&emu.tcp_pose()) < 1e-9);
    assert_eq!(value_i32(&last[3]), 7, "robot mode running");
    assert_eq!(value_i32(&last[4]), 1, "safety mode normal");
    assert_eq!(value_u32(&last[5]), 1, "runtime state stopped");
    // A field the emulator does not model: the zero value of its type.
    assert_eq!(last[7], Value::Double(0.0));

    // Pause: the reply, then silence.
    c.send(&Message::Pause);
    assert_eq!(c.recv_reply(), emulator_client::Reply::Pause(true));
    assert_eq!(c.buffered(), 0, "data after the pause reply");
    c.stream
        .set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut byte = [0u8; 1];
    assert!(
        c.stream.read(&mut byte).is_err(),
        "data package while paused"
    );
}

/// Streams targets and watchdog kicks for `ticks` packages; returns the last output values.
fn servo(
    c: &mut Client,
    out: &shared::rtde::Recipe,
    inp: &shared::rtde::Recipe,
    target: &Pose,
    ticks: usize,
    kick0: i32,
) -> Vec<Value> {
    let ur = target.to_ur();
    let mut last = Vec::new();
    for i in 0..ticks {
        last = c.recv_data(out);
        let mut values = vec![Value::Int32(1), Value::Int32(kick0 + i as i32)];
        values.extend(ur.iter().map(|x| Value::Double(*x)));
        c.send_inputs(inp, &values);
    }
    last
}

const OUTPUTS: &str = "timestamp,actual_TCP_pose,actual_TCP_speed,runtime_state,output_int_register_0,safety_mode,safety_status_bits,";
const INPUTS: &str = "input_int_register_0,input_int_register_1,input_double_register_0,input_double_register_1,input_double_register_2,input_double_register_3,input_double_register_4,input_double_register_5,";

#[test]
fn servo_program_moves_the_tcp_and_its_watchdog_stops_it() {
    let emu = start();
    let mut c = Client::connect(emu.rtde_addr());
    c.handshake();
    let out = c.setup_outputs(OUTPUTS, 500.0);
    let inp = c.setup_inputs(INPUTS).unwrap();
    c.start();
    let start_pose = emu.tcp_pose();
    let target = Pose::new(
        start_pose.position + nalgebra::Vector3::new(0.0, 0.005, 0.02),
        start_pose.orientation,
    );
    upload_program(emu.script_addr(), &servo_program());
    let mut dash = Dashboard::connect(emu.dashboard_addr());
    let last = servo(&mut c, &out, &inp, &target, 500, 0);
    assert_eq!(value_u32(&last[3]), 2, "runtime state playing");
    assert_eq!(value_i32(&last[4]), 1, "program reports running");
    assert_eq!(dash.command("programState"), "PLAYING insertion_servo");
    let reached = pose_of(&last[1]);
    assert!(
        reached.distance(&target) < 1e-3,
        "TCP {reached:?} did not reach {target:?}"
    );
    // Stop changing the watchdog register: after 0.3 s (150 ticks) the program stops itself.
    let mut stopped = None;
    for i in 0..400 {
        let v = c.recv_data(&out);
        if value_u32(&v[3]) == 1 {
            stopped = Some((i, v));
            break;
        }
    }
    let (ticks, v) = stopped.expect("watchdog did not stop the program");
    // 150 ticks after the program last saw a change, plus the delivery latency of that kick.
    assert!((145..=200).contains(&ticks), "stopped after {ticks} ticks");
    assert_eq!(value_i32(&v[4]), 2, "stopped by the watchdog");
    assert_eq!(dash.command("programState"), "STOPPED insertion_servo");
}

#[test]
fn protective_stop_halts_motion_until_unlocked() {
    let emu = start();
    let mut c = Client::connect(emu.rtde_addr());
    c.handshake();
    let out = c.setup_outputs(OUTPUTS, 500.0);
    let inp = c.setup_inputs(INPUTS).unwrap();
    c.start();
    let start_pose = emu.tcp_pose();
    let target = Pose::new(
        start_pose.position + nalgebra::Vector3::new(0.0, 0.0, 0.1),
        start_pose.orientation,
    );
    let mut dash = Dashboard::connect(emu.dashboard_addr());
    assert_eq!(dash.command("safetystatus"), "Safetystatus: NORMAL");
    upload_program(emu.script_addr(), &servo_program());
    servo(&mut c, &out, &inp, &target, 40, 0);
    assert_eq!(
        dash.command("emulator protective stop"),
        "Protective stop triggered"
    );
    // Keep commanding: nothing moves.
    let last = servo(&mut c, &out, &inp, &target, 250, 40);
    assert_eq!(value_i32(&last[5]), 3, "safety mode protective stop");
    assert_eq!(
        value_u32(&last[6]) & (1 << 2),
        1 << 2,
        "protective stop bit"
    );
    assert_eq!(value_u32(&last[3]), 1, "program stopped");
    let speed = last[2].as_vector6d().unwrap();
    assert!(
        speed.iter().all(|v| v.abs() < 1e-6),
        "still moving: {speed:?}"
    );
    // At rest, it stays there however long the client keeps commanding (0.1 m takes the servo
    // over 0.4 s, so the stop came well before the target).
    let halted = pose_of(&last[1]);
    let later = servo(&mut c, &out, &inp, &target, 100, 290);
    assert!(
        pose_of(&later[1]).distance(&halted) < 1e-9,
        "moved while stopped"
    );
    assert!(
        halted.distance(&target) > 0.03,
        "reached the target despite the stop"
    );
    assert_eq!(
        dash.command("safetystatus"),
        "Safetystatus: PROTECTIVE_STOP"
    );
    // Programs do not start while stopped.
    upload_program(emu.script_addr(), &servo_program());
    let last = servo(&mut c, &out, &inp, &target, 50, 390);
    assert_eq!(value_u32(&last[3]), 1);

    assert_eq!(
        dash.command("unlock protective stop"),
        "Protective stop releasing"
    );
    assert_eq!(dash.command("close safety popup"), "closing safety popup");
    assert_eq!(dash.command("safetystatus"), "Safetystatus: NORMAL");
    upload_program(emu.script_addr(), &servo_program());
    let last = servo(&mut c, &out, &inp, &target, 500, 400);
    assert_eq!(value_i32(&last[5]), 1);
    assert_eq!(value_u32(&last[6]) & (1 << 2), 0);
    assert!(
        pose_of(&last[1]).distance(&target) < 1e-3,
        "no motion after unlock"
    );
}

#[test]
fn malformed_bytes_close_only_that_connection() {
    let emu = start();
    for bad in [
        vec![0u8, 5, b'X', 1, 2], // unknown package type
        vec![0u8, 4, b'V', 2],    // version request one byte short
        vec![0u8, 1, b'V'],       // size below the header
        vec![0u8, 5, b'U', 9, 0], // data for a recipe never set up
    ] {
        let mut s = std::net::TcpStream::connect(emu.rtde_addr()).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        s.write_all(&bad).unwrap();
        let mut buf = [0u8; 64];
        let n = s.read(&mut buf).unwrap_or(0);
        assert_eq!(n, 0, "connection not closed after {bad:?}");
    }
    let mut c = Client::connect(emu.rtde_addr());
    c.handshake();
    let out = c.setup_outputs("timestamp,", 125.0);
    c.start();
    let a = c.recv_data(&out)[0].as_f64().unwrap();
    let b = c.recv_data(&out)[0].as_f64().unwrap();
    assert!(
        ((b - a) - 0.008).abs() < 1e-9,
        "125 Hz is every 4th tick: {a} {b}"
    );
}

#[test]
fn dashboard_answers_like_the_controller() {
    let emu = start();
    let mut d = Dashboard::connect(emu.dashboard_addr());
    assert_eq!(d.command("robotmode"), "Robotmode: RUNNING");
    assert!(d.command("PolyscopeVersion").starts_with("URSoftware 5."));
    assert_eq!(d.command("is in remote control"), "true");
    assert_eq!(d.command("programState"), "STOPPED <unnamed>");
    assert_eq!(d.command("power off"), "Powering off");
    assert_eq!(d.command("robotmode"), "Robotmode: POWER_OFF");
    assert_eq!(d.command("power on"), "Powering on");
    assert_eq!(d.command("robotmode"), "Robotmode: IDLE");
    assert_eq!(d.command("brake release"), "Brake releasing");
    assert_eq!(d.command("robotmode"), "Robotmode: RUNNING");
    assert_eq!(d.command("close popup"), "closing popup");
    assert_eq!(d.command("stop"), "Failed to execute: stop");
    assert_eq!(d.command("bogus"), "could not understand: 'bogus'");
    assert_eq!(d.command("quit"), "Disconnected");
}

/// ur_rtde 1.6.5's register protocol, driven by hand as RTDEControlInterface does: command in
/// input_int_register_0, output_int_register_0 = 1 ready / 2 done, clear with command 0.
#[test]
fn ur_rtde_register_protocol() {
    let emu = start();
    let mut c = Client::connect(emu.rtde_addr());
    c.handshake();
    let out = c.setup_outputs(
        "timestamp,actual_TCP_pose,runtime_state,robot_status_bits,output_int_register_0,",
        500.0,
    );
    // ur_rtde's first input recipe layout: command, 8 doubles, one more int.
    let inp = c
        .setup_inputs("input_int_register_0,input_double_register_0,input_double_register_1,input_double_register_2,input_double_register_3,input_double_register_4,input_double_register_5,input_double_register_6,input_double_register_7,input_int_register_1,")
        .unwrap();
    c.start();
    let send = |c: &mut Client, cmd: i32, d: [f64; 8]| {
        let mut v = vec![Value::Int32(cmd)];
        v.extend(d.iter().map(|x| Value::Double(*x)));
        v.push(Value::Int32(0));
        c.send_inputs(&inp, &v);
    };
    // A stand-in for ur_rtde's script: recognised by its def name and banner.
    upload_program(
        emu.script_addr(),
        "def rtde_control():\n  global reg_offset_int = 0\n  textmsg(\"RTDE Control Script Loaded\")\nend\n",
    );
    let state = |c: &mut Client| {
        let v = c.recv_data(&out);
        (
            value_u32(&v[2]),
            value_u32(&v[3]),
            value_i32(&v[4]),
            pose_of(&v[1]),
        )
    };
    assert!(wait_until(Duration::from_secs(2), || {
        let (rt, bits, ready, _) = state(&mut c);
        rt == 2 && bits & 2 == 2 && ready == 1
    }));
    // zeroFt (8): not real-time: done (2) until cleared, then ready (1).
    send(&mut c, 8, [0.0; 8]);
    assert!(wait_until(Duration::from_secs(1), || state(&mut c).2 == 2));
    send(&mut c, 0, [0.0; 8]);
    assert!(wait_until(Duration::from_secs(1), || state(&mut c).2 == 1));
    // servoL (24) every cycle: stays ready, the TCP goes to the target.
    let start_pose = emu.tcp_pose();
    let target = Pose::new(
        start_pose.position + nalgebra::Vector3::new(0.01, 0.0, 0.015),
        start_pose.orientation,
    );
    let t = target.to_ur();
    let mut last = None;
    for _ in 0..500 {
        let s = state(&mut c);
        assert_eq!(s.2, 1, "real-time commands keep the script ready");
        last = Some(s.3);
        send(&mut c, 24, [t[0], t[1], t[2], t[3], t[4], t[5], 0.5, 0.5]);
    }
    let reached = last.unwrap();
    assert!(
        reached.distance(&target) < 1e-3,
        "servoL did not reach the target: {reached:?}"
    );
    // stopScript (255): the program ends.
    send(&mut c, 255, [0.0; 8]);
    assert!(wait_until(Duration::from_secs(1), || state(&mut c).0 == 1));
}

/// Random byte strings (seeded), each on its own connection and half-closed after writing:
/// every connection ends (the emulator closes it or answers and sees EOF) and the emulator
/// keeps streaming.
#[test]
fn random_bytes_never_take_the_emulator_down() {
    use rand::{Rng, SeedableRng};
    let emu = start();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for _ in 0..30 {
        let len = rng.random_range(1..200);
        let mut bytes: Vec<u8> = (0..len).map(|_| rng.random()).collect();
        // Half the cases start with a known type code so the payload decoders are exercised.
        if rng.random_bool(0.5) && bytes.len() >= 3 {
            bytes[0] = 0;
            bytes[1] = rng.random_range(3..(bytes.len() as u8).max(4));
            bytes[2] = *b"VvMUOISP".get(rng.random_range(0..8)).unwrap();
        }
        let mut s = std::net::TcpStream::connect(emu.rtde_addr()).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        s.write_all(&bytes).unwrap();
        let _ = s.shutdown(std::net::Shutdown::Write);
        let mut sink = Vec::new();
        // Ends with EOF (Ok) or a reset; a timeout would mean a hung connection.
        if let Err(e) = s.read_to_end(&mut sink) {
            assert_ne!(
                e.kind(),
                std::io::ErrorKind::WouldBlock,
                "hung on {bytes:?}"
            );
        }
    }
    let mut c = Client::connect(emu.rtde_addr());
    c.handshake();
    let out = c.setup_outputs("timestamp,", 500.0);
    c.start();
    c.recv_data(&out);
}
