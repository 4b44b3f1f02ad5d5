//! The real peer: ur_rtde 1.6.5 (PyPI, in the project's PyTorch venv) against the `ur-emulator`
//! binary, through `tests/python/test_ur_rtde.py`: RTDEReceiveInterface streams >= 480
//! packages/s with the right values, RTDEControlInterface servoL at 500 Hz for 2 s reaches the
//! target.
//!
//! ur_rtde hard-codes ports 29999/30003/30004, so each run binds the emulator to its own
//! loopback address 127.x.y.z (all of 127/8 is loopback on Linux), which keeps parallel runs
//! apart. Skipped (with a line saying so) when `$VIRTUAL_ENV/bin/python` cannot import ur_rtde.

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SEED: u64 = 7;

struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn python() -> Option<PathBuf> {
    let venv = std::env::var_os("VIRTUAL_ENV")?;
    let py = PathBuf::from(venv).join("bin/python");
    let ok = Command::new(&py)
        .args(["-c", "import rtde_receive, rtde_control"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    ok.then_some(py)
}

/// Starts the emulator on a fresh loopback address; returns it and the address.
fn start_emulator() -> (Killed, String) {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .subsec_nanos();
    for attempt in 0..8u32 {
        let x = (std::process::id()
            .wrapping_add(nanos)
            .wrapping_add(attempt * 7919))
            % 250_000;
        let host = format!(
            "127.{}.{}.{}",
            1 + x / 62_500 % 250,
            x / 250 % 250,
            1 + x % 250
        );
        let mut child = Command::new(env!("CARGO_BIN_EXE_ur-emulator"))
            .args([
                "--task",
                "l-a1",
                "--seed",
                &SEED.to_string(),
                "--bind",
                &host,
            ])
            .stdout(Stdio::piped())
            .spawn()
            .expect("start ur-emulator");
        let stdout = child.stdout.take().unwrap();
        let mut line = String::new();
        let read = BufReader::new(stdout).read_line(&mut line);
        if read.is_ok() && line.starts_with("ur-emulator listening") {
            return (Killed(child), host);
        }
        // Address in use (or the binary failed): try another one.
        let _ = child.kill();
        let _ = child.wait();
    }
    panic!("ur-emulator did not start on any of 8 loopback addresses");
}

#[test]
fn ur_rtde_receive_and_servo_l() {
    let Some(py) = python() else {
        println!(
            "SKIPPED emulator_ur_rtde: ur_rtde is not importable from $VIRTUAL_ENV/bin/python \
             (install with `$VIRTUAL_ENV/bin/pip install ur-rtde==1.6.5`)"
        );
        return;
    };
    let task = sim::load_task("l-a1").unwrap();
    let start = sim::Sim::new(&task, SEED)
        .unwrap()
        .sample_start_pose()
        .to_ur();
    let (_emulator, host) = start_emulator();
    let script = shared::workspace_root().join("sim/tests/python/test_ur_rtde.py");
    let pose_arg = start.map(|v| format!("{v:.17e}")).join(",");
    let mut child = Killed(
        Command::new(py)
            .arg(script)
            .arg(&host)
            .arg(pose_arg)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start python"),
    );
    let t0 = Instant::now();
    let status = loop {
        if let Some(status) = child.0.try_wait().unwrap() {
            break status;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "test_ur_rtde.py did not finish within 60 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let mut out = String::new();
    let mut err = String::new();
    use std::io::Read;
    if let Some(mut s) = child.0.stdout.take() {
        let _ = s.read_to_string(&mut out);
    }
    if let Some(mut s) = child.0.stderr.take() {
        let _ = s.read_to_string(&mut err);
    }
    println!("{out}");
    eprintln!("{err}");
    assert!(status.success(), "test_ur_rtde.py failed:\n{out}\n{err}");
    assert!(out.contains("OK"));
}
