//! The run manager: the registry of runs, the queue, the child processes and the event feed.
//!
//! A run the service starts is `learner train --quiet --out <runs_dir>/<id> --config
//! <runs_dir>/<id>/config.toml` (an evaluation: `learner eval --run <dir>`), a child process
//! with its stdout and stderr in `<dir>/train.log` (`eval.log`). Its metrics come from the files
//! it writes, polled every `poll_interval_ms`, so a run of the CLI and a run of the service look
//! the same. The registry lives behind one `std::sync::Mutex` that is never held across an
//! `.await`; every change of a run is published as an [`Event`] under that lock, so the
//! sequence numbers follow the order of the changes.

use super::ServeConfig;
use super::runs::{EpisodeChange, JobKind, Origin, Run, RunState, last_error_line, valid_id};
use serde_json::{Value, json};
use std::collections::{BTreeMap, VecDeque};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, mpsc};

/// Events kept for clients that reconnect with `Last-Event-ID`.
const HISTORY: usize = 4096;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// A finished episode: the `episodes.csv` row.
    Episode,
    /// The run's status after a state change.
    Status,
    /// The episode log was rewritten (a resume dropped rows): fetch the episodes again.
    Reset,
}

impl EventKind {
    pub fn name(self) -> &'static str {
        match self {
            EventKind::Episode => "episode",
            EventKind::Status => "status",
            EventKind::Reset => "reset",
        }
    }
}

#[derive(Debug, Clone)]
pub struct Event {
    /// Increases by one per event, over all runs.
    pub seq: u64,
    pub run: String,
    pub kind: EventKind,
    /// Episode number of episode events.
    pub episode: Option<u64>,
    pub data: Value,
}

/// Why a request on a run was refused; the API turns it into a 4xx.
#[derive(Debug, thiserror::Error)]
pub enum ManageError {
    #[error("no run `{0}`")]
    NotFound(String),
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    Invalid(String),
    #[error("{0}")]
    Io(String),
}

/// What to run for a queued job.
#[derive(Debug, Clone)]
pub struct Launch {
    pub args: Vec<OsString>,
}

/// A new training run, resolved and checked by `request.rs`.
pub struct NewTrain {
    pub id: Option<String>,
    pub config: shared::config::LearnerConfig,
}

/// A new evaluation of an existing run's best or newest checkpoint.
pub struct NewEval {
    pub run: String,
    pub episodes_per_group: u32,
    pub seed: Option<u64>,
    /// `best` or `last`; `None`: `learner eval`'s default (the best if the run has one).
    pub checkpoint: Option<String>,
}

pub struct Subscription<T> {
    pub rx: broadcast::Receiver<Event>,
    pub missed: Option<Vec<Event>>,
    pub newest: u64,
    pub view: T,
}

enum Signal {
    Term,
    Kill,
}

struct Inner {
    runs: BTreeMap<String, Run>,
    queue: VecDeque<String>,
    launches: BTreeMap<String, Launch>,
    children: BTreeMap<String, mpsc::UnboundedSender<Signal>>,
    next_seq: u64,
    history: VecDeque<Event>,
    shutting_down: bool,
}

pub struct Manager {
    pub cfg: ServeConfig,
    learner_bin: PathBuf,
    inner: Mutex<Inner>,
    events: broadcast::Sender<Event>,
    /// Set by every poll pass: the watchdog pings only while it moves.
    heartbeat: Mutex<Instant>,
}

impl Manager {
    pub fn new(cfg: ServeConfig, learner_bin: PathBuf) -> Arc<Manager> {
        let (events, _) = broadcast::channel(HISTORY);
        Arc::new(Manager {
            cfg,
            learner_bin,
            inner: Mutex::new(Inner {
                runs: BTreeMap::new(),
                queue: VecDeque::new(),
                launches: BTreeMap::new(),
                children: BTreeMap::new(),
                next_seq: 1,
                history: VecDeque::new(),
                shutting_down: false,
            }),
            events,
            heartbeat: Mutex::new(Instant::now()),
        })
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A panic while holding the lock leaves plain data behind, still consistent enough to
        // report and stop runs; keep serving rather than poisoning every later request.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn runs_dir(&self) -> &Path {
        &self.cfg.runs_dir
    }

    fn publish(
        &self,
        inner: &mut Inner,
        run: &str,
        kind: EventKind,
        episode: Option<u64>,
        data: Value,
    ) {
        let event = Event {
            seq: inner.next_seq,
            run: run.to_owned(),
            kind,
            episode,
            data,
        };
        inner.next_seq += 1;
        if inner.history.len() == HISTORY {
            inner.history.pop_front();
        }
        inner.history.push_back(event.clone());
        // No receiver is not an error: nobody is watching.
        let _ = self.events.send(event);
    }

