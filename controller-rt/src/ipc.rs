//! The iceoryx2 endpoint of the controller and the matching client.
//!
//! Services (names from [`ServiceNames`], all under `insertion/<instance>/`):
//!
//! | service | pattern | direction | QoS |
//! | --- | --- | --- | --- |
//! | `state` | pub/sub [`ControllerState`] | daemon -> any, every tick | history 1, buffer 1 (latest value) |
//! | `observation` | pub/sub [`Observation`] | daemon -> learner, every 25 ticks | buffer 4 |
//! | `observation/event` | event | daemon -> learner, after each observation | |
//! | `action` | pub/sub [`Action`] | learner -> daemon | buffer 4, 4 publishers |
//! | `action/event` | event | learner -> daemon, after each action | |
//! | `command` | request/response [`CommandRequest`] -> [`CommandResponse`] | learner -> daemon | 4 clients |
//! | `info` | request/response [`InfoRequest`] -> [`DaemonInfo`] | any -> daemon | 8 clients |
//!
//! `info` tells a client what it talks to (backend, whether the robot paces the loop, the
//! simulator's task and seed), so a learner can refuse a daemon of another task or ask a
//! robot-paced backend for lockstep with a clear message. Its types live here, not in `shared`:
//! only clients that link this crate use them.
//!
//! Both sides open the services through the same builders here ([`open_services`]), so the QoS
//! settings always agree. Subscribers cannot be attached to a WaitSet in iceoryx2 0.10, hence the
//! event services: a learner blocks on `observation/event` instead of spinning.
//!
//! Ports of `ipc::Service` are `!Send`: an [`Endpoint`] or [`Client`] must be created on the
//! thread that uses it.
//!
//! Allocations (measured by `tests/alloc.rs`): every `send_copy` of iceoryx2 0.10 allocates once
//! (the sample handle); receive, notify, try_wait and an empty receive do not. The daemon thus
//! makes 1 allocation per published state (500/s) and 1 per observation (20/s); the law, the
//! supervisor and the loop body make none.

use iceoryx2::port::client::Client as IoxClient;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use shared::messages::{
    Action, CommandRequest, CommandResponse, ControllerState, MESSAGE_VERSION, Observation,
};
use shared::services::ServiceNames;
use std::time::{Duration, Instant};

type S = ipc::Service;

/// Why an IPC operation failed; the message names the service.
#[derive(Debug, thiserror::Error)]
pub enum IpcError {
    #[error("iceoryx2: cannot {what} service `{service}`: {detail}")]
    Service {
        what: &'static str,
        service: String,
        detail: String,
    },
    #[error(
        "the controller (instance `{instance}`) did not answer within {timeout:?}: is controller-rt running?"
    )]
    Timeout { instance: String, timeout: Duration },
    #[error("the controller (instance `{instance}`) is gone: no {what} on `{service}`")]
    ControllerGone {
        instance: String,
        what: &'static str,
        service: String,
    },
}

fn err(what: &'static str, service: &str, e: impl std::fmt::Debug) -> IpcError {
    IpcError::Service {
        what,
        service: service.to_owned(),
        detail: format!("{e:?}"),
    }
}

fn name(s: &str) -> Result<ServiceName, IpcError> {
    s.try_into().map_err(|e| err("name", s, e))
}

/// Request of the `info` service.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("insertion::InfoRequest/v1")]
pub struct InfoRequest {
    /// [`MESSAGE_VERSION`].
    pub version: u32,
    pub reserved: u32,
}

impl Default for InfoRequest {
    fn default() -> Self {
        Self {
            version: MESSAGE_VERSION,
            reserved: 0,
        }
    }
}

/// What a daemon runs, answered on the `info` service. Text fields are UTF-8, zero-padded.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("insertion::DaemonInfo/v1")]
pub struct DaemonInfo {
    /// [`MESSAGE_VERSION`].
    pub version: u32,
    /// 1 if the robot's own clock paces the loop ([`crate::Pacing::Robot`]): no lockstep.
    pub robot_paced: u32,
    /// Seed of the simulator backend (0 for a real arm).
    pub seed: u64,
    /// Backend name as the config spells it (`sim`, `ur3e`).
    pub backend: [u8; 16],
    /// `TaskConfig::name` of the simulated cell; empty for a real arm.
    pub task: [u8; 128],
}

