//! The RTDE server (port 30004), on the wire codec of `shared::rtde`.
//!
//! What the controller answers, as emulated:
//! - `V`: protocol version 2 accepted, others refused (the emulator speaks only v2 layouts).
//! - `v`: [`super::URCONTROL_VERSION`].
//! - `O`: the type of each name or `NOT_FOUND`; recipe id 1, 2, ... per connection when every
//!   name is known and the frequency is in (0, 500] Hz, else id 0 (refused). One output recipe
//!   per connection: a new setup replaces the old one.
//! - `I`: the type of each name, `NOT_FOUND` for names that are unknown or not inputs, `IN_USE`
//!   for inputs another connection owns; ids 1..N in arrival order per connection (what ur_rtde
//!   assumes), 0 when refused. Ownership ends with the connection.
//! - `S`/`P`: start/pause the 500 Hz (or requested) stream; start needs an output recipe.
//! - `U`: input values are stored (registers, other inputs).
//! - `M`: logged.

use super::Shared;
use super::state::{Robot, Subscriber};
use shared::rtde::{
    Direction, Frame, MAX_VARIABLE_LIST_LEN, Message, Recipe, Value, decode, field_type,
    is_input_field, next_frame, split_list,
};
use std::io::{Read, Write};
use std::net::{Shutdown, TcpStream};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Duration;

/// Packages queued for a connection above which data packages are dropped (2 s at 500 Hz).
const MAX_PENDING: usize = 1000;
/// The controller's output rate, Hz.
const MAX_FREQUENCY: f64 = 500.0;

/// Sends one package to a connection's writer.
struct Outbox {
    tx: mpsc::Sender<Vec<u8>>,
    pending: Arc<AtomicUsize>,
}

impl Outbox {
    fn send(&self, msg: &Message<'_>) -> Result<(), String> {
        let mut out = Vec::with_capacity(64);
        msg.encode(&mut out).map_err(|e| e.to_string())?;
        self.pending.fetch_add(1, Ordering::Relaxed);
        self.tx
            .send(out)
            .map_err(|_| "the connection's writer has stopped".to_owned())
    }
}

/// Serves one RTDE connection until it closes, fails, or sends malformed bytes.
pub(super) fn serve(stream: TcpStream, shared: Arc<Shared>) {
    let conn = shared.connection_id();
    let peer = stream
        .peer_addr()
        .map_or_else(|_| "?".to_owned(), |a| a.to_string());
    let (tx, rx) = mpsc::channel::<Vec<u8>>();
    let pending = Arc::new(AtomicUsize::new(0));
    let mut writer_stream = match stream.try_clone() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("ur-emulator: RTDE connection {peer}: {e}");
            return;
        }
    };
    let writer_pending = pending.clone();
    let writer = std::thread::Builder::new()
        .name("emu-rtde-writer".into())
        .spawn(move || {
            for package in rx {
                writer_pending.fetch_sub(1, Ordering::Relaxed);
                if writer_stream.write_all(&package).is_err() {
                    let _ = writer_stream.shutdown(Shutdown::Both);
                    return;
                }
            }
        });
    if let Err(e) = writer {
        eprintln!("ur-emulator: RTDE connection {peer}: cannot start the writer: {e}");
        return;
    }
    let outbox = Outbox { tx, pending };
    let result = Connection {
        id: conn,
        shared: &shared,
        outbox: &outbox,
        inputs: Vec::new(),
        next_output_id: 1,
    }
    .run(&stream);
    {
        let mut robot = shared.robot();
        robot.subscribers.retain(|s| s.connection != conn);
        robot.input_owner.retain(|_, owner| *owner != conn);
    }
    if let Err(e) = result {
        eprintln!("ur-emulator: RTDE connection {peer}: {e}; closing it");
    }
    // The writer ends when the outbox (the last sender) is dropped and its queue is empty.
    drop(outbox);
    std::thread::sleep(Duration::from_millis(10));
    let _ = stream.shutdown(Shutdown::Both);
}