    fn publish_status(&self, inner: &mut Inner, id: &str) {
        if let Some(status) = inner.runs.get(id).map(Run::status) {
            self.publish(inner, id, EventKind::Status, None, status);
        }
    }

    /// A live feed plus, under the same lock, a consistent view of the past: the events after
    /// `after` (None if they are no longer kept), the newest sequence number published, and
    /// `view(runs)`'s result. Live events all come after both.
    pub fn subscribe<T>(
        &self,
        after: Option<u64>,
        view: impl FnOnce(&BTreeMap<String, Run>) -> T,
    ) -> Subscription<T> {
        let inner = self.lock();
        let rx = self.events.subscribe();
        let missed = after.and_then(|a| {
            let oldest = inner.history.front().map_or(inner.next_seq, |e| e.seq);
            (a + 1 >= oldest).then(|| {
                inner
                    .history
                    .iter()
                    .filter(|e| e.seq > a)
                    .cloned()
                    .collect()
            })
        });
        Subscription {
            rx,
            missed,
            newest: inner.next_seq - 1,
            view: view(&inner.runs),
        }
    }

    pub fn with_runs<T>(&self, f: impl FnOnce(&BTreeMap<String, Run>) -> T) -> T {
        f(&self.lock().runs)
    }

    pub fn heartbeat_age(&self) -> Duration {
        self.heartbeat.lock().map_or(Duration::MAX, |t| t.elapsed())
    }

    /// Adds run directories that appeared under `runs_dir` (earlier CLI runs, runs of the CLI
    /// running now).
    pub fn scan(&self) {
        let Ok(entries) = std::fs::read_dir(&self.cfg.runs_dir) else {
            return;
        };
        let known: Vec<String> = self.lock().runs.keys().cloned().collect();
        let mut found = Vec::new();
        for e in entries.flatten() {
            let Some(name) = e.file_name().to_str().map(str::to_owned) else {
                continue;
            };
            if !valid_id(&name) || known.contains(&name) || !e.path().is_dir() {
                continue;
            }
            // Reading a directory's files happens outside the lock.
            if let Some(run) = Run::from_disk(name, e.path()) {
                found.push(run);
            }
        }
        let mut inner = self.lock();
        for run in found {
            if inner.runs.contains_key(&run.id) {
                continue;
            }
            let id = run.id.clone();
            inner.runs.insert(id.clone(), run);
            self.publish_status(&mut inner, &id);
        }
    }

    /// One poll pass: new episodes, checkpoints and state of every run, as events.
    pub fn poll(&self) {
        let mut inner = self.lock();
        let ids: Vec<String> = inner.runs.keys().cloned().collect();
        for id in ids {
            let Some(run) = inner.runs.get_mut(&id) else {
                continue;
            };
            let before = (run.state, run.checkpoint_step);
            let change = run.refresh();
            let after = (run.state, run.checkpoint_step);
            match change {
                EpisodeChange::None => {}
                EpisodeChange::Appended(rows) => {
                    for row in rows {
                        let mut data = serde_json::to_value(&row).unwrap_or(Value::Null);
                        data["run"] = json!(id);
                        self.publish(&mut inner, &id, EventKind::Episode, Some(row.episode), data);
                    }
                }
                EpisodeChange::Rewritten => {
                    let episodes = inner.runs.get(&id).map_or(0, Run::episodes);
                    self.publish(
                        &mut inner,
                        &id,
                        EventKind::Reset,
                        None,
                        json!({"run": id, "episodes": episodes}),
                    );
                }
            }
            if before != after {
                self.publish_status(&mut inner, &id);
            }
        }
        drop(inner);
        if let Ok(mut beat) = self.heartbeat.lock() {
            *beat = Instant::now();
        }
    }

    fn unique_id(&self, inner: &Inner, base: &str) -> String {
        let taken = |id: &str| inner.runs.contains_key(id) || self.cfg.runs_dir.join(id).exists();
        if !taken(base) {
            return base.to_owned();
        }
        (2..)
            .map(|n| format!("{base}-{n}"))
            .find(|id| !taken(id))
            .unwrap_or_else(|| base.to_owned())
    }

    fn common_args(&self) -> Vec<OsString> {
        let mut args = Vec::new();
        if self.cfg.threads_per_run > 0 {
            args.push("--threads".into());
            args.push(self.cfg.threads_per_run.to_string().into());
        }
        args
    }