fn put_text<const N: usize>(text: &str) -> [u8; N] {
    let mut out = [0u8; N];
    // Truncate on a character boundary so the field stays valid UTF-8.
    let mut n = text.len().min(N);
    while !text.is_char_boundary(n) {
        n -= 1;
    }
    out[..n].copy_from_slice(&text.as_bytes()[..n]);
    out
}

fn get_text(bytes: &[u8]) -> &str {
    let n = bytes.iter().position(|b| *b == 0).unwrap_or(bytes.len());
    std::str::from_utf8(&bytes[..n]).unwrap_or("<not UTF-8>")
}

impl DaemonInfo {
    pub fn new(backend: &str, robot_paced: bool, task: Option<&str>, seed: u64) -> Self {
        Self {
            version: MESSAGE_VERSION,
            robot_paced: u32::from(robot_paced),
            seed,
            backend: put_text(backend),
            task: put_text(task.unwrap_or("")),
        }
    }

    pub fn backend(&self) -> &str {
        get_text(&self.backend)
    }

    /// The simulated task, `None` for a real arm.
    pub fn task(&self) -> Option<&str> {
        Some(get_text(&self.task)).filter(|t| !t.is_empty())
    }

    /// True if the daemon can run lockstep episodes (its backend is paced by the host).
    pub fn lockstep_capable(&self) -> bool {
        self.robot_paced == 0
    }
}

/// Name of the `info` service of `instance`.
pub fn info_service_name(instance: &str) -> String {
    format!("insertion/{instance}/info")
}

/// Removes the resources of dead iceoryx2 nodes (a SIGKILLed client leaves its ports behind,
/// occupying publisher/client slots until someone cleans up). Returns how many were removed.
pub fn cleanup_dead_nodes() -> usize {
    let mut removed = 0;
    let _ = Node::<S>::list(Config::global_config(), |state| {
        if let NodeState::<S>::Dead(view) = state
            && view.try_remove_stale_resources().is_ok()
        {
            removed += 1;
        }
        CallbackProgression::Continue
    });
    removed
}

/// The port factories of one controller instance.
pub struct Services {
    pub names: ServiceNames,
    pub state:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, ControllerState, ()>,
    pub observation:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, Observation, ()>,
    pub observation_event: iceoryx2::service::port_factory::event::PortFactory<S>,
    pub action: iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, Action, ()>,
    pub action_event: iceoryx2::service::port_factory::event::PortFactory<S>,
    pub command: iceoryx2::service::port_factory::request_response::PortFactory<
        S,
        CommandRequest,
        (),
        CommandResponse,
        (),
    >,
    pub info: iceoryx2::service::port_factory::request_response::PortFactory<
        S,
        InfoRequest,
        (),
        DaemonInfo,
        (),
    >,
}