struct Connection<'a> {
    id: u64,
    shared: &'a Shared,
    outbox: &'a Outbox,
    /// Input recipes, id = index + 1, with their decode buffers.
    inputs: Vec<(Recipe, Vec<Value>)>,
    next_output_id: u8,
}

impl Connection<'_> {
    fn run(&mut self, mut stream: &TcpStream) -> Result<(), String> {
        stream
            .set_read_timeout(Some(Duration::from_millis(200)))
            .map_err(|e| e.to_string())?;
        let mut buf: Vec<u8> = Vec::with_capacity(8192);
        let mut chunk = [0u8; 8192];
        // Bytes of the stream before buf[0], for error offsets.
        let mut stream_offset = 0usize;
        loop {
            if self.shared.stop.load(Ordering::Relaxed) {
                return Ok(());
            }
            match stream.read(&mut chunk) {
                Ok(0) => return Ok(()),
                Ok(n) => buf.extend_from_slice(&chunk[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    continue;
                }
                Err(e) => return Err(format!("read failed: {e}")),
            }
            let mut at = 0;
            loop {
                let frame = next_frame(&buf[at..])
                    .map_err(|e| format!("{e} (package at stream byte {})", stream_offset + at))?;
                let Some(frame) = frame else { break };
                self.handle(&frame)
                    .map_err(|e| format!("{e} (package at stream byte {})", stream_offset + at))?;
                at += frame.len;
            }
            buf.drain(..at);
            stream_offset += at;
        }
    }

    fn handle(&mut self, frame: &Frame<'_>) -> Result<(), String> {
        let msg = decode(frame, Direction::FromClient).map_err(|e| e.to_string())?;
        match msg {
            Message::RequestProtocolVersion { version } => {
                let accepted = version == shared::rtde::PROTOCOL_VERSION;
                if !accepted {
                    eprintln!(
                        "ur-emulator: RTDE protocol version {version} requested, only 2 is spoken"
                    );
                }
                self.outbox
                    .send(&Message::ProtocolVersionReply { accepted })
            }
            Message::GetUrControlVersion => {
                let (major, minor, bugfix, build) = super::URCONTROL_VERSION;
                self.outbox.send(&Message::UrControlVersion {
                    major,
                    minor,
                    bugfix,
                    build,
                })
            }
            Message::TextMessage {
                message,
                source,
                level,
            } => {
                eprintln!(
                    "ur-emulator: RTDE text message from `{source}` (level {level}): {message}"
                );
                Ok(())
            }
            Message::SetupOutputs {
                frequency,
                variables,
            } => self.setup_outputs(frequency, variables),
            Message::SetupInputs { variables } => self.setup_inputs(variables),
            Message::Start => {
                let mut robot = self.shared.robot();
                let sub = robot
                    .subscribers
                    .iter_mut()
                    .find(|s| s.connection == self.id);
                // The reply is queued before the subscription starts (under the lock), so it
                // precedes the first data package.
                let accepted = sub.is_some();
                self.outbox.send(&Message::StartReply { accepted })?;
                if let Some(s) = sub {
                    s.started = true;
                }
                Ok(())
            }
            Message::Pause => {
                let mut robot = self.shared.robot();
                for s in robot
                    .subscribers
                    .iter_mut()
                    .filter(|s| s.connection == self.id)
                {
                    s.started = false;
                }
                self.outbox.send(&Message::PauseReply { accepted: true })
            }
            Message::DataPackage { recipe_id, payload } => {
                let index = usize::from(recipe_id).wrapping_sub(1);
                let Some((recipe, values)) = self.inputs.get_mut(index) else {
                    return Err(format!(
                        "RTDE package 'U' (RTDE_DATA_PACKAGE) at byte offset 3: input recipe {recipe_id} \
                         was not set up on this connection ({} recipes)",
                        self.inputs.len()
                    ));
                };
                recipe
                    .decode_into(recipe_id, payload, values)
                    .map_err(|e| e.to_string())?;
                let mut robot = self.shared.robot();
                for (name, value) in recipe.names().zip(values.iter()) {
                    robot.write_input(name, *value);
                }
                Ok(())
            }
            // decode(FromClient) gives only client messages.
            other => Err(format!("unexpected {} from a client", other.package_type())),
        }
    }

    fn setup_outputs(&mut self, frequency: f64, variables: &str) -> Result<(), String> {
        let id = self.next_output_id;
        let (types, recipe) = Recipe::answer_setup(id, variables);
        let frequency_ok = frequency.is_finite() && frequency > 0.0 && frequency <= MAX_FREQUENCY;
        let recipe = recipe
            .filter(|r| frequency_ok && !r.is_empty() && variables.len() <= MAX_VARIABLE_LIST_LEN);
        if !frequency_ok {
            eprintln!(
                "ur-emulator: RTDE output setup refused: frequency {frequency} Hz is not in (0, 500]"
            );
        }
        let Some(recipe) = recipe else {
            return self.outbox.send(&Message::SetupOutputsReply {
                recipe_id: 0,
                types: &types,
            });
        };
        self.next_output_id = self.next_output_id.wrapping_add(1).max(1);
        let every = (MAX_FREQUENCY / frequency).round().max(1.0) as u64;
        let mut robot = self.shared.robot();
        self.outbox.send(&Message::SetupOutputsReply {
            recipe_id: id,
            types: &types,
        })?;
        robot.subscribers.retain(|s| s.connection != self.id);
        robot.subscribers.push(Subscriber {
            connection: self.id,
            values: recipe.zero_values(),
            recipe,
            every,
            started: false,
            tx: self.outbox.tx.clone(),
            pending: self.outbox.pending.clone(),
        });
        Ok(())
    }

    fn setup_inputs(&mut self, variables: &str) -> Result<(), String> {
        let mut robot = self.shared.robot();
        let mut answers = Vec::new();
        let mut fields = Vec::new();
        let mut ok = variables.len() <= MAX_VARIABLE_LIST_LEN;
        for name in split_list(variables) {
            match field_type(name).filter(|_| is_input_field(name)) {
                None => {
                    answers.push("NOT_FOUND");
                    ok = false;
                }
                Some(_) if robot.input_owner.get(name).is_some_and(|o| *o != self.id) => {
                    answers.push("IN_USE");
                    ok = false;
                }
                Some(ty) => {
                    answers.push(ty.name());
                    fields.push((name, ty));
                }
            }
        }
        ok &= !fields.is_empty() && self.inputs.len() < usize::from(u8::MAX);
        let types = answers.join(",");
        if !ok {
            return self.outbox.send(&Message::SetupInputsReply {
                recipe_id: 0,
                types: &types,
            });
        }
        let id = (self.inputs.len() + 1) as u8;
        for (name, _) in &fields {
            robot.input_owner.insert((*name).to_owned(), self.id);
        }
        let recipe = Recipe::new(id, &fields);
        let values = recipe.zero_values();
        self.inputs.push((recipe, values));
        self.outbox.send(&Message::SetupInputsReply {
            recipe_id: id,
            types: &types,
        })
    }
}

/// Encodes this tick's data package for every started subscription that is due.
pub(super) fn publish(robot: &mut Robot, scratch: &mut Vec<u8>) {
    let mut subs = std::mem::take(&mut robot.subscribers);
    for sub in subs.iter_mut().filter(|s| s.started) {
        if !robot.tick.is_multiple_of(sub.every)
            || sub.pending.load(Ordering::Relaxed) > MAX_PENDING
        {
            continue;
        }
        for (value, (name, ty)) in sub
            .values
            .iter_mut()
            .zip(sub.recipe.names().zip(sub.recipe.types()))
        {
            *value = robot.output_value(name, *ty);
        }
        scratch.clear();
        if sub.recipe.encode(&sub.values, scratch).is_ok() {
            sub.pending.fetch_add(1, Ordering::Relaxed);
            // A closed connection is removed by its reader; a failed send here is harmless.
            let _ = sub.tx.send(scratch.clone());
        }
    }
    robot.subscribers = subs;
}
