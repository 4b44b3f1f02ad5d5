//! The RTDE client (protocol v2) over the shared codec in `shared::rtde`.
//!
//! Handshake: request protocol version 2, get the URControl version, set up the output recipe
//! ([`OUTPUT_FIELDS`] at 500 Hz) and the input recipe ([`INPUT_FIELDS`]), start. Afterwards every
//! data package is decoded into preallocated values and then into [`UrState`]; nothing is
//! allocated per package (text messages, which are rare, are logged).

use shared::rtde::{
    Direction, Frame, Message, PROTOCOL_VERSION, PackageType, Recipe, RtdeError, Value, decode,
    next_frame,
};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// The output recipe, in this order.
pub const OUTPUT_FIELDS: &str = "timestamp,actual_TCP_pose,actual_TCP_speed,actual_TCP_force,\
ft_raw_wrench,robot_mode,safety_mode,safety_status_bits,runtime_state,output_int_register_0,\
output_int_register_1";
/// The input recipe: target pose, mode, watchdog counter.
pub const INPUT_FIELDS: &str = "input_double_register_0,input_double_register_1,\
input_double_register_2,input_double_register_3,input_double_register_4,\
input_double_register_5,input_int_register_0,input_int_register_1";
/// Output frequency asked for, Hz (the UR3e's control rate).
pub const FREQUENCY_HZ: f64 = 500.0;

/// `safety_status_bits` bit 2: protective stop.
pub const SAFETY_BIT_PROTECTIVE_STOP: u32 = 1 << 2;
/// `safety_status_bits` bit 7: emergency stopped.
pub const SAFETY_BIT_EMERGENCY_STOP: u32 = 1 << 7;
/// `runtime_state` of a running program.
pub const RUNTIME_PLAYING: u32 = 2;

/// The latest decoded data package (base frame, SI units; poses as UR rotation-vector poses).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UrState {
    /// Controller time since its start, s.
    pub timestamp: f64,
    /// `actual_TCP_pose` [x, y, z, rx, ry, rz] (m, rad rotation vector).
    pub tcp_pose: [f64; 6],
    /// `actual_TCP_speed` (m/s, rad/s).
    pub tcp_speed: [f64; 6],
    /// `actual_TCP_force`, as the controller reports it (N, Nm).
    pub tcp_force: [f64; 6],
    /// `ft_raw_wrench`, unzeroed (N, Nm).
    pub ft_raw: [f64; 6],
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub safety_status_bits: u32,
    pub runtime_state: u32,
    pub output_int: [i32; 2],
    /// Data packages decoded on this connection.
    pub packages: u64,
}

/// Why an RTDE call failed.
#[derive(Debug, thiserror::Error)]
pub enum RtdeClientError {
    #[error("RTDE connection lost: {0}")]
    Lost(String),
    #[error("RTDE protocol error: {0}")]
    Protocol(String),
    /// Only while draining without blocking: nothing more to read.
    #[error("no RTDE package available")]
    NoData,
}

impl From<RtdeError> for RtdeClientError {
    fn from(e: RtdeError) -> Self {
        RtdeClientError::Protocol(e.to_string())
    }
}

fn lost_io(what: &str, e: std::io::Error) -> RtdeClientError {
    RtdeClientError::Lost(format!("{what}: {e}"))
}

/// Output field indices in the recipe.
#[derive(Debug, Clone, Copy)]
struct Indices {
    timestamp: usize,
    pose: usize,
    speed: usize,
    force: usize,
    raw: usize,
    robot_mode: usize,
    safety_mode: usize,
    bits: usize,
    runtime: usize,
    out0: usize,
    out1: usize,
}

/// A connected, started RTDE session.
pub struct RtdeClient {
    stream: TcpStream,
    buf: Vec<u8>,
    start: usize,
    end: usize,
    output: Recipe,
    input: Recipe,
    values: Vec<Value>,
    inputs: Vec<Value>,
    scratch: Vec<u8>,
    idx: Indices,
    /// Set while [`Self::drain_backlog`] reads without blocking.
    nonblocking: bool,
    /// [`Self::next_state`] skips to the latest buffered package (the controller) or returns
    /// every package in turn (a recorder).
    keep_latest: bool,
    /// URControl version (major, minor, bugfix, build).
    pub version: (u32, u32, u32, u32),
    /// The latest data package.
    pub state: UrState,
}