/// Opens (or creates) every service of `instance` with the QoS of the module docs.
pub fn open_services(node: &Node<S>, instance: &str) -> Result<Services, IpcError> {
    let names = ServiceNames::for_instance(instance);
    let state = node
        .service_builder(&name(&names.state)?)
        .publish_subscribe::<ControllerState>()
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .enable_safe_overflow(true)
        .max_publishers(2)
        .max_subscribers(8)
        .open_or_create()
        .map_err(|e| err("open", &names.state, e))?;
    let observation = node
        .service_builder(&name(&names.observation)?)
        .publish_subscribe::<Observation>()
        .history_size(0)
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true)
        .max_publishers(2)
        .max_subscribers(8)
        .open_or_create()
        .map_err(|e| err("open", &names.observation, e))?;
    let observation_event = node
        .service_builder(&name(&names.observation_event)?)
        .event()
        .max_notifiers(2)
        .max_listeners(8)
        .open_or_create()
        .map_err(|e| err("open", &names.observation_event, e))?;
    let action = node
        .service_builder(&name(&names.action)?)
        .publish_subscribe::<Action>()
        .history_size(0)
        .subscriber_max_buffer_size(4)
        .enable_safe_overflow(true)
        .max_publishers(4)
        .max_subscribers(2)
        .open_or_create()
        .map_err(|e| err("open", &names.action, e))?;
    let action_event = node
        .service_builder(&name(&names.action_event)?)
        .event()
        .max_notifiers(4)
        .max_listeners(2)
        .open_or_create()
        .map_err(|e| err("open", &names.action_event, e))?;
    let command = node
        .service_builder(&name(&names.command)?)
        .request_response::<CommandRequest, CommandResponse>()
        .max_clients(4)
        .max_servers(1)
        .max_active_requests_per_client(2)
        .open_or_create()
        .map_err(|e| err("open", &names.command, e))?;
    let info_name = info_service_name(instance);
    let info = node
        .service_builder(&name(&info_name)?)
        .request_response::<InfoRequest, DaemonInfo>()
        .max_clients(8)
        .max_servers(1)
        .max_active_requests_per_client(2)
        .open_or_create()
        .map_err(|e| err("open", &info_name, e))?;
    Ok(Services {
        names,
        state,
        observation,
        observation_event,
        action,
        action_event,
        command,
        info,
    })
}

fn node(label: &str) -> Result<Node<S>, IpcError> {
    let n: NodeName = label.try_into().map_err(|e| err("name node", label, e))?;
    NodeBuilder::new()
        .name(&n)
        .create::<S>()
        .map_err(|e| err("create node", label, e))
}

/// The daemon's side: publishes state and observations, receives actions, serves commands.
pub struct Endpoint {
    pub services: Services,
    state: Publisher<S, ControllerState, ()>,
    observation: Publisher<S, Observation, ()>,
    observation_notifier: Notifier<S>,
    action: Subscriber<S, Action, ()>,
    action_listener: Listener<S>,
    server: Server<S, CommandRequest, (), CommandResponse, ()>,
    info_server: Server<S, InfoRequest, (), DaemonInfo, ()>,
    // Declared last: ports must drop before their node.
    _node: Node<S>,
}

impl Endpoint {
    pub fn create(instance: &str) -> Result<Self, IpcError> {
        cleanup_dead_nodes();
        let node = node(&format!("controller-rt/{instance}"))?;
        let sv = open_services(&node, instance)?;
        let n = sv.names.clone();
        Ok(Self {
            state: sv
                .state
                .publisher_builder()
                .create()
                .map_err(|e| err("create publisher on", &n.state, e))?,
            observation: sv
                .observation
                .publisher_builder()
                .create()
                .map_err(|e| err("create publisher on", &n.observation, e))?,
            observation_notifier: sv
                .observation_event
                .notifier_builder()
                .create()
                .map_err(|e| err("create notifier on", &n.observation_event, e))?,
            action: sv
                .action
                .subscriber_builder()
                .create()
                .map_err(|e| err("create subscriber on", &n.action, e))?,
            action_listener: sv
                .action_event
                .listener_builder()
                .create()
                .map_err(|e| err("create listener on", &n.action_event, e))?,
            server: sv
                .command
                .server_builder()
                .create()
                .map_err(|e| err("create server on", &n.command, e))?,
            info_server: sv
                .info
                .server_builder()
                .create()
                .map_err(|e| err("create server on", &info_service_name(instance), e))?,
            services: sv,
            _node: node,
        })
    }

    /// Answers every pending `info` request with `info`.
    pub fn serve_info(&self, info: &DaemonInfo) {
        while let Ok(Some(req)) = self.info_server.receive() {
            let _ = req.send_copy(*info);
        }
    }

    /// Publishes the latest state (errors are counted by the caller, never fatal).
    pub fn publish_state(&self, s: &ControllerState) -> bool {
        self.state.send_copy(*s).is_ok()
    }

