//! The dashboard server (port 29999): one command per line, one reply line each, with the real
//! controller's reply strings (PolyScope 5.11).
//!
//! Extension (not on a real controller): `emulator protective stop` triggers a protective stop,
//! replying `Protective stop triggered`.

use super::Shared;
use super::state::robot_mode;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// The PolyScope version string `PolyscopeVersion` answers.
pub const POLYSCOPE_VERSION: &str = "URSoftware 5.11.0.108249 (Mar 22 2022)";
/// The serial number `get serial number` answers.
pub const SERIAL_NUMBER: &str = "20235500001";

pub(super) fn serve(stream: TcpStream, shared: Arc<Shared>) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(200)));
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    if writer
        .write_all(b"Connected: Universal Robots Dashboard Server\n")
        .is_err()
    {
        return;
    }
    let mut reader = BufReader::new(stream);
    let mut line = Vec::new();
    loop {
        if shared.stop.load(Ordering::Relaxed) {
            return;
        }
        let read = reader.read_until(b'\n', &mut line);
        // Bytes read before a timeout stay in `line`; a client that never sends a newline
        // must not grow it without bound.
        if line.len() > 4096 {
            eprintln!("ur-emulator: dashboard command over 4096 bytes, closing");
            return;
        }
        match read {
            Ok(0) => return,
            Ok(_) if !line.ends_with(b"\n") => continue,
            Ok(_) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue;
            }
            Err(_) => return,
        }
        let command = String::from_utf8_lossy(&line).trim().to_owned();
        line.clear();
        let (reply, quit) = answer(&command, &shared);
        if writer.write_all(format!("{reply}\n").as_bytes()).is_err() || quit {
            return;
        }
    }
}

/// The reply to one dashboard command, and whether the connection closes after it.
fn answer(command: &str, shared: &Shared) -> (String, bool) {
    let mut robot = shared.robot();
    let lower = command.to_ascii_lowercase();
    let reply = match lower.as_str() {
        "power on" => {
            if robot.robot_mode == robot_mode::POWER_OFF {
                robot.robot_mode = robot_mode::IDLE;
            }
            "Powering on".to_owned()
        }
        "power off" => {
            robot.robot_mode = robot_mode::POWER_OFF;
            if let Some(p) = robot.program.take() {
                robot.last_program = p.name;
            }
            "Powering off".to_owned()
        }
        "brake release" => {
            if robot.robot_mode != robot_mode::POWER_OFF {
                robot.robot_mode = robot_mode::RUNNING;
            }
            "Brake releasing".to_owned()
        }
        "unlock protective stop" => {
            if robot.protective_stop {
                robot.protective_stop = false;
                eprintln!("ur-emulator: protective stop unlocked");
            }
            "Protective stop releasing".to_owned()
        }
        "emulator protective stop" => {
            robot.trigger_protective_stop("dashboard `emulator protective stop`");
            "Protective stop triggered".to_owned()
        }
        "close popup" => "closing popup".to_owned(),
        "close safety popup" => "closing safety popup".to_owned(),
        "programstate" => {
            let state = if robot.program.is_some() {
                "PLAYING"
            } else {
                "STOPPED"
            };
            let name = robot
                .program
                .as_ref()
                .map_or(robot.last_program.as_str(), |p| p.name.as_str());
            format!("{state} {name}")
        }
        "running" => format!("Program running: {}", robot.program.is_some()),
        "robotmode" => format!(
            "Robotmode: {}",
            match robot.robot_mode {
                robot_mode::POWER_OFF => "POWER_OFF",
                robot_mode::IDLE => "IDLE",
                robot_mode::RUNNING => "RUNNING",
                _ => "NO_CONTROLLER",
            }
        ),
        "safetystatus" | "safetymode" => {
            let name = if robot.emergency_stop {
                "ROBOT_EMERGENCY_STOP"
            } else if robot.protective_stop {
                "PROTECTIVE_STOP"
            } else {
                "NORMAL"
            };
            if lower == "safetystatus" {
                format!("Safetystatus: {name}")
            } else {
                format!("Safetymode: {name}")
            }
        }
        "polyscopeversion" => POLYSCOPE_VERSION.to_owned(),
        "get serial number" => SERIAL_NUMBER.to_owned(),
        "get robot model" => "UR3".to_owned(),
        "is in remote control" => "true".to_owned(),
        "play" => {
            // Only the program received last on the script port could be replayed; the
            // emulator has no stored programs.
            if robot.program.is_some() {
                "Starting program".to_owned()
            } else {
                "Failed to execute: play".to_owned()
            }
        }
        "stop" => match robot.program.take() {
            Some(p) => {
                robot.last_program = p.name;
                robot.braking = true;
                "Stopped".to_owned()
            }
            None => "Failed to execute: stop".to_owned(),
        },
        "pause" => "Failed to execute: pause".to_owned(),
        "get loaded program" => "No program loaded".to_owned(),
        "quit" => return ("Disconnected".to_owned(), true),
        _ if lower.starts_with("popup ") => "showing popup".to_owned(),
        _ => format!("could not understand: '{command}'"),
    };
    (reply, false)
}