    /// Creates the run directory with its config and queues `learner train` for it.
    pub fn start_train(self: &Arc<Self>, new: NewTrain) -> Result<Value, ManageError> {
        let cfg = new.config;
        let method = crate::insertion::build::method_name(cfg.method);
        let text = toml::to_string(&cfg).map_err(|e| ManageError::Io(format!("config: {e}")))?;
        let mut inner = self.lock();
        if inner.shutting_down {
            return Err(ManageError::Conflict("the service is shutting down".into()));
        }
        let id = match new.id {
            Some(id) => {
                if !valid_id(&id) {
                    return Err(ManageError::Invalid(format!(
                        "field `id`: `{id}` is not a valid run id (letters, digits, `-`, `_`, `.`; \
                         starting with a letter or digit; at most 100 characters)"
                    )));
                }
                if inner.runs.contains_key(&id) || self.cfg.runs_dir.join(&id).exists() {
                    return Err(ManageError::Conflict(format!("run `{id}` already exists")));
                }
                id
            }
            None => self.unique_id(&inner, &format!("{}-{method}-s{}", cfg.task, cfg.seed)),
        };
        let dir = self.cfg.runs_dir.join(&id);
        std::fs::create_dir_all(&dir)
            .map_err(|e| ManageError::Io(format!("creating {}: {e}", dir.display())))?;
        let config_path = dir.join("config.toml");
        crate::insertion::run::write_atomic(&config_path, text.as_bytes())
            .map_err(|e| ManageError::Io(format!("{e:#}")))?;
        let mut args: Vec<OsString> = vec![
            "train".into(),
            "--quiet".into(),
            "--out".into(),
            dir.clone().into(),
            "--config".into(),
            config_path.into(),
        ];
        if !self.cfg.controller_config.as_os_str().is_empty() {
            args.push("--controller-config".into());
            args.push(self.cfg.controller_config.clone().into());
        }
        args.extend(self.common_args());
        let mut run = Run::new(
            id.clone(),
            JobKind::Train,
            dir,
            Origin::Service,
            RunState::Queued,
        );
        run.task = Some(cfg.task.clone());
        run.method = Some(method.to_owned());
        run.seed = Some(cfg.seed);
        run.total_steps = Some(cfg.total_steps);
        inner.runs.insert(id.clone(), run);
        self.enqueue(&mut inner, &id, Launch { args });
        Ok(self.status_locked(&inner, &id))
    }

    /// Queues `learner eval` of `new.run`'s best (or newest) checkpoint.
    pub fn start_eval(self: &Arc<Self>, new: NewEval) -> Result<Value, ManageError> {
        let mut inner = self.lock();
        if inner.shutting_down {
            return Err(ManageError::Conflict("the service is shutting down".into()));
        }
        let source = inner
            .runs
            .get(&new.run)
            .ok_or_else(|| ManageError::NotFound(new.run.clone()))?;
        if source.kind != JobKind::Train {
            return Err(ManageError::Invalid(format!(
                "field `run`: `{}` is an evaluation, not a training run",
                new.run
            )));
        }
        if source.checkpoint_step.is_none() {
            return Err(ManageError::Conflict(format!(
                "run `{}` has no checkpoint to evaluate yet",
                new.run
            )));
        }
        let dir = source.dir.clone();
        let (task, method, seed) = (source.task.clone(), source.method.clone(), source.seed);
        let id = self.unique_id(&inner, &format!("{}-eval", new.run));
        let mut args: Vec<OsString> = vec![
            "eval".into(),
            "--run".into(),
            dir.clone().into(),
            "--episodes-per-group".into(),
            new.episodes_per_group.to_string().into(),
        ];
        if let Some(s) = new.seed {
            args.push("--seed".into());
            args.push(s.to_string().into());
        }
        if let Some(c) = &new.checkpoint {
            args.push("--checkpoint".into());
            args.push(c.into());
        }
        args.extend(self.common_args());
        let mut run = Run::new(
            id.clone(),
            JobKind::Eval,
            dir,
            Origin::Service,
            RunState::Queued,
        );
        run.eval_of = Some(new.run);
        run.task = task;
        run.method = method;
        run.seed = seed;
        inner.runs.insert(id.clone(), run);
        self.enqueue(&mut inner, &id, Launch { args });
        Ok(self.status_locked(&inner, &id))
    }