    /// Publishes an observation and notifies its event.
    pub fn publish_observation(&self, o: &Observation) -> bool {
        let sent = self.observation.send_copy(*o).is_ok();
        let notified = self.observation_notifier.notify().is_ok();
        sent && notified
    }

    /// The next received action, oldest first.
    pub fn next_action(&self) -> Option<Action> {
        match self.action.receive() {
            Ok(Some(sample)) => Some(*sample.payload()),
            _ => None,
        }
    }

    /// Blocks until an action event arrives or `timeout` passes; true if an event arrived.
    /// Drains all pending notifications.
    pub fn wait_action_event(&self, timeout: Duration) -> bool {
        matches!(self.action_listener.timed_wait(|_| {}, timeout), Ok(n) if n > 0)
    }

    /// Clears pending action notifications without blocking.
    pub fn drain_action_events(&self) {
        let _ = self.action_listener.try_wait(|_| {});
    }

    /// Answers every pending command with `handle`.
    pub fn serve_commands(&self, mut handle: impl FnMut(&CommandRequest) -> CommandResponse) {
        while let Ok(Some(req)) = self.server.receive() {
            let resp = handle(req.payload());
            let _ = req.send_copy(resp);
        }
    }
}

/// How a [`Client`] waits for an observation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WaitMode {
    /// Block on the observation event (no CPU while waiting).
    Event,
    /// Spin on the subscriber (lowest latency, one core busy).
    BusyPoll,
}

/// A learner's (or a test's) side of the controller's services.
pub struct Client {
    instance: String,
    services: Services,
    action: Publisher<S, Action, ()>,
    action_notifier: Notifier<S>,
    observation: Subscriber<S, Observation, ()>,
    observation_listener: Listener<S>,
    state: Subscriber<S, ControllerState, ()>,
    command: IoxClient<S, CommandRequest, (), CommandResponse, ()>,
    info: IoxClient<S, InfoRequest, (), DaemonInfo, ()>,
    _node: Node<S>,
}

impl Client {
    pub fn connect(instance: &str) -> Result<Self, IpcError> {
        cleanup_dead_nodes();
        let node = node(&format!(
            "controller-client/{instance}/{}",
            std::process::id()
        ))?;
        let sv = open_services(&node, instance)?;
        let n = sv.names.clone();
        Ok(Self {
            instance: instance.to_owned(),
            action: sv
                .action
                .publisher_builder()
                .create()
                .map_err(|e| err("create publisher on", &n.action, e))?,
            action_notifier: sv
                .action_event
                .notifier_builder()
                .create()
                .map_err(|e| err("create notifier on", &n.action_event, e))?,
            observation: sv
                .observation
                .subscriber_builder()
                .create()
                .map_err(|e| err("create subscriber on", &n.observation, e))?,
            observation_listener: sv
                .observation_event
                .listener_builder()
                .create()
                .map_err(|e| err("create listener on", &n.observation_event, e))?,
            state: sv
                .state
                .subscriber_builder()
                .create()
                .map_err(|e| err("create subscriber on", &n.state, e))?,
            command: sv
                .command
                .client_builder()
                .create()
                .map_err(|e| err("create client on", &n.command, e))?,
            info: sv
                .info
                .client_builder()
                .create()
                .map_err(|e| err("create client on", &info_service_name(instance), e))?,
            services: sv,
            _node: node,
        })
    }

    /// What the daemon runs; `Ok(None)` if it serves no `info` (a daemon older than the
    /// service) within `timeout`.
    pub fn daemon_info(&self, timeout: Duration) -> Result<Option<DaemonInfo>, IpcError> {
        let name = info_service_name(&self.instance);
        if !self.controller_present() {
            return Err(self.gone("command server", &self.services.names.command));
        }
        if self.services.info.dynamic_config().number_of_servers() == 0 {
            return Ok(None);
        }
        let pending = self
            .info
            .send_copy(InfoRequest::default())
            .map_err(|e| err("send request on", &name, e))?;
        let start = Instant::now();
        loop {
            if let Ok(Some(r)) = pending.receive() {
                return Ok(Some(*r.payload()));
            }
            if start.elapsed() > timeout {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_micros(50));
        }
    }

