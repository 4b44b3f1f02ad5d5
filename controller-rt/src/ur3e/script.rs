//! The project's servo program (`configs/urscript/insertion_servo.script`) and its upload on the
//! script port (30003).

use shared::config::Ur3eConfig;
use std::io::Write;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::Duration;

/// The program text as shipped; the header line `# insertion-servo v1` identifies it.
pub const SERVO_PROGRAM_TEMPLATE: &str =
    include_str!("../../../configs/urscript/insertion_servo.script");

/// The servo program with the `global` parameter lines rewritten from `cfg`: `servo_lookahead`
/// (s), `servo_gain` and `watchdog_timeout_s` (s). `servo_time` stays at the 2 ms period.
pub fn servo_program(cfg: &Ur3eConfig) -> String {
    let mut out = String::with_capacity(SERVO_PROGRAM_TEMPLATE.len() + 64);
    for line in SERVO_PROGRAM_TEMPLATE.lines() {
        let trimmed = line.trim_start();
        let indent = &line[..line.len() - trimmed.len()];
        let replaced = [
            ("global servo_lookahead =", cfg.servo_lookahead_s),
            ("global servo_gain =", cfg.servo_gain),
            ("global watchdog_timeout_s =", cfg.watchdog_s),
        ]
        .iter()
        .find(|(prefix, _)| trimmed.starts_with(prefix))
        .map(|(prefix, v)| format!("{indent}{prefix} {v}"));
        match replaced {
            Some(l) => out.push_str(&l),
            None => out.push_str(line),
        }
        out.push('\n');
    }
    out
}

/// Resolves `host:port` to its first address.
pub fn resolve(host: &str, port: u16) -> std::io::Result<SocketAddr> {
    (host, port).to_socket_addrs()?.next().ok_or_else(|| {
        std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!("`{host}` resolves to no address"),
        )
    })
}

/// Sends `program` to the script port at `addr` (the controller runs it at once, replacing any
/// running program) and closes the connection.
pub fn upload(addr: SocketAddr, program: &str, timeout: Duration) -> std::io::Result<()> {
    let mut s = TcpStream::connect_timeout(&addr, timeout)?;
    s.set_nodelay(true)?;
    s.set_write_timeout(Some(timeout))?;
    s.write_all(program.as_bytes())?;
    s.flush()?;
    // Half-close so the controller sees the end of the program text.
    let _ = s.shutdown(std::net::Shutdown::Write);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globals_are_rewritten_from_the_config() {
        let cfg = Ur3eConfig {
            servo_lookahead_s: 0.05,
            servo_gain: 500.0,
            watchdog_s: 0.25,
            ..Ur3eConfig::default()
        };
        let p = servo_program(&cfg);
        assert!(p.starts_with("# insertion-servo v1"));
        assert!(p.contains("  global servo_lookahead = 0.05\n"));
        assert!(p.contains("  global servo_gain = 500\n"));
        assert!(p.contains("  global watchdog_timeout_s = 0.25\n"));
        assert!(p.contains("  global servo_time = 0.002\n"));
    }
}
