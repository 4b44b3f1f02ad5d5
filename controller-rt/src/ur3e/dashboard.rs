//! The dashboard server client (port 29999): one text command per line, one reply line each.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// A connection to the dashboard server.
pub struct Dashboard {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    /// The greeting line (`Connected: Universal Robots Dashboard Server`).
    pub greeting: String,
}

impl Dashboard {
    /// Connects and reads the greeting; `timeout` bounds the connect and every reply.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> std::io::Result<Dashboard> {
        let s = TcpStream::connect_timeout(&addr, timeout)?;
        s.set_nodelay(true)?;
        s.set_read_timeout(Some(timeout))?;
        s.set_write_timeout(Some(timeout))?;
        let writer = s.try_clone()?;
        let mut d = Dashboard {
            reader: BufReader::new(s),
            writer,
            greeting: String::new(),
        };
        d.greeting = d.read_line()?;
        Ok(d)
    }

    fn read_line(&mut self) -> std::io::Result<String> {
        let mut line = String::new();
        if self.reader.read_line(&mut line)? == 0 {
            return Err(std::io::Error::new(
                std::io::ErrorKind::UnexpectedEof,
                "dashboard server closed the connection",
            ));
        }
        Ok(line.trim_end().to_owned())
    }

    /// Sends one command and returns its reply line.
    pub fn command(&mut self, command: &str) -> std::io::Result<String> {
        self.writer.write_all(command.as_bytes())?;
        self.writer.write_all(b"\n")?;
        self.read_line()
    }

    pub fn power_on(&mut self) -> std::io::Result<String> {
        self.command("power on")
    }
    pub fn brake_release(&mut self) -> std::io::Result<String> {
        self.command("brake release")
    }
    pub fn unlock_protective_stop(&mut self) -> std::io::Result<String> {
        self.command("unlock protective stop")
    }
    pub fn close_popup(&mut self) -> std::io::Result<String> {
        self.command("close popup")
    }
    pub fn close_safety_popup(&mut self) -> std::io::Result<String> {
        self.command("close safety popup")
    }
    pub fn program_state(&mut self) -> std::io::Result<String> {
        self.command("programState")
    }
    pub fn robot_mode(&mut self) -> std::io::Result<String> {
        self.command("robotmode")
    }
    pub fn safety_status(&mut self) -> std::io::Result<String> {
        self.command("safetystatus")
    }
}