    /// Queues `learner train --resume` in a stopped, failed or finished run's directory.
    pub fn resume(self: &Arc<Self>, id: &str, steps: Option<u64>) -> Result<Value, ManageError> {
        let mut inner = self.lock();
        if inner.shutting_down {
            return Err(ManageError::Conflict("the service is shutting down".into()));
        }
        let run = inner
            .runs
            .get_mut(id)
            .ok_or_else(|| ManageError::NotFound(id.to_owned()))?;
        if run.kind != JobKind::Train {
            return Err(ManageError::Conflict(format!(
                "`{id}` is an evaluation; start a new one"
            )));
        }
        if run.state.is_active() {
            return Err(ManageError::Conflict(format!(
                "run `{id}` is {}; stop it first",
                run.state.name()
            )));
        }
        let config_path = run.dir.join("config.toml");
        if !config_path.is_file() {
            return Err(ManageError::Conflict(format!(
                "run `{id}` has no config.toml to resume from"
            )));
        }
        if let Some(s) = steps {
            let done = run.steps();
            if s <= done {
                return Err(ManageError::Invalid(format!(
                    "field `steps`: {s} must exceed the {done} steps the run has done"
                )));
            }
        }
        let mut args: Vec<OsString> = vec![
            "train".into(),
            "--quiet".into(),
            "--resume".into(),
            "--out".into(),
            run.dir.clone().into(),
            "--config".into(),
            config_path.into(),
        ];
        let controller = run.dir.join("controller.toml");
        if controller.is_file() {
            args.push("--controller-config".into());
            args.push(controller.into());
        }
        if let Some(s) = steps {
            args.push("--steps".into());
            args.push(s.to_string().into());
            run.total_steps = Some(s);
        }
        args.extend(self.common_args());
        run.origin = Origin::Service;
        run.state = RunState::Queued;
        run.stop_requested = false;
        run.error = None;
        run.exit_code = None;
        self.enqueue(&mut inner, id, Launch { args });
        Ok(self.status_locked(&inner, id))
    }

    /// SIGTERM to a running child (it checkpoints and exits); a queued run just leaves the queue.
    pub fn stop(&self, id: &str) -> Result<Value, ManageError> {
        let mut inner = self.lock();
        let run = inner
            .runs
            .get_mut(id)
            .ok_or_else(|| ManageError::NotFound(id.to_owned()))?;
        match (run.state, run.origin) {
            (RunState::Queued, _) => {
                run.state = RunState::Stopped;
                run.stop_requested = true;
                inner.queue.retain(|q| q != id);
                inner.launches.remove(id);
                self.publish_status(&mut inner, id);
            }
            (RunState::Running, Origin::Service) => {
                run.stop_requested = true;
                if let Some(tx) = inner.children.get(id) {
                    let _ = tx.send(Signal::Term);
                }
                self.publish_status(&mut inner, id);
            }
            (RunState::Running, Origin::Disk) => {
                return Err(ManageError::Conflict(format!(
                    "run `{id}` is training in a process this service did not start; stop it \
                     there (Ctrl-C or SIGTERM checkpoints it)"
                )));
            }
            (state, _) => {
                return Err(ManageError::Conflict(format!(
                    "run `{id}` is already {}",
                    state.name()
                )));
            }
        }
        Ok(self.status_locked(&inner, id))
    }

    fn status_locked(&self, inner: &Inner, id: &str) -> Value {
        inner.runs.get(id).map_or(Value::Null, Run::status)
    }

    fn enqueue(self: &Arc<Self>, inner: &mut Inner, id: &str, launch: Launch) {
        inner.launches.insert(id.to_owned(), launch);
        inner.queue.push_back(id.to_owned());
        self.publish_status(inner, id);
        self.schedule(inner);
    }

    /// Starts queued jobs while fewer than `max_concurrent_runs` children run.
    fn schedule(self: &Arc<Self>, inner: &mut Inner) {
        while !inner.shutting_down && inner.children.len() < self.cfg.max_concurrent_runs as usize {
            let Some(id) = inner.queue.pop_front() else {
                return;
            };
            let Some(launch) = inner.launches.remove(&id) else {
                continue;
            };
            let Some(log) = inner.runs.get(&id).map(Run::log_path) else {
                continue;
            };
            match self.spawn_child(&id, &launch, &log) {
                Ok(tx) => {
                    inner.children.insert(id.clone(), tx);
                    if let Some(run) = inner.runs.get_mut(&id) {
                        run.state = RunState::Running;
                    }
                }
                Err(e) => {
                    if let Some(run) = inner.runs.get_mut(&id) {
                        run.state = RunState::Failed;
                        run.error = Some(e);
                    }
                }
            }
            self.publish_status(inner, &id);
        }
    }

