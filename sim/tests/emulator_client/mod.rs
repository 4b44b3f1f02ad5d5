//! A minimal RTDE client for the emulator tests, on `shared::rtde` over TCP.

#![allow(dead_code)]

use shared::rtde::{Direction, Message, Recipe, Value, decode, next_frame};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::{Duration, Instant};

pub struct Client {
    pub stream: TcpStream,
    buf: Vec<u8>,
}

/// An owned copy of a controller message (the decoded one borrows the buffer).
#[derive(Debug, Clone, PartialEq)]
pub enum Reply {
    ProtocolVersion(bool),
    Version(u32, u32, u32, u32),
    SetupOutputs(u8, String),
    SetupInputs(u8, String),
    Start(bool),
    Pause(bool),
    Data(u8, Vec<u8>),
    Text(String),
}

impl Client {
    pub fn connect(addr: SocketAddr) -> Client {
        let stream = TcpStream::connect(addr).expect("connect to the emulator");
        stream.set_nodelay(true).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_secs(3)))
            .unwrap();
        Client {
            stream,
            buf: Vec::new(),
        }
    }

    /// Bytes received but not yet returned as a package.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }

    pub fn send(&mut self, msg: &Message<'_>) {
        let mut out = Vec::new();
        msg.encode(&mut out).unwrap();
        self.stream.write_all(&out).unwrap();
    }

    /// The next package from the controller (panics on timeout or a malformed package).
    pub fn recv(&mut self) -> Reply {
        loop {
            if let Some(frame) = next_frame(&self.buf).expect("well-formed package") {
                let len = frame.len;
                let reply = match decode(&frame, Direction::FromController).expect("decodes") {
                    Message::ProtocolVersionReply { accepted } => Reply::ProtocolVersion(accepted),
                    Message::UrControlVersion {
                        major,
                        minor,
                        bugfix,
                        build,
                    } => Reply::Version(major, minor, bugfix, build),
                    Message::SetupOutputsReply { recipe_id, types } => {
                        Reply::SetupOutputs(recipe_id, types.to_owned())
                    }
                    Message::SetupInputsReply { recipe_id, types } => {
                        Reply::SetupInputs(recipe_id, types.to_owned())
                    }
                    Message::StartReply { accepted } => Reply::Start(accepted),
                    Message::PauseReply { accepted } => Reply::Pause(accepted),
                    Message::DataPackage { recipe_id, payload } => {
                        Reply::Data(recipe_id, payload.to_vec())
                    }
                    Message::TextMessage { message, .. } => Reply::Text(message.to_owned()),
                    other => panic!("unexpected controller message {other:?}"),
                };
                self.buf.drain(..len);
                return reply;
            }
            let mut chunk = [0u8; 4096];
            let n = self
                .stream
                .read(&mut chunk)
                .expect("read from the emulator");
            assert!(n > 0, "emulator closed the connection");
            self.buf.extend_from_slice(&chunk[..n]);
        }
    }

    /// The next reply that is not a data package.
    pub fn recv_reply(&mut self) -> Reply {
        loop {
            match self.recv() {
                Reply::Data(..) => continue,
                r => return r,
            }
        }
    }

    pub fn handshake(&mut self) {
        self.send(&Message::RequestProtocolVersion { version: 2 });
        assert_eq!(self.recv_reply(), Reply::ProtocolVersion(true));
        self.send(&Message::GetUrControlVersion);
        match self.recv_reply() {
            Reply::Version(5, ..) => {}
            r => panic!("unexpected version reply {r:?}"),
        }
    }

    /// Sets up outputs (the names as ur_rtde sends them, trailing comma) and returns the recipe.
    pub fn setup_outputs(&mut self, names: &str, frequency: f64) -> Recipe {
        self.send(&Message::SetupOutputs {
            frequency,
            variables: names,
        });
        match self.recv_reply() {
            Reply::SetupOutputs(id, types) => {
                assert_ne!(id, 0, "output setup refused: {types}");
                Recipe::from_setup_reply(shared::rtde::PackageType::SetupOutputs, id, names, &types)
                    .expect("valid output recipe")
            }
            r => panic!("unexpected reply {r:?}"),
        }
    }

    pub fn setup_inputs(&mut self, names: &str) -> Result<Recipe, (u8, String)> {
        self.send(&Message::SetupInputs { variables: names });
        match self.recv_reply() {
            Reply::SetupInputs(id, types) if id != 0 => Ok(Recipe::from_setup_reply(
                shared::rtde::PackageType::SetupInputs,
                id,
                names,
                &types,
            )
            .expect("valid input recipe")),
            Reply::SetupInputs(id, types) => Err((id, types)),
            r => panic!("unexpected reply {r:?}"),
        }
    }

    pub fn start(&mut self) {
        self.send(&Message::Start);
        assert_eq!(self.recv_reply(), Reply::Start(true));
    }

    pub fn send_inputs(&mut self, recipe: &Recipe, values: &[Value]) {
        let mut out = Vec::new();
        recipe.encode(values, &mut out).unwrap();
        self.stream.write_all(&out).unwrap();
    }

    /// The next data package of `recipe`, decoded.
    pub fn recv_data(&mut self, recipe: &Recipe) -> Vec<Value> {
        loop {
            if let Reply::Data(id, payload) = self.recv() {
                let mut values = recipe.zero_values();
                recipe.decode_into(id, &payload, &mut values).unwrap();
                return values;
            }
        }
    }
}

/// Reads the dashboard greeting, then sends `command` and returns the reply line.
pub struct Dashboard {
    stream: TcpStream,
    buf: Vec<u8>,
}

impl Dashboard {
    pub fn connect(addr: SocketAddr) -> Dashboard {
        let stream = TcpStream::connect(addr).expect("connect to the dashboard");
        stream
            .set_read_timeout(Some(Duration::from_secs(3)))
            .unwrap();
        let mut d = Dashboard {
            stream,
            buf: Vec::new(),
        };
        let greeting = d.line();
        assert_eq!(greeting, "Connected: Universal Robots Dashboard Server");
        d
    }

    fn line(&mut self) -> String {
        loop {
            if let Some(i) = self.buf.iter().position(|b| *b == b'\n') {
                let line = String::from_utf8(self.buf[..i].to_vec()).unwrap();
                self.buf.drain(..=i);
                return line;
            }
            let mut chunk = [0u8; 1024];
            let n = self.stream.read(&mut chunk).unwrap();
            assert!(n > 0, "dashboard closed");
            self.buf.extend_from_slice(&chunk[..n]);
        }
    }

    pub fn command(&mut self, cmd: &str) -> String {
        self.stream
            .write_all(format!("{cmd}\n").as_bytes())
            .unwrap();
        self.line()
    }
}

/// Sends a program on the script port and closes the connection (as a one-shot upload).
pub fn upload_program(addr: SocketAddr, text: &str) {
    let mut s = TcpStream::connect(addr).expect("connect to the script port");
    s.write_all(text.as_bytes()).unwrap();
}

pub fn value_i32(v: &Value) -> i32 {
    match v {
        Value::Int32(x) => *x,
        other => panic!("not an INT32: {other:?}"),
    }
}

pub fn value_u32(v: &Value) -> u32 {
    match v {
        Value::Uint32(x) => *x,
        other => panic!("not a UINT32: {other:?}"),
    }
}

pub fn wait_until(timeout: Duration, mut f: impl FnMut() -> bool) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < timeout {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}