    /// True while a controller serves this instance's commands.
    pub fn controller_present(&self) -> bool {
        self.services.command.dynamic_config().number_of_servers() > 0
    }

    fn gone(&self, what: &'static str, service: &str) -> IpcError {
        IpcError::ControllerGone {
            instance: self.instance.clone(),
            what,
            service: service.to_owned(),
        }
    }

    /// Sends a command and waits up to `timeout` for the answer.
    pub fn command(
        &self,
        req: &CommandRequest,
        timeout: Duration,
    ) -> Result<CommandResponse, IpcError> {
        let n = &self.services.names.command;
        if !self.controller_present() {
            return Err(self.gone("command server", n));
        }
        let pending = self
            .command
            .send_copy(*req)
            .map_err(|e| err("send request on", n, e))?;
        let start = Instant::now();
        loop {
            if let Ok(Some(r)) = pending.receive() {
                return Ok(*r.payload());
            }
            if start.elapsed() > timeout {
                return Err(IpcError::Timeout {
                    instance: self.instance.clone(),
                    timeout,
                });
            }
            if !self.controller_present() {
                return Err(self.gone("command server", n));
            }
            std::thread::sleep(Duration::from_micros(20));
        }
    }

    /// Drops observations and events that are already queued (before a new step).
    pub fn drain_observations(&self) {
        while let Ok(Some(_)) = self.observation.receive() {}
        let _ = self.observation_listener.try_wait(|_| {});
    }

    /// Publishes an action and notifies the controller.
    pub fn send_action(&self, a: &Action) -> Result<(), IpcError> {
        let n = &self.services.names.action;
        self.action
            .send_copy(*a)
            .map_err(|e| err("send on", n, e))?;
        self.action_notifier
            .notify()
            .map_err(|e| err("notify on", &self.services.names.action_event, e))?;
        Ok(())
    }

    /// Waits up to `timeout` for the next observation.
    pub fn wait_observation(
        &self,
        mode: WaitMode,
        timeout: Duration,
    ) -> Result<Observation, IpcError> {
        let start = Instant::now();
        loop {
            if let Ok(Some(o)) = self.observation.receive() {
                return Ok(*o.payload());
            }
            let left = timeout.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(if self.controller_present() {
                    IpcError::Timeout {
                        instance: self.instance.clone(),
                        timeout,
                    }
                } else {
                    self.gone("observation publisher", &self.services.names.observation)
                });
            }
            match mode {
                WaitMode::Event => {
                    // Short slices so a vanished controller is noticed within 50 ms.
                    let _ = self
                        .observation_listener
                        .timed_wait(|_| {}, left.min(Duration::from_millis(50)));
                    if !self.controller_present() {
                        if let Ok(Some(o)) = self.observation.receive() {
                            return Ok(*o.payload());
                        }
                        return Err(
                            self.gone("observation publisher", &self.services.names.observation)
                        );
                    }
                }
                WaitMode::BusyPoll => std::hint::spin_loop(),
            }
        }
    }

    /// Lockstep step: drops queued observations, sends `a` and returns the next observation
    /// (in lockstep the controller answers every action message, applied or rejected, with
    /// exactly one observation; `action_seq` tells which action is in force).
    pub fn step(
        &self,
        a: &Action,
        mode: WaitMode,
        timeout: Duration,
    ) -> Result<Observation, IpcError> {
        self.drain_observations();
        self.send_action(a)?;
        self.wait_observation(mode, timeout)
    }

    /// The latest 500 Hz state, if one was published.
    pub fn latest_state(&self) -> Option<ControllerState> {
        let mut last = None;
        while let Ok(Some(s)) = self.state.receive() {
            last = Some(*s.payload());
        }
        last
    }
}