    fn spawn_child(
        self: &Arc<Self>,
        id: &str,
        launch: &Launch,
        log: &Path,
    ) -> Result<mpsc::UnboundedSender<Signal>, String> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .map_err(|e| format!("opening {}: {e}", log.display()))?;
        let err_file = file
            .try_clone()
            .map_err(|e| format!("opening {}: {e}", log.display()))?;
        let mut cmd = tokio::process::Command::new(&self.learner_bin);
        cmd.args(&launch.args)
            .stdin(Stdio::null())
            .stdout(Stdio::from(file))
            .stderr(Stdio::from(err_file))
            // The service's systemd notification socket and watchdog are its own.
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC")
            .env_remove("WATCHDOG_PID")
            .kill_on_drop(false);
        // SAFETY: prctl is async-signal-safe and touches no memory of the parent. If the service
        // dies without stopping its runs, each run gets the SIGTERM it would have sent (and
        // checkpoints) instead of training on unobserved. The signal follows the spawning
        // thread; tokio's worker threads live as long as the runtime.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("starting {}: {e}", self.learner_bin.display()))?;
        let (tx, mut rx) = mpsc::unbounded_channel::<Signal>();
        let manager = self.clone();
        let id = id.to_owned();
        tokio::spawn(async move {
            let mut open = true;
            let status = loop {
                tokio::select! {
                    status = child.wait() => break status,
                    signal = rx.recv(), if open => match signal {
                        Some(signal) => {
                            // id() is None once the child is reaped, so a recycled pid is never hit.
                            if let Some(pid) = child.id().and_then(|p| i32::try_from(p).ok()) {
                                let sig = match signal {
                                    Signal::Term => libc::SIGTERM,
                                    Signal::Kill => libc::SIGKILL,
                                };
                                // SAFETY: plain syscall on our own, not yet reaped, child.
                                unsafe { libc::kill(pid, sig) };
                            }
                        }
                        None => open = false,
                    },
                }
            };
            manager.on_exit(&id, status);
        });
        Ok(tx)
    }

    fn on_exit(self: &Arc<Self>, id: &str, status: std::io::Result<std::process::ExitStatus>) {
        let mut inner = self.lock();
        inner.children.remove(id);
        if let Some(run) = inner.runs.get_mut(id) {
            // The last rows and the summary are on disk now; read them before the verdict.
            run.refresh();
            use std::os::unix::process::ExitStatusExt;
            let (code, signal) = match &status {
                Ok(s) => (s.code(), s.signal()),
                Err(_) => (None, None),
            };
            run.exit_code = code;
            let interrupted = run
                .summary
                .as_ref()
                .is_some_and(|s| s["interrupted"] == Value::Bool(true));
            run.state = if code == Some(0) {
                RunState::Finished
            } else if run.stop_requested || interrupted || signal == Some(libc::SIGTERM) {
                RunState::Stopped
            } else {
                RunState::Failed
            };
            if run.state == RunState::Failed {
                run.error = Some(match &status {
                    Err(e) => format!("waiting for the process: {e}"),
                    Ok(s) => {
                        let line = last_error_line(&run.log_path()).unwrap_or_default();
                        format!("exited with {s}: {line}")
                    }
                });
            }
            if run.kind == JobKind::Eval && run.state == RunState::Finished {
                run.report = std::fs::read_to_string(run.dir.join("eval.md")).ok();
            }
        }
        self.publish_status(&mut inner, id);
        // An episode that ended just before the exit is published by the next poll.
        self.schedule(&mut inner);
    }

    /// Stops every child (SIGTERM, then SIGKILL after `stop_timeout_s`) and starts no more.
    pub async fn shutdown(&self) {
        {
            let mut inner = self.lock();
            inner.shutting_down = true;
            let queued: Vec<String> = inner.queue.drain(..).collect();
            inner.launches.clear();
            for id in queued {
                if let Some(run) = inner.runs.get_mut(&id) {
                    run.state = RunState::Stopped;
                }
                self.publish_status(&mut inner, &id);
            }
            let running: Vec<String> = inner.children.keys().cloned().collect();
            for id in running {
                if let Some(run) = inner.runs.get_mut(&id) {
                    run.stop_requested = true;
                }
                if let Some(tx) = inner.children.get(&id) {
                    let _ = tx.send(Signal::Term);
                }
            }
        }
        let deadline = Instant::now() + Duration::from_secs(self.cfg.stop_timeout_s);
        while self.children_left() > 0 {
            if Instant::now() >= deadline {
                for (id, tx) in &self.lock().children {
                    eprintln!("learner serve: run `{id}` did not stop in time; killing it");
                    let _ = tx.send(Signal::Kill);
                }
                // The exit watchers reap them; give them a moment.
                for _ in 0..50 {
                    if self.children_left() == 0 {
                        break;
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    fn children_left(&self) -> usize {
        self.lock().children.len()
    }
}