impl RtdeClient {
    /// Connects to `addr` and runs the whole handshake; `timeout` bounds the connect, every
    /// reply and, afterwards, the wait for each data package.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<RtdeClient, RtdeClientError> {
        Self::connect_with(addr, timeout, true)
    }

    /// Like [`Self::connect`] but registers no input recipe (a recorder, which must not take
    /// the registers from a controller that owns them), and decodes every package instead of
    /// skipping to the latest.
    pub fn connect_receive_only(
        addr: SocketAddr,
        timeout: Duration,
    ) -> Result<RtdeClient, RtdeClientError> {
        let mut c = Self::connect_with(addr, timeout, false)?;
        c.keep_latest = false;
        Ok(c)
    }

    fn connect_with(
        addr: SocketAddr,
        timeout: Duration,
        with_inputs: bool,
    ) -> Result<RtdeClient, RtdeClientError> {
        let stream = TcpStream::connect_timeout(&addr, timeout)
            .map_err(|e| lost_io(&format!("connecting to {addr}"), e))?;
        stream
            .set_nodelay(true)
            .and_then(|_| stream.set_read_timeout(Some(timeout)))
            .and_then(|_| stream.set_write_timeout(Some(timeout)))
            .map_err(|e| lost_io("configuring the socket", e))?;
        let mut c = RtdeClient {
            stream,
            buf: vec![0; 1 << 16],
            start: 0,
            end: 0,
            output: Recipe::new(0, &[]),
            input: Recipe::new(0, &[]),
            values: Vec::new(),
            inputs: Vec::new(),
            scratch: Vec::with_capacity(256),
            nonblocking: false,
            keep_latest: true,
            idx: Indices {
                timestamp: 0,
                pose: 0,
                speed: 0,
                force: 0,
                raw: 0,
                robot_mode: 0,
                safety_mode: 0,
                bits: 0,
                runtime: 0,
                out0: 0,
                out1: 0,
            },
            version: (0, 0, 0, 0),
            state: UrState::default(),
        };
        c.handshake(with_inputs)?;
        Ok(c)
    }

    fn send(&mut self, m: &Message<'_>) -> Result<(), RtdeClientError> {
        self.scratch.clear();
        m.encode(&mut self.scratch)?;
        self.stream
            .write_all(&self.scratch)
            .map_err(|e| lost_io("sending", e))
    }

    /// Reads bytes until a whole package is buffered; returns its (type, start, len).
    fn next_raw(&mut self) -> Result<(PackageType, usize, usize), RtdeClientError> {
        loop {
            if let Some(f) = next_frame(&self.buf[self.start..self.end])? {
                let at = self.start;
                self.start += f.len;
                if self.start == self.end {
                    self.start = 0;
                    self.end = 0;
                    // The package bytes stay in place until the next read.
                }
                return Ok((f.package, at, f.len));
            }
            if self.start > 0 {
                self.buf.copy_within(self.start..self.end, 0);
                self.end -= self.start;
                self.start = 0;
            }
            if self.end == self.buf.len() {
                return Err(RtdeClientError::Protocol(
                    "package larger than the receive buffer".into(),
                ));
            }
            match self.stream.read(&mut self.buf[self.end..]) {
                Ok(0) => {
                    return Err(RtdeClientError::Lost(
                        "the controller closed the connection".into(),
                    ));
                }
                Ok(n) => self.end += n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) if self.nonblocking && e.kind() == std::io::ErrorKind::WouldBlock => {
                    return Err(RtdeClientError::NoData);
                }
                Err(e) => return Err(lost_io("waiting for a package", e)),
            }
        }
    }

    /// The bytes of a package returned by [`Self::next_raw`]: valid until the next read. When
    /// the buffer was emptied the package starts at `at` still (no read happened since).
    fn frame_at(&self, at: usize, len: usize) -> Result<Frame<'_>, RtdeClientError> {
        next_frame(&self.buf[at..at + len])?
            .ok_or_else(|| RtdeClientError::Protocol("frame vanished".into()))
    }

    /// The next reply of type `want` during the handshake (text messages are logged, stray data
    /// packages skipped).
    fn reply(&mut self, want: PackageType) -> Result<Vec<u8>, RtdeClientError> {
        loop {
            let (ty, at, len) = self.next_raw()?;
            if ty == want {
                return Ok(self.buf[at..at + len].to_vec());
            }
            if ty == PackageType::TextMessage {
                self.log_text(at, len);
            }
        }
    }

    fn log_text(&self, at: usize, len: usize) {
        if let Ok(f) = self.frame_at(at, len)
            && let Ok(Message::TextMessage {
                message,
                source,
                level,
            }) = decode(&f, Direction::FromController)
        {
            eprintln!("controller-rt: ur3e: message from {source} (level {level}): {message}");
        }
    }

    fn handshake(&mut self, with_inputs: bool) -> Result<(), RtdeClientError> {
        self.send(&Message::RequestProtocolVersion {
            version: PROTOCOL_VERSION,
        })?;
        let b = self.reply(PackageType::RequestProtocolVersion)?;
        match decode(&frame(&b)?, Direction::FromController)? {
            Message::ProtocolVersionReply { accepted: true } => {}
            m => {
                return Err(RtdeClientError::Protocol(format!(
                    "protocol version {PROTOCOL_VERSION} refused ({m:?})"
                )));
            }
        }
        self.send(&Message::GetUrControlVersion)?;
        let b = self.reply(PackageType::GetUrControlVersion)?;
        if let Message::UrControlVersion {
            major,
            minor,
            bugfix,
            build,
        } = decode(&frame(&b)?, Direction::FromController)?
        {
            self.version = (major, minor, bugfix, build);
        }
        self.send(&Message::SetupOutputs {
            frequency: FREQUENCY_HZ,
            variables: OUTPUT_FIELDS,
        })?;
        let b = self.reply(PackageType::SetupOutputs)?;
        self.output = match decode(&frame(&b)?, Direction::FromController)? {
            Message::SetupOutputsReply { recipe_id, types } => Recipe::from_setup_reply(
                PackageType::SetupOutputs,
                recipe_id,
                OUTPUT_FIELDS,
                types,
            )?,
            m => return Err(RtdeClientError::Protocol(format!("unexpected {m:?}"))),
        };
        if with_inputs {
            self.send(&Message::SetupInputs {
                variables: INPUT_FIELDS,
            })?;
            let b = self.reply(PackageType::SetupInputs)?;
            self.input = match decode(&frame(&b)?, Direction::FromController)? {
                Message::SetupInputsReply { recipe_id, types } => Recipe::from_setup_reply(
                    PackageType::SetupInputs,
                    recipe_id,
                    INPUT_FIELDS,
                    types,
                )?,
                m => return Err(RtdeClientError::Protocol(format!("unexpected {m:?}"))),
            };
        }
        let find = |name: &str| {
            self.output
                .index_of(name)
                .ok_or_else(|| RtdeClientError::Protocol(format!("output recipe lacks `{name}`")))
        };
        self.idx = Indices {
            timestamp: find("timestamp")?,
            pose: find("actual_TCP_pose")?,
            speed: find("actual_TCP_speed")?,
            force: find("actual_TCP_force")?,
            raw: find("ft_raw_wrench")?,
            robot_mode: find("robot_mode")?,
            safety_mode: find("safety_mode")?,
            bits: find("safety_status_bits")?,
            runtime: find("runtime_state")?,
            out0: find("output_int_register_0")?,
            out1: find("output_int_register_1")?,
        };
        self.values = self.output.zero_values();
        self.inputs = self.input.zero_values();
        self.send(&Message::Start)?;
        let b = self.reply(PackageType::Start)?;
        match decode(&frame(&b)?, Direction::FromController)? {
            Message::StartReply { accepted: true } => Ok(()),
            m => Err(RtdeClientError::Protocol(format!("start refused ({m:?})"))),
        }
    }

    /// Sets how long [`Self::next_state`] waits for a package before the connection counts as
    /// lost.
    pub fn set_package_timeout(&mut self, timeout: Duration) -> Result<(), RtdeClientError> {
        self.stream
            .set_read_timeout(Some(timeout))
            .map_err(|e| lost_io("configuring the socket", e))
    }

    /// Blocks until the next data package and decodes it into [`Self::state`] (no allocation).
    pub fn next_state(&mut self) -> Result<&UrState, RtdeClientError> {
        loop {
            let (ty, at, len) = self.next_raw()?;
            match ty {
                PackageType::DataPackage => break self.decode_data(at, len)?,
                PackageType::TextMessage => self.log_text(at, len),
                _ => {}
            }
        }
        // Packages already buffered behind this one are newer: the loop acts on the latest.
        while self.keep_latest && self.start < self.end {
            match next_frame(&self.buf[self.start..self.end])? {
                Some(_) => {
                    let (ty, at, len) = self.next_raw()?;
                    match ty {
                        PackageType::DataPackage => self.decode_data(at, len)?,
                        PackageType::TextMessage => self.log_text(at, len),
                        _ => {}
                    }
                }
                None => break,
            }
        }
        Ok(&self.state)
    }

    /// Reads everything the socket holds without blocking and keeps the latest package (after a
    /// pause in reading, e.g. between episodes, the kernel buffer holds stale packages).
    pub fn drain_backlog(&mut self) -> Result<(), RtdeClientError> {
        self.stream
            .set_nonblocking(true)
            .map_err(|e| lost_io("configuring the socket", e))?;
        self.nonblocking = true;
        let r = loop {
            match self.next_state() {
                Ok(_) => {}
                Err(RtdeClientError::NoData) => break Ok(()),
                Err(e) => break Err(e),
            }
        };
        self.nonblocking = false;
        self.stream
            .set_nonblocking(false)
            .map_err(|e| lost_io("configuring the socket", e))?;
        r
    }

    fn decode_data(&mut self, at: usize, len: usize) -> Result<(), RtdeClientError> {
        let bytes = &self.buf[at..at + len];
        let f =
            next_frame(bytes)?.ok_or_else(|| RtdeClientError::Protocol("frame vanished".into()))?;
        let Message::DataPackage { recipe_id, payload } = decode(&f, Direction::FromController)?
        else {
            return Ok(());
        };
        self.output
            .decode_into(recipe_id, payload, &mut self.values)?;
        let v = &self.values;
        let i = self.idx;
        let s = &mut self.state;
        s.timestamp = v[i.timestamp].as_f64().unwrap_or(s.timestamp);
        s.tcp_pose = v[i.pose].as_vector6d().unwrap_or(s.tcp_pose);
        s.tcp_speed = v[i.speed].as_vector6d().unwrap_or(s.tcp_speed);
        s.tcp_force = v[i.force].as_vector6d().unwrap_or(s.tcp_force);
        s.ft_raw = v[i.raw].as_vector6d().unwrap_or(s.ft_raw);
        s.robot_mode = as_i32(&v[i.robot_mode]);
        s.safety_mode = as_i32(&v[i.safety_mode]);
        s.safety_status_bits = as_i32(&v[i.bits]) as u32;
        s.runtime_state = as_i32(&v[i.runtime]) as u32;
        s.output_int = [as_i32(&v[i.out0]), as_i32(&v[i.out1])];
        s.packages += 1;
        Ok(())
    }

    /// Sends one input package: target pose (UR rotation-vector pose), mode, watchdog counter.
    pub fn send_inputs(
        &mut self,
        pose: &[f64; 6],
        mode: i32,
        kick: i32,
    ) -> Result<(), RtdeClientError> {
        if self.input.is_empty() {
            return Err(RtdeClientError::Protocol(
                "this session registered no input recipe".into(),
            ));
        }
        for (slot, p) in self.inputs.iter_mut().zip(pose) {
            *slot = Value::Double(*p);
        }
        if let Some(m) = self.inputs.get_mut(6) {
            *m = Value::Int32(mode);
        }
        if let Some(k) = self.inputs.get_mut(7) {
            *k = Value::Int32(kick);
        }
        self.scratch.clear();
        self.input.encode(&self.inputs, &mut self.scratch)?;
        self.stream
            .write_all(&self.scratch)
            .map_err(|e| lost_io("sending inputs", e))
    }
}

fn frame(b: &[u8]) -> Result<Frame<'_>, RtdeClientError> {
    next_frame(b)?.ok_or_else(|| RtdeClientError::Protocol("truncated reply".into()))
}

fn as_i32(v: &Value) -> i32 {
    match *v {
        Value::Int32(x) => x,
        Value::Uint32(x) => x as i32,
        Value::Uint8(x) => x.into(),
        Value::Bool(x) => x.into(),
        _ => 0,
    }
}
